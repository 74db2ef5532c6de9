"""infomax: information-maximising preference learning in JAX.

The curated public API. Every component is a NamedTuple of pure, jit-compatible functions over
typed pytrees; nothing runs at import.

Environments (``infomax.envs``)
  ``make_env(name, **overrides) -> Env``: batched pure ``reset(keys[B, 2])`` /
  ``step(state, action[B, A])`` for ``point_nav`` (the seed's 2-D task, pure JAX) and Brax/MJX
  ``reacher``, ``hopper``, ``pendulum``. ``state.reward`` is the true reward.
  ``reset_envs(env, B, key, stagger)``: B fresh environments, with ``stagger`` spread over their
  episodes' phases (``stagger_episodes``; the cut first episodes are marked partial).

Rollouts (``infomax.rollout``)
  ``collect(env, act, env_state, key, T) -> (env_state, Transition[T, B])``.

Policy optimisation (``infomax.policy``)
  ``make_ppo`` / ``make_trpo`` -> ``PolicyOptimizer(init, act, mode, update, networks,
  fit_value)`` with ``update(state, data[T, B], reward[T, B], key)``: the reward to optimise is
  an argument; ``fit_value(state, data, reward, key, epochs)`` steps the value network alone
  (the loop's ``LoopConfig.critic_refit_epochs``, after a reward refit).

True-reward RL (``infomax.rl``)
  ``make_trainer(env, RLConfig, PPOConfig | TRPOConfig) -> Trainer(init, step, run, run_seeds)``,
  ``make_optimizer(env, RLConfig, algo_config)`` and ``evaluate(env, policy, key, num_envs)``.

Reward models (``infomax.reward``)
  ``make_reward_model(RewardConfig, input_size) -> RewardModel``: the mean-field Gaussian BNN
  q(theta; phi) = N(mu, softplus(rho)^2) trained on the ELBO, the MLP / bootstrap-ensemble
  baselines, or a Bayesian last layer (``model="laplace"``: MAP features phi, output weights
  w ~ N(m, Sigma) with the full Laplace covariance), with the Bradley-Terry likelihood
  P(s1 > s2) = sigmoid(R1 - R2).

Query selection (``infomax.query``)
  ``make_query_selector(QueryConfig, RewardConfig) -> QuerySelector``: expected information gain
  sum_mu p(mu) KL(q(phi'_mu) || q(phi)), BALD I(mu; theta), EPIG E_tau I(mu; mu*_tau) (what a
  label tells about the labels of the round's pairs), random, ensemble disagreement; BALD and
  EPIG also over an ensemble's members as particles; on the last layer, information gain in
  closed form (a rank-one Newton update of N(m, Sigma)); top-t or power-acquisition batches.

Teachers (``infomax.labelers``)
  ``label(TeacherConfig, true_rewards[t, 2, T], key)``: the seed's oracle and B-Pref's knobs.

The cycle (``infomax.loop``)
  ``make_cycle(env, RLConfig, optimizer, LoopConfig, RewardConfig, QueryConfig, TeacherConfig)
  -> Cycle(init, step, run, run_seeds)``: rollout, policy update on r_hat, query, label, reward
  fit, as one pure function. ``explore_branch(env, act, LoopConfig, env_state, data[T, B], key)
  -> data[T, B + E]``: the candidates' exploration branch appended to a rollout.
  ``as_random_scheme(state) -> state``: that seed asks uniformly random pairs in every round
  (the random scheme's queries, same keys) inside the configured scheme's program, so
  ``run_seeds`` runs a scheme and its random baseline, paired by seed, as one program.

Several devices and hosts (``infomax.sharding``)
  ``shard(cycle_or_trainer, make_mesh(num_devices, seed_devices)) -> ShardedProgram``: the same
  functions compiled for a ``("seeds", "batch")`` mesh, environments and candidate pairs split
  over ``batch``, seeds over ``seeds``, parameters replicated.
"""

from infomax.config import (LoopConfig, NetworkConfig, PPOConfig, QueryConfig, RewardConfig,
                            RLConfig, TRPOConfig)
from infomax.envs import ENV_NAMES, Env, make_env, reset_envs
from infomax.labelers import TeacherConfig, label, teacher_preset
from infomax.loop import (Cycle, CycleState, as_random_scheme, explore_branch, labels_per_round,
                          make_cycle)
from infomax.policy import PolicyOptimizer, PolicyState, make_ppo, make_trpo
from infomax.presets import Preset, preset
from infomax.query import QuerySelector, make_query_selector
from infomax.reward import LabelBuffer, LastLayer, MeanField, RewardModel, make_reward_model
from infomax.rl import RLState, Trainer, evaluate, make_optimizer, make_trainer
from infomax.rollout import collect, episode_stats
from infomax.types import Transition

__all__ = [
    "Cycle", "CycleState", "ENV_NAMES", "Env", "LabelBuffer", "LastLayer", "LoopConfig",
    "MeanField", "NetworkConfig", "PPOConfig", "PolicyOptimizer", "PolicyState", "Preset",
    "QueryConfig", "QuerySelector", "RLConfig", "RLState", "RewardConfig", "RewardModel",
    "TRPOConfig", "TeacherConfig", "Trainer", "Transition", "as_random_scheme", "collect",
    "episode_stats", "evaluate", "explore_branch", "label", "labels_per_round", "make_cycle",
    "make_env", "make_optimizer", "make_ppo", "make_query_selector", "make_reward_model",
    "make_trainer", "make_trpo", "preset", "reset_envs", "teacher_preset",
]
