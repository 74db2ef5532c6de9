"""Reward models: known answers, closed form vs Monte Carlo, jit/vmap laws, point_nav learning."""

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from infomax import loop
from infomax.config import RewardConfig
from infomax.reward import bnn, buffer, ensemble, networks, policy_reward, preference
from infomax.reward.model import make_reward_model

KEY = jax.random.PRNGKey(0)
GOAL = jnp.array([-1.5, 1.5])  # point_nav's goal; the box is [-3, 3]^2
HALF = 3.0
SEG_LEN = 10
NUM_PAIRS = 300
FIT_STEPS = 300


# ----------------------------------------------------------------------------------------------
# Known answers


def test_gaussian_kl_known_answer():
  # KL(N(1, 2^2) || N(0, 1)) = log(1/2) + (2^2 + 1^2) / (2 * 1^2) - 1/2 = -0.693147 + 2.5 - 0.5
  np.testing.assert_allclose(bnn.gaussian_kl(1.0, 2.0, 0.0, 1.0), 1.306853, rtol=1e-6)
  # KL(N(0, 1) || N(1, 2^2)) = log 2 + (1 + 1) / 8 - 1/2 = 0.693147 + 0.25 - 0.5 (asymmetric)
  np.testing.assert_allclose(bnn.gaussian_kl(0.0, 1.0, 1.0, 2.0), 0.443147, rtol=1e-6)
  np.testing.assert_allclose(bnn.gaussian_kl(0.3, 0.7, 0.3, 0.7), 0.0, atol=1e-7)


def test_kl_to_prior_sums_over_every_parameter():
  # Every one of the n parameters has mu = 0, sigma = 0.1 against sigma_p = 0.2:
  # per parameter log(0.2 / 0.1) + 0.01 / 0.08 - 0.5 = 0.693147 + 0.125 - 0.5 = 0.318147.
  q = bnn.init_mean_field(KEY, 3, (4,), init_std=0.1)
  q = bnn.MeanField(mu=jax.tree.map(jnp.zeros_like, q.mu),
                    rho=jax.tree.map(lambda r: jnp.full_like(r, bnn.inverse_softplus(0.1)), q.rho))
  n = (3 * 4 + 4) + (4 * 1 + 1)
  np.testing.assert_allclose(bnn.kl_to_prior(q, 0.2), n * 0.318147, rtol=1e-5)
  np.testing.assert_allclose(bnn.kl_between(q, q), 0.0, atol=1e-6)


def test_preference_probability_known_answer():
  # Sums 2 and 1: e^2 / (e^2 + e^1) = 1 / (1 + e^-1) = 0.7310586.
  np.testing.assert_allclose(preference.preference_probability(2.0, 1.0), 0.7310586, rtol=1e-6)
  rewards = jnp.array([[1.5, 0.5], [0.25, 0.75]])  # per-step rewards of two segments [2, T=2]
  r = preference.segment_return(rewards)
  np.testing.assert_allclose(r, [2.0, 1.0])
  log_p = preference.preference_log_probs(r[0], r[1])
  np.testing.assert_allclose(jnp.exp(log_p), [0.7310586, 0.2689414], rtol=1e-6)
  # LEFT: -log 0.7310586 = 0.3132617; RIGHT: -log 0.2689414 = 1.3132617.
  np.testing.assert_allclose(preference.preference_loss(r[0], r[1], jnp.array(preference.LEFT)),
                             0.3132617, rtol=1e-6)
  np.testing.assert_allclose(preference.preference_loss(r[0], r[1], jnp.array(preference.RIGHT)),
                             1.3132617, rtol=1e-6)


def test_tie_loss_known_answer():
  tie = jnp.array(preference.TIE)
  # Equal returns: -(1/2 log 1/2 + 1/2 log 1/2) = log 2.
  np.testing.assert_allclose(preference.preference_loss(3.0, 3.0, tie), math.log(2), rtol=1e-6)
  # Returns 2 and 1: (0.3132617 + 1.3132617) / 2 = 0.8132617, larger than log 2: a tie prefers
  # equal returns.
  np.testing.assert_allclose(preference.preference_loss(2.0, 1.0, tie), 0.8132617, rtol=1e-6)
  # Stable for huge differences: log_sigmoid, no exp overflow.
  big = preference.preference_loss(1e4, 0.0, jnp.array([preference.LEFT, preference.RIGHT]))
  np.testing.assert_allclose(big, [0.0, 1e4], rtol=1e-6)


