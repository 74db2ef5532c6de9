"""The seed's information gain on the Bayesian last layer (``reward.laplace``), in closed form.

The posterior q(w) = N(m, Sigma) is over the output weights; a pair enters the label model only
through d = g^T w, g = Phi(sigma^1) - Phi(sigma^2) [H] (the segments' summed features). One
update on a single label mu is the Newton (Laplace) step of the one-label posterior whose prior
is q: with c_mu = d log p(mu | d, psi) / dd and h = -d^2 log p(mu | d, psi) / dd^2 at the mean
difference d_bar = m^T g (``label_model.outcome_scores``; h is the same for every mu,
``label_model.outcome_curvature``),

    Sigma'^-1 = Sigma^-1 + h g g^T,     m'_mu = m + Sigma' g c_mu.

Both are rank-one in g, so with s = g^T Sigma g (the predictive variance of d) the Gaussian KL is

    KL(q'_mu || q) = 1/2 [ log(1 + h s) - h s / (1 + h s) + c_mu^2 s / (1 + h s)^2 ],

(tr(Sigma^-1 Sigma') = H - h s / (1 + h s), det Sigma' / det Sigma = 1 / (1 + h s), and
m' - m = Sigma g c_mu / (1 + h s)), and the information gain is, as for the BNN,

    IG = sum_mu p_psi(mu | sigma^1, sigma^2) KL(q'_mu || q),

with p_psi the posterior predictive over S draws w_s ~ q (the draws of ``laplace.sample_heads``
with the same key, shared by all pairs). It is O(H) per pair once the m segments' Phi scale are
formed: no gradients, no chunks. It grows with s, which is large only along feature directions
no labelled pair spanned, and vanishes for pairs the mean already orders with confidence
(h -> 0 and c -> 0). Identical segments give g = 0 and IG = 0 exactly.

``laplace_gain_reference`` is the same quantity from dense matrices (the precision inverted, the
Newton step taken, the general Gaussian KL), kept as the test oracle.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from infomax.query.candidates import distinct_pairs
from infomax.query.info_gain import InfoGainTerms
from infomax.query.label_model import outcome_curvature, outcome_scores, predictive_log_probs
from infomax.reward import laplace
from infomax.types import PRNGKey


def rank_one_kls(s: jax.Array, h: jax.Array, c: jax.Array) -> jax.Array:
  """KL(q'_mu || q) of the rank-one Newton update, nats.

  Args:
    s: g^T Sigma g >= 0, [...].
    h: the curvature, [...].
    c: the outcome scores c_mu, [..., 3].

  Returns:
    [..., 3].
  """
  hs = h * s
  logdet = jnp.log1p(hs) - hs / (1.0 + hs)
  shift = jnp.square(c) * (s / jnp.square(1.0 + hs))[..., None]
  return 0.5 * (jnp.maximum(logdet, 0.0)[..., None] + shift)


def _pair_outcomes(q: laplace.LastLayer, phi: jax.Array, index: jax.Array, key: PRNGKey,
                   log_tie: jax.Array, num_samples: int):
  """What the one-label update of each pair needs besides its variance s.

  Args:
    q: the posterior ``LastLayer``.
    phi: the m segments' summed features [m, H].
    index: the pairs [N, 2] int32.
    key: PRNG key of the S draws w_s for the label model.
    log_tie: psi, scalar.
    num_samples: S, static.

  Returns:
    ``(g [N, H], probs [N, 3], h [N], c [N, 3])``: the feature difference, the posterior
    predictive p_psi(mu), and the curvature and outcome scores at the mean difference.
  """
  heads = laplace.sample_heads(q, key, num_samples)                   # [S, H]
  i, j = index[:, 0], index[:, 1]
  g = phi[i] - phi[j]                                                 # [N, H]
  d_bar = g @ laplace.head_mean(q)
  returns = phi @ heads.T                                             # [m, S]
  probs = jnp.exp(predictive_log_probs((returns[i] - returns[j]).T, log_tie))  # [N, 3]
  return g, probs, outcome_curvature(d_bar, log_tie), outcome_scores(d_bar, log_tie)


def laplace_gain_terms_segments(q: laplace.LastLayer, segments: jax.Array, index: jax.Array,
                                key: PRNGKey, log_tie: jax.Array, *,
                                num_samples: int) -> InfoGainTerms:
  """The label model and per-outcome KLs of the pairs ``segments[index]``.

  Args:
    q: the posterior ``LastLayer``.
    segments: the candidate segments [m, T, D].
    index: the pairs as segment indices [N, 2] int32 (column 0 is sigma^1).
    key: PRNG key of the S draws w_s for the label model.
    log_tie: psi, scalar.
    num_samples: S, static.

  Returns:
    ``InfoGainTerms`` with probs [N, 3] and kls [N, 3].
  """
  phi = laplace.segment_features(q.net, segments)                     # [m, H]
  g, probs, h, c = _pair_outcomes(q, phi, index, key, log_tie, num_samples)
  s = jnp.sum(jnp.square(g @ q.scale), axis=-1)                       # g^T Sigma g, [N]
  return InfoGainTerms(probs=probs, kls=rank_one_kls(s, h, c))


def laplace_gain_segments(q: laplace.LastLayer, segments: jax.Array, index: jax.Array,
                          key: PRNGKey, log_tie: jax.Array, *, num_samples: int) -> jax.Array:
  """IG = sum_mu p_psi(mu) KL(q'_mu || q) of the pairs ``segments[index]``, nats, [N]."""
  terms = laplace_gain_terms_segments(q, segments, index, key, log_tie, num_samples=num_samples)
  return jnp.sum(terms.probs * terms.kls, axis=-1)


def laplace_gain(q: laplace.LastLayer, pairs: jax.Array, key: PRNGKey, log_tie: jax.Array, *,
                 num_samples: int) -> jax.Array:
  """``laplace_gain_segments`` of N pairs given as segments [N, 2, T, D], nats, [N]."""
  num = pairs.shape[0]
  segments = pairs.reshape((2 * num,) + pairs.shape[2:])
  index = jnp.stack([2 * jnp.arange(num), 2 * jnp.arange(num) + 1], axis=-1)
  return laplace_gain_segments(q, segments, index, key, log_tie, num_samples=num_samples)


def laplace_gain_reference(q: laplace.LastLayer, pair: jax.Array, key: PRNGKey,
                           log_tie: jax.Array, *, num_samples: int) -> jax.Array:
  """The information gain of ONE pair [2, T, D] from dense matrices: the test oracle.

  Sigma = scale scale^T; Sigma'^-1 = Sigma^-1 + h g g^T by explicit inverses; m'_mu the Newton
  step; KL(N(m', Sigma') || N(m, Sigma)) = 1/2 [tr(Sigma^-1 Sigma') + (m - m')^T Sigma^-1 (m - m')
  - H + log det Sigma - log det Sigma']; probs from the same draws as ``laplace_gain``.
  """
  phi = laplace.segment_features(q.net, pair)                         # [2, H]
  g = phi[0] - phi[1]
  m = laplace.head_mean(q)
  cov = q.scale @ q.scale.T
  prec = jnp.linalg.inv(cov)
  d_bar = g @ m
  h = outcome_curvature(d_bar, log_tie)
  cov_new = jnp.linalg.inv(prec + h * jnp.outer(g, g))
  heads = laplace.sample_heads(q, key, num_samples)
  probs = jnp.exp(predictive_log_probs(heads @ g, log_tie))           # [3]
  gain = jnp.zeros(())
  for k, c in enumerate(outcome_scores(d_bar, log_tie)):
    delta = cov_new @ g * c
    kl = 0.5 * (jnp.trace(prec @ cov_new) + delta @ prec @ delta - g.shape[0]
                + jnp.linalg.slogdet(cov)[1] - jnp.linalg.slogdet(cov_new)[1])
    gain = gain + probs[k] * kl
  return gain


def laplace_joint_select(q: laplace.LastLayer, segments: jax.Array, index: jax.Array,
                         key: PRNGKey, log_tie: jax.Array, *, num_samples: int, top_t: int,
                         noise: jax.Array | None = None, power_beta: float | None = None
                         ) -> tuple[jax.Array, jax.Array, jax.Array]:
  """The t pairs picked greedily by information gain given the pairs picked before them.

  The top t of ``laplace_gain_segments`` scores every pair against the same posterior, so pairs
  along one feature direction g all score high and their labels teach the same thing. Here pick
  k scores each pair against Sigma_k, the covariance after the curvature of picks 1..k-1:

      Sigma_{k+1} = (Sigma_k^-1 + h_k g_k g_k^T)^-1
                  = Sigma_k - h_k Sigma_k g_k g_k^T Sigma_k / (1 + h_k s_k),

  which needs no label, since h depends on the mean difference only
  (``label_model.outcome_curvature``). The mean, the outcome scores c_mu and the label model's
  probabilities stay those of q. Pick 1 is the top pair of ``laplace_gain_segments``; a pair
  whose g lies in the span of the picks' gs scores less than before, one along a fresh direction
  as before. With S_k = Phi Sigma_k Phi^T over the m segments ([m, m]; pair (i, j) has
  s = S_ii + S_jj - 2 S_ij) the update is rank one in S, so a pick costs O(m^2 + N).

  Args:
    q: the posterior ``LastLayer``.
    segments: the candidate segments [m, T, D].
    index: the pairs as segment indices [N, 2] int32.
    key: PRNG key of the S draws w_s for the label model.
    log_tie: psi, scalar.
    num_samples: S, static.
    top_t: t, static.
    noise: with ``power_beta``, Gumbel noise [N] fixed for the round: pick k takes the largest
      power_beta log IG_k + noise (the first pick is power acquisition's,
      ``candidates.power_scores``); None takes the largest IG_k.
    power_beta: see ``noise``.

  Returns:
    ``(chosen, valid, gain)``: indices into the N pairs in pick order [t] int32; False where no
    pair was left [t] bool; each pick's information gain given the earlier picks, nats, [t].
  """
  phi = laplace.segment_features(q.net, segments)                     # [m, H]
  _, probs, h, c = _pair_outcomes(q, phi, index, key, log_tie, num_samples)
  i, j = index[:, 0], index[:, 1]
  a = phi @ q.scale
  cov_seg = a @ a.T                                                   # Phi Sigma Phi^T, [m, m]
  allowed = distinct_pairs(index)

  def pick(k, carry):
    cov_seg, chosen, valid, gain, taken = carry
    s = jnp.maximum(cov_seg[i, i] + cov_seg[j, j] - 2.0 * cov_seg[i, j], 0.0)
    ig = jnp.sum(probs * rank_one_kls(s, h, c), axis=-1)
    rank = ig if noise is None else power_beta * jnp.log(jnp.maximum(ig, 0.0)) + noise
    rank = jnp.where(taken | ~allowed | jnp.isnan(rank), -jnp.inf, rank)
    p = jnp.argmax(rank).astype(jnp.int32)
    v = cov_seg[:, i[p]] - cov_seg[:, j[p]]                             # Phi Sigma_k g_p
    cov_seg = cov_seg - (h[p] / (1.0 + h[p] * s[p])) * jnp.outer(v, v)
    return (cov_seg, chosen.at[k].set(p), valid.at[k].set(rank[p] > -jnp.inf),
            gain.at[k].set(ig[p]), taken.at[p].set(True))

  init = (cov_seg, jnp.zeros((top_t,), jnp.int32), jnp.zeros((top_t,), bool),
          jnp.zeros((top_t,), cov_seg.dtype), jnp.zeros(index.shape[:1], bool))
  _, chosen, valid, gain, _ = jax.lax.fori_loop(0, top_t, pick, init)
  return chosen, valid, gain
