"""The preference-learning cycle (the seed's Algorithm 1) as one pure, compiled function.

``make_cycle(...) -> Cycle(init, step, run, run_seeds, ask, answer)``. One ``step(state, key)``:

1. roll out the policy in the batched environments (``rollout.collect``);
2. update the policy (PPO or TRPO) on the learned reward r_hat (``reward.policy_reward``: one
   posterior sample per update, or the posterior mean, normalised by running statistics);
3. on a labelling cycle (every ``label_every`` cycles, a ``lax.cond``): cut m candidate segments
   from this rollout, score their pairs with the query scheme, take the top t, have the synthetic
   teacher answer, append the answered pairs to the fixed-capacity label buffer, train the reward
   model for ``reward_fit_steps`` Adam steps and refit the tie model psi.

Nothing leaves the device inside a step; ``run(state, keys[K])`` scans K steps, and the host
reports progress between such chunks. Each round asks exactly ``labels_per_round(cfg)[r]``
queries (the mask of a static top-t), so a run asks exactly ``label_budget``; "can't tell"
answers are counted and dropped. Before the new labels are learned, the current model's accuracy
on them is measured (held-out by construction), with the Pearson correlation between predicted
and true returns of the round's candidate segments, the share of the round's kept labels that
are ties (``tie_share``) and the mean true-return gap of the asked pairs
(``asked_return_gap``); every cycle reports ``reward_scale``, the running standard deviation
that divides raw r_hat before the policy sees it.

A human teacher answers on the host, so with one the labelling cycles are split at the labelling
boundary: ``ask(state, key)`` runs the cycle up to the chosen pairs (a ``LabelRequest``, with the
physics positions to render them), the host collects the answers, and ``answer(state, request,
answers, key)`` finishes the cycle with them. With the same key and the oracle's answers the two
halves compute what ``step`` does; the cycles between rounds run as chunks of ``run_seeds``.
"""

from __future__ import annotations

import warnings
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

from infomax.config import LoopConfig, QueryConfig, RewardConfig, RLConfig
from infomax.envs.registry import Env, reset_envs
from infomax.labelers.synthetic import TeacherConfig, label
from infomax.policy.networks import ActExtras, PolicyOptimizer, PolicyState
from infomax.query.label_model import LabelModel
from infomax.query.selector import Query, QuerySelector, make_query_selector
from infomax.reward.buffer import LabelBuffer, add, init_buffer
from infomax.reward.model import RewardModel, make_reward_model
from infomax.reward.policy_reward import PolicyReward, RewardNormalizer, make_policy_reward
from infomax.reward.preference import ANSWER_CANT_TELL, answer_to_label, preference_probability
from infomax.reward.train import RewardState
from infomax.rollout import ActFn, collect, episode_stats, masked_mean
from infomax.types import PRNGKey, Transition

NAN = float("nan")


class FeatureNorm(NamedTuple):
  """Fixed statistics standardising r_hat's observation input (``RewardConfig.normalize_inputs``).

  Attributes:
    mean: [obs] mean of the first rollout's observations (zeros until set).
    std: [obs] their standard deviation, floored at ``_MIN_FEATURE_STD`` (ones until set).
    ready: bool scalar, whether the statistics have been taken (they are never updated after).
  """

  mean: jax.Array
  std: jax.Array
  ready: jax.Array


_MIN_FEATURE_STD = 1e-3


def init_feature_norm(observation_size: int) -> FeatureNorm:
  return FeatureNorm(mean=jnp.zeros((observation_size,)), std=jnp.ones((observation_size,)),
                     ready=jnp.zeros((), bool))


def take_feature_norm(norm: FeatureNorm, obs: jax.Array) -> FeatureNorm:
  """``norm`` unchanged if ready, else the statistics of ``obs`` [..., obs] over its leading axes."""
  flat = obs.reshape(-1, obs.shape[-1])
  fresh = FeatureNorm(mean=flat.mean(0), std=jnp.maximum(flat.std(0), _MIN_FEATURE_STD),
                      ready=jnp.ones((), bool))
  return jax.tree.map(lambda old, new: jnp.where(norm.ready, old, new), norm, fresh)


