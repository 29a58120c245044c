"""Noise bases: the registry of octave kinds a height field can sum (kind -> JAX kernel, GLSL port).

An octave's ``kind`` in a config names an entry of :data:`BASES`. Each entry says how to evaluate one
octave's unit-amplitude field on lattice coordinates, whether it has a periodic (tileable) form, and how
the GLSL writer calls its port. ``height.py`` evaluates octaves only through this registry and
``glsl.py`` writes only what it finds here, refusing a kind without a GLSL port instead of writing
another noise in its place.

Kernel signature (traced arrays, lattice units; ``variant`` and ``periodic`` are static)::

    kernel(x, y, z, period, shape, *, periodic: bool, variant: str) -> field values

``period`` is the octave's period in lattice cells along x and y (a traced ``(2,)`` array; ignored
when ``periodic`` is False); ``shape`` holds the octave's shape parameters (:class:`Shape`). 2D kinds ignore
``z``.

The kinds, each combined into the height by ``amplitude * field`` (a sum; a field below 0 digs in):

===========  ==================================================================================  =======
kind         field                                                                               range
===========  ==================================================================================  =======
``2d``       GLM simplex(vec2), or the periodic psrdnoise-style lattice (``noise/simplex.py``)   [-1, 1]
``3d``       a z-slice of simplex(vec3) (GLM, ``fixed`` variant, or periodic)                    [-1, 1]
``ridged``   ``max(1 - |n|_e, 0)^sharpness`` of a 2D simplex ``n``: sharp ridges                 [0, 1]
``billow``   ``|n|_e`` of a 2D simplex: billowy bumps with soft creases                          [0, 1)
``cracks``   ``-(1 - smoothstep(0, width, F2 - F1))`` of cellular noise: crack lines             [-1, 0]
             (valleys of half-width ``width`` cells) on the edges of the cells
``plates``   the cell value of cellular noise's nearest point: flat plates at random             [-1, 1]
             heights, bounded by steps where cracks would run
``spots``    ``1 - smoothstep(0, width, F1)``: round bumps of radius ``width`` cells at          [0, 1]
             the feature points (pebbles, aggregate tops)
``patches``  ``smoothstep(-width, width, n)`` of a 2D simplex ``n``: flat raised patches         [0, 1]
             (1) on a flat base (0), about half the area each, their rounded edges
             ``2 width`` wide in noise units (repairs, worn and raised areas of a road)
===========  ==================================================================================  =======

``|n|_e = sqrt(n^2 + 1e-6) - 1e-3`` and the cellular field are ``cellular.py``'s (F1, F2: distances to
the nearest and second-nearest feature point, ``jitter`` their displacement in the cell). Any kind may
be domain-warped (``warp = a`` cells): its coordinates are moved by ``a`` times two decorrelated 2D
simplex fields at the octave's own lattice, periodic with it, so cracks meander instead of running
straight and periodic octaves still tile.

The cellular kinds are exact (a min over feature points): their value is not differentiable across cell
boundaries in the coordinates, so a fit frees only their amplitudes (their noise is then computed once,
like every octave's); jitter, width, sharpness and warp are set in the config.

Adding a noise kind: write its JAX kernel (in ``noise/simplex.py``, ``cellular.py`` or its own module), its GLSL
port, add one :class:`NoiseBasis` here, and test it against an independent oracle.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from asphaltfit._src.noise import cellular, cellular_glsl
from asphaltfit._src.noise import simplex as noise

__all__ = ["NoiseBasis", "Shape", "BASES", "basis", "glsl_float", "glsl_sources", "warp"]


def glsl_float(v) -> str:
    """A GLSL float literal that parses to exactly float32(v)."""
    v32 = np.float32(v)
    if not np.isfinite(v32):
        raise ValueError(f"cannot write {v!r} as a GLSL float")
    return np.format_float_scientific(v32, unique=True)


class Shape(NamedTuple):
    """An octave's shape parameters (traced scalars inside a kernel; see ``height.Octave``)."""

    jitter: jax.Array  # cellular feature-point displacement in [0, 1]
    width: jax.Array  # crack half-width in cells
    sharpness: jax.Array  # ridge exponent
    warp: jax.Array  # domain warp in cells


