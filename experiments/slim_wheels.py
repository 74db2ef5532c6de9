"""Shrink the wheels carried to a GPU machine (``.whl/``) so the working tree stays under the
device tool's 64 MiB: drop the packages a headless run never imports (GLFW, PyOpenGL, Flask and
websockets, which only the viewers and the labelling page use) and rewrite the MuJoCo wheel
without its viewers (``mujoco/experimental/``, ``_simulate``, ``_render_filament``), which
neither MJX nor Brax imports (26.7 MB to 8.6 MB for mujoco 3.17.0).

Usage: python experiments/slim_wheels.py [.whl]
"""

from __future__ import annotations

import glob
import os
import sys
import zipfile

DROP_PACKAGES = ("glfw-", "pyopengl-", "flask-", "flask_cors-", "websockets-")


def _viewer_file(name: str) -> bool:
  return (name.startswith("mujoco/experimental/") or "/_simulate." in name
          or "/_render_filament." in name)


def slim_mujoco(path: str) -> tuple[int, int]:
  """Rewrite the wheel at ``path`` without MuJoCo's viewer files (their RECORD lines too).
  Returns (bytes before, bytes after)."""
  before = os.path.getsize(path)
  tmp = path + ".tmp"
  with zipfile.ZipFile(path) as zin, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
    for info in zin.infolist():
      if _viewer_file(info.filename):
        continue
      data = zin.read(info)
      if info.filename.endswith(".dist-info/RECORD"):
        lines = data.decode().splitlines()
        data = ("\n".join(l for l in lines if not _viewer_file(l.split(",")[0])) + "\n").encode()
      zout.writestr(info, data)
  os.replace(tmp, path)
  return before, os.path.getsize(path)


def main(argv=None) -> int:
  folder = ((argv if argv is not None else sys.argv[1:]) or [".whl"])[0]
  if not os.path.isdir(folder):
    raise SystemExit(f"{folder}: no such folder (run ../shared/tools/gpu-wheels.sh first)")
  for path in sorted(glob.glob(os.path.join(folder, "*.whl"))):
    name = os.path.basename(path).lower()
    if name.startswith(DROP_PACKAGES):
      os.remove(path)
      print(f"dropped {os.path.basename(path)}")
    elif name.startswith("mujoco-"):
      before, after = slim_mujoco(path)
      print(f"{os.path.basename(path)}: {before / 1e6:.1f} MB -> {after / 1e6:.1f} MB")
  total = sum(os.path.getsize(p) for p in glob.glob(os.path.join(folder, "*.whl")))
  print(f"{folder}: {total / 2**20:.1f} MiB")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
