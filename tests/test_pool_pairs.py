"""experiments/pool_pairs.py: pooling per-seed differences over folders, on results by hand."""

import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))

import pool_pairs  # noqa: E402


def _folder(path, rule_finals, base_finals, labels=(0, 50), seed=0, complete=True):
  # Column 0 before any label (every seed 0), then the budgets (each seed's one value).
  def run(finals):
    return {"labels": list(labels), "seed": seed, "seed_runs": [[seed, len(finals)]],
            "returns": [[0.0] + [f] * (len(labels) - 1) for f in finals],
            "complete": complete}
  os.makedirs(path, exist_ok=True)
  with open(os.path.join(path, "fig2.json"), "w") as f:
    json.dump({"envs": {"hopper": {"schemes": {"bald@ens": run(rule_finals),
                                               "random@ens": run(base_finals)}}}}, f)
  return str(path)


def test_pooled_differences_match_a_hand_computed_t_interval_and_exact_wilcoxon(tmp_path):
  a = _folder(tmp_path / "cpu", [11.0, 12.0, 13.0], [10.0, 10.0, 10.0])  # differences 1, 2, 3
  b = _folder(tmp_path / "gpu", [13.0, 14.0], [10.0, 10.0])              # differences 3, 4
  parts = [pool_pairs.folder_diffs(f, "hopper", "bald@ens", "random@ens") for f in (a, b)]
  r = pool_pairs.pool([d for _, d in parts], parts[0][0])
  # Differences 1, 2, 3, 3, 4: mean 2.6, sd sqrt(1.3), t(0.975, 4) = 2.776445.
  half = 2.776445 * np.sqrt(1.3) / np.sqrt(5.0)
  assert (r.labels, r.n) == ([50], 5)
  assert r.mean[0] == pytest.approx(2.6)
  assert (r.lo[0], r.hi[0]) == (pytest.approx(2.6 - half, abs=1e-5),
                                pytest.approx(2.6 + half, abs=1e-5))
  # Five positive differences: the exact two-sided signed-rank p is 2 / 2^5.
  assert r.wilcoxon_p[0] == pytest.approx(2 / 32)
  assert (r.ahead[0], r.behind[0]) == (5, 0)


def test_all_zero_differences_give_no_p_and_the_cli_writes_its_table(tmp_path, capsys):
  a = _folder(tmp_path / "a", [5.0, 6.0], [5.0, 6.0])
  b = _folder(tmp_path / "b", [7.0, 8.0], [7.0, 8.0])
  out = tmp_path / "out"
  assert pool_pairs.main([a, b, "--env", "hopper", "--pair", "bald@ens:random@ens",
                          "--out", str(out)]) == 0
  printed = capsys.readouterr().out
  assert "| pooled, mean (4 pairs) | +0.0 |" in printed and "| Wilcoxon p | - |" in printed
  saved = json.loads((out / "pool.json").read_text())
  assert saved["pooled"]["n"] == 4 and saved["pooled"]["ahead"] == [0]
  assert printed in (out / "pool.md").read_text()


def test_bad_input_names_the_value_and_what_is_there(tmp_path, capsys):
  a = _folder(tmp_path / "a", [1.0, 2.0], [1.0, 1.0])
  with pytest.raises(SystemExit):
    pool_pairs.main([a, "--env", "hopper", "--pair", "bald@ens:random"])
  assert "has no run 'random'; it has ['bald@ens', 'random@ens']" in capsys.readouterr().err
  with pytest.raises(SystemExit):
    pool_pairs.main([a, "--env", "hopper", "--pair", "bald@ens"])
  assert "want RULE:BASELINE" in capsys.readouterr().err
  b = _folder(tmp_path / "b", [1.0, 2.0], [1.0, 1.0], labels=(0, 40))
  with pytest.raises(SystemExit):
    pool_pairs.main([a, b, "--env", "hopper", "--pair", "bald@ens:random@ens"])
  assert "budgets [0, 40] differ" in capsys.readouterr().err


