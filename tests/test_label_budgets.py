"""experiments/label_budgets.py: grouping, pairing and the numbers of its table, on fig2.json
files written by hand."""

import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))

import label_budgets  # noqa: E402


def _run(scheme, budget, finals, model="laplace", seed=0):
  finals = np.asarray(finals, float)
  returns = np.stack([np.full_like(finals, -100.0), finals], axis=1)   # [S, 2]: start, end
  return {"labels": [0, budget], "returns": returns.tolist(), "seed": seed, "complete": True,
          "config": {"spec": {"scheme": scheme}, "reward": {"model": model},
                     "loop": {"label_budget": budget}}}


def _folder(tmp_path, name, runs, ppo=None):
  d = tmp_path / name
  d.mkdir()
  env = {"schemes": runs}
  if ppo is not None:
    env["ppo"] = {"returns": [[-100.0, p] for p in ppo]}
  (d / "fig2.json").write_text(json.dumps({"envs": {"point_nav": env}}))
  return str(d)


def test_group_name_drops_the_budget_token_and_names_the_model_when_untagged():
  cfg = {"reward": {"model": "bnn"}}
  assert label_budgets.group_name("infogain@lap+n25", cfg) == "infogain@lap"
  assert label_budgets.group_name("infogain@lap+rr0+n25", cfg) == "infogain@lap+rr0"
  assert label_budgets.group_name("random", cfg) == "random@bnn"
  assert label_budgets.group_name("random@bnn+n50", cfg) == "random@bnn"


def test_table_means_and_paired_interval_by_hand(tmp_path):
  a = _folder(tmp_path, "n25", {
      "random@lap+n25": _run("random", 25, [-40.0, -30.0, -20.0]),
      "infogain@lap+n25": _run("infogain", 25, [-38.0, -27.0, -19.0])}, ppo=[-10.0, -12.0])
  b = _folder(tmp_path, "n50", {
      "random@lap+n50": _run("random", 50, [-20.0, -20.0, -20.0]),
      "infogain@lap+rr0+n50": _run("infogain", 50, [-10.0, -10.0, -10.0], seed=3)})
  res = label_budgets.collect("point_nav", [a, b])
  assert sorted(res["groups"]) == ["infogain@lap", "infogain@lap+rr0", "random@lap"]
  assert res["ppo"] == [-10.0, -12.0]
  text = label_budgets.table_markdown(res)
  assert "-30.0 (" in text                  # random at 25: mean of -40, -30, -20
  assert "True-reward PPO (same env steps): -11.0." in text
  # infogain - random at 25: per-seed differences 2, 3, 1 -> mean 2, sd 1, t_{0.975, 2} = 4.303
  half = 4.302652729911275 / np.sqrt(3)
  assert f"| infogain@lap - random@lap | 25 | +2.0 |" in text
  assert f"{2 - half:+.1f}..{2 + half:+.1f} |" in text
  # rr0 pairs with random@lap (the tag's prefix); other seeds, so no paired interval
  row = [l for l in text.splitlines() if l.startswith("| infogain@lap+rr0 - random@lap | 50")]
  assert row and row[0].endswith("| - |")


def test_two_runs_of_one_group_at_one_budget_are_refused(tmp_path):
  a = _folder(tmp_path, "a", {"random@lap+n25": _run("random", 25, [-1.0, -2.0])})
  b = _folder(tmp_path, "b", {"random@lap": _run("random", 25, [-1.0, -2.0])})
  with pytest.raises(SystemExit, match="two runs of random@lap at 25 labels"):
    label_budgets.collect("point_nav", [a, b])
  with pytest.raises(SystemExit, match="no run nope there"):
    label_budgets.collect("point_nav", [a + ":nope"])


def test_half_budget_rows_set_the_rule_at_n_against_its_baseline_at_2n_by_hand(tmp_path):
  # bald@ens at 25 (seeds 0-2) against random@ens at 50 (seeds 1-4, merged as [[1, 2], [3, 2]])
  # and the ensemble's disagreement against random@ens too; random@ens at 25 is its own N row.
  half = _run("bald", 25, [-30.0, -20.0, -10.0], model="ensemble")
  base = _run("random", 50, [-24.0, -14.0, -20.0, -8.0], model="ensemble", seed=1)
  base["seed_runs"] = [[1, 2], [3, 2]]
  a = _folder(tmp_path, "a", {"bald@ens+n25": half, "random@ens+n50": base,
                              "random@ens+n25": _run("random", 25, [-50.0, -40.0],
                                                     model="ensemble"),
                              "ensemble@n25": _run("ensemble", 25, [-1.0, -3.0],
                                                   model="ensemble")})
  res = label_budgets.collect("point_nav", [a])
  assert res["groups"]["random@ens"][50]["seeds"] == [1, 2, 3, 4]
  rows = {r["rule"]: r for r in label_budgets.half_budget_rows(res)}
  assert sorted(rows) == ["bald@ens", "ensemble@ensemble"]
  r = rows["bald@ens"]
  assert (r["budget"], r["baseline"]) == (25, "random@ens")
  assert r["rule_mean"] == pytest.approx(-20.0) and r["baseline_mean"] == pytest.approx(-16.5)
  assert r["baseline_at_n"] == pytest.approx(-45.0) and r["diff"] == pytest.approx(-3.5)
  # common seeds 1 and 2: bald -20, -10 against random -24, -14 -> differences 4, 4 (sd 0)
  p = r["paired"]
  assert (p["n"], p["mean"], p["ahead"], p["behind"]) == (2, pytest.approx(4.0), 2, 0)
  assert rows["ensemble@ensemble"]["rule_mean"] == pytest.approx(-2.0)
  assert "paired" not in rows["ensemble@ensemble"]     # one seed (1) in common: no interval
  text = label_budgets.table_markdown(res)
  line = [l for l in text.splitlines()
          if l.startswith("| bald@ens (3 seeds) | random@ens (4 seeds) | 25 |")]
  assert line and "| -20.0 | -16.5 | -45.0 | -3.5 |" in line[0]
  # a rule with no baseline run at twice its budget gets no row
  res["groups"]["random@ens"].pop(50)
  assert label_budgets.half_budget_rows(res) == []
