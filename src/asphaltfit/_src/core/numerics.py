"""Guarded arithmetic shared by every module: divisions and square roots whose values and gradients stay
finite where the denominator or the argument is zero.

The idiom is ``jax/_src/image/scale.py``'s nested ``where``: the inner ``where`` replaces the unsafe input
before the operation, the outer one picks the result, so the unused branch never produces an Inf or NaN
whose gradient would leak through the ``where``.
"""

from __future__ import annotations

import functools
import operator

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["host_array", "materialized", "max_last", "safe_ratio", "safe_sqrt", "sum_last"]


def host_array(values, dtype) -> jax.Array:
    """Host values (Python numbers, lists, NumPy arrays; never a tracer) as a device array of ``dtype``,
    converted by NumPy and transferred as they are: ``jnp.asarray`` runs a small compiled program per
    shape and dtype for that (15-30 ms each on 2 cores, a few dozen in a command)."""
    return jax.device_put(np.asarray(values).astype(jnp.dtype(dtype)))


def safe_ratio(num: jax.Array, den: jax.Array, threshold) -> jax.Array:
    """``num / den`` where ``den > threshold``, else 0; finite values and gradients everywhere."""
    ok = den > threshold
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), jnp.zeros_like(num))


def safe_sqrt(x: jax.Array) -> jax.Array:
    """``sqrt(x)`` for ``x >= 0`` whose gradient is 0 (not Inf/NaN) at ``x = 0``."""
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1)), 0)


def sum_last(x: jax.Array, *, keepdims: bool = False) -> jax.Array:
    """``jnp.sum(x, axis=-1)`` over a short static last axis (a 3-vector, a few lights), written as adds left
    to right, ``(x0 + x1) + x2`` (XLA's reduction may add in another order: the two differ by rounding).
    XLA CPU ends a loop fusion at a reduction, so each 3-wide ``jnp.sum`` of a shading pass was its own
    pass over the image; adds fuse into their neighbours."""
    if x.shape[-1] == 0:  # an empty sum, as jnp.sum gives it
        out = jnp.zeros(x.shape[:-1], x.dtype)
    else:
        out = functools.reduce(operator.add, [x[..., i] for i in range(x.shape[-1])])
    return out[..., None] if keepdims else out


def max_last(x: jax.Array, *, keepdims: bool = False) -> jax.Array:
    """``jnp.max(x, axis=-1)`` over a short static last axis, as elementwise maxima (see :func:`sum_last`)."""
    out = functools.reduce(jnp.maximum, [x[..., i] for i in range(x.shape[-1])])
    return out[..., None] if keepdims else out


def materialized(x: jax.Array, data: jax.Array) -> jax.Array:
    """``x``, computed once into a buffer of its own rather than fused into each of its readers.

    XLA CPU duplicates an elementwise producer into every consumer fusion, so a costly cotangent read
    by several loops is computed several times; it also drops optimization barriers. A conditional's
    operand must exist before the conditional runs, and a predicate that depends on ``data`` (any
    traced value) cannot be folded away. The result is ``x`` (the other branch, taken only when
    ``data`` is NaN, gives ``0 * x``); differentiable, and a no-op outside ``jit`` apart from the cost.
    """
    return jax.lax.cond(jnp.isnan(data), _times_zero, _identity, x)


# module-level branches: lambdas made anew per call are new functions to lax.cond, traced again each time
def _times_zero(v):
    return v * 0


def _identity(v):
    return v
