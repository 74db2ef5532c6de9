"""experiments/seeds_needed.py: the power analysis against textbook values, and its pairing of
runs on fig2.json files written by hand."""

import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))

import seeds_needed  # noqa: E402


def test_seeds_for_power_matches_the_textbook_one_sample_t_test():
  # Two-sided 5%, 80% power, effect size delta / sd (Cohen 1988; G*Power): 1.0 -> 10, 0.5 -> 34,
  # 0.2 -> 199 differences.
  assert seeds_needed.seeds_for_power(1.0, 1.0) == 10
  assert seeds_needed.seeds_for_power(-5.0, 10.0) == 34          # the sign does not matter
  assert seeds_needed.seeds_for_power(0.2, 1.0) == 199
  assert seeds_needed.seeds_for_power(0.0, 1.0) is None
  assert seeds_needed.seeds_for_power(1e-6, 1.0) is None         # past MAX_SEEDS
  assert seeds_needed.seeds_for_power(1.0, 0.0) == 2


def _run(finals, seed=0, start=0.0):
  returns = [[start, f] for f in finals]
  return {"labels": [0, 50], "returns": returns, "seed": seed, "complete": True}


def test_collect_pairs_by_seed_and_computes_the_rows_by_hand(tmp_path):
  runs = {"random": _run([10.0, 11.0, 12.0]),
          "infogain": _run([12.0, 14.0, 16.0]),            # differences 2, 3, 4: d 3, sd 1
          "infogain@x": _run([12.0, 14.0, 16.0], seed=5),  # other seeds: unpaired
          "ensemble": _run([0.0, 0.0, 0.0])}               # not an information rule
  (tmp_path / "fig2.json").write_text(json.dumps({"envs": {"point_nav": {"schemes": runs}}}))
  pairs = seeds_needed.collect([str(tmp_path)], effect=0.1)
  by_rule = {p["rule"]: p for p in pairs}
  assert sorted(by_rule) == ["infogain", "infogain@x"]
  p = by_rule["infogain"]
  assert p["baseline"] == "random" and p["paired"] and p["seeds"] == 3
  (row,) = p["budgets"]
  assert row["labels"] == 50
  np.testing.assert_allclose([row["diff"], row["sd"], row["corr"]], [3.0, 1.0, 1.0])
  assert row["random_gain"] == 11.0                       # random's mean 11 minus the start 0
  assert row["seeds_effect"] == seeds_needed.seeds_for_power(1.1, 1.0)
  assert row["seeds_observed"] == seeds_needed.seeds_for_power(3.0, 1.0)
  q = by_rule["infogain@x"]
  assert not q["paired"] and q["budgets"][0]["corr"] is None
  # unpaired: sqrt(var_a + var_b) = sqrt(4 + 1)
  np.testing.assert_allclose(q["budgets"][0]["sd"], np.sqrt(5.0))
  (own,) = seeds_needed.collect([str(tmp_path)], 0.1, pairs=[("ensemble", "random"),
                                                              ("missing", "random")])
  assert own["rule"] == "ensemble" and own["budgets"][0]["diff"] == -11.0
  text = seeds_needed.table_markdown(pairs, 0.1)
  assert "| point_nav | infogain - random | 3 | 50 | +3.0 | 1.0 | +1.00 |" in text
  assert "unpaired" in text


def test_main_names_a_folder_without_results(tmp_path):
  with pytest.raises(SystemExit, match="no fig2.json"):
    seeds_needed.main([str(tmp_path)])
  with pytest.raises(SystemExit, match="--effect"):
    seeds_needed.main([str(tmp_path), "--effect", "0"])
  with pytest.raises(SystemExit, match="RUN:BASELINE"):
    seeds_needed.main([str(tmp_path), "--pairs", "random"])
