"""Tuned settings per environment, kept apart from the environments themselves.

The MJX presets follow Brax's published PPO settings for these tasks (reward scaling, discount,
unroll length, minibatches, epochs, action repeat), with one unroll of every environment per
update and a moderate number of environments so that a CPU run finishes; on a GPU raise
``num_envs`` (Brax uses 2048) and ``num_iterations``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from infomax.config import (LoopConfig, NetworkConfig, PPOConfig, QueryConfig, RewardConfig,
                            RLConfig, TRPOConfig)

# The reward handed to the policy is the posterior mean: with one posterior sample per update
# (the seed's theta ~ q) the policy sees a different random reward each update and, on
# point_nav, did not move from the start in 120 cycles (2026-12-12, tests/test_loop.py setup);
# the mean reached the goal region. ``--policy-reward sample`` restores the seed's choice.
_REWARD = RewardConfig(policy_reward="mean")

# The BNN's KL weight (a tempered ELBO) on point_nav, pendulum and reacher: with the full KL of
# ~4,500 weights against at most a few hundred labels the posterior mean stayed near a linear
# function of the input (on point_nav a ridge whose peak left the visited region). Each preset
# below gives its own evidence. Hopper keeps 1: at 0.1 random rose (1,921 to 2,017) and infogain
# did not (2,032 to 1,995), at or above random at 6 of 10 budgets instead of 8 (CPU, 5 seeds,
# half the preset's size; none significant; 2026-12-17, experiments/README.md).
_KL_WEIGHT = 0.1

# Power batches (beta 1): the batch rule of every preset. Reacher and hopper (since 2026-12-22)
# draw them from the first round (no random rounds: the GPU runs below had none). On one H100 with many vmapped seeds, each rule against
# its random twin in one program (experiments/README.md, "many seeds on the GPU"): on hopper
# (half size, 32 seeds) the top t was behind random at every budget, paired-significantly at 4
# (-138 at 350 labels), and power batches were ahead at every budget (+45, none significant);
# power batches against the top t on the same seeds: ahead at every budget, paired-significantly
# at all 10 (+98..+163). On reacher (32 seeds) power batches were ahead of random at the last 6
# budgets, paired-significantly at 400 labels (+12.2, +5..+20), and ahead of the 10 top-t seeds of
# the earlier GPU run at every budget (significantly at the last 4, +32..+48) where random's two
# runs were level. The offline runs with the policy held fixed (2026-12-21) said why: the top t's
# batches reuse segments.
_POWER = dict(power_beta=1.0)

# The batch rule on point_nav and pendulum: the first 3 labelling rounds ask random pairs, later
# rounds draw the batch with probability proportional to the information gain (power
# acquisition, beta 1) instead of taking the top t. On the CPU (5 seeds, KL weight 0.1; equal
# to random's by construction: pendulum's first 3 budgets, point_nav's first) infogain was at
# or above random at 8 of 10 budgets on point_nav (3 of 10 with top-t) and at 7 of 10 on
# pendulum (0 of 10; final 989.8 against 960.4), none significantly worse. With 10 seeds
# (2026-12-18): point_nav 4 of 10 (top t 2 of 10, significantly worse at 99 labels), pendulum
# 7 of 10, both level with random at the end. On reacher it was not better (5 of 10 against 5
# random seeds; one seed fell late), and on hopper worse (3 of 10 at KL weight 0.1, against 8
# of 10 with top t at 1), so those first kept the seed's top t (experiments/README.md).
_POWER_AFTER_RANDOM = dict(_POWER, random_rounds=3)

# Pairs scored at once in a labelling round (2016 pairs of 64 candidates). 1024 held
# 1024 * 8 samples * |theta| gradient entries, ~840 MiB of temporaries, and on a 2-core CPU made
# the ranking take 1.7x the CPU time of 16 (7x the wall time on a shared machine; same scores to
# float rounding); on a GPU, 16 adds ~126 small sequential chunks, milliseconds per round
# (benchmarks/README.md, "What dominates the cycle").
_CHUNK = 16


@dataclasses.dataclass(frozen=True)
class Preset:
  """Environment overrides plus RL, optimiser and preference-loop settings for one task."""

  env_overrides: dict[str, Any]
  rl: RLConfig
  ppo: PPOConfig
  trpo: TRPOConfig
  loop: LoopConfig = LoopConfig()
  reward: RewardConfig = _REWARD
  query: QueryConfig = QueryConfig()
  # On an accelerator (``jax.default_backend() != "cpu"``) the CLI's defaults, where the command
  # line sets neither: Brax's 2048 environments, and the cycles (``num_cycles``) for them. None
  # keeps ``rl.num_envs`` / ``loop.num_cycles``, which are sized for a CPU.
  accelerator_num_envs: int | None = None
  accelerator_cycles: int | None = None

  def algo_config(self, algo: str) -> PPOConfig | TRPOConfig:
    return self.ppo if algo == "ppo" else self.trpo

  def default_sizes(self, accelerator: bool) -> tuple[int, int]:
    """(num_envs, num_cycles): the accelerator sizes where given and ``accelerator``, else the
    CPU sizes of ``rl`` and ``loop``."""
    if not accelerator:
      return self.rl.num_envs, self.loop.num_cycles
    return (self.accelerator_num_envs or self.rl.num_envs,
            self.accelerator_cycles or self.loop.num_cycles)


# point_nav: positions are bounded, so no observation normaliser (a running normaliser fitted on
# early, near-centre data makes the goal region look far out of distribution); a plain Gaussian
# policy (the env clips moves), since tanh squashing of 0.1-scaled moves stalls PPO here; and
# gamma = 0.9: the observation has no clock, so with gamma near 1 the value of a state depends
# mostly on the unobserved time left and the baseline is poor (0.99 learned 3-5x slower).
_POINT_NET = NetworkConfig(policy_hidden=(32, 32), value_hidden=(64, 64), distribution="normal",
                           normalize_observations=False)

_PRESETS = {
    "point_nav": Preset(
        env_overrides={"episode_length": 50},
        rl=RLConfig(num_envs=32, unroll_length=50, num_iterations=80),
        ppo=PPOConfig(learning_rate=1e-3, entropy_cost=1e-2, discounting=0.9,
                      reward_scaling=0.1, num_minibatches=4, network=_POINT_NET),
        trpo=TRPOConfig(max_kl=0.02, discounting=0.9, reward_scaling=0.1, network=_POINT_NET),
        loop=LoopConfig(num_cycles=120, label_budget=200, label_every=4),
        # The seed's reward is -||s - g||: r_hat(o), see RewardConfig.use_action. With the full
        # KL the learned reward's peak lay 1.1-1.9 from the goal in 3 of 11 runs at the moved
        # goal (1, -1.5); at _KL_WEIGHT 0.0-0.36 (4 seeds), and Figure 2's final return rose
        # from -30.7 (infogain) / -31.3 (random) to -17.6 / -17.8 (5 seeds, 2026-12-17).
        reward=dataclasses.replace(_REWARD, use_action=False, kl_weight=_KL_WEIGHT),
        query=QueryConfig(segment_length=25, num_candidates=64, chunk_size=_CHUNK,
                          **_POWER_AFTER_RANDOM),
    ),
    "pendulum": Preset(
        # Brax's pendulum pays 1 a step and ends the episode on a fall, so every segment ties
        # and a zero-mean learned reward makes staying up worth nothing. As Christiano et al.
        # (2017) did, a penalty instead of termination: a fall pays 0 instead of 1 and restarts
        # the pole within the same 1000-step episode (envs.registry.FallPenalty). A penalty of
        # 10 made true-reward PPO collapse late in 2 of 5 seeds; 1 kept all 5 at 1000 (CPU).
        env_overrides={"episode_length": 1000, "action_repeat": 1, "fall_penalty": 1.0,
                       "fall_terminates": False},
        rl=RLConfig(num_envs=256, unroll_length=20, num_iterations=100),
        ppo=PPOConfig(learning_rate=3e-4, entropy_cost=1e-2, discounting=0.97,
                      reward_scaling=10.0, num_minibatches=32, num_updates_per_batch=4),
        trpo=TRPOConfig(max_kl=0.01, discounting=0.97, reward_scaling=10.0),
        loop=LoopConfig(num_cycles=100, label_budget=400, label_every=5),
        # _KL_WEIGHT: at the half CPU scale (5 seeds, 200 labels) random went from 982.3 to
        # 989.4 and infogain from 902.6 to 960.4 (not significant; 2026-12-17).
        reward=dataclasses.replace(_REWARD, kl_weight=_KL_WEIGHT),
        query=QueryConfig(segment_length=20, num_candidates=64, chunk_size=_CHUNK,
                          **_POWER_AFTER_RANDOM),
        # 2048 x 20 = 40,960 env steps a cycle: 60 cycles are 2.5M, past the 2.1M at which
        # true-reward PPO reached 1000 on one H100.
        accelerator_num_envs=2048, accelerator_cycles=60,
    ),
    "reacher": Preset(
        env_overrides={"episode_length": 1000, "action_repeat": 4},
        rl=RLConfig(num_envs=256, unroll_length=50, num_iterations=100),
        # min_std 0.05 instead of Brax's 1e-3: with 1e-3 the policy's entropy fell steadily, then
        # one update's approx KL reached 1e2-1e4 and the return collapsed (true reward, 256 envs,
        # 100 cycles: training return -19.6 at cycle 40, -108 at 100, greedy eval -109.3); with
        # 0.05 the same run ended at a greedy eval of -10.3 (2026-12-12, CPU; benchmarks/README.md).
        # obs_clip 5: see the accelerator sizes below.
        ppo=PPOConfig(learning_rate=3e-4, entropy_cost=1e-3, discounting=0.95,
                      reward_scaling=5.0, num_minibatches=32, num_updates_per_batch=8,
                      network=NetworkConfig(min_std=0.05, obs_clip=5.0)),
        trpo=TRPOConfig(max_kl=0.01, discounting=0.95, reward_scaling=5.0),
        # Exploration candidates (half the batch branches off with small random actions on each
        # labelling round) and standardised r_hat inputs. Without them the policy parked the arm
        # (the early labels are decided by the control cost, the policy calms down and later
        # segments show no small-cost motion; greedy eval -97.2, tip 0.086 from the target).
        # With them, seeds 0 and 1 passed the end-to-end target on the CPU at cycle 70 (training
        # return -77.9 and -73.1 at cycle 100 against -83.5; eval -64.7 / -55.3), seed 2 did not
        # (-89.5; eval -62.3) (2026-12-13, experiments/README.md).
        loop=LoopConfig(num_cycles=100, label_budget=400, label_every=5, explore_fraction=0.5),
        # _KL_WEIGHT: on the CPU (5 seeds, same keys) infogain ended at -52.7 against -69.9 for
        # random, and against -73.0 (infogain) / -75.8 (random) with the full KL (5 seeds)
        # (2026-12-17, experiments/README.md).
        reward=dataclasses.replace(_REWARD, normalize_inputs=True, kl_weight=_KL_WEIGHT),
        query=QueryConfig(segment_length=25, num_candidates=64, chunk_size=_CHUNK, **_POWER),
        # 2048 x 50 x 4 = 409,600 env steps a cycle. True-reward PPO reached -42 at 21.3M on one
        # H100, but the preference run with the settings above was still rising at 60 cycles
        # (24.6M env steps; training return -119.2, eval -108.0), as the CPU runs were at cycle
        # 60. At 100 cycles (41M env steps) on one H100 (2026-12-21) it ran in 215 s to a
        # training return of -91.9 (eval -78.6), still rising, 87% of the way to true-reward
        # PPO's -27.7. At 150 cycles (61M env steps) on one H200 (2026-12-21) it passed 90% of
        # the way to true-reward PPO's (150 cycles, -27.3) at cycle 110, 218 s and 341 labels
        # in, and ended at -69.2 (eval -64.1). Seeds 1 and 2 passed at cycles 70 and 125, but
        # seed 1 collapsed after cycle 140 (a PPO run-away with a reward that still ranked the
        # segments well). Neither PPO's target_kl=0.2 nor rl.stagger_episodes is used: on seeds
        # 0-2 at these sizes each lost one seed of three too (target_kl: a run-away with the
        # policy stopped; staggered starts: two seeds ended higher than any here, -61.5 and
        # -60.7, one reward model failed), and on the CPU (4 seeds) neither ended higher
        # (2026-12-22, benchmarks/README.md, end to end). The policy's normalised observations
        # are clipped at 5 (obs_clip above, since 2026-12-22): on seeds 0-2 at these sizes (one
        # H100) every seed passed the target at cycles 100-110, no update's approx KL exceeded
        # 0.05 (the unclipped seeds 1-2 reached 451 and 43), and the runs ended at -70.9, -62.8
        # and -56.9 (eval -49.1, -51.0, -47.4) against -69.2, -349.7 and -66.5 (eval -64.1,
        # -241.1, -47.8). In a run-away the arm spins at full torque: r_hat's standardised joint
        # velocities reach 13-15 (2.4 otherwise), and the unclipped observation normaliser
        # follows those states (CPU, 2026-12-22).
        accelerator_num_envs=2048, accelerator_cycles=150,
    ),
    "hopper": Preset(
        # A fall (Brax's unhealthy posture) pays 0 instead of the healthy 1 and restarts the
        # hopper within its 1000-step episode, as on pendulum: with termination the zero-mean
        # learned reward can make ending an episode early pay (pendulum's runs, 2026-12-17). With
        # the true reward at 64 envs x 128k env steps on the CPU (2 seeds) PPO's greedy return
        # was 2,732 over 1,000 steps (forward speed about 1-1.8), with termination 353 (an
        # episode ends at the first fall) (2026-12-17, experiments/README.md).
        env_overrides={"episode_length": 1000, "action_repeat": 1, "fall_penalty": 1.0,
                       "fall_terminates": False},
        rl=RLConfig(num_envs=256, unroll_length=20, num_iterations=200),
        ppo=PPOConfig(learning_rate=3e-4, entropy_cost=1e-3, discounting=0.97,
                      reward_scaling=1.0, num_minibatches=32, num_updates_per_batch=4),
        trpo=TRPOConfig(max_kl=0.01, discounting=0.97, reward_scaling=1.0),
        loop=LoopConfig(num_cycles=200, label_budget=700, label_every=5),
        query=QueryConfig(segment_length=20, num_candidates=64, chunk_size=_CHUNK, **_POWER),
        # 2048 x 20 = 40,960 env steps a cycle: 250 cycles are 10M (Brax's hopper budget is
        # larger; untuned here).
        accelerator_num_envs=2048, accelerator_cycles=250,
    ),
}


def preset(env_name: str) -> Preset:
  """The preset for ``env_name``.

  Raises:
    ValueError: for an environment without a preset (the message lists those with one).
  """
  if env_name not in _PRESETS:
    raise ValueError(f"no preset for env {env_name!r}; valid: {', '.join(_PRESETS)}")
  return _PRESETS[env_name]
