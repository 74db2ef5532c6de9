"""How many seeds Figure 2's comparisons need: a power analysis of the finished runs.

For every information rule in the given ``fig2.json`` files and its random baseline (the pairs
of Figure 2's goal checks, ``common.goal_pairs``), at every label budget: the mean difference
of the true return d = R_rule - R_random over seeds, its standard deviation s (of the per-seed
differences where both ran the same seeds, else the unpaired sqrt(s_a^2 + s_b^2)), and the
seed-to-seed correlation of the two returns. From those, the seeds per scheme that a two-sided
5% t test needs for 80% power

    n(delta) = min { n : P( |T| > t_{0.975, n-1} ) >= 0.8 },  T ~ noncentral t(n - 1, delta sqrt(n) / s)

(paired; unpaired runs count the same n per scheme, a slight undercount), at two effect sizes:
delta = ``--effect`` (default 10%) of random's gain at that budget (its mean return minus the
untrained policies' mean, checkpoint 0), and delta = |d|, the difference the runs measured.

    python experiments/seeds_needed.py experiments/results/fig2_gpu \
        experiments/results/fig2_hopper_pow_cpu --out experiments/results/seeds_needed

Prints a markdown table (one row per pair, at the last budget and the median over budgets) and
writes ``DIR/seeds_needed.md`` and ``DIR/seeds_needed.json`` with ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402

MAX_SEEDS = 100_000


def seeds_for_power(delta: float, sd: float, power: float = 0.8, level: float = 0.95,
                    max_seeds: int = MAX_SEEDS) -> int | None:
  """Smallest n >= 2 at which a two-sided one-sample t test (of n differences with standard
  deviation ``sd``) rejects a zero mean with probability >= ``power`` when the true mean is
  ``delta``; None if ``delta`` is 0 or n would pass ``max_seeds``. ``sd`` = 0 with a non-zero
  ``delta`` needs 2 (the smallest sample with a standard deviation)."""
  from scipy import stats

  delta, sd = abs(float(delta)), float(sd)
  if delta == 0.0:
    return None
  if sd == 0.0:
    return 2

  def power_at(n: int) -> float:
    t = stats.t.ppf(0.5 + level / 2, n - 1)
    nc = delta * np.sqrt(n) / sd
    return float(stats.nct.sf(t, n - 1, nc) + stats.nct.cdf(-t, n - 1, nc))

  lo, hi = 2, 2
  while power_at(hi) < power:               # doubling, then bisection: power rises with n
    lo, hi = hi, hi * 2
    if hi > max_seeds:
      return None
  while lo < hi:
    mid = (lo + hi) // 2
    if power_at(mid) >= power:
      hi = mid
    else:
      lo = mid + 1
  return lo


def pair_rows(rule: dict, base: dict, effect: float, paired: bool) -> list[dict]:
  """Per budget (checkpoints 1..): labels, d, s, correlation and the two seed counts."""
  a, b = np.asarray(rule["returns"], np.float64), np.asarray(base["returns"], np.float64)
  init = float(np.concatenate([a[:, 0], b[:, 0]]).mean())
  rows = []
  for i in range(1, a.shape[1]):
    if paired:
      sd = float((a[:, i] - b[:, i]).std(ddof=1))
    else:
      sd = float(np.sqrt(a[:, i].var(ddof=1) + b[:, i].var(ddof=1)))
    d = float(a[:, i].mean() - b[:, i].mean())
    gain = float(b[:, i].mean()) - init
    spread = a[:, i].std() > 0 and b[:, i].std() > 0       # a correlation needs both
    corr = float(np.corrcoef(a[:, i], b[:, i])[0, 1]) if paired and spread else None
    rows.append({"labels": int(rule["labels"][i]), "diff": d, "sd": sd, "corr": corr,
                 "random_gain": gain,
                 "seeds_effect": seeds_for_power(effect * gain, sd) if gain > 0 else None,
                 "seeds_observed": seeds_for_power(d, sd)})
  return rows


def collect(folders: list[str], effect: float,
            pairs: list[tuple[str, str]] | None = None) -> list[dict]:
  """Every pair of every env of every folder: ``pairs`` (run, baseline) where both are there,
  else Figure 2's goal pairs (``common.goal_pairs``)."""
  out = []
  for folder in folders:
    res = common.load_json(os.path.join(folder, "fig2.json"))
    for env, env_res in res["envs"].items():
      runs = env_res.get("schemes", {})   # runs cut short count: both at the same checkpoints
      chosen = ([(a, b) for a, b in pairs if a in runs and b in runs] if pairs
                else common.goal_pairs(runs))
      for name, baseline in chosen:
        rule, base = runs[name], runs[baseline]
        ra, rb = np.asarray(rule["returns"]), np.asarray(base["returns"])
        if ra.shape[1] != rb.shape[1] or ra.shape[1] < 2 or min(ra.shape[0], rb.shape[0]) < 2:
          continue
        paired = common.same_seeds(ra, rb, rule.get("seed", 0), base.get("seed", 0))
        out.append({"folder": folder, "env": env, "rule": name, "baseline": baseline,
                    "seeds": int(ra.shape[0]), "paired": paired,
                    "budgets": pair_rows(rule, base, effect, paired)})
  return out


