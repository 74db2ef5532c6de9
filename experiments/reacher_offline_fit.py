"""Can the BNN learn reacher's reward from oracle labels of given segments? (offline)

Rolls out reacher (Brax/MJX, episode 1000, action repeat 4) for one 250-step episode in 64
environments under i.i.d. uniform random actions scaled by ``--act-scale`` (``--mix``: half the
environments at that scale, half at a tenth of it), cuts ``--labels`` pairs of random 25-step
segments, labels them with the oracle (summed true reward), fits the default BNN reward model
r_hat(o, a) for ``--fit-steps`` Adam steps and reports:

- corr(r_hat, -dist), corr(r_hat, -||a||^2) over every step of the rollout;
- held-out pair accuracy (2,000 new pairs; with ``--mix``, pairs from the small-action half);
- the best-pose error: for 200 random targets, the fingertip's distance to the target at the
  joint-grid pose r_hat rates highest (``probe_reward.best_pose_error``); 0.109 is a tip at
  the base, small is a reward that points the arm at the target.

Usage:
  python experiments/reacher_offline_fit.py --labels 400 --act-scale 0.2 [--normalize] [--mix]
"""

from __future__ import annotations

import argparse


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("--labels", type=int, default=400)
  ap.add_argument("--act-scale", type=float, default=1.0)
  ap.add_argument("--mix", action="store_true")
  ap.add_argument("--normalize", action="store_true",
                  help="standardise r_hat's input by the rollout's statistics")
  ap.add_argument("--fit-steps", type=int, default=2000)
  ap.add_argument("--seed", type=int, default=0)
  a = ap.parse_args()

  import jax
  import jax.numpy as jnp
  import numpy as np

  from infomax import RewardConfig, TeacherConfig, label, make_env, make_reward_model
  from infomax.reward.buffer import add, init_buffer
  from infomax.reward.preference import answer_to_label
  from probe_reward import best_pose_error

  env = make_env("reacher", episode_length=1000, action_repeat=4)
  num_envs, horizon, seg_len = 64, 249, 25     # 249: the episode's last step would reset
  k_reset, k_act, k_pairs, k_fit, k_init, k_held = jax.random.split(jax.random.PRNGKey(a.seed), 6)
  scale = a.act_scale * jnp.where(jnp.arange(num_envs) < num_envs // 2, 1.0, 0.1 if a.mix else 1.0)

  def body(state, key):
    act = scale[:, None] * jax.random.uniform(key, (num_envs, 2), minval=-1.0, maxval=1.0)
    nxt = env.step(state, act)
    return nxt, (state.obs, act, nxt.reward)

  state = env.reset(jax.random.split(k_reset, num_envs))
  _, (obs, act, rew) = jax.jit(lambda s, k: jax.lax.scan(body, s, k))(
      state, jax.random.split(k_act, horizon))
  x = jnp.concatenate([obs, act], -1)                                # [T, B, D]
  flat = x.reshape(-1, x.shape[-1])
  mean, std = ((flat.mean(0), flat.std(0) + 1e-3) if a.normalize else
               (jnp.zeros(flat.shape[-1]), jnp.ones(flat.shape[-1])))
  xn = (x - mean) / std

  def pairs(key, n, low_env):
    k_env, k_time = jax.random.split(key)
    env_i = jax.random.randint(k_env, (n, 2), low_env, num_envs)
    steps = jax.random.randint(k_time, (n, 2), 0, horizon - seg_len)[..., None] + jnp.arange(seg_len)
    return xn[steps, env_i[..., None]], rew[steps, env_i[..., None]]     # [n,2,T,D], [n,2,T]

  seg, seg_rew = pairs(k_pairs, a.labels, 0)
  mu, answered = answer_to_label(label(TeacherConfig(), seg_rew, k_pairs).answer)  # the oracle
  model = make_reward_model(RewardConfig(), x.shape[-1])
  buffer = add(init_buffer(a.labels, seg_len, x.shape[-1]), seg[:, 0], seg[:, 1], mu, answered)
  fitted, _ = jax.jit(model.fit, static_argnums=3)(model.init(k_init), buffer, k_fit, a.fit_steps)

  hseg, hrew = pairs(k_held, 2000, num_envs // 2 if a.mix else 0)
  hret = hrew.sum(-1)
  pred = model.mean(fitted.params, hseg).sum(-1)
  accuracy = float(jnp.mean((pred[:, 0] > pred[:, 1]) == (hret[:, 0] > hret[:, 1])))
  r = np.asarray(model.mean(fitted.params, xn.reshape(-1, x.shape[-1])))
  raw = np.asarray(flat)
  dist = -np.linalg.norm(raw[:, 8:11], axis=1)
  ctrl = -(raw[:, 11:] ** 2).sum(1)
  # The grid's observations standardised as the fit's inputs were; its zero actions as they are.
  err, parked = best_pose_error(lambda rows: model.mean(fitted.params, jnp.concatenate(
      [(rows[:, :11] - mean[:11]) / std[:11], rows[:, 11:]], 1)), act_dim=2)
  print(f"labels {a.labels}, act scale {a.act_scale}{' (mixed with a tenth)' if a.mix else ''}, "
        f"normalize {a.normalize}: corr(r_hat, -dist) {np.corrcoef(r, dist)[0, 1]:.3f}, "
        f"corr(r_hat, -|a|^2) {np.corrcoef(r, ctrl)[0, 1]:.3f}, held-out accuracy {accuracy:.3f}, "
        f"best-pose error {err:.3f} (tip at the base {parked:.3f})")


if __name__ == "__main__":
  main()
