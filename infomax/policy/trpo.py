"""TRPO (Schulman et al. 2015), the seed paper's policy optimiser, on a reward given as input.

Natural-gradient step: maximise the surrogate L(theta) = mean(exp(log pi_theta - log pi_b) A)
subject to mean KL(pi_old || pi_theta) <= delta. With g = grad L and F the Fisher matrix (the
Hessian of the mean KL at theta_old), the direction is x = F^-1 g, solved by conjugate gradient
on Fisher-vector products F v = d/d eps grad KL(theta_old + eps v) (``jax.jvp`` of ``jax.grad``),
scaled to the trust-region boundary beta = sqrt(2 delta / x^T F x). A backtracking line search
over theta_old + c^j beta x, j = 0..n-1 (all candidates evaluated at once with ``vmap``) takes the
first step that keeps KL <= delta and improves L; if none does, the policy stays unchanged.
The value function is fitted by Adam regression on the GAE targets.

The observation normaliser is refreshed after the step, so the trust region is measured with the
same normaliser that produced the behaviour distribution.
"""

from __future__ import annotations

import distrax
import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from infomax.config import TRPOConfig
from infomax.policy import networks as nets
from infomax.policy.ppo import gae, shuffled_minibatches
from infomax.types import PRNGKey, Transition


def conjugate_gradient(matvec, b: jax.Array, iters: int) -> jax.Array:
  """Solves A x = b for symmetric positive-definite A given as ``matvec`` (``jax.scipy`` CG)."""
  x, _ = jax.scipy.sparse.linalg.cg(matvec, b, maxiter=iters, tol=1e-10)
  return x


def gaussian_kl(dist, old_params, new_params) -> jax.Array:
  """Per-state KL(pi_old || pi_new) of the pre-squashing Gaussians, [...].

  The tanh squashing is a bijection, so this equals the KL of the squashed distributions.
  """
  old = dist.create_dist(old_params)
  new = dist.create_dist(new_params)
  return distrax.MultivariateNormalDiag(old.loc, old.scale).kl_divergence(
      distrax.MultivariateNormalDiag(new.loc, new.scale))


