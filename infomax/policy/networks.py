"""Policy/value networks and the policy-optimiser interface shared by PPO and TRPO.

The networks are Brax's own (``brax.training.agents.ppo.networks.make_ppo_networks``: flax MLPs,
observation normalisation by ``running_statistics``, tanh-Gaussian or Gaussian action
distributions), so a comparison against Brax's PPO differs only in the optimiser code.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from brax.training import distribution as brax_distribution
from brax.training import types as brax_types
from brax.training.acme import running_statistics, specs
from brax.training.agents.ppo import networks as ppo_networks
from flax import linen

from infomax.config import NetworkConfig
from infomax.types import Params, PRNGKey, Transition

PolicyNetworks = ppo_networks.PPONetworks

_ACTIVATIONS = {"relu": linen.relu, "swish": linen.swish, "tanh": linen.tanh, "elu": linen.elu}


class PolicyParams(NamedTuple):
  policy: Params
  value: Params


class PolicyState(NamedTuple):
  """Everything a policy optimiser carries between updates.

  Attributes:
    params: policy and value network parameters.
    opt_state: optax state (PPO: of both networks; TRPO: of the value network).
    normalizer: running observation statistics (``running_statistics.RunningStatisticsState``).
    num_updates: number of updates applied so far, int32 scalar.
  """

  params: PolicyParams
  opt_state: Any
  normalizer: running_statistics.RunningStatisticsState
  num_updates: jax.Array


class ActExtras(NamedTuple):
  """What a stochastic action step records for the optimiser: each leaf [B, ...]."""

  raw_action: jax.Array
  log_prob: jax.Array
  dist_params: jax.Array


class PolicyOptimizer(NamedTuple):
  """A policy optimiser as pure functions (all jit-compatible).

  Attributes:
    init: ``init(key) -> PolicyState``.
    act: ``act(state, obs[B, obs_dim], key) -> (action[B, act_dim], ActExtras)``, a sample.
    mode: ``mode(state, obs[B, obs_dim]) -> action[B, act_dim]``, the deterministic action.
    update: ``update(state, data: Transition[T, B], reward[T, B], key) -> (state, metrics)``.
      ``reward`` is the per-step reward to optimise; ``data.true_reward`` is never read, so a
      learned reward is substituted here and nowhere else.
    networks: the Brax ``PPONetworks`` in use.
    fit_value: ``fit_value(state, data: Transition[T, B], reward[T, B], key, epochs) ->
      (state, metrics)``: ``epochs`` (a Python int) epochs of steps on the value network
      alone, the policy's parameters (and their optimiser moments) unchanged; the metric
      ``refit_value_loss`` is the value loss at the first step. None where not provided.
  """

  init: Callable[[PRNGKey], PolicyState]
  act: Callable[[PolicyState, jax.Array, PRNGKey], tuple[jax.Array, ActExtras]]
  mode: Callable[[PolicyState, jax.Array], jax.Array]
  update: Callable[[PolicyState, Transition, jax.Array, PRNGKey], tuple[PolicyState, dict]]
  networks: PolicyNetworks
  fit_value: Callable[..., tuple[PolicyState, dict]] | None = None


def make_networks(observation_size: int, action_size: int, cfg: NetworkConfig) -> PolicyNetworks:
  """Brax PPO networks for the given sizes and ``NetworkConfig``."""
  # max_abs_value=None (obs_clip unset) is Brax's own default: no clipping.
  preprocess = (functools.partial(running_statistics.normalize, max_abs_value=cfg.obs_clip)
                if cfg.normalize_observations else brax_types.identity_observation_preprocessor)
  nets = ppo_networks.make_ppo_networks(
      observation_size,
      action_size,
      preprocess_observations_fn=preprocess,
      policy_hidden_layer_sizes=cfg.policy_hidden,
      value_hidden_layer_sizes=cfg.value_hidden,
      activation=_ACTIVATIONS[cfg.activation],
      distribution_type=cfg.distribution,
  )
  if cfg.distribution == "normal":
    return nets
  # Brax's make_ppo_networks does not take min_std; the distribution has no parameters of its own,
  # so swapping it keeps the networks and their parameter shapes.
  return nets.replace(parametric_action_distribution=brax_distribution.NormalTanhDistribution(
      event_size=action_size, min_std=cfg.min_std, var_scale=cfg.std_scale))


def init_params(networks: PolicyNetworks, observation_size: int, key: PRNGKey):
  """Initial ``(PolicyParams, normalizer)`` with separate keys for the two networks."""
  k_policy, k_value = jax.random.split(key)
  params = PolicyParams(policy=networks.policy_network.init(k_policy),
                        value=networks.value_network.init(k_value))
  normalizer = running_statistics.init_state(specs.Array((observation_size,), jnp.dtype("float32")))
  # Brax's Gaussian std parameter comes out weak-typed and an update makes it strong, so a jitted
  # chunk chained on its own output compiled again on each of its first calls.
  return jax.tree.map(lambda x: jnp.asarray(x, x.dtype), params), normalizer


def make_act(networks: PolicyNetworks):
  """Returns ``(act, mode)`` over a ``PolicyState`` (see ``PolicyOptimizer``)."""
  dist = networks.parametric_action_distribution

  def act(state: PolicyState, obs: jax.Array, key: PRNGKey):
    logits = networks.policy_network.apply(state.normalizer, state.params.policy, obs)
    raw = dist.sample_no_postprocessing(logits, key)
    extras = ActExtras(raw_action=raw, log_prob=dist.log_prob(logits, raw), dist_params=logits)
    return dist.postprocess(raw), extras

  def mode(state: PolicyState, obs: jax.Array):
    logits = networks.policy_network.apply(state.normalizer, state.params.policy, obs)
    return dist.mode(logits)

  return act, mode


def update_normalizer(networks_cfg: NetworkConfig, normalizer, obs: jax.Array):
  """Running-statistics update over all leading axes of ``obs`` (a no-op when disabled)."""
  if not networks_cfg.normalize_observations:
    return normalizer
  return running_statistics.update(normalizer, obs)
