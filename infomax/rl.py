"""Reinforcement learning on the environment's true reward: rollout + update, scanned.

This is the ceiling the preference loop is measured against, and the CLI's ``--reward true``
mode. ``make_trainer`` returns pure functions; the host drives jitted chunks of iterations.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from brax.envs.base import State

from infomax.config import PPOConfig, RLConfig, TRPOConfig
from infomax.envs.registry import Env, physics_positions, reset_envs
from infomax.policy.networks import PolicyOptimizer, PolicyState
from infomax.policy.ppo import make_ppo
from infomax.policy.trpo import make_trpo
from infomax.rollout import collect, episode_stats
from infomax.types import PRNGKey


class RLState(NamedTuple):
  """Training state: policy optimiser state, batched env state, iteration counter."""

  policy: PolicyState
  env: State
  iteration: jax.Array


class Trainer(NamedTuple):
  """``init(key) -> RLState``; ``step(state, key) -> (state, metrics)``; ``run(state, keys[K])``
  scans ``step`` over K keys and returns stacked metrics [K]; ``run_seeds(states[S],
  keys[S, K])`` is ``vmap(run)`` (the same interface as ``loop.Cycle``)."""

  init: Callable[[PRNGKey], RLState]
  step: Callable[[RLState, PRNGKey], tuple[RLState, dict]]
  run: Callable[[RLState, jax.Array], tuple[RLState, dict]]
  run_seeds: Callable[[RLState, jax.Array], tuple[RLState, dict]]
  optimizer: PolicyOptimizer


def make_optimizer(env: Env, cfg: RLConfig, algo_cfg: PPOConfig | TRPOConfig | None = None):
  """The policy optimiser named by ``cfg.algo``, for ``env``'s sizes and ``cfg.num_envs``."""
  if cfg.algo == "ppo":
    algo_cfg = algo_cfg or PPOConfig()
    return make_ppo(env.observation_size, env.action_size, cfg.num_envs, algo_cfg)
  algo_cfg = algo_cfg or TRPOConfig()
  return make_trpo(env.observation_size, env.action_size, cfg.num_envs, algo_cfg)


def make_trainer(env: Env, cfg: RLConfig, algo_cfg: PPOConfig | TRPOConfig | None = None) -> Trainer:
  """Builds true-reward RL for ``env``.

  Metrics per iteration: the optimiser's losses plus ``episode_return`` (mean true return of the
  episodes that ended in the rollout, NaN if none), ``episodes`` and ``final_<metric>`` per env
  metric.
  """
  optimizer = make_optimizer(env, cfg, algo_cfg)

  def init(key: PRNGKey) -> RLState:
    k_policy, k_env = jax.random.split(key)
    return RLState(policy=optimizer.init(k_policy),
                   env=reset_envs(env, cfg.num_envs, k_env, cfg.stagger_episodes),
                   iteration=jnp.zeros((), jnp.int32))

  def step(state: RLState, key: PRNGKey):
    k_roll, k_update = jax.random.split(key)
    act = lambda obs, k: optimizer.act(state.policy, obs, k)
    env_state, data = collect(env, act, state.env, k_roll, cfg.unroll_length)
    policy, metrics = optimizer.update(state.policy, data, data.true_reward, k_update)
    metrics = {**metrics, **episode_stats(data)}
    return RLState(policy=policy, env=env_state, iteration=state.iteration + 1), metrics

  def run(state: RLState, keys: jax.Array):
    return jax.lax.scan(step, state, keys)

  return Trainer(init=init, step=step, run=run, run_seeds=jax.vmap(run), optimizer=optimizer)


def evaluate(env: Env, policy: Callable[[jax.Array, PRNGKey], jax.Array], key: PRNGKey,
             num_envs: int, record_qpos: bool = False) -> dict[str, jax.Array]:
  """Runs one full episode in ``num_envs`` fresh environments with ``policy(obs, key) -> action``.

  Returns:
    ``episode_return`` [num_envs] (true return) and ``final_<metric>`` [num_envs] per env metric;
    with ``record_qpos`` also ``qpos`` [steps, nq], the physics positions of the first
    environment before each step, and ``alive`` [steps], 0 from its first episode's end on (for
    a clip of the policy).
  """
  k_reset, k_act = jax.random.split(key)
  state = env.reset(jax.random.split(k_reset, num_envs))

  def step(carry, k):
    s, alive, ret = carry
    ns = env.step(s, policy(s.obs, k))
    ret = ret + alive * ns.reward
    out = dict(ns.metrics)
    if record_qpos:
      out.update(qpos=physics_positions(s)[0], alive=alive[0])
    # Brax's auto-reset keeps stepping after done; count only the first episode.
    return (ns, alive * (1 - ns.done), ret), out

  (final, _, ret), metrics = jax.lax.scan(
      step, (state, jnp.ones(num_envs), jnp.zeros(num_envs)),
      jax.random.split(k_act, env.agent_steps_per_episode))
  out = {"episode_return": ret}
  # Metrics after the last step of the time limit (for tasks without early termination this is
  # the episode's final state).
  if record_qpos:
    out.update(qpos=metrics.pop("qpos"), alive=metrics.pop("alive"))
  out.update({f"final_{k}": v[-1] for k, v in metrics.items()})
  return out
