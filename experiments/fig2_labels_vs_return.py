"""The seed's Figure 2: true return against labels used, per query scheme, with the true-reward
PPO curve as the ceiling, and the table of labels needed to reach 50% / 90% of it.

    python experiments/fig2_labels_vs_return.py [--envs point_nav pendulum ...]
        [--schemes infogain bald random ensemble] [--seeds 5] [--scale 1.0] [--out DIR]

For every env: the true-reward PPO run (same env steps, same cycles, vmapped seeds), then every
scheme's preference loop (``Cycle.run_seeds``, S seeds in one program). Between jitted chunks of
cycles the policy's mode is evaluated on the true reward (``infomax.rl.evaluate``, fresh
environments, one episode); the label count at each checkpoint is the loop's ``queries``. The
per-seed curves go to ``DIR/fig2.json`` after every run, so a killed run keeps what finished and
a rerun with the same arguments skips it. ``DIR/fig2.png`` (mean with 95% Student-t intervals
over seeds) and ``DIR/table.md`` are redrawn after every env; ``--replot`` redraws them from the
JSON alone (e.g. from a run on a machine without matplotlib).

Normalised return: (R - R_init) / (R_ppo - R_init), with R_init the mean return of the initial,
untrained policies (cycle 0 of every run, all seeds) and R_ppo the true-reward PPO final return
(mean over seeds). "Labels to 50% / 90%" is the first checkpoint at which the scheme's mean
normalised return reaches that fraction.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402


def parse_query(items: list[str]) -> dict:
  out = {}
  for item in items:
    k, _, v = item.partition("=")
    if not v:
      raise SystemExit(f"--query {item!r}: expected KEY=VALUE (a QueryConfig field)")
    for cast in (int, float):
      try:
        v = cast(v)
        break
      except ValueError:
        pass
    else:
      v = {"true": True, "false": False, "none": None}.get(v.lower(), v)
    out[k] = v
  return out


def build_parser() -> argparse.ArgumentParser:
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  a = p.add_argument
  a("--envs", nargs="+", default=list(common.ENVS), choices=common.ENVS)
  a("--schemes", nargs="+", default=list(common.SCHEMES), choices=common.SCHEMES)
  a("--seeds", type=int, default=5, help="seeds per scheme, vmapped (default: %(default)s)")
  a("--seed", type=int, default=0, help="first seed (default: %(default)s)")
  a("--scale", type=float, default=1.0,
    help="multiplier on the presets' cycles and label budgets, e.g. 0.25 on a CPU "
         "(default: %(default)s)")
  a("--num-envs", type=int, default=None, help="parallel environments (default: the preset's)")
  a("--candidates", type=int, default=None, help="segments per round (default: the preset's)")
  a("--query", nargs="*", default=[], metavar="KEY=VALUE",
    help="QueryConfig overrides for every scheme, e.g. chunk_size=1 (fastest on a CPU)")
  a("--loop", nargs="*", default=[], metavar="FIELD=VALUE",
    help="LoopConfig overrides for every run, e.g. explore_fraction=0.5 explore_scale=1.0 "
         "(after --scale; dotted fields as the CLI's --set)")
  a("--reward", nargs="*", default=[], metavar="FIELD=VALUE",
    help="RewardConfig overrides for every loop run, e.g. normalize_inputs=true kl_weight=0.1")
  a("--teacher", nargs="*", default=[], metavar="FIELD=VALUE",
    help="TeacherConfig overrides of the oracle for every loop run, e.g. mistake_prob=0.1 or "
         "beta=1.0 (B-Pref's noisy teachers; default: the seed's oracle)")
  a("--eval-envs", type=int, default=16, help="episodes per evaluation (default: %(default)s)")
  a("--eval-points", type=int, default=12,
    help="evaluations per run, about (default: %(default)s)")
  a("--backend", default="mjx", help="Brax backend of the MuJoCo envs (default: %(default)s)")
  a("--no-ppo", action="store_true", help="skip the true-reward ceiling")
  a("--ppo-only", action="store_true", help="only the true-reward ceiling")
  a("--jobs", type=int, default=1,
    help="runs at once, each (env, scheme) and each env's PPO in its own process (a GPU host: "
         "compilation is per program and single-threaded, so N compile at once; default: "
         "%(default)s, one process, in order)")
  a("--with-random", action="store_true",
    help="run random querying inside the scheme's program: its seeds again, asking random "
         "pairs every round (infomax.as_random_scheme), stored as random (random@TAG; for the "
         "ensemble, random queries on its MLP ensemble, random@ens), paired by seed. One "
         "program instead of two: on a GPU, where these small runs are latency-bound, about "
         "the time of one run. Needs one scheme other than random in --schemes")
  a("--tag", default=None,
    help="store the runs as SCHEME@TAG (a variant, e.g. with --query overrides, drawn dashed)")
  a("--out", default="experiments/results/fig2", help="output folder (default: %(default)s)")
  a("--replot", action="store_true", help="only redraw the PNG and table from DIR/fig2.json")
  a("--draw", nargs="+", default=None, metavar="NAME",
    help="with --replot: also draw only these runs (e.g. random random@ens epig@ens+pow) into "
         "DIR/fig2_NAME.png, NAME from --png")
  a("--png", default="subset", help="with --draw: the PNG's name suffix (default: %(default)s)")
  a("--merge", nargs="+", default=[], metavar="DIR",
    help="with --replot: first merge these folders' fig2.json into DIR's (runs split over "
         "processes or GPU calls; a later folder's run of the same env and scheme wins)")
  a("--merge-seeds", action="store_true",
    help="with --merge: where DIR already holds the env and scheme, append the folder's seeds "
         "to it (the same settings run from another --seed) instead of replacing it")
  a("--merge-rename", nargs="+", default=[], metavar="[ENV:]OLD=NEW",
    help="with --merge: rename these folders' runs before merging, in every env or in ENV only "
         "(e.g. random=random@bald: a BALD program's random twin kept beside infogain's)")
  a("--merge-drop", nargs="+", default=[], metavar="[ENV:]NAME",
    help="with --merge: leave these runs of the folders out (e.g. hopper:infogain, a rule the "
         "preset no longer draws)")
  a("--ceiling", nargs="+", default=[], metavar="DIR",
    help="with --replot: take each env's true-reward PPO ceiling from the first of these "
         "folders' fig2.json that has one, where DIR has none (the same env sizes: cycles and "
         "env steps per cycle; e.g. loops run with --no-ppo)")
  return p


def add_ceilings(results: dict, folders: list[str]) -> list[str]:
  """Copy into ``results`` each env's ``ppo`` run from the first of ``folders`` that has one,
  where ``results`` has none; the copy records its folder under ``from``. Returns the envs
  given a ceiling.

  Raises:
    SystemExit: where a folder lacks fig2.json, or its PPO run's sizes (cycles, env steps per
      cycle) differ from the env's loop runs.
  """
  added = []
  for folder in folders:
    path = os.path.join(folder, "fig2.json")
    if common.stored(path) is None:
      raise SystemExit(f"--ceiling: {folder}: no fig2.json")
    for env, theirs in _load(path)["envs"].items():
      mine = results["envs"].get(env)
      if mine is None or "ppo" in mine or "ppo" not in theirs:
        continue
      ppo = theirs["ppo"]
      size = (ppo["config"]["cycles"], ppo["config"]["steps_per_cycle"])
      for name, run in mine.get("schemes", {}).items():
        if (run["config"]["cycles"], run["config"]["steps_per_cycle"]) != size:
          raise SystemExit(
              f"--ceiling: {folder}: {env}'s PPO ran {size[0]} cycles of {size[1]} env steps, "
              f"{name} {run['config']['cycles']} of {run['config']['steps_per_cycle']}")
      mine["ppo"] = {**ppo, "from": folder}
      added.append(env)
  return added


# ---------------------------------------------------------------------------------------------
# Table and plot (from the JSON alone)


def _fmt(v):
  return "-" if v is None else f"{v}"


def env_summary(env_res: dict) -> dict:
  """Normalisation, labels to 50/90 %, and the goal checks of one env's results."""
  runs = env_res.get("schemes", {})
  inits = [np.asarray(r["returns"])[:, 0] for r in runs.values()]
  if "ppo" in env_res:
    inits.append(np.asarray(env_res["ppo"]["returns"])[:, 0])
  r_init = float(np.mean(np.concatenate(inits))) if inits else float("nan")
  r_ppo = float(np.asarray(env_res["ppo"]["returns"])[:, -1].mean()) if "ppo" in env_res else None
  out = {"r_init": r_init, "r_ppo": r_ppo, "schemes": {}}
  for name, r in runs.items():
    ret = np.asarray(r["returns"])
    mean, lo, hi = common.t_interval(ret)
    row = {"final_mean": float(mean[-1]), "final_lo": float(lo[-1]), "final_hi": float(hi[-1]),
           "budget": r["labels"][-1]}
    if r_ppo is not None and r_ppo != r_init:
      norm = (mean - r_init) / (r_ppo - r_init)
      row["final_norm"] = float(norm[-1])
      row["labels_50"] = common.labels_to_reach(r["labels"], norm, 0.5)
      row["labels_90"] = common.labels_to_reach(r["labels"], norm, 0.9)
    out["schemes"][name] = row
  out["goal"] = {}
  for name, baseline in common.goal_pairs(runs):
    ig, rnd = np.asarray(runs[name]["returns"]), np.asarray(runs[baseline]["returns"])
    if ig.shape[1] != rnd.shape[1]:
      continue
    d, dlo, dhi = common.welch_diff(ig, rnd)
    labels = runs[name]["labels"]
    budgets = [i for i in range(1, len(labels))]  # checkpoint 0 is before any label
    rnd_final = float(rnd[:, -1].mean())
    need = common.labels_to_reach(labels, ig.mean(0), rnd_final)
    # Same seeds under both schemes: a paired interval as well.
    paired = {}
    if common.same_seeds(ig, rnd, runs[name].get("seed", 0), runs[baseline].get("seed", 0)):
      _, plo, phi = common.paired_diff(ig, rnd)
      paired = {"paired_worse": int(sum(phi[i] < 0 for i in budgets)),
                "paired_better": int(sum(plo[i] > 0 for i in budgets)),
                "paired_lo": plo.tolist(), "paired_hi": phi.tolist()}
    out["goal"][name] = {
        "budgets": len(budgets),
        "ig_mean_ge_random": int(sum(d[i] >= 0 for i in budgets)),
        "ig_significantly_worse": int(sum(dhi[i] < 0 for i in budgets)),
        "ig_significantly_better": int(sum(dlo[i] > 0 for i in budgets)),
        "baseline": baseline, "labels_ig_to_random_final": need, "random_budget": labels[-1],
        "half_budget_holds": need is not None and need <= labels[-1] / 2,
        "diff": d.tolist(), "diff_lo": dlo.tolist(), "diff_hi": dhi.tolist(), **paired}
  return out


