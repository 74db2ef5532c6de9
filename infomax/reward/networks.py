"""The reward network r_hat(o, a): a ReLU MLP over a parameter pytree, applied functionally.

The parameters are a tuple of ``Dense(kernel [in, out], bias [out])`` layers (``flax.linen.Dense``'s
layout), the last with one output unit. The forward pass is written with plain matmuls rather
than through ``flax.linen`` because the Bayesian network's local reparameterisation needs each
layer's pre-activation moments, which a linen ``Dense`` hides; one ``apply`` serves the MLP, every
ensemble member and every posterior sample of the Bayesian network.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from infomax.types import PRNGKey


class Dense(NamedTuple):
  """One affine layer: kernel [in, out], bias [out]."""

  kernel: jax.Array
  bias: jax.Array


Params = tuple[Dense, ...]
"""A network's parameters: one ``Dense`` per layer, hidden layers first, the output layer last."""

OUTPUT_INIT_SCALE = 0.01
"""Output-layer kernels start at this fraction of the LeCun scale (the hidden layers use He)."""


def reward_inputs(obs: jax.Array, action: jax.Array) -> jax.Array:
  """The network input (o, a): obs [..., obs_dim], action [..., act_dim] -> [..., D].

  D = obs_dim + act_dim; segments and the policy reward must build their inputs the same way.
  """
  return jnp.concatenate([obs, action], axis=-1)


def init_mlp(key: PRNGKey, input_size: int, hidden: tuple[int, ...]) -> Params:
  """Initial parameters of an MLP ``input_size -> hidden... -> 1``.

  Hidden kernels are He-normal (std sqrt(2 / fan_in)), suited to ReLU. The output kernel is
  LeCun-normal scaled by ``OUTPUT_INIT_SCALE``, so that initial per-step rewards, and hence the
  return differences of long segments, are close to 0 and P(sigma^1 > sigma^2) starts near 1/2 in
  the linear part of the sigmoid rather than saturated. Biases are zero.

  Args:
    key: PRNG key, split into one key per layer.
    input_size: D = obs_dim + act_dim.
    hidden: hidden layer widths, e.g. (64, 64).

  Returns:
    ``Params``: a tuple of ``len(hidden) + 1`` ``Dense`` layers.
  """
  sizes = (input_size, *hidden, 1)
  keys = jax.random.split(key, len(sizes) - 1)
  layers = []
  for i, (k, fan_in, fan_out) in enumerate(zip(keys, sizes[:-1], sizes[1:])):
    is_output = i == len(sizes) - 2
    std = OUTPUT_INIT_SCALE / jnp.sqrt(fan_in) if is_output else jnp.sqrt(2.0 / fan_in)
    layers.append(Dense(kernel=std * jax.random.normal(k, (fan_in, fan_out)),
                        bias=jnp.zeros((fan_out,))))
  return tuple(layers)


def hidden_features(params: Params, x: jax.Array) -> jax.Array:
  """phi(x), the last hidden layer's ReLU activations: inputs [..., D] -> [..., H]."""
  h = x
  for layer in params[:-1]:
    h = jax.nn.relu(h @ layer.kernel + layer.bias)
  return h


def apply_mlp(params: Params, x: jax.Array) -> jax.Array:
  """r_hat(x; theta): inputs [..., D] -> rewards [...] (ReLU hidden layers, linear output)."""
  out = params[-1]
  return (hidden_features(params, x) @ out.kernel + out.bias)[..., 0]


def apply_mlp_local(mean: Params, std: Params, x: jax.Array, key: PRNGKey) -> jax.Array:
  """One draw of r_hat(x; theta), theta ~ N(mean, std^2), by local reparameterisation.

  Each layer's pre-activation z = h W + b is Gaussian given h; it is sampled directly
  (Kingma, Salimans & Welling 2015):  z = h m_W + m_b + sqrt(h^2 s_W^2 + s_b^2) * eps,
  eps ~ N(0, 1) drawn independently for every input row and unit. This is the same marginal per
  input as sampling theta, with lower-variance gradients, but the draws of different inputs are
  independent: it acts as if theta were redrawn for every input, so it ignores that one theta is
  shared by all steps of a segment.

  Args:
    mean: posterior means, ``Params``.
    std: posterior standard deviations, ``Params`` of the same structure.
    x: inputs [..., D].
    key: PRNG key, split into one key per layer.

  Returns:
    Rewards [...].
  """
  keys = jax.random.split(key, len(mean))
  h = x
  for i, (m, s, k) in enumerate(zip(mean, std, keys)):
    z_mean = h @ m.kernel + m.bias
    z_std = jnp.sqrt(jnp.square(h) @ jnp.square(s.kernel) + jnp.square(s.bias))
    z = z_mean + z_std * jax.random.normal(k, z_mean.shape)
    h = z if i == len(mean) - 1 else jax.nn.relu(z)
  return h[..., 0]
