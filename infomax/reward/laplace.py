"""A Bayesian last layer: the reward MLP's features at their MAP, a full-covariance Gaussian
(Laplace) posterior over its output weights.

    r_hat(x; w) = phi(x)^T w + b,   phi = ``networks.hidden_features``, [H],
    q(w) = N(m, Sigma),             Sigma = scale scale^T, [H, H].

The network (hidden layers, output kernel m and bias b) is fitted by maximum a posteriori on the
labels with the prior p(theta) = N(0, sigma_p^2) on every weight, tempered as the ELBO's KL is
(``map_loss``: mean NLL + beta ||theta||^2 / (2 sigma_p^2 |D|)). Then the output weights get the
Laplace posterior at m (MacKay 1992; Daxberger et al. 2021, "Laplace redux"): the segments enter
the Bradley-Terry likelihood only through d = R(sigma^1) - R(sigma^2) = g^T w with
g = Phi(sigma^1) - Phi(sigma^2), Phi(sigma) = sum_t phi(sigma_t) (b cancels between segments of
equal length), and -d^2 log p(mu | d) / dd^2 = h(d) is the same for every label mu, so

    Sigma^-1 = (beta / sigma_p^2) I + sum_{n in D} h(m^T g_n) g_n g_n^T,
    h(d) = p(1 - p) with p = sigmoid(d)   (``query.label_model.outcome_curvature``, psi = -inf).

Unlike the mean-field posterior (``bnn``), this one is data-localised: the predictive variance
of a pair, g^T Sigma g, shrinks only along feature directions that labelled pairs spanned, and a
pair whose features differ in a direction no label touched keeps the prior's variance. That is
the property the information-gain query needs and the mean-field BNN lacks
(``experiments/README.md``; the strict xfail in ``tests/test_reward.py``).

The output bias b has no posterior (preferences between equal-length segments do not identify
it); it stays at its MAP value.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from infomax.reward import networks, preference
from infomax.reward.buffer import LabelBuffer, PairBatch
from infomax.types import PRNGKey


class LastLayer(NamedTuple):
  """The reward posterior of the Bayesian last layer.

  Attributes:
    net: the MAP network, ``networks.Params``; its output kernel [H, 1] is the posterior mean m.
    scale: [H, H], the posterior covariance's factor, Sigma = scale scale^T (upper triangular:
      ``posterior_scale``). Fitted by ``posterior_scale`` after the network; not trained by Adam
      (the loss does not depend on it, so its gradient and Adam's update are 0).
  """

  net: networks.Params
  scale: jax.Array


def segment_features(net: networks.Params, segments: jax.Array) -> jax.Array:
  """Phi(sigma) = sum_t phi(sigma_t): segments [..., T, D] -> [..., H]."""
  return jnp.sum(networks.hidden_features(net, segments), axis=-2)


def head_mean(q: LastLayer) -> jax.Array:
  """m, the posterior mean of the output weights, [H]."""
  return q.net[-1].kernel[:, 0]


def prior_precision(prior_std: float, kl_weight: float) -> float:
  """beta / sigma_p^2, the prior's precision on each output weight (at least 1e-6)."""
  return max(float(kl_weight), 1e-6) / float(prior_std) ** 2


def init_last_layer(key: PRNGKey, input_size: int, hidden: tuple[int, ...], *, prior_std: float,
                    kl_weight: float) -> LastLayer:
  """``networks.init_mlp``'s network, with the prior as the output weights' posterior."""
  net = networks.init_mlp(key, input_size, hidden)
  std = prior_precision(prior_std, kl_weight) ** -0.5
  return LastLayer(net=net, scale=std * jnp.eye(hidden[-1]))


def posterior_scale(net: networks.Params, buffer: LabelBuffer, *, prior_std: float,
                    kl_weight: float) -> jax.Array:
  """The Laplace factor: Sigma^-1 = (beta / sigma_p^2) I + sum_n valid_n h(m^T g_n) g_n g_n^T.

  h is the Bradley-Terry curvature p(1 - p) (the loss the network is trained on; ties enter it
  as the soft label (1/2, 1/2), whose curvature is the same). With Sigma^-1 = L L^T (Cholesky),
  Sigma = L^-T L^-1, so ``scale = L^-T`` (upper triangular) gives Sigma = scale scale^T.

  Args:
    net: the fitted network.
    buffer: the labels, capacity N, segments [N, T, D].
    prior_std: sigma_p.
    kl_weight: beta.

  Returns:
    scale [H, H].
  """
  g = segment_features(net, buffer.seg1) - segment_features(net, buffer.seg2)  # [N, H]
  d = g @ net[-1].kernel[:, 0]
  p = jax.nn.sigmoid(d)
  h = jnp.where(buffer.valid, p * (1.0 - p), 0.0)
  size = g.shape[-1]
  precision = prior_precision(prior_std, kl_weight) * jnp.eye(size) + (g * h[:, None]).T @ g
  chol = jnp.linalg.cholesky(precision)
  inv_chol = jax.scipy.linalg.solve_triangular(chol, jnp.eye(size), lower=True)  # L^-1
  return inv_chol.T


def sample_heads(q: LastLayer, key: PRNGKey, num_samples: int) -> jax.Array:
  """w_s = m + scale eps_s, eps_s ~ N(0, I): [S, H].

  eps is drawn in float32 whatever the parameters' dtype, so a float64 copy of q (the dense
  test oracle's) sees the same draws.
  """
  eps = jax.random.normal(key, (num_samples, q.scale.shape[0]), jnp.float32).astype(q.scale.dtype)
  return head_mean(q)[None] + eps @ q.scale.T


def sample_params(q: LastLayer, key: PRNGKey, num_samples: int) -> networks.Params:
  """S networks theta_s: the MAP hidden layers and bias, output kernel w_s; leaves [S, ...]."""
  heads = sample_heads(q, key, num_samples)
  stack = lambda leaf: jnp.broadcast_to(leaf, (num_samples,) + leaf.shape)
  out = q.net[-1]
  return tuple(jax.tree.map(stack, layer) for layer in q.net[:-1]) + (
      networks.Dense(kernel=heads[..., None], bias=stack(out.bias)),)


def predict(q: LastLayer, x: jax.Array, key: PRNGKey, num_samples: int) -> jax.Array:
  """Rewards under S draws w_s ~ q: inputs [..., D] -> [S, ...] (the features computed once)."""
  phi = networks.hidden_features(q.net, x)
  heads = sample_heads(q, key, num_samples)
  return jnp.einsum("...h,sh->s...", phi, heads) + q.net[-1].bias[0]


def mean_reward(q: LastLayer, x: jax.Array) -> jax.Array:
  """r_hat(x; m), the posterior-mean reward, [...]."""
  return networks.apply_mlp(q.net, x)


def map_loss(q: LastLayer, batch: PairBatch, num_data: jax.Array, *, prior_std: float,
             kl_weight: float) -> tuple[jax.Array, dict[str, jax.Array]]:
  """The negative log posterior per label: mean NLL + beta ||theta||^2 / (2 sigma_p^2 |D|).

  The MAP counterpart of ``bnn.elbo_loss``: the same likelihood and the same tempered prior
  N(0, sigma_p^2) on every weight and bias of the network (|D| at least 1).

  Returns:
    ``(loss, metrics)`` with metrics ``nll`` and ``prior`` (the penalty term).
  """
  r1 = preference.segment_return(networks.apply_mlp(q.net, batch.seg1))
  r2 = preference.segment_return(networks.apply_mlp(q.net, batch.seg2))
  losses = preference.preference_loss(r1, r2, batch.mu)
  nll = jnp.sum(batch.weight * losses) / jnp.maximum(jnp.sum(batch.weight), 1.0)
  sq = sum(jnp.sum(jnp.square(leaf)) for leaf in jax.tree.leaves(q.net))
  prior = kl_weight * sq / (2.0 * prior_std ** 2 * jnp.maximum(num_data, 1.0))
  return nll + prior, {"nll": nll, "prior": prior}
