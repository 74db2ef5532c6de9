"""The bootstrap ensemble baseline: K MLPs with stacked parameters, vmapped over members.

Every leaf of the ensemble's parameters has a leading member axis [K, ...]. Member k is trained
on its own bootstrap resample of the labels (Christiano et al. 2017): slot i of the label buffer
carries a Poisson(1) count c_ki, and member k's minibatches draw slot i with probability
prop. to valid_i * c_ki (the Poisson bootstrap: as N grows, the counts of a multinomial resample
of N labels tend to independent Poisson(1) counts). The counts are a fixed function of the
member's bootstrap key and the slot, so they stay the same from one fit to the next as the
buffer fills. The spread of the members' predictions is what the ensemble-disagreement query
baseline reads.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from infomax.reward import mlp, networks
from infomax.reward.buffer import LabelBuffer, PairBatch, sample_batch
from infomax.types import PRNGKey


def init_ensemble(key: PRNGKey, input_size: int, hidden: tuple[int, ...],
                  ensemble_size: int) -> networks.Params:
  """K independently initialised MLPs, each leaf stacked [K, ...]."""
  keys = jax.random.split(key, ensemble_size)
  return jax.vmap(lambda k: networks.init_mlp(k, input_size, hidden))(keys)


def predict_members(params: networks.Params, x: jax.Array) -> jax.Array:
  """Every member's rewards: inputs [..., D] -> [K, ...]."""
  return jax.vmap(networks.apply_mlp, in_axes=(0, None))(params, x)


def bootstrap_weights(bootstrap_keys: jax.Array, capacity: int) -> jax.Array:
  """Per-member, per-slot Poisson(1) bootstrap counts [K, N] from keys [K, 2]."""
  return jax.vmap(lambda k: jax.random.poisson(k, 1.0, (capacity,)).astype(jnp.float32))(
      bootstrap_keys)


def sample_member_batches(buffer: LabelBuffer, key: PRNGKey, batch_size: int,
                          weights: jax.Array) -> PairBatch:
  """One minibatch per member, leaves [K, B, ...], each member with its own key.

  Args:
    buffer: the label buffer, capacity N.
    key: PRNG key, split into one key per member.
    batch_size: B, static.
    weights: bootstrap counts [K, N]. A member whose counts are zero on every valid slot
      (possible with very few labels) falls back to uniform sampling of the valid slots rather
      than learning nothing.

  Returns:
    A ``PairBatch`` with leaves [K, B, ...].
  """
  keys = jax.random.split(key, weights.shape[0])
  valid = buffer.valid.astype(jnp.float32)
  has_data = jnp.sum(valid * weights, axis=1, keepdims=True) > 0
  weights = jnp.where(has_data, weights, 1.0)
  return jax.vmap(lambda k, w: sample_batch(buffer, k, batch_size, w))(keys, weights)


def ensemble_loss(params: networks.Params,
                  batch: PairBatch) -> tuple[jax.Array, dict[str, jax.Array]]:
  """Sum over members of each member's ``mlp.mle_loss`` on its own minibatch [K, B, ...].

  The sum's gradient with respect to member k is that of member k's own loss, and Adam acts
  elementwise, so one Adam over the stacked parameters trains the K members independently.

  Returns:
    ``(loss, metrics)`` with ``nll`` the members' mean loss.
  """
  losses, _ = jax.vmap(mlp.mle_loss)(params, batch)
  return jnp.sum(losses), {"nll": jnp.mean(losses)}
