"""Candidate queries: segments cut from the current rollouts, their pairs, and top-t selection.

The seed's Algorithm 1, lines 4-7: m segments sigma^1..sigma^m of T steps are sampled from the
policy's rollouts, pairs of them are ranked by a score, and the top t pairs go to the labeller.
Everything has a static shape; m, T, the number of pairs and t are Python integers.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from infomax.reward.networks import reward_inputs
from infomax.types import PRNGKey, Transition

_EXCLUDED = -1e9  # Log-weight of windows that cross an episode boundary.


class Segments(NamedTuple):
  """m segments of T consecutive steps of one environment.

  Attributes:
    features: reward-network inputs (o_t, a_t), [m, T, D] with D = obs_dim + act_dim.
    true_reward: the environment's reward of each step, [m, T] (for synthetic labellers).
    time: first step of each segment in the rollout, [m] int32.
    env: environment (batch) index of each segment, [m] int32.
  """

  features: jax.Array
  true_reward: jax.Array
  time: jax.Array
  env: jax.Array


def cut_segments(data: Transition, key: PRNGKey, num_segments: int,
                 segment_length: int, num_envs: int | None = None) -> Segments:
  """Cuts m distinct windows of T steps from a rollout, none across an episode boundary.

  A window starting at step t of environment b is inside one episode when no step t..t+T-2
  ended an episode (``done``; step t+T-1 may end it). m windows are drawn uniformly without
  replacement among those (Gumbel top-m); if fewer than m exist, the rest are drawn from the
  windows that cross a boundary, so the shape stays static.

  Args:
    data: a time-major rollout ``Transition`` [T_roll, B].
    key: PRNG key.
    num_segments: m, static.
    segment_length: T, static.
    num_envs: if given, the windows are drawn from this many environments only (drawn uniformly
      without replacement, static), so that more pairs share an episode and its context (for
      reacher: its target); None draws from all B.

  Returns:
    ``Segments`` with leading axis m.

  Raises:
    ValueError: if T > T_roll or m exceeds the number of windows (T_roll - T + 1) * B.
  """
  roll_length, batch = data.done.shape
  if not 1 <= segment_length <= roll_length:
    raise ValueError(f"segment_length={segment_length!r} is invalid for a rollout of "
                     f"{roll_length} steps; allowed: 1 <= value <= {roll_length}")
  num_starts = roll_length - segment_length + 1
  if not 1 <= num_segments <= num_starts * batch:
    raise ValueError(f"num_segments={num_segments!r} is invalid; allowed: 1 <= value <= "
                     f"{num_starts * batch} windows of {segment_length} steps in the rollout")
  if num_envs is not None and not 1 <= num_envs <= batch:
    raise ValueError(f"num_envs={num_envs!r} is invalid; allowed: None or 1 <= value <= {batch} "
                     f"environments in the rollout")
  k_envs, key = jax.random.split(key) if num_envs is not None else (None, key)
  ends = jnp.concatenate([jnp.zeros((1, batch)), jnp.cumsum(data.done, axis=0)])  # [T_roll+1, B]
  crossings = ends[segment_length - 1:segment_length - 1 + num_starts] - ends[:num_starts]
  log_weight = jnp.where(crossings > 0, _EXCLUDED, 0.0)                     # [num_starts, B]
  if num_envs is not None:  # Windows of the other environments rank below every allowed one.
    _, chosen = jax.lax.top_k(jax.random.gumbel(k_envs, (batch,)), num_envs)
    allowed = jnp.zeros((batch,), bool).at[chosen].set(True)
    log_weight = jnp.where(allowed, log_weight, 2 * _EXCLUDED)
  log_weight = log_weight.reshape(-1)                                          # [num_starts * B]
  scores = log_weight + jax.random.gumbel(key, log_weight.shape)
  _, flat = jax.lax.top_k(scores, num_segments)
  time, env = (flat // batch).astype(jnp.int32), (flat % batch).astype(jnp.int32)
  steps = time[:, None] + jnp.arange(segment_length)                        # [m, T]
  features = reward_inputs(data.obs, data.action)
  return Segments(features=features[steps, env[:, None]],
                  true_reward=data.true_reward[steps, env[:, None]], time=time, env=env)


def num_all_pairs(num_segments: int) -> int:
  """m (m - 1) / 2, the number of unordered pairs of distinct segments."""
  return num_segments * (num_segments - 1) // 2


def unrank_pairs(rank: jax.Array, num_segments: int) -> jax.Array:
  """The k-th pair (i, j), i < j, in row-major order of the upper triangle: [...] -> [..., 2].

  Row i holds (i, i+1), ..., (i, m-1) and starts at offset(i) = i (2m - i - 1) / 2, so i is the
  largest row with offset(i) <= k, i.e. floor(((2m - 1) - sqrt((2m - 1)^2 - 8k)) / 2); the float
  estimate is corrected by integer comparisons, and j = k - offset(i) + i + 1. Matches
  ``numpy.triu_indices(m, 1)``.

  Args:
    rank: pair ranks k in [0, m (m - 1) / 2), int.
    num_segments: m, static, <= 46340 (so that offsets fit in int32).
  """
  m = int(num_segments)
  k = rank.astype(jnp.int32)
  b = float(2 * m - 1)
  estimate = jnp.floor((b - jnp.sqrt(jnp.maximum(b * b - 8.0 * k.astype(jnp.float32), 0.0))) / 2)
  i = jnp.clip(estimate.astype(jnp.int32), 0, max(m - 2, 0))

  def offset(row):
    return row * (2 * m - row - 1) // 2

  for _ in range(2):  # float32 rounding leaves the estimate at most one row off.
    i = jnp.where(offset(i) > k, i - 1, i)
    i = jnp.where((i + 1 <= m - 2) & (offset(i + 1) <= k), i + 1, i)
  return jnp.stack([i, k - offset(i) + i + 1], axis=-1)


def pair_indices(key: PRNGKey, num_segments: int, num_pairs: int | None = None) -> jax.Array:
  """Candidate pairs of m segments: all of them, or ``num_pairs`` distinct ones at random.

  Args:
    key: PRNG key (unused for all pairs).
    num_segments: m, static.
    num_pairs: None for all m (m - 1) / 2 pairs in ``numpy.triu_indices`` order, else a uniformly
      random subset of this size, drawn without replacement, static.

  Returns:
    Segment indices [N, 2] int32 with i < j in every row.

  Raises:
    ValueError: if ``num_pairs`` is not in [1, m (m - 1) / 2].
  """
  total = num_all_pairs(num_segments)
  if num_pairs is None:
    rank = jnp.arange(total, dtype=jnp.int32)
  else:
    if not 1 <= num_pairs <= total:
      raise ValueError(f"num_pairs={num_pairs!r} is invalid for {num_segments} segments; "
                       f"allowed: None or 1 <= value <= {total}")
    rank = jax.random.choice(key, total, (num_pairs,), replace=False)
  return unrank_pairs(rank, num_segments)


def gather_pairs(features: jax.Array, pairs: jax.Array) -> jax.Array:
  """Segment pairs for scoring: features [m, T, D] and indices [N, 2] -> [N, 2, T, D]."""
  return features[pairs]


def select_top(scores: jax.Array, pairs: jax.Array, top_t: int) -> tuple[jax.Array, jax.Array]:
  """The ``top_t`` highest-scoring pairs, no unordered pair twice and no segment with itself.

  (i, j) and (j, i) are one pair: of repeated pairs only the highest-scoring copy competes.
  Self-pairs (i, i) and NaN scores are never selected. If fewer than ``top_t`` pairs remain, the
  last entries are marked invalid (static shape).

  Args:
    scores: [N] float.
    pairs: segment indices [N, 2] int.
    top_t: t <= N, static.

  Returns:
    ``(index, valid)``: indices into the N candidates, [t] int32, in decreasing score order, and
    [t] bool.
  """
  top, index = jax.lax.top_k(_competing_scores(scores, pairs), top_t)
  return index.astype(jnp.int32), top > -jnp.inf


def distinct_pairs(pairs: jax.Array) -> jax.Array:
  """[N] bool: False for self-pairs and for all but the first copy of a repeated pair (as
  ``select_top`` treats them)."""
  return _competing_scores(jnp.zeros(pairs.shape[:1]), pairs) > -jnp.inf


def _unordered_keys(pairs: jax.Array) -> tuple[jax.Array, jax.Array]:
  """[N] int keys equal for (i, j) and (j, i), and [N] bool: which pairs are self-pairs."""
  lo, hi = jnp.minimum(pairs[:, 0], pairs[:, 1]), jnp.maximum(pairs[:, 0], pairs[:, 1])
  return lo * (jnp.max(hi) + 1) + hi, lo == hi


def _competing_scores(scores: jax.Array, pairs: jax.Array) -> jax.Array:
  """``scores`` with -inf for self-pairs, NaNs and all but the best copy of a repeated pair."""
  pair_key, is_self = _unordered_keys(pairs)
  s = jnp.where(jnp.isnan(scores) | is_self, -jnp.inf, scores)
  order = jnp.lexsort((-s, pair_key))  # By pair, then best score first.
  sorted_key = pair_key[order]
  repeated = jnp.concatenate([jnp.zeros((1,), bool), sorted_key[1:] == sorted_key[:-1]])
  return jnp.where(jnp.zeros_like(repeated).at[order].set(repeated), -jnp.inf, s)


def mix_random(index: jax.Array, valid: jax.Array, pairs: jax.Array, key: PRNGKey,
               share: float) -> tuple[jax.Array, jax.Array]:
  """A scheme's top t with a share of its slots given to uniformly random pairs.

  Slot i (0-based) is random where floor((i + 1) share) > floor(i share), so every prefix of n
  slots holds floor(n share) random pairs; the other slots take the scheme's picks in order.
  The random pairs are ``select_top`` of uniform scores over the candidates, leaving out every
  pair (either order) among the scheme's t picks, so no pair is asked twice.

  Args:
    index: the scheme's picks, [t] int, best first; valid: [t] bool.
    pairs: the candidate pairs, [N, 2] int.
    key: PRNG key of the random pairs.
    share: in [0, 1), static.

  Returns:
    ``(index, valid)``, [t] each.
  """
  t = index.shape[0]
  slot = np.arange(t)
  is_random = np.floor((slot + 1) * share) > np.floor(slot * share)             # [t], static
  random_before = np.cumsum(is_random) - is_random
  scheme_before = slot - random_before
  pair_key, _ = _unordered_keys(pairs)                                           # [N]
  taken = jnp.any(pair_key[:, None] == pair_key[index][None, :], axis=1)          # [N]
  u = jnp.where(taken, -jnp.inf, jax.random.uniform(key, pair_key.shape))
  r_index, r_valid = select_top(u, pairs, t)
  mixed = jnp.where(is_random, r_index[random_before], index[scheme_before])
  mixed_valid = jnp.where(is_random, r_valid[random_before], valid[scheme_before])
  return mixed.astype(jnp.int32), mixed_valid


def power_scores(scores: jax.Array, key: PRNGKey, beta: float) -> jax.Array:
  """Scores whose top t is a draw of t pairs without replacement, P(pair) proportional to s^beta.

  Power acquisition (Kirsch et al. 2023, "Stochastic batch acquisition: a simple baseline for
  deep active learning"): the top t of beta log s + g, g ~ Gumbel(0, 1), is such a draw
  (Gumbel-top-k). The greedy top t of an uncertainty score takes the extreme tail of one
  round's candidates, often outliers and pairs of one segment; the draw keeps most of the
  preference for high scores and spreads the batch. beta -> infinity is the plain top t, 0 is
  uniform. Returned as exp(c (z - max z)), z = beta log s + g, c = min(1, 1 / beta): positive and
  in z's order, so ``select_top`` and ``select_diverse`` take them as they take scores (for
  beta >= 1 they are s e^(g / beta) up to a constant; c keeps large betas from underflowing).

  Args:
    scores: [N] float, >= 0 (0 is never drawn while a positive score is left).
    key: PRNG key of the Gumbel noise.
    beta: the power, > 0.

  Returns:
    [N] float in [0, 1].
  """
  z = beta * jnp.log(jnp.maximum(scores, 0.0)) + jax.random.gumbel(key, scores.shape)
  z = jnp.where(jnp.isnan(z), -jnp.inf, z)
  return jnp.exp(jnp.minimum(1.0, 1.0 / beta) * (z - jnp.max(z)))


def select_diverse(scores: jax.Array, pairs: jax.Array, top_t: int, num_segments: int,
                   reuse_penalty: float) -> tuple[jax.Array, jax.Array]:
  """Greedy top-t that discounts pairs reusing an already chosen segment.

  The top-t pairs of one round often share a segment (one segment in an uncertain region paired
  with many others), so their labels overlap. Pick k takes the best pair by

      s_k(i, j) = s(i, j) * penalty ** (n_k(i) + n_k(j)),

  n_k(i) the times segment i is in pairs 1..k-1. penalty = 1 is ``select_top``; 0 allows a
  segment again only once no fresh pair with a positive score is left. Scores must be >= 0 (all
  the schemes' are). Pairs are cleaned as in ``select_top`` (no repeats, self-pairs or NaNs).

  Args:
    scores: [N] float, >= 0.
    pairs: segment indices [N, 2] int in [0, num_segments).
    top_t: t <= N, static.
    num_segments: m, static.
    reuse_penalty: the factor per reuse, in [0, 1].

  Returns:
    ``(index, valid)`` as ``select_top``, in the greedy order.
  """
  s = _competing_scores(scores, pairs)

  def pick(k, carry):
    chosen, valid, uses, taken = carry
    reuse = uses[pairs[:, 0]] + uses[pairs[:, 1]]
    eff = jnp.where(taken | (s == -jnp.inf), -jnp.inf, s * reuse_penalty ** reuse)
    i = jnp.argmax(eff).astype(jnp.int32)
    return (chosen.at[k].set(i), valid.at[k].set(eff[i] > -jnp.inf),
            uses.at[pairs[i]].add(1.0), taken.at[i].set(True))

  init = (jnp.zeros((top_t,), jnp.int32), jnp.zeros((top_t,), bool),
          jnp.zeros((num_segments,)), jnp.zeros(s.shape, bool))
  chosen, valid, _, _ = jax.lax.fori_loop(0, top_t, pick, init)
  return chosen, valid
