"""Where each pooled comparison stands against issue 8's goal: one row per ``pool.json``.

``pool_pairs.py --out DIR`` writes ``DIR/pool.json``: a rule's per-seed differences from its
baseline, pooled over folders, per budget (mean, paired t interval, Wilcoxon p, seeds ahead)
and, with ``--reach``, the paired bootstrap of the labels the rule needs to reach the
baseline's final mean. This reads several of them and gives, per pool:

- the budgets where the rule's mean is at or above the baseline's (the goal's first half asks
  for every budget), with those where every pair ties (the difference is 0 for every seed: the
  rule asked random pairs up to there, as under ``QueryConfig.random_rounds``, so it is level
  by construction), and with ``--reach`` in the pool the share of its bootstrap draws whose
  mean is at or above at every budget; of the budgets, those where the difference is
  significant at 5%: by the paired t
  interval (clear of 0, above or below) and by Wilcoxon's signed-rank test (p < 0.05, with the
  sign of the mean);
- the difference at the last budget with its paired 95% t interval;
- the weakest budget: of the budgets not tied in every pair, the one with the lowest mean
  difference, with its paired 95% t interval (its lower end bounds how far behind the rule
  can be there; where a goal reads "at or above at every budget", this is the budget that
  decides it);
- with ``--reach`` in the pool, the labels the rule needs for the baseline's final mean, its
  bootstrap interval and the share of draws at or under half the last budget (the goal's
  second half), and the budget where the baseline's own curve first reaches it (where that is
  early, the curve is flat and "half the labels" says little).

    python experiments/standing.py experiments/results/pool_reacher_baldens_80 \\
      experiments/results/pool_hopper_ens_152

prints a markdown table; ``--out FILE`` also writes it there.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import NamedTuple

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import pool_pairs  # noqa: E402

ALPHA = 0.05


class Standing(NamedTuple):
  """One pool against the goal.

  budgets: the budgets (labels) compared; pairs: the most pairs at any budget; at_or_above:
  budgets with mean difference >= 0; tied: of those, budgets where every pair's difference is 0
  (no seed ahead or behind; 0 where the pool does not record them); t_ahead, t_behind: budgets
  whose paired 95% t interval is
  above / below 0; w_ahead, w_behind: budgets with Wilcoxon p < ALPHA and mean > 0 / < 0;
  final, final_lo, final_hi: the last budget's mean difference and t interval; weakest: the
  budget (labels) with the lowest mean difference of those not tied in every pair (None if
  every budget is), weakest_mean, weakest_lo, weakest_hi: its mean difference and t interval;
  reach: the pool's ``reach`` record (None without ``--reach``).
  """
  env: str
  rule: str
  baseline: str
  budgets: list
  pairs: int
  at_or_above: int
  tied: int
  t_ahead: int
  t_behind: int
  w_ahead: int
  w_behind: int
  final: float
  final_lo: float
  final_hi: float
  weakest: int | None
  weakest_mean: float
  weakest_lo: float
  weakest_hi: float
  reach: dict | None


def standing(pool: dict) -> Standing:
  """The counts of ``Standing`` from one ``pool.json`` record."""
  p = pool["pooled"]
  mean, lo, hi = (np.asarray(p[k], float) for k in ("mean", "lo", "hi"))
  w = np.asarray(p["wilcoxon_p"], float)
  sig = w < ALPHA
  ahead, behind = p.get("ahead"), p.get("behind")
  every_tied = (np.zeros(len(mean), bool) if ahead is None or behind is None else
                (np.asarray(ahead) == 0) & (np.asarray(behind) == 0))
  tied = int(every_tied.sum())
  open_ = np.flatnonzero(~every_tied)
  nan = float("nan")
  if open_.size:
    w_i = int(open_[np.argmin(mean[open_])])
    weakest = (int(p["labels"][w_i]), float(mean[w_i]), float(lo[w_i]), float(hi[w_i]))
  else:
    weakest = (None, nan, nan, nan)
  return Standing(pool["env"], pool["rule"], pool["baseline"], list(p["labels"]), int(p["n"]),
                  int((mean >= 0).sum()), tied, int((lo > 0).sum()),
                  int((hi < 0).sum()), int((sig & (mean > 0)).sum()),
                  int((sig & (mean < 0)).sum()), float(mean[-1]), float(lo[-1]),
                  float(hi[-1]), *weakest, pool.get("reach"))


def load(path: str) -> dict:
  """A ``pool.json`` from its folder or its own path; a clear error if it is not one."""
  file = os.path.join(path, "pool.json") if os.path.isdir(path) else path
  if not os.path.isfile(file):
    raise ValueError(f"{path}: no pool.json there (write one with pool_pairs.py --out DIR)")
  with open(file) as f:
    pool = json.load(f)
  missing = [k for k in ("env", "rule", "baseline", "pooled") if k not in pool]
  if missing:
    raise ValueError(f"{file}: not a pool_pairs.py pool.json (missing {', '.join(missing)})")
  return pool


def _half(s: Standing) -> str:
  r = s.reach
  if r is None:
    return "(no --reach)"
  last = s.budgets[-1]
  show = lambda x: pool_pairs.budget_text(x, last)  # noqa: E731
  return (f"{show(r['labels'])} of {last} ({show(r['lo'])}..{show(r['hi'])}); "
          f"{r['at_half']:.3f} at or under {last / 2:g}; baseline's own: {r['base_labels']}")


def _tied(s: Standing) -> str:
  return f" ({s.tied} tied in every pair)" if s.tied else ""


def _every(s: Standing) -> str:
  """The bootstrap share of draws at or above at every budget (pools written since
  2026-12-25 with ``--reach``)."""
  r = s.reach
  if r is None or r.get("every_budget") is None:
    return ""
  return f"; every budget in {r['every_budget']:.2f} of draws"


def _weakest(s: Standing) -> str:
  if s.weakest is None:
    return "(every budget tied)"
  return (f"{s.weakest_mean:+.1f} ({s.weakest_lo:+.1f}..{s.weakest_hi:+.1f}) "
          f"at {s.weakest}")


def table_markdown(rows: list[tuple[str, Standing]]) -> str:
  """The table: one line per (name, standing)."""
  head = ("| pool | env | rule : baseline | pairs | at or above | t ahead / behind | Wilcoxon "
          "ahead / behind | last budget: mean (paired t) | weakest budget: mean (paired t) | "
          "labels to the baseline's final mean (bootstrap 95%); share of draws at or under "
          "half |\n"
          "|---|---|---|---|---|---|---|---|---|---|\n")
  lines = [f"| {name} | {s.env} | {s.rule} : {s.baseline} | {s.pairs} | "
           f"{s.at_or_above} of {len(s.budgets)}{_tied(s)}{_every(s)} | "
           f"{s.t_ahead} / {s.t_behind} | "
           f"{s.w_ahead} / {s.w_behind} | {s.final:+.1f} ({s.final_lo:+.0f}..{s.final_hi:+.0f}) "
           f"at {s.budgets[-1]} | {_weakest(s)} | {_half(s)} |\n" for name, s in rows]
  return head + "".join(lines)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("pools", nargs="+", metavar="POOL",
                      help="folders with a pool.json each (or the files)")
  parser.add_argument("--out", metavar="FILE", help="also write the table here")
  args = parser.parse_args(argv)
  try:
    rows = [(os.path.basename(os.path.normpath(p)), standing(load(p))) for p in args.pools]
  except ValueError as e:
    parser.error(str(e))
  table = table_markdown(rows)
  print(table, end="")
  if args.out:
    with open(args.out, "w") as f:
      f.write("    python experiments/standing.py " + " ".join(args.pools) + "\n\n" + table)
  return 0


if __name__ == "__main__":
  sys.exit(main())
