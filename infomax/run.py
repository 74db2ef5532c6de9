"""Command-line entry point: ``python -m infomax.run --env NAME``.

For now this trains a policy on the environment's true reward (the ceiling the preference loop is
measured against) with a progress bar, a summary table and, with ``--out``, the config, metrics
(JSONL, appended after every chunk so nothing is lost on a crash) and a learning-curve plot.
This module is the only place in infomax that does I/O.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time

from infomax.envs.registry import BACKENDS, ENV_NAMES


class _OneLineParser(argparse.ArgumentParser):
  """An ArgumentParser whose errors are one line naming the option and the valid values."""

  def error(self, message: str):
    self.exit(2, f"{self.prog}: error: {message}\n")


def _positive_int(text: str) -> int:
  try:
    value = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"{text!r} is not an integer (expected an integer >= 1)")
  if value < 1:
    raise argparse.ArgumentTypeError(f"{value} is invalid (expected an integer >= 1)")
  return value


def build_parser() -> argparse.ArgumentParser:
  p = _OneLineParser(
      prog="python -m infomax.run",
      description="Train an agent with infomax. Without preference options this trains on the "
                  "environment's true reward.")
  p.add_argument("--env", default="point_nav", choices=ENV_NAMES,
                 help="environment (default: %(default)s)")
  p.add_argument("--algo", default="ppo", choices=("ppo", "trpo"),
                 help="policy optimiser (default: %(default)s)")
  p.add_argument("--iterations", type=_positive_int, default=None,
                 help="rollout + update iterations (default: the env preset's)")
  p.add_argument("--num-envs", type=_positive_int, default=None,
                 help="parallel environments (default: the env preset's)")
  p.add_argument("--unroll-length", type=_positive_int, default=None,
                 help="steps per environment per rollout (default: the env preset's)")
  p.add_argument("--episode-length", type=_positive_int, default=None,
                 help="episode time limit in env steps (default: the env preset's)")
  p.add_argument("--backend", default="mjx", choices=BACKENDS,
                 help="Brax physics backend of the MuJoCo tasks (default: %(default)s)")
  p.add_argument("--seed", type=int, default=0, help="PRNG seed (default: %(default)s)")
  p.add_argument("--chunk", type=_positive_int, default=None,
                 help="iterations per compiled chunk between progress reports "
                      "(default: about 20 reports per run)")
  p.add_argument("--eval-envs", type=_positive_int, default=64,
                 help="environments in the final evaluation (default: %(default)s)")
  p.add_argument("--out", default=None,
                 help="folder for config.json, metrics.jsonl, summary.json and plots")
  p.add_argument("--no-progress", action="store_true", help="no progress bar")
  return p


def _configs(args):
  from infomax.presets import preset

  pre = preset(args.env)
  rl = dataclasses.replace(
      pre.rl, algo=args.algo,
      num_iterations=args.iterations or pre.rl.num_iterations,
      num_envs=args.num_envs or pre.rl.num_envs,
      unroll_length=args.unroll_length or pre.rl.unroll_length)
  env_overrides = dict(pre.env_overrides)
  if args.episode_length:
    env_overrides["episode_length"] = args.episode_length
  if args.env != "point_nav":
    env_overrides["backend"] = args.backend
  return env_overrides, rl, pre.algo_config(args.algo)


def _plot(path, rows, title):
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  pts = [(r["env_steps"], r["episode_return"]) for r in rows
         if r.get("episode_return") is not None and math.isfinite(r["episode_return"])]
  fig, ax = plt.subplots(figsize=(6, 4))
  if pts:
    ax.plot(*zip(*pts), marker="o", ms=3)
  ax.set_xlabel("env steps")
  ax.set_ylabel("true episode return (training episodes)")
  ax.set_title(title)
  ax.grid(alpha=0.3)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)


def main(argv=None) -> int:
  args = build_parser().parse_args(argv)
  try:
    env_overrides, rl, algo_cfg = _configs(args)
  except ValueError as e:
    print(f"python -m infomax.run: error: {e}", file=sys.stderr)
    return 2

  import jax
  import numpy as np
  from tqdm import tqdm

  from infomax.envs import make_env
  from infomax.rl import evaluate, make_trainer

  try:
    env = make_env(args.env, **env_overrides)
    trainer = make_trainer(env, rl, algo_cfg)
  except ValueError as e:
    print(f"python -m infomax.run: error: {e}", file=sys.stderr)
    return 2

  chunk = args.chunk or max(1, rl.num_iterations // 20)
  steps_per_iter = rl.env_steps_per_iteration * env.action_repeat
  record = {"env": args.env, "env_overrides": env_overrides, "seed": args.seed,
            "rl": dataclasses.asdict(rl), "algo": dataclasses.asdict(algo_cfg),
            "device": str(jax.devices()[0]), "jax": jax.__version__}
  metrics_file = None
  if args.out:
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "config.json"), "w") as f:
      json.dump(record, f, indent=1, default=str)
    metrics_file = open(os.path.join(args.out, "metrics.jsonl"), "w")

  k_init, k_train, k_eval = jax.random.split(jax.random.PRNGKey(args.seed), 3)
  run = jax.jit(trainer.run)
  t_start = time.perf_counter()
  state = jax.jit(trainer.init)(k_init)
  rows, done = [], 0
  bar = tqdm(total=rl.num_iterations, unit="it", disable=args.no_progress, dynamic_ncols=True,
             desc=f"{args.env}/{args.algo}")
  t_compiled = None
  while done < rl.num_iterations:
    n = min(chunk, rl.num_iterations - done)
    keys = jax.random.split(jax.random.fold_in(k_train, done), n)
    state, m = run(state, keys)
    m = jax.tree.map(np.asarray, m)
    if t_compiled is None:
      t_compiled = time.perf_counter()
    for i in range(n):
      row = {"iteration": done + i + 1, "env_steps": (done + i + 1) * steps_per_iter}
      row.update({k: float(v[i]) for k, v in m.items()})
      rows.append(row)
      if metrics_file:
        metrics_file.write(json.dumps({k: (None if isinstance(v, float) and not math.isfinite(v)
                                           else v) for k, v in row.items()}) + "\n")
    if metrics_file:
      metrics_file.flush()
    done += n
    returns = [r["episode_return"] for r in rows[-n:] if math.isfinite(r["episode_return"])]
    bar.set_postfix(env_steps=f"{done * steps_per_iter:.3g}",
                    ret=f"{np.mean(returns):.1f}" if returns else "n/a")
    bar.update(n)
  bar.close()
  train_s = time.perf_counter() - t_start
  if metrics_file:
    metrics_file.close()

  opt = trainer.optimizer
  ev = jax.jit(lambda s, k: evaluate(env, lambda o, kk: opt.mode(s.policy, o), k, args.eval_envs))(
      state, k_eval)
  summary = {"env": args.env, "algo": args.algo, "iterations": rl.num_iterations,
             "env_steps": rl.num_iterations * steps_per_iter, "wall_s": round(train_s, 1),
             "eval_return_mean": float(np.mean(ev["episode_return"])),
             "eval_return_std": float(np.std(ev["episode_return"]))}
  summary.update({f"eval_{k}_mean": float(np.mean(v)) for k, v in ev.items()
                  if k.startswith("final_")})
  first = [r["episode_return"] for r in rows[: max(1, len(rows) // 10)]
           if math.isfinite(r["episode_return"])]
  if first:
    summary["train_return_first_10pct"] = float(np.mean(first))
  print()
  width = max(len(k) for k in summary)
  for k, v in summary.items():
    print(f"  {k:<{width}}  {v:.4g}" if isinstance(v, float) else f"  {k:<{width}}  {v}")
  if args.out:
    with open(os.path.join(args.out, "summary.json"), "w") as f:
      json.dump(summary, f, indent=1)
    _plot(os.path.join(args.out, "return.png"), rows, f"{args.env} / {args.algo} (true reward)")
    print(f"  wrote {args.out}/config.json, metrics.jsonl, summary.json, return.png")
  return 0


if __name__ == "__main__":
  sys.exit(main())
