"""Simplex noise in JAX: GLM-faithful 2D/3D simplex, the corrected 3D kernel, and periodic (tileable) noise.

Conventions (stated once for the package):

* Noise is a function of *lattice coordinates*: one unit is one lattice cell. ``simplex2(x, y)`` is
  elementwise with NumPy broadcasting; the result has the inputs' float dtype (float32 by default,
  float64 under ``jax.enable_x64()`` with float64 inputs).
* Output range: every variant is designed to lie in [-1, 1]; the largest ``|value|`` measured over 10^6
  random points is reported in docs/noise.md (``tests/test_noise.py::test_range`` asserts the bound).
* Noise is exactly zero at its lattice vertices.
* Gradients in the coordinates are analytic (a custom JVP): a corner's ``w^k dot(g, d)`` has
  gradient ``w^k g - 2k w^(k-1) dot(g, d) d``; they equal autodiff's of the same arithmetic to rounding.

Variants:

``simplex2(x, y)`` / ``simplex3(x, y, z, variant="glm")``
    The same arithmetic, in the same order, as GLM 0.9.9's ``glm::simplex(vec2)`` / ``glm::simplex(vec3)``
    (``glm/gtc/noise.inl``), which the original C++ project called: Gustavson and McEwan's
    (Ashima) simplex noise with the permutation polynomial ``mod289((34x + 1) x)``, 41 gradients on a
    diamond in 2D (radial kernel ``(0.5 - r^2)^4``, scale 130) and 7x7 gradients on an octahedron in 3D
    (kernel ``(0.6 - r^2)^4``, scale 42). In float32 it agrees with PyGLM's ``glm.simplex`` to ~1e-6.
``simplex3(..., variant="fixed")``
    GLM's 3D kernel radius 0.6 reaches past the simplex a corner belongs to, so a corner's
    contribution is cut off while still non-zero when the point leaves its simplex: the noise has small
    jumps across simplex boundaries. webgl-noise fixed this in 2020 with kernel ``(0.5 - r^2)^4`` and
    scale 105; ``"fixed"`` is that function.
``period=``
    Periodic noise in the manner of Gustavson and McEwan's psrdnoise (JCGT 11(1), 2022), without
    gradient rotation: the lattice is transformed so that its vertices repeat along the x and y axes
    (2D: an axis-aligned hexagonal lattice; 3D: the body-centred cubic lattice of psrdnoise3), lattice
    vertices are wrapped by the period before hashing, so the noise satisfies
    ``f(x + px, y) == f(x, y + py) == f(x, y)``. Periods are in lattice units; a 2D period along y must
    be even (the hexagonal lattice repeats every two rows), any integer works in 3D. A period of 0 on
    an axis leaves that axis unwrapped. psrdnoise uses its own gradients, kernels and scales (2D:
    ``(0.8 - r^2)^4``, scale 10.9; 3D: ``(0.5 - r^2)^3``, scale 39.5), so periodic noise is a
    different function from the GLM one, with the same character and range.

Precision: lattice coordinates are float32 by default. The position inside a cell loses one bit each
time the coordinate's magnitude doubles: at |x| ~ 1000 the cell position is known to ~6e-5, at 1e4 to
~5e-4 and at 1e6 to 0.06 cells (noise values are then coarse but finite). Keep offsets small: wrap them
by the period for periodic noise (``wrap_offset``).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "simplex2",
    "simplex3",
    "wrap_offset",
    "glm_simplex2",
    "glm_simplex3",
    "periodic_simplex2",
    "periodic_simplex3",
    "wrap_lattice",
    "as_float_arrays",
]

# --- GLM 2D constants -------------------------------------------------------------------------------
_G2 = 0.211324865405187  # (3 - sqrt(3)) / 6: unskew factor
_F2 = 0.366025403784439  # (sqrt(3) - 1) / 2: skew factor
_G2X2M1 = -0.577350269189626  # -1 + 2 * G2
_INV41 = 0.024390243902439  # 1 / 41: 41 gradients on a line, folded onto a diamond
# taylorInvSqrt(r) = 1.79284291400159 - 0.85373472095314 r: first-order Taylor 1/sqrt(r) around r = 0.7
_TIS_A = 1.79284291400159
_TIS_B = 0.85373472095314
# --- GLM 3D constants -------------------------------------------------------------------------------
_G3 = 1.0 / 6.0  # unskew factor
_F3 = 1.0 / 3.0  # skew factor
# GLM's n_ = 0.142857142857 (~1/7; 7x7 gradients over a square, folded onto an octahedron) is a little
# *below* 1/7. In float32 it rounds to 0.14285715, a little *above* 1/7, and the gradient selection
# floor(p / 49), floor(j / 7) relies on that. In double precision GLM's own constant lands p = 49k one
# cell short and picks gradients outside the 7x7 set: values reach 4.3 (this is why PyGLM's dvec3
# simplex disagrees with its vec3 one by up to 4). We use the float32-rounded constant at every precision,
# so float64 evaluates GLM's float32 function with more digits.
_INV7 = 0.1428571492433548


def _mod289(x):
    # GLM detail::mod289: x - floor(x * (1 / 289)) * 289 (multiplication by the reciprocal, as GLM does)
    return x - jnp.floor(x * (1.0 / 289.0)) * 289.0


def _glm_mod(x, y):
    # glm::mod(x, y) = x - y * floor(x / y) (a true division, unlike mod289)
    return x - y * jnp.floor(x / y)


def _permute(x):
    # GLM detail::permute: mod289(((x * 34) + 1) * x), a permutation polynomial of the ring Z/289
    return _mod289((x * 34.0 + 1.0) * x)


def _fract(x):
    return x - jnp.floor(x)


class _Corner(NamedTuple):
    """One lattice corner's share of a simplex sum: ``norm * w^k * dot(g, d)``."""

    d: tuple  # the point minus the corner (the coordinates minus a constant: dd/dx = identity)
    g: tuple  # the corner's gradient vector (hashed from the lattice: constant inside a cell)
    w: jax.Array  # the falloff base max(r^2 - |d|^2, 0)
    norm: jax.Array | None  # a constant factor (GLM 2D's taylorInvSqrt of g), or None


