"""What every benchmark's JSON records of how it was run."""

import os
import sys


def command_line() -> str:
  """``python`` and this process's arguments, each absolute path cut to its last part (a result
  records the command, not the folders of the machine it ran on)."""
  return "python " + " ".join(os.path.basename(a) if os.path.isabs(a) else a for a in sys.argv)