def test_modes_split_matches_counts_and_statistics_by_hand(tmp_path, capsys):
  rule = np.array([3000.0, 100.0, 3000.0, 110.0, 120.0])
  base = np.array([100.0, 3000.0, 3000.0, 100.0, 100.0])
  m = pool_pairs.modes(rule, base, 2000.0)
  # Pair 0 passes in the rule only, pair 1 in the baseline only, pair 2 in both.
  assert (m.rule_only, m.base_only, m.both, m.neither) == (1, 1, 1, 2)
  assert m.sign_p == pytest.approx(1.0)  # 1 of 2 discordant pairs
  # Differences 2900, -2900, 0, 10, 20: the discordant pairs hold 2 * 2900^2 of the squares.
  assert m.discordant_share == pytest.approx(2 * 2900.0 ** 2 / (2 * 2900.0 ** 2 + 100 + 400))
  # Neither: differences 10, 20; mean 15, sd sqrt(50), t(0.975, 1) = 12.7062; exact p 2 / 2^2.
  half = 12.7062047 * np.sqrt(50.0) / np.sqrt(2.0)
  assert m.neither_mean == pytest.approx(15.0)
  assert (m.neither_lo, m.neither_hi) == (pytest.approx(15 - half, abs=1e-4),
                                          pytest.approx(15 + half, abs=1e-4))
  assert m.neither_wilcoxon_p == pytest.approx(0.5)
  # The CLI pools the folders' last budget before splitting: 1 + 1 pairs pass in the rule only.
  a = _folder(tmp_path / "a", [3000.0, 110.0], [100.0, 100.0])
  b = _folder(tmp_path / "b", [3000.0, 120.0], [100.0, 100.0])
  out = tmp_path / "out"
  assert pool_pairs.main([a, b, "--env", "hopper", "--pair", "bald@ens:random@ens",
                          "--modes", "2000", "--out", str(out)]) == 0
  assert "| 2000 | 2 | 0 | 0.50 | 0 | 2 |" in capsys.readouterr().out
  saved = json.loads((out / "pool.json").read_text())
  assert saved["modes"][0]["rule_only"] == 2 and saved["modes"][0]["neither"] == 2


def test_reach_point_and_bootstrap_shares_match_the_resamples_by_hand(tmp_path, capsys):
  labels = [0, 50, 100]
  rule = np.array([[0.0, 10.0, 20.0], [0.0, 10.0, 20.0]])
  base = np.array([[0.0, 5.0, 10.0], [0.0, 5.0, 30.0]])
  r = pool_pairs.reach(labels, rule, base, draws=20_000)
  # Baseline's final mean 20: the rule's mean curve (0, 10, 20) reaches it at 100 labels.
  assert (r.target, r.labels, r.base_labels) == (20.0, 100, 100)
  # Resampling the two pairs: both first (target 10, reached at 50) 1/4, mixed (20, at 100)
  # 1/2, both second (30, never) 1/4.
  assert r.at_half == pytest.approx(0.25, abs=0.02)
  assert r.never == pytest.approx(0.25, abs=0.02)
  assert (r.lo, r.hi) == (50, None)
  # The differences are +5 at 50 labels in both pairs, +10 and -10 at 100: a draw is at or
  # above at every budget unless it takes the second pair twice (1/4; each pair once is a tie
  # at 100 labels, 0 >= 0).
  assert r.every_budget == pytest.approx(0.75, abs=0.02)
  # Identical pairs: every draw is the point.
  same = pool_pairs.reach(labels, rule, np.array([[0.0, 5.0, 10.0]] * 2), draws=100)
  assert (same.labels, same.lo, same.hi, same.at_half, same.never) == (50, 50, 50, 1.0, 0.0)
  assert same.every_budget == 1.0
  # A falling baseline (final mean 5 after 8 at 50 labels) first reaches its own final at 50.
  fall = pool_pairs.reach(labels, rule, np.array([[0.0, 8.0, 5.0]] * 2), draws=10)
  assert (fall.labels, fall.base_labels) == (50, 50)
  a = _folder(tmp_path / "a", [20.0, 20.0], [10.0, 30.0])  # one budget: reached at 50 of 50
  out = tmp_path / "out"
  assert pool_pairs.main([a, "--env", "hopper", "--pair", "bald@ens:random@ens", "--reach",
                          "--boot", "200", "--out", str(out)]) == 0
  assert "bald@ens reaches random@ens's final mean (20.0) at 50 of 50 labels" in (
      capsys.readouterr().out)
  saved = json.loads((out / "pool.json").read_text())
  assert saved["reach"]["labels"] == 50 and saved["reach"]["draws"] == 200
  assert "--reach --boot 200" in (out / "pool.md").read_text()
  with pytest.raises(SystemExit):
    pool_pairs.main([a, "--env", "hopper", "--pair", "bald@ens:random@ens", "--boot", "0"])
  assert "--boot 0: want at least 1 draw" in capsys.readouterr().err