def _falloff(w, power: int):
    # w^4 as (w w)(w w), w^3 as (w w) w: the order GLM and psrdnoise multiply in
    w2 = w * w
    return w2 * w2 if power == 4 else w2 * w


def _weight_and_dot(c: _Corner, power: int):
    """``(norm * w^k, dot(g, d))`` of one corner, multiplied in the kernels' order."""
    f = _falloff(c.w, power)
    if c.norm is not None:
        f = f * c.norm
    return f, _sum_products(c.g, c.d)


def _noise_sum(corners, power: int, scale: float):
    total = None
    for c in corners:
        f, dot = _weight_and_dot(c, power)
        total = f * dot if total is None else total + f * dot
    return scale * total


def _noise_value_and_gradient(corners, power: int, scale: float):
    """:func:`_noise_sum` and its gradient in the coordinates, from the same per-corner values: per corner
    ``d/dx_j = norm (w^k g_j - 2 k w^(k-1) dot(g, d) d_j)`` (``g`` and ``norm`` are constant inside a
    cell, ``w = 0`` outside the kernel's radius)."""
    total, grad = None, None
    for c in corners:
        f, dot = _weight_and_dot(c, power)
        w_k1 = c.w * c.w if power == 3 else c.w * c.w * c.w  # w^(k-1)
        slope = (-2.0 * power) * w_k1 * dot
        if c.norm is not None:
            slope = slope * c.norm
        terms = [f * gj + slope * dj for gj, dj in zip(c.g, c.d, strict=True)]
        total = f * dot if total is None else total + f * dot
        grad = terms if grad is None else [a + b for a, b in zip(grad, terms, strict=True)]
    return scale * total, [scale * g for g in grad]


