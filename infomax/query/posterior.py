"""Posterior samples for scoring: theta_s = mu + softplus(rho) * eps_s, s = 1..S.

Every scorer draws its S samples here, once per call, and shares them across all pairs and
outcomes (common random numbers: pairs are ranked under the same draws), so that information
gain and BALD called with one key see the same reward functions.
"""

from __future__ import annotations

import jax

from infomax.reward import bnn, networks
from infomax.types import PRNGKey


def posterior_noise(q: bnn.MeanField, key: PRNGKey, num_samples: int) -> networks.Params:
  """eps_s ~ N(0, I), params-shaped with a leading [S] axis on every leaf.

  ``bnn.standard_noise``: one normal draw of all S * |theta| entries, cut into the leaves (the
  same draws as ``bnn.sample_params`` with the same key).

  Args:
    q: the posterior (only its shapes are read).
    key: PRNG key.
    num_samples: S, static.
  """
  return bnn.standard_noise(q, key, num_samples)


def perturb(q: bnn.MeanField, eps: networks.Params) -> networks.Params:
  """theta_s = mu + softplus(rho) * eps_s, every leaf [S, ...] (the reparameterisation)."""
  return jax.tree.map(lambda m, r, e: m + jax.nn.softplus(r) * e, q.mu, q.rho, eps)
