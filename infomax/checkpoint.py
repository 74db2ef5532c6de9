"""Saving and restoring a run's full state with orbax-checkpoint (atomic, newest kept).

Leaves may be global arrays sharded over several devices and processes (``infomax.sharding``):
with several processes every process calls ``save`` / ``restore`` on one shared folder, each
writes and reads its own shards, and orbax's primary process (0) writes the metadata and
commits. A checkpoint does not record the mesh: ``restore`` lays the arrays out as the abstract
tree's shardings say, so a run may continue on another number of devices.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp


def _nonempty(tree: Any) -> dict[str, Any]:
  """The leaves of ``tree`` that hold data, keyed by flat index (orbax refuses zero-size
  arrays, e.g. the empty bootstrap keys of a non-ensemble reward model)."""
  return {str(i): leaf for i, leaf in enumerate(jax.tree.leaves(tree)) if np.size(leaf) > 0}


def _manager(directory: str, max_to_keep: int = 2) -> ocp.CheckpointManager:
  options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True,
                                         enable_async_checkpointing=False)
  return ocp.CheckpointManager(os.path.abspath(directory), options=options)


def save(directory: str, step: int, tree: Any) -> None:
  """Writes ``tree`` as checkpoint ``step`` under ``directory``.

  orbax writes to a temporary folder and renames it when complete, so a crash mid-save leaves the
  previous checkpoint intact; the two newest are kept.
  """
  with _manager(directory) as mngr:
    mngr.save(step, args=ocp.args.StandardSave(_nonempty(tree)), force=True)
    mngr.wait_until_finished()


def latest_step(directory: str) -> int | None:
  """The newest complete checkpoint's step, or None if there is none."""
  if not os.path.isdir(directory):
    return None
  with _manager(directory) as mngr:
    return mngr.latest_step()


def restore(directory: str, abstract_tree: Any, step: int | None = None) -> tuple[int, Any]:
  """Restores checkpoint ``step`` (default: the newest) into the structure of ``abstract_tree``.

  Leaves of ``abstract_tree`` that carry a sharding (``jax.eval_shape`` of a sharded init) come
  back as global arrays laid out so; zero-size leaves come back as numpy zeros.

  Raises:
    FileNotFoundError: if ``directory`` holds no checkpoint.
  """
  with _manager(directory) as mngr:
    step = mngr.latest_step() if step is None else step
    if step is None:
      raise FileNotFoundError(f"no checkpoint in {directory!r}")
    saved = mngr.restore(step, args=ocp.args.StandardRestore(_nonempty(abstract_tree)))
  leaves, treedef = jax.tree.flatten(abstract_tree)
  leaves = [saved[str(i)] if str(i) in saved else np.zeros(leaf.shape, leaf.dtype)
            for i, leaf in enumerate(leaves)]
  return step, jax.tree.unflatten(treedef, leaves)
