"""What every benchmark's JSON records of how it was run."""

import os
import sys
from importlib import metadata


def command_line() -> str:
  """``python`` and this process's arguments, each absolute path cut to its last part (a result
  records the command, not the folders of the machine it ran on)."""
  return "python " + " ".join(os.path.basename(a) if os.path.isabs(a) else a for a in sys.argv)


def versions() -> dict:
  """The installed versions of jax and of the libraries a benchmark's figures depend on (None
  for one that is not installed)."""
  out = {}
  for dist in ("jax", "jaxlib", "brax", "mujoco", "mujoco-mjx", "flax", "optax"):
    try:
      out[dist] = metadata.version(dist)
    except metadata.PackageNotFoundError:
      out[dist] = None
  return out
