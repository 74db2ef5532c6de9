"""Frozen configuration dataclasses. Static choices (shapes, counts, algorithms) live here.

Every config validates itself in ``__post_init__`` and raises a ``ValueError`` naming the field,
the value and what is allowed. Configs are never mutated; use ``dataclasses.replace``.
"""

from __future__ import annotations

import dataclasses
from typing import Any
ACTIVATIONS = ("relu", "swish", "tanh", "elu")
DISTRIBUTIONS = ("tanh_normal", "normal")


def _check(cond: bool, field: str, value, allowed: str) -> None:
  if not cond:
    raise ValueError(f"{field}={value!r} is invalid; allowed: {allowed}")


def _positive(cfg, *fields: str) -> None:
  for f in fields:
    v = getattr(cfg, f)
    _check(v > 0, f, v, "a number > 0")


BRAX_MIN_STD = 1e-3
"""Brax's floor of the tanh-Gaussian policy's std (``NormalTanhDistribution``'s min_std)."""


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
  """Policy and value networks (Brax's ``make_ppo_networks``)."""

  policy_hidden: tuple[int, ...] = (32, 32, 32, 32)
  """Hidden layer widths of the policy MLP."""
  value_hidden: tuple[int, ...] = (256, 256, 256, 256, 256)
  """Hidden layer widths of the value MLP."""
  activation: str = "swish"
  """Hidden activation: relu, swish, tanh or elu."""
  distribution: str = "tanh_normal"
  """Action distribution: tanh_normal (squashed Gaussian) or normal (Gaussian, learned std)."""
  normalize_observations: bool = True
  """Normalise observations with running mean/std (Brax's running_statistics)."""
  obs_clip: float | None = None
  """With ``normalize_observations``: clip the normalised observations to [-obs_clip, obs_clip]
  (Brax's ``running_statistics.normalize(max_abs_value=...)``; Stable-Baselines3's VecNormalize
  clips at 10). On reacher at 5, the refresh of the statistics moved the policy by at most
  0.056 nats an update (``normalizer_kl``; 20-180 in a run-away without it), and PPO's approx
  KL stayed at most 8.4 against 51 (CPU, 4 seeds, 2026-12-22, benchmarks/README.md, end to
  end); at the GPU sizes (seeds 0-2) at most 0.05 against 451, and every seed reached the
  target. The reacher preset sets 5. None: no clipping, as Brax's PPO."""
  min_std: float = BRAX_MIN_STD
  """tanh_normal only: the pre-tanh Gaussian's std is softplus(raw) + min_std (Brax's default,
  1e-3). A larger floor keeps the policy's log-probabilities from becoming so sharp that one PPO
  update moves the policy far (seen on reacher: entropy falling to -5.7, then approx KL 1e4)."""
  std_scale: float = 1.0
  """tanh_normal only: Brax's ``var_scale``: the pre-tanh std is (softplus(raw) + min_std) *
  std_scale, so an untrained policy (raw ~ 0) starts at std ~ 0.69 * std_scale and the floor is
  min_std * std_scale. Below 1, the first rollouts' actions are smaller (0.4 on reacher, so that
  the first labels are not all decided by the control cost: no better, 2026-12-13)."""

  def __post_init__(self):
    object.__setattr__(self, "policy_hidden", tuple(int(h) for h in self.policy_hidden))
    object.__setattr__(self, "value_hidden", tuple(int(h) for h in self.value_hidden))
    _check(all(h > 0 for h in self.policy_hidden), "policy_hidden", self.policy_hidden,
           "positive layer widths")
    _check(all(h > 0 for h in self.value_hidden), "value_hidden", self.value_hidden,
           "positive layer widths")
    _check(self.activation in ACTIVATIONS, "activation", self.activation, ", ".join(ACTIVATIONS))
    _check(self.distribution in DISTRIBUTIONS, "distribution", self.distribution,
           ", ".join(DISTRIBUTIONS))
    _check(self.min_std > 0, "min_std", self.min_std, "a positive float")
    _check(self.obs_clip is None or self.obs_clip > 0, "obs_clip", self.obs_clip,
           "None or a number > 0")
    _check(self.std_scale > 0, "std_scale", self.std_scale, "a positive float")
    _check(self.distribution == "tanh_normal" or self.std_scale == 1.0, "std_scale",
           self.std_scale, "1.0 unless distribution is tanh_normal")
    _check(self.distribution == "tanh_normal" or self.min_std == BRAX_MIN_STD, "min_std",
           self.min_std, f"{BRAX_MIN_STD} (Brax's) unless distribution is tanh_normal")


