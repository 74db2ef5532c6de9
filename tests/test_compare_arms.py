"""experiments/compare_arms.py: two pools of pairs arm by arm, on results worked out by hand."""

import json
import os
import sys

import numpy as np
import pytest
from scipy import stats

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))

import compare_arms  # noqa: E402


def _folder(path, rule, base, names=("bald@ens", "random@ens"), labels=(0, 50)):
  # Column 0 before any label (every seed 0), then one budget (each seed's one value).
  def run(finals):
    return {"labels": list(labels), "seed": 0, "seed_runs": [[0, len(finals)]],
            "returns": [[0.0] + [f] * (len(labels) - 1) for f in finals]}
  os.makedirs(path, exist_ok=True)
  with open(os.path.join(path, "fig2.json"), "w") as f:
    json.dump({"envs": {"hopper": {"schemes": {names[0]: run(rule), names[1]: run(base)}}}}, f)
  return str(path)


def test_arms_give_the_hand_computed_spread_and_correlation():
  rule = np.array([[0.0, 11.0], [0.0, 12.0], [0.0, 13.0]])
  base = np.array([[0.0, 10.0], [0.0, 10.0], [0.0, 11.0]])
  r = compare_arms.arms(rule, base, [0, 50])
  # Differences 1, 2, 2: sd sqrt(1/3). Centred arms (-1, 0, 1) and (-1/3, -1/3, 2/3):
  # correlation 1 / sqrt(2 * 2/3).
  assert (r.labels, r.n) == ([50], 3)
  assert (r.rule_mean[0], r.base_mean[0]) == (pytest.approx(12.0), pytest.approx(31 / 3))
  assert r.diff_sd[0] == pytest.approx(np.sqrt(1 / 3))
  assert r.corr[0] == pytest.approx(1 / np.sqrt(4 / 3))
  # A constant arm has no correlation.
  assert np.isnan(compare_arms.arms(rule, np.zeros((3, 2)), [0, 50]).corr[0])


def test_across_is_welch_by_hand():
  a = np.array([[0.0, 11.0], [0.0, 12.0], [0.0, 13.0]])
  b = np.array([[0.0, 10.0], [0.0, 12.0]])
  x = compare_arms.across(a, b)
  # Means 12 and 11; standard errors^2 1/3 and 1; Welch dof (4/3)^2 / ((1/3)^2 / 2 + 1) = 32/19.
  half = stats.t.ppf(0.975, 32 / 19) * np.sqrt(4 / 3)
  assert x.mean[0] == pytest.approx(1.0)
  assert (x.lo[0], x.hi[0]) == (pytest.approx(1 - half), pytest.approx(1 + half))
  assert x.p[0] == pytest.approx(2 * stats.t.sf(1 / np.sqrt(4 / 3), 32 / 19))


def test_the_cli_pools_folders_writes_its_tables_and_names_bad_input(tmp_path, capsys):
  a1 = _folder(tmp_path / "a1", [11.0, 12.0], [10.0, 10.0], ("bald@ens2", "random@ens2"))
  a2 = _folder(tmp_path / "a2", [13.0, 14.0], [11.0, 12.0], ("bald@ens2", "random@ens2"))
  b = _folder(tmp_path / "b", [10.0, 12.0, 14.0], [10.0, 11.0, 12.0])
  out = tmp_path / "out"
  assert compare_arms.main(["--env", "hopper", "--a", a1, a2, "--pair-a", "bald@ens2:random@ens2",
                            "--b", b, "--pair-b", "bald@ens:random@ens", "--out", str(out)]) == 0
  printed = capsys.readouterr().out
  # Pool A's rule 11..14 (mean 12.5) against B's 10, 12, 14 (mean 12).
  assert "| A: bald@ens2 mean (4 pairs) | 12.5 |" in printed
  assert "| bald@ens2 (A) - bald@ens (B): mean | +0.5 |" in printed
  saved = json.loads((out / "compare.json").read_text())
  assert saved["arms"]["B"]["n"] == 3 and saved["arms"]["B"]["corr"] == [pytest.approx(1.0)]
  assert printed in (out / "compare.md").read_text()
  c = _folder(tmp_path / "c", [1.0, 2.0], [1.0, 1.0], labels=(0, 40))
  with pytest.raises(SystemExit):
    compare_arms.main(["--env", "hopper", "--a", a1, "--pair-a", "bald@ens2:random@ens2",
                       "--b", c, "--pair-b", "bald@ens:random@ens"])
  assert "budgets [0, 50] differ from pool B's [0, 40]" in capsys.readouterr().err
  with pytest.raises(SystemExit):
    compare_arms.main(["--env", "hopper", "--a", a1, "--pair-a", "bald@ens2",
                       "--b", b, "--pair-b", "bald@ens:random@ens"])
  assert "--pair-a 'bald@ens2': want RULE:BASELINE" in capsys.readouterr().err