def table_markdown(results: dict) -> str:
  lines = ["Normalised return = (R - R_init) / (R_ppo - R_init): R_init the initial (untrained) "
           "policy's true return, R_ppo the true-reward PPO final return (same env steps); "
           "labels to 50% / 90%: first checkpoint whose mean over seeds reaches it ('-': not "
           "reached). Returns: the policy's mode, mean over seeds with a 95% t interval.", "",
           "| env | scheme | seeds | labels | final return (95% CI) | normalised | labels to 50% "
           "| labels to 90% |", "|---|---|---|---|---|---|---|---|"]
  goals = []
  for env, env_res in results["envs"].items():
    s = env_summary(env_res)
    if s["r_ppo"] is not None:
      ppo = env_res["ppo"]
      n_ppo = len(ppo["returns"])
      name = "true-reward PPO"
      if not ppo.get("complete", True):
        name += f" (cut short at cycle {ppo['cycles'][-1]} of {ppo['config']['cycles']})"
      lines.append(f"| {env} | {name} | {n_ppo} | - | {s['r_ppo']:.2f} | 1 | - | - |")
    for name, row in s["schemes"].items():
      seeds = len(env_res["schemes"][name]["returns"])
      name = name if env_res["schemes"][name].get("complete", True) else f"{name} (cut short)"
      norm = f"{row['final_norm']:.2f}" if "final_norm" in row else "-"
      lines.append(f"| {env} | {name} | {seeds} | {row['budget']} | {row['final_mean']:.2f} "
                   f"({row['final_lo']:.2f}, {row['final_hi']:.2f}) | {norm} | "
                   f"{_fmt(row.get('labels_50'))} | {_fmt(row.get('labels_90'))} |")
    lines.append(f"| {env} | (initial policy) | | 0 | {s['r_init']:.2f} | 0 | | |")
    for name, g in s["goal"].items():
      goals.append(f"| {env} | {name} vs {g.get('baseline', 'random')} | "
                   f"{g['ig_mean_ge_random']}/{g['budgets']} | "
                   f"{g['ig_significantly_worse']} | {g['ig_significantly_better']} | "
                   f"{_fmt(g.get('paired_worse'))} | {_fmt(g.get('paired_better'))} | "
                   f"{_fmt(g['labels_ig_to_random_final'])} of {g['random_budget']} | "
                   f"{'yes' if g['half_budget_holds'] else 'no'} |")
  if goals:
    lines += ["", "Goal checks, information gain against random (with the same reward model) at "
              "each checkpoint after the first label (Welch 95% interval of the difference of "
              "means; paired: the 95% t interval of the per-seed differences, where both ran "
              "the same seeds):", "",
              "| env | variant | budgets with IG mean >= random | IG significantly worse | IG "
              "significantly better | paired worse | paired better | labels IG needs for "
              "random's final return | <= half of random's? |",
              "|---|---|---|---|---|---|---|---|---|"] + goals
  return "\n".join(lines) + "\n"