class CycleState(NamedTuple):
  """The full state of a run (a pytree: checkpointed as is).

  Attributes:
    policy: policy optimiser state (networks, optimiser, observation normaliser).
    reward: reward model training state.
    reward_norm: running moments of the policy reward.
    feature_norm: the fixed standardisation of r_hat's observation input.
    label_model: the tie model psi.
    labels: the label buffer D.
    env: batched environment state.
    cycle: cycles done, int32 scalar.
    queries: queries sent to the teacher so far, int32 scalar.
    skipped: "can't tell" answers so far (sent, not kept), int32 scalar.
    random_rounds: labelling rounds, from the first, that ask uniformly random pairs instead of
      the query scheme, int32 scalar: ``QueryConfig.random_rounds`` at ``init``. Per seed, it
      lets one vmapped program hold the scheme's seeds and random querying's
      (``as_random_scheme``): a seed whose value is at least the number of rounds asks what the
      random scheme asks, with the same keys.
  """

  policy: PolicyState
  reward: RewardState
  reward_norm: RewardNormalizer
  feature_norm: FeatureNorm
  label_model: LabelModel
  labels: LabelBuffer
  env: State
  cycle: jax.Array
  queries: jax.Array
  skipped: jax.Array
  random_rounds: jax.Array


class LabelRequest(NamedTuple):
  """A labelling round's queries, posed inside the cycle, waiting for the teacher's answers.

  Attributes:
    query: the top t pairs in decreasing score order (``Query``).
    asked: the pairs to answer, [t] bool: valid and within the round's share of the budget.
    qpos1: physics positions along the left segments, [t, T, nq] (to render them; see
      ``envs.physics_positions``); None when the rollout did not record them.
    qpos2: along the right segments, [t, T, nq], or None.
    return_correlation: Pearson correlation of predicted and true returns of the round's
      candidate segments, before the new labels (a diagnostic), scalar.
    cycle_metrics: the rollout's and the policy update's metrics of this cycle.
    explore_share: the fraction of the asked pairs' 2n segments cut from the exploration branch
      (``LoopConfig.explore_fraction``), scalar; NaN without a branch or with nothing asked.
    explore_candidates: the fraction of the round's candidate segments cut from the branch
      (what uniformly random pairs would give on average), scalar; NaN without a branch.
  """

  query: Query
  asked: jax.Array
  qpos1: jax.Array | None
  qpos2: jax.Array | None
  return_correlation: jax.Array
  cycle_metrics: dict
  explore_share: jax.Array
  explore_candidates: jax.Array


class _CycleKeys(NamedTuple):
  roll: PRNGKey
  reward: PRNGKey
  update: PRNGKey
  label: PRNGKey


class _RoundKeys(NamedTuple):
  propose: PRNGKey
  select: PRNGKey
  teach: PRNGKey
  fit: PRNGKey
  tie: PRNGKey
  eval: PRNGKey


class Cycle(NamedTuple):
  """The cycle as pure functions.

  Attributes:
    init: ``init(key) -> CycleState``.
    step: ``step(state, key) -> (state, metrics)``, one cycle.
    run: ``run(state, keys[K]) -> (state, metrics[K])``, a ``lax.scan`` of ``step``.
    run_seeds: ``run_seeds(states[S], keys[S, K]) -> (states, metrics[S, K])``: S seeds at once
      (vmapped), in step with one another. Prefer it to ``vmap(run)``: under ``vmap`` the
      labelling ``lax.cond`` would see a batched predicate and run both branches every cycle;
      here the cycle counter stays unbatched.
    ask: ``ask(state, key) -> (state, LabelRequest)``: a labelling cycle (``state.cycle %
      label_every == 0``) up to the chosen pairs, for a teacher outside the compiled program.
      ``key`` is the cycle's key, as ``step`` would take it. Vmap it: its one ``cond`` (random
      rounds or the scheme) becomes a select, the labelling schedule's is not in it.
    answer: ``answer(state, request, answers[t], key) -> (state, metrics)``: the rest of that
      cycle with the answers (``ANSWER_*`` codes; entries not ``asked`` are ignored) and the
      same ``key``.
  """

  init: Callable[[PRNGKey], CycleState]
  step: Callable[[CycleState, PRNGKey], tuple[CycleState, dict]]
  run: Callable[[CycleState, jax.Array], tuple[CycleState, dict]]
  run_seeds: Callable[[CycleState, jax.Array], tuple[CycleState, dict]]
  ask: Callable[[CycleState, PRNGKey], tuple[CycleState, LabelRequest]]
  answer: Callable[[CycleState, LabelRequest, jax.Array, PRNGKey], tuple[CycleState, dict]]
  optimizer: PolicyOptimizer
  reward_model: RewardModel
  selector: QuerySelector
  labels_per_round: np.ndarray


