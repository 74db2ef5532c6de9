"""What a reacher run's learned reward encodes: r_hat against the two terms of the true reward.

Loads the newest checkpoint of a ``python -m infomax.run --env reacher --out DIR`` run, takes
every step of every labelled segment in its label buffer D, and compares the posterior-mean
reward r_hat(o_t, a_t) with reacher's two reward terms computed from the same features:
dist = -||fingertip - target|| (the observation's last three entries) and ctrl = -||a||^2. It
prints the correlations, a least-squares fit r_hat ~ alpha dist + beta ctrl + c with its R^2,
and the range of distances the labels covered. (Brax's dist term uses the observation after the
step; this uses the one the reward model sees, o_t, so it is off by one step.)

Usage:
  python experiments/probe_reward.py runs/reacher
"""

from __future__ import annotations

import argparse


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("out", help="a run's --out folder (config.json and checkpoints/)")
  a = ap.parse_args()

  import jax
  import jax.numpy as jnp
  import numpy as np

  from common import restore_cli_run

  args, setup, step, states = restore_cli_run(a.out, "reacher")
  program = setup.program
  obs_dim = setup.env.observation_size
  for s in range(args.seeds):
    state = jax.tree.map(lambda x: x[s], states)
    n = min(int(state.labels.count), state.labels.valid.shape[0])
    feats = np.concatenate([np.asarray(state.labels.seg1[:n]), np.asarray(state.labels.seg2[:n])])
    x = feats.reshape(-1, feats.shape[-1])
    r = np.asarray(program.reward_model.mean(state.reward.params, jnp.asarray(x)))
    obs, act = x[:, :obs_dim], x[:, obs_dim:]
    if setup.reward.normalize_inputs:
      obs = obs * np.asarray(state.feature_norm.std) + np.asarray(state.feature_norm.mean)
    dist = -np.linalg.norm(obs[:, -3:], axis=1)
    ctrl = -(act ** 2).sum(1)
    design = np.stack([dist, ctrl, np.ones_like(dist)], 1)
    coef, *_ = np.linalg.lstsq(design, r, rcond=None)
    r2 = 1 - np.mean((r - design @ coef) ** 2) / r.var()
    corr = lambda u: np.corrcoef(r, u)[0, 1] if u.std() > 0 else float("nan")  # noqa: E731
    print(f"{a.out} seed {args.seed + s}, cycle {step}, {n} labels, {len(r)} steps:")
    print(f"  corr(r_hat, dist) {corr(dist):.3f}  corr(r_hat, ctrl) {corr(ctrl):.3f}  "
          f"corr(r_hat, dist + ctrl) {corr(dist + ctrl):.3f}")
    print(f"  r_hat ~ {coef[0]:.3f} dist + {coef[1]:.3f} ctrl + {coef[2]:.3f}, R^2 {r2:.3f}")
    print(f"  ||tip - target|| in the labels: 5/50/95% {np.percentile(-dist, [5, 50, 95]).round(3)}")
    mean_, std_ = np.asarray(state.feature_norm.mean), np.asarray(state.feature_norm.std)

    def run_reward(raw):  # The run's r_hat on raw rows, seen as the loop's reward_view shows them.
      obs = raw[:, :obs_dim]
      if setup.reward.normalize_inputs:
        obs = (obs - mean_) / std_
      obs[:, list(setup.reward.hidden_obs)] = 0.0
      x = np.concatenate([obs, raw[:, obs_dim:]], 1).astype(np.float32)
      return program.reward_model.mean(state.reward.params, jnp.asarray(x))

    err, parked = best_pose_error(run_reward, x.shape[-1] - obs_dim)
    print(f"  r_hat's best arm pose (61x61 joint grid, at rest, zero action) for 200 random "
          f"targets: ||tip - target|| mean {err:.3f} (a tip at the base: {parked:.3f})")


def best_pose_error(reward_fn, act_dim: int) -> tuple[float, float]:
  """Where a reward puts the arm: for 200 random targets, the fingertip's distance to the target
  at the joint-grid pose that ``reward_fn`` rates highest (at rest, zero action), and the mean
  distance of a tip at the base (the targets' mean radius, ~0.1).

  ``reward_fn(x) -> [N]`` takes reacher's raw (observation, action) rows [N, 11 + act_dim]; any
  input standardisation or hiding is its own. Reacher's geometry: links of 0.1 and 0.11 from
  the base at the origin; elbow limits +-3.0 rad; targets uniform in radius on [0, 0.2] (Brax's
  ``_random_target``). Small when the reward encodes -||tip - target||.
  """
  import numpy as np

  t1, t2 = np.meshgrid(np.linspace(-np.pi, np.pi, 61), np.linspace(-3.0, 3.0, 61), indexing="ij")
  t1, t2 = t1.ravel(), t2.ravel()
  tip = np.stack([0.1 * np.cos(t1) + 0.11 * np.cos(t1 + t2),
                  0.1 * np.sin(t1) + 0.11 * np.sin(t1 + t2)], 1)
  rng = np.random.default_rng(0)
  errs, parked = [], []
  n = len(t1)
  for _ in range(200):
    rad, ang = 0.2 * rng.uniform(), rng.uniform(0, 2 * np.pi)
    target = np.array([rad * np.cos(ang), rad * np.sin(ang)])
    obs = np.concatenate([np.cos(t1)[:, None], np.cos(t2)[:, None], np.sin(t1)[:, None],
                          np.sin(t2)[:, None], np.broadcast_to(target, (n, 2)), np.zeros((n, 2)),
                          tip - target, np.zeros((n, 1))], 1)
    x = np.concatenate([obs, np.zeros((n, act_dim))], 1).astype(np.float32)
    errs.append(np.linalg.norm(tip[np.asarray(reward_fn(x)).argmax()] - target))
    parked.append(np.linalg.norm(target))
  return float(np.mean(errs)), float(np.mean(parked))

if __name__ == "__main__":
  main()
