"""Two pools of rule-and-twin pairs side by side, arm by arm: does a change to the rule move its
own returns, or only its paired difference?

``pool_pairs.py`` pools a rule's per-seed differences from its random twin. Its paired interval
narrows when the two arms of a pair are more alike (their correlation over the seeds), which a
change such as random first rounds causes by itself: both arms ask the same random pairs until
the rule takes over. This puts two pools A and B (each: folders with a ``fig2.json`` and a
RULE:BASELINE pair) next to each other, per budget:

- for each pool, the mean of each arm, the standard deviation of the per-seed differences and
  the Pearson correlation of the two arms over the seeds;
- A's rule against B's rule and A's baseline against B's baseline, unpaired (different runs):
  the difference of means, its Welch 95% interval and Welch's two-sided p.

    python experiments/compare_arms.py --env hopper \\
      --a experiments/results/fig2_hopper_baldens_rr2_gpu_64 --pair-a bald@ens2:random@ens2 \\
      --b experiments/results/fig2_gpu_baldens --pair-b bald@ens:random@ens

prints the tables and, with ``--out DIR``, writes ``DIR/compare.md`` and ``DIR/compare.json``.
Every folder of a pool must have run to the same budgets (``pool_pairs.py --cut-short`` has no
counterpart here).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import NamedTuple

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402
import pool_pairs  # noqa: E402


class Arms(NamedTuple):
  """One pool's two arms at each budget after the first label.

  labels: [B]; n: pairs; rule_mean, base_mean: [B] each arm's mean return; diff_sd: [B] the
  standard deviation of the per-seed differences rule - base; corr: [B] Pearson's correlation
  of the two arms over the seeds (nan where either arm is constant).
  """
  labels: list
  n: int
  rule_mean: np.ndarray
  base_mean: np.ndarray
  diff_sd: np.ndarray
  corr: np.ndarray


class Across(NamedTuple):
  """One arm of pool A against the same arm of pool B, unpaired: [B] mean difference A - B, its
  Welch 95% interval (lo, hi) and Welch's two-sided p."""
  mean: np.ndarray
  lo: np.ndarray
  hi: np.ndarray
  p: np.ndarray


def arms(rule: np.ndarray, base: np.ndarray, labels: list) -> Arms:
  """The per-budget summary of per-seed returns [S, B + 1] of a rule and its baseline (row i of
  both: seed i; column 0, before any label, dropped)."""
  r, b = np.asarray(rule, np.float64)[:, 1:], np.asarray(base, np.float64)[:, 1:]
  with np.errstate(invalid="ignore", divide="ignore"):
    rc, bc = r - r.mean(0), b - b.mean(0)
    corr = (rc * bc).sum(0) / np.sqrt((rc ** 2).sum(0) * (bc ** 2).sum(0))
  return Arms(list(labels[1:]), r.shape[0], r.mean(0), b.mean(0), (r - b).std(0, ddof=1), corr)


def across(a: np.ndarray, b: np.ndarray) -> Across:
  """``a`` [S_a, B + 1] against ``b`` [S_b, B + 1], unpaired, at every budget after column 0."""
  from scipy import stats

  a, b = np.asarray(a, np.float64)[:, 1:], np.asarray(b, np.float64)[:, 1:]
  d, lo, hi = common.welch_diff(a, b)
  with np.errstate(invalid="ignore", divide="ignore"):
    p = np.asarray(stats.ttest_ind(a, b, axis=0, equal_var=False).pvalue, np.float64)
  return Across(d, lo, hi, p)


def load(folders: list[str], env: str, rule: str, base: str) -> tuple[list, np.ndarray,
                                                                       np.ndarray]:
  """The labels [B + 1] and the concatenated per-seed returns [S, B + 1] of the rule and of the
  baseline over ``folders``. Raises ValueError naming a folder whose budgets differ."""
  labels, rules, bases = None, [], []
  for f in folders:
    lab, ra, rb = pool_pairs.folder_runs(f, env, rule, base)
    if labels is None:
      labels = lab
    elif lab != labels:
      raise ValueError(f"{f}: budgets {lab} differ from {labels} (the first folder's); only "
                       "runs of the same schedule are compared")
    rules.append(ra)
    bases.append(rb)
  return labels, np.concatenate(rules), np.concatenate(bases)


def _p(x: float) -> str:
  return "-" if np.isnan(x) else f"{x:.3f}"


