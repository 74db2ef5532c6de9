"""``make_query_selector(cfg, reward_cfg) -> QuerySelector``: one interface over the four schemes.

The preference loop calls only these functions, so information gain, BALD, EPIG, random and
ensemble disagreement are swapped by ``QueryConfig.scheme`` alone. A round (the seed's Algorithm 1,
lines 4-7 and 9):

    label_model = selector.fit_label_model(params, buffer, k_fit)
    candidates = selector.propose(rollout, k_propose)
    query = selector.select(params, label_model, candidates, k_select)
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from infomax.config import QueryConfig, RewardConfig
from infomax.query import candidates as cand
from infomax.query import label_model as lm
from infomax.query.bald import bald_members, bald_members_segments
from infomax.query.baselines import (ensemble_disagreement, ensemble_disagreement_segments,
                                     random_scores)
from infomax.query.epig import epig, epig_segments
from infomax.query.info_gain import info_gain, info_gain_segments
from infomax.query.laplace_gain import (laplace_gain, laplace_gain_segments,
                                        laplace_joint_select)
from infomax.query.posterior import perturb, posterior_noise
from infomax.reward import laplace
from infomax.reward.buffer import LabelBuffer
from infomax.types import PRNGKey, Transition

_SCHEME_MODELS = {"infogain": ("bnn", "laplace"), "bald": ("bnn", "ensemble", "laplace"),
                  "epig": ("bnn", "ensemble", "laplace"), "ensemble": ("ensemble",),
                  "random": ("bnn", "mlp", "ensemble", "laplace")}


class Candidates(NamedTuple):
  """One round's candidates.

  Attributes:
    segments: the m segments cut from the rollout (``candidates.Segments``).
    pairs: the N candidate pairs as segment indices, [N, 2] int32, i < j.
  """

  segments: cand.Segments
  pairs: jax.Array


class Query(NamedTuple):
  """The t selected pairs, in decreasing score order.

  Attributes:
    index: indices into ``Candidates.pairs``, [t] int32.
    pairs: segment indices, [t, 2] int32.
    score: the scheme's score of each pair, [t] (with ``joint_batch``, its gain given the
      earlier picks).
    valid: False for padding when fewer than t distinct pairs exist, [t] bool.
    seg1: left segments (o, a), [t, T, D].
    seg2: right segments, [t, T, D].
    true_reward1: the environment's rewards along seg1, [t, T].
    true_reward2: along seg2, [t, T].
  """

  index: jax.Array
  pairs: jax.Array
  score: jax.Array
  valid: jax.Array
  seg1: jax.Array
  seg2: jax.Array
  true_reward1: jax.Array
  true_reward2: jax.Array


class QuerySelector(NamedTuple):
  """Query selection as pure, jit-compatible functions. ``params`` is the reward model's
  ``RewardState.params``: a ``MeanField`` (bnn), member-stacked ``Params`` (ensemble) or a
  ``LastLayer`` (laplace).

  Attributes:
    init_label_model: ``() -> LabelModel`` with psi = ``cfg.log_tie_min`` (no ties yet).
    fit_label_model: ``(params, buffer, key) -> LabelModel``: psi by maximum likelihood on the
      buffer's labels (bnn and laplace; the initial model otherwise).
    propose: ``(rollout Transition[T_roll, B], key) -> Candidates``: m segments and N pairs.
    score: ``(params, label_model, pairs [N, 2, T, D], key) -> [N]``, higher is more worth a label.
    score_segments: ``(params, label_model, segments [m, T, D], index [N, 2], key) -> [N]``: the
      scores of the pairs ``segments[index]``, equal to ``score`` on them up to float rounding,
      from per-segment returns (and gradients, for infogain) shared by all pairs of a segment.
    select: ``(params, label_model, candidates, key, mix=True) -> Query``: score
      (``score_segments``) and keep the top t; with ``QueryConfig.random_share`` > 0, a share
      of the slots random where ``mix`` (bool scalar, may be traced) is True, none where False.
  """

  init_label_model: Callable[[], lm.LabelModel]
  fit_label_model: Callable[[Any, LabelBuffer, PRNGKey], lm.LabelModel]
  propose: Callable[[Transition, PRNGKey], Candidates]
  score: Callable[[Any, lm.LabelModel, jax.Array, PRNGKey], jax.Array]
  score_segments: Callable[[Any, lm.LabelModel, jax.Array, jax.Array, PRNGKey], jax.Array]
  select: Callable[..., Query]


def _query(candidates: Candidates, index: jax.Array, valid: jax.Array,
           score: jax.Array) -> Query:
  segments = candidates.segments
  chosen = candidates.pairs[index]
  i, j = chosen[:, 0], chosen[:, 1]
  return Query(index=index, pairs=chosen, score=score, valid=valid,
               seg1=segments.features[i], seg2=segments.features[j],
               true_reward1=segments.true_reward[i], true_reward2=segments.true_reward[j])


def make_query_selector(cfg: QueryConfig, reward_cfg: RewardConfig) -> QuerySelector:
  """Builds the query scheme ``cfg.scheme`` for a reward model ``reward_cfg.model``.

  Raises:
    ValueError: if the scheme needs another reward model (infogain: bnn, or laplace in closed
      form, ``query.laplace_gain``; bald and epig: bnn, laplace, or the ensemble's members as
      particles; ensemble: ensemble; random: any).
  """
  allowed = _SCHEME_MODELS[cfg.scheme]
  if reward_cfg.model not in allowed:
    raise ValueError(f"model={reward_cfg.model!r} is invalid for query scheme {cfg.scheme!r}; "
                     f"allowed: {', '.join(allowed)}")
  if cfg.joint_batch and reward_cfg.model != "laplace":
    raise ValueError(f"joint_batch=True is invalid with model={reward_cfg.model!r}; allowed: "
                     "model='laplace' (the joint gain is the last layer's closed form)")

  def init_label_model():
    return lm.init_label_model(cfg.log_tie_min)

  def fit_label_model(params, buffer, key):
    if reward_cfg.model not in ("bnn", "laplace"):
      return init_label_model()
    return lm.fit_label_model_particles(particles(params, key), buffer,
                                        log_tie_min=cfg.log_tie_min,
                                        log_tie_max=cfg.log_tie_max,
                                        num_steps=cfg.tie_fit_steps, chunk_size=cfg.chunk_size)

  def propose(rollout, key):
    k_segments, k_pairs = jax.random.split(key)
    segments = cand.cut_segments(rollout, k_segments, cfg.num_candidates, cfg.segment_length,
                                 cfg.candidate_envs)
    pairs = cand.pair_indices(k_pairs, cfg.num_candidates, cfg.num_pairs)
    return Candidates(segments=segments, pairs=pairs)

  def particles(params, key):
    """The parameter draws bald and epig average over: the ensemble's members, S samples
    theta_s ~ q of the BNN (``posterior.posterior_noise`` with ``key``), or S networks with
    heads w_s ~ q of the last layer (``laplace.sample_params``)."""
    if reward_cfg.model == "ensemble":
      return params
    if reward_cfg.model == "laplace":
      return laplace.sample_params(params, key, cfg.num_samples)
    return perturb(params, posterior_noise(params, key, cfg.num_samples))

  def score(params, label_model, pairs, key):
    if cfg.scheme == "epig":
      k_theta, k_target = jax.random.split(key)
      return epig(particles(params, k_theta), pairs, k_target, label_model.log_tie,
                  num_targets=cfg.num_targets, chunk_size=cfg.chunk_size)
    if cfg.scheme == "infogain" and reward_cfg.model == "laplace":
      return laplace_gain(params, pairs, key, label_model.log_tie, num_samples=cfg.num_samples)
    if cfg.scheme == "infogain":
      return info_gain(params, pairs, key, label_model.log_tie, num_samples=cfg.num_samples,
                       step_size=cfg.step_size, estimator=cfg.estimator,
                       chunk_size=cfg.chunk_size)
    if cfg.scheme == "bald":
      return bald_members(particles(params, key), pairs, label_model.log_tie,
                          chunk_size=cfg.chunk_size)
    if cfg.scheme == "ensemble":
      return ensemble_disagreement(params, pairs, cfg.chunk_size)
    return random_scores(key, pairs.shape[0])

  def score_segments(params, label_model, segments, index, key):
    if cfg.scheme == "epig":
      k_theta, k_target = jax.random.split(key)
      return epig_segments(particles(params, k_theta), segments, index, k_target,
                           label_model.log_tie, num_targets=cfg.num_targets,
                           chunk_size=cfg.chunk_size)
    if cfg.scheme == "infogain" and reward_cfg.model == "laplace":
      return laplace_gain_segments(params, segments, index, key, label_model.log_tie,
                                   num_samples=cfg.num_samples)
    if cfg.scheme == "infogain":
      return info_gain_segments(params, segments, index, key, label_model.log_tie,
                                num_samples=cfg.num_samples, step_size=cfg.step_size,
                                estimator=cfg.estimator, chunk_size=cfg.chunk_size,
                                method=cfg.segment_method)
    if cfg.scheme == "bald":
      return bald_members_segments(particles(params, key), segments, index,
                                   label_model.log_tie, chunk_size=cfg.chunk_size)
    if cfg.scheme == "ensemble":
      return ensemble_disagreement_segments(params, segments, index, cfg.chunk_size)
    return random_scores(key, index.shape[0])

  def select(params, label_model, candidates, key, mix=True):
    segments = candidates.segments
    if cfg.power_beta is not None:  # only then, so that the default's draws stay as they were
      key, k_power = jax.random.split(key)
    if cfg.joint_batch:
      noise = (None if cfg.power_beta is None
               else jax.random.gumbel(k_power, candidates.pairs.shape[:1]))
      index, valid, gain = laplace_joint_select(
          params, segments.features, candidates.pairs, key, label_model.log_tie,
          num_samples=cfg.num_samples, top_t=cfg.top_t, noise=noise, power_beta=cfg.power_beta)
      return _query(candidates, index, valid, gain)
    if cfg.random_share > 0:  # only then, as for power_beta
      key, k_mix = jax.random.split(key)
    scores = score_segments(params, label_model, segments.features, candidates.pairs, key)
    ranked = scores if cfg.power_beta is None else cand.power_scores(scores, k_power,
                                                                     cfg.power_beta)
    if cfg.segment_reuse_penalty < 1:
      index, valid = cand.select_diverse(ranked, candidates.pairs, cfg.top_t,
                                         cfg.num_candidates, cfg.segment_reuse_penalty)
    else:
      index, valid = cand.select_top(ranked, candidates.pairs, cfg.top_t)
    if cfg.random_share > 0:
      mixed, mixed_valid = cand.mix_random(index, valid, candidates.pairs, k_mix,
                                           cfg.random_share)
      index, valid = jnp.where(mix, mixed, index), jnp.where(mix, mixed_valid, valid)
    return _query(candidates, index, valid, scores[index])

  return QuerySelector(init_label_model=init_label_model, fit_label_model=fit_label_model,
                       propose=propose, score=score, score_segments=score_segments,
                       select=select)