def plot(results: dict, path: str) -> bool:
  plt = common.plt()
  if plt is None:
    return False
  envs = list(results["envs"])
  fig, axes = plt.subplots(1, len(envs), figsize=(4.6 * len(envs), 3.8), squeeze=False)
  for ax, env in zip(axes[0], envs):
    env_res = results["envs"][env]
    # One colour per scheme; one line style and marker per tag (variant), the plain run solid.
    tags = list(dict.fromkeys(n.partition("@")[2] for n in env_res.get("schemes", {})))
    tags = [""] + [t for t in tags if t]
    for name, r in env_res.get("schemes", {}).items():
      mean, lo, hi = common.t_interval(np.asarray(r["returns"]))
      c = common.COLORS.get(name.split("@")[0])
      k = tags.index(name.partition("@")[2])
      ax.plot(r["labels"], mean, marker="os^vDP*X"[k % 8], ms=3.5, color=c,
              ls=["-", "--", ":", "-.", (0, (5, 1)), (0, (3, 1, 1, 1))][k % 6],
              label=f"{name} ({len(r['returns'])} seeds)")
      ax.fill_between(r["labels"], lo, hi, color=c, alpha=0.2)
    if "ppo" in env_res:
      p = env_res["ppo"]
      mean, lo, hi = common.t_interval(np.asarray(p["returns"]))
      ax.plot(p["labels"], mean, "k--", lw=1.2, label="true-reward PPO (same env steps)")
      ax.fill_between(p["labels"], lo, hi, color="k", alpha=0.08)
    ax.set_title(env)
    ax.set_xlabel("labels used (PPO: at the same env steps)")
    ax.set_ylabel("true return (policy mode)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, loc="lower right")  # per panel: the seed counts differ between envs
  fig.suptitle("True return against labels used: mean over seeds, 95% t intervals", fontsize=10)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)
  return True