def markdown(env: str, names: dict[str, tuple[str, str]], pools: dict[str, Arms],
             rule_ab: Across, base_ab: Across) -> str:
  """The two tables: each pool's arms, then A against B arm by arm."""
  labels = next(iter(pools.values())).labels
  head = "|---|" + "---|" * len(labels)
  lines = [f"| {env}: each pool's arms, labels | " + " | ".join(map(str, labels)) + " |", head]
  for key, r in pools.items():
    rule, base = names[key]
    lines += [f"| {key}: {rule} mean ({r.n} pairs) | " + " | ".join(f"{v:.1f}" for v in
                                                                     r.rule_mean) + " |",
              f"| {key}: {base} mean | " + " | ".join(f"{v:.1f}" for v in r.base_mean) + " |",
              f"| {key}: sd of the differences | " + " | ".join(f"{v:.1f}" for v in r.diff_sd)
              + " |",
              f"| {key}: correlation of the arms | " + " | ".join(f"{v:.2f}" for v in r.corr)
              + " |"]
  lines += ["", f"| {env}: A - B, unpaired, labels | " + " | ".join(map(str, labels)) + " |",
            head]
  for what, x in ((f"{names['A'][0]} (A) - {names['B'][0]} (B)", rule_ab),
                  (f"{names['A'][1]} (A) - {names['B'][1]} (B)", base_ab)):
    lines += [f"| {what}: mean | " + " | ".join(f"{v:+.1f}" for v in x.mean) + " |",
              "| Welch 95% | " + " | ".join(f"{lo:+.0f}..{hi:+.0f}" for lo, hi in
                                             zip(x.lo, x.hi)) + " |",
              "| Welch p | " + " | ".join(_p(v) for v in x.p) + " |"]
  return "\n".join(lines) + "\n"


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--env", required=True, help="env of the runs, e.g. hopper")
  parser.add_argument("--a", nargs="+", required=True, metavar="DIR", help="pool A's folders")
  parser.add_argument("--pair-a", required=True, metavar="RULE:BASELINE",
                      help="pool A's rule and baseline, e.g. bald@ens2:random@ens2")
  parser.add_argument("--b", nargs="+", required=True, metavar="DIR", help="pool B's folders")
  parser.add_argument("--pair-b", required=True, metavar="RULE:BASELINE",
                      help="pool B's rule and baseline, e.g. bald@ens:random@ens")
  parser.add_argument("--out", help="write compare.md and compare.json here")
  args = parser.parse_args(argv)
  names, runs = {}, {}
  for key, pair, folders in (("A", args.pair_a, args.a), ("B", args.pair_b, args.b)):
    try:
      rule, base = pool_pairs.parse_pair(pair, f"--pair-{key.lower()}")
    except ValueError as e:
      parser.error(str(e))
    names[key] = (rule, base)
    try:
      runs[key] = load(folders, args.env, rule, base)
    except ValueError as e:
      parser.error(str(e))
  if runs["A"][0] != runs["B"][0]:
    parser.error(f"pool A's budgets {runs['A'][0]} differ from pool B's {runs['B'][0]}: only "
                 "runs of the same schedule are compared")
  pools = {k: arms(r, b, lab) for k, (lab, r, b) in runs.items()}
  rule_ab = across(runs["A"][1], runs["B"][1])
  base_ab = across(runs["A"][2], runs["B"][2])
  table = markdown(args.env, names, pools, rule_ab, base_ab)
  print(table, end="")
  if args.out:
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "compare.md"), "w") as f:
      f.write(f"    python experiments/compare_arms.py --env {args.env} --a {' '.join(args.a)} "
              f"--pair-a {args.pair_a} --b {' '.join(args.b)} --pair-b {args.pair_b}\n\n"
              + table)
    with open(os.path.join(args.out, "compare.json"), "w") as f:
      json.dump({"env": args.env, "a": {"folders": args.a, "pair": args.pair_a},
                 "b": {"folders": args.b, "pair": args.pair_b},
                 "arms": {k: pool_pairs._jsonable(v) for k, v in pools.items()},
                 "rule_a_minus_b": pool_pairs._jsonable(rule_ab),
                 "base_a_minus_b": pool_pairs._jsonable(base_ab)},
                f, indent=1)
  return 0


if __name__ == "__main__":
  sys.exit(main())
