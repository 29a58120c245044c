"""Test helpers shared by the per-module test files: dtype switching, finiteness, fixed weights, test heights."""

from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import settings

DTYPES = ("float32", "float64")

# Hypothesis profile for the degenerate-input property tests: few, reproducible examples (suite-time budget).
HYP = settings(max_examples=20, deadline=None, derandomize=True)


@contextlib.contextmanager
def precision(name: str):
    """Yields the jnp dtype called ``name``; float64 needs x64 switched on, float32 runs with the default config."""
    if name == "float64":
        with jax.enable_x64():
            yield jnp.float64
    else:
        yield jnp.float32


def finite(tree) -> bool:
    """Whether every leaf of a pytree of arrays is finite everywhere."""
    return all(bool(np.all(np.isfinite(np.asarray(v)))) for v in jax.tree_util.tree_leaves(tree))


def values_and_sum_grads(fn, argnums):
    """``jax.jit`` of ``(*args) -> ((sum(fn(*args)), fn(*args)), gradients of that sum w.r.t. argnums)``: the
    values and their gradients from one compiled program (eagerly, each primitive op compiles on its own)."""

    def total(*args):
        out = fn(*args)
        return jnp.sum(out), out

    return jax.jit(jax.value_and_grad(total, argnums=argnums, has_aux=True))


def weights(shape, dtype):
    """A fixed, non-symmetric weighting so ``sum(w * f)`` has a non-trivial gradient."""
    n = int(np.prod(shape))
    return jnp.asarray(np.cos(np.arange(n) * 0.7).reshape(shape), dtype)


HEIGHT_CASES = ("flat", "cliff", "spike", "checker", "1x1", "2x2", "3x3", "1x5")


def height_image(case: str, dt):
    """Degenerate height maps: flat, a 0 -> 1 cliff at column 4, one spike, a checkerboard, tiny images."""
    r, c = np.indices((8, 8))
    return {
        "flat": jnp.zeros((8, 8), dt),
        "cliff": jnp.asarray(c >= 4, dt),
        "spike": jnp.zeros((8, 8), dt).at[4, 4].set(1.0),
        "checker": jnp.asarray((r + c) % 2, dt),
        "1x1": jnp.ones((1, 1), dt),
        "2x2": jnp.asarray([[0.0, 1.0], [1.0, 0.0]], dt),
        "3x3": jnp.asarray(np.arange(9.0).reshape(3, 3) % 2, dt),
        "1x5": jnp.asarray([[0.0, 1.0, 0.0, 1.0, 1.0]], dt),
    }[case]


def smooth_height(rng: np.random.Generator, size: int = 64) -> np.ndarray:
    """A smooth [0, 1] test height (a twice-integrated white noise from ``rng``, min/max normalized), ``size``
    square."""
    smooth = np.cumsum(np.cumsum(rng.standard_normal((size, size)), 0), 1)
    return (smooth - smooth.min()) / (smooth.max() - smooth.min())


def height_u8(height: np.ndarray) -> np.ndarray:
    """A [0, 1] height as 8-bit grey levels."""
    return np.round(np.asarray(height) * 255).astype(np.uint8)
