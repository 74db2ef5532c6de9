"""Query selection: known answers, fast path vs per-pair autodiff, laws, bounds and point_nav."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from infomax.config import QueryConfig, RewardConfig
from infomax.envs.point_nav import PointNav
from infomax.query import (bald, bald_members, bald_members_segments, bald_segments, cut_segments,
                           ensemble_disagreement, ensemble_disagreement_segments, epig,
                           epig_segments, fit_label_model, fit_log_tie,
                           gather_pairs, gradient_step_kl, info_gain, info_gain_reference,
                           info_gain_segments, info_gain_terms, info_gain_terms_from_noise,
                           info_gain_terms_segments, kl_hessian_diag, label_outcomes,
                           make_query_selector,
                           outcome_log_probs, outcome_scores, pair_indices, perturb,
                           posterior_noise,
                           power_scores, random_scores, return_differences, second_order_kl,
                           select_diverse,
                           select_top,
                           tie_log_likelihood, unrank_pairs)
from infomax.query import mutual_information as MUTUAL_INFORMATION
from infomax.reward import (LEFT, RIGHT, TIE, Dense, MeanField, add, bnn, init_buffer,
                            make_reward_model, preference_log_probs)
from infomax.reward.bnn import inverse_softplus
from infomax.types import Transition

IG_STATIC = ("num_samples", "estimator", "chunk_size")


def _posterior(key, std=0.3, mean_scale=3.0, input_size=3, hidden=(8, 8)):
  """A random posterior: scaled-up initial means (returns far from 0) and scattered sigmas."""
  return _random_posterior(key, jnp.float32(std), jnp.float32(mean_scale), input_size, hidden)


@functools.partial(jax.jit, static_argnums=(3, 4))
def _random_posterior(key, std, mean_scale, input_size, hidden):
  k_mu, k_rho = jax.random.split(key)
  q = bnn.init_mean_field(k_mu, input_size, hidden, 1.0)
  flat, unravel = ravel_pytree(q.rho)
  rho = inverse_softplus(std) + 0.5 * jax.random.normal(k_rho, flat.shape)
  return MeanField(mu=jax.tree.map(lambda m: mean_scale * m, q.mu), rho=unravel(rho))


@functools.partial(jax.jit, static_argnums=(1, 2, 3))
def _pairs(key, n, t=4, d=3):
  return jax.random.normal(key, (n, 2, t, d))


def _rel_err(a, b):
  a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
  return np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-30))


# ---------------------------------------------------------------------------------------------
# Label model


def test_label_model_known_answers():
  # d = 0, psi = 0: softmax(0, 0, 0) = (1/3, 1/3, 1/3).
  np.testing.assert_allclose(jnp.exp(outcome_log_probs(jnp.zeros(()), 0.0)), [1 / 3] * 3,
                             rtol=1e-6)
  # d = 0, psi = log 2: softmax(0, 0, log 2) = (1, 1, 2) / 4.
  np.testing.assert_allclose(jnp.exp(outcome_log_probs(jnp.zeros(()), math.log(2.0))),
                             [0.25, 0.25, 0.5], rtol=1e-6)
  # psi = -inf is Bradley-Terry: d = 2 log 3 -> logits (log 3, -log 3), P(left) = 9 / (9 + 1).
  np.testing.assert_allclose(
      jnp.exp(outcome_log_probs(jnp.asarray(2 * math.log(3.0)), -jnp.inf)), [0.9, 0.1, 0.0],
      rtol=1e-6, atol=1e-7)
  # Scores at psi = -inf: (1 - sigmoid(d), -sigmoid(d), 1/2 - sigmoid(d)) = (0.1, -0.9, -0.4).
  np.testing.assert_allclose(outcome_scores(jnp.asarray(2 * math.log(3.0)), -jnp.inf),
                             [0.1, -0.9, -0.4], rtol=1e-5)
  # At psi = -inf, left/right are the reward model's Bradley-Terry log-probabilities.
  r1, r2 = jnp.array([0.3, -2.0, 5.0]), jnp.array([1.0, 4.0, -1.0])
  np.testing.assert_allclose(outcome_log_probs(r1 - r2, -jnp.inf)[:, :2],
                             preference_log_probs(r1, r2), rtol=1e-6)
  # LEFT, RIGHT, TIE -> one-hot outcomes.
  np.testing.assert_array_equal(label_outcomes(jnp.asarray([LEFT, RIGHT, TIE])), np.eye(3))


def test_outcome_scores_are_derivatives_of_log_probs():
  d = 4.0 * jnp.linspace(-2.0, 2.0, 7)
  scores = jax.jit(outcome_scores)
  jac = jax.jit(jax.vmap(jax.jacfwd(outcome_log_probs), in_axes=(0, None)))
  for psi in (-10.0, -1.0, 0.7):
    np.testing.assert_allclose(scores(d, psi), jac(d, psi), rtol=1e-5, atol=1e-6)


ADD = jax.jit(add)


def _buffer(seg1, seg2, mu):
  n, t, d = seg1.shape
  return ADD(init_buffer(n + 2, t, d), seg1, seg2, jnp.asarray(mu), jnp.ones(n, bool))


def test_fit_label_model_known_answers():
  q = _posterior(jax.random.PRNGKey(0))
  seg = _pairs(jax.random.PRNGKey(1), 4)[:, 0]
  fit = jax.jit(lambda q, buf, k: fit_label_model(q, buf, k, num_samples=4, log_tie_min=-10.0,
                                                 log_tie_max=5.0, num_steps=10, chunk_size=3))
  # Identical segments: d = 0 under every theta, P(tie) = nu / (2 + nu). One tie in four labels
  # (two slots stay empty): nu / (2 + nu) = 1/4 -> nu = 2/3, psi = log(2/3) = -0.405.
  buf = _buffer(seg, seg, [LEFT, LEFT, RIGHT, TIE])
  np.testing.assert_allclose(fit(q, buf, jax.random.PRNGKey(2)).log_tie, math.log(2 / 3),
                             rtol=1e-5)
  # No ties: the likelihood decreases in psi, which ends at the lower bound.
  buf = _buffer(seg, seg[::-1], [LEFT, LEFT, RIGHT, RIGHT])
  np.testing.assert_allclose(fit(q, buf, jax.random.PRNGKey(3)).log_tie, -10.0)
  assert fit._cache_size() == 1


def test_fit_log_tie_matches_grid_search():
  k_d, k_o = jax.random.split(jax.random.PRNGKey(0))
  diffs = 3.0 * jax.random.normal(k_d, (4, 40))
  outcomes = jax.nn.one_hot(jax.random.categorical(k_o, jnp.log(jnp.array([0.4, 0.4, 0.2])),
                                                   shape=(40,)), 3)
  valid = jnp.arange(40) < 35
  psi = jax.jit(lambda *a: fit_log_tie(*a, log_tie_min=-10.0, log_tie_max=5.0, num_steps=20))(
      diffs, outcomes, valid)
  grid = jnp.linspace(-10.0, 5.0, 15001)  # spacing 1e-3
  lik = jax.jit(jax.vmap(tie_log_likelihood, in_axes=(0, None, None, None)))(grid, diffs,
                                                                            outcomes, valid)
  assert abs(float(psi) - float(grid[jnp.argmax(lik)])) < 2e-3
  assert float(tie_log_likelihood(psi, diffs, outcomes, valid)) >= float(jnp.max(lik)) - 1e-4


# ---------------------------------------------------------------------------------------------
# KL pieces


def test_kl_hessian_diag_matches_jax_hessian():
  mu = (Dense(kernel=jnp.array([[0.3], [-1.2]]), bias=jnp.array([0.5])),)
  rho = (Dense(kernel=jnp.array([[0.0], [-2.0]]), bias=jnp.array([1.5])),)
  q = MeanField(mu=mu, rho=rho)
  flat, unravel = ravel_pytree(q)
  hess = jax.jit(jax.hessian(lambda v: bnn.kl_between(unravel(v), q)))(flat)
  diag, _ = ravel_pytree(kl_hessian_diag(q))
  np.testing.assert_allclose(jnp.diag(hess), diag, rtol=1e-5)
  np.testing.assert_allclose(hess - jnp.diag(jnp.diag(hess)), 0.0, atol=1e-5)
  # rho = 0: sigma = log 2, H_mu = 1 / log(2)^2 = 2.0814, H_rho = 2 (1/2)^2 / log(2)^2 = 1.0407.
  h = kl_hessian_diag(q)
  np.testing.assert_allclose(h.mu[0].kernel[0, 0], 1 / math.log(2) ** 2, rtol=1e-6)
  np.testing.assert_allclose(h.rho[0].kernel[0, 0], 0.5 / math.log(2) ** 2, rtol=1e-6)


@jax.jit
def _random_grad(q, key):
  flat, unravel = ravel_pytree(q)
  return unravel(jax.random.normal(key, flat.shape))


def test_gradient_step_kl_is_the_closed_form_kl():
  q = _posterior(jax.random.PRNGKey(0))
  g = _random_grad(q, jax.random.PRNGKey(1))
  # A large step, where forming phi' and bnn.kl_between loses nothing to rounding.
  stepped = jax.tree.map(lambda p, gg: p + 0.5 * gg, q, g)
  kl = jax.jit(gradient_step_kl)
  np.testing.assert_allclose(kl(q, g, 0.5), jax.jit(bnn.kl_between)(stepped, q), rtol=1e-4)
  # A tiny step, against the same formula in float64.
  lam = 1e-4
  mu, rho = (np.concatenate([np.ravel(np.asarray(x, np.float64)) for x in jax.tree.leaves(t)])
             for t in (q.mu, q.rho))
  g_mu, g_rho = (np.concatenate([np.ravel(np.asarray(x, np.float64)) for x in jax.tree.leaves(t)])
                 for t in (g.mu, g.rho))
  s, s2 = np.logaddexp(0, rho), np.logaddexp(0, rho + lam * g_rho)
  kl64 = np.sum(np.log(s / s2) + (s2**2 + (lam * g_mu) ** 2) / (2 * s**2) - 0.5)
  np.testing.assert_allclose(kl(q, g, lam), kl64, rtol=1e-5)


def test_second_order_kl_is_the_kl_of_the_newton_step_to_second_order():
  q = _posterior(jax.random.PRNGKey(0))
  g = _random_grad(q, jax.random.PRNGKey(1))
  h = kl_hessian_diag(q)
  newton = jax.tree.map(lambda gg, hh: gg / hh, g, h)  # H^-1 g
  # The exact KL of delta = lambda H^-1 g is 1/2 lambda^2 g^T H^-1 g + O(lambda^3): the ratio
  # tends to 1 linearly in lambda.
  ratio = jax.jit(jax.vmap(lambda lam: gradient_step_kl(q, newton, lam)
                           / second_order_kl(q, g, lam)))(jnp.array([1e-2, 1e-3]))
  errors = np.abs(np.asarray(ratio) - 1.0)
  assert errors[1] < 2e-2
  assert errors[1] < errors[0] / 3


def test_posterior_noise_shapes_and_laws():
  q = _posterior(jax.random.PRNGKey(0))
  draw = jax.jit(posterior_noise, static_argnums=2)
  eps = draw(q, jax.random.PRNGKey(5), 3)
  for e, m in zip(jax.tree.leaves(eps), jax.tree.leaves(q.mu)):
    assert e.shape == (3,) + m.shape
  flat = np.concatenate([np.ravel(e) for e in jax.tree.leaves(eps)])
  assert abs(flat.mean()) < 0.15 and abs(flat.std() - 1.0) < 0.15  # 339 standard normals
  assert len(np.unique(flat)) == flat.size  # no leaf reuses another's noise
  for a, b in zip(jax.tree.leaves(eps), jax.tree.leaves(draw(q, jax.random.PRNGKey(5), 3))):
    np.testing.assert_array_equal(a, b)
  thetas = perturb(q, eps)
  np.testing.assert_allclose(thetas[0].kernel, q.mu[0].kernel + jax.nn.softplus(q.rho[0].kernel)
                             * eps[0].kernel, rtol=1e-6)


# ---------------------------------------------------------------------------------------------
# Information gain


def _tiny_posterior():
  # r(x) = c relu(a x + b1) + b2 with a = 1, c = b1 = b2 = 0 and sigma = 1/2 on every parameter.
  mu = (Dense(kernel=jnp.array([[1.0]]), bias=jnp.array([0.0])),
        Dense(kernel=jnp.array([[0.0]]), bias=jnp.array([0.0])))
  rho = jax.tree.map(lambda m: jnp.full_like(m, inverse_softplus(0.5)), mu)
  return MeanField(mu=mu, rho=rho)


def test_info_gain_known_answer_on_a_tiny_posterior():
  q = _tiny_posterior()
  eps = jax.tree.map(lambda m: jnp.zeros((1,) + m.shape), q.mu)  # S = 1, theta = mu
  pair = jnp.array([[[[1.0]], [[0.0]]]])  # [N=1, 2, T=1, D=1]: sigma^1 = (1), sigma^2 = (0)
  terms_fn = jax.jit(info_gain_terms_from_noise, static_argnames=("estimator", "chunk_size"))
  # d = c relu(a) - c relu(0) = 0, so with psi = -inf p = (1/2, 1/2, 0) and the scores are
  # c_mu = (1/2, -1/2, 0). The only nonzero gradient of d is dd/dc = relu(1) - relu(0) = 1 (the
  # others carry a factor c = 0; b2 cancels), and eps = 0 zeroes every rho-gradient.
  # second_order, lambda = 1: KL_left = 1/2 sigma_c^2 (1/2)^2 = 1/2 * 1/4 * 1/4 = 1/32, the same
  # for right, 0 for tie; IG = 1/2 * 1/32 + 1/2 * 1/32 = 1/32.
  terms = terms_fn(q, eps, pair, -jnp.inf, step_size=1.0)
  np.testing.assert_allclose(terms.probs[0], [0.5, 0.5, 0.0], atol=1e-7)
  np.testing.assert_allclose(terms.kls[0], [1 / 32, 1 / 32, 0.0], rtol=1e-6, atol=1e-9)
  # exact, lambda = 1: delta mu_c = 1/2, KL = (1/2)^2 / (2 sigma_c^2) = 1/4 / (1/2) = 1/2.
  terms = terms_fn(q, eps, pair, -jnp.inf, step_size=1.0, estimator="exact")
  np.testing.assert_allclose(terms.kls[0], [0.5, 0.5, 0.0], rtol=1e-6, atol=1e-9)
  # exact with lambda = sigma^2 = 1/4 is the Newton step when only mu moves: 1/32 again.
  terms = terms_fn(q, eps, pair, -jnp.inf, step_size=0.25, estimator="exact")
  np.testing.assert_allclose(terms.kls[0], [1 / 32, 1 / 32, 0.0], rtol=1e-6, atol=1e-9)
  assert terms_fn._cache_size() == 2  # lambda is traced: one program per estimator


# The jitted functions under test, shared by the tests below (which use the same shapes:
# N = 6 pairs of T = 4 steps, D = 3, S = 4, chunks of 4: one scanned chunk and a padded one).
INFO_GAIN = jax.jit(info_gain, static_argnames=IG_STATIC)
TERMS = jax.jit(info_gain_terms, static_argnames=IG_STATIC)
REFERENCE = jax.jit(info_gain_reference, static_argnames=IG_STATIC[:2])
BALD = jax.jit(bald, static_argnames=("num_samples", "chunk_size"))
ESTIMATORS = [("second_order", 1.0), ("exact", 0.05)]


@pytest.mark.parametrize("estimator,step_size", ESTIMATORS)
def test_fast_info_gain_equals_per_pair_reference(estimator, step_size):
  cache_sizes = []
  for seed in range(2):
    k_q, k_p, k_s = jax.random.split(jax.random.PRNGKey(seed), 3)
    q, pairs, psi = _posterior(k_q), _pairs(k_p, 6), jnp.float32(math.log(0.5))
    terms = TERMS(q, pairs, k_s, psi, num_samples=4, step_size=step_size, estimator=estimator,
                  chunk_size=4)
    ig = jnp.sum(terms.probs * terms.kls, -1)
    expected = [REFERENCE(q, pairs[i], k_s, psi, num_samples=4, step_size=step_size,
                          estimator=estimator) for i in range(6)]
    assert _rel_err(ig, expected) < 1e-5
    assert np.min(np.asarray(ig)) > 0.0
    cache_sizes.append((TERMS._cache_size(), REFERENCE._cache_size()))
  assert cache_sizes[1] == cache_sizes[0]  # new data and keys, no recompilation


@pytest.mark.parametrize("estimator,step_size", ESTIMATORS)
def test_info_gain_nonnegative_and_zero_for_identical_segments(estimator, step_size):
  k_q, k_p, k_s = jax.random.split(jax.random.PRNGKey(7), 3)
  q, pairs, psi = _posterior(k_q), _pairs(k_p, 6), jnp.float32(0.0)
  pairs = pairs.at[3:, 1].set(pairs[3:, 0])  # the last three pairs compare a segment with itself
  terms = TERMS(q, pairs, k_s, psi, num_samples=4, step_size=step_size, estimator=estimator,
                chunk_size=4)
  ig = jnp.sum(terms.probs * terms.kls, -1)
  np.testing.assert_allclose(jnp.sum(terms.probs, -1), 1.0, rtol=1e-6)
  assert np.all(np.asarray(terms.kls) >= 0.0)
  assert np.all(np.asarray(ig[:3]) > 1e-3)
  # d = 0 under every theta, so grad d = 0 (up to float32 rounding of the two equal sums).
  assert np.all(np.asarray(ig[3:]) < 1e-9 * np.asarray(ig[:3]).min())
  mi = BALD(q, pairs, k_s, psi, num_samples=4, chunk_size=4)
  assert np.all(np.asarray(mi[3:]) < 1e-6) and np.all(np.asarray(mi[:3]) > 1e-3)


# Scores from shared segments: m = 5 segments of T = 4 steps, D = 3, and 6 of their 10 pairs in
# a random order, half of them flipped (j, i); S = 4; chunks of 4, which divide neither m nor N
# (and the same N, S and chunks as above: the gathered-pair scorers are compiled once).
SEG_STATIC = IG_STATIC + ("method",)
SEG_TERMS = jax.jit(info_gain_terms_segments, static_argnames=SEG_STATIC)
SEG_INFO_GAIN = jax.jit(info_gain_segments, static_argnames=SEG_STATIC)
SEG_BALD = jax.jit(bald_segments, static_argnames=("num_samples", "chunk_size"))
# (estimator, step size, method): second_order by its Gram matrix (the default) and by gathering
# G[i] - G[j]; exact, which always gathers, with the default method.
SEG_CASES = [("second_order", 1.0, "gram"), ("second_order", 1.0, "gather"),
             ("exact", 0.05, "gram")]


@functools.partial(jax.jit, static_argnums=(1, 2, 3, 4))
def _segments_and_index(key, m=5, n=6, t=4, d=3):
  k_seg, k_idx, k_flip = jax.random.split(key, 3)
  index = pair_indices(k_idx, m, n)
  flip = jax.random.bernoulli(k_flip, 0.5, (n, 1))
  return jax.random.normal(k_seg, (m, t, d)), jnp.where(flip, index[:, ::-1], index)


@pytest.mark.parametrize("estimator,step_size,method", SEG_CASES)
def test_info_gain_from_segments_equals_info_gain_on_gathered_pairs(estimator, step_size, method):
  cache_sizes = []
  for seed in range(2):
    k_q, k_data, k_s = jax.random.split(jax.random.PRNGKey(20 + seed), 3)
    (segments, index), psi = _segments_and_index(k_data), jnp.float32(math.log(0.5))
    q = _posterior(k_q)
    kw = dict(num_samples=4, step_size=step_size, estimator=estimator, chunk_size=4)
    # Random segments, then segments alike up to 0.3 N(0, 1): their gradients share a large
    # common part, which an uncentred Gram matrix would cancel in K_ii + K_jj - K_ij - K_ji
    # (1.3e-5 and 1.5e-4 relative on these two posteriors). Centred, the Gram path is as close
    # as gathering G[i] - G[j] is (8e-6 at worst here, both paths: the rounding of differences
    # of alike gradients).
    for data in (segments, 2.0 + 0.3 * segments):
      terms = SEG_TERMS(q, data, index, k_s, psi, method=method, **kw)
      pairs = gather_pairs(data, index)
      expected = TERMS(q, pairs, k_s, psi, **kw)
      assert _rel_err(terms.probs, expected.probs) < 1e-5
      assert _rel_err(terms.kls, expected.kls) < 1e-5
      ig = jnp.sum(terms.probs * terms.kls, -1)
      assert np.min(np.asarray(ig)) > 0.0
      oracle = [REFERENCE(q, pairs[n], k_s, psi, num_samples=4, step_size=step_size,
                          estimator=estimator) for n in range(index.shape[0])]
      assert _rel_err(ig, oracle) < 1e-5
    cache_sizes.append(SEG_TERMS._cache_size())
  assert cache_sizes[1] == cache_sizes[0]  # new data, keys and posterior, no recompilation


def test_info_gain_from_segments_rejects_an_unknown_method():
  (segments, index), psi = _segments_and_index(jax.random.PRNGKey(0)), jnp.float32(0.0)
  with pytest.raises(ValueError, match="^method='dense'"):
    info_gain_segments(_posterior(jax.random.PRNGKey(1)), segments, index, jax.random.PRNGKey(2),
                       psi, num_samples=4, step_size=1.0, method="dense")


def test_bald_and_disagreement_from_segments_equal_them_on_gathered_pairs():
  cache_sizes = []
  for seed in range(2):
    k_q, k_data, k_s, k_members = jax.random.split(jax.random.PRNGKey(30 + seed), 4)
    (segments, index), psi = _segments_and_index(k_data), jnp.float32(0.0)
    q = _posterior(k_q, std=1.0)
    pairs = gather_pairs(segments, index)
    mi = SEG_BALD(q, segments, index, k_s, psi, num_samples=4, chunk_size=4)
    assert _rel_err(mi, BALD(q, pairs, k_s, psi, num_samples=4, chunk_size=4)) < 1e-5
    assert np.min(np.asarray(mi)) > 0.0
    cache_sizes.append(SEG_BALD._cache_size())
    members = perturb(q, posterior_noise(q, k_members, 3))  # K = 3 networks, leaves [3, ...]
    np.testing.assert_allclose(ensemble_disagreement_segments(members, segments, index, 4),
                               ensemble_disagreement(members, pairs, 4), rtol=1e-5)
  assert cache_sizes[1] == cache_sizes[0]


@pytest.mark.parametrize("estimator,step_size,method", SEG_CASES)
def test_segment_scores_are_zero_for_identical_segments(estimator, step_size, method):
  k_q, k_data, k_s = jax.random.split(jax.random.PRNGKey(40), 3)
  (segments, _), psi = _segments_and_index(k_data), jnp.float32(0.0)
  q = _posterior(k_q)
  segments = segments.at[4].set(segments[1])  # segment 4 is a copy of segment 1
  # Pair 0 is a segment with itself, pair 1 the copies, the rest distinct segments.
  index = jnp.array([[3, 3], [1, 4], [0, 1], [2, 4], [3, 0], [1, 2]], jnp.int32)
  ig = np.asarray(SEG_INFO_GAIN(q, segments, index, k_s, psi, num_samples=4,
                                step_size=step_size, estimator=estimator, chunk_size=4,
                                method=method))
  # (i, i): d = R[i] - R[i] = 0 and grad d = G[i] - G[i] = 0 exactly, so every KL is 0; the Gram
  # path's M = (K_ii + K_ii) - (K_ii + K_ii) = 0 exactly as well.
  assert ig[0] == 0.0
  # The copies: d = 0 and grad d = 0 (or M = 0) up to float32 rounding of equal computations.
  assert ig[1] < 1e-9 * ig[2:].min() and ig[2:].min() > 1e-3
  mi = np.asarray(SEG_BALD(q, segments, index, k_s, psi, num_samples=4, chunk_size=4))
  assert np.all(mi[:2] < 1e-6) and mi[2:].min() > 1e-3


def test_info_gain_laws():
  k_q, k_p = jax.random.split(jax.random.PRNGKey(0))
  q, pairs, psi = _posterior(k_q), _pairs(k_p, 6), jnp.float32(-10.0)

  def score(k, chunk=4):
    return INFO_GAIN(q, pairs, k, psi, num_samples=4, step_size=1.0, chunk_size=chunk)

  keys = jax.random.split(jax.random.PRNGKey(1), 3)
  # Same key, same output; chunking (a chunk of 4 and a padded one, or one of 6) changes nothing.
  np.testing.assert_array_equal(score(keys[0]), score(keys[0]))
  np.testing.assert_allclose(score(keys[0]), score(keys[0], 6), rtol=1e-6)
  # vmap over keys = one call per key.
  batched = jax.vmap(score)(keys)
  for i in range(3):
    np.testing.assert_allclose(batched[i], score(keys[i]), rtol=1e-6)
  assert not np.allclose(batched[0], batched[1])  # the samples do depend on the key
  # Shapes at the scale of the benchmark, without running it.
  shape = jax.eval_shape(
      lambda p: info_gain(q, p, keys[0], psi, num_samples=8, step_size=1.0, chunk_size=1024),
      jax.ShapeDtypeStruct((100_000, 2, 50, 3), jnp.float32))
  assert shape.shape == (100_000,) and shape.dtype == jnp.float32


def test_info_gain_memory_is_bounded_by_the_chunk():
  q = _posterior(jax.random.PRNGKey(0))
  n, s = 4096, 4
  num_phi = 2 * sum(leaf.size for leaf in jax.tree.leaves(q.mu))
  pairs = jax.ShapeDtypeStruct((n, 2, 4, 3), jnp.float32)

  def temp_bytes(chunk):
    fn = jax.jit(lambda p, k: info_gain(q, p, k, -10.0, num_samples=s, step_size=1.0,
                                        chunk_size=chunk))
    return fn.lower(pairs, jax.random.PRNGKey(0)).compile().memory_analysis().temp_size_in_bytes

  # Chunks of 64 pairs stay below one [N, |phi|] float32 array; all N at once would not.
  assert temp_bytes(64) < n * num_phi * 4
  assert temp_bytes(n) > n * num_phi * 4


def test_second_order_info_gain_matches_bald_for_a_narrow_posterior():
  # To first order in the posterior variance v of d, BALD = 1/2 v F(d) with F the Fisher
  # information of the label, and the second-order KL with lambda = 1 is
  # sum_mu p_mu 1/2 c_mu^2 v = 1/2 v F: the one-step KL approximates the mutual information.
  k_q, k_p, k_s = jax.random.split(jax.random.PRNGKey(0), 3)
  q = _posterior(k_q, std=0.003)
  q = q._replace(rho=jax.tree.map(lambda r: jnp.full_like(r, inverse_softplus(0.003)), q.rho))
  pairs = _pairs(k_p, 6)
  for psi in (-10.0, 0.0):
    ig = INFO_GAIN(q, pairs, k_s, jnp.float32(psi), num_samples=1024, step_size=1.0)
    mi = BALD(q, pairs, k_s, jnp.float32(psi), num_samples=1024)
    np.testing.assert_allclose(ig / mi, 1.0, atol=0.1)


# ---------------------------------------------------------------------------------------------
# BALD and baselines


def test_mutual_information_known_answers():
  mutual_information = jax.jit(MUTUAL_INFORMATION)
  certain = jnp.log(jnp.eye(3))  # sample s is sure of outcome s
  # Two samples sure of different outcomes: H[(1/2, 1/2, 0)] - 0 = log 2.
  np.testing.assert_allclose(mutual_information(certain[:2]), math.log(2), rtol=1e-6)
  # Three: H[(1/3, 1/3, 1/3)] = log 3, the maximum.
  np.testing.assert_allclose(mutual_information(certain), math.log(3), rtol=1e-6)
  # Samples that agree carry no information about theta.
  same = jnp.log(jnp.array([[0.2, 0.3, 0.5]] * 4))
  np.testing.assert_allclose(mutual_information(same), 0.0, atol=1e-6)


def test_bald_is_between_zero_and_log3():
  k_q, k_p, k_s = jax.random.split(jax.random.PRNGKey(0), 3)
  q = _posterior(k_q, std=1.0)  # wide: samples disagree, BALD far from 0
  pairs = _pairs(k_p, 64)
  sizes = []
  for psi in (-10.0, 0.0, 2.0):
    mi = np.asarray(BALD(q, pairs, k_s, jnp.float32(psi), num_samples=4, chunk_size=16))
    assert np.all(mi >= -1e-6) and np.all(mi <= math.log(3) + 1e-6)
    assert mi.max() > 0.2
    sizes.append(BALD._cache_size())
  assert sizes[0] == sizes[2]  # no recompilation for a new psi


def test_ensemble_disagreement_known_answer():
  # r_k(x) = w_k relu(x): with sigma^1 = (1), sigma^2 = (0), d_k = w_k. w = (0, log 3) gives
  # P = (1/2, 3/4), mean 5/8, variance ((1/8)^2 + (1/8)^2) / 2 = 1/64.
  members = (Dense(kernel=jnp.ones((2, 1, 1)), bias=jnp.zeros((2, 1))),
             Dense(kernel=jnp.array([0.0, math.log(3)]).reshape(2, 1, 1), bias=jnp.zeros((2, 1))))
  pair = jnp.array([[[[1.0]], [[0.0]]]])
  np.testing.assert_allclose(ensemble_disagreement(members, pair), [1 / 64], rtol=1e-5)
  # Identical members never disagree.
  same = jax.tree.map(lambda x: jnp.stack([x[1], x[1]]), members)
  np.testing.assert_allclose(ensemble_disagreement(same, pair), [0.0], atol=1e-12)


def _particle_update_info_gain(d, log_tie):
  """Slow reference: E_mu KL(w'(mu) || w) for equally weighted members with return differences d
  [K], w'_k(mu) = p(mu | d_k) / sum_j p(mu | d_j), written out over outcomes and members."""
  p = np.exp(np.asarray(outcome_log_probs(jnp.asarray(d), jnp.float32(log_tie)), np.float64))
  k = len(d)
  total = 0.0
  for mu in range(3):
    p_mu = p[:, mu].mean()
    w_new = p[:, mu] / (k * p_mu)
    total += p_mu * sum(w * math.log(w * k) for w in w_new if w > 0)
  return total


def test_bald_members_is_the_expected_information_gain_of_the_particle_posterior():
  # Known answer, by hand: members with d = (0, log 3) and no ties have P(left) = (1/2, 3/4).
  # p(left) = 5/8 moves the weights to (2/5, 3/5), KL = 0.4 ln 0.8 + 0.6 ln 1.2 = 0.020136;
  # p(right) = 3/8 to (2/3, 1/3), KL = 2/3 ln 4/3 + 1/3 ln 2/3 = 0.056633; the expectation is
  # 5/8 0.020136 + 3/8 0.056633 = 0.033822 = H(5/8) - (H(1/2) + H(3/4)) / 2.
  members = (Dense(kernel=jnp.ones((2, 1, 1)), bias=jnp.zeros((2, 1))),
             Dense(kernel=jnp.array([0.0, math.log(3)]).reshape(2, 1, 1), bias=jnp.zeros((2, 1))))
  pair = jnp.array([[[[1.0]], [[0.0]]]])
  np.testing.assert_allclose(bald_members(members, pair, jnp.float32(-30.0)), [0.033822],
                             rtol=1e-4)
  # Against the slow reference, with ties, for K = 5 members of a random network.
  k_q, k_data, k_m = jax.random.split(jax.random.PRNGKey(50), 3)
  (segments, index), q = _segments_and_index(k_data), _posterior(k_q, std=1.0)
  members = perturb(q, posterior_noise(q, k_m, 5))
  pairs = gather_pairs(segments, index)
  for psi in (-2.0, 0.5):
    mi = np.asarray(bald_members(members, pairs, jnp.float32(psi), chunk_size=4))
    diffs = np.asarray(return_differences(members, pairs))  # [K, N]
    ref = [_particle_update_info_gain(diffs[:, n], psi) for n in range(pairs.shape[0])]
    np.testing.assert_allclose(mi, ref, rtol=1e-4, atol=1e-7)
    assert mi.max() > 0.05 and np.all(mi <= math.log(3) + 1e-6)
    np.testing.assert_allclose(
        bald_members_segments(members, segments, index, jnp.float32(psi), chunk_size=4), mi,
        rtol=1e-5, atol=1e-7)
  # Identical members: nothing to learn about which one is right.
  same = jax.tree.map(lambda x: jnp.broadcast_to(x[0], x.shape), members)
  np.testing.assert_allclose(bald_members(same, pairs, jnp.float32(0.0)), 0.0, atol=1e-6)


EPIG = jax.jit(epig, static_argnames=("num_targets", "chunk_size"))
SEG_EPIG = jax.jit(epig_segments, static_argnames=("num_targets", "chunk_size"))


def test_epig_known_answer():
  # Members with d = (0, log 3) and no ties: P(left) = (1/2, 3/4). With the pair as its own
  # target, p(mu, mu*) = 1/2 (p_1(mu) p_1(mu*) + p_2(mu) p_2(mu*)): LL 0.40625, LR = RL 0.21875,
  # RR 0.15625, against the product of the marginals (5/8, 3/8): 0.390625, 0.234375, 0.140625.
  # I = 0.40625 ln(0.40625/0.390625) + 2 0.21875 ln(0.21875/0.234375)
  #     + 0.15625 ln(0.15625/0.140625) = 0.0022116.
  members = (Dense(kernel=jnp.ones((2, 1, 1)), bias=jnp.zeros((2, 1))),
             Dense(kernel=jnp.array([0.0, math.log(3)]).reshape(2, 1, 1), bias=jnp.zeros((2, 1))))
  pair = jnp.array([[[[1.0]], [[0.0]]]])
  np.testing.assert_allclose(EPIG(members, pair, jax.random.PRNGKey(0), jnp.float32(-30.0),
                                  num_targets=4), [0.0022116], rtol=1e-4)


def test_epig_from_segments_equals_pairs_and_is_bounded_by_bald():
  sizes = []
  for seed in range(2):
    k_q, k_data, k_m, k_t = jax.random.split(jax.random.PRNGKey(60 + seed), 4)
    (segments, index), q = _segments_and_index(k_data), _posterior(k_q, std=1.0)
    members = perturb(q, posterior_noise(q, k_m, 6))
    pairs = gather_pairs(segments, index)
    psi = jnp.float32(-1.0)
    scores = np.asarray(SEG_EPIG(members, segments, index, k_t, psi, num_targets=4,
                                 chunk_size=4))
    np.testing.assert_allclose(scores, EPIG(members, pairs, k_t, psi, num_targets=4,
                                            chunk_size=4), rtol=1e-5, atol=1e-8)
    # Data processing: the label tells no more about the targets' labels than about theta.
    mi = np.asarray(bald_members(members, pairs, psi))
    assert np.all(scores >= -1e-7) and np.all(scores <= mi + 1e-6), (scores, mi)
    assert scores.max() > 1e-3
    sizes.append(SEG_EPIG._cache_size())
  assert sizes[0] == sizes[1]


def test_random_scores():
  a = random_scores(jax.random.PRNGKey(0), 1000)
  np.testing.assert_array_equal(a, random_scores(jax.random.PRNGKey(0), 1000))
  assert 0.0 <= float(a.min()) and float(a.max()) < 1.0
  assert abs(float(a.mean()) - 0.5) < 0.05
  assert not np.allclose(a, random_scores(jax.random.PRNGKey(1), 1000))


# ---------------------------------------------------------------------------------------------
# Candidates and selection


def test_unrank_pairs_matches_triu_order():
  unrank = jax.jit(unrank_pairs, static_argnums=1)
  i, j = np.triu_indices(7, 1)
  np.testing.assert_array_equal(unrank(jnp.arange(21), 7), np.stack([i, j], -1))
  # At the largest m, ranks near the top of int32: rank k = offset(i) + (j - i - 1).
  m = 46340
  total = m * (m - 1) // 2
  ranks = np.concatenate([[0, 1, m - 2, m - 1, total - 2, total - 1],
                          np.random.default_rng(0).integers(0, total, 2000)])
  ij = np.asarray(unrank(jnp.asarray(ranks, jnp.int32), m), np.int64)
  assert np.all(ij[:, 0] < ij[:, 1]) and np.all(ij[:, 1] < m)
  np.testing.assert_array_equal(ij[:, 0] * (2 * m - ij[:, 0] - 1) // 2 + ij[:, 1] - ij[:, 0] - 1,
                                ranks)


def test_pair_indices():
  pairs = jax.jit(pair_indices, static_argnums=(1, 2))
  np.testing.assert_array_equal(pairs(None, 4, None), [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3],
                                                       [2, 3]])
  sub = np.asarray(pairs(jax.random.PRNGKey(0), 30, 200))
  assert sub.shape == (200, 2) and np.all(sub[:, 0] < sub[:, 1]) and sub.max() < 30
  assert len({tuple(p) for p in sub}) == 200  # distinct pairs
  with pytest.raises(ValueError, match="num_pairs"):
    pair_indices(jax.random.PRNGKey(0), 4, 7)


