"""The Bayesian reward network: a mean-field Gaussian posterior over every weight and bias.

q(theta; phi) = prod_i N(theta_i; mu_i, sigma_i^2),  sigma_i = softplus(rho_i)  (Blundell et al.
2015, "Weight uncertainty in neural networks"), over the parameters of the reward MLP of
``infomax.reward.networks``; prior p(theta) = prod_i N(theta_i; 0, sigma_p^2). The posterior is a
``MeanField(mu, rho)`` of two parameter-shaped pytrees. It is trained by maximising the evidence
lower bound (the seed's section 4.2)

    ELBO(phi) = E_q[log p(D | theta)] - KL(q(theta; phi) || p(theta)),

with log p(D | theta) the preference log-likelihood summed over the labels (``preference.py``).
``elbo_loss`` is the per-label negative ELBO, -ELBO / |D| (see there for the KL weighting).
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from infomax.reward import networks, preference
from infomax.reward.buffer import PairBatch
from infomax.types import PRNGKey


class MeanField(NamedTuple):
  """A mean-field Gaussian over network parameters; both fields are ``networks.Params``-shaped.

  Attributes:
    mu: posterior means.
    rho: unconstrained scales; the standard deviations are sigma = softplus(rho) > 0.
  """

  mu: networks.Params
  rho: networks.Params


def inverse_softplus(y: jax.Array) -> jax.Array:
  """rho with softplus(rho) = y, for y > 0: rho = log(exp(y) - 1)."""
  y = jnp.asarray(y, jnp.float32)
  return y + jnp.log(-jnp.expm1(-y))


def posterior_std(q: MeanField) -> networks.Params:
  """sigma = softplus(rho), leaf by leaf."""
  return jax.tree.map(jax.nn.softplus, q.rho)


OUTPUT_STD_SCALE = 0.1
"""The output layer's initial posterior std is ``OUTPUT_STD_SCALE * init_std``."""


def init_mean_field(key: PRNGKey, input_size: int, hidden: tuple[int, ...],
                    init_std: float) -> MeanField:
  """The initial posterior: mu from ``networks.init_mlp``; sigma = ``init_std`` for the hidden
  layers and ``OUTPUT_STD_SCALE * init_std`` for the output layer.

  The seed reports that a too large prior made predictions saturate and training diverge: a
  posterior started at (or near) the prior has samples whose segment returns differ by tens, so
  P(sigma^1 > sigma^2) is 0 or 1 and the gradients vanish. Sampled returns must start near 0.
  ``init_mlp``'s small output layer does that for the mean; for the samples, the output layer's
  weight noise dominates (its std times ||h|| times T), hence its smaller initial std. With the
  defaults no random pair of 50-step point_nav segments has P outside [0.05, 0.95] at
  initialisation, against more than 90% with sigma = 0.2, the prior std
  (``tests/test_reward.py``). The KL term then widens sigma towards the prior wherever the data
  do not need it narrow, at about Adam's learning rate per step in rho.

  Args:
    key: PRNG key for the means.
    input_size: D = obs_dim + act_dim.
    hidden: hidden layer widths.
    init_std: initial posterior standard deviation of the hidden layers' weights and biases, > 0.

  Returns:
    A ``MeanField``.
  """
  mu = networks.init_mlp(key, input_size, hidden)
  stds = (init_std,) * len(hidden) + (OUTPUT_STD_SCALE * init_std,)
  rho = tuple(jax.tree.map(lambda m, s=s: jnp.full_like(m, inverse_softplus(s)), layer)
              for layer, s in zip(mu, stds))
  return MeanField(mu=mu, rho=rho)