def plot_diff(results: dict, path: str) -> bool:
  """Each goal pair's difference of mean returns (rule - baseline) against labels, one panel per
  env, with the paired 95% interval where both ran the same seeds (else Welch's; the legend says
  which).
  False (nothing drawn) without matplotlib or without any pair."""
  plt = common.plt()
  summaries = {env: env_summary(r) for env, r in results["envs"].items()}
  envs = [env for env, s in summaries.items() if s["goal"]]
  if plt is None or not envs:
    return False
  fig, axes = plt.subplots(1, len(envs), figsize=(4.6 * len(envs), 3.6), squeeze=False)
  for ax, env in zip(axes[0], envs):
    runs = results["envs"][env]["schemes"]
    for k, (name, g) in enumerate(summaries[env]["goal"].items()):
      labels = runs[name]["labels"]
      paired = "paired_lo" in g
      lo, hi = (g["paired_lo"], g["paired_hi"]) if paired else (g["diff_lo"], g["diff_hi"])
      c = f"C{k}"
      ax.plot(labels, g["diff"], marker="o", ms=3.5, color=c,
              label=f"{name} - {g['baseline']} ({len(runs[name]['returns'])} seeds, "
                    f"{'paired' if paired else 'Welch'})")
      ax.fill_between(labels, lo, hi, color=c, alpha=0.2)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_title(env)
    ax.set_xlabel("labels used")
    ax.set_ylabel("difference of mean true return")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
  # One panel (4.6 in) is narrower than the title on one line: break it there.
  sep = "\n" if len(envs) == 1 else " "
  fig.suptitle(f"Rule minus its random baseline:{sep}mean difference over seeds, 95% interval",
               fontsize=10)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)
  return True


