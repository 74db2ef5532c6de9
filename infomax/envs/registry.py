"""One interface for every environment: ``make_env(name, **overrides) -> Env``.

Every environment is a Brax ``Env`` wrapped with Brax's own training wrappers (vmap, fixed-length
episodes with truncation, automatic reset, per-episode return bookkeeping), so the point
navigation task and the MJX tasks behave the same way to the rest of infomax.
"""

from __future__ import annotations

import inspect
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from brax import envs as brax_envs
from brax.envs.base import State
from brax.envs.wrappers import training as brax_wrappers

from infomax.envs.point_nav import PointNav

BACKENDS = ("mjx", "generalized", "positional", "spring")

# infomax name -> (Brax registry name or None for our own, default episode length)
_ENVS: dict[str, tuple[str | None, int]] = {
    "point_nav": (None, 50),
    "reacher": ("reacher", 1000),
    "hopper": ("hopper", 1000),
    "pendulum": ("inverted_pendulum", 1000),
}
ENV_NAMES = tuple(_ENVS)
# Environments whose episodes terminate early (a fall), where ``fall_penalty`` applies.
_TERMINATING = ("hopper", "pendulum")


class Env(NamedTuple):
  """A batched environment as a pair of pure functions.

  Attributes:
    name: the infomax name (``point_nav``, ``reacher``, ``hopper``, ``pendulum``).
    reset: ``reset(keys[B, 2]) -> State`` with every leaf batched over B environments.
    step: ``step(state, action[B, action_size]) -> State``. ``state.reward`` [B] is the true
      per-step reward, ``state.done`` [B] marks the last step of an episode (termination or
      truncation; ``state.info['truncation']`` tells which), after which the environment resets
      itself. ``state.info['episode_metrics']['sum_reward']`` [B] is the running true return of
      the current episode (complete where ``done``); ``state.info['full_episode']`` [B] is 0
      while that episode is the cut first one of a staggered start (``stagger_episodes``).
    observation_size: length of the observation vector.
    action_size: length of the action vector (actions live in [-1, 1]).
    episode_length: fixed maximum episode length in physics-env steps (Brax's convention: an
      agent step with ``action_repeat`` r counts r steps).
    action_repeat: environment steps per agent step.
    unwrapped: the underlying single-environment Brax ``Env`` (for rendering).
  """

  name: str
  reset: Callable[[jax.Array], State]
  step: Callable[[State, jax.Array], State]
  observation_size: int
  action_size: int
  episode_length: int
  action_repeat: int
  unwrapped: Any

  @property
  def agent_steps_per_episode(self) -> int:
    return -(-self.episode_length // self.action_repeat)


def physics_positions(state: State) -> jax.Array:
  """The generalised positions of a (batched) environment state, [..., nq]: MuJoCo's qpos for
  the MJX tasks, the position for point_nav (whose physics state is the position itself). Enough
  to render a frame (``infomax.label_server.render``)."""
  pipeline_state = state.pipeline_state
  return getattr(pipeline_state, "q", pipeline_state)


def _valid_overrides(name: str) -> set[str]:
  brax_name, _ = _ENVS[name]
  common = {"episode_length", "action_repeat"}
  if brax_name is None:
    params = inspect.signature(PointNav.__init__).parameters
    return common | (set(params) - {"self"})
  cls = brax_envs._envs[brax_name]  # noqa: SLF001 - Brax keeps its registry private.
  params = inspect.signature(cls.__init__).parameters
  extra = {"fall_penalty", "fall_terminates"} if name in _TERMINATING else set()
  return common | {"backend"} | extra | (set(params) - {"self", "kwargs", "backend"})


class FullEpisodes(brax_wrappers.Wrapper):
  """Keeps ``info['full_episode']`` [B]: 1 while the current episode began at its first step, 0
  during an episode whose start ``stagger_episodes`` skipped. An episode that ends sets it to 1 for
  the next one, so only an environment's first episode can be partial."""

  def reset(self, rng: jax.Array) -> State:
    state = self.env.reset(rng)
    state.info["full_episode"] = jnp.ones(rng.shape[:-1])
    return state

  def step(self, state: State, action: jax.Array) -> State:
    full = state.info["full_episode"]
    state = self.env.step(state, action)
    state.info["full_episode"] = jnp.where(state.done, jnp.ones_like(full), full)
    return state


def stagger_episodes(env: "Env", state: State, key: jax.Array) -> State:
  """Spreads a freshly reset batch of environments over the phases of their episodes.

  Each environment's episode clock (Brax's ``info['steps']``) is set to k * action_repeat with k
  uniform in [0, agent_steps_per_episode), so its first episode is cut after the remaining
  agent_steps_per_episode - k steps and from then on the B environments end their episodes at
  different times. Without it every environment resets at once, and each rollout shorter than an
  episode holds one phase of it only (on reacher: the first 50 of 250 steps, the reach, then four
  rollouts of holding the target), so the value function forgets one phase while it trains on
  the others (seen on reacher: the value loss's median is 1.7-7x higher on the first rollout of
  an episode, and a true-reward run-away began on one; with staggered starts both went away,
  CPU, 2026-12-22, benchmarks/README.md, end to end). The first, cut episode of an
  environment with k > 0 is marked partial (``info['full_episode'] = 0``); ``collect`` records
  the mark and ``episode_stats`` counts full episodes only. Randomising episode starts this way
  is what massively parallel locomotion training does (Rudin et al. 2021, legged_gym).

  Args:
    env: the batched environment that made ``state``.
    state: ``env.reset(keys)``, B environments at the first step of their episodes.
    key: PRNG key of the offsets.

  Returns:
    ``state`` with ``info['steps']`` and ``info['full_episode']`` replaced.
  """
  num_envs = state.done.shape[0]
  k = jax.random.randint(key, (num_envs,), 0, env.agent_steps_per_episode)
  info = dict(state.info)
  info["steps"] = (k * env.action_repeat).astype(state.info["steps"].dtype)
  info["full_episode"] = (k == 0).astype(state.info["full_episode"].dtype)
  return state.replace(info=info)


def reset_envs(env: "Env", num_envs: int, key: jax.Array, stagger: bool = False) -> State:
  """``num_envs`` fresh environments (``env.reset`` on ``split(key, num_envs)``), spread over
  their episodes' phases with ``stagger_episodes`` (key ``fold_in(key, 1)``) when ``stagger``."""
  state = env.reset(jax.random.split(key, num_envs))
  if stagger:
    state = stagger_episodes(env, state, jax.random.fold_in(key, 1))
  return state


class FallPenalty(brax_wrappers.Wrapper):
  """The base environment's reward minus ``penalty`` on every step that ends in a fall (the
  base environment's ``done``; the time limit, added by the episode wrapper outside, is not a
  fall). With ``terminate=False`` a fall puts the system back in the episode's first state, as
  Brax's automatic reset does, but does not end the episode, which runs to its time limit.

  Brax's inverted pendulum pays 1 for every step, so on its own every segment of T steps has the
  true return T, whether or not the pole fell in it, and the oracle teacher can only answer
  "tie": its preferences carry no information (measured: not one decided label in a run of 200,
  experiments/README.md). With the penalty a segment pays T - penalty per fall. Termination is
  a second problem for a learned reward: the policy's reward is standardised to zero mean
  (``infomax.reward.policy_reward``), so staying up is worth nothing in itself and ending the
  episode early can pay (measured: labels learned to 0.87 held-out accuracy, and the policies
  still fell within a few dozen steps). Christiano et al. (2017, appendix A) replaced the
  MuJoCo tasks' termination conditions with a penalty for these reasons; ``terminate=False``
  does that here while the pole still gets a fresh start after a fall. (Keeping the fallen
  state instead leaves a 1000-step episode with nothing to learn from once the pole is down.)
  """

  def __init__(self, env, penalty: float, terminate: bool = True):
    super().__init__(env)
    self.penalty = float(penalty)
    self.terminate = bool(terminate)

  def reset(self, rng: jax.Array) -> State:
    state = self.env.reset(rng)
    if not self.terminate:
      state.info["fall_first_pipeline_state"] = state.pipeline_state
      state.info["fall_first_obs"] = state.obs
    return state

  def step(self, state: State, action: jax.Array) -> State:
    state = self.env.step(state, action)
    fell = state.done
    state = state.replace(reward=state.reward - self.penalty * fell)
    if self.terminate:
      return state
    # Brax's AutoResetWrapper keys its restart on ``done``, which is cleared here, so the same
    # restart to the first state is done in place (unbatched: this wrapper is inside the vmap).
    restart = lambda first, now: jnp.where(fell, first, now)  # noqa: E731
    return state.replace(
        pipeline_state=jax.tree.map(restart, state.info["fall_first_pipeline_state"],
                                    state.pipeline_state),
        obs=restart(state.info["fall_first_obs"], state.obs), done=jnp.zeros_like(fell))


def make_env(name: str, **overrides: Any) -> Env:
  """Builds a batched environment by name.

  Args:
    name: one of ``ENV_NAMES``.
    **overrides: ``episode_length`` and ``action_repeat`` for every environment; ``backend``
      (default ``"mjx"``) and the Brax constructor's arguments for the MJX environments;
      ``fall_penalty`` (>= 0, default 0) and ``fall_terminates`` (default True) for hopper and
      pendulum (``FallPenalty``); ``goal``, ``box_size``, ``max_move`` and ``action_scale`` for
      ``point_nav``.

  Returns:
    An ``Env`` of pure batched ``reset`` / ``step`` functions.

  Raises:
    ValueError: for an unknown name, an unknown override, or an invalid override value; the
      message lists what is valid.
  """
  if name not in _ENVS:
    raise ValueError(f"unknown environment {name!r}; valid: {', '.join(ENV_NAMES)}")
  valid = _valid_overrides(name)
  unknown = sorted(set(overrides) - valid)
  if unknown:
    raise ValueError(
        f"unknown override(s) {', '.join(unknown)} for env {name!r}; valid: {', '.join(sorted(valid))}"
    )
  brax_name, default_length = _ENVS[name]
  overrides = dict(overrides)
  episode_length = int(overrides.pop("episode_length", default_length))
  action_repeat = int(overrides.pop("action_repeat", 1))
  if episode_length < 1:
    raise ValueError(f"episode_length must be >= 1, got {episode_length}")
  if action_repeat < 1:
    raise ValueError(f"action_repeat must be >= 1, got {action_repeat}")
  if brax_name is None:
    raw = base = PointNav(**overrides)
  else:
    backend = overrides.pop("backend", "mjx")
    if backend not in BACKENDS:
      raise ValueError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
    fall_penalty = float(overrides.pop("fall_penalty", 0.0))
    if not fall_penalty >= 0:
      raise ValueError(f"fall_penalty={fall_penalty} is invalid; allowed: a number >= 0")
    fall_terminates = overrides.pop("fall_terminates", True)
    if not isinstance(fall_terminates, bool):
      raise ValueError(f"fall_terminates={fall_terminates!r} is invalid; allowed: True or False")
    raw = base = brax_envs.get_environment(brax_name, backend=backend, **overrides)
    if fall_penalty or not fall_terminates:
      base = FallPenalty(raw, fall_penalty, fall_terminates)
  wrapped = FullEpisodes(brax_wrappers.wrap(base, episode_length=episode_length,
                                            action_repeat=action_repeat))
  return Env(
      name=name,
      reset=wrapped.reset,
      step=wrapped.step,
      observation_size=int(base.observation_size),
      action_size=int(base.action_size),
      episode_length=episode_length,
      action_repeat=action_repeat,
      unwrapped=raw,
  )