def standard_noise(q: MeanField, key: PRNGKey, num_samples: int) -> networks.Params:
  """eps_s ~ N(0, I), params-shaped with a leading [S] axis on every leaf.

  One normal draw of all S * |theta| entries, cut into the leaves: independent across leaves
  (one key, disjoint slices) and one random-bits computation, which compiles far faster on CPU
  than one draw per leaf (each draw of a new shape is its own threefry kernel, ~0.6 s of XLA CPU
  compile apiece).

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


def sample_params(q: MeanField, key: PRNGKey, num_samples: int) -> networks.Params:
  """theta_s = mu + sigma * eps_s, eps_s ~ N(0, I), s = 1..S (reparameterisation).

  The noise is ``standard_noise``: disjoint slices of one draw, so kernel and bias noise are
  independent.

  Args:
    q: the posterior.
    key: PRNG key.
    num_samples: S, static.

  Returns:
    ``networks.Params`` whose every leaf has a leading sample axis [S, ...].
  """
  eps = standard_noise(q, key, num_samples)
  return jax.tree.map(lambda m, r, e: m + jax.nn.softplus(r) * e, q.mu, q.rho, eps)


def predict(q: MeanField, x: jax.Array, key: PRNGKey, num_samples: int,
            local_reparam: bool = False) -> jax.Array:
  """Per-input rewards under S posterior samples.

  Args:
    q: the posterior.
    x: inputs [..., D], e.g. segments [B, T, D].
    key: PRNG key.
    num_samples: S, static.
    local_reparam: if False (default), draw S parameter vectors theta_s ~ q and evaluate every
      input under each, so one theta is shared by all steps of a segment (the model's
      semantics). If True, sample pre-activations instead (``networks.apply_mlp_local``): lower
      variance, but independent across inputs, as if theta were redrawn for every step.

  Returns:
    Rewards [S, ...], e.g. [S, B, T].
  """
  if local_reparam:
    std = posterior_std(q)
    keys = jax.random.split(key, num_samples)
    return jax.vmap(lambda k: networks.apply_mlp_local(q.mu, std, x, k))(keys)
  thetas = sample_params(q, key, num_samples)
  return jax.vmap(networks.apply_mlp, in_axes=(0, None))(thetas, x)


def mean_reward(q: MeanField, x: jax.Array) -> jax.Array:
  """The plug-in posterior-mean reward r_hat(x; E_q[theta]) = r_hat(x; mu), [...].

  Deterministic and cheap; it differs from the Monte Carlo mean E_q[r_hat(x; theta)]
  (``predict(...).mean(0)``) by the curvature of the ReLU network, which is small when sigma is.
  """
  return networks.apply_mlp(q.mu, x)


def gaussian_kl(mean1: jax.Array, std1: jax.Array, mean2: jax.Array, std2: jax.Array) -> jax.Array:
  """Elementwise KL(N(m1, s1^2) || N(m2, s2^2)).

  KL = log(s2 / s1) + (s1^2 + (m1 - m2)^2) / (2 s2^2) - 1/2.
  """
  return (jnp.log(std2) - jnp.log(std1)
          + (jnp.square(std1) + jnp.square(mean1 - mean2)) / (2.0 * jnp.square(std2)) - 0.5)


def kl_between(q1: MeanField, q2: MeanField) -> jax.Array:
  """KL(q1 || q2) of two mean-field posteriors, the sum of the per-parameter Gaussian KLs, scalar.

  The information gain of a label is KL(q(theta; phi') || q(theta; phi)) with phi' the posterior
  after the label (the seed's section 4.2, after Houthooft et al. 2016).
  """
  kls = jax.tree.map(gaussian_kl, q1.mu, posterior_std(q1), q2.mu, posterior_std(q2))
  return sum(jnp.sum(leaf) for leaf in jax.tree.leaves(kls))


def kl_to_prior(q: MeanField, prior_std: float | jax.Array) -> jax.Array:
  """KL(q || p), p(theta) = N(0, sigma_p^2 I), ``prior_std`` = sigma_p a standard deviation, scalar.

  sum_i [log(sigma_p / sigma_i) + (sigma_i^2 + mu_i^2) / (2 sigma_p^2) - 1/2].
  """
  kls = jax.tree.map(lambda m, s: gaussian_kl(m, s, 0.0, prior_std), q.mu, posterior_std(q))
  return sum(jnp.sum(leaf) for leaf in jax.tree.leaves(kls))


def elbo_loss(q: MeanField, batch: PairBatch, key: PRNGKey, num_data: jax.Array, *,
              prior_std: float, kl_weight: float, num_samples: int,
              local_reparam: bool = False) -> tuple[jax.Array, dict[str, jax.Array]]:
  """The per-label negative ELBO on a minibatch, a Monte Carlo estimate with S samples.

      loss = (1 / sum_b w_b) sum_b w_b (1 / S) sum_s l(theta_s; b)  +  beta KL(q || p) / |D|,

  where l is the preference cross-entropy of pair b under theta_s (``preference_loss``), w_b the
  pair weights and beta = ``kl_weight``. For a minibatch drawn uniformly from the buffer the first
  term is an unbiased estimate of -(1/|D|) E_q[log p(D | theta)], so with beta = 1 the loss is
  -ELBO / |D|: the seed's variational objective, scaled by 1/|D| so that its gradient does not
  grow with the data set and Adam's learning rate keeps its meaning. beta < 1 down-weights the
  prior (a "tempered" posterior, narrower than the Bayesian one). Both segments of a pair are
  scored under the same theta_s.

  Args:
    q: the posterior.
    batch: labelled pairs, segments [B, T, D].
    key: PRNG key for the posterior samples.
    num_data: |D|, the number of labels in the data set (values < 1 count as 1).
    prior_std: sigma_p, the prior's standard deviation.
    kl_weight: beta >= 0.
    num_samples: S, static.
    local_reparam: see ``predict``.

  Returns:
    ``(loss, metrics)`` with metrics ``nll`` (the data term) and ``kl`` (KL(q || p), unweighted).
  """
  segments = jnp.stack([batch.seg1, batch.seg2])  # [2, B, T, D]: one theta_s scores both.
  returns = preference.segment_return(predict(q, segments, key, num_samples, local_reparam))
  losses = preference.preference_loss(returns[:, 0], returns[:, 1], batch.mu)  # [S, B]
  nll = jnp.sum(batch.weight * losses.mean(0)) / jnp.maximum(jnp.sum(batch.weight), 1.0)
  kl = kl_to_prior(q, prior_std)
  loss = nll + kl_weight * kl / jnp.maximum(num_data, 1).astype(jnp.float32)
  return loss, {"nll": nll, "kl": kl}
