"""Which pairs a preference run asked about: the labels in its buffer D, in the order they came.

Loads the newest checkpoint of one or more ``python -m infomax.run --env ENV --out DIR`` runs (any
env; each folder's own) and prints, for each quarter of the label budget (the labels in arrival
order), what the chosen pairs looked like:

- ties: the share of the quarter's labels that are ties (the teacher saw equal true returns);
- uniq: distinct segments among the quarter's 2n segments, as a fraction;
- agree: how often the run's posterior-mean reward r_hat, at the end, orders the quarter's
  non-tie pairs as their labels do.

Then the mean of each column over the seeds, per quarter.

On point_nav, where a segment's true return is a function of its states, also:

- gap: the median |R(sigma^1) - R(sigma^2)| of the true segment returns, R = -sum_t ||s_t - g||
  over the segment's positions (the reward of the state the reward model sees; the env's reward
  uses the state after the step), and agree is against that return instead of the label;
- dist: the median distance of the pairs' segments from the goal, mean over their steps.

Usage:
  python experiments/label_diagnostics.py runs/pn_bald_ens runs/pn_random_ens
"""

from __future__ import annotations

import argparse
import json


def quarters(n: int):
  """The four arrival-order slices of n labels (the last ones may be empty when n < 4)."""
  import numpy as np

  edges = np.linspace(0, n, 5).astype(int)
  return [slice(lo, hi) for lo, hi in zip(edges[:-1], edges[1:])]


def label_shares(mu, pred1, pred2, part: slice) -> tuple[float, float]:
  """``(ties, agree)`` of the labels ``mu`` [n, 2] in ``part``: the share that are ties
  (0.5, 0.5), and how often ``pred1 > pred2`` (predicted segment returns, [n]) where the label
  prefers the left segment, over the non-tie labels (nan if there are none)."""
  import numpy as np

  m = np.asarray(mu)[part]
  tie = np.isclose(m[:, 0], 0.5)
  left = m[:, 0] > 0.5
  agree = np.mean((np.asarray(pred1)[part] > np.asarray(pred2)[part])[~tie] == left[~tie]) \
      if np.any(~tie) else float("nan")
  return float(np.mean(tie)) if len(m) else float("nan"), float(agree)


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("out", nargs="+", help="preference runs' --out folders")
  a = ap.parse_args()

  import jax
  import jax.numpy as jnp
  import numpy as np

  from common import restore_cli_run

  for out in a.out:
    with open(f"{out}/config.json") as f:
      env = json.load(f)["args"]["env"]
    args, setup, step, states = restore_cli_run(out, env)
    program = setup.program
    nav = env == "point_nav"
    goal = np.asarray(setup.env.unwrapped.goal) if nav else None
    print(f"{out}: {env}, --query {args.query}, reward model {setup.reward.model}, cycle {step}")
    print("  seed  labels   ties   uniq  agree" + ("     gap   dist" if nav else ""))
    rows = []  # per seed and quarter: (ties, uniq, agree)
    for s in range(args.seeds):
      state = jax.tree.map(lambda x: x[s], states)
      n = min(int(state.labels.count), state.labels.valid.shape[0])
      seg1, seg2 = (np.asarray(x[:n]) for x in (state.labels.seg1, state.labels.seg2))
      mu = np.asarray(state.labels.mu[:n])
      pred = [np.asarray(program.reward_model.mean(state.reward.params, jnp.asarray(g))).sum(-1)
              for g in (seg1, seg2)]
      if nav:
        true = [-np.linalg.norm(g[..., :2] - goal, axis=-1).sum(-1) for g in (seg1, seg2)]
        dist = [np.linalg.norm(g[..., :2] - goal, axis=-1).mean(-1) for g in (seg1, seg2)]
      for part in quarters(n):
        both = np.concatenate([seg1[part], seg2[part]]).reshape(2 * (part.stop - part.start), -1)
        uniq = len(np.unique(both, axis=0)) / max(len(both), 1)
        ties, agree = label_shares(mu, *pred, part)
        line = f"  {args.seed + s:4d}  {part.start:3d}-{part.stop:3d}  {ties:5.2f}  {uniq:5.2f}"
        if nav:
          agree = np.mean((pred[0][part] > pred[1][part]) == (true[0][part] > true[1][part]))
          gap = np.abs(true[0][part] - true[1][part])
          d = np.concatenate([dist[0][part], dist[1][part]])
          line += f"  {agree:5.2f}  {np.median(gap):6.2f}  {np.median(d):5.2f}"
        else:
          line += f"  {agree:5.2f}"
        rows.append((ties, uniq, agree))
        print(line)
    if rows:
      table = np.asarray(rows, np.float64).reshape(args.seeds, -1, 3)
      for q, (ties, uniq, agree) in enumerate(np.nanmean(table, axis=0)):
        print(f"  mean  quarter {q + 1}  {ties:5.2f}  {uniq:5.2f}  {agree:5.2f}")


if __name__ == "__main__":
  main()