def test_select_top_known_answer():
  pairs = jnp.array([[0, 1], [1, 0], [2, 2], [1, 2], [0, 2]])
  scores = jnp.array([0.5, 0.9, 5.0, 0.7, jnp.nan])
  # (2, 2) is a self-pair and the NaN is never chosen; (0, 1) and (1, 0) are one pair, which
  # competes with its best score 0.9. Left: 0.9 (index 1), 0.7 (index 3); the third is padding.
  index, valid = jax.jit(select_top, static_argnums=2)(scores, pairs, 3)
  np.testing.assert_array_equal(index[:2], [1, 3])
  np.testing.assert_array_equal(valid, [True, True, False])


def test_mix_random_known_answers():
  from infomax.query.candidates import mix_random

  # All 6 pairs of 4 segments, and (1, 0) again: the mirror of (0, 1).
  pairs = jnp.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3], [1, 0]])
  index, valid = jnp.array([5, 0, 3, 1]), jnp.ones(4, bool)
  mix = jax.jit(mix_random, static_argnums=4)
  # share 1/2: slots scheme, random, scheme, random; the scheme's 5 and 0 keep their order, and
  # the random slots take the two pairs left, 2 and 4 (6 is 0's mirror, so never).
  for k in range(6):
    got, ok = mix(index, valid, pairs, jax.random.PRNGKey(k), 0.5)
    got = np.asarray(got)
    assert got[0] == 5 and got[2] == 0 and sorted(got[1::2]) == [2, 4] and bool(ok.all())
  # share 1/4: only the last of 4 slots is random: floor(4 / 4) = 1 > floor(3 / 4) = 0.
  got, _ = mix(index, valid, pairs, jax.random.PRNGKey(0), 0.25)
  np.testing.assert_array_equal(np.asarray(got)[:3], [5, 0, 3])
  assert int(got[3]) in (2, 4)
  # Fewer pairs left than random slots: the extra slot is marked invalid.
  got, ok = mix(jnp.array([5, 0, 3, 1, 2]), jnp.ones(5, bool), pairs, jax.random.PRNGKey(0), 0.5)
  np.testing.assert_array_equal(np.asarray(ok), [True, True, True, False, True])
  assert int(got[1]) == 4


