"""Typed pytrees shared across infomax."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax

PRNGKey = jax.Array
Params = Any


class Transition(NamedTuple):
  """A time-major batch of environment steps, every leaf of shape [T, B, ...].

  Attributes:
    obs: observation the action was taken in, [T, B, obs_dim].
    action: action sent to the environment (post-tanh for tanh-Gaussian policies), [T, B, act_dim].
    raw_action: the policy distribution's sample before its post-processing, [T, B, act_dim].
    log_prob: behaviour log-probability of ``raw_action``, [T, B].
    dist_params: behaviour distribution parameters, [T, B, param_dim].
    true_reward: the environment's own reward for the step, [T, B]. The policy optimisers never
      read it: they take the reward to optimise as a separate argument.
    done: 1 where the step ended an episode (termination or truncation), [T, B].
    truncation: 1 where the episode was cut by the time limit rather than terminated, [T, B].
    next_obs: observation after the step (the reset observation where ``done``), [T, B, obs_dim].
    episode_return: running true return of the episode, including this step; it is the
      complete episode return where ``done``, [T, B].
    metrics: the environment's per-step metrics (e.g. point_nav's ``distance``), each [T, B].
    qpos: physics positions before each step, [T, B, nq] (``envs.physics_positions``), recorded
      only when asked for (``collect(..., record_qpos=True)``: to render segments); else None.
    full_episode: 1 where the step belongs to an episode that began at its first step, 0 in the
      cut first episode of a staggered start (``envs.stagger_episodes``), [T, B]; None where a
      batch was made without an environment (tests), read as all ones.
  """

  obs: jax.Array
  action: jax.Array
  raw_action: jax.Array
  log_prob: jax.Array
  dist_params: jax.Array
  true_reward: jax.Array
  done: jax.Array
  truncation: jax.Array
  next_obs: jax.Array
  episode_return: jax.Array
  metrics: dict[str, jax.Array]
  qpos: jax.Array | None = None
  full_episode: jax.Array | None = None