@dataclasses.dataclass(frozen=True)
class PPOConfig:
  """Proximal policy optimisation (clipped surrogate), with Brax's parameter names."""

  learning_rate: float = 3e-4
  """Adam learning rate for policy and value."""
  entropy_cost: float = 1e-2
  """Weight of the entropy bonus."""
  discounting: float = 0.97
  """Discount factor gamma."""
  gae_lambda: float = 0.95
  """GAE lambda."""
  clipping_epsilon: float = 0.3
  """PPO ratio clip epsilon."""
  num_minibatches: int = 4
  """Minibatches per epoch; the number of environments must divide by it."""
  num_updates_per_batch: int = 4
  """Epochs over each rollout batch."""
  reward_scaling: float = 1.0
  """Multiplier applied to the reward before GAE."""
  normalize_advantage: bool = True
  """Standardise advantages within each minibatch."""
  vf_coefficient: float = 0.5
  """Weight of the value loss."""
  max_grad_norm: float | None = None
  """Clip gradients to this global norm (None: no clipping)."""
  target_kl: float | None = None
  """Stop the policy's steps for the rest of a batch once a minibatch's KL(old || new) estimate,
  mean(rho - 1 - log rho) over it before its step, exceeds this; the policy's parameters and
  Adam moments then stay as they are while the value function keeps training on every minibatch
  (as Stable-Baselines3's ``target_kl``, but only for the policy).
  None: never stop, as Brax's PPO."""
  network: NetworkConfig = NetworkConfig()

  def __post_init__(self):
    _positive(self, "learning_rate", "clipping_epsilon", "num_minibatches",
              "num_updates_per_batch", "reward_scaling", "vf_coefficient")
    _check(0 < self.discounting <= 1, "discounting", self.discounting, "0 < value <= 1")
    _check(0 <= self.gae_lambda <= 1, "gae_lambda", self.gae_lambda, "0 <= value <= 1")
    _check(self.entropy_cost >= 0, "entropy_cost", self.entropy_cost, "a number >= 0")
    _check(self.max_grad_norm is None or self.max_grad_norm > 0, "max_grad_norm",
           self.max_grad_norm, "None or a number > 0")
    _check(self.target_kl is None or self.target_kl > 0, "target_kl", self.target_kl,
           "None or a number > 0")


@dataclasses.dataclass(frozen=True)
class TRPOConfig:
  """Trust region policy optimisation (Schulman et al. 2015), the seed paper's optimiser."""

  max_kl: float = 0.01
  """Trust-region radius delta: mean KL(pi_old || pi_new) over the batch after a step."""
  cg_iters: int = 10
  """Conjugate-gradient iterations for the natural-gradient direction F^-1 g."""
  cg_damping: float = 0.1
  """Damping added to the Fisher-vector product (F + damping I) v."""
  backtrack_coeff: float = 0.8
  """Line-search step shrink factor."""
  backtrack_iters: int = 10
  """Line-search candidates tried (all evaluated at once, the first acceptable is taken)."""
  discounting: float = 0.97
  """Discount factor gamma."""
  gae_lambda: float = 0.95
  """GAE lambda."""
  reward_scaling: float = 1.0
  """Multiplier applied to the reward before GAE."""
  value_learning_rate: float = 1e-3
  """Adam learning rate of the value function regression."""
  value_epochs: int = 5
  """Epochs of value regression per batch."""
  value_minibatches: int = 4
  """Minibatches per value epoch; the number of environments must divide by it."""
  network: NetworkConfig = NetworkConfig()

  def __post_init__(self):
    _positive(self, "max_kl", "cg_iters", "backtrack_iters", "value_learning_rate",
              "value_epochs", "value_minibatches", "reward_scaling")
    _check(self.cg_damping >= 0, "cg_damping", self.cg_damping, "a number >= 0")
    _check(0 < self.backtrack_coeff < 1, "backtrack_coeff", self.backtrack_coeff, "0 < value < 1")
    _check(0 < self.discounting <= 1, "discounting", self.discounting, "0 < value <= 1")
    _check(0 <= self.gae_lambda <= 1, "gae_lambda", self.gae_lambda, "0 <= value <= 1")


