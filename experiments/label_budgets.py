"""Final true return against the label budget: one point per run, from Figure 2's runs.

Figure 2 plots the return against the labels used *along* a run, where labels and policy
training arrive together (a run at 200 labels has had 4x the cycles of one at 50 labels of the
same run). This plots what B-Pref and PEBBLE report instead: runs of the same length with
different total budgets N (``--loop label_budget=N``), each at its end, so that the x axis is
the labels and nothing else.

    # the runs: one fig2 call per (scheme, budget), e.g.
    python experiments/fig2_labels_vs_return.py --envs point_nav --schemes random infogain \
        --seeds 10 --no-ppo --loop label_budget=50 --tag bnn+n50 --out runs/pn_n50
    # then
    python experiments/label_budgets.py --env point_nav --runs runs/pn_n25 runs/pn_n50:random ... \
        --out experiments/results/budgets_point_nav

Each run of ``--runs``' ``fig2.json`` files is one point: its group is the run's name with the
budget token of its tag left out (``infogain@lap+n25`` is ``infogain@lap``; an untagged run is
``SCHEME@MODEL``, e.g. ``random@bnn``), its x the run's ``label_budget``, its y the mean over seeds of the last checkpoint's return with
a 95% t interval. Where two groups differ only in the scheme (infogain or bald or epig against
random, with the same tag or its longest prefix) and ran the same seeds, the table adds the
paired 95% interval of the difference. Where a rule's baseline (random with its tag; random@ens
for the ensemble's disagreement) also ran at twice a rule's budget, a second table sets the
rule at N against the baseline at 2N: the goal's half-the-labels mark on this axis, with
Welch's interval, the Mann-Whitney p and, on the seeds both ran, the paired interval and
Wilcoxon's p.
Writes ``DIR/budgets.json``, ``DIR/budgets.md`` and ``DIR/budgets.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402


def group_name(name: str, config: dict) -> str:
  """The run's group: ``SCHEME@TAG`` with the tag's budget tokens (``n25``) left out, so that
  ``infogain@lap+n25`` and ``infogain@lap`` (at the preset's budget) are one curve; an
  untagged run (or one tagged with a budget alone) is ``SCHEME@MODEL``, the reward model of
  its config (``random@bnn``)."""
  scheme, _, tag = name.partition("@")
  tokens = [t for t in tag.split("+") if t and not re.fullmatch(r"n\d+", t)]
  return f"{scheme}@{'+'.join(tokens) if tokens else config['reward']['model']}"


def collect(env: str, dirs: list[str]) -> dict:
  """{group: {budget: {"returns": [S], "seed": first seed, "source": "DIR:NAME"}}}, and the
  true-reward PPO's final returns where a folder has them.

  Raises:
    SystemExit: for a folder without fig2.json or without ``env``, or two runs of one group at
      one budget (naming both).
  """
  groups, ppo = {}, None
  for item in dirs:
    d, _, picked = item.partition(":")
    picked = set(picked.split(",")) if picked else None
    path = os.path.join(d, "fig2.json")
    if common.stored(path) is None:
      raise SystemExit(f"--runs {d!r}: no fig2.json there")
    envs = common.load_json(path)["envs"]
    if env not in envs:
      raise SystemExit(f"--runs {d!r}: no {env!r} runs in its fig2.json (it has: "
                       f"{', '.join(envs) or 'none'})")
    if "ppo" in envs[env] and ppo is None:
      ppo = np.asarray(envs[env]["ppo"]["returns"])[:, -1].tolist()
    missing = sorted((picked or set()) - set(envs[env]["schemes"]))
    if missing:
      raise SystemExit(f"--runs {item!r}: no run {', '.join(missing)} there (it has: "
                       f"{', '.join(envs[env]['schemes'])})")
    for name, run in envs[env]["schemes"].items():
      if picked is not None and name not in picked:
        continue
      if not run.get("complete", True):
        common.log(f"{d}:{name} was cut short; left out")
        continue
      group, budget = group_name(name, run["config"]), int(run["config"]["loop"]["label_budget"])
      slot = groups.setdefault(group, {})
      if budget in slot:
        raise SystemExit(f"two runs of {group} at {budget} labels: {slot[budget]['source']} and "
                         f"{d}:{name}; pick one with --runs DIR:NAME,...")
      finals = np.asarray(run["returns"])[:, -1]
      slot[budget] = {"returns": finals.tolist(), "seed": run.get("seed", 0),
                      "seeds": run_seeds(run, len(finals)), "source": f"{d}:{name}"}
  return {"groups": groups, "ppo": ppo}


def run_seeds(run: dict, n: int) -> list[int]:
  """The seeds of a run's ``n`` rows: its ``seed_runs`` ([[first, count], ...], for runs merged
  with ``--merge-seeds``) in order, else ``seed, seed + 1, ...``."""
  if run.get("seed_runs"):
    seeds = [s for first, count in run["seed_runs"] for s in range(first, first + count)]
  else:
    seeds = list(range(run.get("seed", 0), run.get("seed", 0) + n))
  if len(seeds) != n:
    raise SystemExit(f"a run's seed_runs {run['seed_runs']} name {len(seeds)} seeds for its "
                     f"{n} rows of returns")
  return seeds


def _baseline(group: str, groups: dict) -> str | None:
  """Random with the group's tag or its longest prefix (``infogain@lap+rr0`` against
  ``random@lap``), for the information rules, as Figure 2's goal table pairs them; for the
  ensemble's disagreement (``ensemble@ensemble``), random queries on the ensemble
  (``random@ens``)."""
  scheme = group.partition("@")[0]
  if scheme == "ensemble":
    return "random@ens" if "random@ens" in groups else None
  if scheme not in ("infogain", "bald", "epig"):
    return None
  return common.tagged_random(group, groups)


def half_budget_rows(res: dict) -> list[dict]:
  """Each rule at budget N against its baseline at 2N, the goal's "random's final return with
  at most half its labels" on the budget axis: both runs have the same env steps, so only the
  labels differ. Per row: the rule's and the baseline's mean final return, the difference with
  Welch's 95% interval and the Mann-Whitney two-sided p (unpaired: the runs are of two
  programs), and on the seeds both ran (same seed: the same initial states and keys), the
  paired mean, its 95% t interval and Wilcoxon's signed-rank p. ``baseline_at_n``
  is the baseline's own mean at N (None where it did not run there): at or above its mean at
  2N, the baseline's return does not grow with labels and the mark says nothing of the rule."""
  from scipy import stats
  groups, rows = res["groups"], []
  for name in sorted(groups):
    base = _baseline(name, groups)
    if base is None:
      continue
    for b in sorted(groups[name]):
      if 2 * b not in groups[base]:
        continue
      x, y = groups[name][b], groups[base][2 * b]
      a, r = np.asarray(x["returns"]), np.asarray(y["returns"])
      _, wlo, whi = common.welch_diff(a[:, None], r[:, None])
      own = groups[base].get(b)
      row = {"rule": name, "baseline": base, "budget": b, "rule_mean": float(a.mean()),
             "baseline_mean": float(r.mean()),
             "baseline_at_n": None if own is None else float(np.mean(own["returns"])),
             "diff": float(a.mean() - r.mean()),
             "welch": [float(wlo[0]), float(whi[0])], "n": [len(a), len(r)],
             "mannwhitney_p": float(stats.mannwhitneyu(a, r).pvalue)}
      ya, yr = dict(zip(x["seeds"], a)), dict(zip(y["seeds"], r))
      shared = [s for s in y["seeds"] if s in ya]
      if len(shared) >= 2:
        pa, pr = np.array([ya[s] for s in shared]), np.array([yr[s] for s in shared])
        m, lo, hi = common.paired_diff(pa[:, None], pr[:, None])
        d = pa - pr
        row["paired"] = {"n": len(d), "mean": float(m[0]), "t": [float(lo[0]), float(hi[0])],
                         "wilcoxon_p": common.wilcoxon_p(d),
                         "ahead": int((d > 0).sum()), "behind": int((d < 0).sum())}
      rows.append(row)
  return rows