def write_outputs(results: dict, out: str) -> None:
  with open(os.path.join(out, "table.md"), "w") as f:
    f.write(table_markdown(results))
  drew = plot(results, os.path.join(out, "fig2.png"))
  drew_diff = drew and plot_diff(results, os.path.join(out, "fig2_diff.png"))
  common.log(f"wrote {out}/table.md" + (" and fig2.png" if drew else " (no matplotlib: no PNG)")
             + (" and fig2_diff.png" if drew_diff else ""))


# ---------------------------------------------------------------------------------------------


_SEED_AXIS0, _SEED_AXIS1 = common.SEED_AXIS0, common.SEED_AXIS1


def _first_seeds(run: dict) -> list[tuple[int, int]]:
  """(first seed, seeds) of each vmapped run that a (possibly merged) run holds."""
  return [tuple(p) for p in run.get("seed_runs", [(run.get("seed", 0), len(run["returns"]))])]


# RunSpec fields that reach the run only through the resolved configs a record also holds
# (``scale``: cycles and the label budget; ``query``: QueryConfig; ``scheme``: the query's
# scheme and the reward model; ...), so two runs asked for differently are the same: a preset's
# default against the same value passed as ``--query``, or the random twins of two schemes
# (``--with-random``), whose spec names the scheme they ran beside.
_RESOLVED_SPEC = ("scheme", "scale", "num_envs", "candidates", "eval_points", "query", "loop",
                  "reward", "teacher")


def _with_defaults(section: dict, cls) -> dict:
  """A recorded config section with the fields it lacks at ``cls``'s defaults: a field added
  after the run was recorded, whose default keeps the behaviour the run had (as
  ``QueryConfig.random_share=0`` does)."""
  out = dict(section)
  for f in dataclasses.fields(cls):
    if f.name not in out and f.default is not dataclasses.MISSING:
      out[f.name] = json.loads(json.dumps(f.default))
  return out


def _settings(config: dict | None) -> dict | None:
  """What a run computed, from its recorded ``config``: the resolved configs (fields added
  since at their defaults, ``_with_defaults``), the env and the backend; not how they were
  asked for, nor the ``program`` line (which names the tag)."""
  if config is None:
    return None
  from infomax.config import LoopConfig, QueryConfig, RewardConfig, RLConfig
  from infomax.labelers import TeacherConfig
  out = {k: v for k, v in config.items() if k not in ("spec", "program")}
  for name, cls in (("query", QueryConfig), ("reward", RewardConfig), ("loop", LoopConfig),
                    ("rl", RLConfig), ("teacher", TeacherConfig)):
    if isinstance(out.get(name), dict):
      out[name] = _with_defaults(out[name], cls)
  out["spec"] = {k: v for k, v in config.get("spec", {}).items() if k not in _RESOLVED_SPEC}
  return out


