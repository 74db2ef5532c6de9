"""How information gain and BALD rank the same candidate pairs, on any env (issue 8's "why").

    python experiments/compare_rankings.py --env hopper --labels 75 175 292 --scale 0.5 \
        --num-envs 64 --query chunk_size=1 [--seed 0] [--out DIR]

One seed of the information-gain loop (the env's preset, sized as ``fig2_labels_vs_return.py``
sizes it) runs until each ``--labels`` count is in. At each snapshot one rollout of the current
policy is cut into the preset's m candidate segments exactly as the loop's labelling round cuts
them (the reward model's view of the rollout: its input normalisation, hidden observations and
action masking), and all m (m - 1) / 2 pairs are scored by the expected one-step KL (infogain,
the loop's own selector) and by BALD (the mutual information I(mu; theta)), with the same key,
hence the same posterior samples. Printed per snapshot, and written to ``DIR/rankings.json``:

- Spearman(IG, BALD) over all pairs, and how many of each scheme's top t pairs the other shares;
- each score's Spearman correlation with pair features: the true return gap |R1 - R2|, the
  posterior spread of the predicted return difference std_s(d_s), |E_s d_s| (how decided the
  model is), and the mean input norm ||x|| of the two segments (a mean-field ReLU network's
  spread grows with it);
- for each scheme's top t: the median of those features, how often the posterior mean already
  orders the pair as the true return does, the distinct segments, and the chosen segments'
  mean true return as a quantile of the m candidates' (is the batch about good behaviour?).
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
from infomax.loop import reward_view  # noqa: E402
from infomax.query import make_query_selector  # noqa: E402
from infomax.rollout import collect  # noqa: E402


def _rank(v: np.ndarray) -> np.ndarray:
  return np.argsort(np.argsort(v, kind="stable"), kind="stable").astype(float)


def spearman(a: np.ndarray, b: np.ndarray) -> float:
  """Rank correlation (ties broken by order; the scores here are continuous)."""
  return float(np.corrcoef(_rank(np.asarray(a)), _rank(np.asarray(b)))[0, 1])


def pair_features(reward_model, params, features, true_return, idx, key, num_samples):
  """Per pair: true gap, std_s(d_s), |mean_s d_s|, mean input norm, mean-orders-right."""
  r = np.asarray(reward_model.predict(params, features, key, num_samples).sum(-1))   # [S, m]
  d = r[:, idx[:, 0]] - r[:, idx[:, 1]]                                             # [S, N]
  r_mean = np.asarray(reward_model.mean(params, features).sum(-1))                  # [m]
  norm = np.asarray(jnp.linalg.norm(features, axis=-1).mean(-1))                    # [m]
  gap = true_return[idx[:, 0]] - true_return[idx[:, 1]]
  pred_gap = r_mean[idx[:, 0]] - r_mean[idx[:, 1]]
  return {"true_gap": np.abs(gap), "d_std": d.std(0), "d_abs_mean": np.abs(d.mean(0)),
          "input_norm": 0.5 * (norm[idx[:, 0]] + norm[idx[:, 1]]),
          "mean_orders_right": (np.sign(pred_gap) == np.sign(gap)).astype(float)}


def compare(ig: np.ndarray, mi: np.ndarray, feats: dict, true_return: np.ndarray,
            idx: np.ndarray, top_t: int) -> dict:
  """The comparison record of one snapshot (see the module docstring)."""
  top = {"infogain": np.argsort(-ig, kind="stable")[:top_t],
         "bald": np.argsort(-mi, kind="stable")[:top_t]}
  quantile = _rank(true_return) / max(len(true_return) - 1, 1)    # 0 worst .. 1 best segment
  out = {"num_pairs": int(len(ig)), "top_t": int(top_t), "spearman_ig_bald": spearman(ig, mi),
         "shared_top_t": int(len(set(top["infogain"].tolist()) & set(top["bald"].tolist()))),
         "spearman_with": {}, "top": {}}
  for name, score in (("infogain", ig), ("bald", mi)):
    out["spearman_with"][name] = {k: spearman(score, v) for k, v in feats.items()
                                  if k != "mean_orders_right"}
    sel = top[name]
    segs = idx[sel].ravel()
    out["top"][name] = {
        **{f"median_{k}": float(np.median(v[sel])) for k, v in feats.items()
           if k != "mean_orders_right"},
        "mean_orders_right": float(feats["mean_orders_right"][sel].mean()),
        "distinct_segments": int(len(set(segs.tolist()))),
        "segment_return_quantile": float(quantile[segs].mean())}
  out["all_pairs"] = {f"median_{k}": float(np.median(v)) for k, v in feats.items()
                      if k != "mean_orders_right"}
  out["all_pairs"]["mean_orders_right"] = float(feats["mean_orders_right"].mean())
  return out


def _print(rec: dict) -> None:
  common.log(f"  {rec['num_pairs']} pairs: Spearman(IG, BALD) {rec['spearman_ig_bald']:.3f}; "
             f"top {rec['top_t']} shared {rec['shared_top_t']}")
  keys = list(rec["spearman_with"]["infogain"])
  common.log("  Spearman with     " + "  ".join(f"{k:>11s}" for k in keys))
  for name in ("infogain", "bald"):
    common.log(f"  {name:15s}  " + "  ".join(f"{rec['spearman_with'][name][k]:11.3f}"
                                            for k in keys))
  cols = [f"median_{k}" for k in keys] + ["mean_orders_right", "distinct_segments",
                                          "segment_return_quantile"]
  common.log("  top t / all      " + "  ".join(f"{c.replace('median_', ''):>11.11s}" for c in cols))
  for name, row in (("infogain", rec["top"]["infogain"]), ("bald", rec["top"]["bald"]),
                    ("all pairs", rec["all_pairs"])):
    common.log(f"  {name:15s}  " + "  ".join(
        f"{row[c]:11.3f}" if c in row else f"{'-':>11s}" for c in cols))


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--env", default="hopper", choices=["point_nav", "reacher", "pendulum", "hopper"])
  p.add_argument("--labels", type=int, nargs="+", default=[75, 175, 292],
                 help="label counts at which to compare the rankings")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--scale", type=float, default=1.0, help="as fig2_labels_vs_return.py's")
  p.add_argument("--num-envs", type=int, default=None)
  p.add_argument("--samples", type=int, default=32, help="posterior samples of the features")
  p.add_argument("--query", nargs="*", default=[], metavar="KEY=VALUE",
                 help="QueryConfig overrides, e.g. chunk_size=1 on a CPU")
  p.add_argument("--reward", nargs="*", default=[], metavar="FIELD=VALUE",
                 help="RewardConfig overrides, e.g. kl_weight=0.1")
  p.add_argument("--out", default=None, help="folder for rankings.json (default: print only)")
  args = p.parse_args(argv)
  if any(n < 1 for n in args.labels):
    raise SystemExit(f"--labels {args.labels}: every count must be >= 1")
  from fig2_labels_vs_return import parse_query

  built = common.Built(common.RunSpec(env=args.env, scheme="infogain", scale=args.scale,
                                      num_envs=args.num_envs, query=parse_query(args.query),
                                      reward=tuple(args.reward)))
  if built.reward.model != "bnn":
    raise SystemExit(f"reward model {built.reward.model!r}: the comparison needs the BNN")
  budget = int(built.per_round.sum())
  if max(args.labels) > budget:
    raise SystemExit(f"--labels {max(args.labels)}: above the run's budget {budget}")
  sel = built.program.selector
  bald_sel = make_query_selector(dataclasses.replace(built.query, scheme="bald", power_beta=None),
                                 built.reward)
  top_t = int(built.per_round.max())
  snaps = common.snapshots_at_labels(built, args.seed, args.labels, f"{args.env} infogain")

  @jax.jit
  def round_of(state, key):
    k_roll, k_prop = jax.random.split(key)
    _, data = collect(built.env, lambda o, k: built.optimizer.act(state.policy, o, k), state.env,
                      k_roll, built.rl.unroll_length)
    return sel.propose(reward_view(data, state.feature_norm, built.reward), k_prop)

  score_ig = jax.jit(sel.score_segments)
  score_mi = jax.jit(bald_sel.score_segments)
  records = []
  for target in sorted(args.labels):
    asked, cycles, state = snaps[target]
    k_round, k_score, k_feat = jax.random.split(jax.random.PRNGKey(args.seed + 3000 + target), 3)
    cands = round_of(state, k_round)
    seg, idx = cands.segments, cands.pairs
    params, psi = state.reward.params, state.label_model
    ig = np.asarray(score_ig(params, psi, seg.features, idx, k_score))
    mi = np.asarray(score_mi(params, psi, seg.features, idx, k_score))
    true_return = np.asarray(seg.true_reward.sum(-1))
    idx = np.asarray(idx)
    feats = pair_features(built.program.reward_model, params, seg.features, true_return, idx,
                          k_feat, args.samples)
    rec = {"labels": asked, "cycles": cycles, **compare(ig, mi, feats, true_return, idx, top_t)}
    common.log(f"{args.env}, seed {args.seed}: {asked} labels after {cycles} cycles")
    _print(rec)
    records.append(rec)
  if args.out:
    os.makedirs(args.out, exist_ok=True)
    common.save_json(os.path.join(args.out, "rankings.json"),
                     {"env": args.env, "seed": args.seed, "snapshots": records,
                      "config": built.record(), "versions": common.versions(),
                      "command": common.command_line()})
    common.log(f"wrote {args.out}/rankings.json")
  return 0


if __name__ == "__main__":
  sys.exit(main())
