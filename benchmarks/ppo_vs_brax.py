"""Our PPO against Brax's own ``ppo.train`` on the true reward, side by side on one device.

Both get the same environment (Brax's, MJX backend unless --backend says otherwise), the same
number of environments and env steps, the same networks (Brax's defaults) and the same PPO
hyperparameters. Brax is configured so that one update consumes exactly one unroll of every
environment (batch_size * num_minibatches == num_envs), which is our PPO's data layout.
Both final policies are evaluated by the same evaluator (``infomax.rl.evaluate``: one full
episode in fresh environments, deterministic and stochastic actions). Env steps per second are
measured after compilation, over the training iterations only.

Usage:
  python benchmarks/ppo_vs_brax.py                     # pendulum and reacher, default scale
  python benchmarks/ppo_vs_brax.py --envs pendulum --scale 0.1 --num-envs 256   # CPU smoke run
Writes a JSON record with --json PATH.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

# Brax 0.14.2's training agents call jax.device_put_replicated, removed in jax >= 0.10
# (brax issue #671). Restore it before brax.training.agents is imported.
if not hasattr(jax, "device_put_replicated"):
  jax.device_put_replicated = lambda x, devices: jax.tree.map(
      lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)

import brax  # noqa: E402
from brax import envs as brax_envs  # noqa: E402
from brax.training.agents.ppo import train as brax_ppo  # noqa: E402

from _record import command_line  # noqa: E402  (benchmarks/ is on sys.path as a script)
from infomax.config import PPOConfig, RLConfig  # noqa: E402
from infomax.envs import make_env  # noqa: E402
from infomax.rl import evaluate, make_trainer  # noqa: E402

# Brax's published PPO settings for these tasks (brax training notebook), with the data layout
# changed to one unroll per update; unroll_length is raised to keep the samples per update.
PRESETS = {
    "pendulum": dict(brax_name="inverted_pendulum", timesteps=2_000_000, episode_length=1000,
                     action_repeat=1, unroll_length=20, num_minibatches=32,
                     num_updates_per_batch=4, discounting=0.97, learning_rate=3e-4,
                     entropy_cost=1e-2, reward_scaling=10.0),
    "reacher": dict(brax_name="reacher", timesteps=20_000_000, episode_length=1000,
                    action_repeat=4, unroll_length=50, num_minibatches=32,
                    num_updates_per_batch=8, discounting=0.95, learning_rate=3e-4,
                    entropy_cost=1e-3, reward_scaling=5.0),
}


def _block(x):
  return jax.tree.map(lambda a: a.block_until_ready() if hasattr(a, "block_until_ready") else a, x)


def run_ours(name, p, num_envs, timesteps, backend, seed, chunks=4):
  env = make_env(name, episode_length=p["episode_length"], action_repeat=p["action_repeat"],
                 backend=backend)
  steps_per_iter = num_envs * p["unroll_length"] * p["action_repeat"]
  iters = max(chunks, math.ceil(timesteps / steps_per_iter / chunks) * chunks)
  cfg = RLConfig(num_envs=num_envs, unroll_length=p["unroll_length"], num_iterations=iters)
  ppo = PPOConfig(learning_rate=p["learning_rate"], entropy_cost=p["entropy_cost"],
                  discounting=p["discounting"], gae_lambda=0.95, clipping_epsilon=0.3,
                  num_minibatches=p["num_minibatches"],
                  num_updates_per_batch=p["num_updates_per_batch"],
                  reward_scaling=p["reward_scaling"])
  trainer = make_trainer(env, cfg, ppo)
  key = jax.random.PRNGKey(seed)
  k_init, k_train, k_eval = jax.random.split(key, 3)
  run = jax.jit(trainer.run)
  per_chunk = iters // chunks
  keys = jax.random.split(k_train, iters).reshape(chunks, per_chunk, -1)
  t0 = time.perf_counter()
  state = _block(jax.jit(trainer.init)(k_init))
  compiled = run.lower(state, keys[0]).compile()
  compile_s = time.perf_counter() - t0
  t0 = time.perf_counter()
  for c in range(chunks):
    state, metrics = compiled(state, keys[c])
  _block(state)
  train_s = time.perf_counter() - t0
  policy = lambda det: (lambda obs, k: trainer.optimizer.mode(state.policy, obs) if det
                        else trainer.optimizer.act(state.policy, obs, k)[0])
  ev = {det: float(jnp.mean(jax.jit(lambda k: evaluate(env, policy(det), k, 128))(k_eval)
                            ["episode_return"])) for det in (True, False)}
  return dict(env_steps=iters * steps_per_iter, compile_s=compile_s, train_s=train_s,
              sps=iters * steps_per_iter / train_s, eval_det=ev[True], eval_stoch=ev[False]), env


def run_brax(p, num_envs, timesteps, backend, seed, env, *, num_evals=5, num_eval_envs=128,
             evaluate_policy=True):
  """Brax's ``ppo.train`` on the true reward; ``evaluate_policy=False`` skips our evaluation of
  its final policy (a throughput-only run), ``num_evals`` >= 3 keeps a steady last epoch."""
  base = brax_envs.get_environment(p["brax_name"], backend=backend)
  times = [time.perf_counter()]
  brax_metrics = {}
  epoch_sps = []

  def progress(step, metrics):
    times.append(time.perf_counter())
    brax_metrics.update({k: float(v) for k, v in metrics.items() if np.ndim(v) == 0})
    if "training/sps" in metrics:
      epoch_sps.append(float(metrics["training/sps"]))

  make_policy, params, _ = brax_ppo.train(
      environment=base, num_timesteps=timesteps, num_evals=num_evals, episode_length=p["episode_length"],
      action_repeat=p["action_repeat"], num_envs=num_envs, batch_size=num_envs // p["num_minibatches"],
      num_minibatches=p["num_minibatches"], unroll_length=p["unroll_length"],
      num_updates_per_batch=p["num_updates_per_batch"], discounting=p["discounting"],
      learning_rate=p["learning_rate"], entropy_cost=p["entropy_cost"],
      reward_scaling=p["reward_scaling"], normalize_observations=True, gae_lambda=0.95,
      clipping_epsilon=0.3, seed=seed, progress_fn=progress, num_eval_envs=num_eval_envs)
  # Brax times each training epoch itself ('training/sps'); its first epoch includes compilation,
  # so the last of the four epochs is the steady-state figure, as ours is timed after compiling.
  k_eval = jax.random.split(jax.random.PRNGKey(seed), 3)[2]
  ev = {True: None, False: None}
  for det in (True, False) if evaluate_policy else ():
    pol = make_policy(params, deterministic=det)
    ev[det] = float(jnp.mean(jax.jit(lambda k: evaluate(env, lambda o, kk: pol(o, kk)[0], k, 128))(
        k_eval)["episode_return"]))
  return dict(env_steps=timesteps, sps=epoch_sps[-1] if epoch_sps else float("nan"),
              epoch_sps=epoch_sps,
              walltime_s=times[-1] - times[0], brax_eval=brax_metrics.get("eval/episode_reward"),
              eval_det=ev[True], eval_stoch=ev[False])


def main(argv=None):
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--envs", nargs="+", default=["pendulum", "reacher"], choices=sorted(PRESETS))
  ap.add_argument("--num-envs", type=int, default=2048)
  ap.add_argument("--scale", type=float, default=1.0, help="multiplier on each preset's env steps")
  ap.add_argument("--backend", default="mjx")
  ap.add_argument("--seed", type=int, default=0)
  ap.add_argument("--json", default=None, help="write the results here")
  args = ap.parse_args(argv)
  device = jax.devices()[0]
  header = dict(device=f"{device.platform}:{device.device_kind}", jax=jax.__version__,
                brax=brax.__version__,
                python=platform.python_version(), date=time.strftime("%Y-%m-%d"),
                command=command_line())
  print(json.dumps(header), flush=True)
  rows = []
  for name in args.envs:
    p = PRESETS[name]
    if args.num_envs % p["num_minibatches"]:
      ap.error(f"--num-envs {args.num_envs} must be divisible by {p['num_minibatches']}")
    timesteps = int(p["timesteps"] * args.scale)
    ours, env = run_ours(name, p, args.num_envs, timesteps, args.backend, args.seed)
    print(f"[{name}] ours: {ours}", flush=True)
    theirs = run_brax(p, args.num_envs, ours["env_steps"], args.backend, args.seed, env)
    print(f"[{name}] brax: {theirs}", flush=True)
    rows.append(dict(env=name, num_envs=args.num_envs, ours=ours, brax=theirs,
                     return_ratio=ours["eval_det"] / theirs["eval_det"] if theirs["eval_det"] else None,
                     sps_ratio=ours["sps"] / theirs["sps"]))
    if args.json:  # after every env, so a later failure keeps what was measured
      with open(args.json, "w") as f:
        json.dump(dict(header, rows=rows), f, indent=1)
  print()
  print(f"device: {header['device']}   jax {header['jax']}   brax {header['brax']}   {header['date']}")
  fmt = "{:<9} {:>7} {:>11} {:>12} {:>12} {:>12} {:>12} {:>11} {:>11} {:>7}"
  print(fmt.format("env", "envs", "env steps", "ours det", "brax det", "ours stoch", "brax stoch",
                   "ours sps", "brax sps", "sps x"))
  for r in rows:
    print(fmt.format(r["env"], r["num_envs"], r["ours"]["env_steps"], f"{r['ours']['eval_det']:.1f}",
                     f"{r['brax']['eval_det']:.1f}", f"{r['ours']['eval_stoch']:.1f}",
                     f"{r['brax']['eval_stoch']:.1f}", f"{r['ours']['sps']:.0f}",
                     f"{r['brax']['sps']:.0f}", f"{r['sps_ratio']:.2f}"))


if __name__ == "__main__":
  main()
