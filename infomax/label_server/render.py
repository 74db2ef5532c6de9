"""Looping clips of trajectory segments: MuJoCo tasks offscreen, point_nav drawn in 2-D.

``make_clip_renderer(env) -> ClipRenderer``; ``renderer.clip(qpos[T, nq])`` returns an animated
GIF (Pillow) that loops forever. The MuJoCo tasks are rendered with ``mujoco.Renderer`` from the
physics positions of each step (``envs.physics_positions``): headless machines need an offscreen
OpenGL, chosen by ``MUJOCO_GL`` before MuJoCo is first imported (``egl``: Debian's libegl1 with
Mesa or a GPU driver; ``osmesa``: libosmesa6). point_nav is drawn with Pillow: the box, the goal,
the segment's whole path faintly and the path so far with the point.
"""

from __future__ import annotations

import io
from typing import Callable, NamedTuple

import numpy as np
from PIL import Image, ImageDraw

CLIP_MEDIA_TYPE = "image/gif"
CLIP_SUFFIX = ".gif"

# Free-camera views of the tasks whose models name no camera (hopper tracks with its own).
_VIEWS = {"reacher": {"distance": 0.9, "elevation": -90.0, "lookat": (0.0, 0.0, 0.0)},
          "pendulum": {"distance": 2.0, "elevation": -10.0, "lookat": (0.0, 0.0, 0.3)}}


class ClipRenderer(NamedTuple):
  """Frames and clips of one environment.

  Attributes:
    frames: ``frames(qpos[T, nq]) -> uint8 [T, H, W, 3]``.
    fps: playback rate of the clips.
    close: releases the renderer's OpenGL context (a no-op for point_nav).
  """

  frames: Callable[[np.ndarray], np.ndarray]
  fps: float
  close: Callable[[], None]

  def clip(self, qpos: np.ndarray) -> bytes:
    """An animated GIF of ``qpos`` [T, nq], looping forever."""
    return encode_gif(self.frames(np.asarray(qpos)), self.fps)


def encode_gif(frames: np.ndarray, fps: float) -> bytes:
  """uint8 frames [T, H, W, 3] -> an animated GIF at ``fps``, looping forever."""
  images = [Image.fromarray(np.asarray(f, np.uint8)) for f in frames]
  if not images:
    raise ValueError("a clip needs at least one frame; got 0")
  buf = io.BytesIO()
  # GIF frame durations are whole centiseconds; Pillow rounds the milliseconds given.
  images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], loop=0,
                 duration=max(20, round(1000 / fps)), disposal=1)
  return buf.getvalue()


def point_nav_frames(positions: np.ndarray, box_size: float, goal: tuple[float, float],
                     size: int = 160) -> np.ndarray:
  """Draws a point_nav segment: positions [T, 2] -> uint8 frames [T, size, size, 3].

  The box fills the frame (y up); the goal is a red cross, the whole path a faint line, the path
  so far a blue line ending in the point.
  """
  positions = np.asarray(positions, np.float64).reshape(-1, 2)
  half = box_size / 2
  margin = 6
  scale = (size - 2 * margin) / box_size

  def px(p):
    return (margin + (p[0] + half) * scale, margin + (half - p[1]) * scale)

  base = Image.new("RGB", (size, size), (255, 255, 255))
  draw = ImageDraw.Draw(base)
  draw.rectangle([margin, margin, size - margin, size - margin], outline=(60, 60, 60), width=2)
  gx, gy = px(goal)
  draw.line([gx - 5, gy - 5, gx + 5, gy + 5], fill=(220, 30, 30), width=3)
  draw.line([gx - 5, gy + 5, gx + 5, gy - 5], fill=(220, 30, 30), width=3)
  path = [px(p) for p in positions]
  if len(path) > 1:
    draw.line(path, fill=(190, 200, 230), width=1)
  frames = []
  for t in range(len(path)):
    img = base.copy()
    d = ImageDraw.Draw(img)
    if t > 0:
      d.line(path[:t + 1], fill=(30, 80, 200), width=2)
    x, y = path[t]
    d.ellipse([x - 4, y - 4, x + 4, y + 4], fill=(30, 80, 200))
    frames.append(np.asarray(img))
  return np.stack(frames)


def mujoco_renderer(model, width: int = 160, height: int = 120,
                    view: dict | None = None) -> tuple[Callable[[np.ndarray], np.ndarray],
                                                       Callable[[], None]]:
  """``(frames, close)`` for a ``mujoco.MjModel``: frames(qpos[T, nq]) -> uint8 [T, H, W, 3].

  Uses the model's first camera (e.g. hopper's tracking one) if it has one, else a free camera:
  MuJoCo's default for the model with ``view``'s ``distance``, ``elevation`` and ``lookat``.

  Raises:
    RuntimeError: if no offscreen OpenGL context can be made (the message says what to set).
  """
  import copy

  import mujoco

  # A software OpenGL (llvmpipe, on CPU machines) spends most of a frame on multisampling,
  # shadows and reflections; small clips need none of them.
  model = copy.copy(model)
  model.vis.quality.offsamples = 0
  try:
    renderer = mujoco.Renderer(model, height=height, width=width)
  except Exception as e:  # glfw without a display, or a missing libEGL / libOSMesa.
    raise RuntimeError(
        f"offscreen MuJoCo rendering failed ({type(e).__name__}: {e}); set MUJOCO_GL=egl "
        f"(Debian: libegl1 libegl-mesa0) or MUJOCO_GL=osmesa (Debian: libosmesa6) before "
        f"Python starts") from e
  if model.ncam:
    camera = 0
  else:
    camera = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(model, camera)
    for name, value in (view or {}).items():
      if name == "lookat":
        camera.lookat[:] = value
      else:
        setattr(camera, name, value)
  data = mujoco.MjData(model)

  def frames(qpos: np.ndarray) -> np.ndarray:
    out = []
    for q in np.asarray(qpos, np.float64).reshape(-1, model.nq):
      data.qpos[:] = q
      data.qvel[:] = 0
      mujoco.mj_forward(model, data)
      renderer.update_scene(data, camera=camera)
      for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
        renderer.scene.flags[flag] = False
      out.append(renderer.render().copy())
    return np.stack(out)

  return frames, renderer.close


def make_clip_renderer(env, width: int = 160, height: int = 120) -> ClipRenderer:
  """The clip renderer of an ``infomax.envs.Env`` (point_nav or a Brax/MJX task).

  Raises:
    RuntimeError: for a MuJoCo task when offscreen rendering is unavailable.
  """
  from infomax.envs.point_nav import PointNav

  base = env.unwrapped
  if isinstance(base, PointNav):
    def frames(qpos):
      return point_nav_frames(qpos, base.box_size, base.goal, size=max(width, height))
    # 10 agent steps a second: a 25-step segment plays for 2.5 s.
    return ClipRenderer(frames=frames, fps=10.0, close=lambda: None)
  frames, close = mujoco_renderer(base.sys.mj_model, width, height, _VIEWS.get(env.name))
  return ClipRenderer(frames=frames, fps=20.0, close=close)