def test_cut_short_folder_pools_at_the_budgets_it_reached(tmp_path, capsys):
  a = _folder(tmp_path / "a", [12.0, 13.0, 14.0], [10.0] * 3, labels=(0, 50, 100))  # d 2, 3, 4
  b = _folder(tmp_path / "b", [11.0, 10.0], [10.0] * 2, labels=(0, 50), complete=False)  # 1, 0
  parts = [pool_pairs.folder_diffs(f, "hopper", "bald@ens", "random@ens") for f in (a, b)]
  r = pool_pairs.pool([d for _, d in parts], parts[0][0])
  # 50 labels: differences 2, 3, 4, 1, 0 (mean 2); 100 labels: 2, 3, 4 only (mean 3).
  assert r.labels == [50, 100] and r.n == 5 and r.pairs.tolist() == [5, 3]
  assert r.mean.tolist() == pytest.approx([2.0, 3.0])
  half = 4.302653 * 1.0 / np.sqrt(3.0)  # t(0.975, 2), sd 1 of 2, 3, 4
  assert (r.lo[1], r.hi[1]) == (pytest.approx(3 - half, abs=1e-5), pytest.approx(3 + half, abs=1e-5))
  assert (r.ahead.tolist(), r.behind.tolist()) == ([4, 3], [0, 0])
  # Without the flag the CLI refuses, naming the folder and its last budget.
  with pytest.raises(SystemExit):
    pool_pairs.main([a, b, "--env", "hopper", "--pair", "bald@ens:random@ens"])
  assert f"{b}: its runs were cut short at 50 labels" in capsys.readouterr().err
  # With it: the pairs row, and the cut folder's rows padded to the header's columns; --reach
  # takes only the complete folder (rule final 13 >= baseline final 10 at 50 labels).
  assert pool_pairs.main([a, b, "--env", "hopper", "--pair", "bald@ens:random@ens", "--reach",
                          "--boot", "10", "--cut-short"]) == 0
  out = capsys.readouterr().out
  assert "| pooled, mean (3-5 pairs) | +2.0 | +3.0 |" in out and "| pairs | 5 | 3 |" in out
  assert f"| {b}, mean (2 pairs) | +0.5 | |" in out
  assert "random@ens's final mean (10.0) at 50 of 100 labels" in out
  # A complete folder of a shorter schedule is another schedule, not a cut run.
  c = _folder(tmp_path / "c", [11.0, 10.0], [10.0] * 2, labels=(0, 50))
  with pytest.raises(SystemExit):
    pool_pairs.main([a, c, "--env", "hopper", "--pair", "bald@ens:random@ens", "--cut-short"])
  assert "budgets [0, 50] differ from [0, 50, 100]" in capsys.readouterr().err
  # Every folder cut short: nothing for --reach to take.
  with pytest.raises(SystemExit):
    pool_pairs.main([b, "--env", "hopper", "--pair", "bald@ens:random@ens", "--reach"])
  assert "every folder here was cut short" in capsys.readouterr().err


