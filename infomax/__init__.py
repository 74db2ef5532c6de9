"""infomax: information-maximising preference learning in JAX.

The curated public API. Every component is a NamedTuple of pure, jit-compatible functions over
typed pytrees; nothing runs at import.

Environments (``infomax.envs``)
  ``make_env(name, **overrides) -> Env``: batched pure ``reset(keys[B, 2])`` /
  ``step(state, action[B, A])`` for ``point_nav`` (the seed's 2-D task, pure JAX) and Brax/MJX
  ``reacher``, ``hopper``, ``pendulum``. ``state.reward`` is the true reward.

Rollouts (``infomax.rollout``)
  ``collect(env, act, env_state, key, T) -> (env_state, Transition[T, B])``.

Policy optimisation (``infomax.policy``)
  ``make_ppo`` / ``make_trpo`` -> ``PolicyOptimizer(init, act, mode, update)`` with
  ``update(state, data[T, B], reward[T, B], key)``: the reward to optimise is an argument.

True-reward RL (``infomax.rl``)
  ``make_trainer(env, RLConfig, PPOConfig | TRPOConfig) -> Trainer(init, step, run)`` and
  ``evaluate(env, policy, key, num_envs)``.
"""

from infomax.config import NetworkConfig, PPOConfig, RLConfig, TRPOConfig
from infomax.envs import ENV_NAMES, Env, make_env
from infomax.policy import PolicyOptimizer, PolicyState, make_ppo, make_trpo
from infomax.presets import Preset, preset
from infomax.rl import RLState, Trainer, evaluate, make_trainer
from infomax.rollout import collect, episode_stats
from infomax.types import Transition

__all__ = [
    "ENV_NAMES", "Env", "NetworkConfig", "PPOConfig", "PolicyOptimizer", "PolicyState", "Preset",
    "RLConfig", "RLState", "TRPOConfig", "Trainer", "Transition", "collect", "episode_stats",
    "evaluate", "make_env", "make_ppo", "make_trainer", "make_trpo", "preset",
]
