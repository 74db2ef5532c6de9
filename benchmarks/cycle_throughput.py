"""Throughput of the whole preference cycle against Brax's own PPO, on one device, in one run.

For each environment (reacher, hopper, pendulum; ``--envs``), with its preset from
``infomax.presets`` (information-gain queries, BNN reward model, oracle teacher) at ``--num-envs``
environments on the MJX backend, this measures:

- **cycle**: env steps per second of ``infomax.loop.make_cycle``'s ``run`` (rollout + PPO update on
  the learned reward + candidate ranking + synthetic labelling + reward-model fit + tie fit). One
  timed call runs ``label_every`` cycles starting on a labelling cycle, so it holds exactly one
  labelling round, as the schedule does on average.
- **brax**: Brax's ``brax.training.agents.ppo.train`` on the true reward, same env, backend and
  number of envs, one unroll of every env per update (``benchmarks/ppo_vs_brax.run_brax``); its own
  ``training/sps`` of its last training epoch (the first includes compilation).
- **physics**: a jitted ``lax.scan`` of the batched ``env.step`` with uniform random actions, the
  floor that any trainer on this env pays.
- **compile**: ``jit(run).lower(...).compile()`` wall time of the cycle.
- **memory**: ``device.memory_stats()['peak_bytes_in_use']`` after the single-seed cycle runs (the
  process's peak so far) where the backend reports it; always XLA's ``memory_analysis`` of the
  compiled cycle (arguments + outputs + temporaries).
- **seeds**: ``Cycle.run_seeds`` with 1, 4 and 16 vmapped seeds: time per call relative to 1.
- **variants** (``--variant-envs``): the cycle with one stage left out, to see what dominates:
  random queries (no information-gain ranking), the seed's top-t batches instead of the presets'
  power batches (``power_beta=None``, no random rounds), a 1-step reward fit, no labelling rounds
  (``label_every`` huge: rollout + policy reward + PPO), and ``infomax.rl.make_trainer`` (rollout
  + PPO on the true reward, our plain RL trainer); and one that adds a stage, the critic refit
  after the round (``critic_refit``: ``LoopConfig.critic_refit_epochs=8``, once per call).

Env steps count physics steps (an agent step with action repeat r is r env steps), as Brax does.
They are the policy's steps: where the preset has exploration candidates
(``LoopConfig.explore_fraction``, reacher's default), the branch's extra physics steps on the
labelling round are work inside the timed call but not counted (the JSON gives them as
``explore_env_steps_per_call``).
Timings are steady-state: after compilation and one warm-up call, the median of ``--repeats``
calls, each ending in ``block_until_ready``.

The headline measurements (physics, cycle, Brax) run for every env first, then seeds and
variants; past ``--deadline-min`` (full: 5, small: 7) nothing new starts, so a default GPU run
ends within a few minutes of it and the JSON keeps everything measured.

Usage:
  python benchmarks/cycle_throughput.py --json results.json                # GPU, 2048 envs
  python benchmarks/cycle_throughput.py --envs reacher --no-brax --variant-envs --deadline-min 8
      # GPU: reacher's seeds alone (--seeds with no value instead: its variants alone)
  python benchmarks/cycle_throughput.py --num-envs 64 --scale small --json r.json   # CPU
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import platform
import statistics
import sys
import time

import jax
import jax.numpy as jnp

# Importing ppo_vs_brax patches jax.device_put_replicated for Brax's training agents.
from _record import command_line, versions  # noqa: E402  (benchmarks/ is on sys.path as a script)
from ppo_vs_brax import run_brax  # noqa: E402  (benchmarks/ is on sys.path when run as a script)

from infomax.envs import make_env  # noqa: E402
from infomax.labelers import teacher_preset  # noqa: E402
from infomax.loop import labels_per_round, make_cycle  # noqa: E402
from infomax.presets import preset  # noqa: E402
from infomax.rl import RLState, make_optimizer, make_trainer  # noqa: E402

BRAX_NAMES = {"reacher": "reacher", "hopper": "hopper", "pendulum": "inverted_pendulum"}

# Per scale: Brax's env steps (at least 3 updates in each of its 4 epochs), Brax's eval envs,
# timed repeats, the seed counts, and the minutes after which further envs, seed and variant runs
# are skipped.
SCALES = {
    "full": dict(brax_steps=3_000_000, brax_eval_envs=128, repeats=3, seeds=(1, 4, 16),
                 deadline_min=5.0),
    "small": dict(brax_steps=100_000, brax_eval_envs=16, repeats=2, seeds=(1, 4),
                  deadline_min=7.0),
}
VARIANTS = ("cycle", "random_queries", "top_t_batches", "fit_1_step", "no_labelling", "rl_trainer",
            "critic_refit")


def _log(msg: str) -> None:
  print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _peak_bytes():
  stats = jax.devices()[0].memory_stats()
  return None if not stats else stats.get("peak_bytes_in_use")


def _footprint(compiled) -> dict:
  try:
    m = compiled.memory_analysis()
    return {"argument_mib": m.argument_size_in_bytes / 2**20,
            "output_mib": m.output_size_in_bytes / 2**20,
            "temp_mib": m.temp_size_in_bytes / 2**20,
            "total_mib": (m.argument_size_in_bytes + m.output_size_in_bytes
                          + m.temp_size_in_bytes - m.alias_size_in_bytes) / 2**20}
  except Exception:  # noqa: BLE001 - not every backend reports it
    return {}


_CPU = {}  # Process CPU seconds of the last _steady call's compile and timed calls.


def _steady(fn, state, keys, repeats: int):
  """Compiles ``fn(state, keys[i])``, warms up, times ``repeats`` calls chaining the state.

  Returns (median seconds per call, compile seconds, compiled, final state). The process CPU
  time of the compile and the median call go to ``_CPU`` (on a shared machine, wall time / CPU
  time shows how much of the device the run had).
  """
  t0, c0 = time.perf_counter(), time.process_time()
  compiled = jax.jit(fn).lower(state, keys[0]).compile()
  compile_s = time.perf_counter() - t0
  _CPU["compile_cpu_s"] = time.process_time() - c0
  state, _ = jax.block_until_ready(compiled(state, keys[0]))
  times, cpu = [], []
  for i in range(repeats):
    t0, c0 = time.perf_counter(), time.process_time()
    state, _ = jax.block_until_ready(compiled(state, keys[1 + i]))
    times.append(time.perf_counter() - t0)
    cpu.append(time.process_time() - c0)
  _CPU["call_cpu_s"] = statistics.median(cpu)
  return statistics.median(times), compile_s, compiled, state


def _physics(env, state, agent_steps: int, key, repeats: int) -> dict:
  """Env steps/s of ``lax.scan`` over the batched ``env.step`` with uniform random actions."""
  num_envs = state.obs.shape[0]

  def roll(state, key):
    def body(s, k):
      a = jax.random.uniform(k, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
      return env.step(s, a), None
    return jax.lax.scan(body, state, jax.random.split(key, agent_steps))

  keys = jax.random.split(key, repeats + 1)
  t, compile_s, _, _ = _steady(roll, state, keys, repeats)
  steps = num_envs * agent_steps * env.action_repeat
  return {"sps": steps / t, "s_per_call": t, "compile_s": compile_s, "env_steps_per_call": steps,
          **_CPU}


def _configs(name: str, num_envs: int, backend: str):
  pre = preset(name)
  overrides = dict(pre.env_overrides)
  if name in BRAX_NAMES:
    overrides["backend"] = backend
  env = make_env(name, **overrides)
  rl = dataclasses.replace(pre.rl, num_envs=num_envs)
  return pre, env, rl


def _make(pre, env, rl, variant: str):
  """The program (``init``/``run``/``run_seeds``) of one variant."""
  loop, query = pre.loop, pre.query
  if variant == "rl_trainer":
    return make_trainer(env, rl, pre.ppo)
  if variant == "random_queries":
    query = dataclasses.replace(query, scheme="random", joint_batch=False)
  elif variant == "top_t_batches":
    query = dataclasses.replace(query, power_beta=None, random_rounds=0)
  elif variant == "fit_1_step":
    loop = dataclasses.replace(loop, reward_fit_steps=1)
  elif variant == "critic_refit":
    loop = dataclasses.replace(loop, critic_refit_epochs=8)
  elif variant == "no_labelling":
    # One round, at cycle 0 (in the untimed warm-up call); the timed calls never label.
    loop = dataclasses.replace(loop, label_every=10**6)
  query = dataclasses.replace(query, top_t=int(labels_per_round(loop).max()))
  return make_cycle(env, rl, make_optimizer(env, rl, pre.ppo), loop, pre.reward, query,
                    teacher_preset("oracle"))


def _start(variant: str, state0):
  """The variant's initial state, built from the full cycle's (one compile of ``init`` per env:
  every cycle variant has the same state shapes; the trainer takes its policy and envs)."""
  if variant == "rl_trainer":
    return RLState(policy=state0.policy, env=state0.env, iteration=jnp.zeros((), jnp.int32))
  return state0


def _measure_variant(pre, env, rl, variant: str, state0, key, repeats: int) -> dict:
  program, k = _make(pre, env, rl, variant), pre.loop.label_every
  keys = jax.random.split(key, (repeats + 1, k))
  t, compile_s, compiled, _ = _steady(program.run, _start(variant, state0), keys, repeats)
  steps = k * rl.num_envs * rl.unroll_length * env.action_repeat
  out = {"sps": steps / t, "ms_per_cycle": 1e3 * t / k, "compile_s": compile_s,
         "cycles_per_call": k, "call_s": t, **_CPU, "memory": _footprint(compiled)}
  if variant not in ("rl_trainer", "no_labelling"):
    # The exploration branch (LoopConfig.explore_fraction) steps the physics on the call's one
    # labelling round too; those steps are work, not counted in "sps" (the policy's steps).
    out["explore_env_steps_per_call"] = (pre.loop.explore_envs(rl.num_envs) * rl.unroll_length
                                         * env.action_repeat)
  return out


def _measure_seeds(pre, env, rl, init, seeds, key, repeats: int) -> dict:
  program, k = _make(pre, env, rl, "cycle"), pre.loop.label_every
  out = {}
  for s in seeds:
    k_init, k_run = jax.random.split(jax.random.fold_in(key, s))
    # Stacked single-seed inits: the same states as vmap(init), without compiling it again.
    states = jax.tree.map(lambda *x: jnp.stack(x), *[init(k) for k in jax.random.split(k_init, s)])
    keys = jax.random.split(k_run, (repeats + 1, s, k))
    t, compile_s, compiled, _ = _steady(program.run_seeds, states, keys, repeats)
    out[s] = {"s_per_call": t, "ms_per_cycle": 1e3 * t / k, "compile_s": compile_s, **_CPU,
              "memory": _footprint(compiled)}
    out[s]["relative_to_1"] = t / out[seeds[0]]["s_per_call"] if seeds[0] == 1 else None
    _log(f"  seeds {s}: {1e3 * t / k:.1f} ms/cycle, x{out[s]['relative_to_1'] or 0:.2f} of 1 seed,"
         f" compile {compile_s:.1f} s")
  return out


def _brax(name, pre, env, num_envs, backend, scale, seed) -> dict:
  ppo = pre.ppo
  p = dict(brax_name=BRAX_NAMES[name], episode_length=env.episode_length,
           action_repeat=env.action_repeat, unroll_length=pre.rl.unroll_length,
           num_minibatches=ppo.num_minibatches, num_updates_per_batch=ppo.num_updates_per_batch,
           discounting=ppo.discounting, learning_rate=ppo.learning_rate,
           entropy_cost=ppo.entropy_cost, reward_scaling=ppo.reward_scaling)
  per_update = num_envs * pre.rl.unroll_length * env.action_repeat
  timesteps = max(scale["brax_steps"], 12 * per_update)
  # num_evals=5: four training epochs of >= 3 updates. The last gives 'training/sps': Brax's
  # pmapped epoch compiles on its first call and, with jax >= 0.10 and the patched
  # device_put_replicated, again on its second (the inputs' sharding changes), so the first two
  # epochs include compilation.
  out = run_brax(p, num_envs, timesteps, backend, seed, env, num_evals=5,
                 num_eval_envs=scale["brax_eval_envs"], evaluate_policy=False)
  return {k: out[k] for k in ("env_steps", "sps", "epoch_sps", "walltime_s")}


def _fmt(x, spec=",.0f"):
  return "-" if x is None else format(x, spec)


def _print_tables(header, rows):
  print(f"\ndevice: {header['device']}   " + "   ".join(
      f"{k} {v}" for k, v in header["versions"].items() if v) + f"   {header['date']}")
  print(f"command: {header['command']}\n")
  cols = ("env", "envs", "cycle sps", "Brax PPO sps", "cycle / Brax", "our RL sps",
          "our RL / Brax", "physics sps", "cycle compile s", "cycle MiB (XLA)", "peak MiB",
          "4 seeds x", "16 seeds x")
  print("| " + " | ".join(cols) + " |")
  print("|" + "---|" * len(cols))
  for r in rows:
    if "cycle" not in r["variants"]:  # cut short after Brax's run (--brax-first)
      continue
    c, b = r["variants"]["cycle"], r.get("brax") or {}
    rl = r["variants"].get("rl_trainer")
    seeds = r.get("seeds") or {}
    peak = r.get("peak_bytes")
    cells = [r["env"], r["num_envs"], _fmt(c["sps"]), _fmt(b.get("sps")),
             _fmt(c["sps"] / b["sps"] if b.get("sps") else None, ".2f"),
             _fmt(rl["sps"] if rl else None),
             _fmt(rl["sps"] / b["sps"] if rl and b.get("sps") else None, ".2f"),
             _fmt(r["physics"]["sps"]), _fmt(c["compile_s"], ".1f"),
             _fmt(c["memory"].get("total_mib"), ",.1f"),
             _fmt(peak / 2**20 if peak else None, ",.0f"),
             _fmt(seeds.get(4, {}).get("relative_to_1"), ".2f"),
             _fmt(seeds.get(16, {}).get("relative_to_1"), ".2f")]
    print("| " + " | ".join(str(x) for x in cells) + " |")
  detailed = [r for r in rows if len(r["variants"]) > 1]
  if detailed:
    print("\nStage variants (ms per cycle; share = this variant's time / the full cycle's):\n")
    cols = ("env", "variant", "ms per cycle", "env steps/s", "share of cycle", "compile s")
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in detailed:
      full = r["variants"]["cycle"]["ms_per_cycle"]
      for v in VARIANTS:
        if v in r["variants"]:
          m = r["variants"][v]
          print(f"| {r['env']} | {v} | {m['ms_per_cycle']:,.1f} | {m['sps']:,.0f} | "
                f"{m['ms_per_cycle'] / full:.2f} | {m['compile_s']:.1f} |")


def main(argv=None):
  ap = argparse.ArgumentParser(description=__doc__,
                               formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--envs", nargs="+", default=["reacher", "hopper", "pendulum"],
                  choices=sorted(BRAX_NAMES) + ["point_nav"],
                  help="environments (point_nav: ours, pure JAX, without a Brax baseline)")
  ap.add_argument("--num-envs", type=int, default=2048,
                  help="parallel environments (a multiple of 32, the presets' minibatches)")
  ap.add_argument("--scale", default="full", choices=sorted(SCALES),
                  help="full: Brax 3M env steps, 3 repeats; small: Brax 0.1M steps, 2 repeats")
  ap.add_argument("--repeats", type=int, default=None, help="timed calls (default: the scale's)")
  ap.add_argument("--seeds", type=int, nargs="*", default=None,
                  help="vmapped seed counts (default: 1 4 16; none to skip)")
  ap.add_argument("--seed-envs", nargs="*", default=["reacher"],
                  help="envs whose seed scaling is measured (default: reacher)")
  ap.add_argument("--variant-envs", nargs="*", default=["reacher"],
                  help="envs whose stage variants are measured (default: reacher)")
  ap.add_argument("--variants", nargs="+", default=list(VARIANTS[1:]), choices=VARIANTS[1:],
                  help="which stage variants --variant-envs measure (default: all)")
  ap.add_argument("--no-brax", action="store_true", help="skip Brax's PPO")
  ap.add_argument("--brax-first", action="store_true",
                  help="run Brax's PPO before the cycle for each env (a call cut short by a time "
                       "limit then keeps Brax's number)")
  ap.add_argument("--backend", default="mjx")
  ap.add_argument("--seed", type=int, default=0)
  ap.add_argument("--deadline-min", type=float, default=None,
                  help="skip envs after the first, seed and variant measurements that would "
                       "start after this many minutes (default: the scale's)")
  ap.add_argument("--json", default=None, help="write the results here (after every step)")
  args = ap.parse_args(argv)
  if args.num_envs % 32:
    ap.error(f"--num-envs {args.num_envs} must be a multiple of 32 (the presets' minibatches)")
  scale = dict(SCALES[args.scale])
  repeats = args.repeats or scale["repeats"]
  args.deadline_min = args.deadline_min or scale["deadline_min"]
  seeds = tuple(scale["seeds"] if args.seeds is None else args.seeds)
  device = jax.devices()[0]
  header = {"device": f"{device.platform}: {device.device_kind} (x{jax.device_count()})",
            "versions": versions(), "python": platform.python_version(),
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "command": command_line(), "num_envs": args.num_envs,
            "scale": args.scale, "repeats": repeats, "backend": args.backend}
  _log(json.dumps(header))
  t_start = time.perf_counter()
  key = jax.random.PRNGKey(args.seed)
  rows, setups, inits, states0 = [], {}, {}, {}

  def save():
    header["elapsed_s"] = time.perf_counter() - t_start
    if args.json:  # after every measurement, so a timeout keeps what was measured
      with open(args.json, "w") as f:
        json.dump({**header, "rows": rows}, f, indent=1)

  def late(what: str) -> bool:
    over = time.perf_counter() - t_start > 60 * args.deadline_min
    if over:
      _log(f"skipping {what}: past --deadline-min {args.deadline_min}")
      header.setdefault("skipped", []).append(what)
    return over

  def brax_row(name, pre, env, row):
    if not args.no_brax and name in BRAX_NAMES:
      row["brax"] = _brax(name, pre, env, args.num_envs, args.backend, scale, args.seed)
      _log(f"[{name}] brax: {row['brax']['sps']:,.0f} env steps/s "
           f"({row['brax']['env_steps']:,} steps, {row['brax']['walltime_s']:.0f} s wall)")
      save()

  # The main table first (every env), then seed scaling and stage variants, so that a run cut
  # short keeps the headline numbers.
  for i, name in enumerate(args.envs):
    if i and late(name):
      continue
    k_env = jax.random.fold_in(key, i)
    pre, env, rl = setups[name] = _configs(name, args.num_envs, args.backend)
    row = {"env": name, "num_envs": args.num_envs, "unroll_length": rl.unroll_length,
           "action_repeat": env.action_repeat, "label_every": pre.loop.label_every,
           "env_steps_per_cycle": rl.num_envs * rl.unroll_length * env.action_repeat,
           "variants": {}}
    rows.append(row)
    if args.brax_first:
      brax_row(name, pre, env, row)
    inits[name] = init = jax.jit(_make(pre, env, rl, "cycle").init)
    t0 = time.perf_counter()
    states0[name] = state0 = jax.block_until_ready(init(k_env))
    row["init_s"] = time.perf_counter() - t0
    _log(f"[{name}] init (compile + run): {row['init_s']:.1f} s")
    row["physics"] = _physics(env, state0.env, rl.unroll_length, k_env, repeats)
    _log(f"[{name}] physics: {row['physics']['sps']:,.0f} env steps/s "
         f"(compile {row['physics']['compile_s']:.1f} s)")
    row["variants"]["cycle"] = m = _measure_variant(pre, env, rl, "cycle", state0, k_env,
                                                    repeats)
    row["peak_bytes"] = _peak_bytes()
    _log(f"[{name}] cycle: {m['sps']:,.0f} env steps/s, {m['ms_per_cycle']:,.1f} ms/cycle, "
         f"compile {m['compile_s']:.1f} s ({m['compile_cpu_s']:.1f} s CPU)")
    save()
    if not args.brax_first:
      brax_row(name, pre, env, row)
  for row in rows:
    name = row["env"]
    pre, env, rl = setups[name]
    k_env = jax.random.fold_in(key, args.envs.index(name))
    if seeds and name in args.seed_envs and not late(f"{name} seeds"):
      row["seeds"] = _measure_seeds(pre, env, rl, inits[name], seeds, k_env, repeats)
      row["peak_bytes_after_seeds"] = _peak_bytes()
      save()
    for v in [v for v in VARIANTS[1:] if v in args.variants] if name in args.variant_envs else ():
      if late(f"{name} {v}"):
        continue
      row["variants"][v] = m = _measure_variant(pre, env, rl, v, states0[name], k_env, repeats)
      _log(f"[{name}] {v}: {m['sps']:,.0f} env steps/s, {m['ms_per_cycle']:,.1f} ms/cycle, "
           f"compile {m['compile_s']:.1f} s ({m['compile_cpu_s']:.1f} s CPU)")
      save()
  _print_tables(header, rows)


if __name__ == "__main__":
  main()
