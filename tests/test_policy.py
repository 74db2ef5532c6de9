"""PPO and TRPO: known answers, equality with Brax's PPO loss, laws, and learning on point_nav."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training import types as brax_types
from brax.training.agents.ppo import losses as brax_losses

from infomax.config import NetworkConfig, PPOConfig, RLConfig, TRPOConfig
from infomax.envs import make_env
from infomax.policy.ppo import clipped_surrogate, gae, make_ppo, ppo_loss, value_loss
from infomax.policy.trpo import conjugate_gradient, gaussian_kl, make_trpo
from infomax.rl import evaluate, make_trainer
from infomax.rollout import collect
from infomax.types import Transition

SMALL_NET = NetworkConfig(policy_hidden=(32, 32), value_hidden=(64, 64))


def _transition(t, b, done=None, truncation=None, reward=None):
  z = jnp.zeros((t, b))
  return Transition(obs=jnp.zeros((t, b, 1)), action=jnp.zeros((t, b, 1)),
                    raw_action=jnp.zeros((t, b, 1)), log_prob=z, dist_params=jnp.zeros((t, b, 2)),
                    true_reward=z if reward is None else reward,
                    done=z if done is None else done,
                    truncation=z if truncation is None else truncation,
                    next_obs=jnp.zeros((t, b, 1)), episode_return=z, metrics={})


def test_gae_known_answers():
  r = jnp.ones((3, 1))
  # lambda = 1, gamma = 0.5, V = 0: A2 = 1, A1 = 1 + 0.5 * 1 = 1.5, A0 = 1 + 0.5 * 1.5 = 1.75
  _, adv = gae(_transition(3, 1), r, jnp.zeros((3, 1)), jnp.zeros(1), 0.5, 1.0)
  np.testing.assert_allclose(adv[:, 0], [1.75, 1.5, 1.0])
  # Termination at t = 1 cuts the bootstrap: A1 = 1, A0 = 1 + 0.5 * 1 = 1.5, A2 = 1.
  done = jnp.array([[0.0], [1.0], [0.0]])
  _, adv = gae(_transition(3, 1, done=done), r, jnp.zeros((3, 1)), jnp.zeros(1), 0.5, 1.0)
  np.testing.assert_allclose(adv[:, 0], [1.5, 1.0, 1.0])
  # lambda = 0, V = 0.5, bootstrap V_3 = 2, gamma = 0.5. TD errors:
  # delta_0 = delta_1 = 1 + 0.5 * 0.5 - 0.5 = 0.75, delta_2 = 1 + 0.5 * 2 - 0.5 = 1.5, so the
  # targets are vs_t = V_t + delta_t = [1.25, 1.25, 2.0]. Brax's advantage is
  # A_t = r_t + gamma * vs_{t+1} - V_t (vs_3 = V_3 = 2):
  # A_0 = 1 + 0.5 * 1.25 - 0.5 = 1.125, A_1 = 1 + 0.5 * 2 - 0.5 = 1.5, A_2 = 1.5.
  vs, adv = gae(_transition(3, 1), r, jnp.full((3, 1), 0.5), jnp.full(1, 2.0), 0.5, 0.0)
  np.testing.assert_allclose(vs[:, 0], [1.25, 1.25, 2.0])
  np.testing.assert_allclose(adv[:, 0], [1.125, 1.5, 1.5])
  # Truncation (time limit) zeroes the advantage of that step.
  trunc = jnp.array([[0.0], [1.0], [0.0]])
  _, adv = gae(_transition(3, 1, done=trunc, truncation=trunc), r, jnp.zeros((3, 1)),
               jnp.zeros(1), 0.5, 1.0)
  assert float(adv[1, 0]) == 0.0


def test_clipped_surrogate_known_answer():
  # rho = 1.5, eps = 0.2: A = +1 -> min(1.5, 1.2) = 1.2; A = -1 -> min(-1.5, -1.2) = -1.5.
  # loss = -mean(1.2, -1.5) = 0.15
  loss = clipped_surrogate(jnp.log(jnp.array([1.5, 1.5])), jnp.array([1.0, -1.0]), 0.2)
  np.testing.assert_allclose(loss, 0.15, rtol=1e-6)


def test_ppo_loss_equals_brax_loss():
  t, b, obs_dim, act_dim = 5, 4, 3, 2
  cfg = PPOConfig(network=SMALL_NET, entropy_cost=0.01, discounting=0.9, reward_scaling=2.0)
  ppo = make_ppo(obs_dim, act_dim, b, cfg)
  state = ppo.init(jax.random.PRNGKey(0))
  ks = jax.random.split(jax.random.PRNGKey(1), 8)
  obs = jax.random.normal(ks[0], (t, b, obs_dim))
  raw = jax.random.normal(ks[1], (t, b, act_dim))
  done = (jax.random.uniform(ks[2], (t, b)) < 0.2).astype(jnp.float32)
  trunc = done * (jax.random.uniform(ks[3], (t, b)) < 0.5)
  data = Transition(obs=obs, action=jnp.tanh(raw), raw_action=raw,
                    log_prob=jax.random.normal(ks[4], (t, b)) - 2.0,
                    dist_params=jax.random.normal(ks[5], (t, b, 2 * act_dim)),
                    true_reward=jnp.zeros((t, b)), done=done, truncation=trunc,
                    next_obs=jax.random.normal(ks[6], (t, b, obs_dim)),
                    episode_return=jnp.zeros((t, b)), metrics={})
  reward = jax.random.normal(ks[7], (t, b))
  ours, _ = ppo_loss(state.params, state.normalizer, data, reward, jax.random.PRNGKey(3),
                     ppo.networks, cfg)
  bm = lambda x: jnp.swapaxes(x, 0, 1)  # Brax's loss takes batch-major [B, T]
  brax_data = brax_types.Transition(
      observation=bm(obs), action=bm(data.action), reward=bm(reward), discount=bm(1 - done),
      next_observation=bm(data.next_obs),
      extras={"policy_extras": {"raw_action": bm(raw), "log_prob": bm(data.log_prob),
                                "distribution_params": bm(data.dist_params)},
              "state_extras": {"truncation": bm(trunc)}})
  theirs, _ = brax_losses.compute_ppo_loss(
      brax_losses.PPONetworkParams(policy=state.params.policy, value=state.params.value),
      state.normalizer, brax_data, jax.random.PRNGKey(3), ppo.networks,
      entropy_cost=0.01, discounting=0.9, reward_scaling=2.0, gae_lambda=cfg.gae_lambda,
      clipping_epsilon=cfg.clipping_epsilon, normalize_advantage=True,
      vf_coefficient=cfg.vf_coefficient)
  np.testing.assert_allclose(ours, theirs, rtol=1e-5)


def test_conjugate_gradient_known_answer():
  # [[4, 1], [1, 3]] x = [1, 2]  ->  x = [1/11, 7/11]
  a = jnp.array([[4.0, 1.0], [1.0, 3.0]])
  x = jax.jit(lambda b: conjugate_gradient(lambda v: a @ v, b, 10))(jnp.array([1.0, 2.0]))
  np.testing.assert_allclose(x, [1 / 11, 7 / 11], rtol=1e-5)


def _point_nav_batch(optimizer, num_envs=16, seed=0):
  env = make_env("point_nav")
  state = optimizer.init(jax.random.PRNGKey(seed))
  env_state = env.reset(jax.random.split(jax.random.PRNGKey(seed + 1), num_envs))
  _, data = collect(env, lambda o, k: optimizer.act(state, o, k), env_state,
                    jax.random.PRNGKey(seed + 2), 20)
  return state, data


def test_trpo_step_respects_kl_constraint():
  cfg = TRPOConfig(network=SMALL_NET, max_kl=0.01)
  trpo = make_trpo(2, 2, 16, cfg)
  state, data = _point_nav_batch(trpo)
  new, metrics = jax.jit(trpo.update)(state, data, data.true_reward, jax.random.PRNGKey(9))
  dist = trpo.networks.parametric_action_distribution
  apply = lambda p: trpo.networks.policy_network.apply(state.normalizer, p, data.obs)
  kl = float(jnp.mean(gaussian_kl(dist, apply(state.params.policy), apply(new.params.policy))))
  assert 0.0 < kl <= cfg.max_kl * (1 + 1e-4)
  np.testing.assert_allclose(kl, metrics["kl"], rtol=1e-4)
  assert float(metrics["surrogate_gain"]) > 0


def test_policy_uses_the_reward_argument_not_the_true_reward():
  ppo = make_ppo(2, 2, 16, PPOConfig(network=SMALL_NET))
  state, data = _point_nav_batch(ppo)
  update = jax.jit(ppo.update)
  key = jax.random.PRNGKey(4)
  a, _ = update(state, data, data.true_reward, key)
  # Changing true_reward with the reward argument fixed changes nothing ...
  b, _ = update(state, data._replace(true_reward=-data.true_reward), data.true_reward, key)
  # ... while changing the reward argument does.
  c, _ = update(state, data, -data.true_reward, key)
  same = jax.tree.map(lambda x, y: bool(jnp.array_equal(x, y)), a.params, b.params)
  assert all(jax.tree.leaves(same))
  diff = jax.tree.map(lambda x, y: bool(jnp.array_equal(x, y)), a.params, c.params)
  assert not all(jax.tree.leaves(diff))


def test_target_kl_stops_only_the_policy():
  # 2 minibatches x 3 epochs = 6 steps. The first step's KL is already well above 0 (the update
  # refreshes the observation statistics first, and this is the first update), so a tiny target
  # stops every policy step while the value network takes all 6, as without a target (its
  # gradient does not depend on the policy's parameters). A target no step reaches gives the same result as none (to float
  # rounding: the two programs fuse differently).
  cfg = PPOConfig(network=SMALL_NET, num_minibatches=2, num_updates_per_batch=3)
  state, data = _point_nav_batch(make_ppo(2, 2, 16, cfg))
  key = jax.random.PRNGKey(4)
  run = lambda c: jax.jit(make_ppo(2, 2, 16, c).update)(state, data, data.true_reward, key)
  equal = lambda a, b: all(bool(jnp.array_equal(x, y))
                           for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))

  def close(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
      np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)

  free, _ = run(cfg)
  loose, m_loose = run(dataclasses.replace(cfg, target_kl=1e6))
  close(loose.params, free.params)
  assert float(m_loose["policy_steps"]) == 1.0
  tight, m_tight = run(dataclasses.replace(cfg, target_kl=1e-12))
  assert float(m_tight["policy_steps"]) == 0.0
  # With the policy held at the acting parameters every step's KL is the statistics' refresh
  # alone: over each epoch's two equal minibatches its mean is the batch's normalizer_kl.
  assert float(m_tight["normalizer_kl"]) > 1e-3
  np.testing.assert_allclose(m_tight["kl"], m_tight["normalizer_kl"], rtol=1e-4)
  np.testing.assert_allclose(m_loose["normalizer_kl"], m_tight["normalizer_kl"], rtol=1e-6)
  # Without observation statistics nothing but the steps moves the policy.
  plain = dataclasses.replace(cfg, network=dataclasses.replace(SMALL_NET,
                                                               normalize_observations=False))
  p_state, p_data = _point_nav_batch(make_ppo(2, 2, 16, plain))
  _, m_plain = jax.jit(make_ppo(2, 2, 16, plain).update)(p_state, p_data, p_data.true_reward, key)
  assert abs(float(m_plain["normalizer_kl"])) < 1e-9
  assert equal(tight.params.policy, state.params.policy)
  # ... and so are the policy's Adam moments (a fresh state's zeros), while the value's moved.
  mu, mu0 = tight.opt_state[0].mu, state.opt_state[0].mu
  assert equal(mu.policy, mu0.policy) and not equal(mu.value, mu0.value)
  close(tight.params.value, free.params.value)
  with pytest.raises(ValueError, match="target_kl"):
    PPOConfig(target_kl=0.0)


@pytest.mark.parametrize("algo", ["ppo", "trpo"])
def test_fit_value_moves_only_the_value_network(algo):
  # One minibatch, so the first step's loss is the loss on the whole batch (the shuffle of
  # the environments does not change a mean): a known answer for refit_value_loss.
  if algo == "ppo":
    opt = make_ppo(2, 2, 16, PPOConfig(network=SMALL_NET, num_minibatches=1))
  else:
    opt = make_trpo(2, 2, 16, TRPOConfig(network=SMALL_NET, value_minibatches=1))
  state, data = _point_nav_batch(opt)
  # One full update first, so the optimiser's moments are not a fresh state's zeros.
  state, _ = jax.jit(opt.update)(state, data, data.true_reward, jax.random.PRNGKey(3))
  r = data.true_reward
  reward = (r - r.mean()) / r.std() + 1.0             # new targets, as after a reward refit
  fit = jax.jit(opt.fit_value, static_argnums=4)
  new, metrics = fit(state, data, reward, jax.random.PRNGKey(4), 128)
  equal = lambda a, b: all(bool(jnp.array_equal(x, y))
                           for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
  assert equal(new.params.policy, state.params.policy)
  assert not equal(new.params.value, state.params.value)
  assert equal(new.normalizer, state.normalizer)
  if algo == "ppo":
    # The policy's Adam moments too (the value term's gradient on them is zero, but Adam's
    # momentum alone would move them).
    mu, mu0 = new.opt_state[0].mu, state.opt_state[0].mu
    assert equal(mu.policy, mu0.policy) and not equal(mu.value, mu0.value)
    loss = lambda p: value_loss(p, state.normalizer, data, reward, opt.networks,
                                PPOConfig(network=SMALL_NET))
  # The lambda-return targets of the value network before the refit: TRPO regresses on these
  # (its loss is their mean squared error); PPO's value term recomputes them at every step.
  apply = lambda p, o: opt.networks.value_network.apply(state.normalizer, p.value, o)
  vs, _ = gae(data, reward, apply(state.params, data.obs), apply(state.params, data.next_obs[-1]),
              0.97, 0.95)                              # both configs' discounting and lambda
  fixed = lambda p: jnp.mean((apply(p, data.obs) - vs) ** 2)
  if algo == "trpo":
    loss = fixed
  np.testing.assert_allclose(metrics["refit_value_loss"], loss(state.params), rtol=1e-5)
  # Both move V towards the targets (128 steps: 101 to 69 for PPO at its learning rate 3e-4,
  # 102 to 45 for TRPO at 1e-3, on this batch).
  assert float(fixed(new.params)) < 0.8 * float(fixed(state.params))
  fit(state, data, -reward, jax.random.PRNGKey(5), 128)
  assert fit._cache_size() == 1


def _point_nav_trainer(algo, num_iterations):
  from infomax.presets import preset

  pre = preset("point_nav")
  env = make_env("point_nav", **pre.env_overrides)
  rl = RLConfig(num_envs=pre.rl.num_envs, unroll_length=pre.rl.unroll_length,
                num_iterations=num_iterations, algo=algo)
  return env, make_trainer(env, rl, pre.algo_config(algo))


@pytest.mark.parametrize("algo", ["ppo", "trpo"])
def test_learns_point_nav_on_true_reward(algo):
  env, trainer = _point_nav_trainer(algo, 80)
  state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
  state, metrics = jax.jit(trainer.run)(state, jax.random.split(jax.random.PRNGKey(1), 80))
  opt = trainer.optimizer
  ev = jax.jit(lambda s, k: evaluate(env, lambda o, kk: opt.mode(s.policy, o), k, 16))(
      state, jax.random.PRNGKey(2))
  # The start (0, 0) is ||(1.5, -1.5)|| = 2.12 from the goal; a random policy ends about there.
  final = float(ev["final_distance"].mean())
  assert final < 0.5, final
  returns = np.asarray(metrics["episode_return"])
  assert np.nanmean(returns[-10:]) > np.nanmean(returns[:5]) + 30


def test_same_key_same_result_no_recompile():
  env, trainer = _point_nav_trainer("ppo", 3)
  init, run = jax.jit(trainer.init), jax.jit(trainer.run)
  keys = jax.random.split(jax.random.PRNGKey(1), 3)
  s0 = init(jax.random.PRNGKey(0))
  a, ma = run(s0, keys)
  b, mb = run(init(jax.random.PRNGKey(0)), keys)
  c, _ = run(s0, jax.random.split(jax.random.PRNGKey(2), 3))
  assert run._cache_size() == 1 and init._cache_size() == 1
  leaves = lambda s: jax.tree.leaves(s.policy.params)
  assert all(bool(jnp.array_equal(x, y)) for x, y in zip(leaves(a), leaves(b)))
  np.testing.assert_array_equal(ma["policy_loss"], mb["policy_loss"])
  assert not all(bool(jnp.array_equal(x, y)) for x, y in zip(leaves(a), leaves(c)))


@pytest.mark.parametrize("distribution", ["normal", "tanh_normal"])
def test_initial_state_is_not_weak_typed(distribution):
  # A weak-typed initial leaf (Brax's Gaussian std parameter) becomes strong after an update, so
  # a jitted chunk chained on its own output compiled three times (seen: 15 s a chunk on CPU).
  net = NetworkConfig(policy_hidden=(8,), value_hidden=(8,), distribution=distribution)
  ppo = make_ppo(2, 2, 4, PPOConfig(num_minibatches=2, network=net))
  state = jax.jit(ppo.init)(jax.random.PRNGKey(0))
  weak = [jax.tree_util.keystr(p) for p, x in jax.tree_util.tree_leaves_with_path(
      (state.params, state.opt_state)) if x.weak_type]
  assert not weak, weak


def test_min_std_floors_the_tanh_normal_scale():
  from infomax.policy.networks import make_networks

  # softplus(-30) is ~1e-13: the scale is the floor itself, Brax's 1e-3 by default.
  raw = jnp.array([0.0, 0.5, -30.0, -30.0])
  for min_std in (1e-3, 0.05):
    nets = make_networks(3, 2, NetworkConfig(min_std=min_std))
    scale = nets.parametric_action_distribution.create_dist(raw).scale
    np.testing.assert_allclose(scale, [min_std, min_std], rtol=1e-6)
  wide = make_networks(3, 2, NetworkConfig(min_std=0.05)).parametric_action_distribution
  np.testing.assert_allclose(wide.create_dist(jnp.array([0.0, 0.0, 0.0, 0.0])).scale,
                             [np.log(2.0) + 0.05] * 2, rtol=1e-6)
  with pytest.raises(ValueError, match="min_std"):
    NetworkConfig(min_std=0.0)
  with pytest.raises(ValueError, match="min_std"):
    NetworkConfig(min_std=0.05, distribution="normal")


def test_std_scale_multiplies_the_tanh_normal_scale():
  from infomax.policy.networks import make_networks

  # (softplus(raw) + min_std) * std_scale: at raw = 0, (log 2 + 0.05) * 0.4; at raw = -30, the
  # floor 0.05 * 0.4.
  nets = make_networks(3, 2, NetworkConfig(min_std=0.05, std_scale=0.4))
  scale = nets.parametric_action_distribution.create_dist(jnp.array([0.0, 0.0, 0.0, -30.0])).scale
  np.testing.assert_allclose(scale, [(np.log(2.0) + 0.05) * 0.4, 0.05 * 0.4], rtol=1e-6)
  with pytest.raises(ValueError, match="std_scale"):
    NetworkConfig(std_scale=0.0)
  with pytest.raises(ValueError, match="std_scale"):
    NetworkConfig(std_scale=0.5, distribution="normal")


def test_obs_clip_bounds_the_normalised_observation():
  from brax.training.acme import running_statistics
  from infomax.policy.networks import init_params, make_networks, update_normalizer

  # Statistics of a batch with mean 1 and std 2 in every entry: x = 41 is 20 std out; x = 3 is 1.
  batch = jnp.array([[-1.0, -1.0, -1.0], [3.0, 3.0, 3.0]])
  far, near = jnp.array([[41.0, 3.0, 1.0]]), jnp.array([[11.0, 3.0, 1.0]])  # 20 and 5 std out
  outs = {}
  for clip in (None, 5.0):
    cfg = NetworkConfig(policy_hidden=(8,), value_hidden=(8,), obs_clip=clip)
    nets = make_networks(3, 2, cfg)
    params, norm = init_params(nets, 3, jax.random.PRNGKey(0))
    norm = update_normalizer(cfg, norm, batch)
    np.testing.assert_allclose(running_statistics.normalize(far, norm), [[20.0, 1.0, 0.0]],
                               rtol=1e-5)
    outs[clip] = [nets.policy_network.apply(norm, params.policy, x) for x in (far, near)]
  # Clipped at 5 std, 20 std out acts as 5 std out; unclipped it does not.
  np.testing.assert_allclose(outs[5.0][0], outs[5.0][1], rtol=1e-6)
  np.testing.assert_allclose(outs[5.0][1], outs[None][1], rtol=1e-6)
  assert not np.allclose(outs[None][0], outs[None][1])
  with pytest.raises(ValueError, match="obs_clip"):
    NetworkConfig(obs_clip=-1.0)
