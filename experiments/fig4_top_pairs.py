"""The seed's Figure 4: the top-ranked candidate pairs on point_nav, drawn over the reward
mean/std, each with its estimated information gain in nats, from highest to lowest.

    python experiments/fig4_top_pairs.py [--labels 50] [--top 5] [--seed 0] [--out DIR]

One seed of the information-gain loop (the point_nav preset) runs until ``--labels`` labels are
in; then one rollout of the current policy is cut into the preset's m candidate segments, all
m (m - 1) / 2 pairs are scored by the information gain (the loop's own selector: expected
one-step KL, nats) and, for comparison, by BALD (the exact mutual information it approximates),
and the ``--top`` highest-scoring pairs are drawn, highest first, with the lowest-scoring pair as
a last row. Columns: sigma^1, sigma^2 (each over the reward mean), both over the reward mean and
over the reward std (the maps of ``fig3_reward_landscape.py``). Writes ``DIR/fig4.png`` and
``DIR/fig4.json`` (every pair's scores, the rank correlation of IG with BALD, and what the top t
pairs of one round look like: how many distinct segments they use).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402
from infomax.query import candidates as cand, label_model, make_query_selector  # noqa: E402
from infomax.rollout import collect  # noqa: E402


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--labels", type=int, default=50, help="labels before the ranking")
  p.add_argument("--top", type=int, default=5, help="pairs drawn, highest first")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--samples", type=int, default=32, help="posterior samples of the maps")
  p.add_argument("--query", nargs="*", default=[], metavar="KEY=VALUE",
                 help="QueryConfig overrides, e.g. chunk_size=1 on a CPU")
  p.add_argument("--reward", nargs="*", default=[], metavar="FIELD=VALUE",
                 help="RewardConfig overrides, e.g. model=laplace (the Bayesian last layer)")
  p.add_argument("--out", default="experiments/results/fig4")
  args = p.parse_args(argv)
  from fig2_labels_vs_return import parse_query

  os.makedirs(args.out, exist_ok=True)
  built = common.Built(common.RunSpec(env="point_nav", scheme="infogain",
                                      query=parse_query(args.query), reward=tuple(args.reward)))
  asked, cycles, state = common.snapshots_at_labels(built, args.seed, [args.labels],
                                                    "point_nav infogain")[args.labels]
  sel, q = built.program.selector, built.query
  k_roll, k_prop, k_score, k_map = jax.random.split(jax.random.PRNGKey(args.seed + 2000), 4)
  env_state = state.env
  _, data = jax.jit(lambda s, k: collect(built.env, lambda o, kk: built.optimizer.act(
      s.policy, o, kk), env_state, k, built.rl.unroll_length))(state, k_roll)
  cands = jax.jit(sel.propose)(data, k_prop)
  params, psi = state.reward.params, state.label_model
  pairs = cand.gather_pairs(cands.segments.features, cands.pairs)
  ig = np.asarray(jax.jit(sel.score)(params, psi, pairs, k_score))
  # BALD with the same posterior draws (the BNN's samples, the last layer's heads).
  bald_sel = make_query_selector(dataclasses.replace(q, scheme="bald", power_beta=None),
                                 built.reward)
  mi = np.asarray(jax.jit(bald_sel.score)(params, psi, pairs, k_score))
  # Predicted outcome probabilities under the posterior mean, and the true returns.
  mean_return = lambda seg: built.program.reward_model.mean(params, seg).sum(-1)
  diffs = jax.jit(lambda pr: mean_return(pr[:, 0]) - mean_return(pr[:, 1]))(pairs)
  probs = np.exp(np.asarray(label_model.outcome_log_probs(diffs, psi.log_tie)))
  true_ret = np.asarray(cands.segments.true_reward.sum(-1))
  idx = np.asarray(cands.pairs)
  order = np.argsort(-ig, kind="stable")
  rank_ig = np.empty_like(order)
  rank_ig[order] = np.arange(len(order))
  rank_mi = np.empty_like(order)
  rank_mi[np.argsort(-mi, kind="stable")] = np.arange(len(order))
  spearman = float(np.corrcoef(rank_ig, rank_mi)[0, 1])
  top_t = int(built.per_round.max())
  top_segments = len(set(idx[order[:top_t]].ravel().tolist()))
  abs_gap = np.abs(true_ret[idx[:, 0]] - true_ret[idx[:, 1]])
  common.log(f"{asked} labels after {cycles} cycles: {len(ig)} pairs, IG top {ig[order[0]]:.4g} "
             f"nats, median {np.median(ig):.3g}; Spearman(IG, BALD) {spearman:.3f}; the top "
             f"{top_t} pairs use {top_segments} distinct segments of {2 * top_t}")

  coords, x = common.grid_inputs(built.env)
  n = len(coords)
  mean, std = common.landscape(built.program.reward_model, params, x, k_map, args.samples)
  mean, std = mean.reshape(n, n), std.reshape(n, n)
  goal = np.asarray(built.env.unwrapped.goal)
  seg_xy = np.asarray(cands.segments.features[..., :2])  # [m, T, 2]
  rows = [int(i) for i in order[:args.top]] + [int(order[-1])]
  record = {"labels": asked, "cycles": cycles, "num_pairs": len(ig), "spearman_ig_bald": spearman,
            "top_t": top_t, "distinct_segments_in_top_t": top_segments,
            "ig_quantiles": np.quantile(ig, [0, 0.5, 0.9, 0.99, 1]).tolist(),
            "corr_ig_abs_true_gap": float(np.corrcoef(ig, abs_gap)[0, 1]),
            "pairs": [{"rank": int(rank_ig[i]) + 1, "segments": idx[i].tolist(),
                       "info_gain_nats": float(ig[i]), "bald_nats": float(mi[i]),
                       "bald_rank": int(rank_mi[i]) + 1, "p_left": probs[i].tolist(),
                       "true_returns": true_ret[idx[i]].tolist()} for i in rows],
            "all_info_gain": ig.round(8).tolist(), "all_bald": mi.round(8).tolist(),
            "config": built.record(), "versions": common.versions(),
            "command": common.command_line()}
  common.save_json(os.path.join(args.out, "fig4.json"), record)
  plt = common.plt()
  if plt is None:
    common.log("no matplotlib: wrote fig4.json only")
    return 0
  half = coords[-1]
  fig, axes = plt.subplots(len(rows), 4, figsize=(12, 2.9 * len(rows)), squeeze=False)
  ext = (-half, half, -half, half)
  for r, i in enumerate(rows):
    a, b = idx[i]
    paths = ((seg_xy[a], "C0", "$\\sigma^1$"), (seg_xy[b], "C1", "$\\sigma^2$"))
    panels = ((mean, [paths[0]], "viridis", "$\\sigma^1$ over reward mean"),
              (mean, [paths[1]], "viridis", "$\\sigma^2$ over reward mean"),
              (mean, paths, "viridis", "both, reward mean"),
              (std, paths, "magma", "both, reward std"))
    for c, (img, ps, cmap, name) in enumerate(panels):
      ax = axes[r][c]
      ax.imshow(img, origin="lower", extent=ext, cmap=cmap)
      ax.plot(*goal, marker="*", color="red", ms=10, mec="white")
      for xy, color, lab in ps:
        ax.plot(xy[:, 0], xy[:, 1], color=color, lw=2)
        ax.plot(xy[0, 0], xy[0, 1], "o", color=color, ms=3)
      ax.set_xticks([]), ax.set_yticks([])
      ax.set_title(name, fontsize=8)
    label = "lowest of all" if r == len(rows) - 1 else f"rank {r + 1}"
    axes[r][0].set_ylabel(f"{label}\nIG {ig[i]:.3g} nats\nBALD {mi[i]:.3g}", fontsize=8)
    axes[r][1].set_title(f"$\\sigma^2$ over reward mean; P($\\sigma^1\\succ\\sigma^2$)="
                         f"{probs[i, 0]:.2f}, true R {true_ret[a]:.1f} vs {true_ret[b]:.1f}",
                         fontsize=8)
  fig.suptitle(f"point_nav: candidate pairs ranked by information gain after {asked} labels "
               f"({len(ig)} pairs; Spearman with BALD {spearman:.2f})", fontsize=10)
  fig.tight_layout(rect=(0, 0, 1, 0.985))
  fig.savefig(os.path.join(args.out, "fig4.png"), dpi=100)
  plt.close(fig)
  common.log(f"wrote {args.out}/fig4.png and fig4.json")
  return 0


if __name__ == "__main__":
  sys.exit(main())
