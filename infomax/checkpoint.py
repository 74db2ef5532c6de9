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
  return ocp.CheckpointManager(os.path.abspath(directory), options=options,
                               item_handlers=ocp.StandardCheckpointHandler())


def _check_fits(directory: str, step: int, stored: Any, abstract_tree: Any) -> None:
  """Raises ValueError naming the first array where checkpoint ``step`` (its metadata
  ``stored``: flat index -> shape, dtype) and ``abstract_tree`` differ."""
  wanted = _nonempty(abstract_tree)
  paths = [path for path, _ in jax.tree_util.tree_flatten_with_path(abstract_tree)[0]]
  where = f"checkpoint {step} in {directory!r}"
  hint = ("it was written by another version of infomax or another configuration; start a "
          "new run with --out, or resume with the version that wrote it")
  for key, leaf in wanted.items():
    name = jax.tree_util.keystr(paths[int(key)])
    if key not in stored:
      raise ValueError(f"{where} holds {len(stored)} arrays, this run's state {len(wanted)}; "
                       f"it has nothing for {name} {tuple(leaf.shape)}: {hint}")
    shape, dtype = tuple(stored[key].shape), np.dtype(stored[key].dtype)
    if shape != tuple(leaf.shape) or dtype != np.dtype(leaf.dtype):
      raise ValueError(f"{where}: array {key} is {dtype}{list(shape)}, this run's state wants "
                       f"{np.dtype(leaf.dtype)}{list(leaf.shape)} for {name}: {hint}")
  if len(stored) != len(wanted):
    raise ValueError(f"{where} holds {len(stored)} arrays, this run's state {len(wanted)}: "
                     f"{hint}")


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
    ValueError: if the checkpoint's arrays do not fit ``abstract_tree`` (their number, shapes
      or dtypes differ, e.g. a checkpoint of another infomax version); names the first one.
  """
  with _manager(directory) as mngr:
    step = mngr.latest_step() if step is None else step
    if step is None:
      raise FileNotFoundError(f"no checkpoint in {directory!r}")
    _check_fits(directory, step, mngr.item_metadata(step), abstract_tree)
    saved = mngr.restore(step, args=ocp.args.StandardRestore(_nonempty(abstract_tree)))
  leaves, treedef = jax.tree.flatten(abstract_tree)
  leaves = [saved[str(i)] if str(i) in saved else np.zeros(leaf.shape, leaf.dtype)
            for i, leaf in enumerate(leaves)]
  return step, jax.tree.unflatten(treedef, leaves)
