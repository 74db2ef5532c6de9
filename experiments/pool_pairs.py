"""Pool a rule's per-seed differences from its random twin over several Figure 2 folders.

A rule and its twin (``fig2_labels_vs_return.py --with-random``) are paired within one program:
seed k of both starts from the same policy, environments and keys. Folders that ran the same
seed numbers on different devices (a GPU's seed k is not the CPU's seed k: other rounding,
which PPO amplifies) cannot be merged into one run (``--merge-seeds`` wants disjoint seeds), but
each folder's pairs are still pairs. This pools their differences, rule minus baseline: per
budget the mean, the paired 95% t interval (``common.t_interval`` of the differences), Wilcoxon's signed-rank p
and the seeds ahead and behind, for each folder and for all of them.

    python experiments/pool_pairs.py --env hopper --pair bald@ens:random@ens \\
      experiments/results/fig2_hopper_baldens_twin_cpu_60 experiments/results/fig2_gpu_baldens

prints the table and, with ``--out DIR``, writes ``DIR/pool.md`` and ``DIR/pool.json``.

``--modes R [R ...]`` adds, for each return threshold R, the split of the pooled pairs at the
last budget by which arms' final returns pass R (the rule only, the baseline only, both,
neither), a two-sided sign test of the two discordant counts, the discordant pairs' share of
the sum of squared differences, and the paired mean, t interval and Wilcoxon p of the pairs
where neither passes. On hopper a few runs of either arm reach a high-return mode (final return
far above the rest); this says whether a rule makes that more likely, and how it does within
the common mode. The thresholds are the user's choice, so such a split is descriptive.

``--cut-short`` also pools a folder whose runs stopped early (``complete`` false in its
``fig2.json``: a time limit cut them, the curves are saved to their last checkpoint) where its
budgets are the first budgets of the others': each budget pools the pairs that reached it, and
the table gives the pairs per budget. ``--modes`` and ``--reach``, which need every pair's last
budget, then take only the folders that reached it.

``--split-after K`` compares the pairs of the first K folders with those of the rest (e.g.
one device's against another's: are their differences one population, as pooling assumes?):
per budget each group's mean difference, Welch's two-sided p and the Mann-Whitney U two-sided
p of the two groups' per-pair differences.

``--reach`` adds the goal's label count over the pooled pairs: the first budget at which the
rule's mean return reaches the baseline's final mean, and a paired bootstrap of it (pairs drawn
with replacement, both arms together, ``--boot`` draws, seed 0): its 2.5-97.5 percentiles (a
draw that never reaches it counts as past the last budget), the share of draws at or under half
the baseline's labels, the share that never reach it, and the share whose mean difference is
at or above 0 at every budget.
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


class Pooled(NamedTuple):
  """Rule minus baseline at each budget after the first label, over the pooled pairs.

  labels: [B] the budgets; n: pairs; mean, lo, hi: [B] the mean difference and its paired t
  interval; wilcoxon_p: [B] two-sided signed-rank p (nan where every difference is 0, e.g. the
  presets' random rounds); ahead, behind: [B] seeds with a difference > 0 and < 0; pairs: [B]
  the pairs at each budget (all n, unless a cut-short folder stopped before it).
  """
  labels: list
  n: int
  mean: np.ndarray
  lo: np.ndarray
  hi: np.ndarray
  wilcoxon_p: np.ndarray
  ahead: np.ndarray
  behind: np.ndarray
  pairs: np.ndarray


class Modes(NamedTuple):
  """The pairs split at a final-return threshold (see ``modes``).

  rule_only, base_only, both, neither: pairs whose final return passes ``threshold`` in that
  arm only, in both, in neither; sign_p: two-sided binomial p of rule_only against base_only;
  discordant_share: the discordant pairs' share of the sum of squared differences;
  neither_mean, neither_lo, neither_hi, neither_wilcoxon_p: the paired mean difference, its t
  interval and the signed-rank p over the ``neither`` pairs (nan where fewer than 2).
  """
  threshold: float
  rule_only: int
  base_only: int
  both: int
  neither: int
  sign_p: float
  discordant_share: float
  neither_mean: float
  neither_lo: float
  neither_hi: float
  neither_wilcoxon_p: float


class Groups(NamedTuple):
  """The pairs of two groups of folders compared, per budget (see ``compare_groups``).

  labels: [B] the budgets; n_a, n_b: [B] pairs per group; mean_a, mean_b: [B] their mean
  differences; welch_p, mannwhitney_p: [B] two-sided p of the two groups' differences (nan
  where a group has fewer than 2 pairs at that budget).
  """
  labels: list
  n_a: np.ndarray
  n_b: np.ndarray
  mean_a: np.ndarray
  mean_b: np.ndarray
  welch_p: np.ndarray
  mannwhitney_p: np.ndarray


def compare_groups(group_a: list[np.ndarray], group_b: list[np.ndarray], labels: list) -> Groups:
  """Compares per-seed differences [S_i, B_i + 1] of two groups of folders at the budgets
  ``labels`` [B + 1] (column 0 dropped; a cut-short part counts at the budgets it reached)."""
  from scipy import stats

  rows = []
  for a, b in zip(budget_columns(group_a, labels), budget_columns(group_b, labels)):
    if a.size >= 2 and b.size >= 2:
      welch = float(stats.ttest_ind(a, b, equal_var=False).pvalue)
      mw = float(stats.mannwhitneyu(a, b, alternative="two-sided").pvalue)
    else:
      welch = mw = float("nan")
    rows.append((a.size, b.size, a.mean() if a.size else np.nan,
                 b.mean() if b.size else np.nan, welch, mw))
  n_a, n_b, mean_a, mean_b, welch, mw = (np.array(c) for c in zip(*rows))
  return Groups(list(labels[1:]), n_a.astype(int), n_b.astype(int), mean_a, mean_b, welch, mw)


def split_markdown(env: str, k: int, total: int, r: Groups) -> str:
  """The group comparison as a markdown table."""
  def p(x):
    return "-" if np.isnan(x) else f"{x:.3f}"
  a = f"folders 1-{k}" if k > 1 else "folder 1"
  b = f"folders {k + 1}-{total}" if total - k > 1 else f"folder {total}"
  lines = [f"| {env}: {a} against {b}, labels | " + " | ".join(map(str, r.labels)) + " |",
           "|---|" + "---|" * len(r.labels),
           f"| {a}: mean (pairs) | " + " | ".join(
               f"{m:+.1f} ({n})" for m, n in zip(r.mean_a, r.n_a)) + " |",
           f"| {b}: mean (pairs) | " + " | ".join(
               f"{m:+.1f} ({n})" for m, n in zip(r.mean_b, r.n_b)) + " |",
           "| Welch p | " + " | ".join(p(x) for x in r.welch_p) + " |",
           "| Mann-Whitney p | " + " | ".join(p(x) for x in r.mannwhitney_p) + " |"]
  return "\n".join(lines) + "\n"


class Reach(NamedTuple):
  """Labels the rule needs to reach the baseline's final mean (see ``reach``).

  target: the baseline's final mean; labels: the first budget where the rule's mean curve is at
  or above it (None: never); lo, hi: the bootstrap's 2.5 and 97.5 percentiles (None: past the
  last budget); at_half: share of draws reaching it at or under half the baseline's labels;
  never: share of draws that never reach it; draws: the number of draws; base_labels: the first
  budget where the baseline's own mean curve is at or above its final mean (on a flat or
  falling curve it is early, and so is the rule's: the half-labels mark then says little);
  every_budget: share of the same draws whose mean difference is >= 0 at every budget (how
  firmly "at or above at every budget" holds: a pool that holds it by small margins at a few
  budgets keeps it in few draws).
  """
  target: float
  labels: int | None
  lo: int | None
  hi: int | None
  at_half: float
  never: float
  draws: int
  base_labels: int
  every_budget: float


def reach(labels: list, rule: np.ndarray, base: np.ndarray, draws: int = 10_000,
          seed: int = 0) -> Reach:
  """The first budget of ``labels`` [B + 1] at which the mean of ``rule`` [S, B + 1] reaches the
  final mean of ``base`` [S, B + 1], and its paired bootstrap over the S pairs."""
  lab = np.asarray(labels)
  never = 10 ** 9  # Past every budget; exact as a float too.

  def first(curves, targets):  # [D, B + 1], [D] -> [D] budgets (``never`` where none)
    hit = curves >= targets[:, None]
    return np.where(hit.any(1), lab[hit.argmax(1)], never)

  base_curve = base.mean(0)
  target = float(base_curve[-1])
  idx = np.random.default_rng(seed).integers(0, rule.shape[0], (draws, rule.shape[0]))
  got = first(rule[idx].mean(1), base[idx, -1].mean(1))
  every = np.mean(((rule - base)[idx].mean(1) >= 0).all(1))
  lo, hi = np.percentile(got, [2.5, 97.5], method="inverted_cdf")
  as_int = lambda x: None if x >= never else int(x)  # noqa: E731
  return Reach(target, common.labels_to_reach(lab, rule.mean(0), target), as_int(lo),
               as_int(hi), float(np.mean(got <= lab[-1] / 2)), float(np.mean(got == never)),
               draws, common.labels_to_reach(lab, base_curve, target), float(every))


def budget_text(x: int | None, last: int) -> str:
  """A budget of ``Reach`` as text: None (past every budget) reads "past LAST"."""
  return f"past {last}" if x is None else str(x)


def reach_markdown(rule: str, base: str, last: int, r: Reach) -> str:
  """One line: the point, the interval and the shares."""
  show = lambda x: budget_text(x, last)  # noqa: E731
  return (f"{rule} reaches {base}'s final mean ({r.target:.1f}) at {show(r.labels)} of {last} "
          f"labels; paired bootstrap ({r.draws} draws) 95%: {show(r.lo)}..{show(r.hi)}; "
          f"at or under half ({last / 2:g}): {r.at_half:.3f} of draws; never: {r.never:.3f}; "
          f"{base} itself first reaches it at {r.base_labels}; at or above {base} at every "
          f"budget: {r.every_budget:.3f} of draws\n")


def modes(rule_final: np.ndarray, base_final: np.ndarray, threshold: float) -> Modes:
  """Splits pairs of final returns [S] (rule, baseline) at ``threshold`` (a return > it
  passes)."""
  from scipy import stats

  a, b = rule_final > threshold, base_final > threshold
  d = rule_final - base_final
  disc = a ^ b
  n_a, n_b = int((a & ~b).sum()), int((~a & b).sum())
  sign_p = stats.binomtest(n_a, n_a + n_b).pvalue if n_a + n_b else float("nan")
  ss = float((d ** 2).sum())
  share = float((d[disc] ** 2).sum()) / ss if ss else float("nan")
  rest = d[~a & ~b]
  if rest.size >= 2:
    mean, lo, hi = (float(x) for x in common.t_interval(rest))
    wp = common.wilcoxon_p(rest)
  else:
    mean = lo = hi = wp = float("nan")
  return Modes(float(threshold), n_a, n_b, int((a & b).sum()), int(rest.size), float(sign_p),
               share, mean, lo, hi, wp)


def modes_markdown(rule: str, base: str, label: int, rows: list[Modes]) -> str:
  """One row per threshold."""
  lines = [f"| final return > R at {label} labels: R | {rule} only | {base} only | sign test p "
           "| both | neither | discordant share of squares | neither: mean (paired t) "
           "| neither: Wilcoxon p |", "|---|---|---|---|---|---|---|---|---|"]
  for m in rows:
    lines.append(f"| {m.threshold:g} | {m.rule_only} | {m.base_only} | {m.sign_p:.2f} | {m.both} "
                 f"| {m.neither} | {m.discordant_share:.2f} | {m.neither_mean:+.1f} "
                 f"({m.neither_lo:+.0f}..{m.neither_hi:+.0f}) | {m.neither_wilcoxon_p:.4f} |")
  return "\n".join(lines) + "\n"


def parse_pair(text: str, flag: str = "--pair") -> tuple[str, str]:
  """``RULE:BASELINE`` as (rule, baseline); ValueError naming ``flag`` and the value where
  either side is empty or the colon is missing."""
  rule, sep, base = text.partition(":")
  if not sep or not rule or not base:
    raise ValueError(f"{flag} {text!r}: want RULE:BASELINE, e.g. bald@ens:random@ens")
  return rule, base


def folder_runs(folder: str, env: str, rule: str,
                base: str) -> tuple[list, np.ndarray, np.ndarray]:
  """The labels [B + 1] and the per-seed returns [S, B + 1] of the rule and of the baseline of
  one folder's ``fig2.json``. Raises ValueError naming what is missing, or where the two runs
  are not the same seeds (they would not be pairs)."""
  path = os.path.join(folder, "fig2.json")
  if common.stored(path) is None:
    raise ValueError(f"{folder}: no fig2.json there")
  envs = common.load_json(path)["envs"]
  if env not in envs:
    raise ValueError(f"{folder}: no env {env!r}; it has {sorted(envs)}")
  schemes = envs[env]["schemes"]
  for name in (rule, base):
    if name not in schemes:
      raise ValueError(f"{folder}: {env} has no run {name!r}; it has {sorted(schemes)}")
  a, b = schemes[rule], schemes[base]
  ra, rb = np.asarray(a["returns"], np.float64), np.asarray(b["returns"], np.float64)
  same = (common.same_seeds(ra, rb, a.get("seed", 0), b.get("seed", 0))
          and a.get("seed_runs") == b.get("seed_runs") and a["labels"] == b["labels"])
  if not same:
    raise ValueError(f"{folder}: {env} {rule} and {base} did not run the same seeds "
                     f"(first seed {a.get('seed', 0)} and {b.get('seed', 0)}, "
                     f"{ra.shape[0]} and {rb.shape[0]} seeds): they are not pairs")
  return list(a["labels"]), ra, rb


def folder_complete(folder: str, env: str, rule: str, base: str) -> bool:
  """Whether both runs of the pair in ``folder`` ran to their last checkpoint (``fig2.json``'s
  ``complete``, true where absent: runs written before it was recorded ran to the end)."""
  schemes = common.load_json(os.path.join(folder, "fig2.json"))["envs"][env]["schemes"]
  return schemes[rule].get("complete", True) and schemes[base].get("complete", True)


def folder_diffs(folder: str, env: str, rule: str, base: str) -> tuple[list, np.ndarray]:
  """The labels [B + 1] and per-seed differences rule - base [S, B + 1] of one folder
  (``folder_runs``)."""
  labels, ra, rb = folder_runs(folder, env, rule, base)
  return labels, ra - rb


def budget_columns(diffs: list[np.ndarray], labels: list) -> list[np.ndarray]:
  """Per-seed differences [S_i, B_i + 1] (column 0: before any label, dropped) gathered per
  budget of ``labels`` [B + 1]: B arrays of the differences that reached it (a part with
  B_i < B, cut short, counts at its first B_i budgets; none there: an empty array)."""
  return [np.concatenate([x[:, j] for x in diffs if x.shape[1] > j] or [np.zeros(0)])
          for j in range(1, len(labels))]


def pool(diffs: list[np.ndarray], labels: list) -> Pooled:
  """Pools per-seed differences [S_i, B_i + 1] at the budgets ``labels`` [B + 1]
  (``budget_columns``)."""
  cols = budget_columns(diffs, labels)
  # The paired interval: that of the differences, one budget at a time.
  mean, lo, hi = np.array([[v[0] for v in common.t_interval(c[:, None])] for c in cols]).T
  p = np.array([common.wilcoxon_p(c) for c in cols])
  return Pooled(list(labels[1:]), max(c.size for c in cols), mean, lo, hi, p,
                np.array([(c > 0).sum() for c in cols]), np.array([(c < 0).sum() for c in cols]),
                np.array([c.size for c in cols]))


def _row(name: str, r: Pooled, width: int) -> list[str]:
  """The rows of one pool; a cut-short one's end in ``width - B`` empty cells."""
  p = ["-" if np.isnan(x) else f"{x:.3f}" for x in r.wilcoxon_p]
  ragged = r.pairs.min() != r.pairs.max()
  n = f"{r.pairs.min()}-{r.pairs.max()}" if ragged else f"{r.n}"
  rows = ["| pairs | " + " | ".join(map(str, r.pairs)) + " |"] if ragged else []
  pad = " |" * (width - len(r.labels))
  lines = [f"| {name}, mean ({n} pairs) | " + " | ".join(f"{x:+.1f}" for x in r.mean) + " |",
          *rows,
          "| paired t | " + " | ".join(f"{lo:+.0f}..{hi:+.0f}" for lo, hi in zip(r.lo, r.hi))
          + " |",
          "| Wilcoxon p | " + " | ".join(p) + " |",
          "| seeds ahead / behind | "
          + " | ".join(f"{a} / {b}" for a, b in zip(r.ahead, r.behind)) + " |"]
  return [line + pad for line in lines]