def _sum_products(a, b):
    """``a[0] b[0] + a[1] b[1] + ...`` added left to right, as GLM's ``dot`` (the kernels' order)."""
    total = a[0] * b[0]
    for x, y in zip(a[1:], b[1:], strict=True):
        total = total + x * y
    return total


def _periods(*periods):
    """The periods that are Python numbers, static (wrapping by 0 is skipped at trace time); None for an
    array's place (:func:`_traced`)."""
    return tuple(p if isinstance(p, (int, float)) else None for p in periods)


def _traced(*periods):
    return tuple(p for p in periods if not isinstance(p, (int, float)))


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _noise(corners_fn, static, *args):
    """``scale * sum(norm * w^k * dot(g, d))`` over the corners ``corners_fn`` finds, differentiated
    analytically in the coordinates (:func:`_noise_value_and_gradient`), with the forward arithmetic unchanged.

    Autodiff's backward pass through the kernel was most of a gradient program. Measured 2026-12-23 (the
    gradient of one octave's height field, before -> after): a 2D octave compiles to 2,152 -> 1,233 lines
    of optimized HLO in 0.51 -> 0.34 s, a 3D one 3,687 -> 2,715 in 0.82 -> 0.68 s; at 512^2 with a second
    (2D) octave the gradient runs in 22.1 -> 17.0 ms (2D) and 42.8 -> 33.8 ms (3D).

    ``args``: the coordinates, then the array-valued entries of ``static`` (its None places) in order.
    ``static``: the kernel's constants and static periods. The gradient in a period is 0 (it only picks
    the lattice vertices a point hashes), as autodiff's was.
    """
    corners, power, scale = _corners(corners_fn, static, args)
    return _noise_sum(corners, power, scale)


def _corners(corners_fn, static, args):
    n_traced = sum(p is None for p in static)
    coords, traced = args[: len(args) - n_traced], iter(args[len(args) - n_traced :])
    extra = tuple(next(traced) if p is None else p for p in static)
    return corners_fn(coords, extra)


@_noise.defjvp
def _noise_jvp(corners_fn, static, primals, tangents):
    value, grad = _noise_value_and_gradient(*_corners(corners_fn, static, primals))
    return value, _sum_products(grad, tangents[: len(grad)])


def glm_simplex2(x, y):
    """GLM 0.9.9 ``simplex(vec2)``: same operations in the same order."""
    return _noise(_glm2_corners, (), x, y)


def _glm2_corners(coords, extra):
    del extra
    x, y = coords
    s = x * _F2 + y * _F2  # dot(v, vec2(C.y))
    ix = jnp.floor(x + s)
    iy = jnp.floor(y + s)
    t = ix * _G2 + iy * _G2  # dot(i, vec2(C.x))
    x0x = x - ix + t
    x0y = y - iy + t
    i1x = jnp.where(x0x > x0y, 1.0, 0.0).astype(x.dtype)
    i1y = 1.0 - i1x
    x1x = x0x + _G2 - i1x
    x1y = x0y + _G2 - i1y
    x2x = x0x + _G2X2M1
    x2y = x0y + _G2X2M1
    ix = _glm_mod(ix, 289.0)
    iy = _glm_mod(iy, 289.0)
    corners = []
    for (cx, cy), ox, oy in (((x0x, x0y), 0.0, 0.0), ((x1x, x1y), i1x, i1y), ((x2x, x2y), 1.0, 1.0)):
        p = _permute(_permute(iy + oy) + ix + ox)
        w = jnp.maximum(0.5 - (cx * cx + cy * cy), 0.0)
        gx = 2.0 * _fract(p * _INV41) - 1.0
        h = jnp.abs(gx) - 0.5
        a0 = gx - jnp.floor(gx + 0.5)
        corners.append(_Corner((cx, cy), (a0, h), w, _TIS_A - _TIS_B * (a0 * a0 + h * h)))
    return corners, 4, 130.0


