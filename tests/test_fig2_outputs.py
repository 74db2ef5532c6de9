"""experiments/fig2_labels_vs_return.py's goal checks and drawings, on results written by hand."""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))

import fig2_labels_vs_return as fig2  # noqa: E402


def _run(finals, seed=0):
  # Checkpoint 0 before any label (every seed 0), then one budget of 50 labels.
  return {"labels": [0, 50], "returns": [[0.0, f] for f in finals], "seed": seed,
          "complete": True}


def _results():
  return {"envs": {"point_nav": {"schemes": {
      "random": _run([10.0, 11.0, 12.0]),
      "infogain": _run([12.0, 14.0, 16.0]),          # per-seed differences 2, 3, 4
      "infogain@x": _run([12.0, 14.0, 16.0], seed=5)}}}}  # other seeds: Welch only


def test_goal_checks_pair_by_seed_and_count_by_hand():
  goal = fig2.env_summary(_results()["envs"]["point_nav"])["goal"]
  assert sorted(goal) == ["infogain", "infogain@x"]
  g = goal["infogain"]
  assert g["diff"][1] == pytest.approx(3.0)
  # Paired: mean 3, sd 1 over 3 seeds, t(0.975, 2) = 4.303: 3 -/+ 4.303 / sqrt(3).
  half = 4.302653 / np.sqrt(3.0)
  assert g["paired_lo"][1] == pytest.approx(3.0 - half, abs=1e-4)
  assert g["paired_hi"][1] == pytest.approx(3.0 + half, abs=1e-4)
  assert (g["paired_better"], g["paired_worse"], g["ig_mean_ge_random"]) == (1, 0, 1)
  # Welch's interval is wider here (the seeds' spread, sd 1 and 2, is not taken out).
  assert g["diff_lo"][1] < g["paired_lo"][1]
  assert "paired_lo" not in goal["infogain@x"]
  # infogain's mean (14) passes random's final mean (11) at the one budget: 50 of 50 labels.
  assert g["labels_ig_to_random_final"] == 50 and not g["half_budget_holds"]


def test_outputs_draw_the_difference_figure_only_where_a_pair_exists(tmp_path):
  pytest.importorskip("matplotlib")
  fig2.write_outputs(_results(), str(tmp_path))
  assert (tmp_path / "fig2.png").stat().st_size > 0
  assert (tmp_path / "fig2_diff.png").stat().st_size > 0
  assert "| point_nav | infogain vs random | 1/1 |" in (tmp_path / "table.md").read_text()
  only_random = {"envs": {"point_nav": {"schemes": {"random": _run([1.0, 2.0])}}}}
  assert not fig2.plot_diff(only_random, str(tmp_path / "none.png"))
  assert not (tmp_path / "none.png").exists()


def test_ceilings_come_from_the_first_folder_with_one_and_must_match_the_sizes(tmp_path):
  import json

  def sized(run, cycles=100, steps=5120):
    return {**run, "config": {"cycles": cycles, "steps_per_cycle": steps}}

  results = {"envs": {"hopper": {"schemes": {"random": sized(_run([1.0, 2.0]))}},
                      "reacher": {"schemes": {"random": sized(_run([1.0, 2.0]))},
                                  "ppo": sized(_run([7.0, 7.0]))}}}
  for name, ppo in [("a", None), ("b", sized(_run([9.0, 9.0]))), ("c", sized(_run([5.0, 5.0])))]:
    envs = {"hopper": {"schemes": {}, **({"ppo": ppo} if ppo else {})},
            "reacher": {"ppo": sized(_run([0.0, 0.0]))}}
    (tmp_path / name).mkdir()
    (tmp_path / name / "fig2.json").write_text(json.dumps({"envs": envs}))
  folders = [str(tmp_path / n) for n in "abc"]
  assert fig2.add_ceilings(results, folders) == ["hopper"]
  assert results["envs"]["hopper"]["ppo"]["returns"][0][1] == 9.0     # b's, the first with one
  assert results["envs"]["hopper"]["ppo"]["from"] == folders[1]
  assert results["envs"]["reacher"]["ppo"]["returns"][0][1] == 7.0    # its own is kept
  other = {"envs": {"hopper": {"schemes": {"random": sized(_run([1.0, 2.0]), cycles=50)}}}}
  with pytest.raises(SystemExit, match="hopper's PPO ran 100 cycles of 5120 env steps, random 50"):
    fig2.add_ceilings(other, folders)
  with pytest.raises(SystemExit, match="no fig2.json"):
    fig2.add_ceilings(other, [str(tmp_path / "missing")])


