"""Expected information gain of a label: the one-step KL of the seed's section 4.2 (after VIME).

For a candidate pair (sigma^1, sigma^2) and each outcome mu in {left, right, tie}, one update of
the variational parameters phi = (mu, rho) on that single label gives phi'_mu; the information
gain is the posterior's expected change,

    IG = sum_mu p_psi(mu | sigma^1, sigma^2) KL(q(theta; phi'_mu) || q(theta; phi))

in nats (Houthooft et al. 2016, "VIME", eqs. 10-12), with p_psi the label model of
``label_model``. The update ascends the one-label ELBO whose prior is the current posterior,
E_q'[log p(mu | theta)] - KL(q' || q); at phi' = phi the KL's gradient vanishes, so the step
direction is the likelihood gradient

    g_mu = grad_phi E_q[log p(mu | sigma^1, sigma^2, theta)]
         ~ (1/S) sum_s c_mu(d_s) grad_phi d(mu + sigma * eps_s),           (reparameterised)

where d(theta) = sum_t r_hat(sigma^1_t; theta) - sum_t r_hat(sigma^2_t; theta) and c_mu(d) =
d log p(mu | d, psi) / dd is a scalar (``label_model.outcome_scores``). The label only changes
the weights c_mu(d_s): one backward pass of d per posterior sample serves all three outcomes. By
the chain rule through theta = mu + softplus(rho) eps,

    grad_mu  = (1/S) sum_s c_mu(d_s) grad_theta d(theta_s)                =: A_mu,
    grad_rho = sigmoid(rho) (1/S) sum_s c_mu(d_s) eps_s grad_theta d(theta_s)
             =: sigmoid(rho) B_mu.

Two estimators of the KL (``estimator``):

* ``second_order`` (VIME): delta phi = lambda H^-1 g with H the diagonal Hessian of
  KL(q(phi') || q(phi)) at phi' = phi (``kl_hessian_diag``), and the KL to second order,
  KL ~ 1/2 delta^T H delta = 1/2 lambda^2 g^T H^-1 g. Substituting H gives
  1/2 lambda^2 sum_i sigma_i^2 (A_i^2 + B_i^2 / 2): the sigmoid cancels.
* ``exact``: a plain gradient step phi' = phi + lambda g, then the closed-form Gaussian KL,
  evaluated from the step itself so that small steps lose no precision (``gradient_step_kl``).

Identical segments give d = 0 for every theta, hence grad d = 0 and IG = 0 exactly.

The fast path (``info_gain``) scores pairs in chunks of ``chunk_size`` (a ``lax.scan`` over
chunks of a ``vmap``): at most chunk_size * S * |theta| gradient entries exist at once, never
[N, |phi|]. ``info_gain_reference``
is the plain per-pair, per-outcome autodiff of the same quantity, kept as the test oracle.

When the N candidates are pairs of m segments (the loop's N = m (m - 1) / 2),
``info_gain_segments`` takes the segments [m, T, D] and the pairs' indices [N, 2] instead. d is
linear in the two returns, so

    d(theta_s) = R_s(sigma^i) - R_s(sigma^j),   grad_theta d(theta_s) = G_s(sigma^i) - G_s(sigma^j),

with G_s(sigma) = grad_theta R(sigma; theta_s): one backward pass per segment and sample (m S in
all) gives R [m, S] and G [m, S, |theta|], and each pair only gathers two rows of them before the
same per-pair arithmetic as above (two [3, S] x [S, |theta|] products and the KL). Per sample
that is m backward passes over T steps instead of N over 2T, m / (2N) of the backward work
(1 / (m - 1) for all pairs: 1/63 at m = 64), at the cost of holding G, m * S * |theta| entries,
at once. The scores equal ``info_gain`` on the gathered pairs up to float rounding.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from infomax.config import IG_ESTIMATORS
from infomax.query._batching import map_pairs
from infomax.query.label_model import (index_difference, outcome_log_probs, outcome_scores,
                                       predicted_return, predictive_log_probs, return_difference,
                                       return_differences)
from infomax.query.posterior import perturb, posterior_noise
from infomax.reward import bnn, networks
from infomax.types import PRNGKey

_SERIES_THRESHOLD = 0.1  # |x| below which exp(x) - 1 - x is summed as a series.


class InfoGainTerms(NamedTuple):
  """The two factors of IG = sum_mu probs_mu kls_mu, per pair.

  Attributes:
    probs: p_psi(mu | sigma^1, sigma^2), the posterior predictive label model, [N, 3].
    kls: KL(q(theta; phi'_mu) || q(theta; phi)) per outcome, nats, [N, 3].
  """

  probs: jax.Array
  kls: jax.Array


def kl_hessian_diag(q: bnn.MeanField) -> bnn.MeanField:
  """The Hessian of KL(q(theta; phi') || q(theta; phi)) w.r.t. phi' at phi' = phi, its diagonal.

  Per parameter, with sigma = softplus(rho) and sigma' = softplus(rho'),

      KL = log(sigma / sigma') + (sigma'^2 + (mu' - mu)^2) / (2 sigma^2) - 1/2.

  d2/dmu'2 = 1 / sigma^2. In rho', write f(sigma') = -log sigma' + sigma'^2 / (2 sigma^2):
  f' = -1/sigma' + sigma'/sigma^2 and f'' = 1/sigma'^2 + 1/sigma^2, and by the chain rule
  d2f/drho'2 = f''(sigma') softplus'(rho')^2 + f'(sigma') softplus''(rho'). At sigma' = sigma,
  f' = 0 and f'' = 2 / sigma^2, and softplus' = sigmoid, so d2/drho'2 = 2 sigmoid(rho)^2 / sigma^2.
  The mixed derivative (mu' - mu) d/drho'(1 / ...) vanishes at mu' = mu and parameters are
  independent, so the Hessian is exactly diagonal (VIME's eq. 11).

  Returns:
    ``MeanField(mu=1 / sigma^2, rho=2 sigmoid(rho)^2 / sigma^2)``.
  """
  inv_var = jax.tree.map(lambda r: 1.0 / jnp.square(jax.nn.softplus(r)), q.rho)
  h_rho = jax.tree.map(lambda r, iv: 2.0 * jnp.square(jax.nn.sigmoid(r)) * iv, q.rho, inv_var)
  return bnn.MeanField(mu=inv_var, rho=h_rho)


def _tree_sum(tree) -> jax.Array:
  return sum(jnp.sum(leaf) for leaf in jax.tree.leaves(tree))


def second_order_kl(q: bnn.MeanField, grad: bnn.MeanField, step_size: float) -> jax.Array:
  """VIME's KL of the step delta phi = lambda H^-1 g, to second order: 1/2 lambda^2 g^T H^-1 g.

  Args:
    q: the posterior phi.
    grad: g = grad_phi E_q[log p(label | theta)], ``MeanField``-shaped.
    step_size: lambda > 0 (a float or a traced scalar).

  Returns:
    The approximate KL, nats, >= 0, scalar.
  """
  h = kl_hessian_diag(q)
  quad = jax.tree.map(lambda g, hh: jnp.square(g) / hh, grad, h)
  return 0.5 * step_size**2 * _tree_sum(quad)


def _exp_minus_one_minus_x(x: jax.Array) -> jax.Array:
  """e^x - 1 - x >= 0 without cancellation: its Taylor series for |x| < 0.1, else directly."""
  series = jnp.square(x) * (1 / 2 + x * (1 / 6 + x * (1 / 24 + x * (1 / 120 + x * (
      1 / 720 + x / 5040)))))
  return jnp.where(jnp.abs(x) < _SERIES_THRESHOLD, series, jnp.expm1(x) - x)


def gradient_step_kl(q: bnn.MeanField, grad: bnn.MeanField, step_size: float) -> jax.Array:
  """KL(q(theta; phi + lambda g) || q(theta; phi)) in closed form, computed from the step.

  With delta_mu = lambda g_mu, delta_rho = lambda g_rho and u = log(sigma' / sigma), per
  parameter KL = delta_mu^2 / (2 sigma^2) + (e^{2u} - 1 - 2u) / 2. Forming phi' and calling
  ``bnn.kl_between`` would lose the small step to rounding (rho' = rho + delta_rho in float32,
  then log sigma - log sigma'); instead sigma' - sigma = softplus(rho + delta) - softplus(rho) =
  log1p(sigmoid(rho) expm1(delta)), u = log1p((sigma' - sigma) / sigma), and e^{2u} - 1 - 2u by
  a series near 0.

  Args:
    q: the posterior phi.
    grad: g, ``MeanField``-shaped.
    step_size: lambda > 0 (a float or a traced scalar).

  Returns:
    The KL, nats, >= 0, scalar.
  """

  def leaf(rho, g_mu, g_rho):
    sigma = jax.nn.softplus(rho)
    d_sigma = jnp.log1p(jax.nn.sigmoid(rho) * jnp.expm1(step_size * g_rho))
    u = jnp.log1p(d_sigma / sigma)
    return 0.5 * jnp.square(step_size * g_mu / sigma) + 0.5 * _exp_minus_one_minus_x(2.0 * u)

  return _tree_sum(jax.tree.map(leaf, q.rho, grad.mu, grad.rho))


_KL_FNS = {"second_order": second_order_kl, "exact": gradient_step_kl}


def _kl_fn(estimator: str):
  if estimator not in _KL_FNS:
    raise ValueError(f"estimator={estimator!r} is invalid; allowed: {', '.join(IG_ESTIMATORS)}")
  return _KL_FNS[estimator]


def _ravel_samples(tree) -> jax.Array:
  """Params-shaped leaves [S, ...] -> one [S, |theta|] array (``jax.tree.leaves`` order)."""
  leaves = jax.tree.leaves(tree)
  return jnp.concatenate([leaf.reshape(leaf.shape[0], -1) for leaf in leaves], axis=1)


def _flat_posterior(q: bnn.MeanField,
                    eps: networks.Params) -> tuple[networks.Params, bnn.MeanField, jax.Array]:
  """The S samples theta_s (params-shaped, leaves [S, ...]), phi as flat [|theta|] vectors and
  eps as one [S, |theta|] array: what every pair's terms are computed from."""
  q_flat = bnn.MeanField(mu=ravel_pytree(q.mu)[0], rho=ravel_pytree(q.rho)[0])
  return perturb(q, eps), q_flat, _ravel_samples(eps)


def _terms_from_gradients(q_flat: bnn.MeanField, eps_flat: jax.Array, d: jax.Array,
                          grad_d: jax.Array, log_tie: jax.Array, step_size: float,
                          estimator: str) -> tuple[jax.Array, jax.Array]:
  """(probs [3], kls [3]) of one pair from d(theta_s) [S] and grad_theta d(theta_s) [S, |theta|].

  Everything here is on flat [|theta|] vectors (``q_flat``, ``eps_flat`` [S, |theta|]): the same
  arithmetic as on the params pytree, in far fewer operations to compile. With
  w_mu,s = c_mu(d_s) / S, A = w grad_d and B = w (grad_d * eps), both [3, |theta|].
  """
  num_samples = eps_flat.shape[0]
  probs = jnp.exp(predictive_log_probs(d, log_tie))                   # [3]
  weights = outcome_scores(d, log_tie).T / num_samples                # [3, S]: c_mu(d_s) / S
  g_mu = weights @ grad_d                                             # [3, |theta|]
  g_rho = (weights @ (grad_d * eps_flat)) * jax.nn.sigmoid(q_flat.rho)
  kl_fn = _kl_fn(estimator)
  kls = jax.vmap(lambda g: kl_fn(q_flat, g, step_size))(bnn.MeanField(mu=g_mu, rho=g_rho))
  return probs, kls


def _pair_terms(thetas: networks.Params, q_flat: bnn.MeanField, eps_flat: jax.Array,
                pair: jax.Array, log_tie: jax.Array, step_size: float,
                estimator: str) -> tuple[jax.Array, jax.Array]:
  """(probs [3], kls [3]) of one pair [2, T, D], from one backward pass per posterior sample."""
  d, grad_d = jax.vmap(jax.value_and_grad(return_difference), in_axes=(0, None))(thetas, pair)
  return _terms_from_gradients(q_flat, eps_flat, d, _ravel_samples(grad_d), log_tie, step_size,
                               estimator)


def _segment_gradients(thetas: networks.Params,
                       segment: jax.Array) -> tuple[jax.Array, jax.Array]:
  """R(sigma; theta_s) [S] and G_s = grad_theta R(sigma; theta_s) [S, |theta|] of one segment
  [T, D]: one backward pass per posterior sample."""
  returns, grads = jax.vmap(jax.value_and_grad(predicted_return), in_axes=(0, None))(thetas,
                                                                                     segment)
  return returns, _ravel_samples(grads)


def info_gain_terms_from_noise(q: bnn.MeanField, eps: networks.Params, pairs: jax.Array,
                               log_tie: jax.Array, *, step_size: float,
                               estimator: str = "second_order",
                               chunk_size: int = 1024) -> InfoGainTerms:
  """``info_gain_terms`` given the standard-normal noise eps_s of the S posterior samples.

  Args:
    q: the reward posterior ``MeanField``.
    eps: the noise, params-shaped, every leaf [S, ...] (``posterior_noise``).
    pairs: candidate pairs [N, 2, T, D] (segment 0 is sigma^1, the "left" one).
    log_tie: psi of the label model, scalar.
    step_size: lambda > 0 (a float or a traced scalar).
    estimator: ``second_order`` or ``exact``, static.
    chunk_size: pairs per chunk, static; bounds memory at chunk_size * S * |theta| entries.

  Returns:
    ``InfoGainTerms`` with probs [N, 3] and kls [N, 3].

  Raises:
    ValueError: for an unknown estimator.
  """
  _kl_fn(estimator)  # Fail on an unknown estimator before tracing.
  thetas, q_flat, eps_flat = _flat_posterior(q, eps)
  probs, kls = map_pairs(
      lambda pair: _pair_terms(thetas, q_flat, eps_flat, pair, log_tie, step_size, estimator),
      pairs, chunk_size)
  return InfoGainTerms(probs=probs, kls=kls)


def info_gain_terms_from_segments(q: bnn.MeanField, eps: networks.Params, segments: jax.Array,
                                  index: jax.Array, log_tie: jax.Array, *, step_size: float,
                                  estimator: str = "second_order",
                                  chunk_size: int = 1024) -> InfoGainTerms:
  """``info_gain_terms_from_noise`` of the pairs ``segments[index]``, one backward pass per
  segment and sample instead of one per pair and sample.

  d is linear in the two returns, so grad_theta d(theta_s) = G_s(sigma^i) - G_s(sigma^j) with
  G_s(sigma) = grad_theta R(sigma; theta_s). The returns R [m, S] and gradients G [m, S, |theta|]
  of the m segments are computed first (``chunk_size`` segments at a time), then every pair
  (i, j) takes d_s = R[i, s] - R[j, s] and grad d = G[i] - G[j] and goes on as on gathered
  pairs. The result equals ``info_gain_terms_from_noise(q, eps, segments[index], ...)`` up to
  float rounding (a pair (i, i) of a segment with itself gives d = 0 and grad d = 0 exactly),
  with m backward passes per sample over one segment each instead of N over two.

  Memory: G holds m * S * |theta| entries at once, bounded by the static m (e.g. 64 * 8 * 4545 =
  2.3M floats, 9.3 MB in float32); each chunk of pairs adds chunk_size * S * |theta| more for
  the gathered G[i] - G[j] (and each chunk of segments as much for its backward passes).

  Args:
    q: the reward posterior ``MeanField``.
    eps: the noise, params-shaped, every leaf [S, ...] (``posterior_noise``).
    segments: the candidate segments [m, T, D].
    index: the pairs as segment indices [N, 2] int32 (column 0 is sigma^1, the "left" one).
    log_tie: psi of the label model, scalar.
    step_size: lambda > 0 (a float or a traced scalar).
    estimator: ``second_order`` or ``exact``, static.
    chunk_size: segments, then pairs, per chunk, static.

  Returns:
    ``InfoGainTerms`` with probs [N, 3] and kls [N, 3].

  Raises:
    ValueError: for an unknown estimator.
  """
  _kl_fn(estimator)  # Fail on an unknown estimator before tracing.
  thetas, q_flat, eps_flat = _flat_posterior(q, eps)
  returns, grads = map_pairs(lambda segment: _segment_gradients(thetas, segment), segments,
                             chunk_size)                              # [m, S], [m, S, |theta|]

  def pair_terms(ij):
    return _terms_from_gradients(q_flat, eps_flat, index_difference(returns, ij),
                                 index_difference(grads, ij), log_tie, step_size, estimator)

  probs, kls = map_pairs(pair_terms, index, chunk_size)
  return InfoGainTerms(probs=probs, kls=kls)


def info_gain_terms(q: bnn.MeanField, pairs: jax.Array, key: PRNGKey, log_tie: jax.Array, *,
                    num_samples: int, step_size: float, estimator: str = "second_order",
                    chunk_size: int = 1024) -> InfoGainTerms:
  """The label model and the per-outcome one-step KLs of N candidate pairs.

  The S posterior samples theta_s = mu + sigma * eps_s are drawn once from ``key`` and shared by
  every pair and outcome (``posterior.posterior_noise``; the same draws as ``bald`` with the same
  key).

  Args:
    q: the reward posterior ``MeanField``.
    pairs: candidate pairs [N, 2, T, D] (segment 0 is sigma^1, the "left" one).
    key: PRNG key of the posterior samples.
    log_tie: psi of the label model, scalar.
    num_samples: S, static.
    step_size: lambda > 0 (a float or a traced scalar).
    estimator: ``second_order`` or ``exact``, static.
    chunk_size: pairs per chunk, static; bounds memory at chunk_size * S * |theta| entries.

  Returns:
    ``InfoGainTerms`` with probs [N, 3] and kls [N, 3].

  Raises:
    ValueError: for an unknown estimator.
  """
  return info_gain_terms_from_noise(q, posterior_noise(q, key, num_samples), pairs, log_tie,
                                    step_size=step_size, estimator=estimator,
                                    chunk_size=chunk_size)


def info_gain(q: bnn.MeanField, pairs: jax.Array, key: PRNGKey, log_tie: jax.Array, *,
              num_samples: int, step_size: float, estimator: str = "second_order",
              chunk_size: int = 1024) -> jax.Array:
  """IG = sum_mu p_psi(mu | sigma^1, sigma^2) KL(q(phi'_mu) || q(phi)) per pair, nats, [N].

  See the module docstring for the estimators and ``info_gain_terms`` for the arguments.
  """
  terms = info_gain_terms(q, pairs, key, log_tie, num_samples=num_samples, step_size=step_size,
                          estimator=estimator, chunk_size=chunk_size)
  return jnp.sum(terms.probs * terms.kls, axis=-1)


def info_gain_terms_segments(q: bnn.MeanField, segments: jax.Array, index: jax.Array,
                             key: PRNGKey, log_tie: jax.Array, *, num_samples: int,
                             step_size: float, estimator: str = "second_order",
                             chunk_size: int = 1024) -> InfoGainTerms:
  """``info_gain_terms`` of the pairs ``segments[index]``, from per-segment gradients.

  The same posterior samples as ``info_gain_terms`` with the same key; see
  ``info_gain_terms_from_segments`` for the method and its memory.

  Args:
    q: the reward posterior ``MeanField``.
    segments: the candidate segments [m, T, D].
    index: the pairs as segment indices [N, 2] int32 (column 0 is sigma^1, the "left" one).
    key: PRNG key of the posterior samples.
    log_tie: psi of the label model, scalar.
    num_samples: S, static.
    step_size: lambda > 0 (a float or a traced scalar).
    estimator: ``second_order`` or ``exact``, static.
    chunk_size: segments, then pairs, per chunk, static.

  Returns:
    ``InfoGainTerms`` with probs [N, 3] and kls [N, 3].

  Raises:
    ValueError: for an unknown estimator.
  """
  return info_gain_terms_from_segments(q, posterior_noise(q, key, num_samples), segments, index,
                                       log_tie, step_size=step_size, estimator=estimator,
                                       chunk_size=chunk_size)


def info_gain_segments(q: bnn.MeanField, segments: jax.Array, index: jax.Array, key: PRNGKey,
                       log_tie: jax.Array, *, num_samples: int, step_size: float,
                       estimator: str = "second_order", chunk_size: int = 1024) -> jax.Array:
  """``info_gain`` of the pairs ``segments[index]`` (segments [m, T, D], index [N, 2]), nats, [N].

  Equal to ``info_gain(q, segments[index], ...)`` up to float rounding, with one backward pass
  per segment and sample instead of one per pair and sample; see
  ``info_gain_terms_from_segments``.
  """
  terms = info_gain_terms_segments(q, segments, index, key, log_tie, num_samples=num_samples,
                                   step_size=step_size, estimator=estimator,
                                   chunk_size=chunk_size)
  return jnp.sum(terms.probs * terms.kls, axis=-1)


def info_gain_reference(q: bnn.MeanField, pair: jax.Array, key: PRNGKey, log_tie: jax.Array, *,
                        num_samples: int, step_size: float,
                        estimator: str = "second_order") -> jax.Array:
  """The information gain of ONE pair [2, T, D] by plain autodiff: the test oracle.

  For each outcome separately, ``jax.grad`` of the Monte Carlo objective
  phi -> (1/S) sum_s log p(mu | d(mu + softplus(rho) eps_s), psi), i.e. three backward passes per
  sample and no shared structure; same posterior samples as ``info_gain`` for the same key.

  Returns:
    IG, nats, scalar.
  """
  kl_fn = _kl_fn(estimator)
  eps = posterior_noise(q, key, num_samples)

  def diffs(phi):
    return return_differences(perturb(phi, eps), pair)

  probs = jnp.exp(predictive_log_probs(diffs(q), log_tie))
  gain = jnp.zeros(())
  for outcome in range(3):

    def expected_log_lik(phi, k=outcome):
      return jnp.mean(outcome_log_probs(diffs(phi), log_tie)[:, k])

    gain = gain + probs[outcome] * kl_fn(q, jax.grad(expected_log_lik)(q), step_size)
  return gain
