"""Which pairs a point_nav run asked about: the labels in its buffer D, in the order they came.

Loads the newest checkpoint of one or more ``python -m infomax.run --env point_nav --out DIR``
runs and prints, for each quarter of the label budget (the labels in arrival order), what the
chosen pairs looked like in true-reward terms:

- gap: the median |R(sigma^1) - R(sigma^2)| of the true segment returns, R = -sum_t ||s_t - g||
  over the segment's positions (the reward of the state the reward model sees; the env's reward
  uses the state after the step);
- dist: the median distance of the pairs' segments from the goal, mean over their steps;
- uniq: distinct segments among the quarter's 2n segments, as a fraction;
- agree: how often the run's posterior-mean reward r_hat, at the end, orders the pair as the
  true return does.

Usage:
  python experiments/label_diagnostics.py runs/pn_bald_ens runs/pn_random_ens
"""

from __future__ import annotations

import argparse


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("out", nargs="+", help="point_nav runs' --out folders")
  a = ap.parse_args()

  import jax
  import jax.numpy as jnp
  import numpy as np

  from common import restore_cli_run

  for out in a.out:
    args, setup, step, states = restore_cli_run(out, "point_nav")
    program = setup.program
    goal = np.asarray(setup.env.unwrapped.goal)
    print(f"{out}: --query {args.query}, reward model {setup.reward.model}, cycle {step}")
    print("  seed  labels     gap   dist   uniq  agree")
    for s in range(args.seeds):
      state = jax.tree.map(lambda x: x[s], states)
      n = min(int(state.labels.count), state.labels.valid.shape[0])
      seg1, seg2 = (np.asarray(x[:n]) for x in (state.labels.seg1, state.labels.seg2))
      true = [-np.linalg.norm(g[..., :2] - goal, axis=-1).sum(-1) for g in (seg1, seg2)]
      dist = [np.linalg.norm(g[..., :2] - goal, axis=-1).mean(-1) for g in (seg1, seg2)]
      pred = [np.asarray(program.reward_model.mean(state.reward.params, jnp.asarray(g))).sum(-1)
              for g in (seg1, seg2)]
      for lo, hi in zip(np.linspace(0, n, 5).astype(int)[:-1], np.linspace(0, n, 5).astype(int)[1:]):
        part = slice(lo, hi)
        gap = np.abs(true[0][part] - true[1][part])
        both = np.concatenate([seg1[part], seg2[part]]).reshape(2 * (hi - lo), -1)
        uniq = len(np.unique(both, axis=0)) / len(both)
        agree = np.mean((pred[0][part] > pred[1][part]) == (true[0][part] > true[1][part]))
        d = np.concatenate([dist[0][part], dist[1][part]])
        print(f"  {args.seed + s:4d}  {lo:3d}-{hi:3d}  {np.median(gap):6.2f}  {np.median(d):5.2f}  "
              f"{uniq:5.2f}  {agree:5.2f}")


if __name__ == "__main__":
  main()