def append_seeds(mine: dict, other: dict, name: str) -> dict:
  """``mine`` with ``other``'s seeds appended: the same scheme and settings run again from
  another ``--seed`` (its keys are derived from that seed, so the runs are independent).

  Raises:
    SystemExit: where the settings, the checkpoints or the seeds' ranges differ.
  """
  if _settings(mine.get("config")) != _settings(other.get("config")):
    raise SystemExit(f"--merge-seeds: {name}: the two runs' settings differ; merge them as "
                     "separate runs (--merge) or rerun with the same options")
  if mine["labels"] != other["labels"] or mine["cycles"] != other["cycles"]:
    raise SystemExit(f"--merge-seeds: {name}: the runs' checkpoints differ "
                     f"({mine['cycles']} against {other['cycles']})")
  taken = {s for a, n in _first_seeds(mine) for s in range(a, a + n)}
  theirs = {s for a, n in _first_seeds(other) for s in range(a, a + n)}
  if taken & theirs:
    raise SystemExit(f"--merge-seeds: {name}: seeds {sorted(taken & theirs)} are in both runs; "
                     "a run's --seed must start past the other's seeds")
  out = dict(mine)
  for key in _SEED_AXIS0:
    out[key] = mine[key] + other[key]
  for key in _SEED_AXIS1:
    if key in mine and key in other:
      out[key] = [a + b for a, b in zip(mine[key], other[key])]
    else:  # a field only one run has (recorded since a later commit) is left out
      out.pop(key, None)
  out["seed_runs"] = [list(p) for p in _first_seeds(mine) + _first_seeds(other)]
  out["wall_s"] = round(mine["wall_s"] + other["wall_s"], 1)
  out["complete"] = mine.get("complete", True) and other.get("complete", True)
  return out


def merge_into(results: dict, other: dict, source: str, seeds: bool = False) -> None:
  """Adds ``other``'s runs to ``results``. The same env and scheme: ``other`` wins, or with
  ``seeds`` its seeds are appended (``append_seeds``)."""
  for env, env_res in other["envs"].items():
    mine = results["envs"].setdefault(env, {"schemes": {}})
    for name, run in env_res.get("schemes", {}).items():
      if seeds and name in mine["schemes"]:
        run = append_seeds(mine["schemes"][name], run, f"{env} {name}")
      mine["schemes"][name] = run
    if "ppo" in env_res:
      mine["ppo"] = env_res["ppo"]
  results.setdefault("merged_from", []).append(
      {"folder": source, "commands": other.get("commands"), "versions": other.get("versions")})
  if other.get("versions"):
    results.setdefault("versions", other["versions"])


def _env_name(item: str) -> tuple[str | None, str]:
  env, sep, name = item.rpartition(":")
  return (env if sep else None), name


def rename_runs(other: dict, renames: list[str], drops: list[str], source: str = "") -> dict:
  """``other`` (a loaded fig2.json) with runs dropped (``[ENV:]NAME``) and renamed
  (``[ENV:]OLD=NEW``), in every env or only in ENV; the other keys are kept.

  Raises:
    SystemExit: on an item without ``=``, or naming a run that no env of ``other`` holds (the
      message lists the runs there are).
  """
  envs = {env: {**res, "schemes": dict(res.get("schemes", {}))}
          for env, res in other["envs"].items()}
  held = sorted({f"{env}:{n}" for env, res in envs.items() for n in res["schemes"]})

  def targets(env, name, flag, item):
    hits = [e for e, res in envs.items() if (env is None or e == env) and name in res["schemes"]]
    if not hits:
      raise SystemExit(f"{flag} {item}: {source or 'the folder'} holds no such run; it holds: "
                       f"{', '.join(held) or 'none'}")
    return hits

  for item in drops:
    env, name = _env_name(item)
    for e in targets(env, name, "--merge-drop", item):
      del envs[e]["schemes"][name]
  for item in renames:
    old, sep, new = item.partition("=")
    if not sep or not new:
      raise SystemExit(f"--merge-rename {item}: expected [ENV:]OLD=NEW, e.g. random=random@bald")
    env, name = _env_name(old)
    for e in targets(env, name, "--merge-rename", item):
      runs = envs[e]["schemes"]
      envs[e]["schemes"] = {(new if n == name else n): r for n, r in runs.items()}
  return {**other, "envs": envs}


