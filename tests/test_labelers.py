"""Synthetic teachers: the seed's oracle by hand, and each B-Pref knob's effect."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from infomax.labelers import TeacherConfig, label, teacher_preset
from infomax.reward.preference import ANSWER_CANT_TELL, ANSWER_LEFT, ANSWER_RIGHT, ANSWER_TIE

KEY = jax.random.PRNGKey(0)


def _pairs(r1, r2, seg_len=2):
  """Pairs whose segments have constant per-step rewards r1 / r2: values seg_len * r."""
  r1, r2 = jnp.asarray(r1, jnp.float32), jnp.asarray(r2, jnp.float32)
  return jnp.stack([jnp.repeat(r1[:, None], seg_len, 1), jnp.repeat(r2[:, None], seg_len, 1)], 1)


def test_oracle_known_answers():
  # Sums: (2, 0) left, (0, 2) right, (1, 1) tie, (-2, -4) left.
  rewards = _pairs([1.0, 0.0, 0.5, -1.0], [0.0, 1.0, 0.5, -2.0])
  out = jax.jit(lambda r, k: label(TeacherConfig(), r, k))(rewards, KEY)
  np.testing.assert_array_equal(out.answer, [ANSWER_LEFT, ANSWER_RIGHT, ANSWER_TIE, ANSWER_LEFT])
  np.testing.assert_allclose(out.value, [[2, 0], [0, 2], [1, 1], [-2, -4]])


def test_myopic_discount_weights_late_steps():
  # Left: rewards (1, 0); right: (0, 0.95). Plain sums 1 > 0.95 -> left.
  # gamma = 0.9: left 0.9 * 1 + 0 = 0.9, right 0.9 * 0 + 0.95 = 0.95 -> right.
  rewards = jnp.array([[[1.0, 0.0], [0.0, 0.95]]])
  assert int(label(TeacherConfig(), rewards, KEY).answer[0]) == ANSWER_LEFT
  out = label(TeacherConfig(gamma=0.9), rewards, KEY)
  np.testing.assert_allclose(out.value, [[0.9, 0.95]], rtol=1e-6)
  assert int(out.answer[0]) == ANSWER_RIGHT


def test_boltzmann_and_mistake_rates():
  n = 4000
  k1, k2 = jax.random.split(KEY)
  r1 = jax.random.normal(k1, (n,))
  rewards = _pairs(r1, r1 - 0.5 * jnp.std(r1))  # left always better by half a spread (values)
  oracle = label(TeacherConfig(), rewards, k2).answer
  assert bool((oracle == ANSWER_LEFT).all())
  # Boltzmann with beta -> 0 is a coin; with beta large it matches the oracle.
  coin = label(TeacherConfig(beta=1e-3), rewards, k2).answer
  assert abs(float((coin == ANSWER_LEFT).mean()) - 0.5) < 0.05
  sharp = label(TeacherConfig(beta=1e3), rewards, k2).answer
  assert float((sharp == ANSWER_LEFT).mean()) > 0.99
  wrong = label(TeacherConfig(mistake_prob=0.2), rewards, k2).answer
  assert abs(float((wrong == ANSWER_RIGHT).mean()) - 0.2) < 0.03


def test_equal_and_skip_thresholds():
  # Values 2 * r: (0, 0.02) nearly equal; (-10, -9.8) both bottom of the range; (10, 0) clear.
  rewards = _pairs([0.0, -5.0, 5.0], [0.01, -4.9, 0.0])
  out = label(TeacherConfig(equal_fraction=0.05, skip_fraction=0.2), rewards, KEY)
  np.testing.assert_array_equal(out.answer, [ANSWER_TIE, ANSWER_CANT_TELL, ANSWER_LEFT])


def test_presets_and_errors():
  assert teacher_preset("oracle") == TeacherConfig()
  with pytest.raises(ValueError, match="oracle"):
    teacher_preset("psychic")
  with pytest.raises(ValueError, match="mistake_prob"):
    TeacherConfig(mistake_prob=1.5)
