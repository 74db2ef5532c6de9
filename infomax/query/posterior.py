"""Posterior samples for scoring: theta_s = mu + softplus(rho) * eps_s, s = 1..S.

Every scorer draws its S samples here, once per call, and shares them across all pairs and
outcomes (common random numbers: pairs are ranked under the same draws), so that information
gain and BALD called with one key see the same reward functions.
"""

from __future__ import annotations

import itertools
import math

import jax
import jax.numpy as jnp

from infomax.reward import bnn, networks
from infomax.types import PRNGKey


def posterior_noise(q: bnn.MeanField, key: PRNGKey, num_samples: int) -> networks.Params:
  """eps_s ~ N(0, I), params-shaped with a leading [S] axis on every leaf.

  One normal draw of all S * |theta| entries, cut into the leaves: independent across leaves
  (one key, disjoint slices) and one random-bits computation, which compiles far faster on CPU
  than one draw per leaf.

  Args:
    q: the posterior (only its shapes are read).
    key: PRNG key.
    num_samples: S, static.
  """
  leaves, treedef = jax.tree.flatten(q.mu)
  sizes = [math.prod(leaf.shape) for leaf in leaves]
  flat = jax.random.normal(key, (num_samples, sum(sizes)))
  cuts = jnp.split(flat, list(itertools.accumulate(sizes))[:-1], axis=1)
  eps = [c.reshape((num_samples,) + leaf.shape) for c, leaf in zip(cuts, leaves)]
  return jax.tree.unflatten(treedef, eps)


def perturb(q: bnn.MeanField, eps: networks.Params) -> networks.Params:
  """theta_s = mu + softplus(rho) * eps_s, every leaf [S, ...] (the reparameterisation)."""
  return jax.tree.map(lambda m, r, e: m + jax.nn.softplus(r) * e, q.mu, q.rho, eps)