def glm_simplex3(x, y, z, *, radius2: float, scale: float, strict_ties: bool = False):
    """GLM 0.9.9 ``simplex(vec3)`` with kernel ``(radius2 - r^2)^4`` and output ``scale``.

    GLM ranks the cell coordinates with three cyclic ``>=`` comparisons. Where all three are equal
    (the cell's main diagonal: lattice vertices, and points a z-slice on a lattice plane hits on a
    regular pattern) all three say "greater", the corner offsets become (0,0,0) and (1,1,1) twice, and
    GLM returns a value from a simplex the point is not in (at a vertex up to ~0.7 instead of 0).
    ``strict_ties=True`` makes the third comparison strict, a consistent total order (the fixed
    variant); the GLM variant keeps GLM's behaviour.
    """
    return _noise(_glm3_corners, (radius2, scale, strict_ties), x, y, z)


def _glm3_corners(coords, extra):
    x, y, z = coords
    radius2, scale, strict_ties = extra
    s = x * _F3 + y * _F3 + z * _F3
    ix = jnp.floor(x + s)
    iy = jnp.floor(y + s)
    iz = jnp.floor(z + s)
    t = ix * _G3 + iy * _G3 + iz * _G3
    x0 = (x - ix + t, y - iy + t, z - iz + t)
    one = jnp.ones((), x.dtype)
    # g = step(x0.yzx, x0): 1 where x0 >= its cyclic successor
    g = [jnp.where(x0[k] >= x0[(k + 1) % 3], one, 0.0) for k in range(3)]
    if strict_ties:
        g[2] = jnp.where(x0[2] > x0[0], one, 0.0)
    l_ = tuple(1.0 - gk for gk in g)
    lzxy = (l_[2], l_[0], l_[1])
    i1 = tuple(jnp.minimum(g[k], lzxy[k]) for k in range(3))
    i2 = tuple(jnp.maximum(g[k], lzxy[k]) for k in range(3))
    x1 = tuple(x0[k] - i1[k] + _G3 for k in range(3))
    x2 = tuple(x0[k] - i2[k] + _F3 for k in range(3))  # 2 * G3 = 1/3 = C.y
    x3 = tuple(x0[k] - 0.5 for k in range(3))
    ix, iy, iz = _mod289(ix), _mod289(iy), _mod289(iz)
    # ns = n_ * D.wyz - D.xzx = (2 n_, 0.5 n_ - 1, n_), evaluated in the input precision as GLM does
    ns_z = jnp.asarray(_INV7, x.dtype)
    ns_x = ns_z * 2.0
    ns_y = ns_z * 0.5 - 1.0
    corners = []
    for xc, oc in ((x0, (0.0, 0.0, 0.0)), (x1, i1), (x2, i2), (x3, (1.0, 1.0, 1.0))):
        p = _permute(_permute(_permute(iz + oc[2]) + iy + oc[1]) + ix + oc[0])
        j = p - 49.0 * jnp.floor(p * ns_z * ns_z)  # mod(p, 7 * 7)
        x_ = jnp.floor(j * ns_z)
        y_ = jnp.floor(j - 7.0 * x_)  # mod(j, 7)
        gx = x_ * ns_x + ns_y
        gy = y_ * ns_x + ns_y
        gz = 1.0 - jnp.abs(gx) - jnp.abs(gy)
        sh = -jnp.where(gz <= 0.0, one, 0.0)  # -step(h, 0)
        gx = gx + (jnp.floor(gx) * 2.0 + 1.0) * sh
        gy = gy + (jnp.floor(gy) * 2.0 + 1.0) * sh
        norm = _TIS_A - _TIS_B * (gx * gx + gy * gy + gz * gz)
        gx, gy, gz = gx * norm, gy * norm, gz * norm
        w = jnp.maximum(radius2 - (xc[0] * xc[0] + xc[1] * xc[1] + xc[2] * xc[2]), 0.0)
        corners.append(_Corner(xc, (gx, gy, gz), w, None))
    return corners, 4, scale


