"""experiments/chunk_correlates.py: the diagnostics of the chunk ending at a budget, by hand."""

import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))

import chunk_correlates  # noqa: E402


def _folder(path, rule_ret, base_ret, rule_diag, base_diag, seed=0):
  # Budgets 10 and 20 (column 0 before any label); two chunks, chunk 1 ends at 20 labels.
  def run(ret, diag):
    s = len(ret)
    return {"labels": [0, 10, 20], "seed": seed, "seed_runs": [[seed, s]],
            "returns": [[0.0, 0.0, r] for r in ret],
            "value_loss": [[9.0] * s, list(diag)], "wall_s": 1.0}
  os.makedirs(path, exist_ok=True)
  with open(os.path.join(path, "fig2.json"), "w") as f:
    json.dump({"envs": {"point_nav": {"schemes": {"bald@ens": run(rule_ret, rule_diag),
                                                  "random@ens": run(base_ret, base_diag)}}}}, f)
  return str(path)


def test_one_diagnostic_by_hand_over_two_folders(tmp_path, capsys):
  # Return differences at 20: 1, 2 (folder a), 3, 4 (folder b); value_loss differences in the
  # chunk ending there: 4, 3, 2, 1, so Spearman's rho is -1 and their mean is 2.5.
  a = _folder(tmp_path / "a", [11.0, 12.0], [10.0, 10.0], [5.0, 4.0], [1.0, 1.0])
  b = _folder(tmp_path / "b", [13.0, 14.0], [10.0, 10.0], [3.0, 2.0], [1.0, 1.0])
  out = tmp_path / "out"
  assert chunk_correlates.main([a, b, "--env", "point_nav", "--pair", "bald@ens:random@ens",
                                "--budget", "20", "--out", str(out)]) == 0
  text = capsys.readouterr().out
  rec = json.loads((out / "correlates.json").read_text())
  assert rec["pairs"] == 4 and rec["return"]["mean"] == pytest.approx(2.5)
  # Rule 11..14 (mean 12.5), baseline 10; both start at 0.
  assert (rec["return"]["rule"], rec["return"]["baseline"], rec["return"]["start"]) == (
      pytest.approx(12.5), 10.0, 0.0)
  (c,) = rec["diagnostics"]        # wall_s is not per chunk, so not a diagnostic
  assert c["name"] == "value_loss" and c["n"] == 4
  assert (c["rule"], c["base"], c["diff"]) == (pytest.approx(3.5), 1.0, pytest.approx(2.5))
  # sd of 4, 3, 2, 1 is sqrt(5/3); t(0.975, 3) = 3.182446.
  half = 3.182446 * np.sqrt(5 / 3) / 2
  assert (c["lo"], c["hi"]) == (pytest.approx(2.5 - half, abs=1e-5),
                                pytest.approx(2.5 + half, abs=1e-5))
  assert c["rho"] == pytest.approx(-1.0)
  assert "| value_loss | 4 | 3.5 | 1 | +2.5 (" in text
  assert (out / "correlates.md").read_text().startswith(
      "    python experiments/chunk_correlates.py --env point_nav")


def test_a_budget_that_is_not_a_checkpoint_is_a_clear_error(tmp_path, capsys):
  a = _folder(tmp_path / "a", [11.0, 12.0], [10.0, 10.0], [5.0, 4.0], [1.0, 1.0])
  with pytest.raises(SystemExit):
    chunk_correlates.main([a, "--env", "point_nav", "--pair", "bald@ens:random@ens",
                           "--budget", "15"])
  err = capsys.readouterr().err
  assert "--budget 15" in err and "[10, 20]" in err