def _load(path: str) -> dict:
  return common.load_json(path)


def run_jobs(args, results: dict, path: str) -> None:
  """``--jobs N``: every (env, scheme) run, and each env's PPO, in its own process, N at a time.

  On a GPU host the runs are short next to their compilation, which is single-threaded per
  program: N processes compile N programs at once on the host's cores. Each child writes
  ``DIR/parts/ENV_NAME/fig2.json``; the parent merges them into ``DIR/fig2.json`` as each ends.
  """
  import subprocess

  passthrough = ["--seeds", str(args.seeds), "--seed", str(args.seed), "--scale", str(args.scale),
                 "--eval-envs", str(args.eval_envs), "--eval-points", str(args.eval_points),
                 "--backend", args.backend]
  for flag, value in (("--num-envs", args.num_envs), ("--candidates", args.candidates),
                      ("--tag", args.tag)):
    if value is not None:
      passthrough += [flag, str(value)]
  for flag, items in (("--query", args.query), ("--loop", args.loop), ("--reward", args.reward),
                      ("--teacher", args.teacher)):
    if items:
      passthrough += [flag, *items]
  jobs = []
  # The slow physics first, so that the long runs start early.
  for env in sorted(args.envs, key=lambda e: e == "point_nav"):
    if not args.no_ppo:
      jobs.append((env, "ppo", ["--ppo-only"]))
    twin = ["--with-random"] if args.with_random else []
    jobs += [(env, scheme, ["--schemes", scheme, "--no-ppo", *twin]) for scheme in args.schemes]
  child_env = dict(os.environ, XLA_PYTHON_CLIENT_PREALLOCATE="false")
  pending, running = list(jobs), []

  def finish(job):
    proc, env, name, out = job
    part = os.path.join(out, "fig2.json")
    if os.path.exists(part):  # complete, or saved after its last chunk
      merge_into(results, _load(part), out)
      common.save_json(path, results)
    common.log(f"end {env} {name}: exit {proc.returncode}; merged into {path}")

  # A time limit's SIGTERM stops the children (each has saved its curve after every chunk) and
  # merges what they saved, so the folder holds everything that ran.
  previous = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt))
  try:
    while pending or running:
      while pending and len(running) < args.jobs:
        env, name, extra = pending.pop(0)
        out = os.path.join(args.out, "parts", f"{env}_{name}")
        cmd = [sys.executable, os.path.abspath(__file__), "--envs", env, *extra, *passthrough,
               "--out", out]
        common.log(f"start {env} {name}: {' '.join(cmd[2:])}")
        running.append((subprocess.Popen(cmd, env=child_env), env, name, out))
      time.sleep(2)
      for job in [j for j in running if j[0].poll() is not None]:
        running.remove(job)
        finish(job)
  except KeyboardInterrupt:
    common.log(f"stopped: {len(running)} runs cut short, {len(pending)} not started")
    for proc, *_ in running:
      proc.terminate()
    for job in running:
      job[0].wait(timeout=30)
      finish(job)
  finally:
    signal.signal(signal.SIGTERM, previous)