def wrap_lattice(v, period):
    """``v mod period`` where ``period > 0``; ``v`` unchanged where the period is 0 (no wrapping).

    ``v`` are lattice vertices (exact half-integers), so the result must be exact: XLA may divide by
    multiplying with the reciprocal (-21 / 7 -> -3.0000002), so the remainder is corrected into
    [0, period) afterwards; a whole-period error would hash a different vertex.
    """
    if isinstance(period, (int, float)) and period <= 0:
        return v
    safe = jnp.where(period > 0, period, 1.0) if not isinstance(period, (int, float)) else period
    r = v - safe * jnp.floor(v / safe)
    r = jnp.where(r >= safe, r - safe, r)
    r = jnp.where(r < 0, r + safe, r)
    if isinstance(period, (int, float)):
        return r
    return jnp.where(period > 0, r, v)


# --- psrdnoise's gradient angles: their sines and cosines in float32 ---------------------------------
# psrdnoise's gradient is (cos a, sin a) of an angle a = h * step, h a hashed lattice value (a whole
# number in [0, 289)). XLA's CPU sin and cos took 5.6-5.8 ms per million float32 values on two cores (exp:
# 0.4 ms), and the periodic kernels take six (2D) or eight (3D) a point: most of their time. The angles
# lie in [0, 1123], where a Cody-Waite reduction by pi/2 and two short polynomials do the job in float32.
_PSRD2_STEP = 0.07482
_PSRD3_STEP = 3.883222077
_PIO2 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)  # pi/2 in parts of 8, 11 and 24 bits
# musl's __sindf and __cosdf (FreeBSD; Bruce D. Evans): on |r| <= pi/4, sin r = r + r^3 S(r^2) and
# cos r = 1 + r^2 C(r^2), minimax polynomials with errors below 2^-37
_SIN_POLY = (-0.166666666416265235595, 0.0083333293858894631756, -0.000198393348360966317347, 2.7183114939898219064e-6)
_COS_POLY = (-0.499999997251031003120, 0.0416666233237390631894, -0.00138867637746099294692, 2.43904487962774090654e-5)


def _split12(step: float) -> tuple[float, float]:
    """float32 ``step`` as ``hi + lo``, ``hi`` its leading 12 bits: ``h * hi`` and ``h * lo`` are exact in
    float32 for whole numbers ``h < 2^12``."""
    k = np.float32(step)
    exponent = np.frexp(k)[1]
    hi = np.float32(np.round(np.float64(k) * 2.0 ** (12 - exponent)) * 2.0 ** (exponent - 12))
    return float(hi), float(np.float32(k - hi))


