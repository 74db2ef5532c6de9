"""One interface over the reward models: ``make_reward_model(cfg, input_size) -> RewardModel``.

The preference loop and the policy reward use only these functions, so the Bayesian network, the
MLP and the ensemble are swapped by ``RewardConfig.model`` alone.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax

from infomax.config import RewardConfig
from infomax.reward import bnn, ensemble, laplace, mlp, networks
from infomax.reward.buffer import LabelBuffer, PairBatch, sample_batch
from infomax.reward.train import RewardState, make_fit, make_update, no_bootstrap_keys
from infomax.types import PRNGKey


class RewardModel(NamedTuple):
  """A reward model as pure, jit-compatible functions. ``x`` is [..., D], D = obs_dim + act_dim.

  Attributes:
    init: ``init(key) -> RewardState``.
    predict: ``predict(params, x, key, num_samples=None) -> rewards [S, ...]``: S posterior
      samples (bnn, laplace; S = ``num_samples`` or ``cfg.num_samples``), the K members
      (ensemble; the
      key is unused and S must be K), or the one network repeated (mlp). ``num_samples`` is
      static.
    mean: ``mean(params, x) -> rewards [...]``: the point prediction: r_hat(x; mu) (bnn, see
      ``bnn.mean_reward``), the members' mean (ensemble), the network (mlp), the MAP network
      with the posterior-mean head (laplace).
    sample: ``sample(params, x, key) -> rewards [...]``: one draw of the reward function,
      shared by all of ``x``: theta ~ q (bnn), a uniformly drawn member (ensemble), the network
      (mlp), w ~ N(m, Sigma) on the MAP features (laplace).
    loss: ``loss(params, batch, key, num_data) -> (loss, metrics)``: the training loss on a
      minibatch from ``draw_batch`` (for the ensemble, [K, B, ...], one per member); ``num_data``
      is |D|. bnn: ``bnn.elbo_loss``; mlp: ``mlp.mle_loss``; ensemble: ``ensemble.ensemble_loss``;
      laplace: ``laplace.map_loss``.
    update: ``update(state, batch, key, num_data) -> (state, metrics)``: one Adam step on ``loss``.
    fit: ``fit(state, buffer, key, num_steps) -> (state, metrics)``: ``num_steps`` (static)
      minibatch steps over the buffer's valid labels, a ``lax.scan``; metrics [num_steps]. For
      laplace the output weights' covariance is then refitted on the whole buffer
      (``laplace.posterior_scale``).
    draw_batch: ``draw_batch(state, buffer, key) -> PairBatch``, the minibatch sampler of ``fit``.
    num_samples: the S that ``predict`` returns by default.
    posterior_samples: whether ``predict`` draws any number S of posterior samples (bnn,
      laplace); otherwise it returns a fixed set (the mlp once, the ensemble's K members).
  """

  init: Callable[[PRNGKey], RewardState]
  predict: Callable[..., jax.Array]
  mean: Callable[[Any, jax.Array], jax.Array]
  sample: Callable[[Any, jax.Array, PRNGKey], jax.Array]
  loss: Callable[[Any, PairBatch, PRNGKey, jax.Array], tuple[jax.Array, dict]]
  update: Callable[[RewardState, PairBatch, PRNGKey, jax.Array], tuple[RewardState, dict]]
  fit: Callable[[RewardState, LabelBuffer, PRNGKey, int], tuple[RewardState, dict]]
  draw_batch: Callable[[RewardState, LabelBuffer, PRNGKey], PairBatch]
  num_samples: int
  posterior_samples: bool


class _Parts(NamedTuple):
  """What each model contributes; ``make_reward_model`` adds Adam, ``update`` and ``fit``."""

  init: Callable
  predict: Callable
  mean: Callable
  sample: Callable
  loss: Callable
  slot_weights: Callable  # (state, buffer) -> per-slot sampling weights or None, once per fit
  draw: Callable  # (weights, buffer, key) -> PairBatch
  num_samples: int
  finish: Callable = lambda state, buffer: state  # (state, buffer) -> state, after each fit


def _state(params, optimizer, bootstrap_keys) -> RewardState:
  return RewardState(params=params, opt_state=optimizer.init(params),
                     bootstrap_keys=bootstrap_keys, num_updates=jnp.zeros((), jnp.int32))


def _uniform(cfg: RewardConfig):
  """``(slot_weights, draw)`` of a model that samples the valid labels uniformly."""

  def slot_weights(state: RewardState, buffer: LabelBuffer) -> None:
    del state, buffer

  def draw(weights: None, buffer: LabelBuffer, key: PRNGKey) -> PairBatch:
    del weights
    return sample_batch(buffer, key, cfg.batch_size)

  return slot_weights, draw


def _make_bnn(cfg: RewardConfig, input_size: int, optimizer):
  def init(key):
    return _state(bnn.init_mean_field(key, input_size, cfg.hidden, cfg.init_std), optimizer,
                  no_bootstrap_keys())

  def predict(params, x, key, num_samples=None):
    return bnn.predict(params, x, key, num_samples or cfg.num_samples)

  def sample(params, x, key):
    theta = jax.tree.map(lambda leaf: leaf[0], bnn.sample_params(params, key, 1))
    return networks.apply_mlp(theta, x)

  def loss(params, batch, key, num_data):
    return bnn.elbo_loss(params, batch, key, num_data, prior_std=cfg.prior_std,
                         kl_weight=cfg.kl_weight, num_samples=cfg.num_samples,
                         local_reparam=cfg.local_reparam)

  return _Parts(init, predict, bnn.mean_reward, sample, loss, *_uniform(cfg), cfg.num_samples)


def _make_mlp(cfg: RewardConfig, input_size: int, optimizer):
  def init(key):
    return _state(networks.init_mlp(key, input_size, cfg.hidden), optimizer, no_bootstrap_keys())

  def predict(params, x, key, num_samples=None):
    del key
    r = networks.apply_mlp(params, x)
    return jnp.broadcast_to(r, (num_samples or 1,) + r.shape)

  def sample(params, x, key):
    del key
    return networks.apply_mlp(params, x)

  def loss(params, batch, key, num_data):
    del key, num_data
    return mlp.mle_loss(params, batch)

  return _Parts(init, predict, networks.apply_mlp, sample, loss, *_uniform(cfg), 1)


def _make_ensemble(cfg: RewardConfig, input_size: int, optimizer):
  k_members = cfg.ensemble_size

  def init(key):
    k_params, k_boot = jax.random.split(key)
    params = ensemble.init_ensemble(k_params, input_size, cfg.hidden, k_members)
    boot = jax.random.split(k_boot, k_members) if cfg.bootstrap else no_bootstrap_keys()
    return _state(params, optimizer, boot)

  def predict(params, x, key, num_samples=None):
    del key
    if num_samples not in (None, k_members):
      raise ValueError(f"num_samples={num_samples!r} is invalid for an ensemble; allowed: None "
                       f"or ensemble_size={k_members}")
    return ensemble.predict_members(params, x)

  def mean(params, x):
    return jnp.mean(ensemble.predict_members(params, x), axis=0)

  def sample(params, x, key):
    member = jax.random.randint(key, (), 0, k_members)
    return networks.apply_mlp(jax.tree.map(lambda leaf: leaf[member], params), x)

  def loss(params, batch, key, num_data):
    del key, num_data
    return ensemble.ensemble_loss(params, batch)

  def slot_weights(state, buffer):
    capacity = buffer.valid.shape[0]
    if cfg.bootstrap:
      return ensemble.bootstrap_weights(state.bootstrap_keys, capacity)
    return jnp.ones((k_members, capacity))

  def draw(weights, buffer, key):
    return ensemble.sample_member_batches(buffer, key, cfg.batch_size, weights)

  return _Parts(init, predict, mean, sample, loss, slot_weights, draw, k_members)


def _make_laplace(cfg: RewardConfig, input_size: int, optimizer):
  def init(key):
    q = laplace.init_last_layer(key, input_size, cfg.hidden, prior_std=cfg.prior_std,
                                kl_weight=cfg.kl_weight)
    return _state(q, optimizer, no_bootstrap_keys())

  def predict(params, x, key, num_samples=None):
    return laplace.predict(params, x, key, num_samples or cfg.num_samples)

  def sample(params, x, key):
    return laplace.predict(params, x, key, 1)[0]

  def loss(params, batch, key, num_data):
    del key
    return laplace.map_loss(params, batch, num_data, prior_std=cfg.prior_std,
                            kl_weight=cfg.kl_weight)

  def finish(state, buffer):
    scale = laplace.posterior_scale(state.params.net, buffer, prior_std=cfg.prior_std,
                                    kl_weight=cfg.kl_weight)
    return state._replace(params=state.params._replace(scale=scale))

  return _Parts(init, predict, laplace.mean_reward, sample, loss, *_uniform(cfg),
                cfg.num_samples, finish)


_BUILDERS = {"bnn": _make_bnn, "mlp": _make_mlp, "ensemble": _make_ensemble,
             "laplace": _make_laplace}


def make_reward_model(cfg: RewardConfig, input_size: int) -> RewardModel:
  """Builds the reward model named by ``cfg.model`` over inputs of size D = ``input_size``.

  Args:
    cfg: the reward configuration.
    input_size: D = obs_dim + act_dim.

  Returns:
    A ``RewardModel`` trained with Adam at ``cfg.learning_rate``.

  Raises:
    ValueError: if ``input_size`` is not a positive integer.
  """
  if int(input_size) != input_size or input_size < 1:
    raise ValueError(f"input_size={input_size!r} is invalid; allowed: an integer >= 1")
  optimizer = optax.adam(cfg.learning_rate)
  parts = _BUILDERS[cfg.model](cfg, int(input_size), optimizer)
  update = make_update(parts.loss, optimizer)

  steps = make_fit(update, parts.draw, parts.slot_weights)

  def draw_batch(state: RewardState, buffer: LabelBuffer, key: PRNGKey) -> PairBatch:
    return parts.draw(parts.slot_weights(state, buffer), buffer, key)

  def fit(state: RewardState, buffer: LabelBuffer, key: PRNGKey, num_steps: int):
    state, metrics = steps(state, buffer, key, num_steps)
    return parts.finish(state, buffer), metrics

  return RewardModel(init=parts.init, predict=parts.predict, mean=parts.mean,
                     sample=parts.sample, loss=parts.loss, update=update, fit=fit,
                     draw_batch=draw_batch, num_samples=parts.num_samples,
                     posterior_samples=cfg.model in ("bnn", "laplace"))
