"""Query-scoring throughput: pairs scored per second by information gain and BALD.

Scores N random candidate pairs [N, 2, T, D] (point_nav's D = obs 2 + action 2, T = 50) under a
mean-field posterior over the default reward network (2 x 64 ReLU), for S posterior samples,
and compares the fast information gain (``infomax.query.info_gain``: one backward pass per
sample shared by the three outcomes, chunked) with the plain per-pair autodiff reference
(``info_gain_reference``: three backward passes, one jitted call per pair from Python) in the
same run. Also reported: the reference mapped over all pairs in chunks (``lax.map``, no Python
loop, still three backward passes), which isolates the gain from sharing the gradients, and the
compiled program's temporary memory, which does not grow with N.

"seg" columns: the same N pairs drawn from m shared segments, as the preference loop draws them
(all pairs, or the first N of all pairs, of m random segments [m, T, D]), scored by the segment
path (``info_gain_segments`` / ``bald_segments``: one backward pass per segment and sample).
"IG seg" is its default method (second_order: ``gram``, each pair's KL an S x S quadratic form
in one Gram matrix of the m S scaled gradients; exact: ``gather``), "IG seg gather" the
per-pair path grad d = G[i] - G[j] with two [3, S] x [S, |theta|] products per pair, in the same
run. m is ``--segments`` (one per N, or one for all), by default the smallest m with
m (m - 1) / 2 >= N.

Timings are after compilation: the median of ``--repeats`` calls, each ending in
``block_until_ready``. The per-pair reference is timed on ``--ref-pairs`` pairs. The
independent-pairs columns (IG, BALD, ref loop, ref map) are skipped ("-") above ``--pairs-max``
pairs (on CPU the independent-pairs IG at N = 100,000 and S = 8 takes minutes per call).

Usage:
  python benchmarks/query_throughput.py                          # GPU: N 1e3..1e5, S 1, 8, 32
  python benchmarks/query_throughput.py --sizes 1000 --samples 1 8 --chunk-size 64   # CPU
  python benchmarks/query_throughput.py --sizes 2016 --segments 64    # the loop's 64 segments
  python benchmarks/query_throughput.py --sizes 2016 100000 --samples 8 --chunk-size 16 \
      --pairs-max 2016          # CPU: seg columns only at N = 100,000 (m = 448)
Writes a JSON record with --json PATH.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import statistics
import sys
import time

import jax
import jax.numpy as jnp

from _record import command_line  # benchmarks/ is on sys.path when run as a script
from infomax.query import (bald, bald_segments, info_gain, info_gain_reference,
                           info_gain_segments, num_all_pairs, pair_indices)
from infomax.query._batching import map_pairs
from infomax.reward import MeanField, init_mean_field


def _parse():
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 100_000],
                 help="numbers of candidate pairs N")
  p.add_argument("--samples", type=int, nargs="+", default=[1, 8, 32],
                 help="posterior samples S")
  p.add_argument("--segment-length", type=int, default=50, help="T")
  p.add_argument("--feature-size", type=int, default=4, help="D = obs_dim + act_dim")
  p.add_argument("--hidden", type=int, nargs="+", default=[64, 64],
                 help="reward network hidden widths")
  p.add_argument("--chunk-size", type=int, default=1024, help="pairs per chunk")
  p.add_argument("--estimator", default="second_order", choices=["second_order", "exact"])
  p.add_argument("--ref-pairs", type=int, default=64,
                 help="pairs timed with the per-pair reference loop")
  p.add_argument("--ref-map-max", type=int, default=10_000,
                 help="largest N for which the lax.map'ed reference is timed")
  p.add_argument("--pairs-max", type=int, default=None,
                 help="largest N for which the independent-pairs columns (IG, BALD, ref loop, "
                      "ref map) are timed (default: every N); the seg columns are always timed")
  p.add_argument("--segments", type=int, nargs="+", default=None,
                 help="m, the segments the N pairs of the seg columns are drawn from: one per "
                      "--sizes entry or one for all (default: the smallest m with "
                      "m (m - 1) / 2 >= N)")
  p.add_argument("--repeats", type=int, default=3, help="timed calls per measurement")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--json", default=None, help="write the results to this JSON file")
  return p.parse_args()


def _posterior(key, feature_size, hidden):
  """A posterior away from its initialisation: means scaled up, sigmas spread over 0.01-0.3."""
  k_init, k_rho = jax.random.split(key)
  q = init_mean_field(k_init, feature_size, tuple(hidden), 0.05)
  leaves, treedef = jax.tree.flatten(q.rho)
  keys = jax.random.split(k_rho, len(leaves))
  rho = [jnp.log(jnp.expm1(jax.random.uniform(k, r.shape, minval=0.01, maxval=0.3)))
         for k, r in zip(keys, leaves)]
  return MeanField(mu=jax.tree.map(lambda m: 3.0 * m, q.mu), rho=jax.tree.unflatten(treedef, rho))


def _min_segments(num_pairs):
  """The smallest m with m (m - 1) / 2 >= N."""
  m = 2
  while num_all_pairs(m) < num_pairs:
    m += 1
  return m


def _segments_per_size(args):
  """m for each N of ``--sizes``."""
  if args.segments is None:
    return [_min_segments(n) for n in args.sizes]
  if len(args.segments) not in (1, len(args.sizes)):
    raise SystemExit(f"--segments: {len(args.segments)} values for {len(args.sizes)} sizes; "
                     "give one, or one per size")
  ms = args.segments * len(args.sizes) if len(args.segments) == 1 else args.segments
  for n, m in zip(args.sizes, ms):
    if num_all_pairs(m) < n:
      raise SystemExit(f"--segments {m}: {num_all_pairs(m)} pairs, fewer than N = {n}")
  return ms


def _time(fn, *args, repeats):
  """(median seconds per call, compile seconds) of a jitted fn, after one warm-up call."""
  t0 = time.perf_counter()
  compiled = fn.lower(*args).compile()
  compile_s = time.perf_counter() - t0
  jax.block_until_ready(compiled(*args))
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    times.append(time.perf_counter() - t0)
  return statistics.median(times), compile_s, compiled


def _temp_mib(compiled):
  try:
    return compiled.memory_analysis().temp_size_in_bytes / 2**20
  except Exception:  # noqa: BLE001 - not every backend reports it
    return float("nan")


def _fmt(value, spec=",.0f", suffix=""):
  """A table cell: '-' for a column not measured (NaN)."""
  return "-" if value != value else f"{value:{spec}}{suffix}"


def main():
  args = _parse()
  segments_per_size = _segments_per_size(args)
  device = jax.devices()[0]
  header = {
      "device": f"{device.platform}: {device.device_kind} (x{jax.device_count()})",
      "jax": jax.__version__, "python": platform.python_version(),
      "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
      "command": command_line(),
      "T": args.segment_length, "D": args.feature_size, "hidden": args.hidden,
      "chunk_size": args.chunk_size, "estimator": args.estimator, "ref_pairs": args.ref_pairs,
      "pairs_max": args.pairs_max, "segments": dict(zip(args.sizes, segments_per_size)),
  }
  for k, v in header.items():
    print(f"# {k}: {v}")
  k_q, k_pairs, k_score = jax.random.split(jax.random.PRNGKey(args.seed), 3)
  q = _posterior(k_q, args.feature_size, args.hidden)
  num_params = sum(leaf.size for leaf in jax.tree.leaves(q.mu))
  print(f"# |theta| = {num_params}, |phi| = {2 * num_params}")
  psi = jnp.float32(-10.0)
  step_size = 1.0 if args.estimator == "second_order" else 1e-4
  cols = ("N", "S", "IG pairs/s", "BALD pairs/s", "ref loop pairs/s", "ref map pairs/s",
          "IG / ref loop", "IG / ref map", "IG temp MiB", "IG compile s", "seg m",
          "IG seg pairs/s", "IG seg gather pairs/s", "BALD seg pairs/s", "IG seg / IG",
          "IG seg / seg gather", "IG seg temp MiB", "IG seg gather temp MiB")
  print("| " + " | ".join(cols) + " |")
  print("|" + "---|" * len(cols))
  nan = float("nan")
  rows = []
  for s in args.samples:
    ig_fn = jax.jit(lambda q, p, k, s=s: info_gain(
        q, p, k, psi, num_samples=s, step_size=step_size, estimator=args.estimator,
        chunk_size=args.chunk_size))
    bald_fn = jax.jit(lambda q, p, k, s=s: bald(q, p, k, psi, num_samples=s,
                                                 chunk_size=args.chunk_size))
    ref_fn = jax.jit(lambda q, p, k, s=s: info_gain_reference(
        q, p, k, psi, num_samples=s, step_size=step_size, estimator=args.estimator))
    ref_map_fn = jax.jit(lambda q, p, k, s=s: map_pairs(
        lambda pair: info_gain_reference(q, pair, k, psi, num_samples=s, step_size=step_size,
                                         estimator=args.estimator), p, args.chunk_size))
    # The segment path as the selector calls it (its default method), and by gathering.
    ig_seg_fn = jax.jit(lambda q, x, i, k, s=s: info_gain_segments(
        q, x, i, k, psi, num_samples=s, step_size=step_size, estimator=args.estimator,
        chunk_size=args.chunk_size))
    ig_gather_fn = jax.jit(lambda q, x, i, k, s=s: info_gain_segments(
        q, x, i, k, psi, num_samples=s, step_size=step_size, estimator=args.estimator,
        chunk_size=args.chunk_size, method="gather"))
    bald_seg_fn = jax.jit(lambda q, x, i, k, s=s: bald_segments(
        q, x, i, k, psi, num_samples=s, chunk_size=args.chunk_size))
    for n, m in zip(args.sizes, segments_per_size):
      ig_rate = bald_rate = ref_rate = ref_map_rate = ig_temp = ig_compile = nan
      if args.pairs_max is None or n <= args.pairs_max:
        pairs = jax.random.normal(k_pairs, (n, 2, args.segment_length, args.feature_size))
        ig_t, ig_compile, ig_c = _time(ig_fn, q, pairs, k_score, repeats=args.repeats)
        ig_rate, ig_temp = n / ig_t, _temp_mib(ig_c)
        bald_t, _, _ = _time(bald_fn, q, pairs, k_score, repeats=args.repeats)
        bald_rate = n / bald_t
        # The per-pair reference: one jitted call per pair from Python.
        r = min(args.ref_pairs, n)
        ref_c = ref_fn.lower(q, pairs[0], k_score).compile()
        jax.block_until_ready(ref_c(q, pairs[0], k_score))
        ref_times = []
        for _ in range(args.repeats):
          t0 = time.perf_counter()
          jax.block_until_ready([ref_c(q, pairs[i], k_score) for i in range(r)])
          ref_times.append(time.perf_counter() - t0)
        ref_rate = r / statistics.median(ref_times)
        if n <= args.ref_map_max:
          ref_map_t, _, _ = _time(ref_map_fn, q, pairs, k_score, repeats=args.repeats)
          ref_map_rate = n / ref_map_t
        del pairs
      # The same N as pairs of m shared segments: the first N of all their pairs.
      segments = jax.random.normal(k_pairs, (m, args.segment_length, args.feature_size))
      index = pair_indices(k_pairs, m)[:n]
      ig_seg_t, _, ig_seg_c = _time(ig_seg_fn, q, segments, index, k_score, repeats=args.repeats)
      ig_gather_t, _, ig_gather_c = _time(ig_gather_fn, q, segments, index, k_score,
                                          repeats=args.repeats)
      bald_seg_t, _, _ = _time(bald_seg_fn, q, segments, index, k_score, repeats=args.repeats)
      row = {"N": n, "S": s, "ig_pairs_per_s": ig_rate, "bald_pairs_per_s": bald_rate,
             "ref_loop_pairs_per_s": ref_rate, "ref_map_pairs_per_s": ref_map_rate,
             "ig_over_ref_loop": ig_rate / ref_rate, "ig_over_ref_map": ig_rate / ref_map_rate,
             "ig_temp_mib": ig_temp, "ig_compile_s": ig_compile, "seg_m": m,
             "ig_seg_pairs_per_s": n / ig_seg_t, "ig_seg_gather_pairs_per_s": n / ig_gather_t,
             "bald_seg_pairs_per_s": n / bald_seg_t, "ig_seg_over_ig": n / ig_seg_t / ig_rate,
             "ig_seg_over_seg_gather": ig_gather_t / ig_seg_t,
             "ig_seg_temp_mib": _temp_mib(ig_seg_c),
             "ig_seg_gather_temp_mib": _temp_mib(ig_gather_c)}
      rows.append(row)
      print(f"| {n} | {s} | {_fmt(ig_rate)} | {_fmt(bald_rate)} | {_fmt(ref_rate)} | "
            f"{_fmt(ref_map_rate)} | {_fmt(row['ig_over_ref_loop'], ',.1f', 'x')} | "
            f"{_fmt(row['ig_over_ref_map'], ',.1f', 'x')} | {_fmt(ig_temp, ',.1f')} | "
            f"{_fmt(ig_compile, '.1f')} | {m} | {_fmt(row['ig_seg_pairs_per_s'])} | "
            f"{_fmt(row['ig_seg_gather_pairs_per_s'])} | {_fmt(row['bald_seg_pairs_per_s'])} | "
            f"{_fmt(row['ig_seg_over_ig'], ',.1f', 'x')} | "
            f"{_fmt(row['ig_seg_over_seg_gather'], ',.1f', 'x')} | "
            f"{_fmt(row['ig_seg_temp_mib'], ',.1f')} | "
            f"{_fmt(row['ig_seg_gather_temp_mib'], ',.1f')} |", flush=True)
      if args.json:
        with open(args.json, "w") as f:
          json.dump({**header, "num_params": num_params, "rows": rows}, f, indent=1)


if __name__ == "__main__":
  main()
