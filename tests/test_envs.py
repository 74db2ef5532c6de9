"""Environments: point_nav known answers, the shared interface, the registry's errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax import envs as brax_envs

from infomax.envs import ENV_NAMES, make_env, reset_envs
from infomax.policy.networks import ActExtras
from infomax.rollout import collect, episode_stats


def _keys(n, seed=0):
  return jax.random.split(jax.random.PRNGKey(seed), n)


def test_point_nav_known_step():
  env = make_env("point_nav")
  state = jax.jit(env.reset)(_keys(2))
  np.testing.assert_allclose(state.obs, 0.0)
  # Policy action 1 maps to a move of 0.1 (action_scale 0.1); 5 is clipped to the same 0.1.
  state = jax.jit(env.step)(state, jnp.array([[1.0, -1.0], [5.0, -5.0]]))
  np.testing.assert_allclose(state.obs, [[0.1, -0.1], [0.1, -0.1]], atol=1e-6)
  # r = -||(0.1, -0.1) - (-1.5, 1.5)|| = -||(1.6, -1.6)|| = -1.6 * sqrt(2) = -2.26274
  np.testing.assert_allclose(state.reward, [-2.2627417, -2.2627417], rtol=1e-6)
  np.testing.assert_allclose(state.metrics["distance"], 2.2627417, rtol=1e-6)


def test_point_nav_box_autoreset_and_returns():
  env = make_env("point_nav", episode_length=40, goal=(1.0, 0.0))
  step = jax.jit(env.step)
  state = env.reset(_keys(1))
  total = 0.0
  for t in range(40):
    state = step(state, jnp.array([[1.0, 1.0]]))
    total += float(state.reward[0])
    if t < 39:
      assert float(state.done[0]) == 0.0
  # 40 moves of +0.1 would reach 4.0 but the 6x6 box stops the point at 3.0.
  # Auto-reset: the observation after the last step is the start again.
  assert float(state.done[0]) == 1.0 and float(state.info["truncation"][0]) == 1.0
  np.testing.assert_allclose(state.obs, 0.0)
  np.testing.assert_allclose(state.info["episode_metrics"]["sum_reward"][0], total, rtol=1e-5)
  np.testing.assert_allclose(state.info["first_pipeline_state"][0], 0.0)


def test_point_nav_position_stays_in_box():
  env = make_env("point_nav", episode_length=1000)
  state = env.reset(_keys(3))

  def body(s, _):
    s = env.step(s, jnp.array([[1.0, 1.0], [-1.0, 0.5], [-1.0, -1.0]]))
    return s, s.obs

  _, obs = jax.jit(lambda s: jax.lax.scan(body, s, None, length=80))(state)
  assert float(jnp.abs(obs).max()) == pytest.approx(3.0)
  np.testing.assert_allclose(obs[-1], [[3.0, 3.0], [-3.0, 3.0], [-3.0, -3.0]])


def test_registry_errors_name_valid_choices():
  with pytest.raises(ValueError, match="point_nav"):
    make_env("cartpole")
  with pytest.raises(ValueError, match="valid:.*goal"):
    make_env("point_nav", gaol=(1.0, 1.0))
  with pytest.raises(ValueError, match="backend"):
    make_env("reacher", backend="warp-drive")
  with pytest.raises(ValueError, match="episode_length"):
    make_env("point_nav", episode_length=0)
  with pytest.raises(ValueError, match="goal"):
    make_env("point_nav", goal=(10.0, 0.0))
  assert set(ENV_NAMES) == {"point_nav", "reacher", "hopper", "pendulum"}


# Hopper's and reacher's MJX steps compile longest (76 s and 66 s on one core): slow, run by
# .ci/run after the default set; the default run checks the interface on pendulum.
@pytest.mark.parametrize("name,brax_name", [
    pytest.param("reacher", "reacher", marks=pytest.mark.slow),
    pytest.param("hopper", "hopper", marks=pytest.mark.slow),
    ("pendulum", "inverted_pendulum")])
def test_mjx_envs_step_under_jit_vmap(name, brax_name):
  env = make_env(name, episode_length=4)
  keys = _keys(3, seed=1)
  state = jax.jit(env.reset)(keys)
  assert state.obs.shape == (3, env.observation_size)
  # Brax's semantics: the same observation as Brax's own environment for the same key.
  ref = jax.jit(jax.vmap(brax_envs.get_environment(brax_name, backend="mjx").reset))(keys)
  np.testing.assert_allclose(state.obs, ref.obs, rtol=1e-5, atol=1e-6)

  def body(s, k):
    s = env.step(s, jax.random.uniform(k, (3, env.action_size), minval=-1, maxval=1))
    return s, (s.reward, s.done)

  _, (reward, done) = jax.jit(lambda s: jax.lax.scan(body, s, _keys(4, 2)))(state)
  assert reward.shape == (4, 3) and bool(jnp.isfinite(reward).all())
  # Time limit at 4 steps (or earlier termination, for the hopper and pendulum).
  assert bool((done.max(axis=0) == 1).all())


def test_fall_penalty_marks_the_pendulum_falls():
  # Brax's pendulum pays 1 a step; with fall_penalty P a step that ends an episode by a fall
  # (not the time limit) pays 1 - P. With fall_terminates=False (the preset) the pole restarts
  # but the episode goes on to its time limit. Full force to one side tips the pole within 100
  # steps.
  penalty = 10.0

  def roll(**kw):
    env = make_env("pendulum", episode_length=1000, fall_penalty=penalty, **kw)

    def body(s, _):
      s = env.step(s, jnp.ones((2, env.action_size)))
      return s, (s.reward, s.done, s.info["truncation"])

    state = env.reset(_keys(2, seed=3))
    _, out = jax.lax.scan(body, state, None, length=100)
    return out

  (reward, done, trunc), (reward_nt, done_nt, _) = jax.jit(
      lambda: (roll(), roll(fall_terminates=False)))()
  fell = np.asarray((done == 1) & (trunc == 0))
  assert fell.any(axis=0).all(), "the pole should fall in both envs"
  np.testing.assert_allclose(np.asarray(reward)[fell], 1.0 - penalty)
  np.testing.assert_allclose(np.asarray(reward)[~fell], 1.0)
  # Without termination: no episode ends within the 100 steps, and a fall restarts the pole
  # from the episode's first state as Brax's reset does, so the rewards are the same.
  assert not np.asarray(done_nt).any()
  np.testing.assert_array_equal(np.asarray(reward_nt), np.asarray(reward))
  assert (fell.sum(axis=0) >= 2).all(), "the pole should fall again after its restart"
  with pytest.raises(ValueError, match="fall_penalty=-1.0"):
    make_env("pendulum", fall_penalty=-1.0)
  with pytest.raises(ValueError, match="fall_terminates='no'"):
    make_env("pendulum", fall_terminates="no")
  with pytest.raises(ValueError, match="unknown override.*fall_penalty"):
    make_env("reacher", fall_penalty=1.0)


def test_staggered_starts_end_episodes_apart_and_count_full_episodes_only():
  # point_nav, 10 agent steps per episode (action_repeat 2: 20 physics steps), 64 envs spread
  # over the phases; 25 steps of a fixed move.
  env = make_env("point_nav", episode_length=20, action_repeat=2)
  state = reset_envs(env, 64, jax.random.PRNGKey(3), stagger=True)
  k = np.asarray(state.info["steps"]) / 2  # agent steps already "taken" in the first episode
  assert set(np.unique(k)) <= set(range(10)) and len(np.unique(k)) > 5
  np.testing.assert_array_equal(state.info["full_episode"], (k == 0).astype(np.float32))
  act = lambda obs, key: (jnp.ones(obs.shape[:1] + (2,)), ActExtras(
      raw_action=jnp.ones(obs.shape[:1] + (2,)), log_prob=jnp.zeros(obs.shape[:1]),
      dist_params=jnp.zeros(obs.shape[:1] + (4,))))
  _, data = jax.jit(collect, static_argnums=(0, 1, 4))(env, act, state, jax.random.PRNGKey(0), 25)
  done = np.asarray(data.done)
  # An env with offset k ends its first, cut episode after 10 - k steps, then every 10 steps.
  for b in range(64):
    first = int(10 - k[b]) - 1
    np.testing.assert_array_equal(np.flatnonzero(done[:, b]), np.arange(first, 25, 10))
    np.testing.assert_array_equal(data.full_episode[:, b],
                                  (np.arange(25) > first) | (k[b] == 0))
  # Every full episode makes the same 10 moves from the centre: its return is that of the
  # unstaggered env; the cut ones are left out of the statistics.
  plain = reset_envs(env, 1, jax.random.PRNGKey(3))
  _, ref = collect(env, act, plain, jax.random.PRNGKey(0), 10)
  full_return = float(ref.true_reward.sum())
  stats = episode_stats(data)
  expected_count = sum(len(np.arange(int(10 - k[b]) - 1, 25, 10)) - (k[b] > 0) for b in range(64))
  assert int(stats["episodes"]) == expected_count
  np.testing.assert_allclose(stats["episode_return"], full_return, rtol=1e-5)
  # Unstaggered, the flag is all ones and every env ends together.
  assert float(plain.info["full_episode"].min()) == 1.0 and float(plain.info["steps"].max()) == 0.0
