"""Sharding overhead at one device: cycles per second of the plain and the sharded program.

The same point_nav preference cycle (rollout, PPO on the learned reward, and every
``--label-every`` cycles a labelling round: information-gain scores of all candidate pairs,
synthetic teacher, reward fit) and the true-reward trainer (rollout + PPO), compiled two ways:

* plain: ``jax.jit(program.run)``, the one-device program with no mesh;
* sharded: ``infomax.sharding.shard(program, make_mesh(--devices)).run``: jit with
  ``NamedSharding`` in/out shardings and the batch-axis constraints inside the cycle, on a mesh
  of ``--devices`` devices (1 by default: the overhead the sharding path adds where it cannot
  help).

Each call runs a chunk of ``--chunk`` cycles from the same input state; the two variants are
called alternately (so load on a shared machine hits both alike); the median of ``--repeats``
calls is reported, after compilation, and the ratio of the fastest calls (less sensitive to other
load). At one device the two compile to the same operations (the batch constraints are dropped
for a single batch device) and compute the same numbers: the largest absolute difference of the
final states is printed as a check.

Usage:
  python benchmarks/sharding_overhead.py                                  # GPU
  python benchmarks/sharding_overhead.py --num-envs 32 --repeats 5        # CPU, small
Writes a JSON record with --json PATH.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import platform
import statistics
import sys
import time

import jax
import numpy as np

from infomax import sharding
from infomax.config import LoopConfig
from infomax.envs import make_env
from _record import command_line  # benchmarks/ is on sys.path when run as a script
from infomax.loop import labels_per_round, make_cycle
from infomax.presets import preset
from infomax.rl import make_optimizer, make_trainer


def _parse():
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--num-envs", type=int, nargs="+", default=[32, 2048],
                 help="environments B, one row per value (the point_nav preset has 32; B / 4 "
                      "must divide over --devices)")
  p.add_argument("--programs", nargs="+", default=["cycle", "trainer"],
                 choices=["cycle", "trainer"], help="preference cycle and/or true-reward RL")
  p.add_argument("--devices", type=int, default=1, help="devices of the sharded variant's mesh")
  p.add_argument("--chunk", type=int, default=8, help="cycles per timed call")
  p.add_argument("--label-every", type=int, default=4,
                 help="a labelling round every N cycles (2 per chunk of 8)")
  p.add_argument("--candidates", type=int, default=64,
                 help="segments per labelling round; all m (m - 1) / 2 pairs are scored")
  p.add_argument("--chunk-size", type=int, default=None,
                 help="pairs scored at once (default: the point_nav preset's)")
  p.add_argument("--repeats", type=int, default=5, help="timed calls per variant")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--json", default=None, help="write the results to this JSON file")
  return p.parse_args()


def _programs(args, num_envs):
  pre = preset("point_nav")
  env = make_env("point_nav", **pre.env_overrides)
  ppo = pre.ppo  # 4 minibatches of B / 4 environments, 4 epochs: 16 Adam steps per cycle.
  rl = dataclasses.replace(pre.rl, num_envs=num_envs)
  out = {}
  if "cycle" in args.programs:
    loop = LoopConfig(num_cycles=args.chunk, label_budget=20 * (-(-args.chunk // args.label_every)),
                      label_every=args.label_every, schedule="constant",
                      reward_fit_steps=pre.loop.reward_fit_steps)
    query = dataclasses.replace(pre.query, num_candidates=args.candidates,
                                top_t=int(labels_per_round(loop).max()),
                                chunk_size=args.chunk_size or pre.query.chunk_size)
    out["cycle"] = make_cycle(env, rl, make_optimizer(env, rl, ppo), loop, pre.reward, query)
  if "trainer" in args.programs:
    out["trainer"] = make_trainer(env, rl, ppo)
  return out, rl


def _block(tree):
  return jax.block_until_ready(tree)


def main():
  args = _parse()
  device = jax.devices()[0]
  header = {
      "device": f"{device.platform}: {device.device_kind} (x{jax.device_count()})",
      "jax": jax.__version__, "python": platform.python_version(),
      "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
      "command": command_line(),
      "env": "point_nav", "chunk": args.chunk, "label_every": args.label_every,
      "candidates": args.candidates,
      "chunk_size": args.chunk_size or preset("point_nav").query.chunk_size,
      "devices": args.devices, "repeats": args.repeats,
  }
  for k, v in header.items():
    print(f"# {k}: {v}")
  mesh = sharding.make_mesh(args.devices)
  print(f"# mesh: {sharding.describe(mesh)}")
  cols = ("program", "B", "plain cycles/s", "sharded cycles/s", "sharded / plain",
          "sharded / plain, best call", "plain env steps/s", "plain compile s",
          "sharded compile s", "max |diff|")
  print("| " + " | ".join(cols) + " |")
  print("|" + "---|" * len(cols))
  rows = []
  for num_envs in args.num_envs:
    programs, rl = _programs(args, num_envs)
    for name, program in programs.items():
      k_init, k_run = jax.random.split(jax.random.PRNGKey(args.seed))
      keys = jax.random.split(k_run, args.chunk)
      plain_run = jax.jit(program.run)
      prog = sharding.shard(program, mesh)
      # The sharded init's leaves are strongly typed (what run returns); give the plain run the
      # same input types so that neither recompiles between calls.
      state = _block(prog.init(k_init))
      plain_state = jax.device_put(jax.tree.map(np.asarray, state))  # On the default device.
      t0 = time.perf_counter()
      plain_out = _block(plain_run(plain_state, keys))
      plain_compile = time.perf_counter() - t0
      t0 = time.perf_counter()
      sharded_out = _block(prog.run(state, keys))
      sharded_compile = time.perf_counter() - t0
      diff = max((float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))))
                  for a, b in zip(jax.tree.leaves(plain_out), jax.tree.leaves(sharded_out))
                  if np.size(a)), default=0.0)
      times = {"plain": [], "sharded": []}
      for _ in range(args.repeats):
        for variant, call in (("plain", lambda: plain_run(plain_state, keys)),
                              ("sharded", lambda: prog.run(state, keys))):
          t0 = time.perf_counter()
          _block(call())
          times[variant].append(time.perf_counter() - t0)
      plain_t, sharded_t = (statistics.median(times[v]) for v in ("plain", "sharded"))
      row = {"program": name, "num_envs": num_envs,
             "plain_cycles_per_s": args.chunk / plain_t,
             "sharded_cycles_per_s": args.chunk / sharded_t,
             "sharded_over_plain": plain_t / sharded_t,
             "sharded_over_plain_best": min(times["plain"]) / min(times["sharded"]),
             "plain_env_steps_per_s": args.chunk * rl.env_steps_per_iteration / plain_t,
             "plain_compile_s": plain_compile, "sharded_compile_s": sharded_compile,
             "max_abs_diff": diff, "plain_times_s": times["plain"],
             "sharded_times_s": times["sharded"]}
      rows.append(row)
      print(f"| {name} | {num_envs} | {row['plain_cycles_per_s']:,.2f} | "
            f"{row['sharded_cycles_per_s']:,.2f} | {row['sharded_over_plain']:.3f} | "
            f"{row['sharded_over_plain_best']:.3f} | "
            f"{row['plain_env_steps_per_s']:,.0f} | {plain_compile:.1f} | {sharded_compile:.1f} | "
            f"{diff:.2g} |", flush=True)
      if args.json:
        with open(args.json, "w") as f:
          json.dump({**header, "mesh": sharding.describe(mesh), "rows": rows}, f, indent=1)


if __name__ == "__main__":
  main()
