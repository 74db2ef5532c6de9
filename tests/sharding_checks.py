"""Sharded-cycle checks on 4 simulated CPU devices, run by tests/test_sharding.py in a subprocess.

XLA_FLAGS=--xla_force_host_platform_device_count=4 must be set before jax initialises its
backend, which the pytest process has already done; so these checks run in a fresh interpreter:

    XLA_FLAGS=--xla_force_host_platform_device_count=4 python tests/sharding_checks.py [NAME ...]

Each check prints ``ok NAME SECONDS``; a failure raises (non-zero exit).
"""

import dataclasses
import functools
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from infomax import checkpoint, sharding
from infomax.config import LoopConfig, QueryConfig, RewardConfig
from infomax.envs import make_env
from infomax.loop import labels_per_round, make_cycle
from infomax.presets import preset
from infomax.rl import make_optimizer, make_trainer

RTOL, ATOL = 2e-4, 1e-5


def _setup(num_envs=8, num_minibatches=2):
  pre = preset("point_nav")
  env = make_env("point_nav", **pre.env_overrides)
  rl = dataclasses.replace(pre.rl, num_envs=num_envs, unroll_length=20)
  ppo = dataclasses.replace(pre.ppo, num_minibatches=num_minibatches, num_updates_per_batch=2)
  return env, rl, ppo


def _cycle(num_envs=8, num_minibatches=2):
  env, rl, ppo = _setup(num_envs, num_minibatches)
  opt = make_optimizer(env, rl, ppo)
  loop = LoopConfig(num_cycles=3, label_budget=8, label_every=2, schedule="constant",
                    reward_fit_steps=3)
  # infogain: the pair scores go through map_pairs' sharded chunks (14 * 13 / 2 = 91 pairs,
  # padded to 92: 23 chunks of 4 on 4 batch devices, 46 of 2 on 2).
  query = QueryConfig(scheme="infogain", segment_length=10, num_candidates=14,
                      top_t=int(labels_per_round(loop).max()), num_samples=2, chunk_size=1,
                      tie_fit_steps=2)
  return make_cycle(env, rl, opt, loop, RewardConfig(batch_size=8, num_samples=2), query)


def _assert_close(a, b, what):
  """Equal up to floating-point reduction order.

  Float leaves agree to RTOL / ATOL, except that up to 1% of a leaf's elements may be off by up
  to 2e-3: Adam moves a parameter by about its learning rate (1e-3 here) whatever the size of
  the gradient, so a near-zero gradient whose sign another summation order flips leaves that
  one element ~2 lr away while the rest agree to 1e-7 (seen on a reward-network bias).
  """
  la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
  assert len(la) == len(lb), what
  for x, y in zip(la, lb):
    x, y = sharding.to_host(x), np.asarray(y)
    if not np.issubdtype(x.dtype, np.floating):
      np.testing.assert_array_equal(x, y, err_msg=what)
      continue
    close = np.isclose(x, y, rtol=RTOL, atol=ATOL, equal_nan=True)
    far = np.abs(x - y)[~close]
    assert far.size <= 0.01 * x.size and (far <= 2e-3).all(), (
        f"{what}: {far.size} of {x.size} elements differ, by up to {far.max():.3g}")


def _keys(seed, *shape):
  return jax.random.split(jax.random.PRNGKey(seed), int(np.prod(shape))).reshape(*shape, 2)


@functools.cache
def _shared():
  """The cycle, its one-device run (2 seeds, 3 cycles, 2 labelling rounds) and the 2 x 2 mesh
  program, shared by the checks (each compile costs seconds)."""
  cycle = _cycle()
  k_init, keys = _keys(0, 2), _keys(1, 2, 3)
  ref = jax.jit(cycle.run_seeds)(jax.jit(jax.vmap(cycle.init))(k_init), keys)
  prog_2x2 = sharding.shard(cycle, sharding.make_mesh(4, seed_devices=2))
  return cycle, k_init, keys, ref, prog_2x2


def check_cycle_envs_over_4_devices():
  """Envs and pairs over 4 devices (seeds vmapped on each) == the one-device cycle."""
  cycle, k_init, keys, (ref, ref_metrics), _ = _shared()
  mesh = sharding.make_mesh(4)
  assert sharding.describe(mesh) == "seeds 1 x batch 4 = 4 cpu device(s), 1 process(es)"
  prog = sharding.shard(cycle, mesh)
  states = prog.init_seeds(k_init)
  assert states.env.obs.sharding.spec == P(sharding.SEEDS, sharding.BATCH)
  assert {s.data.shape for s in states.env.obs.addressable_shards} == {(2, 2, 2)}
  assert all(x.sharding.is_fully_replicated for x in jax.tree.leaves(states.policy))
  final, metrics = prog.run_seeds(states, keys)
  _assert_close(final, ref, "states after 3 cycles")
  _assert_close(metrics, ref_metrics, "metrics")
  np.testing.assert_array_equal(np.asarray(final.queries), [8, 8])
  assert np.isfinite(np.asarray(metrics["top_score"])[:, ::2]).all()
  assert final.env.obs.sharding.spec == P(sharding.SEEDS, sharding.BATCH)
  prog.run_seeds(final, keys)
  assert prog.run_seeds.__wrapped__._cache_size() == 1  # a second chunk does not recompile


