"""Shared test set-up."""

import os
import subprocess
import sys

# MuJoCo picks its OpenGL backend when first imported, from MUJOCO_GL. An explicit MUJOCO_GL is
# kept (.ci/run sets osmesa, so there the offscreen-rendering test must pass). Otherwise, headless,
# the backend is probed in a subprocess: EGL, then OSMesa. A library on disk is not enough: on the
# GPU image a libEGL is found but PyOpenGL cannot load it, and MUJOCO_GL=egl then makes ``import
# mujoco`` itself fail (AttributeError), in this process and in every subprocess a test starts.
# With no working backend MUJOCO_GL=disable (MuJoCo imports without OpenGL) and the one
# offscreen-rendering test is skipped, saying so.
_PROBE = "import mujoco; c = mujoco.GLContext(8, 8); c.make_current(); c.free()"
_gl = os.environ.get("MUJOCO_GL") or None
if _gl is None and not os.environ.get("DISPLAY"):
  for _backend in ("egl", "osmesa"):
    try:
      _ok = subprocess.run([sys.executable, "-c", _PROBE], env={**os.environ, "MUJOCO_GL": _backend},
                           capture_output=True, timeout=120).returncode == 0
    except subprocess.TimeoutExpired:
      _ok = False
    if _ok:
      _gl = _backend
      break
  os.environ["MUJOCO_GL"] = _gl or "disable"

# Known-answer and fast-vs-reference comparisons assume float32 matmuls. On a GPU, XLA's default
# precision may use TF32 (10-bit mantissa), which is outside their 1e-5 tolerances: on an H100
# (jax 0.11.2) three such comparisons failed with the default precision. Tests run at full float32
# precision everywhere; the CPU result is unchanged.
import jax  # noqa: E402

jax.config.update("jax_default_matmul_precision", "highest")

# Parallel test workers (pyproject's ``-n auto``). The run is dominated by XLA compilations,
# which use about one core each, so one worker per usable core (``taskset`` counts) brings the
# default run to about half of what one core takes (2026-12-18, this 2-core CPU: 1,653 s
# pinned to one core; 809 s with two workers, and 959 s in a clean clone's .ci/run, whose slow
# set then took 616 s). At most 4: a worker holds up to about 4 GB. On one core, no workers
# (``-n 0``: the tests run in this process). PYTEST_XDIST_AUTO_NUM_WORKERS, where set, decides.
_MAX_WORKERS = 4


def pytest_xdist_auto_num_workers(config):
  del config
  if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS"):
    return int(os.environ["PYTEST_XDIST_AUTO_NUM_WORKERS"])
  cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
  cores = cores or 1
  return 0 if cores < 2 else min(cores, _MAX_WORKERS)