@dataclasses.dataclass(frozen=True)
class RLConfig:
  """Rollout and schedule of reinforcement learning on a given reward."""

  num_envs: int = 64
  """Parallel environments per rollout."""
  unroll_length: int = 10
  """Steps per environment per rollout; one policy update per rollout."""
  num_iterations: int = 100
  """Rollout + update iterations."""
  algo: str = "ppo"
  """Policy optimiser: ppo or trpo."""
  stagger_episodes: bool = False
  """Start the environments at random points of their episodes (``envs.stagger_episodes``), so
  that every rollout shorter than an episode holds all of its phases, not the same one in every
  environment. The cut first episodes are left out of the return statistics."""

  def __post_init__(self):
    _positive(self, "num_envs", "unroll_length", "num_iterations")
    _check(self.algo in ("ppo", "trpo"), "algo", self.algo, "ppo, trpo")

  @property
  def env_steps_per_iteration(self) -> int:
    return self.num_envs * self.unroll_length


LABEL_SCHEDULES = ("constant", "anneal")


@dataclasses.dataclass(frozen=True)
class LoopConfig:
  """The preference-learning cycle's schedule (the seed's Algorithm 1)."""

  num_cycles: int = 100
  """Cycles of rollout + policy update (+ a labelling round on the schedule)."""
  label_budget: int = 200
  """N, the total number of queries sent to the labeller in the run (exactly)."""
  label_every: int = 5
  """A labelling round every n cycles, starting with cycle 0."""
  schedule: str = "anneal"
  """constant: the budget split evenly over the rounds; anneal: round r gets a share
  proportional to c / (c + r) with c = anneal_scale * rounds (Christiano et al. 2017 request
  labels at a rate proportional to 2e6 / (T + 2e6) after T env steps)."""
  anneal_scale: float = 0.25
  """c / rounds of the anneal schedule; larger is flatter."""
  reward_fit_steps: int = 100
  """Reward-model Adam steps after each labelling round."""
  critic_refit_epochs: int = 0
  """Epochs of value-function-only steps on the first rollout after each labelling round,
  before that cycle's policy update: the refit moves r_hat, so the critic's targets move with
  it, and PPO's advantages are then taken from a critic fitted to the old reward. With E > 0
  that cycle first runs E epochs (of the optimiser's value minibatches) regressing the value
  network alone on the new reward's targets (``PolicyOptimizer.fit_value``); the policy's
  parameters are left as they are. 0 (default): no refit, the seed's loop."""
  explore_fraction: float = 0.0
  """Exploration candidates: on a labelling round, the batch's first
  ``explore_envs(num_envs)`` = round(explore_fraction x num_envs) environments (at least one
  when the fraction is above 0) are also stepped, from their current states, for
  ``unroll_length`` steps with i.i.d. uniform random actions in [-explore_scale,
  explore_scale]. The candidate segments are cut from the policy's rollout and this branch
  together. The branch is thrown away afterwards: the policy goes on from its own states and
  never trains on it. It costs explore_envs x unroll_length x action_repeat env steps a round.
  0 (default): candidates from the policy's rollout only, as in the seed."""
  explore_scale: float = 0.2
  """Half-width of the exploration branch's uniform random actions (see ``explore_fraction``)."""
  explore_lead: int = 0
  """Agent steps the exploration branch first takes with the policy's own (sampled) actions,
  before its ``unroll_length`` random steps; only the random steps become candidates. Where
  every unroll ends an episode (point_nav's preset), the branch otherwise starts from a reset
  state every round; with a lead L it branches off L steps along the policy's path. Candidate
  windows never cross an episode's end, so keep L + segment_length within the episode: on
  point_nav (50-step episodes, 25-step segments) L = 10 leaves each branch environment 16
  windows, all off the start, while L = 25 leaves 2, one of them back at the start. It costs
  explore_envs x explore_lead x action_repeat more env steps a round. 0: the branch starts
  where the policy's unroll ended."""

  def __post_init__(self):
    _positive(self, "num_cycles", "label_budget", "label_every", "anneal_scale",
              "reward_fit_steps")
    _check(self.critic_refit_epochs >= 0, "critic_refit_epochs", self.critic_refit_epochs,
           "an integer >= 0")
    _check(0 <= self.explore_fraction <= 1, "explore_fraction", self.explore_fraction,
           "0 <= value <= 1")
    _check(0 < self.explore_scale <= 1, "explore_scale", self.explore_scale, "0 < value <= 1")
    _check(self.explore_lead >= 0, "explore_lead", self.explore_lead, "value >= 0")
    _check(self.schedule in LABEL_SCHEDULES, "schedule", self.schedule, ", ".join(LABEL_SCHEDULES))

  def explore_envs(self, num_envs: int) -> int:
    """Environments in the exploration branch for a batch of ``num_envs``."""
    if self.explore_fraction <= 0:
      return 0
    return max(1, round(self.explore_fraction * num_envs))

  @property
  def num_rounds(self) -> int:
    """Labelling rounds in the run: cycles 0, n, 2n, ... below num_cycles."""
    return -(-self.num_cycles // self.label_every)



# ---------------------------------------------------------------------------------------------
# Reward models (infomax.reward)

REWARD_MODELS = ("bnn", "mlp", "ensemble", "laplace")
POLICY_REWARD_MODES = ("mean", "sample", "lcb")


@dataclasses.dataclass(frozen=True)
class RewardConfig:
  """The learned reward r_hat(o, a): model, prior, training and the reward handed to RL."""

  model: str = "bnn"
  """bnn (mean-field Bayesian network, the method), mlp or ensemble (the baselines), or laplace
  (a Bayesian last layer: MAP features, full-covariance Gaussian output weights,
  ``reward.laplace``; its predictive spread is data-localised, the mean-field BNN's is not)."""
  hidden: tuple[int, ...] = (64, 64)
  """Hidden layer widths of the reward network (ReLU)."""
  learning_rate: float = 1e-3
  """Adam learning rate."""
  batch_size: int = 64
  """Labelled pairs per minibatch (drawn with replacement from the buffer's valid labels)."""
  prior_std: float = 0.2
  """bnn, laplace: sigma_p, the prior STANDARD DEVIATION of every weight and bias,
  p = N(0, sigma_p^2). The seed writes N(0, 0.2) without saying which; we read it as a
  standard deviation."""
  init_std: float = 0.01
  """bnn: initial posterior standard deviation softplus(rho_0) of the hidden layers' weights and
  biases; the output layer starts at a tenth of it, so that sampled returns start near 0."""
  num_samples: int = 4
  """bnn: posterior samples S per loss evaluation and, by default, per ``predict`` (laplace:
  per ``predict``)."""
  kl_weight: float = 1.0
  """bnn: beta in  loss = mean_batch NLL + beta KL(q || p) / |D|;  1 is -ELBO / |D| exactly.
  laplace: the same beta on the prior's log density (MAP) and on its precision."""
  local_reparam: bool = False
  """bnn: sample pre-activations (local reparameterisation) instead of weights in the loss."""
  ensemble_size: int = 5
  """ensemble: number of members K."""
  bootstrap: bool = True
  """ensemble: train each member on a Poisson bootstrap resample of the labels."""
  use_action: bool = True
  """Whether r_hat sees the action: False zeroes the action part of its input (o, a), so
  r_hat = r_hat(o), for tasks whose reward depends on the state alone (the seed's point
  navigation: -||s - g||). On point_nav r_hat(o, a) explained the preferences partly by the move
  direction, and its peak over positions lay 1.0-1.4 from the goal; r_hat(o) put it 0.1-0.4 from
  it (2 seeds, 200 labels, 2026-12-12)."""
  normalize_inputs: bool = False
  """Standardise the observation part of r_hat's input, (o - m) / s, with the mean m and standard
  deviation s (floored at 1e-3) of the first rollout's observations, then frozen for the rest of
  the run, so that the labels stored in D and every later prediction see the same function.
  Off, r_hat sees raw observations: reacher's joint velocities are tens of times its
  fingertip-to-target vector, the feature its reward depends on. On, the mean-field BNN's
  posterior std grows with the distance from m (its std depends on the input's magnitude), so
  it is smallest around the first rollout's states (tests/test_reward.py)."""
  input_clip: float | None = None
  """With ``normalize_inputs``: clip r_hat's standardised observation input to
  [-input_clip, input_clip], so that on states far outside the first rollout's (whose statistics
  standardise it) r_hat cannot extrapolate without bound. The same clip applies to the labelled
  segments, the candidates and the policy reward, so every prediction sees one function. On
  reacher at 5 it did not stop PPO's run-aways (CPU, seed 3, 2026-12-22: the policy reward was
  still 11-24 std out at the clipped states; benchmarks/README.md, end to end). None: no
  clipping."""
  hidden_obs: tuple[int, ...] = ()
  """Observation entries r_hat does not see (zeroed in its input, after ``normalize_inputs``),
  e.g. parts of the state that the agent cannot change. Reacher's observation holds the target's
  position (entries 4, 5) beside the fingertip-to-target vector (8-10): while the arm rests,
  the two are the same information, and preferences between resting arms can be explained by
  where the target happens to be, which no policy can change. Hiding 4, 5 did not get
  reacher's arm to the target either (2026-12-13, ``experiments/README.md``)."""
  policy_reward: str = "sample"
  """Reward handed to RL: sample (one posterior sample per policy update, as the seed does;
  a random member for the ensemble), mean (the posterior-mean / ensemble-mean prediction) or
  lcb (a lower confidence bound: the mean minus ``pessimism`` times the spread of the
  ``num_samples`` posterior samples, or of the ensemble's members, at each input, each sample
  centred on its mean over the batch first, since preferences leave a sample's offset free).
  lcb is meant to keep the policy from states where r_hat only extrapolates. On reacher with
  k = 2 no update's approx KL passed 0.67 on 4 CPU seeds (eval -59.8, as the preset's), but
  seed 3 run alone still ran away twice (2026-12-22, benchmarks/README.md, end to end)."""
  pessimism: float = 1.0
  """lcb: k in mean - k std."""
  norm_decay: float = 0.99
  """Decay of the running mean/variance that normalise the policy reward (0: each batch's own
  statistics; 1: equal weight to every batch so far)."""
  clip: float | None = None
  """Clip the normalised policy reward to [-clip, clip] (as Stable-Baselines3's VecNormalize
  clips its normalised rewards, there at 10). r_hat extrapolates on states its labels did not
  cover: on reacher a few states of a batch got 35-60 standard deviations at an episode's
  start, the value loss rose from about 2 to 600-950 and PPO's policy ran away. Clipping at 5
  did not stop that: the observation normaliser kept the run-away going, and it lasted longer
  (CPU, 2026-12-22, benchmarks/README.md, end to end; ``NetworkConfig.obs_clip`` did stop it).
  None: no clipping."""

  def __post_init__(self):
    object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
    object.__setattr__(self, "hidden_obs", tuple(int(i) for i in self.hidden_obs))
    _check(all(i >= 0 for i in self.hidden_obs) and
           len(set(self.hidden_obs)) == len(self.hidden_obs), "hidden_obs", self.hidden_obs,
           "distinct observation indices >= 0")
    _check(self.model in REWARD_MODELS, "model", self.model, ", ".join(REWARD_MODELS))
    _check(len(self.hidden) > 0 and all(h > 0 for h in self.hidden), "hidden", self.hidden,
           "one or more positive layer widths")
    _positive(self, "learning_rate", "batch_size", "prior_std", "init_std", "num_samples",
              "ensemble_size")
    _check(self.kl_weight >= 0, "kl_weight", self.kl_weight, "a number >= 0")
    _check(self.policy_reward in POLICY_REWARD_MODES, "policy_reward", self.policy_reward,
           ", ".join(POLICY_REWARD_MODES))
    _check(self.pessimism >= 0, "pessimism", self.pessimism, "a number >= 0")
    _check(0 <= self.norm_decay <= 1, "norm_decay", self.norm_decay, "0 <= value <= 1")
    _check(self.clip is None or self.clip > 0, "clip", self.clip, "None or a number > 0")
    _check(self.input_clip is None or self.input_clip > 0, "input_clip", self.input_clip,
           "None or a number > 0")
    _check(self.input_clip is None or self.normalize_inputs, "input_clip", self.input_clip,
           "None unless normalize_inputs=True (it clips the standardised input)")


# ---------------------------------------------------------------------------------------------
# Query selection (infomax.query)

QUERY_SCHEMES = ("infogain", "bald", "epig", "random", "ensemble")
IG_ESTIMATORS = ("second_order", "exact")
IG_SEGMENT_METHODS = ("gram", "gather")
MAX_QUERY_SEGMENTS = 46340
"""Largest number of candidate segments m: pair indices i * m + j stay below 2^31."""


@dataclasses.dataclass(frozen=True)
class QueryConfig:
  """Which segment pairs to send for labelling (the seed's Algorithm 1, lines 4-7 and 9)."""

  scheme: str = "infogain"
  """infogain (expected one-step KL of the posterior, the method), bald (exact mutual
  information I(mu; theta); with ``RewardConfig.model="ensemble"`` over the members as
  particles, the exact expected information gain of that posterior), epig (the information a
  label gives about the labels of ``num_targets`` random candidate pairs, ``query.epig``; BNN
  samples or ensemble members), random (uniform) or ensemble (disagreement of an ensemble)."""
  estimator: str = "second_order"
  """infogain: second_order (VIME's step lambda H^-1 g, KL ~ 1/2 lambda^2 g^T H^-1 g) or exact
  (a plain gradient step lambda g, then the closed-form KL)."""
  segment_method: str = "gram"
  """infogain with second_order: how the pairs of shared segments are scored
  (``info_gain.info_gain_terms_from_segments``). gram: one Gram matrix of the m S scaled
  per-segment gradients per round, then O(S^2) per pair; holds (m S)^2 more floats (12.8M at
  m = 448, S = 8). gather: every pair reads its two [S, |theta|] gradient rows, O(S |theta|) per
  pair. Equal up to float rounding; gram measured 2.4-4.3x faster on one CPU core at m = 46-448,
  S = 8 (benchmarks/README.md). The exact estimator always gathers."""
  step_size: float = 1.0
  """infogain: lambda. second_order: 1 is the Newton step on the one-label ELBO whose prior is
  the current posterior, and makes the KL match BALD to first order in the posterior variance;
  the ranking does not depend on it (the KL is lambda^2 times a score). exact: the plain step
  moves mu by lambda g, so lambda has units of a variance; use about sigma^2 (e.g. 1e-4 for
  sigma = 0.01) for a KL of the second-order estimator's scale."""
  num_samples: int = 8
  """infogain / bald / epig: posterior samples S, shared by every pair and outcome."""
  num_targets: int = 256
  """epig: target pairs M, drawn each round from the candidate pairs (at most all of them)."""
  chunk_size: int = 1024
  """Pairs (and candidate segments) scored at once; infogain holds chunk_size * S * |theta|
  gradient entries per chunk, besides the m * S * |theta| per-segment gradients of all m
  candidates (and, with segment_method gram, their (m S)^2 Gram matrix). Large chunks suit a
  GPU; on CPU one pair at a time (1) is fastest for independent pairs."""
  segment_length: int = 25
  """T, steps per segment."""
  num_candidates: int = 64
  """m, segments cut from the current rollouts."""
  candidate_envs: int | None = None
  """Environments the m segments are cut from: None for all of them, else this many, drawn
  anew each round, so that more candidate pairs share an episode (and its target, on reacher).
  If they hold fewer than m windows inside episodes, the rest are windows across episode
  boundaries, then windows of the other environments."""
  num_pairs: int | None = None
  """Candidate pairs scored per round: None for all m (m - 1) / 2, else a random subset of
  distinct pairs of this size."""
  top_t: int = 10
  """Pairs selected per round (the highest scores, no pair twice)."""
  log_tie_min: float = -10.0
  """Lower bound of psi = log nu of the tie model; with no ties in the data psi reaches it and
  p(tie) <= e^psi / 2 ~ 2e-5."""
  log_tie_max: float = 5.0
  """Upper bound of psi = log nu."""
  tie_fit_steps: int = 20
  """Newton steps of the tie model's maximum-likelihood fit."""
  power_beta: float | None = None
  """None (default): the top t pairs by score, as the seed does. beta > 0: power acquisition,
  t pairs drawn without replacement with probability proportional to score^beta (Kirsch et al.
  2023; ``candidates.power_scores``), then ``segment_reuse_penalty`` as usual."""
  random_rounds: int = 0
  """Labelling rounds, from the first, that ask uniformly random pairs before the scheme takes
  over (a random seed set, as pool-based active learning often starts): the scheme's scores
  mean little while the model has seen few labels. 0 (default): the scheme from the first
  round, as the seed does."""
  random_share: float = 0.0
  """0 (default): every asked pair is the scheme's. s in (0, 1): in the scheme's rounds (after
  ``random_rounds``) a share s of the asked pairs are uniformly random ones instead, the rest
  the scheme's best in order: slot i of the top t is random where floor((i + 1) s) >
  floor(i s), so the first n slots hold floor(n s) random pairs whatever n the round asks
  (``candidates.mix_random``). An uncertainty rule asks close calls (point_nav's BALD asked
  pairs with a true-return gap of about 3 against random's 7, experiments/README.md,
  2026-12-25); the random share keeps some wide-gap pairs in every batch."""
  random_share_rounds: int | None = None
  """None (default): ``random_share`` applies in every scheme round. k >= 1: only in the first k
  scheme rounds after ``random_rounds``, a softer switch from random pairs to the scheme's;
  later rounds ask the scheme's pairs alone."""
  segment_reuse_penalty: float = 1.0
  """Batch diversity of the top t: 1 (default) takes the t best pairs, as the seed does; below 1,
  a greedy pick multiplies a pair's score by this factor for every chosen pair it shares a
  segment with (0: reuse a segment only when no fresh pair is left;
  ``candidates.select_diverse``)."""
  joint_batch: bool = False
  """infogain on the last layer (``RewardConfig.model="laplace"``): False (default) takes the top
  t pairs by their own information gain, as the seed does; True picks them one by one, each by
  its information gain given the curvature of the pairs picked before it, so a batch does not
  spend t labels on one feature direction (``laplace_gain.laplace_joint_select``; with
  ``power_beta`` each pick is drawn as power acquisition draws)."""

  def __post_init__(self):
    _check(self.scheme in QUERY_SCHEMES, "scheme", self.scheme, ", ".join(QUERY_SCHEMES))
    _check(self.estimator in IG_ESTIMATORS, "estimator", self.estimator,
           ", ".join(IG_ESTIMATORS))
    _check(self.segment_method in IG_SEGMENT_METHODS, "segment_method", self.segment_method,
           ", ".join(IG_SEGMENT_METHODS))
    _positive(self, "step_size", "num_samples", "chunk_size", "segment_length", "top_t",
              "tie_fit_steps", "num_targets")
    _check(2 <= self.num_candidates <= MAX_QUERY_SEGMENTS, "num_candidates",
           self.num_candidates, f"an integer, 2 <= value <= {MAX_QUERY_SEGMENTS}")
    _check(self.candidate_envs is None or self.candidate_envs >= 1, "candidate_envs",
           self.candidate_envs, "None or an integer >= 1")
    all_pairs = self.num_candidates * (self.num_candidates - 1) // 2
    _check(self.num_pairs is None or 1 <= self.num_pairs <= all_pairs, "num_pairs",
           self.num_pairs, f"None or 1 <= value <= num_candidates * (num_candidates - 1) / 2 "
           f"= {all_pairs}")
    _check(self.top_t <= self.pairs_per_round, "top_t", self.top_t,
           f"at most the {self.pairs_per_round} candidate pairs per round")
    _check(self.log_tie_min < self.log_tie_max, "log_tie_min", self.log_tie_min,
           f"a number < log_tie_max = {self.log_tie_max}")
    _check(self.power_beta is None or self.power_beta > 0, "power_beta", self.power_beta,
           "None or a number > 0")
    _check(self.random_rounds >= 0, "random_rounds", self.random_rounds, "an integer >= 0")
    _check(0 <= self.random_share < 1, "random_share", self.random_share, "0 <= value < 1")
    _check(not self.joint_batch or self.random_share == 0, "random_share", self.random_share,
           "0 with joint_batch=True")
    _check(self.random_share_rounds is None or self.random_share_rounds >= 1,
           "random_share_rounds", self.random_share_rounds, "None or an integer >= 1")
    _check(self.random_share_rounds is None or self.random_share > 0, "random_share_rounds",
           self.random_share_rounds, "None while random_share=0 (there is no share to limit)")
    _check(0 <= self.segment_reuse_penalty <= 1, "segment_reuse_penalty",
           self.segment_reuse_penalty, "0 <= value <= 1")
    _check(not self.joint_batch or self.scheme == "infogain", "joint_batch", self.joint_batch,
           "False unless scheme='infogain'")
    _check(not self.joint_batch or self.segment_reuse_penalty == 1, "segment_reuse_penalty",
           self.segment_reuse_penalty, "1 with joint_batch=True (the joint gain spreads the batch)")

  def warmup(self) -> "QueryConfig":
    """The rule of the first ``random_rounds`` rounds: uniformly random pairs, top t (no power
    draws, no joint batch), the candidates as this config's."""
    return dataclasses.replace(self, scheme="random", power_beta=None, joint_batch=False,
                               random_rounds=0, random_share=0.0, random_share_rounds=None)

  @property
  def pairs_per_round(self) -> int:
    """N, the candidate pairs scored per round."""
    if self.num_pairs is None:
      return self.num_candidates * (self.num_candidates - 1) // 2
    return self.num_pairs


def parse_literal(text: str) -> Any:
  """``text`` as a Python literal (``ast.literal_eval``: 0.1, None, (64, 64), ...).

  Raises:
    ValueError: if it is not one.
  """
  import ast

  try:
    return ast.literal_eval(text)
  except (ValueError, SyntaxError):
    raise ValueError(f"{text!r} is not a Python literal (e.g. 0.1, None, (64, 64))") from None


def _parse_value(text: str, current: Any, where: str) -> Any:
  """``text`` read as the type of ``current`` (the field's present value)."""
  if isinstance(current, bool):
    low = text.strip().lower()
    if low in ("true", "1", "yes", "on"):
      return True
    if low in ("false", "0", "no", "off"):
      return False
    raise ValueError(f"{where}: {text!r} is not a bool (expected true or false)")
  if isinstance(current, (int, float)) and not isinstance(current, bool):
    kind = type(current)
    try:
      value = float(text) if kind is float else int(text)
    except ValueError:
      raise ValueError(f"{where}: {text!r} is not {'a float' if kind is float else 'an int'}") \
          from None
    return value
  if isinstance(current, str):
    return text
  try:  # Tuples, None and optional numbers: a Python literal.
    value = parse_literal(text)
  except ValueError as e:
    raise ValueError(f"{where}: {e}") from None
  if isinstance(current, tuple) and isinstance(value, list):
    value = tuple(value)
  return value


def override(cfg, path: str, text: str):
  """``cfg`` (a frozen config dataclass) with the field at dotted ``path`` set from ``text``.

  ``path`` may go through nested configs (``"network.min_std"`` on a ``PPOConfig``). The text is
  read as the type of the field's current value (bool, int, float, str; otherwise a Python
  literal), and the new config validates itself as usual. ``none`` (any case) sets a field
  whose type admits None (``power_beta: float | None``) to None.

  Raises:
    ValueError: for an unknown field (the message lists the valid ones), a value of the wrong
      type, or a value the config rejects.
  """
  head, _, rest = path.partition(".")
  names = [f.name for f in dataclasses.fields(cfg)]
  if head not in names:
    raise ValueError(f"{type(cfg).__name__} has no field {head!r}; valid: {', '.join(names)}")
  current = getattr(cfg, head)
  if rest:
    if not dataclasses.is_dataclass(current):
      raise ValueError(f"{type(cfg).__name__}.{head} is not a config with fields (got {rest!r})")
    value = override(current, rest, text)
  elif text.strip().lower() == "none" and _admits_none(cfg, head):
    value = None
  else:
    value = _parse_value(text, current, f"{type(cfg).__name__}.{head}")
  return dataclasses.replace(cfg, **{head: value})


def _admits_none(cfg, name: str) -> bool:
  """Whether ``cfg``'s field ``name`` is declared optional (``X | None``)."""
  import typing

  hint = typing.get_type_hints(type(cfg))[name]
  return type(None) in typing.get_args(hint)
