"""infomax.checkpoint: a round trip, and a clear error for a checkpoint that does not fit."""

import jax.numpy as jnp
import numpy as np
import pytest

from infomax import checkpoint


def _tree():
  # Keys sort as written, so the flat indices are a_count 0, b_empty 1 (not saved), c_params 2.
  return {"a_count": jnp.array([3], jnp.int32), "b_empty": jnp.zeros((0, 2)),
          "c_params": {"w": jnp.arange(6.0).reshape(2, 3)}}


def test_round_trip_keeps_values_and_empty_leaves(tmp_path):
  checkpoint.save(str(tmp_path), 7, _tree())
  assert checkpoint.latest_step(str(tmp_path)) == 7
  step, back = checkpoint.restore(str(tmp_path), _tree())
  assert step == 7
  np.testing.assert_array_equal(back["c_params"]["w"], np.arange(6.0).reshape(2, 3))
  np.testing.assert_array_equal(back["a_count"], [3])
  assert back["b_empty"].shape == (0, 2)


@pytest.mark.parametrize("change, message", [
    (lambda t: {**t, "c_params": {"w": jnp.zeros((2, 4))}},
     r"array 2 is float32\[2, 3\], this run's state wants float32\[2, 4\] for "
     r"\['c_params'\]\['w'\]"),
    (lambda t: {**t, "a_count": jnp.array([3.0])},
     r"array 0 is int32\[1\], this run's state wants float32\[1\] for \['a_count'\]"),
    (lambda t: {**t, "d_extra": jnp.ones(5)},
     r"holds 2 arrays, this run's state 3; it has nothing for \['d_extra'\] \(5,\)"),
    (lambda t: {"a_count": t["a_count"]}, r"holds 2 arrays, this run's state 1: it was written"),
])
def test_restore_names_the_array_that_does_not_fit(tmp_path, change, message):
  """A checkpoint of another version (an array more or less, another shape or dtype) is
  refused with a ValueError naming the first difference, before orbax reads any data."""
  checkpoint.save(str(tmp_path), 2, _tree())
  with pytest.raises(ValueError, match=message):
    checkpoint.restore(str(tmp_path), change(_tree()))


def test_restore_without_a_checkpoint_says_so(tmp_path):
  with pytest.raises(FileNotFoundError, match="no checkpoint in"):
    checkpoint.restore(str(tmp_path / "none"), _tree())