def test_select_diverse_known_answers_and_penalty_one_is_top():
  pairs = jnp.array([[0, 1], [0, 2], [2, 3], [1, 3]])
  scores = jnp.array([1.0, 0.9, 0.5, 0.4])
  pick = jax.jit(select_diverse, static_argnums=(2, 3))
  # After (0, 1): (0, 2) shares segment 0 and (1, 3) segment 1. Penalty 0.5: 0.45 and 0.2
  # against 0.5 for the fresh (2, 3), which wins; then (0, 2) shares 0 and 2: 0.9 * 0.25 = 0.225
  # against (1, 3) sharing 1 and 3: 0.4 * 0.25 = 0.1.
  index, valid = pick(scores, pairs, 3, 4, 0.5)
  np.testing.assert_array_equal(index, [0, 2, 1])
  assert bool(valid.all())
  # Penalty 0.6: (0, 2) at 0.54 beats (2, 3) at 0.5, as plain top-t would take it.
  np.testing.assert_array_equal(pick(scores, pairs, 2, 4, 0.6)[0], [0, 1])
  # Penalty 1 is select_top, also on random scores with repeats, self-pairs and padding.
  k1, k2 = jax.random.split(jax.random.PRNGKey(0))
  pairs = jax.random.randint(k1, (40, 2), 0, 6)
  scores = jax.random.uniform(k2, (40,))
  top = select_top(scores, pairs, 12)
  div = pick(scores, pairs, 12, 6, 1.0)
  np.testing.assert_array_equal(div[1], top[1])
  np.testing.assert_array_equal(np.asarray(div[0])[np.asarray(div[1])],
                                np.asarray(top[0])[np.asarray(top[1])])
  assert pick._cache_size() == 3


