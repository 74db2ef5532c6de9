"""The seed paper's 2-D point navigation task, in pure JAX.

A point starts at the centre of a 6x6 box centred at the origin and moves by an action clipped
to [-0.1, 0.1] per axis; its position is kept inside the box; the reward is r(s, a) = -||s - g||_2
and the observation is the position s (Liu, "Information maximizing preference learning", 5.1).

The environment is a ``brax.envs.Env`` so that Brax's episode, auto-reset and vmap wrappers apply
to it exactly as they do to the MJX environments.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State


class PointNav(Env):
  """Point navigation to a fixed goal in a bounded box.

  Dynamics: ``s' = clip(s + clip(action_scale * a, -max_move, max_move), -half, half)`` with
  ``half = box_size / 2``. With the default ``action_scale = 0.1`` a policy's [-1, 1] action range
  (Brax's convention) covers exactly the paper's [-0.1, 0.1] move; larger actions are clipped.

  Reward: ``-||s' - g||_2`` (distance after the move). Observation: ``s'`` of shape [2].
  The episode has a fixed length (set by the episode wrapper); the task never terminates early.
  """

  def __init__(
      self,
      goal: tuple[float, float] = (-1.5, 1.5),
      box_size: float = 6.0,
      max_move: float = 0.1,
      action_scale: float = 0.1,
  ):
    half = box_size / 2
    if box_size <= 0:
      raise ValueError(f"box_size must be > 0, got {box_size}")
    if len(goal) != 2 or not all(-half <= float(g) <= half for g in goal):
      raise ValueError(f"goal must be two numbers inside the box [-{half}, {half}]^2, got {goal!r}")
    if max_move <= 0:
      raise ValueError(f"max_move must be > 0, got {max_move}")
    if action_scale <= 0:
      raise ValueError(f"action_scale must be > 0, got {action_scale}")
    self.goal = tuple(float(g) for g in goal)
    self.box_size = float(box_size)
    self.max_move = float(max_move)
    self.action_scale = float(action_scale)

  def reset(self, rng: jax.Array) -> State:
    del rng  # The start is deterministic: the centre of the box.
    pos = jnp.zeros(2)
    return State(
        pipeline_state=pos,
        obs=pos,
        reward=jnp.zeros(()),
        done=jnp.zeros(()),
        metrics={"distance": self._distance(pos)},
    )

  def step(self, state: State, action: jax.Array) -> State:
    half = self.box_size / 2
    move = jnp.clip(self.action_scale * action, -self.max_move, self.max_move)
    pos = jnp.clip(state.pipeline_state + move, -half, half)
    dist = self._distance(pos)
    return state.replace(
        pipeline_state=pos, obs=pos, reward=-dist, done=jnp.zeros(()), metrics={"distance": dist}
    )

  def _distance(self, pos: jax.Array) -> jax.Array:
    return jnp.linalg.norm(pos - jnp.asarray(self.goal))

  @property
  def observation_size(self) -> int:
    return 2

  @property
  def action_size(self) -> int:
    return 2

  @property
  def backend(self) -> str:
    return "jax"


def grid_inputs(env, n: int = 61) -> tuple[jax.Array, jax.Array]:
  """A square n x n grid over a (wrapped) point_nav env's box, for reward landscapes.

  Returns:
    coords [n] (the grid's x and y values) and reward-model inputs [n * n, 2 + act_dim]:
    positions (x varying fastest) with a zero action.
  """
  half = env.unwrapped.box_size / 2
  g = jnp.linspace(-half, half, n)
  xy = jnp.stack(jnp.meshgrid(g, g, indexing="xy"), -1).reshape(-1, 2)
  return g, jnp.concatenate([xy, jnp.zeros((xy.shape[0], env.action_size))], -1)
