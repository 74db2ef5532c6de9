"""Query rules with the policy held fixed: how fast each one teaches the reward model.

Figure 2 mixes two effects: which pairs a rule asks about, and how the policy then moves (which
decides the next round's candidates and the return). This script removes the second. One
true-reward PPO run (the env preset's sizes, seed ``--pool-seed``) is recorded at the cycle of
every labelling round: round r's candidates are cut from its rollout at cycle r * label_every,
exactly as the loop would cut them from its own policy's. Then, for each query rule and seed
(vmapped), the loop's labelling rounds run on those fixed rollouts alone: propose candidates,
select (the preset's batch rule and random warm-up rounds), ask the oracle, append, fit the
reward model, refit psi. No policy learns from r_hat, so every rule sees the same candidates'
distribution, and the difference between rules is the query rule's alone.

After each round the posterior-mean reward r_hat is scored on held-out segments (a second
rollout at every snapshot, 64 segments each, the same for every rule and seed):

- acc_now: the fraction of that round's snapshot's segment pairs that r_hat orders as the true
  return does (the pairs the next policy update compares);
- acc_all: the same, averaged over every snapshot; acc_final: on the last (best) policy's;
- acc_top: as acc_all, over the pairs whose two segments both lie in the upper half of their
  snapshot's true returns (the better behaviour a policy update must tell apart);
- corr_now: Pearson correlation of r_hat's and the true segment returns at that snapshot.

Only pairs whose true returns differ are scored. Where a snapshot has none (pendulum's balancing
policy returns the same on every segment) it is left out of acc_all and acc_top, acc_final is
taken at the last snapshot that has some, and acc_now / corr_now are NaN (n/a in the table).

It also records what each round's asked pairs look like (``ASKED``): their true return gap, the
return rank of their segments among the candidates, and how many distinct segments they use.

Writes ``DIR/offline.json`` (per-seed curves, configs, versions), ``DIR/offline.png`` and
``DIR/table.md`` (every rule's mean with 95% intervals; each rule minus ``--ref`` paired by seed).

Usage:
  python experiments/offline_active.py --env point_nav --schemes infogain random --seeds 20
  python experiments/offline_active.py --env point_nav --reward model=laplace \\
      --schemes infogain random "infogain:joint_batch=true" --out runs/offline_pn_lap
  python experiments/offline_active.py --replot --out runs/offline_pn
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from typing import NamedTuple

import numpy as np

from common import (Built, RunSpec, command_line, load_json, log, paired_diff, plt, save_json,
                    stored, t_interval, versions)
from fig2_labels_vs_return import parse_query
from infomax.query.label_model import LabelModel
from infomax.reward.buffer import LabelBuffer
from infomax.reward.train import RewardState

METRICS = ("acc_now", "acc_all", "acc_final", "acc_top", "corr_now")
ASKED = ("gap", "quantile", "distinct")
TEST_SEGMENTS = 64


def parse_rule(text: str) -> tuple[str, dict]:
  """``"scheme[:k=v,k=v]"`` -> (scheme, QueryConfig overrides).

  Raises:
    SystemExit: naming the rule, for an unknown scheme or a malformed override.
  """
  from common import SCHEMES

  scheme, _, rest = text.partition(":")
  if scheme not in SCHEMES:
    raise SystemExit(f"--schemes {text!r}: unknown scheme {scheme!r}; valid: {', '.join(SCHEMES)}")
  return scheme, parse_query([kv for kv in rest.split(",") if kv]) if rest else {}


def record_pool(built: Built, seed: int):
  """The true-reward PPO run's rollouts at every labelling round's cycle.

  Returns:
    (pool, test): time-major ``Transition``s stacked over rounds; ``pool`` [R, T, B + E] the
    rollout the loop would cut candidates from (with the preset's exploration branch of E
    environments, ``loop.explore_branch``, where it has one), ``test`` [R, T, B] a second,
    held-out rollout of the policy alone.
  """
  import jax

  from infomax.loop import explore_branch
  from infomax.rollout import collect

  trainer, opt = built.program, built.optimizer
  rounds, every = len(built.per_round), built.loop.label_every
  run = jax.jit(trainer.run)
  def rollout(policy, env_state, key, branch):
    act = lambda o, k: opt.act(policy, o, k)
    env_state, data = collect(built.env, act, env_state, key, built.rl.unroll_length)
    if branch and built.loop.explore_envs(built.rl.num_envs):   # as the loop's candidates
      data = explore_branch(built.env, act, built.loop, env_state, data,
                            jax.random.fold_in(key, 1))
    return data

  grab = jax.jit(rollout, static_argnums=3)
  key = jax.random.PRNGKey(seed)
  k_init, k_train, k_pool = jax.random.split(key, 3)
  state = trainer.init(k_init)
  pool, test = [], []
  for r in range(rounds):
    k_a, k_b = jax.random.split(jax.random.fold_in(k_pool, r))
    pool.append(grab(state.policy, state.env, k_a, True))
    test.append(grab(state.policy, state.env, k_b, False))
    keys = jax.vmap(lambda c: jax.random.fold_in(k_train, c))(r * every + np.arange(every))
    state, metrics = run(state, keys)
    if r % max(1, rounds // 6) == 0 or r == rounds - 1:
      ret = np.asarray(metrics["episode_return"])
      ended = np.isfinite(ret)
      ret = f"{ret[ended].mean():.1f}" if ended.any() else "n/a (no episode ended)"
      log(f"  pool: round {r + 1}/{rounds} (cycle {(r + 1) * every}), PPO training return {ret}")
  stack = lambda xs: jax.tree.map(lambda *a: jax.numpy.stack(a), *xs)
  return stack(pool), stack(test)


def score_segments(pred, true):
  """How well predicted segment returns order the true ones, at each snapshot.

  A pair of segments counts where their true returns differ: on pendulum a balancing policy's
  segments all return the same, and a snapshot without such pairs (or, for the correlation,
  with equal true returns throughout) has no score rather than a score of 0.

  Args:
    pred: predicted returns [R, M] of M held-out segments at each of R snapshots.
    true: their true returns [R, M].

  Returns:
    dict: ``acc`` [R], the fraction of a snapshot's pairs with unequal true returns that
    ``pred`` orders the same way (NaN where there are none); ``acc_all``, its mean over the
    snapshots that have some; ``acc_final``, ``acc`` at the last of those; ``acc_top``, as
    ``acc_all`` over the pairs whose segments both lie in the upper half of their snapshot's
    true returns; ``corr`` [R], Pearson's r (NaN where the true returns are all equal);
    ``decided`` [R], the fraction of pairs whose true returns differ.
  """
  import jax.numpy as jnp

  pred, true = jnp.asarray(pred), jnp.asarray(true)
  i, j = np.triu_indices(true.shape[-1], 1)
  gap_true, gap_pred = true[:, i] - true[:, j], pred[:, i] - pred[:, j]
  decided = gap_true != 0
  right = (jnp.sign(gap_true) == jnp.sign(gap_pred)) & decided

  def fraction(mask):
    count = jnp.sum(mask, -1)
    share = jnp.sum(right & mask, -1) / jnp.maximum(count, 1)
    return jnp.where(count > 0, share, jnp.nan), count > 0

  def mean_over(value, has):
    return jnp.where(has.any(), jnp.sum(jnp.where(has, value, 0.0)) / jnp.maximum(has.sum(), 1),
                     jnp.nan)

  acc, has = fraction(decided)
  upper = true >= jnp.median(true, -1, keepdims=True)
  acc_top, has_top = fraction(decided & upper[:, i] & upper[:, j])
  last = true.shape[0] - 1 - jnp.argmax(has[::-1])
  pc, tc = pred - pred.mean(-1, keepdims=True), true - true.mean(-1, keepdims=True)
  spread = jnp.sum(tc**2, -1)
  corr = jnp.where(spread > 0,
                   jnp.sum(pc * tc, -1) / jnp.sqrt(jnp.sum(pc**2, -1) * spread + 1e-12), jnp.nan)
  return {"acc": acc, "acc_all": mean_over(acc, has),
          "acc_final": jnp.where(has.any(), acc[last], jnp.nan),
          "acc_top": mean_over(acc_top, has_top), "corr": corr,
          "decided": decided.mean(-1)}


class _Labelling(NamedTuple):
  """The scan's carry: what the loop's labelling rounds change (``CycleState``'s fields)."""

  reward: RewardState
  labels: LabelBuffer
  label_model: LabelModel


def make_offline(built: Built, pool, test):
  """``run(keys[S, 2]) -> metrics {name: [S, R]}``: the labelling rounds of ``built``'s loop on
  the recorded rollouts, jitted and vmapped over seeds."""
  import jax
  import jax.numpy as jnp

  from infomax.loop import init_feature_norm, reward_view, take_feature_norm
  from infomax.labelers import label
  from infomax.query import candidates as cand
  from infomax.query.selector import make_query_selector
  from infomax.reward.buffer import add, init_buffer
  from infomax.reward.model import make_reward_model
  from infomax.reward.preference import answer_to_label

  env, rcfg, qcfg, loop = built.env, built.reward, built.query, built.loop
  feature_size = env.observation_size + env.action_size
  model = make_reward_model(rcfg, feature_size)
  selector = make_query_selector(qcfg, rcfg)
  warmup = make_query_selector(qcfg.warmup(), rcfg)          # the loop's random rounds
  # As the loop's: the statistics of the first rollout, then frozen (loop.take_feature_norm).
  norm = init_feature_norm(env.observation_size)
  if rcfg.normalize_inputs:
    norm = take_feature_norm(norm, jax.tree.map(lambda x: x[0], pool).obs)
  rounds = len(built.per_round)
  schedule = jnp.asarray(built.per_round, jnp.int32)
  top_t = qcfg.top_t

  # Held-out segments: the same for every rule and seed.
  def cut_test(data, k):
    seg = cand.cut_segments(reward_view(data, norm, rcfg), k, TEST_SEGMENTS, qcfg.segment_length)
    return seg.features, seg.true_reward.sum(-1)

  test_x, test_r = jax.vmap(cut_test)(test, jax.random.split(jax.random.PRNGKey(12345), rounds))
  def scores(params):
    pred = model.mean(params, test_x.reshape((-1,) + test_x.shape[2:])).sum(-1)
    return score_segments(pred.reshape(test_r.shape), test_r)

  def asked_pairs(returns, pairs, asked):
    """What the round's asked pairs look like against its m candidates' true returns."""
    n = jnp.maximum(jnp.sum(asked), 1)
    gap = jnp.abs(returns[pairs[:, 0]] - returns[pairs[:, 1]]) / (returns.std() + 1e-9)
    rank = jnp.argsort(jnp.argsort(returns)) / (returns.shape[0] - 1)          # [m] in [0, 1]
    used = jnp.zeros(returns.shape[0]).at[pairs.ravel()].add(jnp.repeat(asked, 2))
    return {"gap": jnp.sum(gap * asked) / n,
            "quantile": jnp.sum(rank[pairs].mean(-1) * asked) / n,
            "distinct": jnp.sum(used > 0) / (2.0 * n)}

  def one(key):
    k_init, k_rounds = jax.random.split(key)
    start = _Labelling(
        reward=model.init(k_init), label_model=selector.init_label_model(),
        labels=init_buffer(max(loop.label_budget, top_t), qcfg.segment_length, feature_size))

    def body(state, xs):
      data, n, r = xs
      reward, label_model = state.reward, state.label_model
      k_prop, k_sel, k_teach, k_fit, k_tie = jax.random.split(jax.random.fold_in(k_rounds, r), 5)
      candidates = selector.propose(reward_view(data, norm, rcfg), k_prop)
      query = jax.lax.cond(r < qcfg.random_rounds, warmup.select, selector.select,
                           reward.params, label_model, candidates, k_sel)
      asked = query.valid & (jnp.arange(top_t) < n)
      answers = label(built.teacher, jnp.stack([query.true_reward1, query.true_reward2], 1),
                      k_teach)
      mu, answered = answer_to_label(answers.answer)
      labels = add(state.labels, query.seg1, query.seg2, mu, asked & answered)
      reward, _ = model.fit(reward, labels, k_fit, loop.reward_fit_steps)
      label_model = selector.fit_label_model(reward.params, labels, k_tie)
      score = scores(reward.params)
      out = {"acc_now": score["acc"][r], "acc_all": score["acc_all"],
             "acc_final": score["acc_final"], "acc_top": score["acc_top"],
             "corr_now": score["corr"][r], "decided_now": score["decided"][r],
             "labels": labels.count,
             **asked_pairs(candidates.segments.true_reward.sum(-1), query.pairs, asked)}
      return _Labelling(reward=reward, labels=labels, label_model=label_model), out

    _, out = jax.lax.scan(body, start, (pool, schedule, jnp.arange(rounds)))
    return out

  return jax.jit(jax.vmap(one))


def _metrics(rules: dict) -> list[str]:
  """The metrics every rule of a result has (results written before ``acc_top`` lack it)."""
  return [m for m in METRICS if all(m in run for run in rules.values())]


def table_columns(num_rounds: int, rounds=None) -> np.ndarray:
  """The rounds the table shows, 0-based: ``rounds`` (1-based, as given) or about ten spread
  evenly from the first to the last."""
  if rounds:
    bad = [r for r in rounds if not 1 <= r <= num_rounds]
    if bad:
      raise SystemExit(f"--rounds {bad[0]}: the run has rounds 1..{num_rounds}")
    return np.asarray(sorted(set(rounds))) - 1
  return np.unique(np.linspace(0, num_rounds - 1, min(10, num_rounds)).round().astype(int))


def summarise(result: dict, ref: str, rounds=None) -> str:
  """The markdown table: per metric, every rule's mean [95% t interval] at about ten label
  counts (or at ``rounds``, 1-based), and each rule minus ``ref`` paired by seed (* where the
  interval excludes 0)."""
  rules = result["rules"]
  labels = np.asarray(result["labels"])
  cols = table_columns(len(labels), rounds)
  head = "| rule | " + " | ".join(str(labels[c]) for c in cols) + " |"
  sep = "|---" * (len(cols) + 1) + "|"
  lines = [f"Offline query rules on {result['env']}: the policy held fixed (one true-reward PPO "
           f"run, seed {result['pool_seed']}), seeds "
           f"{result['seed']}..{result['seed'] + result['seeds'] - 1}."]
  if "test_decided" in result:
    decided = np.asarray(result["test_decided"])
    lines += ["", "Held-out pairs whose true returns differ (the pairs scored; none: n/a): "
              + ", ".join(f"{labels[c]}: {decided[c]:.2f}" for c in cols)]
  for metric in _metrics(rules):
    lines += ["", f"**{metric}** (mean [95% interval]; label counts as columns)", "", head, sep]
    for name, run in rules.items():
      m, lo, hi = t_interval(np.asarray(run[metric])[:, cols])
      lines.append(f"| {name} | " + " | ".join(f"{a:.3f} [{b:.3f}, {c:.3f}]"
                                               for a, b, c in zip(m, lo, hi)) + " |")
    if ref in rules:
      for name, run in rules.items():
        if name == ref:
          continue
        d, lo, hi = paired_diff(np.asarray(run[metric])[:, cols],
                                np.asarray(rules[ref][metric])[:, cols])
        cells = [f"{a:+.3f}{'*' if b > 0 or c < 0 else ''}" for a, b, c in zip(d, lo, hi)]
        full, flo, fhi = paired_diff(np.asarray(run[metric]), np.asarray(rules[ref][metric]))
        ahead = int(np.sum(flo > 0))
        behind = int(np.sum(fhi < 0))
        lines.append(f"| {name} - {ref} | " + " | ".join(cells) + " |")
        lines.append(f"| (all {len(labels)} rounds) | significantly ahead at {ahead}, behind at "
                     f"{behind}; mean difference {np.nanmean(full):+.4f} |" + " |" * (len(cols) - 1))
  lines += ["", "**The asked pairs** (mean over seeds): gap = mean |R1 - R2| over the std of the "
            "round's candidate returns; quantile = the mean return rank of their segments among "
            "the candidates (0 worst, 1 best); distinct = distinct segments / 2n", "", head, sep]
  for name, run in rules.items():
    if "gap" not in run:
      continue
    for what in ASKED:
      vals = np.asarray(run[what])[:, cols].mean(0)
      lines.append(f"| {name}: {what} | " + " | ".join(f"{v:.2f}" for v in vals) + " |")
  return "\n".join(lines) + "\n"


def plot(result: dict, path: str) -> bool:
  pyplot = plt()
  if pyplot is None:
    return False
  labels = np.asarray(result["labels"])
  metrics = _metrics(result["rules"])
  fig, axes = pyplot.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.6))
  for ax, metric in zip(axes, metrics):
    for n, (name, run) in enumerate(result["rules"].items()):
      m, lo, hi = t_interval(np.asarray(run[metric]))
      ax.plot(labels, m, label=name, color=f"C{n}")
      ax.fill_between(labels, lo, hi, color=f"C{n}", alpha=0.2)
    ax.set_xlabel("labels")
    ax.set_title(metric)
    ax.grid(alpha=0.3)
  axes[0].legend(fontsize=8)
  fig.suptitle(f"{result['env']}: query rules with the policy held fixed "
               f"({result['seeds']} seeds, 95% intervals)", fontsize=10)
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  pyplot.close(fig)
  return True


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("--env", default="point_nav",
                  choices=("point_nav", "reacher", "pendulum", "hopper"))
  ap.add_argument("--schemes", nargs="+", default=["infogain", "random"],
                  help='query rules, each "scheme[:k=v,...]" (QueryConfig overrides)')
  ap.add_argument("--ref", default="random", help="the rule the others are paired against")
  ap.add_argument("--seeds", type=int, default=20)
  ap.add_argument("--seed", type=int, default=0, help="first seed of the query runs")
  ap.add_argument("--pool-seed", type=int, default=0, help="seed of the true-reward PPO run")
  ap.add_argument("--scale", type=float, default=1.0, help="the preset's cycles and labels x this")
  ap.add_argument("--num-envs", type=int, default=None)
  ap.add_argument("--reward", action="append", default=[], metavar="FIELD=VALUE")
  ap.add_argument("--loop", action="append", default=[], metavar="FIELD=VALUE")
  ap.add_argument("--query", action="append", default=[], metavar="KEY=VALUE",
                  help="QueryConfig overrides for every rule")
  ap.add_argument("--out", default="runs/offline")
  ap.add_argument("--replot", action="store_true", help="redraw the PNG and table from the JSON")
  ap.add_argument("--rounds", type=int, nargs="+", default=None, metavar="R",
                  help="the table's columns: these labelling rounds, from 1 (default: about ten "
                       "spread over the run)")
  a = ap.parse_args(argv)
  path = os.path.join(a.out, "offline.json")
  if a.replot:
    if stored(path) is None:
      raise SystemExit(f"--replot: {a.out}: no offline.json (nor offline.json.gz) there")
    result = load_json(path)
  else:
    import jax

    os.makedirs(a.out, exist_ok=True)
    rules = [parse_rule(s) for s in a.schemes]
    common_query = parse_query(a.query)
    spec = RunSpec(env=a.env, scheme="random", scale=a.scale, num_envs=a.num_envs,
                   loop=tuple(a.loop), reward=tuple(a.reward))
    ppo = Built(spec, true_reward=True)
    table_columns(len(ppo.per_round), a.rounds)  # a bad --rounds fails here, not after the run
    log(f"{a.env}: recording the true-reward PPO run ({ppo.rl.num_envs} envs, "
        f"{len(ppo.per_round)} rounds of {ppo.loop.label_every} cycles)")
    t0 = time.time()
    pool, test = record_pool(ppo, a.pool_seed)
    log(f"  pool recorded in {time.time() - t0:.0f} s")
    result = {"env": a.env, "seeds": a.seeds, "seed": a.seed, "pool_seed": a.pool_seed,
              "labels": np.cumsum(ppo.per_round).tolist(), "rules": {},
              "command": "python experiments/offline_active.py "
                         + command_line(sys.argv[1:] if argv is None else argv),
              "versions": versions()}
    keys = jax.numpy.stack([jax.random.PRNGKey(a.seed + s) for s in range(a.seeds)])
    for text, (scheme, q) in zip(a.schemes, rules):
      built = Built(dataclasses.replace(spec, scheme=scheme, query={**common_query, **q}))
      t0 = time.time()
      out = jax.device_get(make_offline(built, pool, test)(keys))
      used = np.asarray(out["labels"])[:, -1]
      result["rules"][text] = {
          **{m: np.asarray(out[m]).tolist() for m in METRICS + ASKED},
          "config": built.record(), "seconds": time.time() - t0}
      result["test_decided"] = np.asarray(out["decided_now"])[0].tolist()
      finals = {m: float(np.mean(np.asarray(out[m])[:, -1])) for m in METRICS}
      log(f"  {text}: {time.time() - t0:.0f} s, labels {used.min()}-{used.max()}, final "
          + ", ".join(f"{m} {v:.3f}" for m, v in finals.items()))
      save_json(path, result)
  table = summarise(result, a.ref, a.rounds)
  with open(os.path.join(a.out, "table.md"), "w") as f:
    f.write(table)
  plot(result, os.path.join(a.out, "offline.png"))
  print(table)
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
