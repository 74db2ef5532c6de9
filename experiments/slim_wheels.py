"""Shrink the wheels carried to a GPU machine (``.whl/``) so the working tree stays under the
device tool's 64 MiB: drop the packages a headless run never imports (GLFW, PyOpenGL, Flask and
websockets, which only the viewers and the labelling page use), rewrite the MuJoCo wheel
without its viewers (``mujoco/experimental/``, ``_simulate``, ``_render_filament``), which
neither MJX nor Brax imports (26.7 MB to 8.6 MB for mujoco 3.17.0), and the MJX wheel without
its test models (``mujoco/mjx/test_data/``, which only MJX's own tests load; 7.3 MB to 0.7 MB
for mujoco-mjx 3.17.0), and TensorFlow Probability's wheel without its NumPy substrate
(``tensorflow_probability/substrates/numpy/``; distrax imports the JAX one only; 7.0 MB to 4.9
MB for tfp-nightly 0.26.0.dev20261208). Then it lists what the
remaining wheels require (``Requires-Dist``, for CPython 3.12 on x86-64 Linux, no extras) that
none of them provides: the GPU image must have those, or they go on ``gpu-wheels.sh``'s line
(``tfp-nightly``'s ``decorator`` is one the image lacks).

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


def _mjx_test_file(name: str) -> bool:
  return name.startswith("mujoco/mjx/test_data/")


def _tfp_numpy_file(name: str) -> bool:
  return name.startswith("tensorflow_probability/substrates/numpy/")


# Wheel file-name prefix -> the files its rewrite leaves out.
SLIM = {"mujoco-": _viewer_file, "mujoco_mjx-": _mjx_test_file, "tfp_nightly-": _tfp_numpy_file}


def slim_wheel(path: str, drop) -> tuple[int, int]:
  """Rewrite the wheel at ``path`` without the files for which ``drop(name)`` is true (their
  RECORD lines too). Returns (bytes before, bytes after)."""
  before = os.path.getsize(path)
  tmp = path + ".tmp"
  with zipfile.ZipFile(path) as zin, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
    for info in zin.infolist():
      if drop(info.filename):
        continue
      data = zin.read(info)
      if info.filename.endswith(".dist-info/RECORD"):
        lines = data.decode().splitlines()
        data = ("\n".join(l for l in lines if not drop(l.split(",")[0])) + "\n").encode()
      zout.writestr(info, data)
  os.replace(tmp, path)
  return before, os.path.getsize(path)


# The GPU machine's interpreter, for the requirements' markers.
_TARGET = {"python_version": "3.12", "python_full_version": "3.12.3", "sys_platform": "linux",
           "platform_system": "Linux", "platform_machine": "x86_64", "os_name": "posix",
           "implementation_name": "cpython", "platform_python_implementation": "CPython",
           "extra": ""}


def unmet_requirements(folder: str) -> dict[str, list[str]]:
  """Requirements of the wheels in ``folder`` that no wheel there provides: {name: [the
  distributions that require it]}, names normalised as pip does. A file that is not a readable
  wheel is skipped."""
  from packaging.requirements import Requirement
  from packaging.utils import canonicalize_name

  have, need = set(), {}
  for path in sorted(glob.glob(os.path.join(folder, "*.whl"))):
    dist = os.path.basename(path).split("-")[0]
    have.add(canonicalize_name(dist))
    try:
      with zipfile.ZipFile(path) as z:
        meta = next((n for n in z.namelist() if n.endswith(".dist-info/METADATA")), None)
        text = z.read(meta).decode() if meta else ""
    except zipfile.BadZipFile:
      continue
    for line in text.splitlines():
      if not line.startswith("Requires-Dist:"):
        continue
      req = Requirement(line.split(":", 1)[1].strip())
      if req.marker is None or req.marker.evaluate(_TARGET):
        need.setdefault(canonicalize_name(req.name), set()).add(canonicalize_name(dist))
  return {n: sorted(by) for n, by in sorted(need.items()) if n not in have}


def main(argv=None) -> int:
  folder = ((argv if argv is not None else sys.argv[1:]) or [".whl"])[0]
  if not os.path.isdir(folder):
    raise SystemExit(f"{folder}: no such folder (run ../shared/tools/gpu-wheels.sh first)")
  for path in sorted(glob.glob(os.path.join(folder, "*.whl"))):
    name = os.path.basename(path).lower()
    drop = next((d for prefix, d in SLIM.items() if name.startswith(prefix)), None)
    if name.startswith(DROP_PACKAGES):
      os.remove(path)
      print(f"dropped {os.path.basename(path)}")
    elif drop is not None:
      before, after = slim_wheel(path, drop)
      print(f"{os.path.basename(path)}: {before / 1e6:.1f} MB -> {after / 1e6:.1f} MB")
  total = sum(os.path.getsize(p) for p in glob.glob(os.path.join(folder, "*.whl")))
  print(f"{folder}: {total / 2**20:.1f} MiB")
  from packaging.utils import canonicalize_name

  dropped = {canonicalize_name(p.rstrip("-")) for p in DROP_PACKAGES}  # left out on purpose
  unmet = {n: by for n, by in unmet_requirements(folder).items() if n not in dropped}
  if unmet:
    print("required, and in none of these wheels (the GPU image must have them, else add them "
          "to gpu-wheels.sh's line): "
          + ", ".join(f"{n} ({', '.join(by)})" for n, by in unmet.items()))
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