def test_answers_to_labels_drop_cant_tell():
  answers = jnp.array([preference.ANSWER_LEFT, preference.ANSWER_RIGHT, preference.ANSWER_TIE,
                       preference.ANSWER_CANT_TELL])
  mu, valid = preference.answer_to_label(answers)
  np.testing.assert_array_equal(mu, [preference.LEFT, preference.RIGHT, preference.TIE, (0, 0)])
  np.testing.assert_array_equal(valid, [True, True, True, False])
  # Can't-tell pairs never enter the buffer.
  seg = jnp.arange(4.0)[:, None, None] * jnp.ones((4, 2, 3))
  buf = jax.jit(buffer.add)(buffer.init_buffer(8, 2, 3), seg, -seg, mu, valid)
  assert int(buf.count) == 3 and int(buffer.num_labels(buf)) == 3
  np.testing.assert_array_equal(buf.seg1[:4, 0, 0], [0, 1, 2, 0])


# ----------------------------------------------------------------------------------------------
# Label buffer


def test_buffer_is_a_fifo_ring_and_batches_come_from_valid_slots():
  def rows(values):  # segments whose every entry is the pair's id
    return jnp.asarray(values, jnp.float32)[:, None, None] * jnp.ones((len(values), 1, 1))

  add = jax.jit(buffer.add)
  mu = jnp.tile(jnp.array(preference.LEFT), (3, 1))
  buf = buffer.init_buffer(4, 1, 1)
  # Ids 1, 2, 3 with 2 invalid -> slots 0, 1 hold 1, 3.
  buf = add(buf, rows([1, 2, 3]), rows([1, 2, 3]), mu, jnp.array([True, False, True]))
  compiled = add._cache_size()  # jit caches are shared by wrappers of one function
  np.testing.assert_array_equal(buf.seg1[:, 0, 0], [1, 3, 0, 0])
  np.testing.assert_array_equal(buf.valid, [True, True, False, False])
  # Only valid slots are drawn.
  batch = buffer.sample_batch(buf, KEY, 256)
  assert set(np.unique(batch.seg1)) == {1.0, 3.0}
  np.testing.assert_array_equal(batch.weight, 1.0)
  # Ids 4, 5, 6 -> slots 2, 3, then 6 overwrites the oldest (slot 0).
  buf = add(buf, rows([4, 5, 6]), rows([4, 5, 6]), mu, jnp.ones(3, bool))
  np.testing.assert_array_equal(buf.seg1[:, 0, 0], [6, 3, 4, 5])
  assert int(buf.count) == 5 and int(buffer.num_labels(buf)) == 4
  # Weighted draws: slot frequencies follow valid * weights (ids 6, 3, 4, 5; weights 0, 3, 0, 1).
  batch = buffer.sample_batch(buf, KEY, 4000, jnp.array([0.0, 3.0, 0.0, 1.0]))
  ids, counts = np.unique(batch.seg1[:, 0, 0], return_counts=True)
  np.testing.assert_array_equal(ids, [3, 5])
  assert abs(counts[0] / 4000 - 0.75) < 0.03
  assert add._cache_size() == compiled  # the second call did not recompile
  # An empty buffer gives zero-weight padding, which the losses ignore.
  empty = buffer.sample_batch(buffer.init_buffer(4, 1, 1), KEY, 8)
  np.testing.assert_array_equal(empty.weight, 0.0)
  with pytest.raises(ValueError, match="capacity"):
    buffer.add(buffer.init_buffer(2, 1, 1), rows([1, 2, 3]), rows([1, 2, 3]), mu,
               jnp.ones(3, bool))


# ----------------------------------------------------------------------------------------------
# Bayesian network: sampling and KL


def _random_posterior(key, input_size=3, hidden=(4, 4)):
  k_mu, k_rho = jax.random.split(key)
  q = bnn.init_mean_field(k_mu, input_size, hidden, init_std=0.1)
  leaves, treedef = jax.tree.flatten(q.rho)
  keys = jax.random.split(k_rho, len(leaves))
  rho = [jax.random.uniform(k, l.shape, minval=-3.0, maxval=0.5) for k, l in zip(keys, leaves)]
  return q._replace(rho=jax.tree.unflatten(treedef, rho))


def _log_normal(x, mean, std):
  return -0.5 * jnp.square((x - mean) / std) - jnp.log(std) - 0.5 * jnp.log(2 * jnp.pi)


