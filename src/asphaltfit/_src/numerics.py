"""Guarded arithmetic shared by every module: divisions and square roots whose values and gradients stay
finite where the denominator or the argument is zero.

The idiom is ``jax/_src/image/scale.py``'s nested ``where``: the inner ``where`` replaces the unsafe input
before the operation, the outer one picks the result, so the unused branch never produces an Inf or NaN
whose gradient would leak through the ``where``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["safe_ratio", "safe_sqrt"]


def safe_ratio(num: jax.Array, den: jax.Array, threshold) -> jax.Array:
    """``num / den`` where ``den > threshold``, else 0; finite values and gradients everywhere."""
    ok = den > threshold
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), jnp.zeros_like(num))


def safe_sqrt(x: jax.Array) -> jax.Array:
    """``sqrt(x)`` for ``x >= 0`` whose gradient is 0 (not Inf/NaN) at ``x = 0``."""
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1)), 0)
