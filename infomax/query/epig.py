"""EPIG: what a label would tell about the labels of the pairs the policy actually produces.

    EPIG(sigma^1, sigma^2) = E_{tau ~ p*} I(mu; mu* | sigma, tau)
                           = E_{tau ~ p*} KL( p(mu, mu*) || p(mu) p(mu*) ),
    p(mu, mu*) = E_theta[ p(mu | sigma, theta) p(mu* | tau, theta) ],

the expected predictive information gain of Bickford Smith et al. (2023, "Prediction-oriented
Bayesian active learning"), for preferences: mu is the label of the candidate pair sigma, mu* that
of a target pair tau drawn from p*, and theta ~ the reward posterior (S samples of the BNN, or the
K members of an ensemble as equally weighted particles). BALD / the seed's information gain
I(mu; theta) counts what a label tells about every parameter, including those that only matter
in states the policy never visits (a corner of point_nav's box, a pair whose returns differ by a
hair); EPIG counts only what it tells about the predictions on the targets. By the data
processing inequality (mu* depends on sigma's label only through theta) 0 <= EPIG <= BALD.

The targets are M pairs drawn uniformly from the round's N candidate pairs: pairs of segments of
the policy's current rollouts, the pairs a random query would ask about. The outcome model is
``label_model.outcome_log_probs`` with psi, as for BALD.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from infomax.query._batching import map_pairs
from infomax.query.label_model import (index_difference, outcome_log_probs, return_differences,
                                       segment_returns)
from infomax.reward import networks
from infomax.types import PRNGKey


def target_subset(key: PRNGKey, num_pairs: int, num_targets: int) -> jax.Array:
  """min(M, N) distinct indices into the N candidate pairs, drawn uniformly, [min(M, N)] int32."""
  num = min(int(num_targets), int(num_pairs))
  return jax.random.choice(key, num_pairs, (num,), replace=False).astype(jnp.int32)


def predictive_information(log_p: jax.Array, target_log_p: jax.Array) -> jax.Array:
  """mean_m I(mu; mu*_m) from per-sample outcome log-probabilities, nats, scalar.

  I = sum_{mu, mu*} p(mu, mu*) log(p(mu, mu*) / (p(mu) p(mu*))) with the joint written as the
  product of the marginals plus the covariance over samples, p(mu, mu*) = p(mu) p(mu*) + C, and
  log1p(C / (p(mu) p(mu*))): the information is small where the samples nearly agree, and the
  centred C keeps its relative precision there (the plain ratio loses it to float32 rounding).

  Args:
    log_p: log p(mu | sigma, theta_s) of the candidate, [S, 3].
    target_log_p: log p(mu* | tau_m, theta_s) of the M targets, [M, S, 3].
  """
  p, tp = jnp.exp(log_p), jnp.exp(target_log_p)
  p_mean, tp_mean = p.mean(0), tp.mean(1)                                 # [3], [M, 3]
  cov = jnp.einsum("sy,msz->myz", p - p_mean, tp - tp_mean[:, None]) / p.shape[0]  # [M, 3, 3]
  indep = p_mean[None, :, None] * tp_mean[:, None, :]                    # [M, 3, 3]
  joint = indep + cov
  safe = jnp.where(indep > 0, indep, 1.0)
  terms = jnp.where((joint > 0) & (indep > 0), joint * jnp.log1p(cov / safe), 0.0)
  return jnp.mean(jnp.sum(terms, axis=(1, 2)))


def _scores(diff_of: Callable, items, target_diffs: jax.Array, log_tie: jax.Array,
            chunk_size: int) -> jax.Array:
  target_log_p = outcome_log_probs(target_diffs, log_tie)                # [M, S, 3]
  return map_pairs(lambda item: predictive_information(
      outcome_log_probs(diff_of(item), log_tie), target_log_p), items, chunk_size)


def epig(thetas: networks.Params, pairs: jax.Array, key: PRNGKey, log_tie: jax.Array, *,
         num_targets: int, chunk_size: int = 1024) -> jax.Array:
  """EPIG scores of N candidate pairs, nats, [N].

  Args:
    thetas: S posterior samples or K ensemble members, a leading axis on every leaf.
    pairs: candidate pairs [N, 2, T, D]; the targets are ``num_targets`` of them.
    key: PRNG key of the target draw (``target_subset``).
    log_tie: psi of the label model, scalar.
    num_targets: M, static (at most N are used).
    chunk_size: pairs per chunk, static.

  Returns:
    [N] scores in [0, BALD's].
  """
  target = pairs[target_subset(key, pairs.shape[0], num_targets)]
  target_diffs = map_pairs(lambda pair: return_differences(thetas, pair), target, chunk_size)
  return _scores(lambda pair: return_differences(thetas, pair), pairs, target_diffs, log_tie,
                 chunk_size)


def epig_segments(thetas: networks.Params, segments: jax.Array, index: jax.Array,
                  key: PRNGKey, log_tie: jax.Array, *, num_targets: int,
                  chunk_size: int = 1024) -> jax.Array:
  """``epig`` of the pairs ``segments[index]``, from each segment's returns, nats, [N].

  The returns R [m, S] are computed once; a pair's differences are R[i] - R[j]. Equal to
  ``epig(thetas, segments[index], key, ...)`` up to float rounding (the same targets for the
  same key).

  Args:
    thetas: S posterior samples or K ensemble members, a leading axis on every leaf.
    segments: the candidate segments [m, T, D].
    index: the pairs as segment indices [N, 2] int32.
    key: PRNG key of the target draw.
    log_tie: psi of the label model, scalar.
    num_targets: M, static.
    chunk_size: segments, then pairs, per chunk, static.
  """
  returns = segment_returns(thetas, segments, chunk_size)                # [m, S]
  target = index[target_subset(key, index.shape[0], num_targets)]
  target_diffs = returns[target[:, 0]] - returns[target[:, 1]]           # [M, S]
  return _scores(lambda ij: index_difference(returns, ij), index, target_diffs, log_tie,
                 chunk_size)