def test_power_scores_draw_in_proportion_to_score_to_the_beta():
  draw = jax.jit(jax.vmap(lambda k, s, beta: jnp.argmax(power_scores(s, k, beta)),
                          in_axes=(0, None, None)))
  keys = jax.random.split(jax.random.PRNGKey(0), 6000)
  scores = jnp.array([1.0, 2.0, 3.0, 0.0])
  for beta, probs in ((1.0, [1 / 6, 2 / 6, 3 / 6, 0]), (2.0, [1 / 14, 4 / 14, 9 / 14, 0])):
    freq = np.bincount(np.asarray(draw(keys, scores, beta)), minlength=4) / len(keys)
    np.testing.assert_allclose(freq, probs, atol=0.02)  # binomial std <= 0.0065
    assert freq[3] == 0.0  # a zero score is never drawn while a positive one is left
  # A large beta is the plain top t; the draw is a function of the key.
  pairs = jnp.array([[0, 1], [0, 2], [1, 2], [2, 3], [1, 3]])
  s = jnp.array([0.5, 0.9, 0.1, 0.7, 0.3])
  np.testing.assert_array_equal(
      select_top(power_scores(s, jax.random.PRNGKey(1), 1e3), pairs, 3)[0],
      select_top(s, pairs, 3)[0])
  np.testing.assert_array_equal(power_scores(s, jax.random.PRNGKey(2), 1.0),
                                power_scores(s, jax.random.PRNGKey(2), 1.0))


