"""BALD: the exact mutual information between a label and the reward function.

    I(mu; theta | sigma^1, sigma^2) = H[E_theta p(mu | theta)] - E_theta H[p(mu | theta)]

(Houlsby et al. 2011, "Bayesian active learning for classification and preference learning"),
with p(mu | theta) the three-outcome likelihood of ``label_model`` and the expectations over S
samples theta_s ~ q(theta; phi). This is the quantity the one-step KL of ``info_gain``
approximates: the expected KL from posterior to updated posterior is the mutual information.
Only forward passes are needed. 0 <= I <= log 3 for three outcomes (Jensen; the entropy of a
three-way distribution is at most log 3).

When the N candidates are pairs of m segments, ``bald_segments`` runs the forward passes once
per segment: R [m, S] (``label_model.segment_returns``), then d_s = R[i, s] - R[j, s] per pair.

``bald_members`` / ``bald_members_segments`` take the posterior to be a set of K particles, the
members of a bootstrap ensemble, with equal weights w_k = 1/K. A label mu then moves the weights
to w'_k(mu) = p(mu | theta_k) / sum_j p(mu | theta_j), and the expected information gain of the
label is exactly the same mutual information over the members:

    E_{mu ~ p(mu)} KL(w'(mu) || w) = H[(1/K) sum_k p(mu | theta_k)] - (1/K) sum_k H[p(mu | theta_k)],

p(mu) = (1/K) sum_k p(mu | theta_k): the seed's information gain, computed on a posterior whose
spread is data-localised (the ensemble's; the mean-field posterior's is not, see
``experiments/README.md``), with an exact Bayesian update instead of one gradient step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from infomax.query._batching import map_pairs
from infomax.query.label_model import (index_difference, outcome_log_probs, return_differences,
                                       segment_returns)
from infomax.query.posterior import perturb, posterior_noise
from infomax.reward import bnn, networks
from infomax.types import PRNGKey


def _entropy(log_p: jax.Array) -> jax.Array:
  """-sum_k p_k log p_k over the last axis; outcomes with p = 0 (log p = -inf) contribute 0."""
  return -jnp.sum(jnp.where(jnp.isfinite(log_p), jnp.exp(log_p) * log_p, 0.0), axis=-1)


def mutual_information(log_probs: jax.Array) -> jax.Array:
  """H[(1/S) sum_s p_s] - (1/S) sum_s H[p_s] from per-sample log-probabilities.

  Args:
    log_probs: log p(mu | theta_s) [S, ..., K].

  Returns:
    The mutual information, nats, [...].
  """
  num_samples = log_probs.shape[0]
  log_mean = jax.nn.logsumexp(log_probs, axis=0) - jnp.log(jnp.float32(num_samples))
  return _entropy(log_mean) - jnp.mean(_entropy(log_probs), axis=0)


def bald(q: bnn.MeanField, pairs: jax.Array, key: PRNGKey, log_tie: jax.Array, *,
         num_samples: int, chunk_size: int = 1024) -> jax.Array:
  """BALD scores I(mu; theta) of N candidate pairs, nats, [N].

  The S samples theta_s are drawn once (``posterior.posterior_noise``) and shared by every pair:
  the same draws as ``info_gain`` with the same key.

  Args:
    q: the reward posterior.
    pairs: candidate pairs [N, 2, T, D].
    key: PRNG key of the posterior samples.
    log_tie: psi of the label model, scalar.
    num_samples: S, static.
    chunk_size: pairs per chunk, static.

  Returns:
    Mutual information per pair, [N], in [0, log 3].
  """
  return bald_members(perturb(q, posterior_noise(q, key, num_samples)), pairs, log_tie,
                      chunk_size=chunk_size)


def bald_segments(q: bnn.MeanField, segments: jax.Array, index: jax.Array, key: PRNGKey,
                  log_tie: jax.Array, *, num_samples: int, chunk_size: int = 1024) -> jax.Array:
  """``bald`` of the pairs ``segments[index]``, from each segment's returns, nats, [N].

  The returns R(sigma_i; theta_s) [m, S] are computed once (``chunk_size`` segments at a time),
  then a pair (i, j) has d_s = R[i, s] - R[j, s]: m forward passes per sample instead of N over
  two segments. Equal to ``bald(q, segments[index], ...)`` up to float rounding, with the same
  posterior samples for the same key.

  Args:
    q: the reward posterior.
    segments: the candidate segments [m, T, D].
    index: the pairs as segment indices [N, 2] int32.
    key: PRNG key of the posterior samples.
    log_tie: psi of the label model, scalar.
    num_samples: S, static.
    chunk_size: segments, then pairs, per chunk, static.

  Returns:
    Mutual information per pair, [N], in [0, log 3].
  """
  return bald_members_segments(perturb(q, posterior_noise(q, key, num_samples)), segments,
                               index, log_tie, chunk_size=chunk_size)


def bald_members(members: networks.Params, pairs: jax.Array, log_tie: jax.Array, *,
                 chunk_size: int = 1024) -> jax.Array:
  """BALD scores of N candidate pairs with the K ensemble members as equally weighted
  particles of the posterior: the expected information gain E_mu KL(w'(mu) || w), nats, [N].

  ``bald`` is this over S posterior samples of the BNN.

  Args:
    members: ensemble parameters (or any parameter draws), every leaf [K, ...].
    pairs: candidate pairs [N, 2, T, D].
    log_tie: psi of the label model, scalar.
    chunk_size: pairs per chunk, static.

  Returns:
    Mutual information between the label and the member, [N], in [0, log min(3, K)].
  """

  def score(pair):
    return mutual_information(outcome_log_probs(return_differences(members, pair), log_tie))

  return map_pairs(score, pairs, chunk_size)


def bald_members_segments(members: networks.Params, segments: jax.Array, index: jax.Array,
                          log_tie: jax.Array, *, chunk_size: int = 1024) -> jax.Array:
  """``bald_members`` of the pairs ``segments[index]``, from each segment's returns, nats, [N].

  Equal to ``bald_members(members, segments[index], ...)`` up to float rounding.

  Args:
    members: ensemble parameters, every leaf [K, ...].
    segments: the candidate segments [m, T, D].
    index: the pairs as segment indices [N, 2] int32.
    log_tie: psi of the label model, scalar.
    chunk_size: segments, then pairs, per chunk, static.
  """
  returns = segment_returns(members, segments, chunk_size)  # [m, K]

  def score(ij):
    return mutual_information(outcome_log_probs(index_difference(returns, ij), log_tie))

  return map_pairs(score, index, chunk_size)
