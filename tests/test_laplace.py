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
                           laplace_joint_select, make_query_selector, outcome_curvature, outcome_log_probs,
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
    # The same function jitted and op by op: float32 rounding only (1.4e-6 relative was seen on
    # one CPU, so 1e-6 was too tight).
    np.testing.assert_allclose(fast, laplace_gain_segments(
        state.params, segments, index, key, label_model.log_tie, num_samples=8), rtol=1e-5)
  by_segments(state.params, label_model, segments + 0.01, index, key)
  assert by_segments._cache_size() == 1
  zeros = jnp.zeros(8, jnp.int32)
  cands = Candidates(segments=Segments(features=segments,
                                       true_reward=jnp.zeros(segments.shape[:2]), time=zeros,
                                       env=zeros), pairs=index)
  query = jax.jit(sel.select)(state.params, label_model, cands, key)
  assert query.seg1.shape == (3,) + segments.shape[1:] and bool(query.valid.all())


def test_joint_select_against_dense_conditioning_and_duplicates():
  # laplace_joint_select against a slow reference: pick k's gains from a dense
  # Sigma_k = (Sigma^-1 + sum_{l<k} h_l g_l g_l^T)^-1 in float64, on the fitted posterior (where
  # these pairs are ordered with confidence, h s ~ 1e-3) and on the prior (h s ~ 100). Segment 8
  # is a copy of segment a of the prior's best pair (a, b) of the first 8, so (a, b) and (8, b)
  # have one g: on the prior the top t takes both copies, the joint pick takes one and then
  # scores the other at s / (1 + h s).
  from infomax.query.candidates import select_top
  from infomax.query.label_model import outcome_scores, predictive_log_probs

  model, buf, state, _, _ = _fitted(True)
  prior = model.init(jax.random.PRNGKey(2)).params
  psi, key, t = jnp.float32(-1.0), jax.random.PRNGKey(5), 4
  eight = jnp.concatenate([buf.seg1[:4], buf.seg2[:4]])
  pairs8 = jnp.array([[i, j] for i in range(8) for j in range(i + 1, 8)], jnp.int32)
  a, b = np.asarray(pairs8[np.argmax(laplace_gain_segments(prior, eight, pairs8, key, psi,
                                                           num_samples=8))]).tolist()
  segments = jnp.concatenate([eight, eight[a:a + 1]])                      # [9, T, D]
  index = jnp.array([[i, j] for i in range(9) for j in range(i + 1, 9)], jnp.int32)
  select = jax.jit(lambda q, s: laplace_joint_select(q, s, index, key, psi, num_samples=8,
                                                     top_t=t))
  for q in (state.params, prior):
    chosen, valid, gain = select(q, segments)
    chosen, gain = np.asarray(chosen), np.asarray(gain)
    plain = np.asarray(laplace_gain_segments(q, segments, index, key, psi, num_samples=8))
    assert bool(valid.all()) and len(set(chosen)) == t
    assert chosen[0] == plain.argmax()
    np.testing.assert_allclose(gain[0], plain.max(), rtol=1e-5)
    with jax.enable_x64(True):
      phi = np.asarray(laplace.segment_features(q.net, segments), np.float64)
      scale = np.asarray(q.scale, np.float64)
      g = phi[index[:, 0]] - phi[index[:, 1]]
      d_bar = jnp.asarray(g @ np.asarray(laplace.head_mean(q), np.float64))
      h = np.asarray(outcome_curvature(d_bar, jnp.float64(-1.0)))
      c = outcome_scores(d_bar, jnp.float64(-1.0))
      heads = np.asarray(laplace.sample_heads(q, key, 8), np.float64)
      ret = phi @ heads.T
      probs = np.exp(np.asarray(predictive_log_probs(
          jnp.asarray((ret[index[:, 0]] - ret[index[:, 1]]).T), jnp.float64(-1.0))))
      prec = np.linalg.inv(scale @ scale.T)
      for k in range(t):
        s = np.einsum("nh,hk,nk->n", g, np.linalg.inv(prec), g)
        ig = np.sum(probs * np.asarray(rank_one_kls(jnp.asarray(s), jnp.asarray(h), c)), -1)
        ig[chosen[:k]] = -np.inf
        assert ig.argmax() == chosen[k], (k, ig.argmax(), chosen[k])
        np.testing.assert_allclose(gain[k], ig.max(), rtol=1e-3)
        prec = prec + h[chosen[k]] * np.outer(g[chosen[k]], g[chosen[k]])
  # On the prior: the best pair's twin is the plain top t's second pick; the joint rule does
  # not take it within t = 4, and its gain after the first pick has fallen.
  pair_of = {tuple(p): n for n, p in enumerate(np.asarray(index).tolist())}
  best, twin = pair_of[a, b], pair_of[tuple(sorted((b, 8)))]
  np.testing.assert_allclose(plain[best], plain[twin], rtol=1e-5)
  top = np.asarray(select_top(jnp.asarray(plain), index, t)[0])
  assert chosen[0] == best and set(top[:2]) == {best, twin}, (top, best, twin)
  assert twin not in chosen
  assert gain[1] < 0.9 * plain[twin]


def test_joint_batch_in_the_selector_and_its_validation():
  _, buf, state, _, _ = _fitted(True)
  segments = jnp.concatenate([buf.seg1[:4], buf.seg2[:4]])
  index = jnp.array([[i, j] for i in range(8) for j in range(i + 1, 8)], jnp.int32)
  zeros = jnp.zeros(8, jnp.int32)
  cands = Candidates(segments=Segments(features=segments,
                                       true_reward=jnp.zeros(segments.shape[:2]), time=zeros,
                                       env=zeros), pairs=index)
  key = jax.random.PRNGKey(9)
  for beta in (None, 2.0):
    cfg = QueryConfig(num_candidates=8, top_t=3, num_samples=8, joint_batch=True,
                      power_beta=beta)
    sel = make_query_selector(cfg, RewardConfig(model="laplace"))
    label_model = sel.init_label_model()
    select = jax.jit(sel.select)
    query = select(state.params, label_model, cands, key)
    assert bool(query.valid.all()) and len(set(np.asarray(query.index).tolist())) == 3
    assert (np.diff(np.asarray(query.score)) <= 1e-7).all() or beta is not None
    select(state.params, label_model, cands._replace(
        segments=cands.segments._replace(features=segments + 0.01)), key)
    assert select._cache_size() == 1
  with pytest.raises(ValueError, match="joint_batch=True is invalid with model='bnn'"):
    make_query_selector(QueryConfig(joint_batch=True), RewardConfig(model="bnn"))
  with pytest.raises(ValueError, match="joint_batch=True is invalid"):
    QueryConfig(scheme="bald", joint_batch=True)
  with pytest.raises(ValueError, match="segment_reuse_penalty=0.5 is invalid"):
    QueryConfig(joint_batch=True, segment_reuse_penalty=0.5)


def test_infogain_rejects_the_mlp_naming_the_valid_models():
  with pytest.raises(ValueError, match="model='mlp'.*allowed: bnn, laplace"):
    make_query_selector(QueryConfig(scheme="infogain"), RewardConfig(model="mlp"))