def make_trpo(observation_size: int, action_size: int, num_envs: int,
              cfg: TRPOConfig = TRPOConfig()) -> nets.PolicyOptimizer:
  """Builds TRPO as a ``PolicyOptimizer`` (see the module docstring for the step).

  Metrics: ``surrogate_gain`` (improvement of L), ``kl`` (mean KL after the step),
  ``step_fraction`` (accepted line-search fraction, 0 if rejected), ``value_loss``.

  Raises:
    ValueError: if ``num_envs`` is not divisible by ``cfg.value_minibatches``.
  """
  if num_envs % cfg.value_minibatches:
    raise ValueError(f"num_envs={num_envs} must be divisible by value_minibatches="
                     f"{cfg.value_minibatches}")
  networks = nets.make_networks(observation_size, action_size, cfg.network)
  dist = networks.parametric_action_distribution
  value_opt = optax.adam(cfg.value_learning_rate)
  act, mode = nets.make_act(networks)
  fractions = cfg.backtrack_coeff ** jnp.arange(cfg.backtrack_iters)

  def init(key: PRNGKey) -> nets.PolicyState:
    params, normalizer = nets.init_params(networks, observation_size, key)
    return nets.PolicyState(params=params, opt_state=value_opt.init(params.value),
                            normalizer=normalizer, num_updates=jnp.zeros((), jnp.int32))

  def policy_step(policy_params, normalizer, data: Transition, adv: jax.Array):
    flat0, unravel = ravel_pytree(policy_params)
    old_logits = jax.lax.stop_gradient(
        networks.policy_network.apply(normalizer, policy_params, data.obs))

    def surrogate_and_kl(flat):
      logits = networks.policy_network.apply(normalizer, unravel(flat), data.obs)
      ratio = jnp.exp(dist.log_prob(logits, data.raw_action) - data.log_prob)
      return jnp.mean(ratio * adv), jnp.mean(gaussian_kl(dist, old_logits, logits))

    surrogate = lambda flat: surrogate_and_kl(flat)[0]
    kl = lambda flat: surrogate_and_kl(flat)[1]
    g = jax.grad(surrogate)(flat0)
    kl_grad = jax.grad(kl)

    def fvp(v):
      return jax.jvp(kl_grad, (flat0,), (v,))[1] + cfg.cg_damping * v

    x = conjugate_gradient(fvp, g, cfg.cg_iters)
    beta = jnp.sqrt(2 * cfg.max_kl / jnp.maximum(x @ fvp(x), 1e-12))
    candidates = flat0[None] + (fractions * beta)[:, None] * x[None]
    l0 = surrogate(flat0)
    gains, kls = jax.vmap(surrogate_and_kl)(candidates)
    gains = gains - l0
    ok = (kls <= cfg.max_kl) & (gains > 0) & jnp.isfinite(gains)
    any_ok = ok.any()
    best = jnp.argmax(ok)  # first acceptable candidate
    flat = jnp.where(any_ok, candidates[best], flat0)
    metrics = {"surrogate_gain": jnp.where(any_ok, gains[best], 0.0),
               "kl": jnp.where(any_ok, kls[best], 0.0),
               "step_fraction": jnp.where(any_ok, fractions[best], 0.0)}
    return unravel(flat), metrics

  def value_targets(value_params, normalizer, data: Transition, reward: jax.Array):
    value_apply = lambda obs: networks.value_network.apply(normalizer, value_params, obs)
    return gae(data, reward * cfg.reward_scaling, value_apply(data.obs),
               value_apply(data.next_obs[-1]), cfg.discounting, cfg.gae_lambda)

  def regress_value(value_params, opt_state, normalizer, obs: jax.Array, vs: jax.Array,
                    key: PRNGKey, epochs: int):
    """``epochs`` epochs of Adam regression of V on the fixed targets vs; losses [E, M]."""
    def value_loss(p, obs, target):
      return jnp.mean((networks.value_network.apply(normalizer, p, obs) - target) ** 2)

    def minibatch_step(carry, batch):
      p, opt_state = carry
      obs, target = batch
      loss, grads = jax.value_and_grad(value_loss)(p, obs, target)
      updates, opt_state = value_opt.update(grads, opt_state, p)
      return (optax.apply_updates(p, updates), opt_state), loss

    def epoch(carry, k):
      return jax.lax.scan(minibatch_step, carry,
                          shuffled_minibatches((obs, vs), k, cfg.value_minibatches))

    return jax.lax.scan(epoch, (value_params, opt_state), jax.random.split(key, epochs))

  def update(state: nets.PolicyState, data: Transition, reward: jax.Array, key: PRNGKey):
    normalizer = state.normalizer
    vs, adv = value_targets(state.params.value, normalizer, data, reward)
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    policy_params, metrics = policy_step(state.params.policy, normalizer, data, adv)
    (value_params, opt_state), losses = regress_value(
        state.params.value, state.opt_state, normalizer, data.obs, vs, key, cfg.value_epochs)
    new_state = nets.PolicyState(
        params=nets.PolicyParams(policy=policy_params, value=value_params),
        opt_state=opt_state,
        normalizer=nets.update_normalizer(cfg.network, normalizer, data.obs),
        num_updates=state.num_updates + 1)
    return new_state, {**metrics, "value_loss": losses.mean()}

  def fit_value(state: nets.PolicyState, data: Transition, reward: jax.Array, key: PRNGKey,
                epochs: int):
    vs, _ = value_targets(state.params.value, state.normalizer, data, reward)
    (value_params, opt_state), losses = regress_value(
        state.params.value, state.opt_state, state.normalizer, data.obs, vs, key, epochs)
    return (state._replace(params=state.params._replace(value=value_params),
                           opt_state=opt_state),
            {"refit_value_loss": losses[0, 0]})

  return nets.PolicyOptimizer(init=init, act=act, mode=mode, update=update, networks=networks,
                              fit_value=fit_value)
