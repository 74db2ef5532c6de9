"""PPO with a clipped surrogate (Schulman et al. 2017) on a reward given as an input.

The maths follows Brax's ``ppo.losses.compute_ppo_loss`` term for term (so that comparisons
against Brax's PPO differ only in code paths, not in the objective) and reuses Brax's GAE,
action distributions and running statistics. The loss is written here rather than called from
Brax because Brax's reads the reward from its own ``Transition`` layout; ours takes the reward to
optimise as an explicit [T, B] argument — the one seam through which a learned reward enters.
``tests/test_ppo.py`` checks that both losses agree on the same data.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from brax.training.agents.ppo.losses import compute_gae

from infomax import sharding
from infomax.config import PPOConfig
from infomax.policy import networks as nets
from infomax.types import PRNGKey, Transition


def clipped_surrogate(log_ratio: jax.Array, advantages: jax.Array, epsilon: float) -> jax.Array:
  """PPO's policy loss  -mean(min(rho A, clip(rho, 1 - eps, 1 + eps) A)),  rho = exp(log_ratio)."""
  rho = jnp.exp(log_ratio)
  return -jnp.mean(jnp.minimum(rho * advantages, jnp.clip(rho, 1 - epsilon, 1 + epsilon) * advantages))


def gae(data: Transition, reward: jax.Array, values: jax.Array, bootstrap: jax.Array,
        discounting: float, gae_lambda: float):
  """Generalised advantage estimation over a [T, B] batch (Brax's ``compute_gae``).

  Termination (no bootstrap) is ``done & ~truncation``; truncated steps carry no advantage.
  Targets are the lambda-returns vs_t = V_t + sum_k (gamma lambda)^k delta_{t+k} with
  delta_t = r_t + gamma V_{t+1} - V_t; the advantage is Brax's A_t = r_t + gamma vs_{t+1} - V_t
  (the usual GAE for lambda = 1).

  Returns:
    ``(vs, advantages)``, both [T, B]: value targets and advantages.
  """
  termination = data.done * (1 - data.truncation)
  return compute_gae(truncation=data.truncation, termination=termination, rewards=reward,
                     values=values, bootstrap_value=bootstrap, lambda_=gae_lambda,
                     discount=discounting)


def k3_kl(log_ratio: jax.Array) -> jax.Array:
  """KL(old || new) >= 0 from log rho = log pi_new - log pi_old on samples of the old policy:
  mean(rho - 1 - log rho), unbiased (Schulman's k3 estimator)."""
  return jnp.mean(jnp.expm1(log_ratio) - log_ratio)


def _values_and_targets(params: nets.PolicyParams, normalizer, data: Transition,
                        reward: jax.Array, networks: nets.PolicyNetworks, cfg: PPOConfig):
  """``(V, vs, A)``, each [T, B]: the value network on the batch, and the GAE targets and
  advantages (without gradient) of ``reward`` x ``reward_scaling`` from it."""
  values = networks.value_network.apply(normalizer, params.value, data.obs)
  bootstrap = networks.value_network.apply(normalizer, params.value, data.next_obs[-1])
  vs, adv = gae(data, reward * cfg.reward_scaling, values, bootstrap, cfg.discounting,
                cfg.gae_lambda)
  return values, vs, adv


def ppo_loss(params: nets.PolicyParams, normalizer, data: Transition, reward: jax.Array,
             key: PRNGKey, networks: nets.PolicyNetworks, cfg: PPOConfig):
  """Total PPO loss on a [T, B] batch: policy + vf_coefficient/2 * value MSE - entropy_cost * H.

  Returns:
    ``(loss, metrics)``.
  """
  dist = networks.parametric_action_distribution
  logits = networks.policy_network.apply(normalizer, params.policy, data.obs)
  values, vs, adv = _values_and_targets(params, normalizer, data, reward, networks, cfg)
  if cfg.normalize_advantage:
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
  log_ratio = dist.log_prob(logits, data.raw_action) - data.log_prob
  policy_loss = clipped_surrogate(log_ratio, adv, cfg.clipping_epsilon)
  v_loss = 0.5 * cfg.vf_coefficient * jnp.mean((vs - values) ** 2)
  entropy = jnp.mean(dist.entropy(logits, key))
  loss = policy_loss + v_loss - cfg.entropy_cost * entropy
  metrics = {"policy_loss": policy_loss, "value_loss": v_loss, "entropy": entropy,
             "approx_kl": jnp.mean(-log_ratio)}
  if cfg.target_kl is not None:
    metrics["kl"] = k3_kl(log_ratio)
  return loss, metrics


