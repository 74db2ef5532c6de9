"""Shared test set-up."""

import os

# MuJoCo picks its OpenGL backend when first imported: headless, the clip tests render with EGL
# unless MUJOCO_GL says otherwise (.ci/run sets osmesa).
if not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY"):
  os.environ["MUJOCO_GL"] = "egl"
