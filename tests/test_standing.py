"""experiments/standing.py: the goal's counts from pool_pairs.py's pool.json, by hand."""

import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))

import pool_pairs  # noqa: E402
import standing  # noqa: E402
from test_pool_pairs import _folder  # noqa: E402  (one fig2.json of a rule and its twin)


def _pool(path, reach=None):
  # Four budgets: behind and significant, tied, ahead by t only, ahead by both.
  pool = {"env": "hopper", "rule": "bald@ens", "baseline": "random@ens",
          "pooled": {"labels": [10, 20, 30, 40], "n": 50,
                     "mean": [-3.0, 0.0, 2.0, 5.0], "lo": [-5.0, -1.0, 0.5, 1.0],
                     "hi": [-1.0, 1.0, 3.5, 9.0], "wilcoxon_p": [0.01, 1.0, 0.2, 0.001],
                     "ahead": [10, 0, 30, 40], "behind": [40, 0, 20, 10]},
          "reach": reach}
  os.makedirs(path, exist_ok=True)
  with open(os.path.join(path, "pool.json"), "w") as f:
    json.dump(pool, f)
  return str(path)


def test_counts_match_the_budgets_by_hand(tmp_path):
  s = standing.standing(standing.load(_pool(tmp_path / "p")))
  assert (s.pairs, s.at_or_above) == (50, 3)
  # Budget 20: no seed ahead or behind, every pair tied.
  assert s.tied == 1
  assert "| 3 of 4 (1 tied in every pair) |" in standing.table_markdown([("p", s)])
  # t: ahead where lo > 0 (30, 40), behind where hi < 0 (10).
  assert (s.t_ahead, s.t_behind) == (2, 1)
  # Wilcoxon p < 0.05: 10 (behind) and 40 (ahead); 30 is ahead by t only.
  assert (s.w_ahead, s.w_behind) == (1, 1)
  assert (s.final, s.final_lo, s.final_hi) == (5.0, 1.0, 9.0)
  # Weakest of the untied budgets (20 is tied): 10, mean -3 (-5..-1).
  assert (s.weakest, s.weakest_mean, s.weakest_lo, s.weakest_hi) == (10, -3.0, -5.0, -1.0)
  assert "| +5.0 (+1..+9) at 40 | -3.0 (-5.0..-1.0) at 10 |" in standing.table_markdown(
      [("p", s)])


def test_the_weakest_budget_skips_tied_ones_and_says_when_all_are(tmp_path):
  # A tied budget of mean 0 below the untied ones' means is not the weakest: the lowest
  # untied mean is (+0.5 at 30, not 0 at 20).
  path = _pool(tmp_path / "p")
  with open(os.path.join(path, "pool.json")) as f:
    pool = json.load(f)
  pool["pooled"]["mean"] = [1.0, 0.0, 0.5, 2.0]
  s = standing.standing(pool)
  assert (s.weakest, s.weakest_mean) == (30, 0.5)
  pool["pooled"]["ahead"] = pool["pooled"]["behind"] = [0, 0, 0, 0]
  s = standing.standing(pool)
  assert s.weakest is None
  assert "| (every budget tied) |" in standing.table_markdown([("p", s)])


def test_the_table_reads_a_real_pool_pairs_output(tmp_path, capsys):
  # A pool written by pool_pairs.py itself (two folders, differences 1, 2, 3 and 3, 4 at one
  # budget; --reach) round-trips: 1 budget, at or above, t interval above 0.
  a = _folder(tmp_path / "a", [11.0, 12.0, 13.0], [10.0] * 3)
  b = _folder(tmp_path / "b", [13.0, 14.0], [10.0] * 2)
  out = tmp_path / "pool"
  assert pool_pairs.main([a, b, "--env", "hopper", "--pair", "bald@ens:random@ens", "--reach",
                          "--boot", "50", "--out", str(out)]) == 0
  capsys.readouterr()
  s = standing.standing(standing.load(str(out)))
  assert (s.budgets, s.pairs, s.at_or_above, s.t_ahead, s.t_behind) == ([50], 5, 1, 1, 0)
  assert s.tied == 0
  assert s.final == pytest.approx(2.6)
  # Every arm reaches the baseline's final mean (10) at the first budget: half is 25 < 50.
  assert s.reach["labels"] == 50 and s.reach["at_half"] == 0.0
  target = tmp_path / "standing.md"
  assert standing.main([str(out), "--out", str(target)]) == 0
  line = capsys.readouterr().out.splitlines()[-1]
  # Every difference is positive: every bootstrap draw is at or above at the one budget.
  assert s.reach["every_budget"] == 1.0
  assert line.startswith("| pool | hopper | bald@ens : random@ens | 5 | 1 of 1; every budget in "
                         "1.00 of draws | 1 / 0 |")
  # One budget, untied: it is both the last and the weakest.
  assert f"at 50 | {s.final:+.1f} ({s.weakest_lo:+.1f}..{s.weakest_hi:+.1f}) at 50 |" in line
  assert "50 of 50 (50..50); 0.000 at or under 25" in line
  assert target.read_text().startswith("    python experiments/standing.py ")


def test_a_folder_without_a_pool_is_a_clear_error(tmp_path, capsys):
  with pytest.raises(SystemExit):
    standing.main([str(tmp_path)])
  assert "no pool.json there" in capsys.readouterr().err
  bad = tmp_path / "pool.json"
  bad.write_text(json.dumps({"env": "hopper"}))
  with pytest.raises(SystemExit):
    standing.main([str(bad)])
  assert "missing rule, baseline, pooled" in capsys.readouterr().err
