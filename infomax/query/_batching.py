"""Chunked maps over the pair axis: bounded memory for any number of pairs."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from infomax import sharding


def map_pairs(fn: Callable, pairs, chunk_size: int):
  """``fn`` applied to every pair, ``chunk_size`` pairs at a time.

  The N pairs are padded (with zeros) to a whole number of chunks and mapped by a ``lax.scan``
  over chunks of ``vmap(fn)``, so intermediates are those of one chunk whatever N is, and one
  chunk body is compiled (``lax.map``'s ``batch_size`` would compile a second one for the
  remainder). A single chunk is a plain ``vmap``. The padded pairs' outputs are dropped. Under
  a mesh (``sharding.shard``) a chunk is rounded up to a multiple of the batch devices and split
  over them.

  Args:
    fn: a function of one pair (leaves without the leading pair axis).
    pairs: a pytree whose leaves have a leading pair axis [N, ...].
    chunk_size: pairs per chunk, static; at most N are used.

  Returns:
    ``fn``'s outputs stacked over pairs, leaves [N, ...].
  """
  num = jax.tree.leaves(pairs)[0].shape[0]
  devices = sharding.batch_devices()
  chunk = max(1, min(int(chunk_size), num))
  chunk = -(-chunk // devices) * devices
  num_chunks = -(-num // chunk)
  if num_chunks == 1 and devices == 1:
    return jax.vmap(fn)(pairs)
  pad = num_chunks * chunk - num

  def split(x):
    x = jnp.pad(x, [(0, pad)] + [(0, 0)] * (x.ndim - 1)) if pad else x
    return x.reshape((num_chunks, chunk) + x.shape[1:])

  chunks = sharding.constrain(jax.tree.map(split, pairs), 1, "pairs per chunk")
  out = jax.lax.map(jax.vmap(fn), chunks)
  return jax.tree.map(lambda y: y.reshape((num_chunks * chunk,) + y.shape[2:])[:num], out)