def test_closed_form_kl_matches_monte_carlo():
  k_q1, k_q2, k_s = jax.random.split(KEY, 3)
  q1, q2 = _random_posterior(k_q1), _random_posterior(k_q2)
  n, prior_std = 20000, 0.2

  @jax.jit
  def estimates(q1, q2, key):
    theta = bnn.sample_params(q1, key, n)  # leaves [n, ...]

    def log_density(mean, std):
      terms = jax.tree.map(lambda x, m, s: _log_normal(x, m, s).reshape(n, -1).sum(1), theta,
                           mean, std)
      return sum(jax.tree.leaves(terms))

    log_q1 = log_density(q1.mu, bnn.posterior_std(q1))
    log_p = log_density(jax.tree.map(jnp.zeros_like, q1.mu),
                        jax.tree.map(lambda m: jnp.full_like(m, prior_std), q1.mu))
    log_q2 = log_density(q2.mu, bnn.posterior_std(q2))
    return ((bnn.kl_to_prior(q1, prior_std), log_q1 - log_p),
            (bnn.kl_between(q1, q2), log_q1 - log_q2))

  for closed, ratio in estimates(q1, q2, k_s):
    stderr = float(jnp.std(ratio)) / math.sqrt(n)
    assert abs(float(jnp.mean(ratio)) - float(closed)) < 4 * stderr, (closed, ratio.mean(), stderr)
    assert float(closed) > 50 * stderr  # the comparison is not vacuous


def test_initial_posterior_does_not_saturate_the_preference_probability():
  # 128 random pairs of 50-step segments, 4 posterior samples each.
  seg = _random_segments(jax.random.PRNGKey(5), 256, 50).reshape(2, 128, 50, 4)

  @jax.jit
  def saturated_fraction(q):
    r = preference.segment_return(bnn.predict(q, seg, jax.random.PRNGKey(9), 4))
    p = preference.preference_probability(r[:, 0], r[:, 1])
    return jnp.mean((p < 0.05) | (p > 0.95))

  cfg = RewardConfig()
  q = bnn.init_mean_field(KEY, 4, cfg.hidden, cfg.init_std)
  assert float(saturated_fraction(q)) < 0.02
  # Every sigma at the prior std (VIME's initialisation, the seed's first attempt): nearly every
  # pair saturates.
  at_prior = jax.tree.map(lambda r: jnp.full_like(r, bnn.inverse_softplus(cfg.prior_std)), q.rho)
  assert float(saturated_fraction(q._replace(rho=at_prior))) > 0.9


def test_sampling_uses_separate_noise_per_leaf():
  # With hidden (4, 4) the two hidden biases have the same shape; shared keys would give them
  # identical standardised noise.
  q = _random_posterior(KEY)
  theta = bnn.sample_params(q, jax.random.PRNGKey(1), 2)
  std = bnn.posterior_std(q)
  eps = jax.tree.map(lambda t, m, s: (t - m) / s, theta, q.mu, std)
  assert not np.allclose(eps[0].bias, eps[1].bias)
  assert not np.allclose(eps[0].kernel[:, :3, 0], eps[0].bias[:, :3])
  # Same key -> same draw; the two samples differ.
  again = bnn.sample_params(q, jax.random.PRNGKey(1), 2)
  jax.tree.map(np.testing.assert_array_equal, theta, again)
  assert not np.allclose(theta[2].kernel[0], theta[2].kernel[1])


def test_local_reparameterisation_has_the_weight_sampling_marginal():
  q = _random_posterior(KEY)
  x = jnp.array([[0.5, -1.0, 2.0], [1.5, 0.2, -0.3]])  # two inputs [2, D]
  n = 20000
  both = jax.jit(lambda q, k1, k2: (bnn.predict(q, x, k1, n),  # theta ~ q, [n, 2]
                                     bnn.predict(q, x, k2, n, local_reparam=True)))
  slow, fast = both(q, jax.random.PRNGKey(1), jax.random.PRNGKey(2))
  # For one input both draw every layer's pre-activations from the same law: given the previous
  # layer's activations h, the units of z = h W + b are independent Gaussians with mean h m_W + m_b
  # and variance h^2 s_W^2 + s_b^2. So the per-input marginals agree up to Monte Carlo error.
  stderr = slow.std(0) / math.sqrt(n)
  np.testing.assert_array_less(jnp.abs(fast.mean(0) - slow.mean(0)), 5 * stderr)
  np.testing.assert_allclose(fast.std(0), slow.std(0), rtol=0.05)
  # Local noise is independent across inputs: the correlation between the two inputs' rewards
  # that one shared theta induces is (by design) absent.
  corr_slow = np.corrcoef(slow.T)[0, 1]
  corr_fast = np.corrcoef(fast.T)[0, 1]
  assert abs(corr_fast) < 0.05 < abs(corr_slow)


