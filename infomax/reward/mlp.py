"""The deterministic baseline: a 2x64 ReLU MLP fitted by maximum likelihood (the seed's 5.2).

Same network (``networks.apply_mlp``) and likelihood (``preference.py``) as the Bayesian model,
but a point estimate theta trained on the mean preference cross-entropy alone.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from infomax.reward import networks, preference
from infomax.reward.buffer import PairBatch


def pair_returns(params: networks.Params, batch: PairBatch) -> tuple[jax.Array, jax.Array]:
  """Predicted returns (R(sigma^1), R(sigma^2)) of a batch's pairs under one network, each [B]."""
  return (preference.segment_return(networks.apply_mlp(params, batch.seg1)),
          preference.segment_return(networks.apply_mlp(params, batch.seg2)))


def mle_loss(params: networks.Params, batch: PairBatch) -> tuple[jax.Array, dict[str, jax.Array]]:
  """Weighted mean preference cross-entropy  sum_b w_b l_b / sum_b w_b  on a minibatch.

  Args:
    params: network parameters.
    batch: labelled pairs, segments [B, T, D].

  Returns:
    ``(loss, metrics)`` with metric ``nll`` (= loss).
  """
  r1, r2 = pair_returns(params, batch)
  losses = preference.preference_loss(r1, r2, batch.mu)
  nll = jnp.sum(batch.weight * losses) / jnp.maximum(jnp.sum(batch.weight), 1.0)
  return nll, {"nll": nll}
