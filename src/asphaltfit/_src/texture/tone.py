"""Monotone tone curves: a smooth, strictly increasing map of normalized [0, 1] heights onto stored values.

Why: a sum of simplex octaves, min/max normalized, fills [0, 1] with a nearly symmetric, bell-shaped
value distribution. A real height scan is stored with its own range (asphalt_02's values span about
0.35 to 0.85, its 1st-99th percentiles) and a skewed distribution (aggregate stands up, pits go down).
A tone curve applied after normalization lets a fit match the reference's values without touching the
octaves' spectral shape more than needed.

Definition: ``K`` knots at evenly spaced inputs ``x_i = i / (K - 1)`` with outputs ``c_0 < c_1 < ... <
c_{K-1}``, joined by the monotone cubic Hermite spline of Fritsch and Carlson (1980) with Fritsch and
Butland's tangents: secants ``d_i = (c_{i+1} - c_i) (K - 1)``; interior tangents the harmonic mean
``m_i = 2 d_{i-1} d_i / (d_{i-1} + d_i)`` (0 where either secant is 0); end tangents ``m_0 = d_0``,
``m_{K-1} = d_{K-2}``. The curve is C1 (no kinks, so no density steps), passes through every knot and is
monotone; where every secant is positive its slope is at least half the smallest secant (a harmonic mean
is at most twice its smaller term, and a Hermite cubic with end slopes ``<= 2 d`` keeps a slope of at
least ``d / 2``). Inputs are clipped to [0, 1].

Why a slope floor: where a tone curve is flat, many input values map onto a few output values: a
plateau of one grey level with dithered edges (posterization), which a quantile loss barely sees. A fit
therefore parametrizes the curve with a floor on every secant: ``K + 1`` unconstrained logits ``t``,
``w = softmax(t)``; ``w_0`` is the gap below the first knot and ``w_K`` above the last (the output range
``[c_0, c_{K-1}]`` comes out of the fit, inside [0, 1]); the inner gaps share the range ``R = w_1 + ... +
w_{K-1}`` as ``g_i = R (f / (K - 1) + (1 - f) w_i / R)``, so every secant is at least ``f`` times the
mean slope ``R`` (``f = SLOPE_FLOOR``) and the steepest-to-flattest density ratio the curve can add is
at most ``2 / f``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from asphaltfit._src.core.numerics import materialized, safe_ratio

__all__ = ["SLOPE_FLOOR", "apply_tone", "curve_from_logits", "logits_from_curve", "roughness", "tangents"]

#: Each secant of a fitted curve is at least this fraction of its mean slope.
SLOPE_FLOOR = 0.5
_GAP_FLOOR = 1e-6


def tangents(curve):
    """Fritsch-Butland tangents (per unit input) at the knots of ``curve`` (module docstring); NumPy or JAX."""
    xp = np if isinstance(curve, np.ndarray) else jnp
    k = curve.shape[0]
    d = (curve[1:] - curve[:-1]) * (k - 1)
    if k == 2:
        return xp.stack([d[0], d[0]])
    a, b = d[:-1], d[1:]
    positive = (a > 0) & (b > 0)
    if xp is np:
        inner = np.where(positive, 2 * a * b / np.where(positive, a + b, 1.0), 0.0)
    else:
        inner = jnp.where(positive, safe_ratio(2 * a * b, a + b, 0.0), 0.0)
    return xp.concatenate([d[:1], inner, d[-1:]])


@jax.jit
def apply_tone(h: jax.Array, curve: jax.Array) -> jax.Array:
    """Maps [0, 1] heights through the monotone cubic with outputs ``curve`` at even knots (module docstring)."""
    k = curve.shape[0]
    c = curve.astype(h.dtype)
    if k == 1:
        return jnp.broadcast_to(c[0], h.shape)
    return _hermite(h, c, tangents(c) / (k - 1))  # tangents per knot spacing


def _hermite_eval(h, c, m):
    """The cubic Hermite spline through ``(i / (K - 1), c_i)`` with slopes ``m_i`` per knot spacing, at
    ``clip(h, 0, 1)``, and ``(i, weights)``: the segment index and the four basis weights ``(h00, h10, h01,
    h11)``."""
    k = c.shape[0]
    x = jnp.clip(h, 0.0, 1.0) * (k - 1)
    i = jnp.clip(jnp.floor(x), 0, k - 2).astype(jnp.int32)
    t = x - i.astype(x.dtype)
    t2 = t * t
    t3 = t2 * t
    weights = (2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2)
    knots = tuple(_select(v, i) for v in (c[:-1], m[:-1], c[1:], m[1:]))
    return sum(w * v for w, v in zip(weights, knots, strict=True)), (i, weights)


#: Segment tables up to this long are read by a tree of selects, longer ones by a gather.
_SELECT_TREE_MAX = 32


def _select(table, i):
    """``table[i]`` for int32 ``i`` in ``[0, len(table))``, exactly: for tables of up to
    ``_SELECT_TREE_MAX`` entries, by a tree of selects on the bits of ``i`` (one per bit and entry pair).

    XLA CPU gathers one element a loop iteration: the four gathers of the segment's knots and tangents
    were most of ``apply_tone``'s time. At 512^2 with the fit's 17 knots (16 segments, 15 selects a
    table) the forward pass took 5.2 ms with gathers and 2.3 ms with the trees, value and gradient 6.7
    and 3.9 ms (measured one after the other, same machine). A longer table costs a select per entry, so
    it is gathered."""
    n = table.shape[0]
    if n > _SELECT_TREE_MAX:
        return table[i]
    vals = [table[min(j, n - 1)] for j in range(1 << max(n - 1, 0).bit_length())]  # padded to 2^bits
    bit = 0
    while len(vals) > 1:
        odd = (i >> bit) & 1 == 1
        vals = [jnp.where(odd, vals[2 * j + 1], vals[2 * j]) for j in range(len(vals) // 2)]
        bit += 1
    return jnp.broadcast_to(vals[0], i.shape)


@jax.custom_vjp
def _hermite(h, c, m):
    return _hermite_eval(h, c, m)[0]


def _hermite_fwd(h, c, m):
    return _hermite(h, c, m), (h, c, m)


def _hermite_bwd(res, g):
    """The gradient, with the knots' part as one 4-wide scatter-add over the segments.

    JAX's own transpose of the four gathers ``c[i], m[i], c[i+1], m[i+1]`` is four scatter-adds, and
    XLA recomputed the whole upstream cotangent ``g`` (the sum of every statistic's gradient) inside
    each of them: 4 passes of 2.3-3.2 ms at 512^2 in the fit step. ``numerics.materialized`` makes XLA compute
    ``g`` once; then one scatter sums the four weighted copies.
    """
    h, c, m = res
    k = c.shape[0]
    g = materialized(g, c[0])
    _, h_vjp, (i, weights) = jax.vjp(functools.partial(_hermite_eval, c=c, m=m), h, has_aux=True)
    (dh,) = h_vjp(g)
    parts = jnp.stack([w * g for w in weights], -1).reshape(-1, 4)
    per_segment = jnp.zeros((k - 1, 4), g.dtype).at[i.reshape(-1)].add(parts)
    dc = jnp.zeros(k, g.dtype).at[:-1].add(per_segment[:, 0]).at[1:].add(per_segment[:, 2])
    dm = jnp.zeros(k, g.dtype).at[:-1].add(per_segment[:, 1]).at[1:].add(per_segment[:, 3])
    return dh, dc.astype(c.dtype), dm.astype(m.dtype)


_hermite.defvjp(_hermite_fwd, _hermite_bwd)


@functools.partial(jax.jit, static_argnames=("floor",))
def curve_from_logits(logits: jax.Array, *, floor: float = SLOPE_FLOOR) -> jax.Array:
    """``K + 1`` unconstrained logits -> ``K`` increasing knot outputs inside [0, 1], secants floored."""
    w = jax.nn.softmax(logits)
    inner = w[1:-1]
    span = jnp.sum(inner)
    gaps = span * floor / inner.shape[0] + (1 - floor) * inner
    return jnp.concatenate([w[:1], w[0] + jnp.cumsum(gaps)])


def logits_from_curve(curve, *, floor: float = SLOPE_FLOOR) -> np.ndarray:
    """Logits whose curve is ``curve`` where that curve obeys the floor; otherwise the nearest such curve
    (its flat gaps raised to the floor). Identity: ``[0, .., 1]``."""
    c = np.clip(np.asarray(curve, np.float64), 0.0, 1.0)
    gaps = np.maximum(np.diff(np.concatenate([[0.0], c, [1.0]])), _GAP_FLOOR)
    inner = gaps[1:-1]
    span = inner.sum()
    shares = np.maximum((inner - span * floor / inner.size) / (1 - floor), _GAP_FLOOR * span)
    w = np.concatenate([gaps[:1], shares * span / shares.sum(), gaps[-1:]])
    return np.log(w / w.sum())


@jax.jit
def roughness(curve: jax.Array) -> jax.Array:
    """``mean_i (log d_{i+1} - log d_i)^2`` over the secants ``d_i`` of ``curve``: 0 for a curve of constant
    slope, large for a staircase of steep and flat segments (which makes plateaus with speckled edges even
    where each segment obeys the floor). Finite for any increasing curve; secants are floored at 1e-12."""
    d = jnp.maximum(curve[1:] - curve[:-1], 1e-12)
    steps = jnp.diff(jnp.log(d))
    return jnp.mean(steps * steps) if steps.shape[0] else jnp.zeros((), curve.dtype)
