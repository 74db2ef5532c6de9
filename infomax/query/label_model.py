"""The three-outcome label model p_psi(mu | sigma^1, sigma^2): Davidson's ties on the posterior.

A label has three outcomes mu in {left, right, tie} (the seed's section 3). Given a reward
function theta with return difference d = R(sigma^1) - R(sigma^2), Davidson's (1970) extension of
Bradley-Terry to ties is

    P(left)  = e^{R1} / Z,   P(right) = e^{R2} / Z,   P(tie) = nu e^{(R1 + R2) / 2} / Z,

i.e. p(mu | d, psi) = softmax(d / 2, -d / 2, psi) with psi = log nu. As psi -> -inf it is the
Bradley-Terry likelihood of ``infomax.reward.preference`` (P(left) = sigmoid(d)). The label model
of the seed's Algorithm 1 (line 9) is its posterior predictive, estimated from S samples
theta_s ~ q(theta; phi) shared by all pairs:

    p_psi(mu | sigma^1, sigma^2) = E_q[p(mu | d_theta, psi)] ~ (1 / S) sum_s p(mu | d_s, psi),

with psi fitted by maximum likelihood on the collected labels (``fit_label_model``). The same
per-sample likelihood p(mu | d, psi) is the one-label likelihood of the information-gain step
(``info_gain``) and of BALD, so the three agree on what a label says. With psi at its lower bound
(no ties seen) that step is the gradient of the Bradley-Terry log-likelihood the network is
trained on; with ties in the data the network's ELBO still scores a tie as the soft label
(1/2, 1/2) of Bradley-Terry, whose d-gradient 1/2 - sigmoid(d) differs from Davidson's
-(P(left) - P(right)) / 2 only through the tie mass in the denominator.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from infomax.query._batching import map_pairs
from infomax.query.posterior import perturb, posterior_noise
from infomax.reward import bnn, networks, preference
from infomax.reward.buffer import LabelBuffer
from infomax.types import PRNGKey

LEFT_OUTCOME = 0
"""Index of "left (sigma^1) is better" on an outcome axis of size 3."""
RIGHT_OUTCOME = 1
"""Index of "right (sigma^2) is better"."""
TIE_OUTCOME = 2
"""Index of indifference."""
NUM_OUTCOMES = 3

_MAX_NEWTON_STEP = 2.0  # A bound on |delta psi| per Newton step, for flat or convex stretches.


class LabelModel(NamedTuple):
  """The fitted tie model.

  Attributes:
    log_tie: psi = log nu, float32 scalar; P(tie) at d = 0 is nu / (2 + nu).
  """

  log_tie: jax.Array


def init_label_model(log_tie: float) -> LabelModel:
  """A label model with psi = ``log_tie`` (e.g. ``QueryConfig.log_tie_min``: no ties yet)."""
  return LabelModel(log_tie=jnp.asarray(log_tie, jnp.float32))


def outcome_log_probs(diff: jax.Array, log_tie: jax.Array) -> jax.Array:
  """log p(mu | d, psi) = log_softmax(d / 2, -d / 2, psi) for mu = left, right, tie.

  Args:
    diff: return differences d = R(sigma^1) - R(sigma^2), [...].
    log_tie: psi, scalar (``-inf`` gives Bradley-Terry exactly).

  Returns:
    Log-probabilities [..., 3], finite for any finite d and psi.
  """
  half = 0.5 * diff
  logits = jnp.stack([half, -half, jnp.broadcast_to(log_tie, diff.shape)], axis=-1)
  # log_softmax as z - m - log1p(sum of the other exp(z_j - m)), m the largest logit: unlike
  # m + log(sum) this keeps full relative precision for log-probabilities near 0 (a confident
  # prediction), as Bradley-Terry's log_sigmoid does. m is taken at the argmax, not by max, so
  # that its gradient goes to that one logit and autodiff is exact when logits tie.
  top = jnp.argmax(logits, axis=-1)[..., None]
  m = jnp.take_along_axis(logits, top, axis=-1)
  others = jnp.where(jnp.arange(NUM_OUTCOMES) == top, 0.0, jnp.exp(logits - m))
  return logits - m - jnp.log1p(jnp.sum(others, axis=-1, keepdims=True))


def outcome_scores(diff: jax.Array, log_tie: jax.Array) -> jax.Array:
  """d/dd log p(mu | d, psi) for the three outcomes, [..., 3].

  With logits z = (d/2, -d/2, psi), dz/dd = (1/2, -1/2, 0) and

      d log p_k / dd = dz_k/dd - sum_j p_j dz_j/dd = dz_k/dd - (p_left - p_right) / 2,

  so (1/2 - h, -1/2 - h, -h) with h = (p_left - p_right) / 2. At psi = -inf this is
  (1 - sigmoid(d), -sigmoid(d), 1/2 - sigmoid(d)), the Bradley-Terry scores. These scalars are
  all that distinguishes the three outcomes' one-step updates (``info_gain``).
  """
  p = jnp.exp(outcome_log_probs(diff, log_tie))
  h = 0.5 * (p[..., LEFT_OUTCOME] - p[..., RIGHT_OUTCOME])
  return jnp.stack([0.5 - h, -0.5 - h, -h], axis=-1)


def outcome_curvature(diff: jax.Array, log_tie: jax.Array) -> jax.Array:
  """h(d) = -d^2 log p(mu | d, psi) / dd^2, the same for all three outcomes, [...].

  The Hessian of log p_k in the logits z = (d/2, -d/2, psi) is -(diag(p) - p p^T) whatever k,
  so h = Var_p(dz/dd) = (p_left + p_right) / 4 - (p_left - p_right)^2 / 4 >= 0; at psi = -inf,
  p(1 - p) with p = sigmoid(d). The Newton step of ``laplace_gain`` uses it beside
  ``outcome_scores``.
  """
  p = jnp.exp(outcome_log_probs(diff, log_tie))
  both = p[..., LEFT_OUTCOME] + p[..., RIGHT_OUTCOME]
  gap = p[..., LEFT_OUTCOME] - p[..., RIGHT_OUTCOME]
  return jnp.maximum(0.25 * both - 0.25 * jnp.square(gap), 0.0)


def predictive_log_probs(diffs: jax.Array, log_tie: jax.Array) -> jax.Array:
  """log p_psi(mu | sigma^1, sigma^2) = log (1/S) sum_s p(mu | d_s, psi).

  Args:
    diffs: return differences under S posterior samples, [S, ...].
    log_tie: psi, scalar.

  Returns:
    Log-probabilities of the posterior predictive, [..., 3].
  """
  num_samples = diffs.shape[0]
  return (jax.nn.logsumexp(outcome_log_probs(diffs, log_tie), axis=0)
          - jnp.log(jnp.float32(num_samples)))


def label_outcomes(mu: jax.Array) -> jax.Array:
  """Outcome weights (left, right, tie) of labels mu = (mu_1, mu_2), [..., 2] -> [..., 3].

  With m = min(mu_1, mu_2): (mu_1 - m, mu_2 - m, 2 m), so ``LEFT`` (1, 0) -> (1, 0, 0),
  ``RIGHT`` (0, 1) -> (0, 1, 0) and ``TIE`` (1/2, 1/2) -> (0, 0, 1); the weights sum to
  mu_1 + mu_2.
  """
  m = jnp.minimum(mu[..., 0], mu[..., 1])
  return jnp.stack([mu[..., 0] - m, mu[..., 1] - m, 2.0 * m], axis=-1)


def tie_log_likelihood(log_tie: jax.Array, diffs: jax.Array, outcomes: jax.Array,
                       valid: jax.Array) -> jax.Array:
  """L(psi) = sum_n valid_n sum_k w_nk log p_psi(k | sigma^1_n, sigma^2_n), scalar.

  Args:
    log_tie: psi, scalar.
    diffs: return differences of the labelled pairs under S posterior samples, [S, N].
    outcomes: outcome weights w (``label_outcomes``), [N, 3].
    valid: which pairs are labels, [N] bool.
  """
  log_p = predictive_log_probs(diffs, log_tie)
  return jnp.sum(jnp.where(valid, jnp.sum(outcomes * log_p, axis=-1), 0.0))


def fit_log_tie(diffs: jax.Array, outcomes: jax.Array, valid: jax.Array, *, log_tie_min: float,
                log_tie_max: float, num_steps: int) -> jax.Array:
  """The maximum-likelihood psi on [log_tie_min, log_tie_max]: Newton's method on 1-D L(psi).

  It starts at the exact answer for d = 0 (every pair predicted even): there P(tie) =
  nu / (2 + nu), so the tie fraction f gives nu = 2 f / (1 - f). Each step is
  -L'(psi) / L''(psi) where L'' < 0, else a step of ``_MAX_NEWTON_STEP`` uphill; steps are clipped
  to that size and psi to the bounds. With no ties L is decreasing and psi ends at
  ``log_tie_min``.

  Args:
    diffs: [S, N] return differences (see ``tie_log_likelihood``).
    outcomes: [N, 3] outcome weights.
    valid: [N] bool.
    log_tie_min: lower bound of psi.
    log_tie_max: upper bound of psi.
    num_steps: Newton steps, static.

  Returns:
    psi, float32 scalar.
  """
  weight = jnp.where(valid[:, None], outcomes, 0.0)
  tie_fraction = jnp.sum(weight[:, TIE_OUTCOME]) / jnp.maximum(jnp.sum(weight), 1e-12)
  psi0 = jnp.clip(jnp.log(2.0 * tie_fraction) - jnp.log1p(-tie_fraction), log_tie_min,
                  log_tie_max)
  grad = jax.grad(tie_log_likelihood)
  hess = jax.grad(grad)

  def step(psi, _):
    g = grad(psi, diffs, outcomes, valid)
    h = hess(psi, diffs, outcomes, valid)
    newton = jnp.where(h < 0, -g / jnp.where(h < 0, h, -1.0), jnp.sign(g) * _MAX_NEWTON_STEP)
    delta = jnp.clip(newton, -_MAX_NEWTON_STEP, _MAX_NEWTON_STEP)
    return jnp.clip(psi + delta, log_tie_min, log_tie_max), None

  psi, _ = jax.lax.scan(step, psi0, None, length=num_steps)
  return psi


def predicted_return(theta: networks.Params, segments: jax.Array) -> jax.Array:
  """R(sigma; theta) = sum_t r_hat(sigma_t; theta): segments [..., T, D] -> returns [...]."""
  return preference.segment_return(networks.apply_mlp(theta, segments))


def return_difference(theta: networks.Params, pairs: jax.Array) -> jax.Array:
  """d(theta) = R(sigma^1; theta) - R(sigma^2; theta): pairs [..., 2, T, D] -> [...]."""
  returns = predicted_return(theta, pairs)
  return returns[..., 0] - returns[..., 1]


def return_differences(thetas: networks.Params, pairs: jax.Array) -> jax.Array:
  """d_s for S parameter draws (leading axis [S] on every leaf): pairs [..., 2, T, D] -> [S, ...].

  Both segments of a pair are scored by the same theta_s.
  """
  return jax.vmap(return_difference, in_axes=(0, None))(thetas, pairs)


def segment_returns(thetas: networks.Params, segments: jax.Array,
                    chunk_size: int = 1024) -> jax.Array:
  """R(sigma_i; theta_s) of m segments under S parameter draws, ``chunk_size`` segments at a time.

  The pair scorers' shared part when the N candidate pairs are drawn from m segments: the
  difference of a pair (i, j) under theta_s is then R[i, s] - R[j, s], and m forward passes per
  draw serve all N pairs.

  Args:
    thetas: parameters, leading axis [S] on every leaf.
    segments: [m, T, D].
    chunk_size: segments per chunk, static (``map_pairs``).

  Returns:
    Returns [m, S].
  """
  return map_pairs(lambda segment: jax.vmap(predicted_return, in_axes=(0, None))(thetas, segment),
                   segments, chunk_size)


def index_difference(returns: jax.Array, index: jax.Array) -> jax.Array:
  """d = R[i] - R[j] of one pair of segment indices: returns [m, ...], index [2] -> [...]."""
  return returns[index[0]] - returns[index[1]]


def fit_label_model(q: bnn.MeanField, buffer: LabelBuffer, key: PRNGKey, *, num_samples: int,
                    log_tie_min: float, log_tie_max: float, num_steps: int,
                    chunk_size: int = 1024) -> LabelModel:
  """Fits psi by maximum likelihood on the buffer's labels (the seed's Algorithm 1, line 9).

  The likelihood is that of the posterior predictive under S samples theta_s ~ q drawn from
  ``key`` (``tie_log_likelihood``); see ``fit_log_tie`` for the optimiser.

  Args:
    q: the reward posterior.
    buffer: the labels, capacity N.
    key: PRNG key for the posterior samples.
    num_samples: S, static.
    log_tie_min: lower bound of psi.
    log_tie_max: upper bound of psi.
    num_steps: Newton steps, static.
    chunk_size: labelled pairs evaluated at once, static (bounds the activations' memory).

  Returns:
    The fitted ``LabelModel``.
  """
  return fit_label_model_particles(perturb(q, posterior_noise(q, key, num_samples)), buffer,
                                   log_tie_min=log_tie_min, log_tie_max=log_tie_max,
                                   num_steps=num_steps, chunk_size=chunk_size)


def fit_label_model_particles(thetas: networks.Params, buffer: LabelBuffer, *,
                              log_tie_min: float, log_tie_max: float, num_steps: int,
                              chunk_size: int = 1024) -> LabelModel:
  """``fit_label_model`` with the posterior given as S parameter draws (leading axis [S] on
  every leaf): BNN samples, or ``reward.laplace.sample_params``' networks."""
  pairs = jnp.stack([buffer.seg1, buffer.seg2], axis=1)  # [N, 2, T, D]
  diffs = map_pairs(lambda pair: return_differences(thetas, pair), pairs, chunk_size).T
  psi = fit_log_tie(diffs, label_outcomes(buffer.mu), buffer.valid, log_tie_min=log_tie_min,
                    log_tie_max=log_tie_max, num_steps=num_steps)
  return LabelModel(log_tie=psi)
