"""The cycle sharded over devices: equal to one device, clear errors, sharded checkpoints.

The multi-device checks need 4 simulated CPU devices, which must be requested before jax
initialises (this process already has), so they run in one fresh interpreter:
``tests/sharding_checks.py`` (a tiny point_nav config; about a minute on a 2-core CPU).
"""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import pytest

from infomax import sharding

_CHECKS = os.path.join(os.path.dirname(__file__), "sharding_checks.py")
# The checks compare two compiled programs with each other, so XLA's slower CPU optimisations
# buy nothing here; without them the compiles take half the time.
_XLA_FLAGS = ("--xla_force_host_platform_device_count=4 --xla_backend_optimization_level=0 "
              "--xla_llvm_disable_expensive_passes=true")


@pytest.fixture(scope="module")
def checks():
  env = {**os.environ, "XLA_FLAGS": _XLA_FLAGS, "JAX_PLATFORMS": "cpu"}
  proc = subprocess.run([sys.executable, _CHECKS], env=env, capture_output=True, text=True,
                        timeout=900)
  passed = {line.split()[1] for line in proc.stdout.splitlines() if line.startswith("ok ")}
  return proc, passed


@pytest.mark.parametrize("name", [
    "cycle_envs_over_4_devices",          # envs + pairs over 4 devices == one device
    "cycle_seeds_and_envs_2x2",           # seeds over 2 x envs + pairs over 2 == one device
    "trainer_run_over_4_devices",         # rl.py's true-reward trainer
    "indivisible_shapes_name_the_value",  # num_envs, seeds, per-minibatch envs, mesh sizes
    "checkpoint_round_trip_sharded",      # orbax save/restore of a sharded state
])
def test_on_4_cpu_devices(checks, name):
  proc, passed = checks
  assert name in passed, f"exit {proc.returncode}\n{proc.stdout}\n{proc.stderr[-4000:]}"


def test_annotations_are_no_ops_without_a_mesh():
  # Outside ``sharding.shard`` (plain jit), the cycle is the one-device program, unchanged.
  x = jnp.ones((6, 3))
  assert sharding.constrain(x, 0, "num_envs") is x
  assert jax.jit(lambda y: sharding.constrain(y, 0, "num_envs"))(x).shape == (6, 3)
  assert sharding.batch_devices() == 1


def test_mesh_sizes_name_the_value():
  n = jax.device_count()
  mesh = sharding.make_mesh()
  assert mesh.shape == {sharding.SEEDS: 1, sharding.BATCH: n}
  with pytest.raises(ValueError, match=rf"devices={n + 1} is invalid; allowed: 1 <= value <= {n}"):
    sharding.make_mesh(n + 1)
  err = sharding.divisibility_error("num_envs", 6, 4)
  assert str(err) == ("num_envs=6 is invalid on 4 devices (the mesh's 'batch' axis shards it); "
                      "allowed: a multiple of 4, e.g. 4 or 8, or fewer devices")