def test_power_batches_of_random_scores_are_uniform_subsets():
  # experiments/README.md's null control (random against random with power_beta=1, other draws
  # of the same distribution) rests on this: the top t of beta log u + g, u ~ U[0, 1) and g
  # Gumbel, all iid, is a uniformly random t-subset. Every pair is picked with prob t / N.
  n, t = 10, 3
  pairs = jnp.stack([jnp.arange(n), (jnp.arange(n) + 1) % n], axis=1)   # n distinct pairs
  pick = jax.jit(jax.vmap(lambda k: select_top(
      power_scores(random_scores(jax.random.fold_in(k, 0), n), jax.random.fold_in(k, 1), 1.0),
      pairs, t)[0]))
  chosen = np.asarray(pick(jax.random.split(jax.random.PRNGKey(3), 8000)))
  freq = np.bincount(chosen.ravel(), minlength=n) / len(chosen)
  np.testing.assert_allclose(freq, t / n, atol=0.02)   # binomial std 0.005
  assert all(len(set(row)) == t for row in chosen[:100])


def _rollout(t, b, done):
  steps = jnp.arange(t, dtype=jnp.float32)[:, None] * jnp.ones((1, b))
  envs = jnp.arange(b, dtype=jnp.float32)[None, :] * jnp.ones((t, 1))
  obs = jnp.stack([steps, envs], -1)  # obs = (step, env)
  z = jnp.zeros((t, b))
  return Transition(obs=obs, action=-obs[..., :1], raw_action=-obs[..., :1], log_prob=z,
                    dist_params=z[..., None], true_reward=10 * steps + envs, done=done,
                    truncation=z, next_obs=obs, episode_return=z, metrics={})


