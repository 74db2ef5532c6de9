"""The Bayesian last layer (reward.laplace) and its closed-form information gain
(query.laplace_gain): known answers, the dense oracle, data-localised spread, the selector."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from infomax.config import QueryConfig, RewardConfig
from infomax.query import (laplace_gain, laplace_gain_reference, laplace_gain_segments,
                           make_query_selector, outcome_curvature, outcome_log_probs,
                           rank_one_kls)
from infomax.query.selector import Candidates
from infomax.query.candidates import Segments
from infomax.reward import laplace, make_reward_model

import test_reward as tr


def test_rank_one_kl_known_answer_in_one_dimension():
  # H = 1, g = 1: Sigma = s = 2, h = 1/4, c = 1/2. By hand: sigma'^2 = 1 / (1/2 + 1/4) = 4/3,
  # m' - m = sigma'^2 c = 2/3, KL = log(sigma / sigma') + (sigma'^2 + (m' - m)^2) / (2 sigma^2)
  # - 1/2 = 1/2 log 1.5 + (4/3 + 4/9) / 4 - 1/2 = 0.147177.
  kl = rank_one_kls(jnp.float32(2.0), jnp.float32(0.25), jnp.array([0.5, -0.5, 0.0]))
  expected_mean_part = 0.5 * (math.log(1.5) - 0.5 / 1.5)
  np.testing.assert_allclose(kl, [0.147177, 0.147177, expected_mean_part], rtol=1e-5)


def test_outcome_curvature_is_each_outcomes_curvature():
  d = jnp.array([-3.0, -0.4, 0.0, 1.2, 5.0])
  # Bradley-Terry (psi = -inf): p (1 - p).
  p = jax.nn.sigmoid(d)
  np.testing.assert_allclose(outcome_curvature(d, jnp.float32(-jnp.inf)), p * (1 - p),
                             rtol=1e-5)
  # Davidson ties: -d^2 log p(mu | d, psi) / dd^2 by autodiff, the same for all three outcomes.
  psi = jnp.float32(0.3)
  for k in range(3):
    second = jax.vmap(jax.grad(jax.grad(lambda x: outcome_log_probs(x, psi)[k])))(d)
    np.testing.assert_allclose(outcome_curvature(d, psi), -second, rtol=1e-4, atol=1e-6)


@functools.lru_cache(maxsize=None)
def _fitted(half_box, kl_weight=1.0):
  model = make_reward_model(RewardConfig(model="laplace", kl_weight=kl_weight), 4)
  buf = tr._oracle_buffer(jax.random.PRNGKey(1), half_box)
  fit = jax.jit(model.fit, static_argnames="num_steps")
  state, metrics = fit(model.init(jax.random.PRNGKey(2)), buf, jax.random.PRNGKey(3),
                       num_steps=tr.FIT_STEPS)
  return model, buf, state, metrics, fit


def test_posterior_is_the_laplace_precision_and_map_loss_ignores_it():
  model, buf, state, _, _ = _fitted(True)
  q = state.params
  # Independently, in float64: Sigma^-1 = (beta / sigma_p^2) I + sum_n p_n (1 - p_n) g_n g_n^T.
  phi = lambda s: np.asarray(laplace.segment_features(q.net, s), np.float64)
  g = phi(buf.seg1) - phi(buf.seg2)
  p = 1 / (1 + np.exp(-(g @ np.asarray(laplace.head_mean(q), np.float64))))
  w = np.where(np.asarray(buf.valid), p * (1 - p), 0.0)
  prec = (1.0 / 0.2 ** 2) * np.eye(g.shape[1]) + (g * w[:, None]).T @ g
  cov = np.asarray(q.scale, np.float64) @ np.asarray(q.scale, np.float64).T
  np.testing.assert_allclose(cov @ prec, np.eye(g.shape[1]), atol=2e-4)
  # The loss does not read the covariance, so Adam leaves it where the fit put it.
  batch = model.draw_batch(state, buf, jax.random.PRNGKey(0))
  grads = jax.grad(lambda params: model.loss(params, batch, jax.random.PRNGKey(0), 300.0)[0])(q)
  assert float(jnp.abs(grads.scale).max()) == 0.0


def test_learns_point_nav_and_its_spread_is_smaller_where_labels_were_seen():
  # The test the mean-field BNN fails (tests/test_reward.py, strict xfail), passed by the last
  # layer's full covariance, with the same data, grid, sample count and thresholds.
  model, _, state, metrics, _ = _fitted(False)
  assert float(metrics["nll"][-100:].mean()) < 0.5 * math.log(2)
  assert tr._spearman(model.mean(state.params, tr.GRID_INPUTS), tr.GRID_TRUE) >= 0.9

  def std_halves(half_box):
    model, _, state, _, _ = _fitted(half_box)
    std = model.predict(state.params, tr.GRID_INPUTS, jax.random.PRNGKey(4), 32).std(0)
    return float(std[tr.SEEN].mean()), float(std[~tr.SEEN].mean())

  seen, unseen = std_halves(True)
  seen_all, unseen_all = std_halves(False)
  assert seen < 0.8 * unseen, (seen, unseen)
  assert seen / unseen < 0.8 * seen_all / unseen_all, (seen, unseen, seen_all, unseen_all)


def test_closed_form_gain_matches_the_dense_oracle_and_is_zero_for_identical_segments():
  _, buf, state, _, _ = _fitted(True)
  q = state.params
  pairs = jnp.stack([buf.seg1[:12], buf.seg2[:12]], axis=1)
  psi, key = jnp.float32(-1.0), jax.random.PRNGKey(5)
  fast = jax.jit(lambda q, p: laplace_gain(q, p, key, psi, num_samples=8))(q, pairs)
  # The dense oracle subtracts numbers near H = 64 to get KLs near 1e-3: float64.
  with jax.enable_x64(True):
    q64 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), q)
    slow = np.array([laplace_gain_reference(q64, jnp.asarray(p, jnp.float64), key,
                                            jnp.float64(-1.0), num_samples=8)
                     for p in pairs])
  np.testing.assert_allclose(fast, slow, rtol=1e-3, atol=1e-9)
  assert (np.asarray(fast) > 0).all()
  same = jnp.stack([buf.seg1[:3], buf.seg1[:3]], axis=1)
  assert (np.asarray(laplace_gain(q, same, key, psi, num_samples=8)) == 0.0).all()


def test_gain_is_larger_for_pairs_in_the_unlabelled_half():
  # The point of the model: after labels in one half of the box, a pair of segments in the
  # other half is worth more (the std there is the prior's, the mean's order is not yet known).
  _, buf, state, _, _ = _fitted(True)
  k1, k2 = jax.random.split(jax.random.PRNGKey(7))
  seg1, seg2 = (tr._random_segments(k, 300, tr.SEG_LEN) for k in (k1, k2))
  seen_pair = ((seg1[:, 0, 0] + seg1[:, 0, 1] < -1) & (seg2[:, 0, 0] + seg2[:, 0, 1] < -1))
  unseen_pair = ((seg1[:, 0, 0] + seg1[:, 0, 1] > 1) & (seg2[:, 0, 0] + seg2[:, 0, 1] > 1))
  gain = np.asarray(laplace_gain(state.params, jnp.stack([seg1, seg2], 1),
                                 jax.random.PRNGKey(5), jnp.float32(-jnp.inf), num_samples=8))
  assert seen_pair.sum() > 10 and unseen_pair.sum() > 10
  assert np.median(gain[unseen_pair]) > 2 * np.median(gain[seen_pair])


@pytest.mark.parametrize("scheme", ["infogain", "bald", "epig", "random"])
def test_selector_schemes_on_the_last_layer(scheme):
  model, buf, state, _, _ = _fitted(True)
  cfg = QueryConfig(scheme=scheme, num_candidates=8, top_t=3, num_samples=8, num_targets=6)
  sel = make_query_selector(cfg, RewardConfig(model="laplace"))
  segments = jnp.concatenate([buf.seg1[:4], buf.seg2[:4]])            # [8, T, D]
  index = jnp.array([[i, j] for i in range(8) for j in range(i + 1, 8)], jnp.int32)
  key = jax.random.PRNGKey(9)
  label_model = jax.jit(sel.fit_label_model)(state.params, buf, key)
  assert float(label_model.log_tie) == cfg.log_tie_min  # the oracle gave no ties
  by_segments = jax.jit(sel.score_segments)
  fast = by_segments(state.params, label_model, segments, index, key)
  slow = sel.score(state.params, label_model, segments[index], key)
  np.testing.assert_allclose(fast, slow, rtol=1e-4, atol=1e-7)
  if scheme == "infogain":
    np.testing.assert_allclose(fast, laplace_gain_segments(
        state.params, segments, index, key, label_model.log_tie, num_samples=8), rtol=1e-6)
  by_segments(state.params, label_model, segments + 0.01, index, key)
  assert by_segments._cache_size() == 1
  zeros = jnp.zeros(8, jnp.int32)
  cands = Candidates(segments=Segments(features=segments,
                                       true_reward=jnp.zeros(segments.shape[:2]), time=zeros,
                                       env=zeros), pairs=index)
  query = jax.jit(sel.select)(state.params, label_model, cands, key)
  assert query.seg1.shape == (3,) + segments.shape[1:] and bool(query.valid.all())


def test_infogain_rejects_the_mlp_naming_the_valid_models():
  with pytest.raises(ValueError, match="model='mlp'.*allowed: bnn, laplace"):
    make_query_selector(QueryConfig(scheme="infogain"), RewardConfig(model="mlp"))
