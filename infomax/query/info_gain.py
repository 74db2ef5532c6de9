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

For the ``second_order`` estimator that per-pair remainder reduces to S x S blocks of one Gram
matrix (``method="gram"``, the default; ``"gather"`` is the per-pair arithmetic above). With
w_mu,s = c_mu(d_s) / S and dG_s = G_s(sigma^i) - G_s(sigma^j),

    sum_k sigma_k^2 A_mu,k^2 = sum_k sigma_k^2 (sum_s w_mu,s dG_s,k)^2
                             = sum_{s,t} w_mu,s w_mu,t sum_k sigma_k^2 dG_s,k dG_t,k,

and likewise for B_mu with dG_s,k eps_s,k, so the KL is a quadratic form in w_mu alone,

    KL_mu = 1/2 lambda^2 w_mu^T M w_mu,   M_st = <h_s(sigma^i) - h_s(sigma^j),
                                                  h_t(sigma^i) - h_t(sigma^j)>,

with h_s(sigma) = (sigma * G_s(sigma), sigma * eps_s * G_s(sigma) / sqrt(2)) in R^{2 |theta|}
(one vector carries the A and the B / 2 terms). Expanding the inner product, M = K_ii + K_jj -
K_ij - K_ji with K_ab[s, t] = <h_s(sigma^a), h_t(sigma^b)>: one [m S, 2 |theta|] x [2 |theta|, m S]
matmul per round gives every K, and a pair only reads four S x S blocks of it, O(S^2) work
instead of O(S |theta|). M is invariant to subtracting from every h_s(sigma^a) its mean over the
m segments, which is done first: the gradients of different segments share a large common part
(the output bias's gradient is T for every segment), which K_ii + K_jj - K_ij - K_ji would
otherwise cancel in float32. Measured in float32 against ``info_gain_terms_from_noise`` on the
gathered pairs (200 random test posteriors, m = 5, S = 4, 6 pairs): uncentred up to 1.4e-4
relative, centred up to 8.6e-6; for segments 2 + 0.03 N(0, 1), nearly alike, 0.13 and 2.6e-5.
Against a float64 truth the centred Gram path is as close as the float32 gathered pairs and
gather path are (median 8.5e-7 against 8.1e-7 and 7.9e-7; all three 4e-4 at worst on the nearly
alike segments).
M is formed as (K_ii + K_jj) - (K_ij + K_ji), so a segment paired with itself gives M = 0 and
IG = 0 exactly; the quadratic form is clipped at 0 against rounding for near-identical segments.
The ``exact`` estimator's KL is not a quadratic form in the gradient and always gathers.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from infomax.config import IG_ESTIMATORS, IG_SEGMENT_METHODS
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


def _check_method(method: str) -> None:
  if method not in IG_SEGMENT_METHODS:
    raise ValueError(f"method={method!r} is invalid; allowed: {', '.join(IG_SEGMENT_METHODS)}")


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


def _outcome_weights(d: jax.Array, log_tie: jax.Array) -> tuple[jax.Array, jax.Array]:
  """From a pair's return differences d(theta_s) [S]: the label model's p_psi(mu) [3] and the
  step's per-sample weights w_mu,s = c_mu(d_s) / S [3, S]."""
  probs = jnp.exp(predictive_log_probs(d, log_tie))
  return probs, outcome_scores(d, log_tie).T / d.shape[0]


def _terms_from_gradients(q_flat: bnn.MeanField, eps_flat: jax.Array, d: jax.Array,
                          grad_d: jax.Array, log_tie: jax.Array, step_size: float,
                          estimator: str) -> tuple[jax.Array, jax.Array]:
  """(probs [3], kls [3]) of one pair from d(theta_s) [S] and grad_theta d(theta_s) [S, |theta|].

  Everything here is on flat [|theta|] vectors (``q_flat``, ``eps_flat`` [S, |theta|]): the same
  arithmetic as on the params pytree, in far fewer operations to compile. With
  w_mu,s = c_mu(d_s) / S, A = w grad_d and B = w (grad_d * eps), both [3, |theta|].
  """
  probs, weights = _outcome_weights(d, log_tie)                       # [3], [3, S]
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


def _second_order_gram(q_flat: bnn.MeanField, eps_flat: jax.Array,
                      grads: jax.Array) -> jax.Array:
  """The Gram matrix of the m segments' scaled gradients, centred over segments.

  With h_s(sigma^a) = (sigma * G[a, s], sigma * eps_s * G[a, s] / sqrt(2)) in R^{2 |theta|} and
  hbar_s its mean over the m segments,

      K[a, s, b, t] = <h_s(sigma^a) - hbar_s, h_t(sigma^b) - hbar_t>,

  one [m S, 2 |theta|] x [2 |theta|, m S] matmul. For a pair (i, j), M = K_ii + K_jj - K_ij - K_ji
  (blocks K_ab = K[a, :, b, :]) is the S x S matrix of the second-order KL
  1/2 lambda^2 w^T M w (module docstring); the centring leaves M unchanged and keeps K's entries
  at the scale of M's.

  Args:
    q_flat: phi as flat [|theta|] vectors.
    eps_flat: the noise, [S, |theta|].
    grads: G [m, S, |theta|].

  Returns:
    K [m, S, m, S]; memory (m S)^2 floats, besides the [m S, 2 |theta|] h it is formed from.
  """
  num_segments, num_samples, num_params = grads.shape
  sigma = jax.nn.softplus(q_flat.rho)
  centred = grads - jnp.mean(grads, axis=0)
  h = jnp.concatenate([centred * sigma, centred * (sigma * eps_flat * (0.5**0.5))], axis=-1)
  h = h.reshape(num_segments * num_samples, 2 * num_params)
  return (h @ h.T).reshape(num_segments, num_samples, num_segments, num_samples)


def _terms_from_gram(gram: jax.Array, returns: jax.Array, ij: jax.Array, log_tie: jax.Array,
                     step_size: float) -> tuple[jax.Array, jax.Array]:
  """(probs [3], kls [3]) of one pair ij [2] of the second-order estimator, from the segments'
  returns [m, S] and ``_second_order_gram`` K [m, S, m, S]: KL_mu = 1/2 lambda^2 w_mu^T M w_mu."""
  probs, weights = _outcome_weights(index_difference(returns, ij), log_tie)   # [3], [3, S]
  i, j = ij[0], ij[1]
  # (K_ii + K_jj) - (K_ij + K_ji): exactly 0 for i == j.
  m_ij = (gram[i, :, i] + gram[j, :, j]) - (gram[i, :, j] + gram[j, :, i])   # [S, S]
  quad = jnp.einsum("os,st,ot->o", weights, m_ij, weights)
  return probs, 0.5 * step_size**2 * jnp.maximum(quad, 0.0)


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
                                  estimator: str = "second_order", chunk_size: int = 1024,
                                  method: str = "gram") -> InfoGainTerms:
  """``info_gain_terms_from_noise`` of the pairs ``segments[index]``, one backward pass per
  segment and sample instead of one per pair and sample.

  d is linear in the two returns, so grad_theta d(theta_s) = G_s(sigma^i) - G_s(sigma^j) with
  G_s(sigma) = grad_theta R(sigma; theta_s). The returns R [m, S] and gradients G [m, S, |theta|]
  of the m segments are computed first (``chunk_size`` segments at a time), then every pair
  (i, j) takes d_s = R[i, s] - R[j, s] and, by ``method``:

  * ``gram`` (second_order only; the default): the KLs 1/2 lambda^2 w_mu^T M w_mu from the S x S
    blocks of one Gram matrix K [m, S, m, S] of the centred, scaled gradients
    (``_second_order_gram``; the algebra is in the module docstring), O(S^2) per pair after one
    (m S) x 2 |theta| x (m S) matmul.
  * ``gather``: grad d = G[i] - G[j], then the per-pair arithmetic of gathered pairs, O(S |theta|)
    per pair. The ``exact`` estimator always takes this path.

  The result equals ``info_gain_terms_from_noise(q, eps, segments[index], ...)`` up to float
  rounding (a pair (i, i) of a segment with itself gives IG = 0 exactly on both paths), with m
  backward passes per sample over one segment each instead of N over two.

  Memory: G holds m * S * |theta| entries at once, bounded by the static m (e.g. 64 * 8 * 4545 =
  2.3M floats, 9.3 MB in float32). ``gather``: each chunk of pairs adds chunk_size * S * |theta|
  more for the gathered G[i] - G[j]. ``gram``: the scaled gradients h, 2 m S |theta| entries, and
  K, (m S)^2 (m = 64, S = 8: 4.7M and 0.26M; m = 448: 32.6M and 12.8M, 130 MB and 51 MB), then
  4 S^2 per pair of a chunk. Each chunk of segments adds as much as a chunk of gathered pairs for
  its backward passes.

  Args:
    q: the reward posterior ``MeanField``.
    eps: the noise, params-shaped, every leaf [S, ...] (``posterior_noise``).
    segments: the candidate segments [m, T, D].
    index: the pairs as segment indices [N, 2] int32 (column 0 is sigma^1, the "left" one).
    log_tie: psi of the label model, scalar.
    step_size: lambda > 0 (a float or a traced scalar).
    estimator: ``second_order`` or ``exact``, static.
    chunk_size: segments, then pairs, per chunk, static.
    method: ``gram`` or ``gather``, static; used by ``second_order`` (``exact`` gathers).

  Returns:
    ``InfoGainTerms`` with probs [N, 3] and kls [N, 3].

  Raises:
    ValueError: for an unknown estimator or method.
  """
  _kl_fn(estimator)  # Fail on an unknown estimator or method before tracing.
  _check_method(method)
  thetas, q_flat, eps_flat = _flat_posterior(q, eps)
  returns, grads = map_pairs(lambda segment: _segment_gradients(thetas, segment), segments,
                             chunk_size)                              # [m, S], [m, S, |theta|]
  if estimator == "second_order" and method == "gram":
    gram = _second_order_gram(q_flat, eps_flat, grads)                 # [m, S, m, S]
    probs, kls = map_pairs(lambda ij: _terms_from_gram(gram, returns, ij, log_tie, step_size),
                           index, chunk_size)
    return InfoGainTerms(probs=probs, kls=kls)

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
                             chunk_size: int = 1024, method: str = "gram") -> InfoGainTerms:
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
    method: ``gram`` or ``gather``, static; used by ``second_order`` (``exact`` gathers).

  Returns:
    ``InfoGainTerms`` with probs [N, 3] and kls [N, 3].

  Raises:
    ValueError: for an unknown estimator or method.
  """
  return info_gain_terms_from_segments(q, posterior_noise(q, key, num_samples), segments, index,
                                       log_tie, step_size=step_size, estimator=estimator,
                                       chunk_size=chunk_size, method=method)


def info_gain_segments(q: bnn.MeanField, segments: jax.Array, index: jax.Array, key: PRNGKey,
                       log_tie: jax.Array, *, num_samples: int, step_size: float,
                       estimator: str = "second_order", chunk_size: int = 1024,
                       method: str = "gram") -> jax.Array:
  """``info_gain`` of the pairs ``segments[index]`` (segments [m, T, D], index [N, 2]), nats, [N].

  Equal to ``info_gain(q, segments[index], ...)`` up to float rounding, with one backward pass
  per segment and sample instead of one per pair and sample; see
  ``info_gain_terms_from_segments`` (and there for ``method``, the second-order estimator's
  ``gram`` or ``gather``).
  """
  terms = info_gain_terms_segments(q, segments, index, key, log_tie, num_samples=num_samples,
                                   step_size=step_size, estimator=estimator,
                                   chunk_size=chunk_size, method=method)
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