def test_cut_segments_stay_inside_episodes():
  # T_roll = 6, B = 2, T = 3; env 0's episode ends at step 2. A window at t is inside one
  # episode if steps t..t+1 did not end it: env 0 starts {0, 3} (1 and 2 contain step 2),
  # env 1 starts {0, 1, 2, 3}: six windows.
  done = jnp.zeros((6, 2)).at[2, 0].set(1.0)
  data = _rollout(6, 2, done)
  cut = jax.jit(cut_segments, static_argnums=(2, 3))
  seg = cut(data, jax.random.PRNGKey(0), 6, 3)
  starts = {(int(t), int(e)) for t, e in zip(seg.time, seg.env)}
  assert starts == {(0, 0), (3, 0), (0, 1), (1, 1), (2, 1), (3, 1)}
  steps = np.asarray(seg.time)[:, None] + np.arange(3)
  np.testing.assert_array_equal(seg.features[..., 0], steps)                # obs: step
  np.testing.assert_array_equal(seg.features[..., 1], np.asarray(seg.env)[:, None] * np.ones(3))
  np.testing.assert_array_equal(seg.features[..., 2], -steps)               # action
  np.testing.assert_array_equal(seg.true_reward, 10 * steps + np.asarray(seg.env)[:, None])
  # A seventh segment must cross the boundary; the shape stays static.
  assert jax.eval_shape(cut, data, jax.random.PRNGKey(0), 7, 3).features.shape == (7, 3, 3)
  with pytest.raises(ValueError, match="num_segments"):
    cut(data, jax.random.PRNGKey(0), 9, 3)
  with pytest.raises(ValueError, match="segment_length"):
    cut(data, jax.random.PRNGKey(0), 2, 7)


