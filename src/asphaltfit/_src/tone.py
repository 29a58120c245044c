"""Monotone tone curves: a piecewise-linear map of normalized [0, 1] heights onto stored [0, 1] values.

Why: a sum of simplex octaves, min/max normalized, fills [0, 1] with a nearly symmetric, bell-shaped
value distribution. A real height scan is stored with its own range (asphalt_02's values span about
0.35 to 0.85, its 1st-99th percentiles) and a skewed distribution (aggregate stands up, pits go down).
A tone curve applied after normalization lets a fit match the reference's values without touching the
octaves' spectral shape more than needed.

Definition: ``K`` knots at evenly spaced inputs ``x_i = i / (K - 1)`` with outputs
``0 <= c_0 <= c_1 <= ... <= c_{K-1} <= 1``, linear between knots. A fit parametrizes it by ``K + 1``
unconstrained logits ``t``: ``w = softmax(t)`` are the gaps below the first knot, between knots and above
the last, so ``c_i = w_0 + ... + w_i``; every parameter value is a valid monotone curve inside [0, 1].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["apply_tone", "curve_from_logits", "logits_from_curve"]

_GAP_FLOOR = 1e-6


def apply_tone(h: jax.Array, curve: jax.Array) -> jax.Array:
    """Maps [0, 1] heights through the piecewise-linear curve with outputs ``curve`` at even knots."""
    k = curve.shape[0]
    x = jnp.clip(h, 0.0, 1.0) * (k - 1)
    i = jnp.clip(jnp.floor(x), 0, k - 2).astype(jnp.int32)
    t = x - i.astype(x.dtype)
    c = curve.astype(h.dtype)
    return c[i] * (1.0 - t) + c[i + 1] * t


def curve_from_logits(logits: jax.Array) -> jax.Array:
    """``K + 1`` unconstrained logits -> ``K`` non-decreasing knot outputs inside [0, 1]."""
    return jnp.cumsum(jax.nn.softmax(logits))[:-1]


def logits_from_curve(curve) -> np.ndarray:
    """Logits whose curve is ``curve`` (gaps below ``1e-6`` are raised to it); identity: [0, .., 1]."""
    c = np.clip(np.asarray(curve, np.float64), 0.0, 1.0)
    gaps = np.diff(np.concatenate([[0.0], c, [1.0]]))
    return np.log(np.maximum(gaps, _GAP_FLOOR))