def main(argv=None) -> int:
  args = build_parser().parse_args(argv)
  os.makedirs(args.out, exist_ok=True)
  path = os.path.join(args.out, "fig2.json")
  results = _load(path) if common.stored(path) else {"envs": {}}
  if (args.merge_rename or args.merge_drop) and not (args.replot and args.merge):
    raise SystemExit("--merge-rename and --merge-drop act on --merge's folders: add "
                     "--replot --merge DIR...")
  if args.replot:
    for folder in args.merge:
      if common.stored(os.path.join(folder, "fig2.json")) is None:
        common.log(f"{folder}: no fig2.json (the run saved nothing), skipped")
        continue
      other = rename_runs(_load(os.path.join(folder, "fig2.json")), args.merge_rename,
                          args.merge_drop, folder)
      merge_into(results, other, folder, args.merge_seeds)
    added = add_ceilings(results, args.ceiling)
    for env in added:
      common.log(f"{env}: true-reward PPO ceiling from {results['envs'][env]['ppo']['from']}")
    if args.merge or added:
      common.save_json(path, results)
    write_outputs(results, args.out)
    if args.draw:
      names = {n for env_res in results["envs"].values() for n in env_res.get("schemes", {})}
      missing = [n for n in args.draw if n not in names]
      if missing:
        raise SystemExit(f"--draw: no run named {missing[0]!r}; valid: {', '.join(sorted(names))}")
      subset = {"envs": {env: {**env_res, "schemes": {n: env_res["schemes"][n] for n in args.draw
                                                      if n in env_res.get("schemes", {})}}
                         for env, env_res in results["envs"].items()}}
      png = os.path.join(args.out, f"fig2_{args.png}.png")
      if plot(subset, png):
        common.log(f"wrote {png}")
    print(table_markdown(results))
    return 0
  if args.with_random and not args.ppo_only and (
      len(args.schemes) != 1 or args.schemes[0] == "random"):
    raise SystemExit(f"--with-random: --schemes {' '.join(args.schemes)} is invalid; allowed: "
                     "one scheme other than random (random runs in its program)")
  results["versions"] = common.versions()
  results.setdefault("commands", []).append(common.command_line())
  if args.jobs > 1:
    run_jobs(args, results, path)
    write_outputs(results, args.out)
    print(table_markdown(results), flush=True)
    return 0
  query = parse_query(args.query)
  for env in args.envs:
    env_res = results["envs"].setdefault(env, {"schemes": {}})
    todo = [] if args.no_ppo else [("ppo", "random", True)]
    todo += [] if args.ppo_only else [(s, s, False) for s in args.schemes]
    for name, scheme, true_reward in todo:
      name = f"{name}@{args.tag}" if args.tag and not true_reward else name
      spec = common.RunSpec(env=env, scheme=scheme, scale=args.scale, num_envs=args.num_envs,
                            candidates=args.candidates, eval_points=args.eval_points,
                            query=query, backend=args.backend, loop=tuple(args.loop),
                            reward=tuple(args.reward), teacher=tuple(args.teacher))
      built = common.Built(spec, true_reward=true_reward)
      record = json.loads(json.dumps(built.record(), default=float))
      old = env_res.get("ppo") if true_reward else env_res["schemes"].get(name)
      if old is not None and old.get("config") == record and len(old["returns"]) == args.seeds \
          and old.get("seed") == args.seed and old.get("complete", True):
        common.log(f"{env} {name}: done already in {path}, skipped")
        continue
      common.log(f"{env} {name}: {built.cycles} cycles x {built.steps_per_cycle} env steps, "
                 f"{0 if true_reward else built.loop.label_budget} labels, {args.seeds} seeds, "
                 f"chunks of {built.chunk}")
      twin = args.with_random and not true_reward
      twin_name = common.twin_name(scheme, args.tag)
      twin_record = {**record, "query": dataclasses.asdict(built.query.warmup()),
                     "program": f"{name}'s, with infomax.as_random_scheme"}

      def store(res, name=name, true_reward=true_reward, env_res=env_res, record=record,
                twin=twin, twin_name=twin_name, twin_record=twin_record):
        if twin:
          res, twin_res = common.split_twin(res)
          env_res["schemes"][twin_name] = {**twin_res, "config": twin_record, "seed": args.seed}
        res.update(config=record, seed=args.seed)
        if true_reward:
          env_res["ppo"] = res
        else:
          env_res["schemes"][name] = res
        common.save_json(path, results)

      res = common.run_curve(built, args.seed, args.seeds, args.eval_envs,
                             f"{env} {name}" + (f" + {twin_name}" if twin else ""),
                             partial=store, random_twin=twin)
      store(res)
      common.log(f"{env} {name}: {res['wall_s']}s (first chunk incl. compile "
                 f"{res['first_chunk_s']}s), saved {path}")
    write_outputs(results, args.out)
  print(table_markdown(results), flush=True)
  return 0


if __name__ == "__main__":
  sys.exit(main())