def table_markdown(env: str, rule: str, base: str, per_folder: dict[str, Pooled],
                   pooled: Pooled) -> str:
  """The table: each folder's rows, then the pooled rows."""
  head = f"| {env}: {rule} - {base}, labels | " + " | ".join(map(str, pooled.labels)) + " |"
  lines = [head, "|---|" + "---|" * len(pooled.labels)]
  if len(per_folder) > 1:
    for folder, r in per_folder.items():
      lines += _row(folder, r, len(pooled.labels))
  lines += _row("pooled", pooled, len(pooled.labels))
  return "\n".join(lines) + "\n"


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("folders", nargs="+", metavar="DIR", help="folders with a fig2.json each")
  parser.add_argument("--env", required=True, help="env of the runs, e.g. hopper")
  parser.add_argument("--pair", required=True, metavar="RULE:BASELINE",
                      help="the rule and its baseline, e.g. bald@ens:random@ens")
  parser.add_argument("--out", help="write pool.md and pool.json here")
  parser.add_argument("--modes", nargs="+", type=float, default=[], metavar="R",
                      help="also split the pairs at these final-return thresholds")
  parser.add_argument("--reach", action="store_true",
                      help="also bootstrap the labels the rule needs to reach the baseline's "
                           "final mean")
  parser.add_argument("--cut-short", action="store_true",
                      help="also pool folders whose runs were cut short, at the budgets they "
                           "reached (--modes and --reach take the folders that ran to the end)")
  parser.add_argument("--split-after", type=int, metavar="K",
                      help="also compare the first K folders' pairs with the rest's")
  parser.add_argument("--boot", type=int, default=10_000, metavar="N",
                      help="bootstrap draws of --reach (default 10000)")
  args = parser.parse_args(argv)
  try:
    rule, base = parse_pair(args.pair)
  except ValueError as e:
    parser.error(str(e))
  if args.boot < 1:
    parser.error(f"--boot {args.boot}: want at least 1 draw")
  if args.split_after is not None and not 1 <= args.split_after < len(args.folders):
    parser.error(f"--split-after {args.split_after}: want 1 to {len(args.folders) - 1}, the "
                 f"folders before the split ({len(args.folders)} folders given)")
  try:
    runs = {f: folder_runs(f, args.env, rule, base) for f in args.folders}
  except ValueError as e:
    parser.error(str(e))
  parts = {f: (lab, ra - rb) for f, (lab, ra, rb) in runs.items()}
  labels = max((lab for lab, _ in parts.values()), key=len)
  complete = {f: folder_complete(f, args.env, rule, base) for f in runs}
  for f, (lab, _) in parts.items():
    if lab == labels:
      continue
    cut = not complete[f] and lab == labels[:len(lab)]
    if not cut:
      parser.error(f"{f}: budgets {lab} differ from {labels}; only runs of the same schedule "
                   "pool")
    if not args.cut_short:
      parser.error(f"{f}: its runs were cut short at {lab[-1]} labels (budgets {lab}, the "
                   f"others' {labels}); pass --cut-short to pool it at the budgets it reached")
  full = {f: run for f, run in runs.items() if run[0] == labels and complete[f]}
  if (args.modes or args.reach) and not full:
    parser.error(f"--modes and --reach need a folder that ran to its last budget ({labels[-1]} "
                 "labels); every folder here was cut short")
  per_folder = {f: pool([d], lab) for f, (lab, d) in parts.items()}
  pooled = pool([d for _, d in parts.values()], labels)
  table = table_markdown(args.env, rule, base, per_folder, pooled)
  split = [modes(np.concatenate([ra[:, -1] for _, ra, _ in full.values()]),
                 np.concatenate([rb[:, -1] for _, _, rb in full.values()]), r)
           for r in args.modes]
  if split:
    table += "\n" + modes_markdown(rule, base, labels[-1], split)
  grouped = None
  if args.split_after is not None:
    diffs = [parts[f][1] for f in args.folders]
    grouped = compare_groups(diffs[:args.split_after], diffs[args.split_after:], labels)
    table += "\n" + split_markdown(args.env, args.split_after, len(args.folders), grouped)
  reached = None
  if args.reach:
    reached = reach(labels, np.concatenate([ra for _, ra, _ in full.values()]),
                    np.concatenate([rb for _, _, rb in full.values()]), args.boot)
    table += "\n" + reach_markdown(rule, base, labels[-1], reached)
  print(table, end="")
  if args.out:
    extra = f" --modes {' '.join(f'{r:g}' for r in args.modes)}" if args.modes else ""
    if args.cut_short:
      extra += " --cut-short"
    if args.split_after is not None:
      extra += f" --split-after {args.split_after}"
    if args.reach:
      extra += " --reach" + (f" --boot {args.boot}"
                             if args.boot != parser.get_default("boot") else "")
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "pool.md"), "w") as f:
      f.write(f"    python experiments/pool_pairs.py --env {args.env} --pair {args.pair} "
              + " ".join(args.folders) + extra + "\n\n" + table)
    with open(os.path.join(args.out, "pool.json"), "w") as f:
      json.dump({"env": args.env, "rule": rule, "baseline": base, "folders": args.folders,
                 "per_folder": {k: _jsonable(v) for k, v in per_folder.items()},
                 "pooled": _jsonable(pooled), "modes": [m._asdict() for m in split],
                 "split": _jsonable(grouped) if grouped else None,
                 "reach": reached._asdict() if reached else None}, f,
                indent=1)
  return 0


def _jsonable(r: NamedTuple) -> dict:
  return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r._asdict().items()}


if __name__ == "__main__":
  sys.exit(main())