def table_markdown(res: dict) -> str:
  groups = res["groups"]
  budgets = sorted({b for g in groups.values() for b in g})
  names = sorted(groups)
  lines = ["Final return (mean over seeds of the last checkpoint, 95% t interval) against the "
           "label budget N of the run:", "",
           "| N | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
  for b in budgets:
    cells = []
    for n in names:
      if b not in groups[n]:
        cells.append("-")
        continue
      r = np.asarray(groups[n][b]["returns"])
      m, lo, hi = common.t_interval(r[:, None])
      cells.append(f"{m[0]:.1f} ({lo[0]:.1f}, {hi[0]:.1f}), {len(r)} seeds")
    lines.append(f"| {b} | " + " | ".join(cells) + " |")
  if res["ppo"] is not None:
    lines += ["", f"True-reward PPO (same env steps): {np.mean(res['ppo']):.1f}."]
  diffs = []
  for n in names:
    base = _baseline(n, groups)
    if base is None:
      continue
    for b in budgets:
      if b in groups[n] and b in groups[base]:
        a, r = np.asarray(groups[n][b]["returns"]), np.asarray(groups[base][b]["returns"])
        _, wlo, whi = common.welch_diff(a[:, None], r[:, None])
        paired = "-"
        if common.same_seeds(a, r, groups[n][b]["seed"], groups[base][b]["seed"]):
          _, plo, phi = common.paired_diff(a[:, None], r[:, None])
          paired = f"{plo[0]:+.1f}..{phi[0]:+.1f}"
        diffs.append(f"| {n} - {base} | {b} | {a.mean() - r.mean():+.1f} | "
                     f"{wlo[0]:+.1f}..{whi[0]:+.1f} | {paired} |")
  if diffs:
    lines += ["", "| difference | N | mean | Welch 95% | paired 95% (same seeds) |",
              "|---|---|---|---|---|"] + diffs
  half = half_budget_rows(res)
  if half:
    lines += ["", "Half the labels on the budget axis: each rule at N against its baseline at 2N "
              "(the same env steps; Welch and Mann-Whitney unpaired, the runs being of two "
              "programs; paired on the seeds both ran). Where the baseline at N is already at "
              "or above its own return at 2N, its return does not grow with labels there and "
              "the row says nothing of the rule:", "",
              "| rule at N | baseline at 2N | N | rule | baseline | baseline at N | difference | "
              "Welch 95% | Mann-Whitney p | paired on common seeds: n, mean (95% t) | "
              "Wilcoxon p | seeds ahead / behind |", "|---" * 12 + "|"]
    for h in half:
      p = h.get("paired")
      pcells = (f"{p['n']}, {p['mean']:+.1f} ({p['t'][0]:+.1f}..{p['t'][1]:+.1f}) | "
                f"{p['wilcoxon_p']:.3f} | {p['ahead']} / {p['behind']}") if p else "- | - | -"
      lines.append(f"| {h['rule']} ({h['n'][0]} seeds) | {h['baseline']} ({h['n'][1]} seeds) | "
                   f"{h['budget']} | {h['rule_mean']:.1f} | {h['baseline_mean']:.1f} | "
                   f"{'-' if h['baseline_at_n'] is None else format(h['baseline_at_n'], '.1f')} | "
                   f"{h['diff']:+.1f} | {h['welch'][0]:+.1f}..{h['welch'][1]:+.1f} | "
                   f"{h['mannwhitney_p']:.3f} | {pcells} |")
  return "\n".join(lines) + "\n"


def plot(res: dict, path: str, env: str) -> bool:
  try:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
  except ImportError:
    common.log("matplotlib is not installed: no PNG (the table and JSON are written)")
    return False
  fig, ax = plt.subplots(figsize=(6.5, 4))
  models = sorted({n.partition("@")[2] for n in res["groups"]})
  names = sorted(res["groups"])
  budgets = sorted({b for g in res["groups"].values() for b in g})
  for i, name in enumerate(names):
    g = res["groups"][name]
    xs = sorted(g)
    stats = [common.t_interval(np.asarray(g[b]["returns"])[:, None]) for b in xs]
    m = np.array([s[0][0] for s in stats])
    err = np.array([[s[0][0] - s[1][0] for s in stats], [s[2][0] - s[0][0] for s in stats]])
    shift = 2 ** (0.04 * (i - (len(names) - 1) / 2))   # apart, so the intervals do not overlap
    ax.errorbar(np.array(xs) * shift, m, yerr=err, marker="o", capsize=3, label=name,
                color=common.COLORS.get(name.partition("@")[0]),
                linestyle=("-", "--", ":", "-.")[models.index(name.partition("@")[2]) % 4])
  if res["ppo"] is not None:
    ax.axhline(np.mean(res["ppo"]), color="k", linestyle=":", label="true-reward PPO")
  ax.set_xscale("log", base=2)
  ax.set_xticks(budgets, [str(b) for b in budgets])
  ax.minorticks_off()
  ax.set_xlabel("label budget N of the run")
  ax.set_ylabel("final true return")
  ax.set_title(f"{env}: final return against the label budget")
  ax.legend(fontsize=8)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)
  return True


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--env", required=True, choices=("point_nav", "reacher", "pendulum", "hopper"))
  p.add_argument("--runs", nargs="+", required=True, metavar="DIR[:NAME,...]",
                 help="folders with a fig2.json each (fig2_labels_vs_return.py --out); "
                      ":NAME,... takes only those runs of the folder (e.g. DIR:random,infogain)")
  p.add_argument("--ppo", default=None, metavar="DIR",
                 help="take the true-reward PPO ceiling from this folder's fig2.json (default: "
                      "the first of --runs that has one)")
  p.add_argument("--out", required=True, help="folder for budgets.json / .md / .png")
  args = p.parse_args(argv)
  res = collect(args.env, args.runs)
  if args.ppo:
    ppo = collect(args.env, [args.ppo])["ppo"]
    if ppo is None:
      raise SystemExit(f"--ppo {args.ppo!r}: no true-reward PPO run of {args.env} in its fig2.json")
    res["ppo"] = ppo
  if not res["groups"]:
    raise SystemExit(f"no finished {args.env} runs in {' '.join(args.runs)}")
  os.makedirs(args.out, exist_ok=True)
  res["half_budget"] = half_budget_rows(res)
  with open(os.path.join(args.out, "budgets.json"), "w") as f:
    json.dump(res, f, indent=1)
  text = table_markdown(res)
  with open(os.path.join(args.out, "budgets.md"), "w") as f:
    f.write(text)
  plot(res, os.path.join(args.out, "budgets.png"), args.env)
  print(text, flush=True)
  return 0


if __name__ == "__main__":
  sys.exit(main())
