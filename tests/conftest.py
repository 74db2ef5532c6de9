"""Shared test set-up."""

import os

# MuJoCo picks its OpenGL backend when first imported: headless, the clip tests render with EGL
# unless MUJOCO_GL says otherwise (.ci/run sets osmesa).
if not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY"):
  os.environ["MUJOCO_GL"] = "egl"

# Known-answer and fast-vs-reference comparisons assume float32 matmuls. On a GPU, XLA's default
# precision may use TF32 (10-bit mantissa), which is outside their 1e-5 tolerances: on an H100
# (jax 0.11.2) three such comparisons failed with the default precision. Tests run at full float32
# precision everywhere; the CPU result is unchanged.
import jax  # noqa: E402

jax.config.update("jax_default_matmul_precision", "highest")
