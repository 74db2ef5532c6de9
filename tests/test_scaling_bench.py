"""benchmarks/scaling.py: the efficiency arithmetic, and (slow) a run on 2 simulated CPU devices.

The CPU run checks the script end to end (sharded runs at 1 and 2 devices, the table, the JSON
that later calls extend); its timings are no scaling figure (2 simulated devices share the cores).
"""

import json
import math
import os
import subprocess
import sys

import pytest

_BENCH = os.path.join(os.path.dirname(__file__), os.pardir, "benchmarks")
sys.path.insert(0, _BENCH)
import scaling  # noqa: E402


def _settings(mode, per_device=None, num_envs=None):
  return scaling.Settings(env="point_nav", mode=mode, envs_per_device=per_device,
                          num_envs=num_envs, cycles=12, sets=(), backend="mjx", seed=0)


def test_efficiency_is_throughput_over_linear_from_the_fewest_devices():
  rows = [{"devices": 4, "env_steps_per_s": 340.0}, {"devices": 1, "env_steps_per_s": 100.0},
          {"devices": 2, "env_steps_per_s": 180.0}]
  assert scaling.efficiencies(rows) == pytest.approx({1: 1.0, 2: 0.9, 4: 0.85})
  # Without a 1-device row the fewest devices measured are the base: 340 / (4 / 2 * 180).
  assert scaling.efficiencies(rows[::2]) == pytest.approx({4: 340 / 360, 2: 1.0})


def test_weak_mode_scales_the_envs_and_strong_mode_keeps_them():
  assert [scaling.total_envs(_settings("weak", per_device=16), n) for n in (1, 2, 8)] == \
      [16, 32, 128]
  assert [scaling.total_envs(_settings("strong", num_envs=64), n) for n in (1, 2, 8)] == \
      [64, 64, 64]


def test_more_devices_than_jax_sees_names_the_value(capsys):
  with pytest.raises(SystemExit):
    scaling._parse(["--devices", "1", "99"])
  assert "--devices 99 is invalid; allowed: 1 to" in capsys.readouterr().err


@pytest.mark.slow
def test_two_simulated_devices_end_to_end(tmp_path):
  out = tmp_path / "scaling.json"
  env = {**os.environ, "JAX_PLATFORMS": "cpu",
         "XLA_FLAGS": "--xla_force_host_platform_device_count=2 "
                      "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"}
  cmd = [sys.executable, os.path.join(_BENCH, "scaling.py"), "--env", "point_nav",
         "--envs-per-device", "8", "--cycles", "12", "--eval-envs", "8", "--json", str(out)]
  proc = subprocess.run(cmd + ["--devices", "1", "2"], env=env, capture_output=True, text=True,
                        timeout=900)
  assert proc.returncode == 0, proc.stderr[-3000:]
  assert "| devices | envs | env steps/s | efficiency |" in proc.stdout
  record = json.loads(out.read_text())
  rows = {r["devices"]: r for r in record["rows"]}
  assert sorted(rows) == [1, 2] and record["settings"]["mode"] == "weak"
  assert [rows[n]["num_envs"] for n in (1, 2)] == [8, 16]
  for r in rows.values():
    assert r["mesh"].startswith(f"seeds 1 x batch {r['devices']} = {r['devices']} cpu device(s)")
    assert math.isfinite(r["env_steps_per_s"]) and r["env_steps_per_s"] > 0
    assert -1000 < r["final_return"] < 0  # point_nav: minus the distance to the goal per step.
    assert r["labels"] == 200  # The preset's budget, spent in the 3 rounds of 12 cycles.
    assert len(r["chunk_s"]) == 3
  assert record["efficiency"]["1"] == 1.0
  # A later call with the same settings replaces its device counts' rows and keeps the others.
  proc = subprocess.run(cmd + ["--devices", "2"], env=env, capture_output=True, text=True,
                        timeout=900)
  assert proc.returncode == 0, proc.stderr[-3000:]
  again = json.loads(out.read_text())
  assert sorted(r["devices"] for r in again["rows"]) == [1, 2]
  assert [r for r in again["rows"] if r["devices"] == 1][0] == rows[1]
  assert len(again["earlier_commands"]) == 1