def test_split_after_compares_two_groups_of_folders_by_welch_and_exact_mann_whitney(tmp_path,
                                                                                     capsys):
  from scipy import stats

  a = _folder(tmp_path / "gpu", [11.0, 12.0, 13.0], [10.0, 10.0, 10.0])  # differences 1, 2, 3
  b = _folder(tmp_path / "cpu", [14.0, 15.0], [10.0, 10.0])              # differences 4, 5
  out = tmp_path / "pool"
  assert pool_pairs.main(["--env", "hopper", "--pair", "bald@ens:random@ens", a, b,
                          "--split-after", "1", "--out", str(out)]) == 0
  g = json.load(open(out / "pool.json"))["split"]
  assert (g["n_a"], g["n_b"]) == ([3], [2])
  assert (g["mean_a"], g["mean_b"]) == ([pytest.approx(2.0)], [pytest.approx(4.5)])
  # Welch by hand: variances 1 and 0.5, se^2 = 1/3 + 0.5/2, t = -2.5 / se, and
  # Welch-Satterthwaite df = se^4 / ((1/3)^2 / 2 + 0.25^2 / 1).
  se2 = 1 / 3 + 0.25
  t, df = -2.5 / np.sqrt(se2), se2 ** 2 / ((1 / 3) ** 2 / 2 + 0.25 ** 2)
  assert g["welch_p"][0] == pytest.approx(2 * stats.t.sf(abs(t), df))
  # No difference of the first group exceeds one of the second: U = 0, and the exact
  # two-sided p is 2 / C(5, 2).
  assert g["mannwhitney_p"][0] == pytest.approx(0.2)
  assert "folder 1 against folder 2" in capsys.readouterr().out
  assert "--split-after 1" in open(out / "pool.md").read()
  with pytest.raises(SystemExit):
    pool_pairs.main(["--env", "hopper", "--pair", "bald@ens:random@ens", a, b,
                     "--split-after", "2"])
  assert "--split-after 2: want 1 to 1" in capsys.readouterr().err


def test_split_after_counts_a_cut_short_folder_at_the_budgets_it_reached(tmp_path):
  a = _folder(tmp_path / "a", [11.0, 12.0], [10.0, 10.0], labels=(0, 50, 80))
  b = _folder(tmp_path / "b", [13.0, 14.0], [10.0, 10.0], labels=(0, 50), complete=False)
  c = _folder(tmp_path / "c", [15.0, 15.0], [10.0, 11.0], labels=(0, 50, 80))
  parts = [pool_pairs.folder_diffs(f, "hopper", "bald@ens", "random@ens")[1] for f in (a, b, c)]
  g = pool_pairs.compare_groups(parts[:1], parts[1:], [0, 50, 80])
  # At 50 labels the second group is b's 3, 4 and c's 5, 4; at 80 c's only.
  assert list(g.n_b) == [4, 2] and list(g.n_a) == [2, 2]
  assert g.mean_b[0] == pytest.approx(4.0) and g.mean_b[1] == pytest.approx(4.5)


def test_a_gzipped_fig2_json_reads_as_the_plain_one_and_a_rewrite_stays_gzipped(tmp_path):
  import gzip

  import common

  plain = _folder(tmp_path / "plain", [11.0, 12.0], [10.0, 10.0])
  packed = tmp_path / "packed"
  packed.mkdir()
  text = (tmp_path / "plain" / "fig2.json").read_bytes()
  (packed / "fig2.json.gz").write_bytes(gzip.compress(text))
  assert common.stored(str(packed / "fig2.json")) == str(packed / "fig2.json.gz")
  assert common.stored(str(tmp_path / "none" / "fig2.json")) is None
  a = pool_pairs.folder_diffs(plain, "hopper", "bald@ens", "random@ens")
  b = pool_pairs.folder_diffs(str(packed), "hopper", "bald@ens", "random@ens")
  assert a[0] == b[0] and np.array_equal(a[1], b[1])
  # save_json keeps the form that is there: the gzipped copy is rewritten, no plain one appears.
  common.save_json(str(packed / "fig2.json"), {"envs": {}})
  assert sorted(p.name for p in packed.iterdir()) == ["fig2.json.gz"]
  first = (packed / "fig2.json.gz").read_bytes()
  common.save_json(str(packed / "fig2.json"), {"envs": {}})
  assert (packed / "fig2.json.gz").read_bytes() == first  # no time or name in its header
  assert common.load_json(str(packed / "fig2.json")) == {"envs": {}}
  with pytest.raises(FileNotFoundError, match="nor .*fig2.json.gz"):
    common.load_json(str(tmp_path / "none" / "fig2.json"))
