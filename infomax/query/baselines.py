"""The baselines of Christiano et al. (2017): uniform random and ensemble disagreement."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from infomax.query._batching import map_pairs
from infomax.query.label_model import index_difference, return_differences, segment_returns
from infomax.reward import networks, preference
from infomax.types import PRNGKey


def random_scores(key: PRNGKey, num_pairs: int) -> jax.Array:
  """Independent U[0, 1) scores [N]: their top t is a uniformly random t-subset of the pairs."""
  return jax.random.uniform(key, (num_pairs,))


def ensemble_disagreement(members: networks.Params, pairs: jax.Array,
                          chunk_size: int = 1024) -> jax.Array:
  """Var_k P_k(sigma^1 > sigma^2) across the K ensemble members, per pair, [N].

  P_k = sigmoid(R(sigma^1; theta_k) - R(sigma^2; theta_k)) (Bradley-Terry, as the members are
  trained); the variance is the population variance (1/K) sum_k (P_k - mean P)^2, in [0, 1/4].

  Args:
    members: ensemble parameters, every leaf [K, ...] (``reward.init_ensemble``).
    pairs: candidate pairs [N, 2, T, D].
    chunk_size: pairs per chunk, static.
  """

  def score(pair):
    return _disagreement(return_differences(members, pair))

  return map_pairs(score, pairs, chunk_size)


def ensemble_disagreement_segments(members: networks.Params, segments: jax.Array,
                                   index: jax.Array, chunk_size: int = 1024) -> jax.Array:
  """``ensemble_disagreement`` of the pairs ``segments[index]``, from each segment's returns, [N].

  The members' returns R(sigma_i; theta_k) [m, K] are computed once (``chunk_size`` segments at
  a time), then a pair (i, j) has d_k = R[i, k] - R[j, k]: m forward passes per member instead of
  N over two segments. Equal to ``ensemble_disagreement(members, segments[index])`` up to float
  rounding.

  Args:
    members: ensemble parameters, every leaf [K, ...] (``reward.init_ensemble``).
    segments: the candidate segments [m, T, D].
    index: the pairs as segment indices [N, 2] int32.
    chunk_size: segments, then pairs, per chunk, static.
  """
  returns = segment_returns(members, segments, chunk_size)  # [m, K]
  return map_pairs(lambda ij: _disagreement(index_difference(returns, ij)), index, chunk_size)


def _disagreement(diffs: jax.Array) -> jax.Array:
  """Var_k sigmoid(d_k) of the members' return differences d [K], scalar."""
  return jnp.var(preference.preference_probability(diffs, 0.0))