def labels_per_round(cfg: LoopConfig) -> np.ndarray:
  """Queries per labelling round, [rounds] int, summing exactly to ``cfg.label_budget``.

  constant: as even as integers allow; anneal: proportional to c / (c + r), c = anneal_scale *
  rounds. Shares are rounded by largest remainder, so the sum is exact.
  """
  rounds = cfg.num_rounds
  r = np.arange(rounds, dtype=np.float64)
  if cfg.schedule == "constant":
    w = np.ones(rounds)
  else:
    c = cfg.anneal_scale * rounds
    w = c / (c + r)
  share = cfg.label_budget * w / w.sum()
  out = np.floor(share).astype(np.int64)
  rest = cfg.label_budget - out.sum()
  out[np.argsort(-(share - out), kind="stable")[:rest]] += 1
  return out


def reward_view(data, norm: FeatureNorm, reward_cfg: RewardConfig):
  """The rollout as the reward model sees it: observations standardised by ``norm`` if
  ``reward_cfg.normalize_inputs`` (then clipped to +-``reward_cfg.input_clip`` where set),
  ``reward_cfg.hidden_obs`` entries zeroed, actions zeroed unless ``reward_cfg.use_action``.
  Shapes as ``data``'s."""
  if reward_cfg.normalize_inputs:
    obs = (data.obs - norm.mean) / norm.std
    if reward_cfg.input_clip is not None:
      obs = jnp.clip(obs, -reward_cfg.input_clip, reward_cfg.input_clip)
    data = data._replace(obs=obs)
  if reward_cfg.hidden_obs:
    data = data._replace(obs=data.obs.at[..., list(reward_cfg.hidden_obs)].set(0.0))
  if reward_cfg.use_action:
    return data
  return data._replace(action=jnp.zeros_like(data.action))


def _pearson(x: jax.Array, y: jax.Array) -> jax.Array:
  xc, yc = x - x.mean(), y - y.mean()
  return jnp.sum(xc * yc) / jnp.sqrt(jnp.sum(xc**2) * jnp.sum(yc**2) + 1e-12)


def explore_branch(env: Env, act: ActFn, loop: LoopConfig, env_state: State, data: Transition,
                   key: PRNGKey) -> Transition:
  """``data`` with the exploration branch appended along the env axis (``LoopConfig``).

  The branch starts from the first ``E = loop.explore_envs(B)`` environments of ``env_state``
  (where the unroll that made ``data`` ended), follows ``act`` (the policy) for
  ``loop.explore_lead`` steps, which are dropped, then takes ``T`` steps of i.i.d. actions
  uniform in [-explore_scale, explore_scale]^action_size. Those steps are recorded with zero
  ``log_prob`` and ``dist_params``, and with physics positions where ``data`` has them.

  Args:
    env: the batched environment.
    act: the policy, ``act(obs[E, obs_dim], key) -> (action, ActExtras)`` (``rollout.collect``).
    loop: ``explore_fraction``, ``explore_scale`` and ``explore_lead``.
    env_state: the B environments' state after the unroll.
    data: the unroll, a time-major [T, B] ``Transition``.
    key: PRNG key (the lead walks on ``fold_in(key, 1)``).

  Returns:
    a [T, B + E] ``Transition``: ``data``'s B environments, then the branch's E.
  """
  unroll_length, num_envs = data.done.shape
  branch_envs = loop.explore_envs(num_envs)

  def random_act(obs, k):
    action = loop.explore_scale * jax.random.uniform(
        k, (obs.shape[0], env.action_size), minval=-1.0, maxval=1.0)
    zeros = jnp.zeros(obs.shape[:1], action.dtype)
    params = jax.tree.map(lambda p: jnp.zeros(obs.shape[:1] + p.shape[2:], p.dtype),
                          data.dist_params)
    return action, ActExtras(raw_action=action, log_prob=zeros, dist_params=params)

  branch = jax.tree.map(lambda x: x[:branch_envs], env_state)
  if loop.explore_lead:
    branch, _ = collect(env, act, branch, jax.random.fold_in(key, 1), loop.explore_lead)
  _, extra = collect(env, random_act, branch, key, unroll_length,
                     record_qpos=data.qpos is not None)
  return jax.tree.map(lambda a, b: jnp.concatenate([a, b.astype(a.dtype)], axis=1), data, extra)