# ----------------------------------------------------------------------------------------------
# Ensemble


def test_ensemble_is_vmapped_members_trained_independently():
  cfg = RewardConfig(model="ensemble", ensemble_size=3, hidden=(8,))
  model = make_reward_model(cfg, 3)
  state = model.init(KEY)
  x = jax.random.normal(jax.random.PRNGKey(1), (5, 4, 3))
  preds = model.predict(state.params, x, KEY)
  member = lambda tree, k: jax.tree.map(lambda leaf: leaf[k], tree)
  for k in range(3):  # the reference Python loop the vmap replaces
    np.testing.assert_allclose(preds[k], networks.apply_mlp(member(state.params, k), x), rtol=1e-5)
  assert not np.allclose(preds[0], preds[1])
  # One Adam step of the ensemble equals a separate Adam step of each member on its own batch.
  seg1, seg2 = jax.random.normal(jax.random.PRNGKey(2), (2, 3, 6, 4, 3))
  mu = jnp.tile(jnp.array(preference.LEFT), (3, 6, 1))
  batch = buffer.PairBatch(seg1=seg1, seg2=seg2, mu=mu, weight=jnp.ones((3, 6)))
  new_state, _ = jax.jit(model.update)(state, batch, KEY, jnp.asarray(6))
  mlp_model = make_reward_model(RewardConfig(model="mlp", hidden=(8,)), 3)
  mlp_update = jax.jit(mlp_model.update)
  for k in range(3):
    s = mlp_model.init(KEY)._replace(params=member(state.params, k))  # fresh Adam state
    s, _ = mlp_update(s, member(batch, k), KEY, jnp.asarray(6))
    jax.tree.map(functools.partial(np.testing.assert_allclose, rtol=1e-5, atol=1e-7), s.params,
                 member(new_state.params, k))
  # Bootstrap counts: fixed by the member keys, different across members, mean about 1.
  w = ensemble.bootstrap_weights(state.bootstrap_keys, 1000)
  np.testing.assert_array_equal(w, ensemble.bootstrap_weights(state.bootstrap_keys, 1000))
  assert not np.array_equal(w[0], w[1]) and abs(float(w.mean()) - 1.0) < 0.1


# ----------------------------------------------------------------------------------------------
# Jit, vmap and shapes