def _hashed_sin_cos(h, step: float):
    """``(sin a, cos a)`` of the float32 angle ``a = h * step`` for the kernels' hashed ``h`` (whole numbers
    in [0, 289)), elementwise.

    float64, the reference precision, calls ``jnp.sin`` and ``jnp.cos`` of the float64 angle. float32:

    * ``a = h * hi + h * lo`` (:func:`_split12`): both products are exact, so ``a`` is the correctly rounded
      ``h * step`` however the compiler fuses multiply-adds (it fused ``h * step`` into the next subtraction,
      a different angle by up to half an ulp: 6e-5 at 1100);
    * ``r + lo = a - j pi/2``, ``j = round(a 2 / pi)``, with pi/2 in three parts (``j`` times the first two
      is exact for ``|j| < 2^13``) and the roundings of the subtractions kept (2Sum), so ``|r| <= pi/4``
      carries ~1e-14 error;
    * the polynomials ``_SIN_POLY``, ``_COS_POLY`` at ``r``, corrected to first order by ``lo``, then picked
      and signed by the quadrant ``j mod 4``.

    Against float64 sin and cos of the same float32 angle, for every whole ``h`` in [0, 2048) and both
    kernels' steps: at most 5.9e-8 (half an ulp of 1), 0.81 ulp of the value on the 289 hashes, which 95%
    get correctly rounded (``tests/test_noise.py`` asserts one ulp of 1 and 90%); XLA's own calls: 3.2e-8
    and 99%, and with them the periodic kernels took 2.5-4x as long. ``h`` is clipped to [0, 2047] first
    (the range where all of this holds), so every finite input gives values in [-1, 1]; a NaN stays NaN.
    No derivative flows through here: the kernels' gradient vectors are constant inside a cell.
    """
    if h.dtype == jnp.float64:
        angle = h * step
        return jnp.sin(angle), jnp.cos(angle)
    hi, lo_step = _split12(step)
    h = jnp.clip(h, 0.0, 2047.0)  # a no-op on the kernels' hashes; keeps any finite input in range
    angle = h * hi + h * lo_step
    j = jnp.round(angle * (2.0 / np.pi))
    t = angle - j * _PIO2[0]  # exact
    p1 = j * _PIO2[1]  # exact
    r1 = t - p1
    b1 = r1 - t  # 2Sum: e1 is the exact rounding error of t - p1
    e1 = (t - (r1 - b1)) + (-p1 - b1)
    p2 = j * _PIO2[2]
    r = r1 - p2
    lo = e1 + ((r1 - r) - p2)  # Fast2Sum, |r1| >> |p2|
    z = r * r
    s = r + (r * z * (_SIN_POLY[0] + z * (_SIN_POLY[1] + z * (_SIN_POLY[2] + z * _SIN_POLY[3]))) + lo * (1.0 - 0.5 * z))
    w = z * z
    c = 1.0 + (z * _COS_POLY[0] + (w * _COS_POLY[1] + ((w * z) * (_COS_POLY[2] + z * _COS_POLY[3]) - r * lo)))
    q = j - 4.0 * jnp.floor(j * 0.25)  # j mod 4 in {0, 1, 2, 3}, exact (j is a whole number)
    sin = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin, cos


def _psrd_mod289(x):
    """``x - 289 floor(x / 289)``, psrdnoise's ``mod(x, 289.0)``, for whole numbers ``|x| < 2^24``: with the
    reciprocal's product, which can put ``floor`` one off at a multiple of 289, corrected into [0, 289)
    after; the same values as the true division (also exact there), which cost the 3D kernel a third of its
    time once its sines and cosines were fast (24 -> 16 ms at 1024², one measurement)."""
    r = x - 289.0 * jnp.floor(x * (1.0 / 289.0))
    r = jnp.where(r >= 289.0, r - 289.0, r)
    return jnp.where(r < 0.0, r + 289.0, r)


def _psrd_permute(i):
    im = _psrd_mod289(i)
    return _psrd_mod289((im * 34.0 + 10.0) * im)


def periodic_simplex2(x, y, px, py):
    """psrdnoise2 (alpha = 0): periodic simplex noise on an axis-aligned hexagonal lattice."""
    return _noise(_psrd2_corners, _periods(px, py), x, y, *_traced(px, py))


def _psrd2_corners(coords, periods):
    x, y = coords
    px, py = periods
    u = x + y * 0.5
    i0u = jnp.floor(u)
    i0v = jnp.floor(y)
    cmp = jnp.where(u - i0u >= y - i0v, jnp.ones((), x.dtype), 0.0)
    o1u, o1v = cmp, 1.0 - cmp
    v0x, v0y = i0u - i0v * 0.5, i0v
    corners = (
        (v0x, v0y),
        (v0x + o1u - o1v * 0.5, v0y + o1v),
        (v0x + 0.5, v0y + 1.0),
    )
    out = []
    for vx, vy in corners:
        xw = wrap_lattice(vx, px)
        yw = wrap_lattice(vy, py)
        iu = jnp.floor(xw + 0.5 * yw + 0.5)  # back to lattice space, rounding away wrap errors
        iv = jnp.floor(yw + 0.5)
        h = _psrd_mod289(iu)
        h = _psrd_mod289((h * 51.0 + 2.0) * h + iv)
        h = _psrd_mod289((h * 34.0 + 10.0) * h)
        dx, dy = x - vx, y - vy
        w = jnp.maximum(0.8 - (dx * dx + dy * dy), 0.0)
        sin, cos = _hashed_sin_cos(h, _PSRD2_STEP)
        out.append(_Corner((dx, dy), (cos, sin), w, None))
    return out, 4, 10.9


