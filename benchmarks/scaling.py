"""Multi-device scaling of the full preference cycle: env steps per second on 1, 2, 4, ... devices.

For each device count n of ``--devices`` this builds the run that ``python -m infomax.run --env
ENV --devices n`` builds (the CLI's own setup: the env preset, information-gain queries, the BNN
reward model, the oracle teacher; ``--set`` overrides as in the CLI), shards it over the first n
devices with ``infomax.sharding`` (environments, rollouts, PPO minibatches and the candidate
pairs over the ``batch`` axis; parameters replicated), runs ``--cycles`` cycles in chunks of one
labelling round (``label_every`` cycles, so every timed chunk holds exactly one round of
ranking, labelling and reward fit) and then evaluates the policy's mode on the true reward:

- **env steps/s**: the chunk's physics steps (``num_envs x unroll_length x action_repeat`` per
  cycle) over its median wall time, the chunks after the first two (the first compiles; the
  second would show a recompilation; ``chunk_s`` in the JSON lists every chunk's time);
- **scaling efficiency**: env steps/s at n devices over n times that at the fewest devices
  measured (1 where run): 1.0 is perfect;
- **final return**: the true return of the policy's mode after the run, mean over ``--eval-envs``
  fresh environments;
- **compile s**: the first chunk's wall time less a steady chunk's; **peak MiB**: device 0's
  ``peak_bytes_in_use`` where the backend reports it (the process's peak so far).

``--mode weak`` (default) keeps ``--envs-per-device`` environments on each device (n times as
many in all), the way a bigger machine is used, and compares throughput at equal work per
device; ``--mode strong`` keeps ``--num-envs`` in all. The candidate pairs per round are the
preset's in both modes: each device scores its share, so that stage scales strongly. Weak runs at
different n learn from different numbers of environments, so their final returns differ.

Each device count can run in its own call: with ``--json PATH`` the rows of earlier calls with
the same settings are kept (a row is replaced by a new one with the same device count) and the
table and efficiencies cover all of them. The table names the device; compare rows of one device
kind only.

Usage:
  python benchmarks/scaling.py --env reacher --json benchmarks/results_scaling_gpu.json  # all GPUs
  python benchmarks/scaling.py --env reacher --devices 1 2 --json r.json     # some counts
  XLA_FLAGS=--xla_force_host_platform_device_count=2 python benchmarks/scaling.py \\
      --env point_nav --devices 1 2 --envs-per-device 16 --cycles 12   # CPU: checks, no figure
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import statistics
import sys
import time

import jax
import numpy as np

from _record import command_line, versions  # benchmarks/ is on sys.path when run as a script
from infomax import run as cli
from infomax import sharding
from infomax.envs.registry import ENV_NAMES
from infomax.presets import preset
from infomax.rl import evaluate


@dataclasses.dataclass(frozen=True)
class Settings:
  """What makes rows comparable (stored in the JSON; rows of other settings are dropped)."""

  env: str
  mode: str
  envs_per_device: int | None
  num_envs: int | None
  cycles: int
  sets: tuple[str, ...]
  backend: str
  seed: int


def _parse(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--env", default="reacher", choices=ENV_NAMES)
  p.add_argument("--devices", type=int, nargs="+", default=None,
                 help="device counts, one row each (default: 1, 2, 4, ... up to all devices)")
  p.add_argument("--mode", default="weak", choices=("weak", "strong"),
                 help="weak: --envs-per-device on each device; strong: --num-envs in all")
  p.add_argument("--envs-per-device", type=int, default=None,
                 help="weak mode (default: the CLI's default for one device of this kind)")
  p.add_argument("--num-envs", type=int, default=None,
                 help="strong mode (default: the CLI's default for one device of this kind)")
  p.add_argument("--cycles", type=int, default=None,
                 help="cycles per run (default: the CLI's default for one device of this kind)")
  p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                 help="preset overrides, as the CLI's --set")
  p.add_argument("--backend", default="mjx", help="Brax physics backend (default: %(default)s)")
  p.add_argument("--eval-envs", type=int, default=64, help="episodes in the final evaluation")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--json", default=None, help="write (and extend) the results in this JSON file")
  args = p.parse_args(argv)
  available = jax.device_count()
  if args.devices is None:
    args.devices = [n for n in (1, 2, 4, 8, 16, 32, 64) if n <= available]
  bad = [n for n in args.devices if not 1 <= n <= available]
  if bad:
    p.error(f"--devices {bad[0]} is invalid; allowed: 1 to {available} (the devices jax sees)")
  return args


def default_settings(args) -> Settings:
  """The settings with the CLI's one-device defaults filled in."""
  accel = jax.default_backend() != "cpu"
  envs, cycles = preset(args.env).default_sizes(accel)
  return Settings(env=args.env, mode=args.mode,
                  envs_per_device=(args.envs_per_device or envs) if args.mode == "weak" else None,
                  num_envs=(args.num_envs or envs) if args.mode == "strong" else None,
                  cycles=args.cycles or cycles, sets=tuple(args.set), backend=args.backend,
                  seed=args.seed)


def total_envs(settings: Settings, devices: int) -> int:
  """Environments of the run on ``devices`` devices."""
  if settings.mode == "weak":
    return settings.envs_per_device * devices
  return settings.num_envs


def efficiencies(rows: list[dict]) -> dict[int, float]:
  """Scaling efficiency per device count: ``sps(n) / (n / n0 * sps(n0))`` with ``n0`` the fewest
  devices among ``rows`` (each row a dict with ``devices`` and ``env_steps_per_s``)."""
  base = min(rows, key=lambda r: r["devices"])
  return {r["devices"]: r["env_steps_per_s"] / (r["devices"] / base["devices"] *
                                                 base["env_steps_per_s"]) for r in rows}


