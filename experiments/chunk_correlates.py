"""What goes with a rule's shortfall at one budget: the per-chunk diagnostics of the chunk that
ends there, each arm's mean and the pairs' difference, and how the per-seed difference of each
diagnostic goes with the per-seed difference of the return at that budget.

A Figure 2 run (``fig2_labels_vs_return.py``) records, for every chunk of cycles and every
seed, diagnostics of the loop: ``heldout_accuracy`` (the asked pairs, scored before their
labels), ``return_correlation`` (r_hat against the true return over the round's candidates),
``reward_scale``, ``policy_reward_std``, ``value_loss``, ``tie_share``, ``asked_return_gap``,
``train_episode_return`` and so on (whichever the run recorded). Chunk i ends at budget i + 1
of ``labels`` (column 0 of ``returns`` is before any label). For the chunk that ends at
``--budget L`` this gives, per diagnostic, pooled over the folders' rule-and-twin pairs:

- the arms' mean true return at L and at 0 labels (how much the baseline gained by L, to set
  a shortfall against);
- the rule's and the baseline's means, and the mean per-seed difference (rule - baseline) with
  its paired 95% t interval;
- Spearman's rank correlation over the pairs between that difference and the difference of the
  true return at L, with its two-sided p.

A diagnostic whose difference goes with the return's difference is a candidate mechanism of a
shortfall there (a correlation, not a cause: both arms of a pair share a seed, nothing else is
held fixed).

    python experiments/chunk_correlates.py --env point_nav --pair bald@ens4mix2:random@ens4mix2 \\
      --budget 74 experiments/results/fig2_point_nav_baldens_rr4mix2_gpu_528_512

prints the table and, with ``--out DIR``, writes ``DIR/correlates.md`` and
``DIR/correlates.json``. Every folder must have reached L.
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


class Correlate(NamedTuple):
  """One diagnostic in the chunk that ends at the budget.

  name: the diagnostic's key; n: pairs with a finite value in both arms; rule, base: the arms'
  means; diff, lo, hi: the mean per-seed difference and its paired 95% t interval; rho, p:
  Spearman's correlation of the per-seed difference with the return difference at the budget
  and its two-sided p (nan where either is constant).
  """
  name: str
  n: int
  rule: float
  base: float
  diff: float
  lo: float
  hi: float
  rho: float
  p: float


def chunk_series(run: dict, n_chunks: int) -> dict[str, np.ndarray]:
  """The per-chunk diagnostics [C, S] of one recorded run: every entry of shape [n_chunks, S]
  (``returns`` and the labels' axes excluded)."""
  out = {}
  for k, v in run.items():
    if k in ("returns", "cycles", "labels", "env_steps") or not isinstance(v, list):
      continue
    try:
      x = np.asarray(v, np.float64)
    except (TypeError, ValueError):
      continue
    if x.ndim == 2 and x.shape[0] == n_chunks:
      out[k] = x
  return out


def correlates(parts: list[tuple[dict, dict]], ret_diff: np.ndarray) -> list[Correlate]:
  """Pools ``parts`` (per folder: the rule's and the baseline's diagnostics [S_i] in the chunk
  that ends at the budget): one ``Correlate`` per diagnostic that every part records in both
  arms; ``ret_diff`` [S] the return differences at the budget, in the parts' seed order."""
  from scipy import stats

  names = sorted(set.intersection(*(set(a) & set(b) for a, b in parts)))
  rows = []
  for name in names:
    a = np.concatenate([ra[name] for ra, _ in parts])
    b = np.concatenate([rb[name] for _, rb in parts])
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 2:
      continue
    d = a[ok] - b[ok]
    mean, lo, hi = (float(v[0]) for v in common.t_interval(d[:, None]))
    r = ret_diff[ok]
    if np.ptp(d) == 0 or np.ptp(r) == 0:
      rho = p = float("nan")
    else:
      res = stats.spearmanr(d, r)
      rho, p = float(res.statistic), float(res.pvalue)
    rows.append(Correlate(name, int(ok.sum()), float(a[ok].mean()), float(b[ok].mean()),
                          mean, lo, hi, rho, p))
  return rows


def _g(x: float) -> str:
  return f"{x:+.4g}" if np.isfinite(x) else "-"


def table_markdown(env: str, rule: str, base: str, budget: int, ret: tuple, arms: tuple,
                   rows) -> str:
  """The table: the return's difference at the budget, the arms' mean returns there and at 0
  labels (``arms``: rule, baseline, start), then one line per diagnostic."""
  n, mean, lo, hi = ret
  head = (f"{env}, the chunk ending at {budget} labels: {rule} - {base}, true return at {budget}:"
          f" {mean:+.3f} ({lo:+.3f}..{hi:+.3f}, {n} pairs); mean true return there {rule} "
          f"{arms[0]:.3f}, {base} {arms[1]:.3f}, both at 0 labels {arms[2]:.3f}\n\n"
          f"| diagnostic | pairs | {rule} | {base} | difference (paired t) | Spearman rho with "
          f"the return's difference | p |\n|---|---|---|---|---|---|---|\n")
  return head + "".join(
      f"| {c.name} | {c.n} | {c.rule:.4g} | {c.base:.4g} | {_g(c.diff)} ({_g(c.lo)}..{_g(c.hi)})"
      f" | {_g(c.rho)} | {c.p:.3g} |\n" for c in rows)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("folders", nargs="+", metavar="DIR", help="folders with a fig2.json each")
  parser.add_argument("--env", required=True, help="env of the runs, e.g. point_nav")
  parser.add_argument("--pair", required=True, metavar="RULE:BASELINE",
                      help="the rule and its baseline, e.g. bald@ens:random@ens")
  parser.add_argument("--budget", required=True, type=int, metavar="L",
                      help="a budget (labels) of the runs' checkpoints, after the first label")
  parser.add_argument("--out", help="write correlates.md and correlates.json here")
  args = parser.parse_args(argv)
  try:
    rule, base = pool_pairs.parse_pair(args.pair)
  except ValueError as e:
    parser.error(str(e))
  parts, diffs, at = [], [], []
  for f in args.folders:
    try:
      labels, ra, rb = pool_pairs.folder_runs(f, args.env, rule, base)
    except ValueError as e:
      parser.error(str(e))
    if args.budget not in labels[1:]:
      parser.error(f"--budget {args.budget}: {f} has no checkpoint there; its budgets are "
                   f"{labels[1:]}")
    j = labels.index(args.budget)
    if ra.shape[1] <= j:
      parser.error(f"{f}: its runs stopped before {args.budget} labels")
    schemes = common.load_json(os.path.join(f, "fig2.json"))["envs"][args.env]["schemes"]
    n_chunks = len(labels) - 1
    sa, sb = (chunk_series(schemes[x], n_chunks) for x in (rule, base))
    parts.append(({k: v[j - 1] for k, v in sa.items()}, {k: v[j - 1] for k, v in sb.items()}))
    diffs.append(ra[:, j] - rb[:, j])
    at.append(np.stack([ra[:, j], rb[:, j], rb[:, 0]], 1))
  ret_diff = np.concatenate(diffs)
  mean, lo, hi = (float(v[0]) for v in common.t_interval(ret_diff[:, None]))
  rows = correlates(parts, ret_diff)
  if not rows:
    parser.error(f"{args.folders}: no per-chunk diagnostic recorded in both arms of every folder")
  arms = tuple(float(x) for x in np.concatenate(at).mean(0))
  table = table_markdown(args.env, rule, base, args.budget, (ret_diff.size, mean, lo, hi), arms,
                         rows)
  print(table, end="")
  if args.out:
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "correlates.md"), "w") as f:
      f.write(f"    python experiments/chunk_correlates.py --env {args.env} --pair {args.pair} "
              f"--budget {args.budget} " + " ".join(args.folders) + "\n\n" + table)
    with open(os.path.join(args.out, "correlates.json"), "w") as f:
      json.dump({"env": args.env, "rule": rule, "baseline": base, "budget": args.budget,
                 "folders": args.folders, "pairs": int(ret_diff.size),
                 "return": {"mean": mean, "lo": lo, "hi": hi, "rule": arms[0],
                            "baseline": arms[1], "start": arms[2]},
                 "diagnostics": [c._asdict() for c in rows]}, f, indent=1)
  return 0


if __name__ == "__main__":
  sys.exit(main())
