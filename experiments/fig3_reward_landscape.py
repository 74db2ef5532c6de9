"""The seed's Figure 3: the learned reward landscape on point_nav after increasing numbers of labels.

    python experiments/fig3_reward_landscape.py [--labels 0 25 50 100 200] [--scheme infogain]
        [--seed 0] [--out DIR]

One seed of the preference loop (the point_nav preset: BNN reward, PPO, synthetic oracle) runs a
labelling period at a time; at the first round boundary where the labels asked reach each count,
the posterior is drawn over a 61 x 61 grid of the box (action 0): 32 samples theta_s ~ q, each
sample's reward map normalised to mean 0 and std 1 over the grid (the seed's normalisation, "to
consolidate the different reward scales"), then the mean (top row) and std (bottom row) over
samples. The goal is the red star; the white line is the policy's mode from the start at that
point. The JSON also records the map's peak and how much of the posterior-mean reward's variance
over positions x actions comes from the action (the reward model sees (o, a)). Writes ``DIR/fig3.png`` and ``DIR/fig3.json`` (the maps and the true-distance correlation).
"""

from __future__ import annotations

import argparse
import os
import sys

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--labels", type=int, nargs="+", default=[0, 25, 50, 100, 200])
  p.add_argument("--scheme", default="infogain", choices=("infogain", "bald", "random"))
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--samples", type=int, default=32, help="posterior samples per map")
  p.add_argument("--query", nargs="*", default=[], metavar="KEY=VALUE",
                 help="QueryConfig overrides, e.g. chunk_size=1 on a CPU")
  p.add_argument("--reward", nargs="*", default=[], metavar="FIELD=VALUE",
                 help="RewardConfig overrides, e.g. model=laplace (the Bayesian last layer)")
  p.add_argument("--out", default="experiments/results/fig3")
  args = p.parse_args(argv)
  from fig2_labels_vs_return import parse_query

  os.makedirs(args.out, exist_ok=True)
  scale = max(1.0, max(args.labels) / common.preset("point_nav").loop.label_budget)
  spec = common.RunSpec(env="point_nav", scheme=args.scheme, scale=scale,
                        query=parse_query(args.query), reward=tuple(args.reward))
  built = common.Built(spec)
  common.log(f"point_nav {args.scheme}: {built.loop.label_budget} labels over "
             f"{len(built.per_round)} rounds, snapshots at {args.labels}")
  snaps = common.snapshots_at_labels(built, args.seed, args.labels, f"point_nav {args.scheme}")
  coords, x = common.grid_inputs(built.env)
  n = len(coords)
  goal = np.asarray(built.env.unwrapped.goal)
  true = -np.linalg.norm(np.asarray(x)[:, :2] - goal, axis=-1)
  key = jax.random.PRNGKey(args.seed + 1000)
  panels, record = [], {"labels": [], "cycles": [], "corr_mean_vs_true": [], "final_distance": [],
                        "peak": [], "action_variance_share": [],
                        "mean": [], "std": [], "grid": coords.tolist(), "goal": goal.tolist(),
                        "config": built.record(), "versions": common.versions(),
                        "command": common.command_line()}
  for target in sorted(snaps):
    asked, cycles, state = snaps[target]
    mean, std = common.landscape(built.program.reward_model, state.reward.params, x, key,
                                 args.samples)
    path = common.mode_path(built, state.policy, key)
    corr = float(np.corrcoef(mean, true)[0, 1])
    peak = np.asarray(x)[np.argmax(mean), :2]
    action_share = common.action_variance_share(built.program.reward_model, state.reward.params,
                                                built.env)
    panels.append((asked, cycles, mean.reshape(n, n), std.reshape(n, n), path, corr))
    for k, v in (("labels", asked), ("cycles", cycles), ("corr_mean_vs_true", corr),
                 ("final_distance", float(np.linalg.norm(path[-1] - goal))),
                 ("peak", peak.tolist()), ("action_variance_share", action_share),
                 ("mean", mean.reshape(n, n).round(3).tolist()),
                 ("std", std.reshape(n, n).round(3).tolist())):
      record[k].append(v)
    common.log(f"{asked} labels: corr(mean, true reward) {corr:.2f}, mean std {std.mean():.3f}, "
               f"policy ends {np.linalg.norm(path[-1] - goal):.2f} from the goal; mean peak at "
               f"{peak.round(2).tolist()}; share of r_hat's variance due to the action "
               f"{action_share:.2f}")
  common.save_json(os.path.join(args.out, "fig3.json"), record)
  plt = common.plt()
  if plt is None:
    common.log("no matplotlib: wrote fig3.json only")
    return 0
  half = coords[-1]
  fig, axes = plt.subplots(2, len(panels), figsize=(3.2 * len(panels), 6.2), squeeze=False)
  vmax_std = max(pp[3].max() for pp in panels)
  for col, (asked, cycles, mean, std, path, corr) in enumerate(panels):
    for row, (img, name, kw) in enumerate(((mean, "mean", {"cmap": "viridis"}),
                                           (std, "std", {"cmap": "magma", "vmin": 0,
                                                         "vmax": vmax_std}))):
      ax = axes[row][col]
      im = ax.imshow(img, origin="lower", extent=(-half, half, -half, half), **kw)
      ax.plot(*goal, marker="*", color="red", ms=12, mec="white")
      ax.plot(path[:, 0], path[:, 1], color="white", lw=1.2)
      ax.set_xticks([]), ax.set_yticks([])
      fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
      if row == 0:
        ax.set_title(f"{asked} labels (cycle {cycles})\nmean, corr w/ true {corr:.2f}", fontsize=9)
      else:
        ax.set_title("std over posterior samples", fontsize=9)
  fig.suptitle(f"point_nav learned reward ({args.scheme} queries, seed {args.seed}); each sample "
               f"normalised to mean 0, std 1 over the box", fontsize=10)
  fig.tight_layout()
  fig.savefig(os.path.join(args.out, "fig3.png"), dpi=110)
  plt.close(fig)
  common.log(f"wrote {args.out}/fig3.png and fig3.json")
  return 0


if __name__ == "__main__":
  sys.exit(main())
