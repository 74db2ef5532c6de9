"""Which candidates the exploration branch adds on point_nav, and how each scheme scores them.

Runs the point_nav preset with the branch (``LoopConfig.explore_fraction``, default 0.5) and
information gain, for one seed, up to the given labelling rounds. At each of those rounds it
draws the round's candidates afresh ``--redraws`` times from the loop's state (a policy rollout
and a branch from its end states, as the loop does), scores every candidate pair, and prints one
JSON line per draw:

- ``branch_share_candidates``: the share of the candidate segments cut from the branch;
- ``pair_share`` / ``top_share``: the share of all pairs, and of the round's top t by score,
  with 0, 1 and 2 branch segments; ``branch_share_top_segments`` the branch's share of the top
  pairs' segments;
- ``mean_score``: the mean information gain (nats) of the pairs with 0, 1 and 2 branch segments;
- ``sd_return``: the posterior std of a segment's predicted return (64 draws), policy segments
  then branch segments; ``absx``: their mean distance from the start (the box's centre);
  ``disp``: their displacement from first to last step.

Usage:
  python experiments/branch_diagnostics.py --rounds 4 10 20 [--reward model=laplace]
      [--loop explore_lead=25] [--seed 0] [--json out.json]
"""

from __future__ import annotations

import argparse
import json


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("--rounds", type=int, nargs="+", default=[4, 10, 20],
                  help="labelling rounds to look at (0-based; default: %(default)s)")
  ap.add_argument("--seed", type=int, default=0)
  ap.add_argument("--redraws", type=int, default=4, help="candidate draws a round")
  ap.add_argument("--reward", nargs="*", default=[], metavar="FIELD=VALUE",
                  help="RewardConfig overrides, e.g. model=laplace")
  ap.add_argument("--loop", nargs="*", default=[], metavar="FIELD=VALUE",
                  help="LoopConfig overrides after explore_fraction=0.5, e.g. explore_lead=25")
  ap.add_argument("--json", help="also write the lines as one JSON list here")
  a = ap.parse_args()

  import jax
  import numpy as np

  import common
  from infomax import collect
  from infomax.loop import explore_branch, reward_view

  spec = common.RunSpec(env="point_nav", scheme="infogain", eval_points=10,
                        loop=("explore_fraction=0.5", *a.loop), reward=tuple(a.reward),
                        query={"chunk_size": 1})
  built = common.Built(spec)
  cycle, rl, loop, env = built.program, built.rl, built.loop, built.env
  if max(a.rounds) >= len(built.per_round):
    raise SystemExit(f"--rounds {max(a.rounds)} is invalid; allowed: below "
                     f"{len(built.per_round)} (the preset's labelling rounds)")
  state = cycle.init(jax.random.PRNGKey(a.seed))
  run = jax.jit(cycle.run)
  key = jax.random.PRNGKey(1000 + a.seed)
  done, out = 0, []

  for r in sorted(a.rounds):
    todo = r * loop.label_every - done          # the cycles before round r's cycle
    if todo > 0:
      key, k_run = jax.random.split(key)
      state, _ = run(state, jax.random.split(k_run, todo))
      done += todo
    policy = lambda o, k: cycle.optimizer.act(state.policy, o, k)  # noqa: E731
    for rep in range(a.redraws):
      key, k_roll, k_branch, k_prop, k_score, k_pred = jax.random.split(key, 6)
      end, data = collect(env, policy, state.env, k_roll, rl.unroll_length)
      both = explore_branch(env, policy, loop, end, data, k_branch)   # as the loop does
      cand = cycle.selector.propose(reward_view(both, state.feature_norm, built.reward), k_prop)
      seg, pairs = cand.segments, np.asarray(cand.pairs)
      scores = np.asarray(cycle.selector.score_segments(state.reward.params, state.label_model,
                                                        seg.features, cand.pairs, k_score))
      branch = np.asarray(seg.env >= rl.num_envs)
      kind = branch[pairs].sum(1)
      t = int(built.per_round[r])
      top = np.argsort(-scores)[:t]
      returns = np.asarray(cycle.reward_model.predict(state.reward.params, seg.features, k_pred,
                                                      64)).sum(-1)            # [64, m]
      sd = returns.std(0)
      pos = np.asarray(seg.features)[..., :2]
      absx = np.linalg.norm(pos, axis=-1).mean(-1)
      disp = np.linalg.norm(pos[:, -1] - pos[:, 0], axis=-1)
      split = lambda v: [float(v[~branch].mean()), float(v[branch].mean())]  # noqa: E731
      rec = {"round": r, "redraw": rep, "labels": int(state.labels.count), "t": t,
             "branch_share_candidates": float(branch.mean()),
             "branch_share_top_segments": float(branch[pairs[top]].mean()),
             "pair_share": [float((kind == c).mean()) for c in range(3)],
             "top_share": [float((kind[top] == c).mean()) for c in range(3)],
             "mean_score": [float(scores[kind == c].mean()) if (kind == c).any() else None
                            for c in range(3)],
             "sd_return": split(sd), "absx": split(absx), "disp": split(disp)}
      out.append(rec)
      print(json.dumps(rec), flush=True)
  if a.json:
    with open(a.json, "w") as f:
      json.dump({"spec": {"reward": a.reward, "loop": a.loop, "seed": a.seed}, "rounds": out}, f,
                indent=1)


if __name__ == "__main__":
  main()
