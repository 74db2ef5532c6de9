"""Wall clock of ``python -m infomax.run --env ENV`` with its defaults, against true-reward PPO.

Runs, one after the other in fresh processes on the same device:

1. ``python -m infomax.run --env ENV --true-reward``: PPO on the true reward, the ceiling;
2. ``python -m infomax.run --env ENV``: the preference loop with its defaults (information-gain
   queries, BNN reward model, oracle teacher).

Both use the preset's defaults for the device (on a GPU its accelerator sizes, see
``infomax.presets``). The target is 90% of the way from the first logged return to the
true-reward run's return, ``R_0 + 0.9 (R_ppo - R_0)``: Reacher's returns are negative, so
"90% of the return" is read as 90% of the improvement. ``R_0`` is the true-reward run's first
logged training-episode return (the first cycle in which episodes end; on reacher's 1000-step
episodes with action repeat 4 that is cycle 5, so not quite the untrained policy). ``R_ppo`` is
taken two ways, both reported: the mean of the last three logged training returns ("final"), and
the best logged one ("best"; PPO's return is not monotone). For each target the table gives the
preference run's first logged cycle whose training return reaches it: its wall clock on
``infomax.run``'s clock (from the first cycle's dispatch, compilation included), env steps and
labels used; plus each process's total wall time and final deterministic evaluation return.

Usage:
  python benchmarks/end_to_end.py --env reacher --json results.json
  # or split over two sessions of a time-limited machine, then assembled anywhere:
  python benchmarks/end_to_end.py --env reacher --only true_reward --out DIR
  python benchmarks/end_to_end.py --env reacher --only infogain --out DIR
  python benchmarks/end_to_end.py --env reacher --reuse --out DIR --json results.json
(the device and jax version are then read from the runs' summary.json).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time


def _rows(path):
  with open(os.path.join(path, "metrics.jsonl")) as f:
    return [r for r in map(json.loads, f) if r["seed"] == 0]


def _run(env, out, extra, reuse=False):
  cmd = [sys.executable, "-m", "infomax.run", "--env", env, "--out", out, "--no-progress", *extra]
  wall = None
  wall_file = os.path.join(out, "process_wall.json")
  if reuse and os.path.exists(os.path.join(out, "summary.json")):
    print(f"reusing {out}", flush=True)
    if os.path.exists(wall_file):
      with open(wall_file) as f:
        wall = json.load(f)["process_wall_s"]
  else:
    print("$", " ".join(cmd[1:]), flush=True)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd)
    wall = round(time.perf_counter() - t0, 1)
    if proc.returncode:
      raise SystemExit(f"{' '.join(cmd)} exited with {proc.returncode}")
    with open(wall_file, "w") as f:
      json.dump({"process_wall_s": wall}, f)
  with open(os.path.join(out, "summary.json")) as f:
    summary = json.load(f)
  return {"process_wall_s": wall, "summary": summary, "rows": _rows(out)}


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
  p.add_argument("--env", default="reacher",
                 choices=("point_nav", "reacher", "hopper", "pendulum"))
  p.add_argument("--out", default="runs/end_to_end", help="folder for the two runs' outputs")
  p.add_argument("--json", default=None, help="write the results here")
  p.add_argument("--run-args", default="",
                 help="extra arguments for both runs, e.g. '--cycles 8' for a smoke test")
  p.add_argument("--reuse", action="store_true",
                 help="where --out already holds a finished run, read it instead of running again "
                      "(its process wall time is then unknown)")
  p.add_argument("--only", choices=("true_reward", "infogain"), default=None,
                 help="run only this one of the two (its folder under --out), then stop; "
                      "assemble later with --reuse")
  args = p.parse_args(argv)
  extra = args.run_args.split()

  import jax

  if args.only:
    flags = ["--true-reward", *extra] if args.only == "true_reward" else extra
    done = _run(args.env, os.path.join(args.out, args.only), flags, args.reuse)
    print(f"{args.only}: process wall {done['process_wall_s']} s, run wall "
          f"{done['summary']['wall_s']} s; assemble with --reuse --out {args.out}")
    return 0
  ppo = _run(args.env, os.path.join(args.out, "true_reward"), ["--true-reward", *extra], args.reuse)
  pref = _run(args.env, os.path.join(args.out, "infogain"), extra, args.reuse)
  devices = {r["summary"].get("device") for r in (ppo, pref)} - {None}
  if len(devices) > 1:
    raise SystemExit(f"the two runs ran on different devices ({sorted(devices)}); their wall "
                     "times do not compare")
  device_kind = next(iter(devices)) if devices else jax.devices()[0].device_kind
  logged = [r for r in ppo["rows"] if r.get("episode_return") is not None]
  r0 = logged[0]["episode_return"]
  r_ppo = sum(r["episode_return"] for r in logged[-3:]) / len(logged[-3:])
  r_best = max(r["episode_return"] for r in logged)
  pref_logged = [r for r in pref["rows"] if r.get("episode_return") is not None]

  def first_reaching(target):
    hit = next((r for r in pref_logged if r["episode_return"] >= target), None)
    return None if hit is None else {
        "cycle": hit["cycle"], "wall_s": hit["wall_s"], "env_steps": hit["env_steps"],
        "labels": hit.get("queries"), "return": hit["episode_return"]}

  targets = {"final": r0 + 0.9 * (r_ppo - r0), "best": r0 + 0.9 * (r_best - r0)}
  reached = {k: first_reaching(t) for k, t in targets.items()}
  result = {
      "env": args.env, "date": datetime.date.today().isoformat(),
      "device": str(jax.devices()[0]) if not devices else "from the runs' summary.json",
      "device_kind": device_kind,
      "jax": pref["summary"].get("jax", jax.__version__),
      "python": pref["summary"].get("python", platform.python_version()),
      "first_logged_return": r0, "true_reward_final_return": r_ppo,
      "true_reward_best_return": r_best, "target_return": targets,
      "true_reward": {"process_wall_s": ppo["process_wall_s"],
                      "run_wall_s": ppo["summary"]["wall_s"],
                      "env_steps": ppo["summary"]["env_steps"],
                      "eval_return": ppo["summary"]["eval_return_mean"]},
      "preference": {"process_wall_s": pref["process_wall_s"],
                     "run_wall_s": pref["summary"]["wall_s"],
                     "env_steps": pref["summary"]["env_steps"],
                     "labels": pref["summary"].get("queries"),
                     "final_return": pref_logged[-1]["episode_return"] if pref_logged else None,
                     "eval_return": pref["summary"]["eval_return_mean"]},
      "reached": reached,
      "preference_curve": [{k: r.get(k) for k in ("cycle", "wall_s", "env_steps", "queries",
                                                   "episode_return")} for r in pref_logged],
  }
  print(f"\n{args.env} on {result['device_kind']} (jax {result['jax']}): first logged return "
        f"{r0:.1f}, true-reward PPO final {r_ppo:.1f} (best {r_best:.1f}); targets (90% of the "
        f"improvement) {targets['final']:.1f} (final), {targets['best']:.1f} (best)")
  print("| run | process wall s | run wall s | env steps | labels | final train return | "
        "eval return |")
  print("|---|---|---|---|---|---|---|")
  for name, rec, final in (("true-reward PPO", result["true_reward"], r_ppo),
                           ("infogain (defaults)", result["preference"],
                            result["preference"]["final_return"])):
    print(f"| {name} | {rec['process_wall_s']} | {rec['run_wall_s']} | {rec['env_steps']:,} | "
          f"{rec.get('labels', '-')} | {final if final is None else round(final, 1)} | "
          f"{rec['eval_return']:.1f} |")
  for name, hit in reached.items():
    if hit is None:
      print(f"target ({name}) {targets[name]:.1f} not reached")
    else:
      print(f"target ({name}) {targets[name]:.1f} reached at cycle {hit['cycle']}: "
            f"{hit['wall_s']:.1f} s, {hit['env_steps']:,} env steps, {hit['labels']} labels, "
            f"return {hit['return']:.1f}")
  if args.json:
    with open(args.json, "w") as f:
      json.dump(result, f, indent=1)
  return 0


if __name__ == "__main__":
  sys.exit(main())
