"""experiments/offline_active.py: its rule parsing and the paired table, on results written by
hand (the run itself is an experiment: experiments/README.md)."""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))

import offline_active  # noqa: E402
from common import command_line, welch_diff  # noqa: E402


def _result(rules):
  return {"env": "point_nav", "seeds": 5, "seed": 0, "pool_seed": 0, "labels": [10, 20, 30],
          "rules": rules}


def _run(base, shift, noise=0.0, seed=0):
  rng = np.random.default_rng(seed)
  return {m: (base + shift + noise * rng.standard_normal(base.shape)).tolist()
          for m in offline_active.METRICS}


def test_parse_rule_reads_overrides_and_names_a_bad_scheme():
  assert offline_active.parse_rule("random") == ("random", {})
  assert offline_active.parse_rule("infogain:joint_batch=true,power_beta=1") == (
      "infogain", {"joint_batch": True, "power_beta": 1})
  with pytest.raises(SystemExit, match="'nope'"):
    offline_active.parse_rule("nope:top_t=3")


def test_table_pairs_each_rule_against_the_reference_by_seed():
  base = np.random.default_rng(1).uniform(0.6, 0.9, (5, 3))
  # "better" is random + 0.05 with noise far smaller than the seeds' spread: paired, every
  # round is significant; "same" is random itself: +0.000 and significant nowhere.
  table = offline_active.summarise(_result({
      "random": _run(base, 0.0), "better": _run(base, 0.05, noise=0.002),
      "same": _run(base, 0.0)}), ref="random")
  rows = [line for line in table.splitlines() if line.startswith("| better - random")]
  assert len(rows) == len(offline_active.METRICS)
  assert all(row.count("*") == 3 for row in rows)
  assert table.count("significantly ahead at 3, behind at 0") == len(offline_active.METRICS)
  same = [line for line in table.splitlines() if line.startswith("| same - random")]
  assert all(row.count("+0.000") == 3 and "*" not in row for row in same)
  assert table.count("significantly ahead at 0, behind at 0") == len(offline_active.METRICS)
  # Unpaired (Welch), "better"'s shift of 0.05 would sit inside the seeds' spread of 0.6-0.9 and
  # be significant nowhere; the table must pair.
  _, welch_lo, _ = welch_diff(np.asarray(_run(base, 0.05, 0.002)["acc_now"]), base)
  assert np.all(welch_lo < 0)


def test_scores_leave_out_snapshots_whose_segments_all_tie():
  # Snapshot 0: true returns 0, 1, 2, 3; pred orders 5 of the 6 pairs right (it swaps 2 and 3).
  # Snapshot 1: every true return is 25 (a balancing pendulum): nothing to score.
  true = np.array([[0.0, 1.0, 2.0, 3.0], [25.0, 25.0, 25.0, 25.0]])
  pred = np.array([[0.0, 1.0, 3.0, 2.0], [4.0, 1.0, 2.0, 3.0]])
  s = {k: np.asarray(v) for k, v in offline_active.score_segments(pred, true).items()}
  np.testing.assert_allclose(s["acc"][0], 5 / 6)
  assert np.isnan(s["acc"][1]) and np.isnan(s["corr"][1])
  np.testing.assert_allclose(s["decided"], [1.0, 0.0])
  # The tied snapshot counts for nothing (scoring it as 0 would give 5/12).
  np.testing.assert_allclose(s["acc_all"], 5 / 6)
  np.testing.assert_allclose(s["acc_final"], 5 / 6)
  # Upper half of snapshot 0: returns 2 and 3, which pred swaps.
  np.testing.assert_allclose(s["acc_top"], 0.0)
  np.testing.assert_allclose(s["corr"][0], np.corrcoef(pred[0], true[0])[0, 1], rtol=1e-6)
  all_tied = offline_active.score_segments(pred[1:], true[1:])
  assert np.isnan(all_tied["acc_all"]) and np.isnan(all_tied["acc_final"])


def test_recorded_commands_keep_no_machine_paths():
  line = command_line(["/home/me/infomax/experiments/offline_active.py", "--out", "/scratch/x/o",
                       "--schemes", "infogain:power_beta=1", "runs/rel"])
  assert line == "offline_active.py --out o --schemes infogain:power_beta=1 runs/rel"


def test_split_twin_parts_a_random_twin_run_by_seed():
  # run_curve(..., random_twin=True) returns 2S seeds: returns [2S][C+1], chunk fields [C][2S].
  from common import split_twin

  res = {"returns": [[0, 1], [0, 2], [0, 3], [0, 4]], "train_episode_return": [[1, 2, 3, 4]],
         "heldout_accuracy": [[0.5, 0.6, 0.7, 0.8]], "labels": [0, 8], "wall_s": 3.0}
  scheme, twin = split_twin(res)
  assert scheme["returns"] == [[0, 1], [0, 2]] and twin["returns"] == [[0, 3], [0, 4]]
  assert scheme["train_episode_return"] == [[1, 2]] and twin["train_episode_return"] == [[3, 4]]
  assert scheme["heldout_accuracy"] == [[0.5, 0.6]] and twin["heldout_accuracy"] == [[0.7, 0.8]]
  assert scheme["labels"] == twin["labels"] == [0, 8] and "return_correlation" not in twin
  assert res["returns"] == [[0, 1], [0, 2], [0, 3], [0, 4]]          # the input is unchanged


def test_table_shows_the_rounds_asked_for_and_names_a_bad_one():
  base = np.random.default_rng(2).uniform(0.6, 0.9, (5, 3))
  result = _result({"random": _run(base, 0.0), "better": _run(base, 0.05, noise=0.002)})
  # Labels 10, 20, 30 are rounds 1-3; rounds 2 and 3 give the columns 20 and 30 only.
  table = offline_active.summarise(result, ref="random", rounds=[3, 2])
  heads = [line for line in table.splitlines() if line.startswith("| rule |")]
  assert heads and all(line == "| rule | 20 | 30 |" for line in heads)
  rows = [line for line in table.splitlines() if line.startswith("| better - random")]
  assert rows and all(row.count("*") == 2 for row in rows)
  # The default spreads up to ten columns over the run: all three here, ten of twenty rounds
  # (round(19 k / 9) for k = 0..9) on the presets' runs.
  default = offline_active.summarise(result, ref="random")
  assert next(line for line in default.splitlines() if line.startswith("| rule |")) == (
      "| rule | 10 | 20 | 30 |")
  np.testing.assert_array_equal(offline_active.table_columns(20),
                                [0, 2, 4, 6, 8, 11, 13, 15, 17, 19])
  with pytest.raises(SystemExit, match="--rounds 4: the run has rounds 1..3"):
    offline_active.summarise(result, ref="random", rounds=[1, 4])
