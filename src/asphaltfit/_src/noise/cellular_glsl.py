"""GLSL ports of ``cellular.py``: exact cellular noise (softness 0), ``ridged`` and ``billow``.

``glsl_snippets()`` returns GLSL 3.30 source strings keyed by basis name, each defining::

    "worley2": vec3  asphalt_worley2(vec2 p, float jitter, vec2 period);  // (f1, f2, cell)
    "worley3": vec3  asphalt_worley3(vec3 p, float jitter, vec3 period);  // (f1, f2, cell)
    "ridged":  float asphalt_ridged(float n, float sharpness);
    "billow":  float asphalt_billow(float n);

``p`` is in lattice units (as the JAX functions' coordinates); a period component of 0.0 leaves that
axis unwrapped. Shared helpers sit behind include guards (``#ifndef ASPHALT_CELLULAR_HASH``), so
snippets can be concatenated in any combination, and after ``glsl.py``'s noise source: every name
carries the ``asphalt_cellular_`` / ``asphalt_`` prefix and none clashes with ``glsl.py``'s.

The hash is the same float32 integer arithmetic as ``cellular.py`` (exact, so bit-identical); the
distances follow the same operation order, and differ from JAX only where the GPU compiler contracts
a multiply-add into an FMA (a few float32 ulps). The window order and the strict ``<`` of the
running minimum are the same, so ties resolve to the same cell.
"""

from __future__ import annotations

import numpy as np

from asphaltfit._src.noise.cellular import ABS_EPS, ABS_EPS2, INV144, INV289

__all__ = ["glsl_snippets"]


def _lit(v: float) -> str:
    """A GLSL float literal that parses to exactly float32(v)."""
    return np.format_float_scientific(np.float32(v), unique=True)


_HASH = f"""\
#ifndef ASPHALT_CELLULAR_HASH
#define ASPHALT_CELLULAR_HASH
// ---- cellular hash: port of asphaltfit/_src/noise/cellular.py (exact float32 integer arithmetic) ----
const float ASPHALT_CELLULAR_INV289 = {_lit(INV289)};  // 1 / 289: the hash ring Z/289
const float ASPHALT_CELLULAR_INV144 = {_lit(INV144)};  // 1 / 144: cell value h / 144 - 1 in [-1, 1]

// h mod 289 for integer h < 2^24, exact (the reciprocal can land one multiple off)
float asphalt_cellular_mod289(float h) {{
    float r = h - floor(h * ASPHALT_CELLULAR_INV289) * 289.0;
    if (r >= 289.0) r -= 289.0;
    if (r < 0.0) r += 289.0;
    return r;
}}

// permutation polynomial P(h) = ((34 h + 1) h) mod 289
float asphalt_cellular_permute(float h) {{ return asphalt_cellular_mod289((h * 34.0 + 1.0) * h); }}

// integer cell index -> [0, 288]: mod period (0 = no wrap), mod 289, clamped (only acts past 2^24)
float asphalt_cellular_index(float c, float period) {{
    if (period > 0.0) {{
        c = c - floor(c / period) * period;
        if (c >= period) c -= period;
        if (c < 0.0) c += period;
    }}
    return clamp(asphalt_cellular_mod289(c), 0.0, 288.0);
}}
#endif
"""

_WORLEY2 = """\
#ifndef ASPHALT_WORLEY2
#define ASPHALT_WORLEY2
// Cellular noise, exact (softness 0): one feature point per cell at c + 0.5 + jitter * o(c),
// 3x3 window. Returns (f1, f2, cell value of the nearest point's cell in [-1, 1]).
vec3 asphalt_worley2(vec2 p, float jitter, vec2 period) {
    vec2 b = floor(p);
    vec2 f = p - b;
    float m1 = 1e30;  // squared distances; every window point is nearer than this
    float m2 = 1e30;
    float cell = 0.0;
    for (int j = -1; j <= 1; ++j) {
        for (int i = -1; i <= 1; ++i) {
            vec2 o = vec2(float(i), float(j));
            float cx = asphalt_cellular_index(b.x + o.x, period.x);
            float cy = asphalt_cellular_index(b.y + o.y, period.y);
            float h = asphalt_cellular_permute(cx);
            h = asphalt_cellular_permute(h + cy);
            h = asphalt_cellular_permute(h + cx);
            float hx = h;
            h = asphalt_cellular_permute(h + cy);
            float hy = h;
            h = asphalt_cellular_permute(h + cx);
            float v = h * ASPHALT_CELLULAR_INV144 - 1.0;
            float dx = ((o.x + 0.5) + jitter * (hx * ASPHALT_CELLULAR_INV289 - 0.5)) - f.x;
            float dy = ((o.y + 0.5) + jitter * (hy * ASPHALT_CELLULAR_INV289 - 0.5)) - f.y;
            float d2 = dx * dx + dy * dy;
            if (d2 < m1) {
                m2 = m1;
                m1 = d2;
                cell = v;
            } else {
                m2 = min(m2, d2);
            }
        }
    }
    return vec3(sqrt(m1), sqrt(m2), cell);
}
#endif
"""