def check_cycle_seeds_and_envs_2x2():
  """Seeds over 2 devices x envs and pairs over 2 == the one-device cycle."""
  _, k_init, keys, (ref, ref_metrics), prog = _shared()
  states = prog.init_seeds(k_init)
  assert {s.data.shape for s in states.env.obs.addressable_shards} == {(1, 4, 2)}
  final, metrics = prog.run_seeds(states, keys)
  _assert_close(final, ref, "states after 3 cycles")
  _assert_close(metrics, ref_metrics, "metrics")


def check_trainer_run_over_4_devices():
  """The true-reward trainer (rl.py), one seed, ``run`` over 4 devices == plain jit."""
  env, rl, ppo = _setup()
  trainer = make_trainer(env, rl, ppo)
  prog = sharding.shard(trainer, sharding.make_mesh())
  keys = _keys(1, 3)
  final, metrics = prog.run(prog.init(jax.random.PRNGKey(0)), keys)
  ref, ref_metrics = jax.jit(trainer.run)(jax.jit(trainer.init)(jax.random.PRNGKey(0)), keys)
  assert final.env.obs.sharding.spec == P(sharding.BATCH)
  _assert_close(final, ref, "trainer state")
  _assert_close(metrics, ref_metrics, "trainer metrics")


def _raises(fn, *needles):
  try:
    fn()
  except ValueError as e:
    for needle in needles:
      assert needle in str(e), (needle, str(e))
    return str(e)
  raise AssertionError(f"no ValueError; expected one naming {needles}")


def check_indivisible_shapes_name_the_value():
  """num_envs, seeds and per-minibatch envs that 4 devices cannot split: one clear error each."""
  mesh = sharding.make_mesh(4)
  env, rl, ppo = _setup(num_envs=6, num_minibatches=2)
  trainer = make_trainer(env, rl, ppo)
  _raises(lambda: sharding.shard(trainer, mesh), "num_envs=6 is invalid on 4 devices",
          "multiple of 4, e.g. 4 or 8")
  # 8 envs in 4 minibatches: 2 per minibatch, on 4 devices (a trace-time check).
  env, rl, ppo = _setup(num_envs=8, num_minibatches=4)
  prog = sharding.shard(make_trainer(env, rl, ppo), mesh)
  _raises(lambda: prog.run(prog.init(jax.random.PRNGKey(0)), _keys(1, 1)),
          "environments per minibatch", "=2", "num_envs a multiple of 4 minibatches x 4 devices")
  env, rl, ppo = _setup()
  prog = sharding.shard(make_trainer(env, rl, ppo), sharding.make_mesh(4, seed_devices=2))
  _raises(lambda: prog.init_seeds(_keys(0, 3)), "seeds=3", "'seeds' axis", "2 or 4")
  _raises(lambda: sharding.make_mesh(5), "devices=5", "<= 4")
  _raises(lambda: sharding.make_mesh(4, seed_devices=3), "seed_devices=3", "divisor of 4")


def check_checkpoint_round_trip_sharded():
  """orbax save of a 2 x 2-sharded state and restore into the same layout: same values and
  shardings, and the run continues from the restored state exactly as from the saved one;
  restored into another mesh (1 x 4) or onto one device: the same values, laid out anew."""
  cycle, k_init, _, _, prog = _shared()
  states, _ = prog.run_seeds(prog.init_seeds(k_init), _keys(5, 2, 3))
  other = sharding.shard(cycle, sharding.make_mesh(4)).abstract_state(2)
  one = sharding.shard(cycle, sharding.make_mesh(1)).abstract_state(2)
  with tempfile.TemporaryDirectory() as tmp:
    checkpoint.save(tmp, 3, states)
    step, restored = checkpoint.restore(tmp, prog.abstract_state(2))
    _, on_1x4 = checkpoint.restore(tmp, other)
    _, on_one = checkpoint.restore(tmp, one)
  assert step == 3
  for a, b, c, d, o in zip(*map(jax.tree.leaves, (restored, states, on_1x4, on_one, other))):
    if np.size(b):
      assert a.sharding.is_equivalent_to(b.sharding, b.ndim), (a.sharding, b.sharding)
      assert c.sharding.is_equivalent_to(o.sharding, b.ndim), (c.sharding, o.sharding)
      assert len(d.sharding.device_set) == 1
    for x in (a, c, d):
      np.testing.assert_array_equal(sharding.to_host(x), sharding.to_host(b))
  keys = _keys(2, 2, 3)
  a = prog.run_seeds(states, keys)
  b = prog.run_seeds(restored, keys)
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
    np.testing.assert_array_equal(sharding.to_host(x), sharding.to_host(y))
  assert prog.run_seeds.__wrapped__._cache_size() == 1


CHECKS = {name[len("check_"):]: fn for name, fn in globals().items() if name.startswith("check_")}


def main(names):
  assert jax.device_count() == 4, f"expected 4 devices, got {jax.devices()} (set XLA_FLAGS)"
  for name in names or CHECKS:
    t0 = time.perf_counter()
    CHECKS[name]()
    print(f"ok {name} {time.perf_counter() - t0:.1f}", flush=True)


if __name__ == "__main__":
  main(sys.argv[1:])
