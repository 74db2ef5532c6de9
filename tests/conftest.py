"""Shared test set-up."""

import os

import ctypes.util

# MuJoCo picks its OpenGL backend when first imported: headless, the clip tests render with EGL,
# else OSMesa, unless MUJOCO_GL says otherwise (.ci/run sets osmesa). MUJOCO_GL=egl without a
# libEGL makes ``import mujoco`` itself fail (PyOpenGL raises AttributeError, seen on the GPU
# image), so a backend is only chosen when its library exists; with neither, the one MuJoCo
# offscreen-rendering test fails with MuJoCo's own error and everything else runs.
if not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY"):
  for _backend, _lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
    if ctypes.util.find_library(_lib):
      os.environ["MUJOCO_GL"] = _backend
      break

# Known-answer and fast-vs-reference comparisons assume float32 matmuls. On a GPU, XLA's default
# precision may use TF32 (10-bit mantissa), which is outside their 1e-5 tolerances: on an H100
# (jax 0.11.2) three such comparisons failed with the default precision. Tests run at full float32
# precision everywhere; the CPU result is unchanged.
import jax  # noqa: E402

jax.config.update("jax_default_matmul_precision", "highest")
