"""Chunked maps over the pair axis: bounded memory for any number of pairs."""

from __future__ import annotations

from typing import Callable

import jax


def map_pairs(fn: Callable, pairs, chunk_size: int):
  """``fn`` applied to every pair, ``chunk_size`` pairs at a time.

  ``jax.lax.map`` with ``batch_size``: a ``scan`` over chunks of ``vmap(fn)``, plus one ``vmap``
  over the remainder, so intermediates are those of one chunk whatever the number of pairs.

  Args:
    fn: a function of one pair (leaves without the leading pair axis).
    pairs: a pytree whose leaves have a leading pair axis [N, ...].
    chunk_size: pairs per chunk, static; at most N are used.

  Returns:
    ``fn``'s outputs stacked over pairs, leaves [N, ...].
  """
  num = jax.tree.leaves(pairs)[0].shape[0]
  return jax.lax.map(fn, pairs, batch_size=max(1, min(int(chunk_size), num)))
