"""A fixed-capacity buffer of labelled segment pairs, with a validity mask (static shapes).

The buffer is a first-in-first-out ring: ``add`` writes the valid pairs of a batch, in order, at
slots ``count, count + 1, ...`` modulo the capacity N, so once more than N labels have been added
the oldest are overwritten (as in Christiano et al.'s capped label buffer). Nothing is lost while
``count <= N``; size the capacity to the labelling budget to keep every label. ``count`` is the
number of labels ever added; ``valid`` marks the slots holding one, so ``sum(valid) =
min(count, N)``. Minibatches are drawn with replacement from the valid slots only.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from infomax.types import PRNGKey


class LabelBuffer(NamedTuple):
  """Labelled pairs (sigma^1, sigma^2, mu).

  Attributes:
    seg1: left segments, [N, T, D] with D = obs_dim + act_dim.
    seg2: right segments, [N, T, D].
    mu: labels (``LEFT``, ``RIGHT`` or ``TIE``), [N, 2].
    valid: slots that hold a label, [N] bool.
    count: labels ever added, int32 scalar; the next write goes to slot ``count % N``.
  """

  seg1: jax.Array
  seg2: jax.Array
  mu: jax.Array
  valid: jax.Array
  count: jax.Array


class PairBatch(NamedTuple):
  """A minibatch of labelled pairs.

  Attributes:
    seg1: left segments, [B, T, D].
    seg2: right segments, [B, T, D].
    mu: labels, [B, 2].
    weight: 1 for a real pair, 0 for padding (drawn from an empty buffer), [B].
  """

  seg1: jax.Array
  seg2: jax.Array
  mu: jax.Array
  weight: jax.Array


def init_buffer(capacity: int, segment_length: int, feature_size: int) -> LabelBuffer:
  """An empty buffer of N = ``capacity`` pairs of [T = segment_length, D = feature_size] segments.

  Raises:
    ValueError: if a size is not a positive integer.
  """
  for name, v in (("capacity", capacity), ("segment_length", segment_length),
                  ("feature_size", feature_size)):
    if int(v) != v or v < 1:
      raise ValueError(f"{name}={v!r} is invalid; allowed: an integer >= 1")
  seg = jnp.zeros((capacity, segment_length, feature_size))
  return LabelBuffer(seg1=seg, seg2=seg, mu=jnp.zeros((capacity, 2)),
                     valid=jnp.zeros((capacity,), bool), count=jnp.zeros((), jnp.int32))


def add(buffer: LabelBuffer, seg1: jax.Array, seg2: jax.Array, mu: jax.Array,
        valid: jax.Array) -> LabelBuffer:
  """Appends the pairs where ``valid``, in order, overwriting the oldest once full (FIFO ring).

  Pure and jit-compatible: the M candidate pairs have a static shape and the invalid ones
  (e.g. "can't tell" answers) are dropped by the mask, not by branching.

  Args:
    buffer: the buffer, capacity N.
    seg1: left segments, [M, T, D], M <= N.
    seg2: right segments, [M, T, D].
    mu: labels, [M, 2].
    valid: which of the M pairs to add, [M] bool.

  Returns:
    The buffer with ``sum(valid)`` more labels and ``count`` increased by as much.

  Raises:
    ValueError: if M > N (a batch would overwrite its own pairs).
  """
  capacity, m = buffer.valid.shape[0], valid.shape[0]
  if m > capacity:
    raise ValueError(f"batch of {m} pairs is invalid for a buffer of capacity {capacity}; "
                     f"allowed: at most {capacity} pairs per add")
  valid = valid.astype(bool)
  rank = jnp.cumsum(valid) - 1
  # Invalid rows go to an out-of-range slot, which mode="drop" discards.
  slot = jnp.where(valid, (buffer.count + rank) % capacity, capacity)

  def write(dst, src):
    return dst.at[slot].set(src.astype(dst.dtype), mode="drop")

  return LabelBuffer(seg1=write(buffer.seg1, seg1), seg2=write(buffer.seg2, seg2),
                     mu=write(buffer.mu, mu), valid=write(buffer.valid, valid),
                     count=buffer.count + jnp.sum(valid, dtype=jnp.int32))


def num_labels(buffer: LabelBuffer) -> jax.Array:
  """|D|, the number of labels held: ``sum(valid) = min(count, N)``, int32 scalar."""
  return jnp.sum(buffer.valid, dtype=jnp.int32)


def sample_batch(buffer: LabelBuffer, key: PRNGKey, batch_size: int,
                 weights: jax.Array | None = None) -> PairBatch:
  """Draws ``batch_size`` pairs with replacement, slot i with probability prop. to valid_i * w_i.

  Args:
    buffer: the buffer, capacity N.
    key: PRNG key.
    batch_size: B, static.
    weights: optional non-negative per-slot weights [N] (e.g. an ensemble member's bootstrap
      counts); uniform over the valid slots when None.

  Returns:
    A ``PairBatch`` of B pairs. If no valid slot has positive weight (an empty buffer), the
    pairs are arbitrary and every ``weight`` is 0, so losses that weight by it ignore them.
  """
  p = buffer.valid.astype(jnp.float32)
  if weights is not None:
    p = p * weights
  # Inverse-CDF sampling: B uniforms and a search, not the B x N Gumbel draws of a categorical.
  # Slots of zero weight own empty intervals of the cumulative sum and are never drawn.
  cdf = jnp.cumsum(p)
  total = cdf[-1]
  u = jax.random.uniform(key, (batch_size,)) * total
  idx = jnp.minimum(jnp.searchsorted(cdf, u, side="right"), p.shape[0] - 1)
  weight = jnp.where(total > 0, (p[idx] > 0).astype(jnp.float32), 0.0)
  return PairBatch(seg1=buffer.seg1[idx], seg2=buffer.seg2[idx], mu=buffer.mu[idx],
                   weight=weight)