def test_goal_pairs_compare_each_information_rule_with_random_on_its_own_reward_model():
  import common

  names = ["random", "infogain", "bald", "ensemble", "infogain@pow", "random@ens", "bald@ens",
           "epig@ens+pow", "bald@lap"]
  assert common.goal_pairs(dict.fromkeys(names)) == [
      ("infogain", "random"), ("bald", "random"), ("ensemble", "random@ens"),
      ("infogain@pow", "random"), ("bald@ens", "random@ens"), ("epig@ens+pow", "random@ens")]
  # the ensemble's rule against random queries on its own model, never on the BNN's
  assert common.goal_pairs(dict.fromkeys(["random", "ensemble", "ensemble@x", "random@ens+x"])) \
      == [("ensemble@x", "random@ens+x")]


def test_plain_bald_is_compared_with_its_own_twin_where_one_is_kept():
  import common

  assert common.goal_pairs(dict.fromkeys(["random", "infogain", "random@bald", "bald"])) == [
      ("infogain", "random"), ("bald", "random@bald")]


def test_with_random_names_the_ensemble_twin_after_its_reward_model(tmp_path):
  import common

  assert common.twin_name("infogain", None) == "random"
  assert common.twin_name("bald", "pow") == "random@pow"
  assert common.twin_name("ensemble", None) == "random@ens"
  assert common.twin_name("ensemble", "pow") == "random@ens+pow"
  with pytest.raises(SystemExit, match="one scheme other than random"):
    fig2.main(["--envs", "point_nav", "--schemes", "random", "--with-random", "--out",
               str(tmp_path)])


def test_merge_renames_and_drops_runs_per_env_or_everywhere(tmp_path):
  import json

  def folder(name, envs):
    (tmp_path / name).mkdir()
    (tmp_path / name / "fig2.json").write_text(json.dumps({"envs": envs}))
    return str(tmp_path / name)

  many = folder("many", {
      "hopper": {"schemes": {"random": _run([1.0, 1.0]), "infogain": _run([0.0, 0.0]),
                             "random@pow": _run([1.0, 2.0]), "infogain@pow": _run([2.0, 3.0])}},
      "point_nav": {"schemes": {"random": _run([5.0, 6.0]), "infogain": _run([7.0, 8.0])}}})
  bald = folder("bald", {"hopper": {"schemes": {"random": _run([4.0, 4.0]),
                                                "bald": _run([5.0, 6.0])}}})
  out = str(tmp_path / "all")
  assert fig2.main(["--replot", "--out", out, "--merge", many, "--merge-drop", "hopper:infogain",
                    "hopper:random", "--merge-rename", "random@pow=random",
                    "infogain@pow=infogain"]) == 0
  assert fig2.main(["--replot", "--out", out, "--merge", bald,
                    "--merge-rename", "random=random@bald"]) == 0
  envs = json.loads((tmp_path / "all" / "fig2.json").read_text())["envs"]
  hop = envs["hopper"]["schemes"]
  assert sorted(hop) == ["bald", "infogain", "random", "random@bald"]
  assert [r[1] for r in hop["infogain"]["returns"]] == [2.0, 3.0]     # was infogain@pow
  assert [r[1] for r in hop["random"]["returns"]] == [1.0, 2.0]       # was random@pow
  assert [r[1] for r in hop["random@bald"]["returns"]] == [4.0, 4.0]  # BALD's twin
  assert sorted(envs["point_nav"]["schemes"]) == ["infogain", "random"]  # untouched
  table = (tmp_path / "all" / "table.md").read_text()
  assert "| hopper | bald vs random@bald | 1/1 |" in table
  with pytest.raises(SystemExit, match="holds no such run; it holds: hopper:bald, hopper:random"):
    fig2.main(["--replot", "--out", out, "--merge", bald, "--merge-drop", "reacher:bald"])
  with pytest.raises(SystemExit, match="expected \\[ENV:\\]OLD=NEW"):
    fig2.main(["--replot", "--out", out, "--merge", bald, "--merge-rename", "random"])
  with pytest.raises(SystemExit, match="act on --merge's folders"):
    fig2.main(["--replot", "--out", out, "--merge-drop", "bald"])