def as_random_scheme(state: CycleState) -> CycleState:
  """``state`` set to ask uniformly random pairs in every labelling round.

  The run is then the random scheme's (the same queries, from the same keys, as a cycle built
  with ``QueryConfig(scheme="random")``) while its program stays the configured scheme's, so
  vmapped seeds of both share one compiled program (``Cycle.run_seeds``): a paired comparison
  at the cost of one run where the device is latency-bound. Works on one state or a batch.
  """
  big = jnp.iinfo(jnp.int32).max
  return state._replace(random_rounds=jnp.full_like(state.random_rounds, big))


def make_cycle(env: Env, rl: RLConfig, optimizer: PolicyOptimizer, loop: LoopConfig,
               reward_cfg: RewardConfig, query_cfg: QueryConfig,
               teacher: TeacherConfig = TeacherConfig()) -> Cycle:
  """Composes environment, policy optimiser, reward model, query scheme and teacher.

  Args:
    env: the batched environment.
    rl: rollout sizes (``num_envs``, ``unroll_length``); ``num_iterations`` is unused here.
    optimizer: PPO or TRPO built for ``env`` and ``rl.num_envs``.
    loop: the cycle schedule and label budget.
    reward_cfg: the reward model.
    query_cfg: the query scheme; ``top_t`` must be at least the largest round's share.
    teacher: the synthetic teacher of ``step`` (``ask`` / ``answer`` leave answering to the host).

  Raises:
    ValueError: on inconsistent settings (the message names the value and what is allowed).
  """
  per_round = labels_per_round(loop)
  if per_round.max() > query_cfg.top_t:
    raise ValueError(
        f"top_t={query_cfg.top_t} is too small for the schedule: a round asks up to "
        f"{per_round.max()} labels (label_budget={loop.label_budget} over {loop.num_rounds} "
        f"rounds); allowed: top_t >= {per_round.max()}")
  if query_cfg.segment_length > rl.unroll_length:
    raise ValueError(f"segment_length={query_cfg.segment_length} is invalid; allowed: at most "
                     f"unroll_length={rl.unroll_length}")
  windows = (rl.unroll_length - query_cfg.segment_length + 1) * rl.num_envs
  if query_cfg.num_candidates > windows:
    raise ValueError(f"num_candidates={query_cfg.num_candidates} is invalid; allowed: at most "
                     f"{windows} segments of {query_cfg.segment_length} steps per rollout")
  explore_envs = loop.explore_envs(rl.num_envs)
  if (explore_envs and not loop.explore_lead
      and rl.unroll_length % env.agent_steps_per_episode == 0):
    # The branch starts where the unroll ended; here every unroll ends an episode (at its time
    # limit), so every branch starts from a reset state (point_nav's preset: the box's centre,
    # experiments/README.md, 2026-12-18).
    warnings.warn(
        f"explore_fraction={loop.explore_fraction}: unroll_length={rl.unroll_length} is a "
        f"multiple of the episode's {env.agent_steps_per_episode} agent steps, so every "
        "exploration branch starts from a reset state; its candidates show random actions at "
        "the start only (LoopConfig.explore_lead moves it along the policy's path)",
        stacklevel=2)
  if any(i >= env.observation_size for i in reward_cfg.hidden_obs):
    raise ValueError(f"hidden_obs={reward_cfg.hidden_obs} is invalid; allowed: indices below "
                     f"the observation size {env.observation_size}")
  feature_size = env.observation_size + env.action_size
  reward_model = make_reward_model(reward_cfg, feature_size)
  policy_reward: PolicyReward = make_policy_reward(reward_model, reward_cfg)

  if loop.critic_refit_epochs and optimizer.fit_value is None:
    raise ValueError(f"critic_refit_epochs={loop.critic_refit_epochs} needs an optimiser with "
                     "fit_value (PPO or TRPO); allowed with this one: 0")
  selector = make_query_selector(query_cfg, reward_cfg)
  # The first ``state.random_rounds`` rounds ask uniformly random pairs
  # (QueryConfig.random_rounds; per seed, ``as_random_scheme``).
  warmup = make_query_selector(query_cfg.warmup(), reward_cfg)
  schedule = jnp.asarray(per_round, jnp.int32)
  top_t = query_cfg.top_t

  def init(key: PRNGKey) -> CycleState:
    k_policy, k_reward, k_env = jax.random.split(key, 3)
    return CycleState(
        policy=optimizer.init(k_policy),
        reward=reward_model.init(k_reward),
        reward_norm=policy_reward.init(),
        feature_norm=init_feature_norm(env.observation_size),
        label_model=selector.init_label_model(),
        labels=init_buffer(max(loop.label_budget, top_t), query_cfg.segment_length, feature_size),
        env=reset_envs(env, rl.num_envs, k_env, rl.stagger_episodes),
        cycle=jnp.zeros((), jnp.int32), queries=jnp.zeros((), jnp.int32),
        skipped=jnp.zeros((), jnp.int32),
        random_rounds=jnp.asarray(query_cfg.random_rounds, jnp.int32))

  def explore(state: CycleState, data: Transition, key: PRNGKey) -> Transition:
    return explore_branch(env, lambda o, k: optimizer.act(state.policy, o, k), loop, state.env,
                          data, key)

  def pose(state: CycleState, data, keys: _RoundKeys, cycle: jax.Array,
           cycle_metrics: dict) -> LabelRequest:
    n = schedule[cycle // loop.label_every]
    if explore_envs:
      data = explore(state, data, jax.random.fold_in(keys.propose, 1))
    candidates = selector.propose(reward_view(data, state.feature_norm, reward_cfg), keys.propose)
    # Under run_seeds' vmap a per-seed random_rounds makes this a select: both rules are
    # scored every round (random's scores are one uniform draw).
    rnd = cycle // loop.label_every
    # QueryConfig.random_share_rounds: the share only in the first k scheme rounds (written as
    # a difference: as_random_scheme's random_rounds is int32's max, and a sum would wrap).
    mix = (True if query_cfg.random_share_rounds is None
           else rnd - state.random_rounds < query_cfg.random_share_rounds)
    query = jax.lax.cond(rnd < state.random_rounds, warmup.select, selector.select,
                         state.reward.params, state.label_model, candidates, keys.select, mix)
    asked = query.valid & (jnp.arange(top_t) < n)
    seg = candidates.segments
    seg_pred = reward_model.mean(state.reward.params, seg.features).sum(-1)
    corr = _pearson(seg_pred, seg.true_reward.sum(-1))
    explore_share = explore_candidates = jnp.asarray(NAN, jnp.float32)
    if explore_envs:
      # The branch's environments follow the policy's rl.num_envs in the batch (``explore``).
      from_branch = seg.env >= rl.num_envs                                      # [m]
      explore_candidates = jnp.mean(from_branch, dtype=jnp.float32)
      picked = from_branch[query.pairs] & asked[:, None]                        # [t, 2]
      explore_share = jnp.sum(picked) / (2.0 * jnp.sum(asked))                  # 0/0: NaN
    qpos1 = qpos2 = None
    if data.qpos is not None:
      steps = seg.time[:, None] + jnp.arange(query_cfg.segment_length)
      qpos = data.qpos[steps, seg.env[:, None]]                               # [m, T, nq]
      qpos1, qpos2 = qpos[query.pairs[:, 0]], qpos[query.pairs[:, 1]]
    return LabelRequest(query=query, asked=asked, qpos1=qpos1, qpos2=qpos2,
                        return_correlation=corr, cycle_metrics=cycle_metrics,
                        explore_share=explore_share, explore_candidates=explore_candidates)

  def learn(state: CycleState, request: LabelRequest, answer: jax.Array, keys: _RoundKeys):
    query, asked = request.query, request.asked
    mu, answered = answer_to_label(answer)
    keep = asked & answered
    # Held-out diagnostics, before the model sees these labels.
    pred = reward_model.predict(state.reward.params, jnp.stack([query.seg1, query.seg2]),
                                keys.eval)
    p_left = preference_probability(pred[:, 0].sum(-1), pred[:, 1].sum(-1)).mean(0)   # [t]
    decided = keep & (mu[:, 0] != mu[:, 1])
    correct = jnp.where(mu[:, 0] > mu[:, 1], p_left > 0.5, p_left < 0.5)
    # What the asked pairs were: the share of kept labels that are ties, and the mean true-return
    # gap |R(sigma^1) - R(sigma^2)| of the asked pairs (close calls have small gaps).
    gap = jnp.abs(query.true_reward1.sum(-1) - query.true_reward2.sum(-1))                  # [t]
    labels = add(state.labels, query.seg1, query.seg2, mu, keep)
    reward, fit_metrics = reward_model.fit(state.reward, labels, keys.fit, loop.reward_fit_steps)
    label_model = selector.fit_label_model(reward.params, labels, keys.tie)
    state = state._replace(
        reward=reward, labels=labels, label_model=label_model,
        queries=state.queries + jnp.sum(asked, dtype=jnp.int32),
        skipped=state.skipped + jnp.sum(asked & (answer == ANSWER_CANT_TELL), dtype=jnp.int32))
    metrics = {"heldout_accuracy": masked_mean(correct, decided),
               "return_correlation": request.return_correlation,
               "reward_loss": fit_metrics["loss"][-1], "top_score": query.score[0],
               "log_tie": label_model.log_tie, "explore_share": request.explore_share,
               "explore_candidates": request.explore_candidates,
               "tie_share": masked_mean(~decided, keep),
               "asked_return_gap": masked_mean(gap, asked)}
    return state, metrics

  def label_round(state: CycleState, data, k_label: PRNGKey, cycle: jax.Array):
    keys = _RoundKeys(*jax.random.split(k_label, 6))
    request = pose(state, data, keys, cycle, {})
    query = request.query
    answers = label(teacher, jnp.stack([query.true_reward1, query.true_reward2], 1), keys.teach)
    return learn(state, request, answers.answer, keys)

  def no_round(state: CycleState, data, key: PRNGKey, cycle: jax.Array):
    del data, key, cycle
    nan = jnp.asarray(NAN, jnp.float32)
    return state, {"heldout_accuracy": nan, "return_correlation": nan, "reward_loss": nan,
                   "top_score": nan, "log_tie": state.label_model.log_tie,
                   "explore_share": nan, "explore_candidates": nan, "tie_share": nan,
                   "asked_return_gap": nan}

  def refit_critic(policy, data: Transition, reward: jax.Array, key: PRNGKey, cycle: jax.Array):
    """LoopConfig.critic_refit_epochs: on the first cycle after a labelling round (the reward
    model was refitted at the end of the previous cycle), value-only epochs on this batch."""
    if not loop.critic_refit_epochs:
      return policy, {}
    after_round = (cycle > 0) & ((cycle - 1) % loop.label_every == 0)
    fit = lambda p: optimizer.fit_value(p, data, reward, key, loop.critic_refit_epochs)
    skip = lambda p: (p, {"refit_value_loss": jnp.asarray(NAN, jnp.float32)})
    return jax.lax.cond(after_round, fit, skip, policy)

  def act(state: CycleState, keys: _CycleKeys, cycle: jax.Array, record_qpos: bool = False):
    env_state, data = collect(env, lambda o, k: optimizer.act(state.policy, o, k), state.env,
                              keys.roll, rl.unroll_length, record_qpos=record_qpos)
    feature_norm = (take_feature_norm(state.feature_norm, data.obs)
                    if reward_cfg.normalize_inputs else state.feature_norm)
    seen = reward_view(data, feature_norm, reward_cfg)
    reward, reward_norm = policy_reward.reward(state.reward.params, state.reward_norm, seen.obs,
                                               seen.action, keys.reward)
    batch = data._replace(qpos=None)
    # A key folded from the update's, so that runs without the refit keep their streams.
    policy, refit_metrics = refit_critic(state.policy, batch, reward,
                                         jax.random.fold_in(keys.update, 1), cycle)
    policy, policy_metrics = optimizer.update(policy, batch, reward, keys.update)
    policy_metrics = {**policy_metrics, **refit_metrics}
    state = state._replace(policy=policy, reward_norm=reward_norm, feature_norm=feature_norm,
                           env=env_state)
    # The normalised policy reward of this batch: its std is near 1 while the running moments
    # follow r_hat; a jump in either tells that the value targets moved (a refit, or r_hat
    # extrapolating on new states).
    # reward_input_absmax: the largest |entry| of r_hat's observation input in the batch
    # (standardised where normalize_inputs): how far the policy's states lie from those that
    # fixed the standardisation.
    # reward_scale: sqrt of the running variance that divides raw r_hat (its scale for RL).
    reward_metrics = {"policy_reward_std": jnp.std(reward),
                      "reward_scale": jnp.sqrt(reward_norm.var),
                      "policy_reward_absmax": jnp.max(jnp.abs(reward)),
                      "reward_input_absmax": jnp.max(jnp.abs(seen.obs))}
    return state, data, {**policy_metrics, **reward_metrics, **episode_stats(data)}

  def finish(state: CycleState, cycle_metrics: dict, label_metrics: dict):
    state = state._replace(cycle=state.cycle + 1)
    metrics = {**cycle_metrics, **label_metrics, "queries": state.queries,
               "labels": state.labels.count, "skipped": state.skipped}
    return state, metrics

  def step_at(state: CycleState, key: PRNGKey, cycle: jax.Array):
    keys = _CycleKeys(*jax.random.split(key, 4))
    state, data, cycle_metrics = act(state, keys, cycle)
    is_round = cycle % loop.label_every == 0
    state, label_metrics = jax.lax.cond(is_round, label_round, no_round, state, data, keys.label,
                                         cycle)
    return finish(state, cycle_metrics, label_metrics)

  def ask(state: CycleState, key: PRNGKey):
    keys = _CycleKeys(*jax.random.split(key, 4))
    cycle = state.cycle
    state, data, cycle_metrics = act(state, keys, cycle, record_qpos=True)
    return state, pose(state, data, _RoundKeys(*jax.random.split(keys.label, 6)), cycle,
                       cycle_metrics)

  def answer(state: CycleState, request: LabelRequest, answers: jax.Array, key: PRNGKey):
    k_label = _CycleKeys(*jax.random.split(key, 4)).label
    state, label_metrics = learn(state, request, answers,
                                 _RoundKeys(*jax.random.split(k_label, 6)))
    return finish(state, request.cycle_metrics, label_metrics)

  def step(state: CycleState, key: PRNGKey):
    return step_at(state, key, state.cycle)

  def run(state: CycleState, keys: jax.Array):
    return jax.lax.scan(step, state, keys)

  def run_seeds(states: CycleState, keys: jax.Array):
    def body(carry, k):
      s, cycle = carry
      s, metrics = jax.vmap(step_at, in_axes=(0, 0, None))(s, k, cycle)
      return (s, cycle + 1), metrics

    (states, _), metrics = jax.lax.scan(body, (states, states.cycle[0]), jnp.swapaxes(keys, 0, 1))
    return states, jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), metrics)

  return Cycle(init=init, step=step, run=run, run_seeds=run_seeds, ask=ask, answer=answer,
               optimizer=optimizer,
               reward_model=reward_model, selector=selector, labels_per_round=per_round)