_WORLEY3 = """\
#ifndef ASPHALT_WORLEY3
#define ASPHALT_WORLEY3
// Cellular noise in 3D, exact (softness 0), 3x3x3 window. Returns (f1, f2, cell value).
vec3 asphalt_worley3(vec3 p, float jitter, vec3 period) {
    vec3 b = floor(p);
    vec3 f = p - b;
    float m1 = 1e30;  // squared distances; every window point is nearer than this
    float m2 = 1e30;
    float cell = 0.0;
    for (int k = -1; k <= 1; ++k) {
        for (int j = -1; j <= 1; ++j) {
            for (int i = -1; i <= 1; ++i) {
                vec3 o = vec3(float(i), float(j), float(k));
                float cx = asphalt_cellular_index(b.x + o.x, period.x);
                float cy = asphalt_cellular_index(b.y + o.y, period.y);
                float cz = asphalt_cellular_index(b.z + o.z, period.z);
                float h = asphalt_cellular_permute(cx);
                h = asphalt_cellular_permute(h + cy);
                h = asphalt_cellular_permute(h + cz);
                h = asphalt_cellular_permute(h + cx);
                float hx = h;
                h = asphalt_cellular_permute(h + cy);
                float hy = h;
                h = asphalt_cellular_permute(h + cz);
                float hz = h;
                h = asphalt_cellular_permute(h + cx);
                float v = h * ASPHALT_CELLULAR_INV144 - 1.0;
                float dx = ((o.x + 0.5) + jitter * (hx * ASPHALT_CELLULAR_INV289 - 0.5)) - f.x;
                float dy = ((o.y + 0.5) + jitter * (hy * ASPHALT_CELLULAR_INV289 - 0.5)) - f.y;
                float dz = ((o.z + 0.5) + jitter * (hz * ASPHALT_CELLULAR_INV289 - 0.5)) - f.z;
                float d2 = dx * dx + dy * dy + dz * dz;
                if (d2 < m1) {
                    m2 = m1;
                    m1 = d2;
                    cell = v;
                } else {
                    m2 = min(m2, d2);
                }
            }
        }
    }
    return vec3(sqrt(m1), sqrt(m2), cell);
}
#endif
"""

_SMOOTH_ABS = f"""\
#ifndef ASPHALT_SMOOTH_ABS
#define ASPHALT_SMOOTH_ABS
// smooth |n|: sqrt(n^2 + e^2) - e, e = 1e-3 (0 at 0 with gradient 0, within e of |n|)
float asphalt_smooth_abs(float n) {{ return sqrt(n * n + {_lit(ABS_EPS2)}) - {_lit(ABS_EPS)}; }}
#endif
"""

_BILLOW = """\
#ifndef ASPHALT_BILLOW
#define ASPHALT_BILLOW
float asphalt_billow(float n) { return asphalt_smooth_abs(n); }  // in [0, 0.9990005] on [-1, 1]
#endif
"""

_RIDGED = """\
#ifndef ASPHALT_RIDGED
#define ASPHALT_RIDGED
// max(1 - |n|_e, 0)^sharpness: 1 on the zero set of n
float asphalt_ridged(float n, float sharpness) {
    float base = 1.0 - asphalt_smooth_abs(n);
    return base > 0.0 ? pow(base, sharpness) : 0.0;
}
#endif
"""


def glsl_snippets() -> dict[str, str]:
    """GLSL 3.30 sources keyed by basis name (``"worley2"``, ``"worley3"``, ``"ridged"``, ``"billow"``).

    Each is self-contained (its helpers included behind include guards) and may be concatenated with
    the others and with ``glsl.py``'s noise source. ``asphalt_worley2/3`` are the exact functions
    (``softness=0``); pass ``vec2(0.0)`` / ``vec3(0.0)`` as the period for non-periodic noise.
    """
    return {
        "worley2": _HASH + _WORLEY2,
        "worley3": _HASH + _WORLEY3,
        "ridged": _SMOOTH_ABS + _RIDGED,
        "billow": _SMOOTH_ABS + _BILLOW,
    }