def measure(settings: Settings, devices: int, eval_envs: int, log=print) -> dict:
  """One run on ``devices`` devices: steady env steps/s, compile time and the final return."""
  argv = ["--env", settings.env, "--num-envs", str(total_envs(settings, devices)),
          "--cycles", str(settings.cycles), "--seed", str(settings.seed),
          "--backend", settings.backend, "--eval-envs", str(eval_envs), "--no-progress"]
  for item in settings.sets:
    argv += ["--set", item]
  args = cli.build_parser().parse_args(argv)
  setup = cli._Setup(args)  # The CLI's own setup: the benchmark runs what the CLI runs.
  mesh = sharding.make_mesh(devices)
  prog = sharding.shard(setup.program, mesh)
  every = setup.loop.label_every
  chunks = -(-settings.cycles // every)
  if chunks < 3:
    raise ValueError(f"--cycles {settings.cycles} is invalid: the timing needs at least 3 "
                     f"chunks of {every} cycles (label_every), i.e. --cycles >= {3 * every}")
  k_init, k_run, k_eval = jax.random.split(jax.random.PRNGKey(settings.seed), 3)
  state = prog.init_seeds(k_init[None])
  keys = jax.random.split(k_run, chunks * every).reshape(1, chunks, every, -1)
  times, done = [], 0
  t_run = time.perf_counter()
  for c in range(chunks):
    n = min(every, settings.cycles - done)
    t0 = time.perf_counter()
    state, metrics = prog.run_seeds(state, keys[:, c, :n])
    jax.block_until_ready((state, metrics))
    times.append(time.perf_counter() - t0)
    done += n
    if c == 0 or (c + 1) % max(1, chunks // 5) == 0 or c + 1 == chunks:
      log(f"  {devices} device(s): cycle {done}/{settings.cycles}, chunk {times[-1]:.2f} s, "
          f"labels {int(np.asarray(state.queries).mean())}")
  wall = time.perf_counter() - t_run
  steady = times[2:] if settings.cycles % every == 0 else times[2:-1] or times[2:]
  t = statistics.median(steady)
  steps_per_chunk = every * setup.steps_per_cycle
  host = sharding.to_host(state)
  opt = setup.optimizer
  ev = jax.jit(jax.vmap(lambda s, k: evaluate(setup.env, lambda o, kk: opt.mode(s.policy, o), k,
                                              eval_envs)))(host, k_eval[None])
  stats = jax.devices()[0].memory_stats() or {}
  return {"devices": devices, "num_envs": setup.rl.num_envs, "cycles": settings.cycles,
          "label_every": every, "steps_per_cycle": setup.steps_per_cycle,
          "env_steps_per_s": steps_per_chunk / t, "chunk_s_median": t, "chunk_s": times,
          "compile_s": max(times[0] - t, 0.0), "wall_s": wall,
          "final_return": float(np.asarray(ev["episode_return"]).mean()),
          "labels": int(np.asarray(host.queries).mean()),
          "peak_mib": stats.get("peak_bytes_in_use", 0) / 2**20 or None,
          "mesh": sharding.describe(mesh)}


def _table(rows: list[dict]) -> str:
  eff = efficiencies(rows)
  cols = ("devices", "envs", "env steps/s", "efficiency", "chunk s", "compile s", "final return",
          "labels", "peak MiB")
  lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
  for r in sorted(rows, key=lambda r: r["devices"]):
    peak = f"{r['peak_mib']:,.0f}" if r.get("peak_mib") else "-"
    lines.append(f"| {r['devices']} | {r['num_envs']:,} | {r['env_steps_per_s']:,.0f} | "
                 f"{eff[r['devices']]:.3f} | {r['chunk_s_median']:.3f} | {r['compile_s']:.1f} | "
                 f"{r['final_return']:.2f} | {r['labels']} | {peak} |")
  return "\n".join(lines)


def main(argv=None) -> int:
  args = _parse(argv)
  settings = default_settings(args)
  device = jax.devices()[0]
  header = {"device": f"{device.platform}: {device.device_kind} (x{jax.device_count()})",
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "command": command_line(),
            "versions": {**versions(), "python": platform.python_version()},
            "settings": dataclasses.asdict(settings)}
  rows = []
  if args.json and os.path.exists(args.json):
    with open(args.json) as f:
      old = json.load(f)
    same = (old.get("settings") == json.loads(json.dumps(header["settings"]))
            and old.get("device") == header["device"])
    if same:
      rows = [r for r in old["rows"] if r["devices"] not in args.devices]
      header["earlier_commands"] = old.get("earlier_commands", []) + [old["command"]]
    else:
      print(f"# {args.json}: other settings or device; its rows are replaced", flush=True)
  for k, v in header.items():
    print(f"# {k}: {v}", flush=True)
  for n in args.devices:
    print(f"[{time.strftime('%H:%M:%S')}] {n} device(s), "
          f"{total_envs(settings, n):,} envs, {settings.cycles} cycles", flush=True)
    try:
      rows.append(measure(settings, n, args.eval_envs))
    except ValueError as e:  # Sizes the mesh cannot split, named by sharding.
      print(f"benchmarks/scaling.py: error: {e}", file=sys.stderr)
      return 2
    if args.json:
      with open(args.json, "w") as f:
        json.dump({**header, "rows": rows, "efficiency": efficiencies(rows)}, f, indent=1)
  print(_table(rows), flush=True)
  return 0


if __name__ == "__main__":
  sys.exit(main())