def periodic_simplex3(x, y, z, px, py, pz):
    """psrdnoise3 (alpha = 0): periodic simplex noise on the body-centred cubic lattice."""
    return _noise(_psrd3_corners, _periods(px, py, pz), x, y, z, *_traced(px, py, pz))


def _psrd3_corners(coords, periods):
    x, y, z = coords
    px, py, pz = periods
    # uvw = M x with M = [[0,1,1],[1,0,1],[1,1,0]]; vertices v = M^-1 i with M^-1 = (J - 2I) / 2 ... = Mi
    uvw = (y + z, x + z, x + y)
    i0 = tuple(jnp.floor(c) for c in uvw)
    f0 = tuple(c - i for c, i in zip(uvw, i0, strict=True))
    one = jnp.ones((), x.dtype)
    g_ = (
        jnp.where(f0[1] >= f0[0], one, 0.0),
        jnp.where(f0[2] >= f0[1], one, 0.0),
        jnp.where(f0[2] >= f0[0], one, 0.0),
    )
    l_ = tuple(1.0 - gk for gk in g_)
    g = (l_[2], g_[0], g_[1])
    l = (l_[0], l_[1], g_[2])  # noqa: E741
    o1 = tuple(jnp.minimum(a, b) for a, b in zip(g, l, strict=True))
    o2 = tuple(jnp.maximum(a, b) for a, b in zip(g, l, strict=True))
    lattice = (
        i0,
        tuple(i + o for i, o in zip(i0, o1, strict=True)),
        tuple(i + o for i, o in zip(i0, o2, strict=True)),
        tuple(i + 1.0 for i in i0),
    )

    def to_x(i):  # Mi = 0.5 * [[-1,1,1],[1,-1,1],[1,1,-1]]
        return (
            0.5 * (-i[0] + i[1] + i[2]),
            0.5 * (i[0] - i[1] + i[2]),
            0.5 * (i[0] + i[1] - i[2]),
        )

    out = []
    for ic in lattice:
        v = to_x(ic)
        d = (x - v[0], y - v[1], z - v[2])
        vw = (wrap_lattice(v[0], px), wrap_lattice(v[1], py), wrap_lattice(v[2], pz))
        iw = (
            jnp.floor(vw[1] + vw[2] + 0.5),
            jnp.floor(vw[0] + vw[2] + 0.5),
            jnp.floor(vw[0] + vw[1] + 0.5),
        )
        h = _psrd_permute(_psrd_permute(_psrd_permute(iw[2]) + iw[1]) + iw[0])
        sz = h * -0.006920415 + 0.996539792
        szp = jnp.sqrt(1.0 - sz * sz)  # |sz| <= 0.99654, so the argument is >= 0.0069
        sin, cos = _hashed_sin_cos(h, _PSRD3_STEP)
        gx, gy, gz = cos * szp, sin * szp, sz
        w = jnp.maximum(0.5 - (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]), 0.0)
        out.append(_Corner(d, (gx, gy, gz), w, None))
    return out, 3, _PSRD3_SCALE


# psrdnoise3 scales by 39.5, which lets values reach 1.041 (found by gradient ascent from the largest of
# 2e6 random samples, float64); 37.8 = 39.5 / 1.045 keeps periodic 3D noise inside [-1, 1].
_PSRD3_SCALE = 37.8


# --- public API ---------------------------------------------------------------------------------------


def as_float_arrays(*args):
    """The arguments as arrays of one float dtype (float32 unless a float64 is given), broadcast together."""
    arrays = [jnp.asarray(a) for a in args]
    dtype = jnp.result_type(*arrays, jnp.float32)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.float32
    shape = jnp.broadcast_shapes(*(a.shape for a in arrays))
    return [jnp.broadcast_to(a.astype(dtype), shape) for a in arrays]


