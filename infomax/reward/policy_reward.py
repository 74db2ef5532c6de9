"""The reward handed to RL: the learned r_hat(o, a), normalised by running statistics.

A preference model fixes the reward only up to an additive constant (P(sigma^1 > sigma^2)
depends on return differences alone) and its scale grows or shrinks as it is refitted, so the
raw r_hat is a poor RL signal. As Christiano et al. (2017) do, the reward is normalised to zero
mean and unit variance, here with exponentially weighted running moments of the rewards seen by
the policy, so the reward's scale stays put while the model changes:

    alpha = max(1 - decay, 1 / (n + 1)),     delta = mean_batch - m,
    m <- m + alpha delta,     v <- (1 - alpha) (v + alpha delta^2) + alpha var_batch,

after n earlier batches, and the policy optimises (r_hat - m) / sqrt(v + 1e-8), clipped to
[-c, c] where ``RewardConfig.clip`` = c is set. The 1 / (n + 1)
floor makes the first batches an exact pooled average (the first batch uses its own statistics);
``decay = 1`` keeps that equal weighting forever (cumulative statistics), smaller values forget
old models' rewards within about 1 / (1 - decay) updates.

The reward is the posterior-mean prediction, one posterior sample per policy update (the seed's
Algorithm 1, line 3: TRPO on r_hat_theta with theta ~ q), or a lower confidence bound

    r_lcb(x) = r_hat(x; mean) - k std_s[ r_s(x) - mean_x' r_s(x') ],

over S posterior samples (or the ensemble's members) r_s, each centred on its mean over the
batch (a preference model leaves each sample's additive offset free, and the offsets' spread is
no uncertainty about which states are better); ``RewardConfig.policy_reward`` chooses, and
``RewardConfig.pessimism`` is k. Inputs are (``Transition.obs``, ``Transition.action``): the
observation the action was taken in and the action, the same features the labelled segments
must carry.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from infomax.config import RewardConfig
from infomax.reward.model import RewardModel
from infomax.reward.networks import reward_inputs
from infomax.types import PRNGKey


class RewardNormalizer(NamedTuple):
  """Running moments of the raw learned reward (float32 scalars; ``count`` counts batches)."""

  mean: jax.Array
  var: jax.Array
  count: jax.Array


def init_normalizer() -> RewardNormalizer:
  """No batches seen: mean 0, variance 1."""
  return RewardNormalizer(mean=jnp.zeros(()), var=jnp.ones(()), count=jnp.zeros(()))


def update_normalizer(norm: RewardNormalizer, rewards: jax.Array, decay: float) -> RewardNormalizer:
  """Merges a batch of rewards (any shape) into the running moments (module docstring)."""
  alpha = jnp.maximum(1.0 - decay, 1.0 / (norm.count + 1.0))
  delta = jnp.mean(rewards) - norm.mean
  var = (1.0 - alpha) * (norm.var + alpha * jnp.square(delta)) + alpha * jnp.var(rewards)
  return RewardNormalizer(mean=norm.mean + alpha * delta, var=var, count=norm.count + 1.0)


def normalize(norm: RewardNormalizer, rewards: jax.Array) -> jax.Array:
  """(r - m) / sqrt(v + 1e-8), elementwise."""
  return (rewards - norm.mean) / jnp.sqrt(norm.var + 1e-8)


class PolicyReward(NamedTuple):
  """The learned reward for a policy update, as pure functions.

  Attributes:
    init: ``init() -> RewardNormalizer``.
    reward: ``reward(params, normalizer, obs [..., obs_dim], action [..., act_dim], key)
      -> (reward [...], normalizer)``: the raw reward (posterior mean, one posterior sample
      drawn from ``key`` and shared by the whole batch, or the lower confidence bound from
      samples drawn from ``key``), merged into the running moments, then
      normalised with the updated moments (and clipped, with ``RewardConfig.clip``). Call it
      once per policy update on the update's whole [T, B] batch, with a fresh key.
  """

  init: Callable[[], RewardNormalizer]
  reward: Callable[[Any, RewardNormalizer, jax.Array, jax.Array, PRNGKey],
                   tuple[jax.Array, RewardNormalizer]]


def lower_confidence_bound(model: RewardModel, params, x: jax.Array, key: PRNGKey,
                           pessimism: float) -> jax.Array:
  """r_hat(x; mean) - pessimism * std over samples of the batch-centred samples (module
  docstring). ``x`` [..., D]; returns [...]."""
  samples = model.predict(params, x, key)                           # [S, ...]
  axes = tuple(range(1, samples.ndim))
  centred = samples - jnp.mean(samples, axis=axes, keepdims=True)
  return model.mean(params, x) - pessimism * jnp.std(centred, axis=0)


def make_policy_reward(model: RewardModel, cfg: RewardConfig) -> PolicyReward:
  """The policy reward of ``model``, with mode ``cfg.policy_reward`` and ``cfg.norm_decay``."""

  def reward(params, normalizer: RewardNormalizer, obs: jax.Array, action: jax.Array,
             key: PRNGKey):
    x = reward_inputs(obs, action)
    if cfg.policy_reward == "mean":
      raw = model.mean(params, x)
    elif cfg.policy_reward == "lcb":
      raw = lower_confidence_bound(model, params, x, key, cfg.pessimism)
    else:
      raw = model.sample(params, x, key)
    normalizer = update_normalizer(normalizer, raw, cfg.norm_decay)
    reward = normalize(normalizer, raw)
    if cfg.clip is not None:
      reward = jnp.clip(reward, -cfg.clip, cfg.clip)
    return reward, normalizer

  return PolicyReward(init=init_normalizer, reward=reward)
