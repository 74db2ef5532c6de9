"""Compile time of the whole preference cycle, per environment, in CPU seconds and wall seconds.

For each env's preset (``infomax.presets``; information-gain queries, BNN, oracle) at
``--num-envs`` environments, this lowers and compiles ``jit(Cycle.run)`` over one labelling period
(``label_every`` cycles, the chunk ``infomax.run`` compiles) and reports the process CPU time of
tracing + lowering and of XLA's compile, and their wall time. XLA's CPU compile is mostly one
thread, so on a shared machine the CPU seconds bound what an idle one takes; the wall time shows
the sharing. Where the preset has exploration candidates (``LoopConfig.explore_fraction``), a
second row compiles the same cycle without them, which traces the physics step once fewer.

Nothing is cached between rows (no persistent compilation cache is configured), and each row
builds its own program, so the rows do not share compiled code.

Usage:
  python benchmarks/compile_time.py --json results.json          # every env, 64 envs
  python benchmarks/compile_time.py --envs reacher hopper --num-envs 256
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import platform
import sys
import time

import jax

# The cycle exactly as cycle_throughput.py builds it (benchmarks/ is on sys.path as a script).
from _record import command_line  # noqa: E402
from cycle_throughput import _configs, _make  # noqa: E402

from infomax.presets import preset  # noqa: E402

ENVS = ("point_nav", "pendulum", "reacher", "hopper")


def measure(name: str, num_envs: int, backend: str = "mjx", explore: bool = True) -> dict:
  """CPU and wall seconds of ``jit(run).lower(...)`` and ``.compile()`` for one env's cycle."""
  pre, env, rl = _configs(name, num_envs, backend)
  if not explore:
    pre = dataclasses.replace(pre, loop=dataclasses.replace(pre.loop, explore_fraction=0.0))
  loop, program = pre.loop, _make(pre, env, rl, "cycle")
  state = jax.jit(program.init)(jax.random.PRNGKey(0))
  keys = jax.random.split(jax.random.PRNGKey(1), loop.label_every)
  c0, t0 = time.process_time(), time.perf_counter()
  lowered = jax.jit(program.run).lower(state, keys)
  c1, t1 = time.process_time(), time.perf_counter()
  lowered.compile()
  c2, t2 = time.process_time(), time.perf_counter()
  return {"env": name, "num_envs": num_envs, "explore_fraction": loop.explore_fraction,
          "trace_lower_cpu_s": c1 - c0, "compile_cpu_s": c2 - c1, "total_cpu_s": c2 - c0,
          "trace_lower_s": t1 - t0, "compile_s": t2 - t1, "total_s": t2 - t0}


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(description=__doc__,
                               formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--envs", nargs="+", default=list(ENVS), choices=ENVS)
  ap.add_argument("--num-envs", type=int, default=64,
                  help="parallel environments (a multiple of 32, the presets' minibatches)")
  ap.add_argument("--backend", default="mjx", help="Brax backend of the MuJoCo envs")
  ap.add_argument("--json", default=None, help="write the results here")
  args = ap.parse_args(argv)
  if args.num_envs % 32:
    ap.error(f"--num-envs {args.num_envs} must be a multiple of 32 (the presets' minibatches)")
  device = jax.devices()[0]
  header = {"device": f"{device.platform}: {device.device_kind}", "jax": jax.__version__,
            "python": platform.python_version(), "command": command_line(),
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")}
  print(json.dumps(header), flush=True)
  rows = []
  for name in args.envs:
    variants = [True, False] if preset(name).loop.explore_fraction > 0 else [True]
    for explore in variants:
      rows.append(r := measure(name, args.num_envs, args.backend, explore))
      print(f"{name} (explore_fraction {r['explore_fraction']}): {r['total_cpu_s']:.1f} CPU s "
            f"(trace+lower {r['trace_lower_cpu_s']:.1f}, compile {r['compile_cpu_s']:.1f}), "
            f"{r['total_s']:.1f} s wall", flush=True)
      if args.json:
        with open(args.json, "w") as f:
          json.dump({**header, "rows": rows}, f, indent=1)
  print("\n| env | envs | explore_fraction | trace+lower CPU s | compile CPU s | total CPU s | "
        "total wall s |")
  print("|---|---|---|---|---|---|---|")
  for r in rows:
    print(f"| {r['env']} | {r['num_envs']} | {r['explore_fraction']} | "
          f"{r['trace_lower_cpu_s']:.1f} | {r['compile_cpu_s']:.1f} | {r['total_cpu_s']:.1f} | "
          f"{r['total_s']:.1f} |")
  return 0


if __name__ == "__main__":
  sys.exit(main())
