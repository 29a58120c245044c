"""The short-axis reductions written as elementwise adds and maxima, against NumPy's reductions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import DTYPES, precision

from asphaltfit._src.core.numerics import max_last, sum_last


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("width", [1, 2, 3, 5])
def test_sum_last_and_max_last_equal_numpy_in_the_reductions_order(dtype, width):
    """Bit for bit: NumPy sums fewer than 8 elements left to right, as ``sum_last`` does."""
    x = np.random.default_rng(width).normal(size=(4, 6, width)).astype(dtype) * 1e3
    with precision(dtype) as dt:
        xs = jnp.asarray(x, dt)
        s, m = sum_last(xs), max_last(xs)
        sk, mk = sum_last(xs, keepdims=True), max_last(xs, keepdims=True)
    assert s.dtype == np.dtype(dtype) and m.dtype == np.dtype(dtype)
    np.testing.assert_array_equal(np.asarray(s), x.sum(axis=-1))
    np.testing.assert_array_equal(np.asarray(m), x.max(axis=-1))
    np.testing.assert_array_equal(np.asarray(sk), x.sum(axis=-1, keepdims=True))
    np.testing.assert_array_equal(np.asarray(mk), x.max(axis=-1, keepdims=True))


def test_gradients_of_sum_last_and_max_last():
    """The sum's gradient is 1 everywhere; the maximum's is a share of 1 among the tied largest entries."""
    x = jnp.asarray([[1.0, 3.0, 2.0], [2.0, 2.0, 2.0], [0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(np.asarray(jax.grad(lambda v: jnp.sum(sum_last(v)))(x)), np.ones((3, 3)))
    g = np.asarray(jax.grad(lambda v: jnp.sum(max_last(v)))(x))
    assert np.isfinite(g).all() and (g >= 0).all()
    np.testing.assert_allclose(g.sum(axis=-1), 1.0, atol=1e-7)
    np.testing.assert_array_equal(g[0], [0.0, 1.0, 0.0])  # no tie: all of it to the largest


def test_sum_last_of_an_empty_axis_is_zero():
    """No lights: the empty sum is 0, as ``jnp.sum`` gives it, in the input's shape and dtype."""
    s = sum_last(jnp.zeros((4, 2, 0), jnp.float32), keepdims=True)
    assert s.shape == (4, 2, 1) and s.dtype == jnp.float32 and not np.asarray(s).any()
