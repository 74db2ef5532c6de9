"""Rolling out a policy in a batched environment (one ``lax.scan`` over time)."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
from brax.envs.base import State

from infomax import sharding
from infomax.envs.registry import Env, physics_positions
from infomax.policy.networks import ActExtras
from infomax.types import PRNGKey, Transition

ActFn = Callable[[jax.Array, PRNGKey], tuple[jax.Array, ActExtras]]


def collect(env: Env, act: ActFn, env_state: State, key: PRNGKey, unroll_length: int,
            record_qpos: bool = False):
  """Steps ``env`` for ``unroll_length`` steps with the stochastic policy ``act``.

  Args:
    env: a batched ``Env``.
    act: ``act(obs[B, obs_dim], key) -> (action[B, act_dim], ActExtras)``; actions are clipped
      to [-1, 1] before the environment sees them (``raw_action`` keeps the sample).
    env_state: batched environment state (B environments).
    key: PRNG key; one fresh subkey per step.
    unroll_length: T, a static number of steps.
    record_qpos: also record the physics positions before each step (``Transition.qpos``), to
      render segments of the rollout; static.

  Returns:
    ``(env_state, Transition)`` with the final state and a time-major [T, B] transition batch.
  """

  def step(state: State, k: PRNGKey):
    action, extras = act(state.obs, k)
    # Environments take actions in [-1, 1] (Brax's convention); an unsquashed Gaussian policy's
    # samples are clipped here, so the environment and the reward model see the same, bounded
    # action (a learned r_hat(o, a) fed raw samples can be exploited by ever larger actions).
    action = jnp.clip(action, -1.0, 1.0)
    # Under a mesh (``sharding.shard``) the environments stay split over the batch devices.
    nstate = sharding.constrain(env.step(state, action), 0, "num_envs")
    transition = Transition(
        obs=state.obs,
        action=action,
        raw_action=extras.raw_action,
        log_prob=extras.log_prob,
        dist_params=extras.dist_params,
        true_reward=nstate.reward,
        done=nstate.done,
        truncation=nstate.info["truncation"],
        next_obs=nstate.obs,
        episode_return=nstate.info["episode_metrics"]["sum_reward"],
        metrics=dict(nstate.metrics),
        qpos=physics_positions(state) if record_qpos else None,
        # None for an environment made without ``envs.FullEpisodes`` (every episode counts).
        full_episode=state.info.get("full_episode"),
    )
    return nstate, transition

  env_state = sharding.constrain(env_state, 0, "num_envs")
  return jax.lax.scan(step, env_state, jax.random.split(key, unroll_length))


def episode_stats(data: Transition) -> dict[str, jax.Array]:
  """Means over the full episodes that ended inside ``data`` ([T, B]); NaN where none ended.

  The cut first episodes of a staggered start (``data.full_episode`` 0) are left out: they are
  shorter than the rest, so their returns are not comparable.

  Returns a dict with ``episodes`` (count), ``episode_return`` and, for each per-step env metric
  ``m``, ``final_m`` (its value at the last step of the episode).
  """
  done = data.done if data.full_episode is None else data.done * data.full_episode
  stats = {"episodes": done.sum(), "episode_return": masked_mean(data.episode_return, done)}
  stats.update({f"final_{k}": masked_mean(v, done) for k, v in data.metrics.items()})
  return stats


def masked_mean(x: jax.Array, mask: jax.Array) -> jax.Array:
  """sum(x * mask) / sum(mask) for a 0/1 (or bool) ``mask`` of ``x``'s shape; NaN where the mask
  is empty."""
  n = mask.sum()
  return jnp.where(n > 0, (x * mask).sum() / jnp.maximum(n, 1), jnp.nan)