@dataclasses.dataclass(frozen=True)
class NoiseBasis:
    """One octave kind.

    Attributes:
      kind: the config's ``kind`` string.
      dims: 2 (a plane) or 3 (a z-slice of a volume).
      kernel: ``(x, y, z, period, shape, *, periodic, variant) -> values`` (module docstring).
      even_period: a periodic octave needs an even period (the hexagonal 2D simplex lattice).
      glsl_source: GLSL functions the calls need besides the simplex source, which is always written
        (several kinds may share one source).
      glsl_call: ``(xy, octave, period, variant) -> str``: the GLSL expression of the unit field at the
        ``vec2`` expression ``xy`` for ``height.Octave`` ``octave`` (``period``: ``(px, py)`` cells,
        ``(0, 0)`` = not periodic).
      shaped: its field depends on a shape parameter (jitter, width or sharpness), so that a fit
        freeing ``"shape"`` moves it.
    """

    kind: str
    dims: int
    kernel: Callable
    even_period: bool
    glsl_source: str
    glsl_call: Callable[[str, object, int, str], str]
    shaped: bool = False


def _simplex2_kernel(x, y, z, period, shape, *, periodic: bool, variant: str):
    del z, shape, variant  # a plane; GLM's 2D kernel has one variant
    if periodic:
        return noise.periodic_simplex2(x, y, period[0], period[1])
    return noise.glm_simplex2(x, y)


def _simplex3_kernel(x, y, z, period, shape, *, periodic: bool, variant: str):
    del shape
    if periodic:
        return noise.periodic_simplex3(x, y, z, period[0], period[1], 0.0)
    if variant == "glm":
        return noise.glm_simplex3(x, y, z, radius2=0.6, scale=42.0)
    return noise.glm_simplex3(x, y, z, radius2=0.5, scale=105.0, strict_ties=True)


def _ridged_kernel(x, y, z, period, shape, *, periodic: bool, variant: str):
    return cellular.ridged(
        _simplex2_kernel(x, y, z, period, shape, periodic=periodic, variant=variant), sharpness=shape.sharpness
    )


def _billow_kernel(x, y, z, period, shape, *, periodic: bool, variant: str):
    return cellular.billow(_simplex2_kernel(x, y, z, period, shape, periodic=periodic, variant=variant))