def test_label_diagnostics_counts_ties_and_agreement_by_hand():
  import label_diagnostics as diag

  assert [(q.start, q.stop) for q in diag.quarters(8)] == [(0, 2), (2, 4), (4, 6), (6, 8)]
  mu = np.array([[1, 0], [0.5, 0.5], [0, 1], [0, 1]], np.float32)
  pred1 = np.array([2.0, 0.0, 1.0, 0.0])
  pred2 = np.array([1.0, 5.0, 3.0, 1.0])
  # one tie of four; of the three others r_hat orders all three as their labels
  assert diag.label_shares(mu, pred1, pred2, slice(0, 4)) == (0.25, 1.0)
  # the first pair alone, labelled left, predicted right: no agreement; only ties: no agreement
  assert diag.label_shares(mu, pred2, pred1, slice(0, 1)) == (0.0, 0.0)
  ties, agree = diag.label_shares(mu, pred1, pred2, slice(1, 2))
  assert ties == 1.0 and np.isnan(agree)


def test_merge_seeds_compares_what_ran_not_how_it_was_asked():
  def config(power_beta, spec_query, program="infogain's"):
    return {"spec": {"env": "hopper", "scheme": "infogain", "scale": 0.5, "query": spec_query,
                     "backend": "mjx"},
            "cycles": 100, "query": {"scheme": "infogain", "power_beta": power_beta},
            "program": program}
  run = {"cycles": [0, 10], "wall_s": 1.0}
  mine = {**_run([1.0, 2.0]), **run, "config": config(1.0, {"power_beta": 1.0}, "infogain@pow's")}
  theirs = {**_run([3.0], seed=2), **run, "config": config(1.0, {})}   # the preset's default
  merged = fig2.append_seeds(mine, theirs, "hopper infogain")
  assert [r[1] for r in merged["returns"]] == [1.0, 2.0, 3.0]
  assert merged["seed_runs"] == [[0, 2], [2, 1]]
  other_rule = {**theirs, "config": config(None, {})}
  with pytest.raises(SystemExit, match="settings differ"):
    fig2.append_seeds(mine, other_rule, "hopper infogain")
  # The random twin run beside another scheme: its spec names that scheme, its query is random.
  def twin(scheme):
    return {**_run([3.0], seed=2), **run, "config": {
        **config(1.0, {}), "query": {"scheme": "random", "power_beta": 1.0},
        "spec": {**config(1.0, {})["spec"], "scheme": scheme}}}

  beside_ensemble = {**twin("ensemble"), "seed": 0, "returns": [[0.0, 1.0], [0.0, 2.0]]}
  assert len(fig2.append_seeds(beside_ensemble, twin("bald"), "random@ens")["returns"]) == 3
  other_backend = {**theirs, "config": {**theirs["config"],
                                        "spec": {**theirs["config"]["spec"], "backend": "x"}}}
  with pytest.raises(SystemExit, match="settings differ"):
    fig2.append_seeds(mine, other_backend, "hopper infogain")
  # A run recorded before a config field existed ran with its default: the same settings as a
  # later run that records the default, not as one that records another value.
  def recorded(**query):
    return {**theirs, "config": {**theirs["config"], "query": {
        "scheme": "infogain", "power_beta": 1.0, **query}}}
  assert len(fig2.append_seeds(mine, recorded(random_share=0.0), "hopper")["returns"]) == 3
  with pytest.raises(SystemExit, match="settings differ"):
    fig2.append_seeds(mine, recorded(random_share=0.5), "hopper infogain")


def test_merge_seeds_joins_a_per_seed_field_both_runs_have_and_drops_one_only_one_has():
  conf = {"spec": {"env": "point_nav", "scheme": "bald"}, "query": {"scheme": "bald"}}
  run = {"cycles": [0, 10], "wall_s": 1.0, "config": conf}
  mine = {**_run([1.0, 2.0]), **run, "policy_reward_std": [[0.9, 1.1]],
          "train_episode_return": [[5.0, 6.0]]}
  theirs = {**_run([3.0], seed=2), **run, "policy_reward_std": [[1.4]],
            "train_episode_return": [[7.0]]}
  merged = fig2.append_seeds(mine, theirs, "point_nav bald")
  assert merged["policy_reward_std"] == [[0.9, 1.1, 1.4]]
  assert merged["train_episode_return"] == [[5.0, 6.0, 7.0]]
  older = {k: v for k, v in theirs.items() if k != "policy_reward_std"}  # written before it
  merged = fig2.append_seeds(mine, older, "point_nav bald")
  assert "policy_reward_std" not in merged and len(merged["returns"]) == 3
  assert mine["policy_reward_std"] == [[0.9, 1.1]]                       # the input is unchanged