def _n(v: int | None) -> str:
  return "-" if v is None else f"{v:,}"


def table_markdown(pairs: list[dict], effect: float) -> str:
  lines = [f"Seeds per scheme for 80% power (two-sided 5% t test): at {effect:.0%} of random's "
           "gain over the untrained policy, and at the measured mean difference ('-': a zero "
           "difference or no gain). s: standard deviation of the per-seed difference (paired) "
           "or sqrt(s_a^2 + s_b^2) (unpaired); corr: seed-to-seed correlation of the two "
           "returns. Last budget, then the median over budgets.", "",
           "| env | rule - baseline | seeds | labels | d | s | corr | seeds for "
           f"{effect:.0%} | seeds for d | median s | median seeds for {effect:.0%} |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
  for p in pairs:
    last = p["budgets"][-1]
    med_sd = float(np.median([r["sd"] for r in p["budgets"]]))
    eff = [r["seeds_effect"] for r in p["budgets"] if r["seeds_effect"] is not None]
    corr = "unpaired" if last["corr"] is None else f"{last['corr']:+.2f}"
    lines.append(
        f"| {p['env']} | {p['rule']} - {p['baseline']} | {p['seeds']} | {last['labels']} | "
        f"{last['diff']:+.1f} | {last['sd']:.1f} | {corr} | {_n(last['seeds_effect'])} | "
        f"{_n(last['seeds_observed'])} | {med_sd:.1f} | "
        f"{_n(int(np.median(eff)) if eff else None)} |")
  return "\n".join(lines) + "\n"


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("folders", nargs="+", metavar="DIR", help="folders with a fig2.json each")
  p.add_argument("--effect", type=float, default=0.1,
                 help="effect size as a fraction of random's gain (default: %(default)s)")
  p.add_argument("--pairs", nargs="+", default=None, metavar="RUN:BASELINE",
                 help="these pairs instead of the goal checks', e.g. random@keys2:random (a "
                      "null control: random against itself with other draws)")
  p.add_argument("--out", default=None, help="folder for seeds_needed.md / .json")
  args = p.parse_args(argv)
  pairs = None
  if args.pairs:
    pairs = [tuple(x.split(":")) for x in args.pairs]
    bad = [x for x, t in zip(args.pairs, pairs) if len(t) != 2 or not all(t)]
    if bad:
      raise SystemExit(f"--pairs {bad[0]!r}: expected RUN:BASELINE, e.g. random@keys2:random")
  if not 0.0 < args.effect:
    raise SystemExit(f"--effect {args.effect}: must be > 0 (a fraction of random's gain, e.g. 0.1)")
  for folder in args.folders:
    if common.stored(os.path.join(folder, "fig2.json")) is None:
      raise SystemExit(f"{folder!r}: no fig2.json (a fig2_labels_vs_return.py --out folder)")
  found = collect(args.folders, args.effect, pairs)
  if not found:
    raise SystemExit(("none of --pairs " + " ".join(args.pairs) if pairs else
                      "no rule with a random baseline") + " in " + " ".join(args.folders))
  text = table_markdown(found, args.effect)
  if args.out:
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "seeds_needed.md"), "w") as f:
      f.write(text)
    with open(os.path.join(args.out, "seeds_needed.json"), "w") as f:
      json.dump({"effect": args.effect, "command": common.command_line(argv), "pairs": found},
                f, indent=1)
  print(text, flush=True)
  return 0


if __name__ == "__main__":
  sys.exit(main())