def _check_period(period, ndim: int, *, two_d: bool) -> tuple[float, ...] | None:
    if period is None:
        return None
    if isinstance(period, (int, float)) and not isinstance(period, bool):
        period = (period,) * ndim
    period = tuple(period)
    if len(period) == 2 and ndim == 3:
        period = period + (0,)
    if len(period) != ndim:
        raise ValueError(f"period must be an int or a tuple of {ndim} (or 2) ints, got {period!r}")
    out = []
    for p in period:
        if not float(p).is_integer() or p < 0:
            raise ValueError(f"periods must be non-negative integers (0 = no wrap), got {period!r}")
        out.append(float(p))
    if two_d and out[1] % 2:
        raise ValueError(f"the 2D periodic lattice repeats every two rows: the y period must be even, got {period!r}")
    return tuple(out)


@functools.partial(jax.jit, static_argnames=("period",))
def _simplex2(x, y, period):
    if period is None:
        return glm_simplex2(x, y)
    return periodic_simplex2(x, y, period[0], period[1])


@functools.partial(jax.jit, static_argnames=("period", "variant"))
def _simplex3(x, y, z, period, variant):
    if period is not None:
        return periodic_simplex3(x, y, z, *period)
    if variant == "glm":
        return glm_simplex3(x, y, z, radius2=0.6, scale=42.0)
    return glm_simplex3(x, y, z, radius2=0.5, scale=105.0, strict_ties=True)


def simplex2(x, y, *, period: int | Sequence[int] | None = None) -> jax.Array:
    """2D simplex noise, elementwise over broadcast ``x`` and ``y`` (lattice units).

    Args:
      x, y: coordinates, any broadcastable shapes.
      period: ``None`` for GLM's ``glm::simplex(vec2)``; an int or ``(px, py)`` for periodic noise
        (psrdnoise lattice) that repeats after ``px`` units in x and ``py`` (even) units in y.

    Returns:
      Noise values in [-1, 1] with the broadcast shape and the inputs' float dtype.

    Example:
      >>> v = simplex2(jnp.arange(4.0) * 0.1, 0.5)
    """
    p = _check_period(period, 2, two_d=True)
    x, y = as_float_arrays(x, y)
    return _simplex2(x, y, p)


def simplex3(x, y, z, *, period: int | Sequence[int] | None = None, variant: str = "glm") -> jax.Array:
    """3D simplex noise, elementwise over broadcast ``x``, ``y``, ``z`` (lattice units).

    Args:
      x, y, z: coordinates, any broadcastable shapes.
      period: ``None`` for the GLM lattice; an int (all axes) or ``(px, py)`` / ``(px, py, pz)`` for
        periodic psrdnoise3-style noise (0 = that axis does not wrap).
      variant: ``"glm"`` (GLM 0.9.9, kernel 0.6, scale 42: faithful to the original, with small
        jumps across simplex boundaries and GLM's wrong values where the three cell coordinates tie)
        or ``"fixed"`` (webgl-noise's 2020 kernel 0.5, scale 105, and a consistent tie order).
        Periodic noise has its own kernel: ``variant`` must then be left at its default.

    Returns:
      Noise values in [-1, 1] with the broadcast shape and the inputs' float dtype.
    """
    if variant not in ("glm", "fixed"):
        raise ValueError(f"variant must be 'glm' or 'fixed', got {variant!r}")
    p = _check_period(period, 3, two_d=False)
    if p is not None and variant != "glm":
        raise ValueError("periodic noise uses psrdnoise's kernel; variant='fixed' has no periodic form")
    x, y, z = as_float_arrays(x, y, z)
    return _simplex3(x, y, z, p, variant)


def wrap_offset(offset: float, period: float) -> float:
    """Reduces a texture offset modulo a period (lattice units), keeping float32 coordinates accurate."""
    if period <= 0:
        return float(offset)
    return float(offset) % float(period)
