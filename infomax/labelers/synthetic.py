"""Synthetic teachers: labels from the environment's true reward (the seed's oracle, B-Pref knobs).

The seed's oracle prefers the segment with the larger summed true reward and answers "tie" when
the sums are equal. B-Pref (Lee et al. 2021) adds irrational but realistic teachers; each knob
here is one of theirs, and all compose, applied in this order to a batch of t query pairs:

1. Myopia: segment value R = sum_k gamma^(T-1-k) r_k (gamma = 1: the plain sum).
2. Skip: if both segments lie in the bottom ``skip_fraction`` of the batch's return range,
   answer "can't tell" (it never enters the data, but is counted).
3. Equal: if |R1 - R2| < ``equal_fraction`` * spread, answer "tie".
4. Preference: with ``beta = inf`` the oracle's comparison; otherwise Boltzmann-rational,
   P(left) = sigmoid(beta (R1 - R2) / spread).
5. Mistake: with probability ``mistake_prob``, a left/right answer is flipped.

``spread`` is the standard deviation of the 2t segment values in the batch, so beta and the
thresholds are unit-free: a reward scale change does not silently make a teacher deterministic.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from infomax.reward.preference import ANSWER_CANT_TELL, ANSWER_LEFT, ANSWER_RIGHT, ANSWER_TIE
from infomax.types import PRNGKey

TEACHERS = ("oracle", "boltzmann", "mistake", "myopic", "skip", "equal")


@dataclasses.dataclass(frozen=True)
class TeacherConfig:
  """B-Pref teacher knobs; the defaults are the seed's oracle."""

  beta: float = math.inf
  """Rationality in units of 1/spread; inf: deterministic comparison (the oracle)."""
  mistake_prob: float = 0.0
  """Probability of flipping a left/right answer."""
  gamma: float = 1.0
  """Myopic discount of earlier steps within a segment (1: none)."""
  skip_fraction: float = 0.0
  """Answer can't-tell when both segments are in this bottom fraction of the batch's range."""
  equal_fraction: float = 0.0
  """Answer tie when |R1 - R2| < equal_fraction * spread (0: only exact equality, as the seed)."""

  def __post_init__(self):
    if not self.beta > 0:
      raise ValueError(f"beta={self.beta!r} is invalid; allowed: a number > 0 or inf")
    for name in ("mistake_prob", "skip_fraction"):
      v = getattr(self, name)
      if not 0 <= v < 1:
        raise ValueError(f"{name}={v!r} is invalid; allowed: 0 <= value < 1")
    if not 0 < self.gamma <= 1:
      raise ValueError(f"gamma={self.gamma!r} is invalid; allowed: 0 < value <= 1")
    if not self.equal_fraction >= 0:
      raise ValueError(f"equal_fraction={self.equal_fraction!r} is invalid; allowed: >= 0")


def teacher_preset(name: str) -> TeacherConfig:
  """B-Pref's named teachers (their default settings).

  Raises:
    ValueError: for an unknown name (the message lists ``TEACHERS``).
  """
  presets = {
      "oracle": TeacherConfig(),
      "boltzmann": TeacherConfig(beta=1.0),
      "mistake": TeacherConfig(mistake_prob=0.1),
      "myopic": TeacherConfig(gamma=0.9),
      "skip": TeacherConfig(skip_fraction=0.1),
      "equal": TeacherConfig(equal_fraction=0.1),
  }
  if name not in presets:
    raise ValueError(f"unknown teacher {name!r}; valid: {', '.join(TEACHERS)}")
  return presets[name]


class TeacherAnswers(NamedTuple):
  """Answers to t queries: ``answer`` [t] int (``ANSWER_*`` codes), ``value`` [t, 2] the segment
  values R the teacher compared."""

  answer: jax.Array
  value: jax.Array


def label(cfg: TeacherConfig, true_rewards: jax.Array, key: PRNGKey) -> TeacherAnswers:
  """Answers a batch of queries from the true per-step rewards of their segments.

  Args:
    cfg: the teacher.
    true_rewards: [t, 2, T] true rewards of (left, right) segments of each pair.
    key: PRNG key (used by the Boltzmann and mistake knobs).

  Returns:
    ``TeacherAnswers``.
  """
  k_pref, k_mistake = jax.random.split(key)
  seg_len = true_rewards.shape[-1]
  weights = cfg.gamma ** jnp.arange(seg_len - 1, -1, -1, dtype=true_rewards.dtype)
  value = jnp.sum(true_rewards * weights, axis=-1)  # [t, 2]
  r1, r2 = value[:, 0], value[:, 1]
  spread = jnp.std(value) + 1e-8
  diff = r1 - r2
  if math.isinf(cfg.beta):
    answer = jnp.where(diff > 0, ANSWER_LEFT, jnp.where(diff < 0, ANSWER_RIGHT, ANSWER_TIE))
  else:
    left = jax.random.uniform(k_pref, diff.shape) < jax.nn.sigmoid(cfg.beta * diff / spread)
    answer = jnp.where(left, ANSWER_LEFT, ANSWER_RIGHT)
  if cfg.mistake_prob > 0:
    flip = jax.random.uniform(k_mistake, diff.shape) < cfg.mistake_prob
    swapped = jnp.where(answer == ANSWER_LEFT, ANSWER_RIGHT, ANSWER_LEFT)
    answer = jnp.where(flip & (answer != ANSWER_TIE), swapped, answer)
  if cfg.equal_fraction > 0:
    answer = jnp.where(jnp.abs(diff) < cfg.equal_fraction * spread, ANSWER_TIE, answer)
  if cfg.skip_fraction > 0:
    lo, hi = value.min(), value.max()
    bottom = lo + cfg.skip_fraction * (hi - lo)
    answer = jnp.where(jnp.maximum(r1, r2) < bottom, ANSWER_CANT_TELL, answer)
  return TeacherAnswers(answer=answer.astype(jnp.int32), value=value)