def value_loss(params: nets.PolicyParams, normalizer, data: Transition, reward: jax.Array,
               networks: nets.PolicyNetworks, cfg: PPOConfig) -> jax.Array:
  """PPO's value term alone, vf_coefficient/2 * mean((vs - V)^2), with the lambda-return
  targets vs taken (without gradient) from the current value network, as in ``ppo_loss``."""
  values, vs, _ = _values_and_targets(params, normalizer, data, reward, networks, cfg)
  return 0.5 * cfg.vf_coefficient * jnp.mean((vs - values) ** 2)


def shuffled_minibatches(tree, key: PRNGKey, num_minibatches: int):
  """Shuffles the B axis of [T, B, ...] leaves and splits it into [M, T, B/M, ...].

  Under a mesh (``sharding.shard``) each minibatch's B/M environments are split over the batch
  devices, so every device takes its share of every gradient step.
  """
  b = jax.tree.leaves(tree)[0].shape[1]
  perm = jax.random.permutation(key, b)

  def split(x):
    x = jnp.take(x, perm, axis=1)
    x = x.reshape(x.shape[:1] + (num_minibatches, b // num_minibatches) + x.shape[2:])
    return jnp.swapaxes(x, 0, 1)

  return sharding.constrain(
      jax.tree.map(split, tree), 2, "environments per minibatch (num_envs / minibatches)",
      allowed=f"num_envs a multiple of {num_minibatches} minibatches x {{n}} devices")


def _keep_policy_part(new_state, old_state, stopped: jax.Array):
  """``new_state`` with the policy's part of every ``PolicyParams``-shaped node (the parameters
  and Adam's moments) taken from ``old_state`` where ``stopped``: a stopped step leaves the
  policy as it was, as if the step had not been taken. Keeping the moments matters: the moments
  of steps taken at the frozen parameters, all on the same batch, build one steady direction,
  and the next batch's first steps move every weight by about the learning rate (seen: the
  policy stayed stopped for tens of batches)."""
  is_node = lambda x: isinstance(x, nets.PolicyParams)

  def keep(new, old):
    if not is_node(new):
      return new
    return new._replace(policy=jax.tree.map(lambda a, b: jnp.where(stopped, b, a),
                                            new.policy, old.policy))

  return jax.tree.map(keep, new_state, old_state, is_leaf=is_node)


class _StepCarry(NamedTuple):
  """What the minibatch steps of one update carry: the parameters, the optimiser state, and
  whether ``target_kl`` has stopped the policy for the rest of the batch (bool scalar)."""

  params: nets.PolicyParams
  opt_state: Any
  stopped: jax.Array


def make_ppo(observation_size: int, action_size: int, num_envs: int,
             cfg: PPOConfig = PPOConfig()) -> nets.PolicyOptimizer:
  """Builds PPO as a ``PolicyOptimizer``.

  Each ``update`` refreshes the observation statistics on the batch, then runs
  ``num_updates_per_batch`` epochs, each a shuffle of the B environments into
  ``num_minibatches`` minibatches of whole [T] trajectories and one Adam step per minibatch.
  With ``cfg.target_kl``, once a minibatch's ``kl`` (at the parameters before its step) exceeds
  it, that step and every later one of the batch leave the policy's parameters and its Adam
  moments as they are (the value network still steps); the metric ``policy_steps`` is the
  fraction of steps the policy took. The metric ``normalizer_kl`` is the KL estimate between
  the acting policy and the same parameters under the refreshed observation statistics, before
  any step: the part of an update's move that no step made.

  Raises:
    ValueError: if ``num_envs`` is not divisible by ``cfg.num_minibatches``.
  """
  if num_envs % cfg.num_minibatches:
    raise ValueError(f"num_envs={num_envs} must be divisible by num_minibatches="
                     f"{cfg.num_minibatches}")
  networks = nets.make_networks(observation_size, action_size, cfg.network)
  optimizer = optax.adam(cfg.learning_rate)
  if cfg.max_grad_norm is not None:
    optimizer = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optimizer)
  act, mode = nets.make_act(networks)
  grad_fn = jax.grad(ppo_loss, has_aux=True)

  def init(key: PRNGKey) -> nets.PolicyState:
    params, normalizer = nets.init_params(networks, observation_size, key)
    return nets.PolicyState(params=params, opt_state=optimizer.init(params),
                            normalizer=normalizer, num_updates=jnp.zeros((), jnp.int32))

  def update(state: nets.PolicyState, data: Transition, reward: jax.Array, key: PRNGKey):
    normalizer = nets.update_normalizer(cfg.network, state.normalizer, data.obs)
    # How far the observation statistics' refresh alone moves the policy from the one that
    # acted: KL(behaviour || the same parameters under the new statistics).
    logits0 = networks.policy_network.apply(normalizer, state.params.policy, data.obs)
    normalizer_kl = k3_kl(networks.parametric_action_distribution.log_prob(logits0, data.raw_action)
                          - data.log_prob)

    def minibatch_step(carry: _StepCarry, xs):
      (mb_data, mb_reward), k = xs
      grads, metrics = grad_fn(carry.params, normalizer, mb_data, mb_reward, k, networks, cfg)
      updates, opt_state = optimizer.update(grads, carry.opt_state, carry.params)
      new = _StepCarry(params=optax.apply_updates(carry.params, updates), opt_state=opt_state,
                       stopped=carry.stopped)
      if cfg.target_kl is not None:
        stopped = carry.stopped | (metrics["kl"] > cfg.target_kl)
        new = _keep_policy_part(new, carry, stopped)._replace(stopped=stopped)
        metrics["policy_steps"] = 1.0 - stopped.astype(jnp.float32)
      return new, metrics

    def epoch(carry, k):
      k_perm, k_loss = jax.random.split(k)
      batches = shuffled_minibatches((data, reward), k_perm, cfg.num_minibatches)
      return jax.lax.scan(minibatch_step, carry,
                          (batches, jax.random.split(k_loss, cfg.num_minibatches)))

    carry, metrics = jax.lax.scan(
        epoch, _StepCarry(params=state.params, opt_state=state.opt_state,
                          stopped=jnp.zeros((), bool)),
        jax.random.split(key, cfg.num_updates_per_batch))
    new_state = nets.PolicyState(params=carry.params, opt_state=carry.opt_state,
                                 normalizer=normalizer, num_updates=state.num_updates + 1)
    return new_state, {**jax.tree.map(jnp.mean, metrics), "normalizer_kl": normalizer_kl}

  value_grad = jax.value_and_grad(value_loss)

  def fit_value(state: nets.PolicyState, data: Transition, reward: jax.Array, key: PRNGKey,
                epochs: int):
    # The value term's gradient is zero on the policy's parameters, but Adam's moments would
    # still move them; _keep_policy_part leaves them (and their moments) as they were.
    def minibatch_step(carry: _StepCarry, mb):
      mb_data, mb_reward = mb
      loss, grads = value_grad(carry.params, state.normalizer, mb_data, mb_reward, networks, cfg)
      updates, opt_state = optimizer.update(grads, carry.opt_state, carry.params)
      new = _StepCarry(params=optax.apply_updates(carry.params, updates), opt_state=opt_state,
                       stopped=carry.stopped)
      return _keep_policy_part(new, carry, jnp.ones((), bool)), loss

    def epoch(carry, k):
      return jax.lax.scan(minibatch_step, carry,
                          shuffled_minibatches((data, reward), k, cfg.num_minibatches))

    carry, losses = jax.lax.scan(
        epoch, _StepCarry(params=state.params, opt_state=state.opt_state,
                          stopped=jnp.zeros((), bool)),
        jax.random.split(key, epochs))
    return (state._replace(params=carry.params, opt_state=carry.opt_state),
            {"refit_value_loss": losses[0, 0]})

  return nets.PolicyOptimizer(init=init, act=act, mode=mode, update=update, networks=networks,
                              fit_value=fit_value)