def test_shapes_vmap_over_keys_and_no_recompilation():
  s, b, t, d = 3, 2, 5, 4
  x = jax.random.normal(KEY, (b, t, d))
  for kind, num in [("bnn", s), ("mlp", 1), ("ensemble", 5)]:
    m = make_reward_model(RewardConfig(model=kind, hidden=(16, 16), num_samples=s), d)
    st = jax.eval_shape(m.init, KEY)
    assert jax.eval_shape(m.predict, st.params, x, KEY).shape == (num, b, t)
    assert m.num_samples == num
    assert jax.eval_shape(m.mean, st.params, x).shape == (b, t)
    assert jax.eval_shape(m.sample, st.params, x, KEY).shape == (b, t)

  model = make_reward_model(RewardConfig(num_samples=s, hidden=(8,), batch_size=8), d)
  state = model.init(KEY)
  predict = jax.jit(model.predict)
  keys = jax.random.split(jax.random.PRNGKey(1), 4)
  first = predict(state.params, x, keys[0])
  compiled = predict._cache_size()
  # Same key -> same output; another key -> another draw; no recompilation for new values.
  np.testing.assert_array_equal(predict(state.params, x, keys[0]), first)
  assert not np.allclose(predict(state.params, x, keys[1]), first)
  assert predict._cache_size() == compiled
  batched = jax.jit(jax.vmap(model.predict, in_axes=(None, None, 0)))(state.params, x, keys)
  assert batched.shape == (4, s, b, t)
  for i in range(4):
    np.testing.assert_allclose(batched[i], predict(state.params, x, keys[i]), rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------------------------
# Policy reward


def test_policy_reward_modes_and_running_normalisation():
  obs = jax.random.normal(KEY, (6, 4, 2))  # [T, B, obs_dim]
  action = jnp.zeros((6, 4, 2))
  obs = obs.at[5, 3].set(obs[0, 0])  # one observation twice in the batch
  for mode in ("mean", "sample"):
    cfg = RewardConfig(policy_reward=mode, hidden=(8,), init_std=0.1)
    model = make_reward_model(cfg, 4)
    params = model.init(KEY).params
    pr = policy_reward.make_policy_reward(model, cfg)
    reward = jax.jit(pr.reward)
    r, norm = reward(params, pr.init(), obs, action, jax.random.PRNGKey(1))
    compiled = reward._cache_size()
    assert r.shape == (6, 4)
    # First batch: normalised by its own moments.
    np.testing.assert_allclose([float(r.mean()), float(r.std())], [0.0, 1.0], atol=1e-4)
    # One reward function for the whole batch (one posterior sample per policy update).
    np.testing.assert_allclose(r[5, 3], r[0, 0], rtol=1e-5)
    r_again, _ = reward(params, pr.init(), obs, action, jax.random.PRNGKey(2))
    if mode == "mean":
      np.testing.assert_allclose(r_again, r, rtol=1e-5)
    else:  # a different posterior sample
      assert not np.allclose(r_again, r)
    assert reward._cache_size() == compiled

  # Running moments, by hand. Batches {0, 2} (mean 1, var 1) then {4, 8} (mean 6, var 4).
  b1, b2 = jnp.array([0.0, 2.0]), jnp.array([4.0, 8.0])
  n0 = policy_reward.init_normalizer()
  # decay 1: equal weights, alpha = 1/2 on the second batch: the pooled {0, 2, 4, 8}:
  # mean 3.5, var = (12.25 + 2.25 + 0.25 + 20.25) / 4 = 8.75 = (1 + 4) / 2 + (1/2)(1/2)(6 - 1)^2.
  n = policy_reward.update_normalizer(policy_reward.update_normalizer(n0, b1, 1.0), b2, 1.0)
  np.testing.assert_allclose([n.mean, n.var], [3.5, 8.75], rtol=1e-6)
  # decay 0.9 gives alpha = max(0.1, 1/2) = 1/2 too; decay 0: only the latest batch.
  n = policy_reward.update_normalizer(policy_reward.update_normalizer(n0, b1, 0.0), b2, 0.0)
  np.testing.assert_allclose([n.mean, n.var], [6.0, 4.0], rtol=1e-6)
  np.testing.assert_allclose(policy_reward.normalize(n, jnp.array([8.0])), [1.0], rtol=1e-6)


def test_policy_reward_clip_bounds_the_normalised_reward_only():
  # 31 observations at 0 and one far out: the first batch's own moments put the outlier at
  # (x - mean) / std = sqrt(31) = 5.57 standard deviations whatever r_hat's value there, and the
  # 31 others at -1 / sqrt(31) = -0.18.
  obs = jnp.zeros((32, 1, 2)).at[7, 0].set(jnp.array([30.0, -20.0]))
  action = jnp.zeros((32, 1, 2))
  base = RewardConfig(policy_reward="mean", hidden=(8,), init_std=0.1)
  model = make_reward_model(base, 4)
  params = model.init(KEY).params
  plain = policy_reward.make_policy_reward(model, base)
  clipped = policy_reward.make_policy_reward(model, dataclasses.replace(base, clip=2.0))
  r, n = jax.jit(plain.reward)(params, plain.init(), obs, action, KEY)
  rc, nc = jax.jit(clipped.reward)(params, clipped.init(), obs, action, KEY)
  sign = np.sign(float(r[7, 0]))
  np.testing.assert_allclose(r[7, 0], sign * np.sqrt(31.0), rtol=1e-3)
  np.testing.assert_allclose(rc[7, 0], sign * 2.0, rtol=1e-6)
  np.testing.assert_allclose(rc[:7], r[:7], rtol=1e-6)            # inside the bound: unchanged
  np.testing.assert_allclose(r[:7], -sign / np.sqrt(31.0), rtol=1e-3)
  # The running moments are those of the raw reward, clipped or not.
  np.testing.assert_allclose([nc.mean, nc.var], [n.mean, n.var], rtol=1e-6)
  with pytest.raises(ValueError, match="clip=0.0 is invalid"):
    RewardConfig(clip=0.0)


def test_policy_reward_lcb_known_answer_and_pessimism_zero_is_the_mean():
  import types

  # Two "posterior samples" over 3 inputs; the second is the first shifted by 10 with its last
  # value 1 higher. Centred on their batch means: [-1, 0, 1] and [-4/3, -1/3, 5/3]; the std of
  # two values is half their gap: [1/6, 1/6, 1/3], times k = 1.5: [1/4, 1/4, 1/2]. The offset of
  # 10 is no uncertainty.
  fake = types.SimpleNamespace(
      predict=lambda params, x, key: jnp.array([[0.0, 1.0, 2.0], [10.0, 11.0, 13.0]]),
      mean=lambda params, x: jnp.array([5.0, 6.0, 7.0]))
  lcb = policy_reward.lower_confidence_bound(fake, None, jnp.zeros((3, 2)), KEY, 1.5)
  np.testing.assert_allclose(lcb, [5.0 - 0.25, 6.0 - 0.25, 7.0 - 0.5], rtol=1e-6)

  obs = jax.random.normal(KEY, (6, 4, 2)).at[5, 3].set(jnp.array([40.0, -30.0]))
  action = jnp.zeros((6, 4, 2))
  base = RewardConfig(policy_reward="mean", hidden=(8,), init_std=0.1)
  model = make_reward_model(base, 4)
  params = model.init(KEY).params
  x = networks.reward_inputs(obs, action)
  zero = policy_reward.lower_confidence_bound(model, params, x, KEY, 0.0)
  np.testing.assert_allclose(zero, model.mean(params, x), rtol=1e-6)
  # The far-out input is where the posterior samples spread most, so it loses the most.
  drop = model.mean(params, x) - policy_reward.lower_confidence_bound(model, params, x, KEY, 1.0)
  assert float(drop.min()) >= 0.0 and int(jnp.argmax(drop.reshape(-1))) == 5 * 4 + 3
  lcb_cfg = dataclasses.replace(base, policy_reward="lcb", pessimism=1.0)
  pr = policy_reward.make_policy_reward(model, lcb_cfg)
  r, _ = jax.jit(pr.reward)(params, pr.init(), obs, action, KEY)
  assert r.shape == (6, 4) and bool(jnp.isfinite(r).all())
  with pytest.raises(ValueError, match="pessimism=-1.0 is invalid"):
    RewardConfig(pessimism=-1.0)


def test_config_validation_names_field_and_allowed():
  with pytest.raises(ValueError, match="model='gp'.*bnn, mlp, ensemble"):
    RewardConfig(model="gp")
  with pytest.raises(ValueError, match="prior_std"):
    RewardConfig(prior_std=0.0)
  with pytest.raises(ValueError, match="policy_reward"):
    RewardConfig(policy_reward="max")
  with pytest.raises(ValueError, match="norm_decay"):
    RewardConfig(norm_decay=1.5)
  with pytest.raises(ValueError, match="num_samples"):
    make_reward_model(RewardConfig(model="ensemble"), 4).predict(None, jnp.zeros((1, 4)), KEY, 3)


# ----------------------------------------------------------------------------------------------
# Learning the point_nav reward from oracle labels


def _random_segments(key, n, seg_len):
  """Random walks [n, T, 4] of (position, action): uniform starts in the box, moves <= 0.1."""
  k_start, k_act = jax.random.split(key)
  start = jax.random.uniform(k_start, (n, 2), minval=-HALF, maxval=HALF)
  action = jax.random.uniform(k_act, (seg_len, n, 2), minval=-1.0, maxval=1.0)

  def step(pos, a):
    return jnp.clip(pos + 0.1 * a, -HALF, HALF), pos

  _, pos = jax.lax.scan(step, start, action)
  return jnp.swapaxes(jnp.concatenate([pos, action], -1), 0, 1)


def _mirror_below_diagonal(seg):
  """Reflects segments starting in x + y > 0 across the line y = -x: (x, y) -> (-y, -x).

  The line passes through the goal, so the reflection maps the true reward onto itself and the
  seen half (x + y < 0) and the unseen half are mirror images of each other.
  """
  x, y, ax, ay = (seg[..., i] for i in range(4))
  mirrored = jnp.stack([-y, -x, -ay, -ax], -1)
  flip = (seg[:, :1, 0] + seg[:, :1, 1] > 0)[..., None]
  return jnp.where(flip, mirrored, seg)


def _true_return(seg):
  """The oracle's sum of point_nav rewards -||s' - g||, s' = clip(s + 0.1 a)."""
  nxt = jnp.clip(seg[..., :2] + 0.1 * seg[..., 2:], -HALF, HALF)
  return -jnp.linalg.norm(nxt - GOAL, axis=-1).sum(-1)


def _oracle_buffer(key, half_box):
  k1, k2 = jax.random.split(key)
  seg1, seg2 = (_random_segments(k, NUM_PAIRS, SEG_LEN) for k in (k1, k2))
  if half_box:
    seg1, seg2 = _mirror_below_diagonal(seg1), _mirror_below_diagonal(seg2)
  r1, r2 = _true_return(seg1), _true_return(seg2)
  mu = jnp.where((r1 > r2)[:, None], jnp.array(preference.LEFT), jnp.array(preference.RIGHT))
  mu = jnp.where((r1 == r2)[:, None], jnp.array(preference.TIE), mu)
  return buffer.add(buffer.init_buffer(NUM_PAIRS, SEG_LEN, 4), seg1, seg2, mu,
                    jnp.ones(NUM_PAIRS, bool))


_g = jnp.linspace(-2.9, 2.9, 21)
GRID = jnp.stack(jnp.meshgrid(_g, _g, indexing="ij"), -1).reshape(-1, 2)  # 441 states
GRID_INPUTS = jnp.concatenate([GRID, jnp.zeros_like(GRID)], -1)  # action 0
GRID_TRUE = -jnp.linalg.norm(GRID - GOAL, axis=-1)
SEEN = GRID[:, 0] + GRID[:, 1] < 0


def _spearman(a, b):
  rank = lambda v: np.argsort(np.argsort(np.asarray(v)))
  return float(np.corrcoef(rank(a), rank(b))[0, 1])


_TRACES = {"bnn": 0, "mlp": 0, "ensemble": 0}


@functools.lru_cache(maxsize=None)
def _model(kind):
  model = make_reward_model(RewardConfig(model=kind), 4)

  def fit(state, buf, key):
    _TRACES[kind] += 1  # a Python side effect: runs once per trace, not per call
    return model.fit(state, buf, key, FIT_STEPS)

  return model, jax.jit(fit)


def _scaled(x, norm):
  """Inputs [..., 4] with their positions standardised by ``norm`` (actions left alone), as the
  loop's ``RewardConfig.normalize_inputs`` does; ``x`` itself when ``norm`` is None."""
  return x if norm is None else x.at[..., :2].set((x[..., :2] - norm.mean) / norm.std)


def _standardised(buf):
  """``buf`` standardised by the statistics of its own positions (``loop.take_feature_norm``
  over the labelled segments), and those statistics."""
  pos = jnp.concatenate([buf.seg1[..., :2], buf.seg2[..., :2]])
  norm = loop.take_feature_norm(loop.init_feature_norm(2), pos)
  return buf._replace(seg1=_scaled(buf.seg1, norm), seg2=_scaled(buf.seg2, norm)), norm


@functools.lru_cache(maxsize=None)
def _fitted(kind, half_box, standardise=False):
  model, fit = _model(kind)
  buf = _oracle_buffer(jax.random.PRNGKey(1), half_box)
  norm = None
  if standardise:
    buf, norm = _standardised(buf)
  state, metrics = fit(model.init(jax.random.PRNGKey(2)), buf, jax.random.PRNGKey(3))
  return model, state, metrics, norm


@pytest.mark.parametrize("kind", ["bnn", "mlp", "ensemble"])
def test_learns_point_nav_reward_from_oracle_labels(kind):
  model, state, metrics, _ = _fitted(kind, False)
  assert float(metrics["nll"][-100:].mean()) < 0.5 * math.log(2)
  rho = _spearman(model.mean(state.params, GRID_INPUTS), GRID_TRUE)
  assert rho >= 0.9, rho
  if kind == "bnn":  # the Monte Carlo posterior mean too
    samples = model.predict(state.params, GRID_INPUTS, jax.random.PRNGKey(4), 32)
    assert _spearman(samples.mean(0), GRID_TRUE) >= 0.9


def _std_seen_unseen(kind, half_box, standardise=False):
  model, state, _, norm = _fitted(kind, half_box, standardise)
  num = 32 if kind == "bnn" else None
  std = model.predict(state.params, _scaled(GRID_INPUTS, norm), jax.random.PRNGKey(4), num).std(0)
  return float(std[SEEN].mean()), float(std[~SEEN].mean())


def test_ensemble_spread_smaller_where_labelled_data_were_seen():
  seen, unseen = _std_seen_unseen("ensemble", half_box=True)
  # Control: with labels all over the box the halves' spreads are about equal, so the gap is the
  # data's doing, not the landscape's.
  seen_all, unseen_all = _std_seen_unseen("ensemble", half_box=False)
  assert seen < 0.8 * unseen, (seen, unseen)
  assert seen / unseen < 0.8 * seen_all / unseen_all, (seen, unseen, seen_all, unseen_all)


@pytest.mark.xfail(strict=True, reason=(
    "Known limitation of the mean-field posterior: its predictive std does not shrink where labels "
    "were seen. Measured 2026-12-12 (seed 1-3, 300 labels, 300-3000 Adam steps, init_std "
    "0.01-0.2, kl_weight 0.1-1, local reparameterisation): seen/unseen std ratio 0.98-1.18 on the "
    "raw reward, on the reward centred per sample (the offset is unidentified by preferences) and "
    "on within-half reward differences, against 0.93-1.10 for the all-box control; a disc of "
    "labels around the centre gave a ratio-of-ratios of 1.00-1.06. For a nearly linear r_hat a "
    "mean-field std depends on |x_i| only, which a mirror image keeps. The ensemble passes. "
    "2026-12-16, ratio-of-ratios: 1.05-1.31 with the first layer's ReLU hyperplanes spread over "
    "the box (biases -c.w, c uniform in it), 0.98-1.29 starting at the prior width with Adam "
    "3e-2 (local reparameterisation or not); 0.84 at prior std 0.5, where the Spearman "
    "correlation fell to 0.57-0.77. The full-covariance last layer (model='laplace') passes the "
    "same test: tests/test_laplace.py. On inputs standardised by the labelled data's statistics "
    "(the loop's normalize_inputs) the BNN passes it, by distance from their centroid: "
    "2026-12-18, buffer seeds 1-4, seen/unseen 0.49-0.73, ratio-of-ratios 0.46-0.56 "
    "(test_bnn_posterior_std_smaller_where_labelled_data_were_seen_on_standardised_inputs)."))
def test_bnn_posterior_std_smaller_where_labelled_data_were_seen():
  seen, unseen = _std_seen_unseen("bnn", half_box=True)
  seen_all, unseen_all = _std_seen_unseen("bnn", half_box=False)
  assert seen < 0.8 * unseen, (seen, unseen)
  assert seen / unseen < 0.8 * seen_all / unseen_all, (seen, unseen, seen_all, unseen_all)


def test_bnn_posterior_std_smaller_where_labelled_data_were_seen_on_standardised_inputs():
  # The same test on inputs standardised by the data's own statistics, as the loop's
  # RewardConfig.normalize_inputs does. A mean-field std grows with the input's distance from the
  # origin, which standardising puts at the data's mean: so the std is smaller near the labelled
  # half's centroid than in the unseen half. It measures distance from that centroid, not the
  # data's support: with labels in two opposite corners the unlabelled centre had the smallest
  # std (0.012 against 0.030 in the labelled corners, 2026-12-18, standardised or not).
  seen, unseen = _std_seen_unseen("bnn", half_box=True, standardise=True)
  seen_all, unseen_all = _std_seen_unseen("bnn", half_box=False, standardise=True)
  assert seen < 0.8 * unseen, (seen, unseen)
  assert seen / unseen < 0.8 * seen_all / unseen_all, (seen, unseen, seen_all, unseen_all)
  model, state, _, norm = _fitted("bnn", False, True)  # and it still learns the landscape
  assert _spearman(model.mean(state.params, _scaled(GRID_INPUTS, norm)), GRID_TRUE) >= 0.9


@pytest.mark.parametrize("kind", ["bnn", "mlp", "ensemble"])
def test_jitted_fit_second_call_does_not_recompile(kind):
  # Two fits on different buffers of the same shapes (labels over the whole box, then over half).
  _fitted(kind, False)
  _fitted(kind, True)
  model, fit = _model(kind)
  assert _TRACES[kind] == 1 and fit._cache_size() == 1
  _, state, metrics, _ = _fitted(kind, True)
  assert int(state.num_updates) == FIT_STEPS and metrics["loss"].shape == (FIT_STEPS,)
  assert all(bool(jnp.isfinite(leaf).all()) for leaf in jax.tree.leaves(state.params))
