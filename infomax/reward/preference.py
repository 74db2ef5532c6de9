"""The preference likelihood of the seed's section 4.1 (Bradley-Terry on segment returns).

A segment sigma = ((o_1, a_1), ..., (o_T, a_T)) has predicted return
R(sigma) = sum_t r_hat(o_t, a_t) and, as in Christiano et al. (2017),

    P(sigma^1 > sigma^2) = exp R(sigma^1) / (exp R(sigma^1) + exp R(sigma^2))
                         = sigmoid(R(sigma^1) - R(sigma^2)).

A label is a distribution mu = (mu(sigma^1), mu(sigma^2)) over the two segments: ``LEFT`` (1, 0),
``RIGHT`` (0, 1) or ``TIE`` (1/2, 1/2). A "can't tell" answer carries no label and never enters
the data (``answer_to_label`` marks it invalid). The loss is the cross-entropy

    L = -sum_{(sigma^1, sigma^2, mu) in D} [mu(sigma^1) log P(sigma^1 > sigma^2)
                                            + mu(sigma^2) log P(sigma^2 > sigma^1)].

The seed prints it without the logarithms, a typo: without them it is not a cross-entropy and
does not reduce to Christiano et al.'s loss, which the seed says it follows. The log-probabilities
are computed as ``log_sigmoid`` of the return difference, which is exact and finite for any
difference (no ``exp`` overflow).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

LEFT = (1.0, 0.0)
"""Label mu for "left (sigma^1) is better"."""
RIGHT = (0.0, 1.0)
"""Label mu for "right (sigma^2) is better"."""
TIE = (0.5, 0.5)
"""Label mu for indifference."""

ANSWER_LEFT = 0
"""Answer code of a labeller preferring sigma^1."""
ANSWER_RIGHT = 1
"""Answer code of a labeller preferring sigma^2."""
ANSWER_TIE = 2
"""Answer code of an indifferent labeller."""
ANSWER_CANT_TELL = 3
"""Answer code of "can't tell": discarded, never a label."""


def answer_to_label(answer: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Maps answer codes to labels mu and a validity mask.

  Args:
    answer: int answer codes ``ANSWER_*``, shape [...].

  Returns:
    ``(mu, valid)``: mu [..., 2] (``LEFT``, ``RIGHT``, ``TIE``; zeros for "can't tell" and for
    unknown codes) and valid [...] bool, False for "can't tell" and unknown codes, so that
    ``buffer.add`` skips those pairs.
  """
  table = jnp.asarray([LEFT, RIGHT, TIE, (0.0, 0.0)], jnp.float32)
  valid = (answer >= ANSWER_LEFT) & (answer <= ANSWER_TIE)
  mu = table[jnp.where(valid, answer, ANSWER_CANT_TELL)]
  return mu, valid


def segment_return(rewards: jax.Array) -> jax.Array:
  """R(sigma) = sum_t r_hat(o_t, a_t): per-step rewards [..., T] -> returns [...]."""
  return jnp.sum(rewards, axis=-1)


def preference_probability(return1: jax.Array, return2: jax.Array) -> jax.Array:
  """P(sigma^1 > sigma^2) = exp R1 / (exp R1 + exp R2) = sigmoid(R1 - R2), shape [...]."""
  return jax.nn.sigmoid(return1 - return2)


def preference_log_probs(return1: jax.Array, return2: jax.Array) -> jax.Array:
  """(log P(sigma^1 > sigma^2), log P(sigma^2 > sigma^1)), stacked on a last axis: [..., 2].

  Computed as log_sigmoid(+-(R1 - R2)), finite for any return difference.
  """
  diff = return1 - return2
  return jnp.stack([jax.nn.log_sigmoid(diff), jax.nn.log_sigmoid(-diff)], axis=-1)


def preference_log_likelihood(return1: jax.Array, return2: jax.Array, mu: jax.Array) -> jax.Array:
  """Per-pair log-likelihood mu_1 log P(sigma^1 > sigma^2) + mu_2 log P(sigma^2 > sigma^1).

  Args:
    return1: predicted returns of the left segments, [...].
    return2: predicted returns of the right segments, [...].
    mu: labels, [..., 2].

  Returns:
    Log-likelihoods, [...] (<= 0; the negative of ``preference_loss``).
  """
  return jnp.sum(mu * preference_log_probs(return1, return2), axis=-1)


def preference_loss(return1: jax.Array, return2: jax.Array, mu: jax.Array) -> jax.Array:
  """Per-pair cross-entropy -(mu_1 log P(sigma^1 > sigma^2) + mu_2 log P(sigma^2 > sigma^1)), [...].

  The seed's L is the sum of this over the data set; the training losses average it over a
  minibatch (see ``infomax.reward.bnn.elbo_loss``). A tie at equal returns costs log 2.
  """
  return -preference_log_likelihood(return1, return2, mu)
