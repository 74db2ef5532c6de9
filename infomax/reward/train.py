"""Training a reward model: one Adam step on a minibatch, and ``fit`` as a ``lax.scan`` of steps.

Both are built from a model's loss and minibatch sampler, so the Bayesian network (negative
ELBO), the MLP (cross-entropy) and the ensemble (a sum of member cross-entropies) share them.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax

from infomax.reward.buffer import LabelBuffer, PairBatch, num_labels
from infomax.types import PRNGKey

LossFn = Callable[[Any, PairBatch, PRNGKey, jax.Array], tuple[jax.Array, dict]]
"""``loss(params, batch, key, num_data) -> (loss, metrics)``."""


class RewardState(NamedTuple):
  """A reward model's training state.

  Attributes:
    params: the model's parameters: a ``bnn.MeanField`` (bnn), ``networks.Params`` (mlp) or
      ``networks.Params`` with a leading member axis [K] (ensemble).
    opt_state: the Adam state of ``params``.
    bootstrap_keys: [K, 2] keys fixing each ensemble member's bootstrap counts over buffer slots
      (``ensemble.bootstrap_weights``); [0, 2] for models that resample nothing.
    num_updates: Adam steps taken so far, int32 scalar.
  """

  params: Any
  opt_state: optax.OptState
  bootstrap_keys: jax.Array
  num_updates: jax.Array


def make_update(loss_fn: LossFn, optimizer: optax.GradientTransformation):
  """``update(state, batch, key, num_data) -> (state, metrics)``: one optimiser step on ``loss_fn``.

  Metrics are the loss's own plus ``loss``.
  """
  grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

  def update(state: RewardState, batch: PairBatch, key: PRNGKey, num_data: jax.Array):
    (loss, metrics), grads = grad_fn(state.params, batch, key, num_data)
    updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
    new_state = state._replace(params=optax.apply_updates(state.params, updates),
                               opt_state=opt_state, num_updates=state.num_updates + 1)
    return new_state, {"loss": loss, **metrics}

  return update


def make_fit(update, draw_batch: Callable[[Any, LabelBuffer, PRNGKey], PairBatch],
             slot_weights: Callable[[RewardState, LabelBuffer], Any]):
  """``fit(state, buffer, key, num_steps) -> (state, metrics)``: ``num_steps`` minibatch steps.

  ``slot_weights(state, buffer)`` gives the per-slot sampling weights (None for uniform; the
  ensemble's bootstrap counts), computed once per fit, outside the scan, since the state's
  bootstrap keys do not change during it. Each step splits its key into ``k_batch`` (the
  minibatch, ``draw_batch(weights, buffer, k_batch)``, from the buffer's valid labels) and
  ``k_update`` (the loss's own randomness). |D| is the buffer's ``num_labels``. ``num_steps`` is
  static (``jax.jit(fit, static_argnames="num_steps")``); the metrics are stacked over steps,
  each leaf [num_steps].
  """

  def fit(state: RewardState, buffer: LabelBuffer, key: PRNGKey, num_steps: int):
    num_data = num_labels(buffer)
    weights = slot_weights(state, buffer)

    def step(state, k):
      k_batch, k_update = jax.random.split(k)
      return update(state, draw_batch(weights, buffer, k_batch), k_update, num_data)

    return jax.lax.scan(step, state, jax.random.split(key, num_steps))

  return fit


def no_bootstrap_keys() -> jax.Array:
  """The empty [0, 2] ``bootstrap_keys`` of models without bootstrap resampling."""
  return jnp.zeros((0, 2), jnp.uint32)