def test_cut_segments_from_a_few_envs():
  # T_roll = 6, B = 5, T = 3: 4 windows per env, no episode ends. From 2 envs, 8 windows exist,
  # so 8 segments use exactly 2 envs; a ninth must come from a third env (static shape).
  data = _rollout(6, 5, jnp.zeros((6, 5)))
  cut = jax.jit(cut_segments, static_argnums=(2, 3, 4))
  for seed in range(3):
    seg = cut(data, jax.random.PRNGKey(seed), 8, 3, 2)
    envs = set(np.asarray(seg.env).tolist())
    assert len(envs) == 2 and len({(int(t), int(e)) for t, e in zip(seg.time, seg.env)}) == 8
    assert len(set(np.asarray(cut(data, jax.random.PRNGKey(seed), 9, 3, 2).env).tolist())) == 3
  drawn = {frozenset(np.asarray(cut(data, jax.random.PRNGKey(s), 8, 3, 2).env).tolist())
           for s in range(12)}
  assert len(drawn) > 1   # the envs are drawn, not fixed
  with pytest.raises(ValueError, match="num_envs=6"):
    cut(data, jax.random.PRNGKey(0), 4, 3, 6)


# ---------------------------------------------------------------------------------------------
# Config and selector


def test_query_config_validation():
  for kwargs, field in [({"scheme": "vime"}, "scheme"), ({"estimator": "taylor"}, "estimator"),
                        ({"segment_method": "dense"}, "segment_method"),
                        ({"step_size": 0.0}, "step_size"), ({"num_candidates": 1},
                                                            "num_candidates"),
                        ({"num_candidates": 4, "num_pairs": 7}, "num_pairs"),
                        ({"num_candidates": 4, "top_t": 7}, "top_t"),
                        ({"log_tie_min": 6.0}, "log_tie_min"),
                        ({"candidate_envs": 0}, "candidate_envs"),
                        ({"power_beta": 0.0}, "power_beta"), ({"num_targets": 0}, "num_targets"),
                        ({"random_rounds": -1}, "random_rounds")]:
    with pytest.raises(ValueError, match=f"^{field}="):
      QueryConfig(**kwargs)
  assert QueryConfig(num_candidates=10).pairs_per_round == 45
  assert QueryConfig(num_candidates=10, num_pairs=20).pairs_per_round == 20


SELECTOR_CFG = dict(num_samples=2, chunk_size=8, segment_length=4, num_candidates=6, num_pairs=12,
                    top_t=3)
# Proposing candidates does not depend on the scheme: one compiled propose serves all four.
PROPOSE = jax.jit(make_query_selector(QueryConfig(**SELECTOR_CFG), RewardConfig()).propose)


@pytest.mark.parametrize("scheme,model", [("infogain", "bnn"), ("bald", "bnn"),
                                          ("bald", "ensemble"), ("epig", "bnn"),
                                          ("epig", "ensemble"), ("random", "mlp"),
                                          ("ensemble", "ensemble")])
def test_query_selector_round(scheme, model):
  cfg = QueryConfig(scheme=scheme, **SELECTOR_CFG)
  reward_cfg = RewardConfig(model=model, hidden=(8,), ensemble_size=3)
  selector = make_query_selector(cfg, reward_cfg)
  params = jax.jit(make_reward_model(reward_cfg, 3).init)(jax.random.PRNGKey(0)).params
  k_roll, k_prop, k_fit, k_sel = jax.random.split(jax.random.PRNGKey(1), 4)
  data = _rollout(10, 3, jnp.zeros((10, 3)))
  data = data._replace(obs=data.obs + jax.random.normal(k_roll, data.obs.shape))
  candidates = PROPOSE(data, k_prop)
  seg = candidates.segments.features
  assert candidates.pairs.shape == (12, 2) and seg.shape == (6, 4, 3)
  label_model = selector.init_label_model()
  if scheme == "infogain":  # the tie fit once; for ensemble and random it is the initial model
    buf = _buffer(seg[:2], seg[2:4], [LEFT, TIE])
    label_model = jax.jit(selector.fit_label_model)(params, buf, k_fit)
    assert -10.0 < float(label_model.log_tie) < 5.0  # one tie in two labels
  query = jax.jit(selector.select)(params, label_model, candidates, k_sel)
  # select scores the pairs from the shared segments: the scores and the selection of ``score``
  # on the gathered pairs.
  scores = jax.jit(selector.score)(params, label_model, gather_pairs(seg, candidates.pairs), k_sel)
  # EPIG is a covariance of the samples' probabilities: of a fresh model, whose samples nearly
  # agree, it is ~1e-8 and carries float32 rounding of the return differences at ~1e-4 of it.
  assert _rel_err(query.score, scores[query.index]) < (1e-3 if scheme == "epig" else 1e-5)
  np.testing.assert_array_equal(query.index, select_top(scores, candidates.pairs, 3)[0])
  assert bool(query.valid.all())
  assert len({tuple(sorted(p)) for p in np.asarray(query.pairs)}) == 3
  assert np.all(np.diff(np.asarray(query.score)) <= 0)
  np.testing.assert_array_equal(query.pairs, candidates.pairs[query.index])
  np.testing.assert_array_equal(query.seg1, seg[query.pairs[:, 0]])
  np.testing.assert_array_equal(query.true_reward2,
                                candidates.segments.true_reward[query.pairs[:, 1]])


def test_query_selector_power_acquisition_round():
  cfg = QueryConfig(scheme="epig", power_beta=1.0, **SELECTOR_CFG)
  reward_cfg = RewardConfig(model="ensemble", hidden=(8,), ensemble_size=3)
  selector = make_query_selector(cfg, reward_cfg)
  params = jax.jit(make_reward_model(reward_cfg, 3).init)(jax.random.PRNGKey(0)).params
  data = _rollout(10, 3, jnp.zeros((10, 3)))
  data = data._replace(obs=data.obs + jax.random.normal(jax.random.PRNGKey(1), data.obs.shape))
  candidates = PROPOSE(data, jax.random.PRNGKey(2))
  select = jax.jit(selector.select)
  picks = [select(params, selector.init_label_model(), candidates, jax.random.PRNGKey(k))
           for k in range(8)]
  for q in picks:
    assert bool(q.valid.all()) and len({tuple(sorted(p)) for p in np.asarray(q.pairs)}) == 3
  # A draw, not the deterministic top 3: different keys give different batches.
  assert len({tuple(np.asarray(q.index)) for q in picks}) > 1
  assert select._cache_size() == 1


