"""Structure bases for asphalt: cellular (Worley) noise, ridged and billow shaping, domain warp.

Conventions (as in ``noise/simplex.py``):

* Every function is elementwise over NumPy-broadcast coordinate arrays in *lattice units* (one unit =
  one cell). Results have the broadcast shape and the coordinates' float dtype: float32 by default,
  float64 under ``jax.enable_x64()`` with float64 coordinates. Kernels take any shape; there is
  nothing to ``vmap`` over except parameters.
* Only coefficients are traced (``jitter``, ``softness``, ``sharpness``, ``amount``). ``period`` is
  validated as a Python value; whether any axis wraps is static, the period values are passed as
  data (changing a period does not recompile).

Cellular noise ``worley2(x, y)`` / ``worley3(x, y, z)``
    One feature point per unit cell ``c`` (integer corner) at ``c + 0.5 + jitter * o(c)``, with
    ``o(c)`` in [-0.5, 0.5)^d from the hash below. The 3^d cells around the query's cell are
    searched (9 in 2D, 27 in 3D). ``Worley.f1`` / ``f2`` are the Euclidean distances to the nearest
    and second-nearest of those points; ``Worley.cell`` is the nearest point's cell value ``v(c)`` in
    [-1, 1] (flat plates with random heights). ``f2 - f1`` is 0 on the lines equidistant from two
    points: crack lines between the plates. ``worley3`` at fixed ``z`` is a 2D slice of the 3D field
    (another z, another pattern with the same statistics).

    Search window: a point of a cell two or more cells away is more than 1 from the query, so the
    3^d window gives the exact F1 wherever F1 <= 1 and the exact F2 wherever F2 <= 1; with
    ``jitter <= sqrt(2) - 1`` (2D) F1 is always exact. At ``jitter = 1`` some configurations of the
    hash put a nearer point outside the window. Measured against a 5^d brute force (float64,
    4 x 10^6 points in 2D, 10^6 in 3D, jitter 1): 2D F1 differs at 4 in 10^6 points (by up to 0.055),
    F2 at 1.2 in 10^4 (up to 0.20); 3D F1 at 2 in 10^6 (up to 0.024), F2 at 4 in 10^5 (up to 0.13).
    There the field has a small seam; ``test_window_misses_are_rare`` checks the structure.

    Value ranges. Hard bounds of the window at jitter 1 (the own cell's point is within sqrt(d); the
    point of the x-neighbour on the query's side within sqrt(1.5^2 + (d - 1))): 2D ``f1 <= sqrt(2)``,
    ``f2 <= 1.81``; 3D ``f1 <= sqrt(3)``, ``f2 <= 2.07``; ``0 <= f2 - f1 <= f2``. Measured (float32,
    8 x 10^6 points in 2D, 3 x 10^6 in 3D; median / 99th / 99.99th percentile / largest seen):

    ======  =======  ============================  ============================
    jitter  field    2D                            3D
    ======  =======  ============================  ============================
    1       f1       0.425 / 0.864 / 1.056 / 1.14  0.524 / 0.895 / 1.071 / 1.23
    1       f2       0.702 / 1.091 / 1.300 / 1.45  0.721 / 1.028 / 1.178 / 1.36
    1       f2 - f1  0.229 / 0.815 / 1.089 / 1.22  0.158 / 0.656 / 0.914 / 1.13
    0.5     f1       0.402 / 0.717 / 0.856 / 0.91  0.502 / 0.790 / 0.911 / 1.00
    0.5     f2       0.700 / 1.002 / 1.137 / 1.22  0.715 / 0.951 / 1.069 / 1.17
    ======  =======  ============================  ============================

    At jitter 0 (the square grid of cell centres) ``f1 <= sqrt(2)/2`` (2D) / ``sqrt(3)/2`` (3D) and
    ``f2 <= 1``. ``cell`` is in [-1, 1] exactly (289 values, both ends reached).

    Hash: the permutation polynomial ``P(h) = ((34 h + 1) h) mod 289`` of Gustavson and McEwan's
    noise (a bijection of Z/289). For cell ``c = (c_0, ..., c_{d-1})`` (each axis first reduced mod
    its period, then mod 289), the chain ``h_1 = P(c_0)``, ``h_{k+1} = P(h_k + c_{k mod d})`` runs for
    ``2d + 1`` steps; its last ``d + 1`` values give the offsets ``o_a = h / 289 - 0.5`` (axis a = 0..d-1,
    in order) and the cell value ``v = h / 144 - 1``. Every intermediate is an integer below 2^24, so
    float32 computes it exactly and the GLSL port (``cellular_glsl.py``) reproduces it bit for bit.
    Without a period the pattern repeats every 289 cells (as GLM's simplex noise does).

    ``period=(px, py)`` (3D: ``(px, py)`` or ``(px, py, pz)``; an int for all axes; 0 = that axis
    does not wrap) in whole cells: cell indices are wrapped before hashing, so the field satisfies
    ``f(x + px, y) == f(x, y + py) == f(x, y)``. Any positive integer works (no even-y rule).

Relaxation ``softness = s``
    ``s = 0`` (default) is the exact minimum, which is also what the GLSL exports. ``s > 0`` replaces
    the order statistics by smooth ones of the window's distances ``d_k`` (N = 9 or 27 of them), for
    gradient-based fitting::

        f1_s = -s log sum_k exp(-d_k / s)                                 (soft min)
        f2_s = -s log sum_{j<k} exp(-(d_j + d_k) / s)  -  f1_s            (soft sum of the two nearest,
                                                                          minus the soft min)
        cell_s = sum_k softmax(-d / s)_k v_k

    evaluated with exact shifts so nothing overflows or underflows to log(0). Closed-form bounds:
    ``f1 - s ln N <= f1_s <= f1`` and ``-s ln C(N, 2) <= f2_s - f2 <= s ln N`` (2D: ln 9 = 2.20,
    ln 36 = 3.58; 3D: ln 27 = 3.30, ln 351 = 5.86). Measured max ``|relaxed - exact|`` (float64,
    jitter 1, 2 x 10^5 random points in 2D, 5 x 10^4 in 3D):

    =====  ===============  ===============  =======================================
    s      f1 2D / 3D       f2 2D / 3D       cell, 2D: share of points off by > 0.01
    =====  ===============  ===============  =======================================
    0.001  0.00075 / -      0.00085 / -      1.0 %
    0.003  0.0029 / 0.0030  0.0030 / 0.0029  2.9 %
    0.01   0.0106 / 0.0107  0.0124 / 0.0119  9.5 %
    0.03   0.038 / 0.038    0.041 / 0.046    27 %
    0.1    0.16 / 0.18      0.16 / 0.20      74 %
    =====  ===============  ===============  =======================================

    So for ``s <= 0.03`` the f1 error is at most ~1.1 s (``s ln 3`` where three points tie) and the
    f2 error ~1.5 s; ``test_relaxation_converges_and_bounds_hold`` asserts 1.3 s and 1.5 s (2D). The
    soft cell value differs from the exact one (by > 0.01) only within ~7 s of a crack line
    (f2 - f1 < 7 s), where it blends the two plates' heights. Recommended for fitting: ``s = 0.01``
    (distance errors ~1 % of the value range) to 0.03, annealed towards 0; export with 0.
    ``f1_s`` may go slightly negative (down to ``-s ln N``) at a feature point.

Gradients: distances use a safe square root (nested ``where``), so value and gradient are finite
everywhere, including at a feature point (gradient 0 at the cone tip), on cell boundaries, at points
equidistant from two feature points (the min picks the first in window order), at ``jitter = 0`` and at
huge coordinates. Between those sets F1 and F2 are smooth in the coordinates and in ``jitter``.

Precision: the position inside a cell, ``x - floor(x)``, loses one bit each time ``|x|`` doubles
(at 1e6 in float32 it is known to 0.06 cells): keep offsets small and wrap periodic ones
(``noise.wrap_offset``). Values stay finite for any finite input (cell indices are clamped into the
hash's range after reduction).

Shaping ``ridged(n, sharpness=p) = max(1 - |n|_e, 0)^p`` and ``billow(n) = |n|_e`` of a noise value ``n``
in [-1, 1], with the smooth absolute value ``|n|_e = sqrt(n^2 + e^2) - e`` (``e = 1e-3``): exactly 0 at
0 with gradient 0 (second derivative ``1 / e``), within ``e`` of ``|n|``. ``billow`` is in
[0, 1 - e + e^2/2] = [0, 0.9990005] on [-1, 1]; ``ridged`` in [0, 1] (1 at n = 0; at |n| = 1 it is
(1e-3)^p, not 0). ``ridged`` is 0 where ``|n|_e >= 1`` (inputs past ~1.001), which simplex noise never
reaches.

Domain warp ``warp(x, y, dx, dy, amount=a) = (x + a dx, y + a dy)``: offset the coordinates of one
field by another (noise) field. Intended use, meandering cracks::

    wx = simplex2(x * 0.5, y * 0.5, period=(4, 4))          # offsets periodic with the same tile
    wy = simplex2(x * 0.5 + 17.0, y * 0.5, period=(4, 4))
    w = worley2(*warp(x, y, wx, wy, amount=0.3), period=(8, 8))
    cracks = w.f2 - w.f1

A periodic warp keeps tiling when the offset fields have the same tile as the warped field (here the
tile is 8 cells = 4 simplex periods of frequency 0.5): ``f(x + P + a d(x + P)) = f(x + a d(x) + P)``.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from asphaltfit._src.noise import simplex as noise

__all__ = ["Worley", "billow", "ridged", "warp", "worley2", "worley3", "worley_kernel"]

# --- constants --------------------------------------------------------------------------------------
INV289 = 1.0 / 289.0  # the hash ring Z/289 (289 = 17^2); float32(1/289) in float32 arithmetic
INV144 = 1.0 / 144.0  # cell value v = h / 144 - 1 maps h in {0, ..., 288} onto [-1, 1]
ABS_EPS = 1e-3  # e of the smooth |n|_e = sqrt(n^2 + e^2) - e
ABS_EPS2 = 1e-6  # e^2, written out so float32 and GLSL round the same literal


class Worley(NamedTuple):
    """Cellular noise at each query point; every field has the broadcast shape of the coordinates."""

    f1: jax.Array  # [...] distance to the nearest feature point, >= 0 (>= -s ln N when relaxed)
    f2: jax.Array  # [...] distance to the second-nearest feature point, >= f1 when exact
    cell: jax.Array  # [...] the nearest point's cell value in [-1, 1] (softmax-weighted when relaxed)


# --- hash -------------------------------------------------------------------------------------------


def _mod289(h):
    """``h mod 289`` for integer-valued ``h`` below 2^24, exact: the product by the float32 reciprocal
    can land one multiple off (289 k * (1/289) -> k - ulp), which the two corrections undo."""
    r = h - jnp.floor(h * INV289) * 289.0
    r = jnp.where(r >= 289.0, r - 289.0, r)
    return jnp.where(r < 0.0, r + 289.0, r)


def _permute(h):
    # P(h) = ((34 h + 1) h) mod 289; h < 578 here, so (34 h + 1) h < 1.2e7 < 2^24 is exact in float32
    return _mod289((h * 34.0 + 1.0) * h)


def _wrap(c, period, wrap: bool):
    """Integer-valued cell index ``c`` mod ``period`` (a traced whole number; 0 = unchanged), exactly
    (corrected as in _mod289). ``wrap=False`` (static: no axis is periodic) skips the arithmetic."""
    if not wrap:
        return c
    periodic = period > 0.0
    safe = jnp.where(periodic, period, 1.0)
    r = c - jnp.floor(c / safe) * safe
    r = jnp.where(r >= safe, r - safe, r)
    r = jnp.where(r < 0.0, r + safe, r)
    return jnp.where(periodic, r, c)


def _cell_index(c, period, wrap: bool):
    """Cell index reduced into the hash ring [0, 288]; the clamp only acts past |c| ~ 2^24, where
    float32 cannot hold the index exactly, and keeps the hash finite there."""
    return jnp.clip(_mod289(_wrap(c, period, wrap)), 0.0, 288.0)


def _cell_hash(cells):
    """Offsets in [-0.5, 0.5) per axis and the cell value in [-1, 1] of reduced cell indices."""
    d = len(cells)
    h = None
    out = []
    for step in range(2 * d + 1):
        c = cells[step % d]
        h = _permute(c if h is None else h + c)
        if step >= d:
            out.append(h)
    offsets = [hk * INV289 - 0.5 for hk in out[:d]]
    return offsets, out[d] * INV144 - 1.0


# --- search -----------------------------------------------------------------------------------------


def _safe_sqrt(v):
    positive = v > 0.0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, v, 1.0)), 0.0)


def _window(coords, jitter, period, wrap):
    """Squared distances ``[..., 3^d]`` and cell values ``[..., 3^d]`` of the window's feature points,
    in window order (axis 0 fastest: 2D (dx, dy) = (-1, -1), (0, -1), (1, -1), (-1, 0), ...).

    The window is a trailing axis rather than an unrolled loop: one small graph (fast to compile)."""
    d = len(coords)
    window = [o[::-1] for o in itertools.product((-1.0, 0.0, 1.0), repeat=d)]
    axis_shape = (1,) * coords[0].ndim + (len(window),)
    base = [jnp.floor(c) for c in coords]
    frac = [(c - b)[..., None] for c, b in zip(coords, base, strict=True)]
    offsets = [jnp.asarray([o[a] for o in window], coords[0].dtype).reshape(axis_shape) for a in range(d)]
    cells = [_cell_index(b[..., None] + o, period[a], wrap) for a, (b, o) in enumerate(zip(base, offsets, strict=True))]
    jitter_offsets, values = _cell_hash(cells)
    d2 = None
    for o, u, f in zip(offsets, jitter_offsets, frac, strict=True):
        delta = ((o + 0.5) + jitter * u) - f
        d2 = delta * delta if d2 is None else d2 + delta * delta
    return d2, values


def _nearest_two(v):
    """Over the last axis: a one-hot mask of the first minimum (ties: the earliest in window order),
    the minimum and the minimum over the other entries (the second order statistic). Masks and
    reductions rather than gathers: smaller programs, and no scatter in the gradient."""
    nearest = jnp.argmin(v, axis=-1)[..., None]
    is_nearest = jnp.arange(v.shape[-1]).reshape((1,) * (v.ndim - 1) + (-1,)) == nearest
    m1 = jnp.min(v, axis=-1)
    m2 = jnp.min(jnp.where(is_nearest, jnp.inf, v), axis=-1)
    return is_nearest, m1, m2


def _pick(mask, values):
    return jnp.sum(jnp.where(mask, values, 0.0), axis=-1)


def _exact(d2, values):
    is_nearest, m1, m2 = _nearest_two(d2)
    return Worley(f1=_safe_sqrt(m1), f2=_safe_sqrt(m2), cell=_pick(is_nearest, values))


def _relaxed(d2, values, softness):
    """Soft order statistics (module docstring), with ``softness`` traced; exact where it is <= 0."""
    dist = _safe_sqrt(d2)
    is_nearest, m1, m2 = _nearest_two(dist)
    cell = _pick(is_nearest, values)
    positive = softness > 0.0
    s = jnp.where(positive, softness, 1.0)
    inv_s = 1.0 / s
    # soft min: e1 = sum_k exp(-(d_k - m1) / s) >= 1 (the nearest's term is 1)
    weights = jnp.exp((m1[..., None] - dist) * inv_s)
    e1 = jnp.sum(weights, axis=-1)
    cell_s = jnp.sum(weights * values, axis=-1) / e1
    # pair sum: sum_{j<k} exp(-(d_j + d_k - m1 - m2) / s) = R + exp(-(m2 - m1) / s) Q with
    # r_k = exp(-(d_k - m2) / s) <= 1 over k != nearest, R = sum r_k >= 1 (the pairs with the nearest)
    # and Q = sum_{j<k} r_j r_k = (R^2 - sum r_k^2) / 2 (the pairs without it). Q's cancellation error
    # (ulps of R^2) is negligible next to R >= 1, and every exponent is <= 0.
    exponent = jnp.where(is_nearest, 0.0, (m2[..., None] - dist) * inv_s)
    r = jnp.where(is_nearest, 0.0, jnp.exp(exponent))
    r_sum = jnp.sum(r, axis=-1)
    q_sum = 0.5 * (r_sum * r_sum - jnp.sum(r * r, axis=-1))
    e2 = r_sum + jnp.exp((m1 - m2) * inv_s) * q_sum
    f1_s = m1 - s * jnp.log(e1)
    f2_s = m2 - s * jnp.log(e2) + s * jnp.log(e1)
    return Worley(
        f1=jnp.where(positive, f1_s, m1),
        f2=jnp.where(positive, f2_s, m2),
        cell=jnp.where(positive, cell_s, cell),
    )


@functools.partial(jax.jit, static_argnames=("wrap", "relaxed"))
def _worley(coords, jitter, softness, period, wrap, relaxed):
    # period values are data (one compiled function serves every period); whether any axis wraps
    # and whether the result is relaxed are static
    d2, values = _window(coords, jitter, period, wrap)
    if relaxed:
        return _relaxed(d2, values, softness)
    return _exact(d2, values)


# --- public API ---------------------------------------------------------------------------------------


def _check_period(period, ndim: int) -> tuple[float, ...]:
    if period is None:
        return (0.0,) * ndim
    if isinstance(period, (int, float)) and not isinstance(period, bool):
        period = (period,) * ndim
    period = tuple(period)
    if ndim == 3 and len(period) == 2:
        period = period + (0,)
    if len(period) != ndim:
        want = "2 or 3" if ndim == 3 else "2"
        raise ValueError(f"period must be an int or a tuple of {want} ints, got {period!r}")
    out = []
    for p in period:
        if isinstance(p, bool) or not float(p).is_integer() or p < 0:
            raise ValueError(f"periods must be non-negative whole numbers of cells (0 = no wrap), got {period!r}")
        out.append(float(p))
    return tuple(out)


def _is_python_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _cellular(coords, jitter, softness, period):
    if _is_python_number(jitter) and not 0.0 <= jitter <= 1.0:
        raise ValueError(f"jitter must be in [0, 1] (the 3x3 search window assumes it), got {jitter!r}")
    if _is_python_number(softness) and not (math.isfinite(softness) and softness >= 0.0):
        raise ValueError(f"softness must be a finite number >= 0, got {softness!r}")
    coords = noise.as_float_arrays(*coords)
    dtype = coords[0].dtype
    relaxed = not (_is_python_number(softness) and softness == 0.0)
    return _worley(
        tuple(coords),
        jnp.asarray(jitter, dtype),
        jnp.asarray(softness, dtype),
        jnp.asarray(period, dtype),
        wrap=any(p > 0 for p in period),
        relaxed=relaxed,
    )


def worley_kernel(coords: tuple[jax.Array, ...], period: jax.Array, *, jitter, periodic: bool) -> Worley:
    """The exact field for the noise-basis registry (``noise/registry.py``): ``coords`` (2 or 3 arrays of one
    float dtype), ``period`` a traced ``(2,)`` array (cells along x and y; z does not wrap), ``periodic``
    static. The caller validates (``jitter`` in [0, 1], whole periods)."""
    dtype = coords[0].dtype
    zeros = (jnp.zeros((), dtype),) * (len(coords) - 2)
    wrapped = jnp.stack([period[0], period[1], *zeros]).astype(dtype)[: len(coords)]
    return _worley(
        tuple(coords), jnp.asarray(jitter, dtype), jnp.zeros((), dtype), wrapped, wrap=periodic, relaxed=False
    )


def worley2(
    x: ArrayLike,
    y: ArrayLike,
    *,
    jitter: ArrayLike = 1.0,
    period: int | Sequence[int] | None = None,
    softness: ArrayLike = 0.0,
) -> Worley:
    """2D cellular (Worley) noise, elementwise over broadcast ``x`` and ``y`` (lattice units).

    Args:
      x, y: coordinates, any broadcastable shapes ``[...]``.
      jitter: feature-point displacement in [0, 1] (0 = cell centres, a square grid; 1 = anywhere
        in the cell); traced and differentiable.
      period: ``None``, an int or ``(px, py)`` whole cells (0 = that axis does not wrap); a Python value.
      softness: 0 for the exact F1/F2/cell (what GLSL exports); > 0 for the smooth relaxation of
        the module docstring (traced; a traced value <= 0 gives the exact result).

    Returns:
      ``Worley(f1, f2, cell)``, each ``[...]`` in the coordinates' float dtype.

    Example:
      >>> w = worley2(jnp.arange(4.0) * 0.3, 0.5, period=(8, 8))
      >>> cracks = w.f2 - w.f1
    """
    return _cellular((x, y), jitter, softness, _check_period(period, 2))


def worley3(
    x: ArrayLike,
    y: ArrayLike,
    z: ArrayLike,
    *,
    jitter: ArrayLike = 1.0,
    period: int | Sequence[int] | None = None,
    softness: ArrayLike = 0.0,
) -> Worley:
    """3D cellular (Worley) noise over a 3x3x3 window, elementwise over broadcast ``x``, ``y``, ``z``.

    A fixed ``z`` gives a 2D slice: sections of 3D Voronoi cells, still convex plates but with a wider
    spread of sizes than the 2D field's (cells cut near their ends are small); moving ``z`` morphs them.

    Args:
      x, y, z: coordinates, any broadcastable shapes ``[...]``.
      jitter, softness: as ``worley2``.
      period: ``None``, an int (all axes), ``(px, py)`` (z unwrapped) or ``(px, py, pz)``; a Python value.

    Returns:
      ``Worley(f1, f2, cell)``, each ``[...]`` in the coordinates' float dtype.
    """
    return _cellular((x, y, z), jitter, softness, _check_period(period, 3))


def _smooth_abs(n):
    return jnp.sqrt(n * n + ABS_EPS2) - ABS_EPS


def billow(n: ArrayLike) -> jax.Array:
    """``|n|_e = sqrt(n^2 + e^2) - e`` (e = 1e-3) of a noise value: billowy bumps with soft creases.

    Args:
      n: noise values ``[...]`` (typically simplex in [-1, 1]).

    Returns:
      ``[...]`` in [0, 0.9990005] for n in [-1, 1]; gradient 0 at n = 0.
    """
    (n,) = noise.as_float_arrays(n)
    return _smooth_abs(n)


def ridged(n: ArrayLike, *, sharpness: ArrayLike = 2.0) -> jax.Array:
    """``max(1 - |n|_e, 0) ** sharpness``: sharp ridges where the noise crosses 0.

    Args:
      n: noise values ``[...]`` (typically simplex in [-1, 1]).
      sharpness: exponent p > 0 (traced); larger is thinner ridges.

    Returns:
      ``[...]`` in [0, 1]; 1 on the zero set of ``n``; 0 where ``|n|_e >= 1``.
    """
    if _is_python_number(sharpness) and not sharpness > 0:
        raise ValueError(f"sharpness must be > 0, got {sharpness!r}")
    (n,) = noise.as_float_arrays(n)
    base = 1.0 - _smooth_abs(n)
    positive = base > 0.0
    safe = jnp.where(positive, base, 1.0)
    return jnp.where(positive, safe ** jnp.asarray(sharpness, n.dtype), 0.0)


def warp(x: ArrayLike, y: ArrayLike, dx: ArrayLike, dy: ArrayLike, *, amount: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """Domain warp: ``(x + amount * dx, y + amount * dy)``, broadcast (see the module docstring).

    Args:
      x, y: coordinates ``[...]`` (lattice units).
      dx, dy: offset fields ``[...]``, e.g. two decorrelated simplex fields; periodic with the warped
        field's tile if that field is periodic.
      amount: offset scale in lattice units (traced).

    Returns:
      The warped ``(x, y)``, each ``[...]``.
    """
    x, y, dx, dy = noise.as_float_arrays(x, y, dx, dy)
    a = jnp.asarray(amount, x.dtype)
    return x + a * dx, y + a * dy