def _smoothstep(edge, t):
    u = jnp.clip(t / edge, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _patches_kernel(x, y, z, period, shape, *, periodic: bool, variant: str):
    n = _simplex2_kernel(x, y, z, period, shape, periodic=periodic, variant=variant)
    return _smoothstep(2.0 * shape.width, n + shape.width)


def _cracks_kernel(x, y, z, period, shape, *, periodic: bool, variant: str):
    del z, variant
    w = cellular.worley_kernel((x, y), period, jitter=shape.jitter, periodic=periodic)
    return _smoothstep(shape.width, w.f2 - w.f1) - 1.0


def _spots_kernel(x, y, z, period, shape, *, periodic: bool, variant: str):
    del z, variant
    w = cellular.worley_kernel((x, y), period, jitter=shape.jitter, periodic=periodic)
    return 1.0 - _smoothstep(shape.width, w.f1)


def _plates_kernel(x, y, z, period, shape, *, periodic: bool, variant: str):
    del z, variant
    return cellular.worley_kernel((x, y), period, jitter=shape.jitter, periodic=periodic).cell


# Decorrelating shifts of the two warp fields (lattice units; any values far from each other).
_WARP_SHIFT_X = (17.3, 9.1)
_WARP_SHIFT_Y = (-3.7, 31.9)


def warp(x, y, period, amount, *, periodic: bool):
    """Domain warp: ``(x + a n(x + sx), y + a n(y + sy))`` with two 2D simplex fields of the octave's
    lattice (periodic with it when ``periodic``), ``a = amount`` in cells."""

    def field(shift):
        return _simplex2_kernel(x + shift[0], y + shift[1], None, period, None, periodic=periodic, variant="glm")

    return x + amount * field(_WARP_SHIFT_X), y + amount * field(_WARP_SHIFT_Y)


_SIMPLEX_GLSL = """\
// ---- noise: ports of asphaltfit/_src/noise/simplex.py (float32, same operations in the same order) ----
// GLM 0.9.9 simplex(vec2): Gustavson & McEwan simplex noise,
// permutation polynomial mod289((34x + 1) x).
const float ASPHALT_G2 = 2.1132487e-01;     // (3 - sqrt(3)) / 6: unskew factor
const float ASPHALT_F2 = 3.660254e-01;      // (sqrt(3) - 1) / 2: skew factor
const float ASPHALT_G2X2M1 = -5.7735026e-01; // -1 + 2 * G2
const float ASPHALT_INV41 = 2.4390243e-02;  // 1 / 41: 41 gradients on a line, folded onto a diamond
const float ASPHALT_TIS_A = 1.7928429e+00;  // taylorInvSqrt(r) = A - B r: 1/sqrt(r) around r = 0.7
const float ASPHALT_TIS_B = 8.537347e-01;
// GLM's n_ = 0.142857142857 rounded to float32 (just above 1/7)
const float ASPHALT_INV7 = 1.4285715e-01;

float asphalt_mod289(float x) { return x - floor(x * (1.0 / 289.0)) * 289.0; }
vec3 asphalt_mod289(vec3 x) { return x - floor(x * (1.0 / 289.0)) * 289.0; }
vec4 asphalt_mod289(vec4 x) { return x - floor(x * (1.0 / 289.0)) * 289.0; }
vec3 asphalt_permute(vec3 x) { return asphalt_mod289((x * 34.0 + 1.0) * x); }
vec4 asphalt_permute(vec4 x) { return asphalt_mod289((x * 34.0 + 1.0) * x); }

float asphalt_glm2(vec2 v) {  // in [-1, 1]
    float s = v.x * ASPHALT_F2 + v.y * ASPHALT_F2;
    vec2 i = floor(v + s);
    float t = i.x * ASPHALT_G2 + i.y * ASPHALT_G2;
    vec2 x0 = v - i + t;
    vec2 i1 = (x0.x > x0.y) ? vec2(1.0, 0.0) : vec2(0.0, 1.0);
    vec2 x1 = x0 + ASPHALT_G2 - i1;
    vec2 x2 = x0 + ASPHALT_G2X2M1;
    i = i - 289.0 * floor(i / 289.0);  // glm::mod(i, 289)
    vec3 p = asphalt_permute(asphalt_permute(i.y + vec3(0.0, i1.y, 1.0))
                             + i.x + vec3(0.0, i1.x, 1.0));
    vec3 m = max(0.5 - vec3(x0.x * x0.x + x0.y * x0.y, x1.x * x1.x + x1.y * x1.y,
                            x2.x * x2.x + x2.y * x2.y), 0.0);
    m = m * m;
    m = m * m;
    vec3 gx = 2.0 * fract(p * ASPHALT_INV41) - 1.0;
    vec3 h = abs(gx) - 0.5;
    vec3 a0 = gx - floor(gx + 0.5);
    m = m * (ASPHALT_TIS_A - ASPHALT_TIS_B * (a0 * a0 + h * h));
    vec3 g = vec3(a0.x * x0.x + h.x * x0.y, a0.y * x1.x + h.y * x1.y, a0.z * x2.x + h.z * x2.y);
    return 130.0 * (m.x * g.x + m.y * g.y + m.z * g.z);
}

// GLM 0.9.9 simplex(vec3) with kernel (radius2 - r^2)^4 and output scale: GLM is (0.6, 42, false);
// the "fixed" variant (webgl-noise 2020) is (0.5, 105, true), with a strict third comparison.
float asphalt_glm3(vec3 v, float radius2, float scale, bool strict_ties) {  // in [-1, 1]
    const float G3 = 1.0 / 6.0;
    const float F3 = 1.0 / 3.0;
    float s = v.x * F3 + v.y * F3 + v.z * F3;
    vec3 i = floor(v + s);
    float t = i.x * G3 + i.y * G3 + i.z * G3;
    vec3 x0 = v - i + t;
    vec3 g = step(x0.yzx, x0);  // 1 where x0 >= its cyclic successor
    if (strict_ties) g.z = (x0.z > x0.x) ? 1.0 : 0.0;
    vec3 l = 1.0 - g;
    vec3 i1 = min(g, l.zxy);
    vec3 i2 = max(g, l.zxy);
    vec3 x1 = x0 - i1 + G3;
    vec3 x2 = x0 - i2 + F3;
    vec3 x3 = x0 - 0.5;
    i = asphalt_mod289(i);
    vec4 p = asphalt_permute(asphalt_permute(asphalt_permute(
        i.z + vec4(0.0, i1.z, i2.z, 1.0)) + i.y + vec4(0.0, i1.y, i2.y, 1.0))
        + i.x + vec4(0.0, i1.x, i2.x, 1.0));
    float ns_z = ASPHALT_INV7;
    float ns_x = ns_z * 2.0;
    float ns_y = ns_z * 0.5 - 1.0;
    vec4 j = p - 49.0 * floor(p * ns_z * ns_z);  // mod(p, 7 * 7)
    vec4 x_ = floor(j * ns_z);
    vec4 y_ = floor(j - 7.0 * x_);  // mod(j, 7)
    vec4 gx = x_ * ns_x + ns_y;
    vec4 gy = y_ * ns_x + ns_y;
    vec4 gz = 1.0 - abs(gx) - abs(gy);
    vec4 sh = -step(gz, vec4(0.0));
    gx = gx + (floor(gx) * 2.0 + 1.0) * sh;
    gy = gy + (floor(gy) * 2.0 + 1.0) * sh;
    vec4 norm = ASPHALT_TIS_A - ASPHALT_TIS_B * (gx * gx + gy * gy + gz * gz);
    gx *= norm;
    gy *= norm;
    gz *= norm;
    vec4 m = max(radius2 - vec4(dot(x0, x0), dot(x1, x1), dot(x2, x2), dot(x3, x3)), 0.0);
    m = m * m;
    vec4 d = vec4(gx.x * x0.x + gy.x * x0.y + gz.x * x0.z, gx.y * x1.x + gy.y * x1.y + gz.y * x1.z,
                  gx.z * x2.x + gy.z * x2.y + gz.z * x2.z, gx.w * x3.x + gy.w * x3.y + gz.w * x3.z);
    m = m * m;
    return scale * (m.x * d.x + m.y * d.y + m.z * d.z + m.w * d.w);
}

// v mod period (period > 0), corrected into [0, period): lattice vertices must wrap exactly.
float asphalt_wrap(float v, float period) {
    float r = v - period * floor(v / period);
    if (r >= period) r -= period;
    if (r < 0.0) r += period;
    return r;
}

float asphalt_hash289(float i) { return i - 289.0 * floor(i / 289.0); }

// psrdnoise2 (alpha = 0): periodic simplex noise on an axis-aligned hexagonal lattice;
// f(x + px, y) = f(x, y + py) = f(x, y) (py even). In [-1, 1].
float asphalt_psrd2(vec2 x, vec2 period) {
    float u = x.x + x.y * 0.5;
    float i0u = floor(u);
    float i0v = floor(x.y);
    float o1u = (u - i0u >= x.y - i0v) ? 1.0 : 0.0;
    float o1v = 1.0 - o1u;
    vec2 v0 = vec2(i0u - i0v * 0.5, i0v);
    vec2 corner[3] = vec2[3](v0, vec2(v0.x + o1u - o1v * 0.5, v0.y + o1v),
                             vec2(v0.x + 0.5, v0.y + 1.0));
    float total = 0.0;
    for (int k = 0; k < 3; ++k) {
        vec2 v = corner[k];
        float xw = asphalt_wrap(v.x, period.x);
        float yw = asphalt_wrap(v.y, period.y);
        float iu = floor(xw + 0.5 * yw + 0.5);  // back to lattice space, rounding away wrap errors
        float iv = floor(yw + 0.5);
        float h = asphalt_hash289(iu);
        h = asphalt_hash289((h * 51.0 + 2.0) * h + iv);
        h = asphalt_hash289((h * 34.0 + 10.0) * h);
        float psi = h * 0.07482;
        vec2 d = x - v;
        float w = max(0.8 - (d.x * d.x + d.y * d.y), 0.0);
        float w2 = w * w;
        total += (w2 * w2) * (cos(psi) * d.x + sin(psi) * d.y);
    }
    return 10.9 * total;
}

float asphalt_psrd_permute(float i) {
    float im = asphalt_hash289(i);
    return asphalt_hash289((im * 34.0 + 10.0) * im);
}

// psrdnoise3 (alpha = 0) on the body-centred cubic lattice, periodic in x and y (not z).
// Scale 37.8 = 39.5 / 1.045 keeps it inside [-1, 1].
float asphalt_psrd3(vec3 x, vec2 period) {
    vec3 uvw = vec3(x.y + x.z, x.x + x.z, x.x + x.y);
    vec3 i0 = floor(uvw);
    vec3 f0 = uvw - i0;
    vec3 g_ = vec3(f0.y >= f0.x ? 1.0 : 0.0, f0.z >= f0.y ? 1.0 : 0.0, f0.z >= f0.x ? 1.0 : 0.0);
    vec3 l_ = 1.0 - g_;
    vec3 g = vec3(l_.z, g_.x, g_.y);
    vec3 l = vec3(l_.x, l_.y, g_.z);
    vec3 o1 = min(g, l);
    vec3 o2 = max(g, l);
    vec3 lattice[4] = vec3[4](i0, i0 + o1, i0 + o2, i0 + 1.0);
    float total = 0.0;
    for (int k = 0; k < 4; ++k) {
        vec3 i = lattice[k];
        vec3 v = vec3(0.5 * (-i.x + i.y + i.z), 0.5 * (i.x - i.y + i.z), 0.5 * (i.x + i.y - i.z));
        vec3 d = x - v;
        vec3 vw = vec3(asphalt_wrap(v.x, period.x), asphalt_wrap(v.y, period.y), v.z);
        vec3 iw = vec3(floor(vw.y + vw.z + 0.5), floor(vw.x + vw.z + 0.5),
                       floor(vw.x + vw.y + 0.5));
        float h = asphalt_psrd_permute(
            asphalt_psrd_permute(asphalt_psrd_permute(iw.z) + iw.y) + iw.x);
        float theta = h * 3.883222077;
        float sz = h * -0.006920415 + 0.996539792;
        float szp = sqrt(1.0 - sz * sz);
        vec3 gr = vec3(cos(theta) * szp, sin(theta) * szp, sz);
        float w = max(0.5 - (d.x * d.x + d.y * d.y + d.z * d.z), 0.0);
        total += (w * w * w) * (gr.x * d.x + gr.y * d.y + gr.z * d.z);
    }
    return 37.8 * total;
}
"""


def _period_vec2(period: tuple[int, int]) -> str:
    return f"vec2({glsl_float(period[0])}, {glsl_float(period[1])})"


def _simplex2_glsl(xy: str, octave, period: tuple[int, int], variant: str) -> str:
    return f"asphalt_psrd2({xy}, {_period_vec2(period)})" if period[0] else f"asphalt_glm2({xy})"


def _simplex3_glsl(xy: str, octave, period: tuple[int, int], variant: str) -> str:
    zs = glsl_float(octave.z)
    if period[0]:
        return f"asphalt_psrd3(vec3({xy}, {zs}), {_period_vec2(period)})"
    if variant == "glm":
        return f"asphalt_glm3(vec3({xy}, {zs}), 0.6, 42.0, false)"
    return f"asphalt_glm3(vec3({xy}, {zs}), 0.5, 105.0, true)"


def _ridged_glsl(xy: str, octave, period: tuple[int, int], variant: str) -> str:
    return f"asphalt_ridged({_simplex2_glsl(xy, octave, period, variant)}, {glsl_float(octave.sharpness)})"


def _billow_glsl(xy: str, octave, period: tuple[int, int], variant: str) -> str:
    return f"asphalt_billow({_simplex2_glsl(xy, octave, period, variant)})"


def _cracks_glsl(xy: str, octave, period: tuple[int, int], variant: str) -> str:
    w = f"asphalt_worley2({xy}, {glsl_float(octave.jitter)}, {_period_vec2(period)})"
    return f"asphalt_cracks({w}, {glsl_float(octave.width)})"


def _spots_glsl(xy: str, octave, period: tuple[int, int], variant: str) -> str:
    w = f"asphalt_worley2({xy}, {glsl_float(octave.jitter)}, {_period_vec2(period)})"
    return f"asphalt_spots({w}, {glsl_float(octave.width)})"


def _patches_glsl(xy: str, octave, period: tuple[int, int], variant: str) -> str:
    return f"asphalt_patches({_simplex2_glsl(xy, octave, period, variant)}, {glsl_float(octave.width)})"


def _plates_glsl(xy: str, octave, period: tuple[int, int], variant: str) -> str:
    return f"asphalt_worley2({xy}, {glsl_float(octave.jitter)}, {_period_vec2(period)}).z"


_CRACKS_GLSL = """\
#ifndef ASPHALT_CRACKS
#define ASPHALT_CRACKS
// crack lines: -(1 - smoothstep(0, width, F2 - F1)), w = (f1, f2, cell) from asphalt_worley2
float asphalt_cracks(vec3 w, float width) {
    float u = clamp((w.y - w.x) / width, 0.0, 1.0);
    return u * u * (3.0 - 2.0 * u) - 1.0;
}
#endif
"""

_SPOTS_GLSL = """\
#ifndef ASPHALT_SPOTS
#define ASPHALT_SPOTS
// spots: 1 - smoothstep(0, width, F1), w = (f1, f2, cell) from asphalt_worley2
float asphalt_spots(vec3 w, float width) {
    float u = clamp(w.x / width, 0.0, 1.0);
    return 1.0 - u * u * (3.0 - 2.0 * u);
}
#endif
"""

_PATCHES_GLSL = """\
#ifndef ASPHALT_PATCHES
#define ASPHALT_PATCHES
// patches: smoothstep(-width, width, n) of a 2D simplex value n, as bases._patches_kernel
float asphalt_patches(float n, float width) {
    float u = clamp((n + width) / (2.0 * width), 0.0, 1.0);
    return u * u * (3.0 - 2.0 * u);
}
#endif
"""

_WARP_GLSL = f"""\
#ifndef ASPHALT_WARP
#define ASPHALT_WARP
// domain warp: p + amount * (n(p + sx), n(p + sy)) with the octave's own 2D simplex lattice
vec2 asphalt_warp(vec2 p, float amount, vec2 period) {{
    vec2 sx = vec2({glsl_float(_WARP_SHIFT_X[0])}, {glsl_float(_WARP_SHIFT_X[1])});
    vec2 sy = vec2({glsl_float(_WARP_SHIFT_Y[0])}, {glsl_float(_WARP_SHIFT_Y[1])});
    if (period.x > 0.0) return p + amount * vec2(asphalt_psrd2(p + sx, period), asphalt_psrd2(p + sy, period));
    return p + amount * vec2(asphalt_glm2(p + sx), asphalt_glm2(p + sy));
}}
#endif
"""

_CELLULAR = cellular_glsl.glsl_snippets()

#: Every octave kind, by its config name.
BASES: dict[str, NoiseBasis] = {
    "2d": NoiseBasis("2d", 2, _simplex2_kernel, True, _SIMPLEX_GLSL, _simplex2_glsl),
    "3d": NoiseBasis("3d", 3, _simplex3_kernel, False, _SIMPLEX_GLSL, _simplex3_glsl),
    "ridged": NoiseBasis("ridged", 2, _ridged_kernel, True, _CELLULAR["ridged"], _ridged_glsl, shaped=True),
    "billow": NoiseBasis("billow", 2, _billow_kernel, True, _CELLULAR["billow"], _billow_glsl),
    "cracks": NoiseBasis(
        "cracks", 2, _cracks_kernel, False, _CELLULAR["worley2"] + _CRACKS_GLSL, _cracks_glsl, shaped=True
    ),
    "plates": NoiseBasis("plates", 2, _plates_kernel, False, _CELLULAR["worley2"], _plates_glsl, shaped=True),
    "spots": NoiseBasis(
        "spots", 2, _spots_kernel, False, _CELLULAR["worley2"] + _SPOTS_GLSL, _spots_glsl, shaped=True
    ),
    "patches": NoiseBasis("patches", 2, _patches_kernel, True, _PATCHES_GLSL, _patches_glsl, shaped=True),
}


def basis(kind: str) -> NoiseBasis:
    """The registry entry of ``kind``; ValueError naming the known kinds otherwise."""
    try:
        return BASES[kind]
    except KeyError:
        raise ValueError(f"unknown octave kind {kind!r}; known: {sorted(BASES)}") from None


def glsl_sources(octaves) -> str:
    """The GLSL functions the octaves' calls need, each shared source once (the simplex source first:
    the warp uses it)."""
    parts = [_SIMPLEX_GLSL]
    for o in octaves:
        parts.append(basis(o.kind).glsl_source)
    if any(o.warp for o in octaves):
        parts.append(_WARP_GLSL)
    text = "\n".join(dict.fromkeys(parts))
    return text