def test_query_selector_random_share_keeps_the_scheme_top_in_its_slots():
  reward_cfg = RewardConfig(model="ensemble", hidden=(8,), ensemble_size=3)
  params = jax.jit(make_reward_model(reward_cfg, 3).init)(jax.random.PRNGKey(0)).params
  data = _rollout(10, 3, jnp.zeros((10, 3)))
  data = data._replace(obs=data.obs + jax.random.normal(jax.random.PRNGKey(1), data.obs.shape))
  candidates = PROPOSE(data, jax.random.PRNGKey(2))
  cfg = dict(SELECTOR_CFG, top_t=4)
  plain = make_query_selector(QueryConfig(scheme="bald", **cfg), reward_cfg)
  mixed = make_query_selector(QueryConfig(scheme="bald", random_share=0.5, **cfg), reward_cfg)
  lm0 = plain.init_label_model()
  top = np.asarray(jax.jit(plain.select)(params, lm0, candidates, jax.random.PRNGKey(3)).index)
  select = jax.jit(mixed.select)
  picks = [np.asarray(select(params, lm0, candidates, jax.random.PRNGKey(k)).index)
           for k in range(6)]
  pairs = np.asarray(candidates.pairs)
  for got in picks:
    # BALD over the members does not use the key: slots 0 and 2 are its first two picks.
    np.testing.assert_array_equal(got[0::2], top[:2])
    assert len({tuple(sorted(p)) for p in pairs[got]}) == 4
  assert len({tuple(p[1::2]) for p in picks}) > 1          # the random slots are draws
  # mix=False (traced, as the loop passes it after QueryConfig.random_share_rounds): the plain top.
  for k, got in enumerate(picks):
    np.testing.assert_array_equal(
        select(params, lm0, candidates, jax.random.PRNGKey(k), jnp.asarray(True)).index, got)
    np.testing.assert_array_equal(
        select(params, lm0, candidates, jax.random.PRNGKey(k), jnp.asarray(False)).index, top)
  assert select._cache_size() == 2                        # the default and the traced flag
  with pytest.raises(ValueError, match="^random_share_rounds=0"):
    QueryConfig(scheme="bald", random_share=0.5, random_share_rounds=0)
  with pytest.raises(ValueError, match="^random_share_rounds=2 .*random_share=0"):
    QueryConfig(scheme="bald", random_share_rounds=2)
  with pytest.raises(ValueError, match="^random_share=1"):
    QueryConfig(random_share=1.0)
  assert QueryConfig(scheme="bald", random_share=0.5).warmup().random_share == 0


def test_query_selector_rejects_a_mismatched_model():
  with pytest.raises(ValueError, match="^model='mlp'"):
    make_query_selector(QueryConfig(scheme="infogain"), RewardConfig(model="mlp"))
  with pytest.raises(ValueError, match="^model='bnn'"):
    make_query_selector(QueryConfig(scheme="ensemble"), RewardConfig(model="bnn"))


# ---------------------------------------------------------------------------------------------
# point_nav: information gain points at the part of the box the labels never covered


@functools.partial(jax.jit, static_argnums=(2, 3))
def _point_nav_pairs(key, side, n, t=8):
  """n pairs of t-step random walks in point_nav, both walks of a pair from one random start in
  the left (side[i] = -1) or right (side[i] = +1) half of the box: features (obs, action)
  [n, 2, t, 4] and true returns [n, 2]."""
  env = PointNav()
  k_x, k_y, k_a, k_r = jax.random.split(key, 4)
  start = jnp.stack([side * jax.random.uniform(k_x, (n,), minval=0.2, maxval=3.0),
                     jax.random.uniform(k_y, (n,), minval=-3.0, maxval=3.0)], -1)
  start = jnp.concatenate([start, start])  # [2n, 2]
  actions = jax.random.uniform(k_a, (t, 2 * n, 2), minval=-1.0, maxval=1.0)
  state = jax.vmap(env.reset)(jax.random.split(k_r, 2 * n))
  state = state.replace(pipeline_state=start, obs=start)

  def step(s, a):
    ns = jax.vmap(env.step)(s, a)
    return ns, (s.obs, ns.reward)

  _, (obs, reward) = jax.lax.scan(step, state, actions)
  feats = jnp.concatenate([obs, actions], -1).transpose(1, 0, 2)  # [2n, t, 4]
  returns = reward.sum(0)
  return jnp.stack([feats[:n], feats[n:]], 1), jnp.stack([returns[:n], returns[n:]], 1)


@jax.jit
def _point_nav_scores(q, buf, candidates, key):
  k_fit, k_score = jax.random.split(key)
  psi = fit_label_model(q, buf, k_fit, num_samples=8, log_tie_min=-10.0, log_tie_max=5.0,
                        num_steps=10).log_tie
  return psi, {
      "ig": info_gain(q, candidates, k_score, psi, num_samples=8, step_size=1.0),
      "bald": bald(q, candidates, k_score, psi, num_samples=8),
      "exact": info_gain(q, candidates, k_score, psi, num_samples=8, step_size=1e-2,
                         estimator="exact")}


def test_point_nav_unlabelled_half_ranks_higher():
  k_data, k_init, k_fit, k_score = jax.random.split(jax.random.PRNGKey(0), 4)
  # 512 labelled pairs, all of walks in the left half (x < 0), labelled by the true return;
  # 64 candidate pairs in each half. One call: the candidates are pairs 512..639.
  side = jnp.concatenate([-jnp.ones(512 + 64), jnp.ones(64)])
  pairs, returns = _point_nav_pairs(k_data, side, 640)
  train, candidates = pairs[:512], pairs[512:]
  mu = jnp.where((returns[:512, 0] > returns[:512, 1])[:, None], jnp.array(LEFT),
                 jnp.array(RIGHT))
  buf = ADD(init_buffer(512, 8, 4), train[:, 0], train[:, 1], mu, jnp.ones(512, bool))
  # The posterior starts at the prior width everywhere (set here, not left to the model's init
  # policy), so parameters the labels do not inform keep it; local reparameterisation's
  # low-variance gradients narrow the informed ones within 300 steps (with shared weight samples
  # the contrast after 300 steps is 1-3x instead of 10-60x).
  cfg = RewardConfig(hidden=(32, 32), prior_std=0.5, learning_rate=3e-2, num_samples=4,
                     local_reparam=True)
  model = make_reward_model(cfg, 4)
  state = jax.jit(model.init)(k_init)
  prior_rho = jax.tree.map(lambda r: jnp.full_like(r, inverse_softplus(0.5)), state.params.rho)
  state = state._replace(params=state.params._replace(rho=prior_rho))
  state, _ = jax.jit(model.fit, static_argnames="num_steps")(state, buf, k_fit, num_steps=300)
  psi, scores = _point_nav_scores(state.params, buf, candidates, k_score)
  assert float(psi) == -10.0  # no ties in the labels: the tie model's lower bound
  ig, mi, exact = (np.asarray(scores[k]) for k in ("ig", "bald", "exact"))
  # Candidates 64.. lie in the unlabelled half. (Seeds 0-3: mean ratios 25-60 for ig, 11-51 for
  # bald, 21-34 for exact, median ratios above 27, and the top 16 all in the unlabelled half.)
  for score in (ig, mi, exact):
    assert score[64:].mean() > 5.0 * score[:64].mean()
    assert np.median(score[64:]) > 5.0 * np.median(score[:64])
    assert (np.argsort(-score)[:16] >= 64).all()
