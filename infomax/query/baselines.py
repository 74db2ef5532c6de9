"""The baselines of Christiano et al. (2017): uniform random and ensemble disagreement."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from infomax.query._batching import map_pairs
from infomax.query.label_model import return_differences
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
    diffs = return_differences(members, pair)  # [K]
    return jnp.var(preference.preference_probability(diffs, 0.0))

  return map_pairs(score, pairs, chunk_size)
