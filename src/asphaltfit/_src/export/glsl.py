"""GLSL ports: the tuned height and normal functions of a config, and the road scene's fragment
shader.

``glsl_source(cfg)`` generates GLSL (3.30 core or later, 4.x, no extensions) defining::

    float asphalt_height(vec2 uv);   // the config's [0, 1] height (toned), uv in texture units
    vec3  asphalt_normal(vec2 uv);   // its tangent-space unit normal (OpenGL: +x = +u, +y = toward
    v = 0)
    vec3  asphalt_albedo(float h);   // photo materials only: the albedo ramp, linear RGB base colour

with every coefficient baked in as a constant: per octave its kind, frequency (lattice cells per
texel at the export size), amplitude, z slice and offset; the min/max normalization constants of a
measured pass (the raw octave sum's extremes over the texel grid at ``cfg.size``, or at the export
size when written by ``export_textures``); the tone curve; the normal map's depth and stencil. The
noise functions are line-by-line ports of ``noise/simplex.py``: GLM 0.9.9's ``simplex(vec2)`` /
``simplex(vec3)`` (kernel 0.6 / scale 42, or the ``"fixed"`` 0.5 / 105 variant), and the periodic
psrdnoise-style 2D/3D noise, so a periodic config tiles in the shader exactly as its exported
textures do.

Texture coordinates: ``uv`` = (u, v) with texel ``(row r, column c)`` of the exported images
covering ``u in [c, c + 1) / N`` and ``v in [r, r + 1) / N`` (row 0 = top of the PNG = v = 0, which
is where OpenGL puts the first row of uploaded data). At texel centres ``uv = (c + 0.5, r + 0.5) /
N`` the function returns the exported float height (before 8/16-bit quantization) up to float32
rounding. Between texel centres it is the continuous noise (not a bilinear interpolation of texels);
outside [0, 1) it continues the noise, which for periodic octaves is the tiled texture.

``road_shader_source(scene, texture_size)`` is the fragment shader of ``scene.render``'s pinhole
camera and Blinn-Phong shading (``shading.py``), sampling a normal-map texture with the scene's
wrapping bilinear filter; mipmapping is not reproduced. The tests render both in Mesa's software
OpenGL and compare.
"""

from __future__ import annotations

import math

import numpy as np

from asphaltfit._src.config.document import Config
from asphaltfit._src.core.safe_text import comment_text
from asphaltfit._src.noise.registry import basis, glsl_float, glsl_sources
from asphaltfit._src.texture.normals import RING8, SEPARABLE_KERNELS, Stencil
from asphaltfit._src.texture.photo import is_photo_material
from asphaltfit._src.texture.pipeline import raw_height_tiled, texture_params, texture_spec
from asphaltfit._src.texture.shading import view_matrix
from asphaltfit._src.texture.tone import tangents as tone_tangents

__all__ = ["glsl_source", "road_shader_source"]

_CONVENTION_NOTE = {
    "opengl": "OpenGL (+y green, toward v = 0)",
    "directx": "DirectX (-y green: y points toward v = 1)",
}


def _octave_call(
    o, k: int, size: int, base_size: int, variant: str, period: tuple[int, int], stretch: tuple[float, float]
) -> tuple[str, str]:
    """(constant declarations, expression) of octave ``k``'s unit noise at lattice point ``p``."""
    freq = np.float32(np.float32(o.frequency) * np.float32(base_size / size))
    fx, fy = (np.float32(freq / np.float32(s)) for s in stretch)  # height.py's float32 division
    ox, oy = np.float32(o.offset[0]), np.float32(o.offset[1])
    if period[0]:
        px, py = np.float32(period[0]), np.float32(period[1])
        ox = np.float32(ox - px * np.floor(ox / px))
        oy = np.float32(oy - py * np.floor(oy / py))
    stretched = "" if tuple(stretch) == (1.0, 1.0) else f", stretch ({stretch[0]:g}, {stretch[1]:g})"
    decl = (
        f"// octave {k}: {o.frequency:.9g} cells/pixel at {base_size} px{stretched}, per texel here\n"
        f"const vec2 ASPHALT_FREQ{k} = vec2({glsl_float(fx)}, {glsl_float(fy)});\n"
        f"const vec2 ASPHALT_OFFSET{k} = vec2({glsl_float(ox)}, {glsl_float(oy)});\n"
    )
    xy = f"(px * ASPHALT_FREQ{k} + ASPHALT_OFFSET{k})"
    if o.warp:
        xy = f"asphalt_warp({xy}, {glsl_float(o.warp)}, vec2({glsl_float(period[0])}, {glsl_float(period[1])}))"
    expr = basis(o.kind).glsl_call(xy, o, period, variant)
    return decl, expr


def _period_text(period: tuple[int, int]) -> str:
    cells = f"{period[0]}" if period[0] == period[1] else f"{period[0]} x {period[1]}"
    return f"periodic ({cells} cells)"


def _normal_source(cfg: Config, size: int) -> str:
    depth = glsl_float(cfg.depth)
    head = (
        f"// Tangent-space normal ({cfg.stencil} stencil, depth {cfg.depth:g} texel spacings per\n"
        "// unit height) from heights at neighbouring texels: x = +u, y = toward v = 0 (texture\n"
        "// row 0), z = out (OpenGL). Neighbours are exact integer steps in texel coordinates.\n"
        "vec3 asphalt_normal(vec2 uv) {\n"
        + ("    uv = fract(uv);\n" if all(cfg.spec.periodic) else "")
        + "    vec2 p = uv * ASPHALT_SIZE - 0.5;\n"
        f"    const float DEPTH = {depth};\n"
    )
    # tangent (x, y) offset (dx, dy) is texel (row - dy, column + dx): p + (dx, -dy)
    if cfg.stencil == Stencil.TRIANGLES8.value:
        lines = ["    float h0 = asphalt_height_texel(p);", "    vec3 e[8];"]
        for i, (dx, dy) in enumerate(RING8):
            lines.append(
                f"    e[{i}] = vec3({dx:.1f}, {dy:.1f},"
                f" DEPTH * (asphalt_height_texel(p + vec2({dx:.1f}, {-dy:.1f})) - h0));"
            )
        lines += [
            "    vec3 n = vec3(0.0);",
            "    // the sum of the 8 triangles' unit face normals",
            "    for (int i = 0; i < 8; ++i) n += normalize(cross(e[i], e[(i + 1) % 8]));",
            "    return normalize(n);",
            "}",
        ]
        return head + "\n".join(lines) + "\n"
    deriv, smooth = SEPARABLE_KERNELS[Stencil(cfg.stencil)]
    radius = len(deriv) // 2
    offsets = range(-radius, radius + 1)
    scale = sum(k * d for k, d in zip(offsets, deriv, strict=True)) * sum(smooth)
    lines = ["    float gx = 0.0, gy = 0.0, h;"]
    for a, wa_d, wa_s in zip(offsets, deriv, smooth, strict=True):
        for b, wb_d, wb_s in zip(offsets, deriv, smooth, strict=True):
            wx, wy = (
                wa_d * wb_s,
                wa_s * wb_d,
            )  # d/dx: derivative along x, smoothing along y; d/dy: the reverse
            if wx == 0 and wy == 0:
                continue
            lines.append(f"    h = asphalt_height_texel(p + vec2({a:.1f}, {-b:.1f}));")
            if wx:
                lines.append(f"    gx += {wx:.1f} * h;")
            if wy:
                lines.append(f"    gy += {wy:.1f} * h;")
    lines += [
        f"    gx /= {scale:.1f};",
        f"    gy /= {scale:.1f};",
        "    return normalize(vec3(-DEPTH * gx, -DEPTH * gy, 1.0));",
        "}",
    ]
    return head + "\n".join(lines) + "\n"


def glsl_source(
    cfg: Config,
    *,
    size: int | None = None,
    raw_range: tuple[float, float] | None = None,
    normal_convention: str = "opengl",
) -> str:
    """GLSL source of ``asphalt_height(vec2 uv)`` and ``asphalt_normal(vec2 uv)`` for a config.

    Args:
      cfg: the (fitted) config.
      size: the texel grid the function is aligned to (pixels per texture side; ``cfg.size`` when
        ``None``): at ``uv = (c + 0.5, r + 0.5) / size`` it returns texel ``(r, c)`` of an export at
        that size.
      raw_range: ``(min, max)`` of the raw octave sum used to normalize; when ``None`` it is
      measured
        over the texel grid at ``cfg.size`` (tiled, ``texture.raw_height_tiled``).
      normal_convention: ``"opengl"`` (``asphalt_normal`` returns +y toward v = 0, green up) or
        ``"directx"`` (y flipped, as a DirectX normal map stores it); the header says which.

    Returns:
      GLSL 3.30+ source (no ``#version`` line: paste or include it), starting with a comment block
      on how to use it.

    Example:
      >>> src = glsl_source(load_config("out/fit/fitted.toml"))
      >>> Path("asphalt.glsl").write_text(src)
    """
    size = int(cfg.size if size is None else size)
    if size < 1:
        raise ValueError(f"glsl_source: size must be positive, got {size}")
    if normal_convention not in ("opengl", "directx"):
        raise ValueError(f"glsl_source: normal_convention must be 'opengl' or 'directx', got {normal_convention!r}")
    if raw_range is None:
        raw = raw_height_tiled(texture_spec(cfg), texture_params(cfg), cfg.size)
        raw_range = (float(raw.min()), float(raw.max()))
        measured = f"measured over the {cfg.size} x {cfg.size} texel grid of texture.size"
    else:
        measured = f"measured over the {size} x {size} texel grid of the export"
    lo, hi = (float(v) for v in raw_range)
    spec = cfg.spec
    periodic = all(spec.periodic)
    name = cfg.name
    octave_lines, decls, terms = [], [], []
    for k, (o, period) in enumerate(zip(cfg.octaves, spec.periods, strict=True)):
        decl, expr = _octave_call(o, k, size, spec.base_size, spec.variant, period, spec.stretch(k))
        decls.append(decl)
        term = f"{glsl_float(o.amplitude)} * {expr}"
        terms.append(f"    raw += {term};" if o.blend == "add" else f"    raw = {o.blend}(raw, {term});")
        octave_lines.append(
            f"//   {k}: {o.kind} "
            f"{_period_text(period) if period[0] else 'GLM ' + spec.variant:<20s}"
            f" frequency {o.frequency:.6g}, amplitude {o.amplitude:.6g}"
            + (f", z {o.z:.6g}" if o.kind == "3d" else "")
            + (f", blend {o.blend}" if o.blend != "add" else "")
        )
    s = spec.supersample
    if s == 1:
        sum_code = "    vec2 px = p;\n    float raw = 0.0;\n" + "\n".join(terms)
    else:  # box average of s x s samples per texel, as height.py's supersampling
        sub_list = ", ".join(glsl_float((i + 0.5) / s - 0.5) for i in range(s))
        sum_code = (
            f"    const float SUB[{s}] = float[{s}]({sub_list});\n"
            "    float raw = 0.0;\n"
            f"    for (int a = 0; a < {s}; ++a) for (int b = 0; b < {s}; ++b) {{\n"
            "        vec2 px = p + vec2(SUB[b], SUB[a]);\n"
            "        float r = 0.0;\n"
            + "\n".join("    " + t.replace("raw +=", "r +=") for t in terms)
            + f"\n        raw += r * {glsl_float(1.0 / (s * s))};\n    }}"
        )
    tone = ""
    tone_call = "h"
    if cfg.tone:
        kn = len(cfg.tone)
        knots = ", ".join(glsl_float(c) for c in cfg.tone)
        slopes = ", ".join(glsl_float(m / (kn - 1)) for m in tone_tangents(np.asarray(cfg.tone, np.float64)))
        tone = (
            f"// Tone curve: {kn} knots at evenly spaced inputs, joined by a monotone cubic Hermite spline\n"
            "// (Fritsch-Carlson; the tangents per knot spacing are precomputed).\n"
            f"const float ASPHALT_TONE[{kn}] = float[{kn}]({knots});\n"
            f"const float ASPHALT_TONE_SLOPE[{kn}] = float[{kn}]({slopes});\n"
            "float asphalt_tone(float h) {\n"
            f"    float x = clamp(h, 0.0, 1.0) * {glsl_float(kn - 1)};\n"
            f"    int i = clamp(int(floor(x)), 0, {kn - 2});\n"
            "    float t = x - float(i);\n"
            "    float t2 = t * t;\n"
            "    float t3 = t2 * t;\n"
            "    return (2.0 * t3 - 3.0 * t2 + 1.0) * ASPHALT_TONE[i] + (t3 - 2.0 * t2 + t) * ASPHALT_TONE_SLOPE[i]\n"
            "        + (-2.0 * t3 + 3.0 * t2) * ASPHALT_TONE[i + 1] + (t3 - t2) * ASPHALT_TONE_SLOPE[i + 1];\n"
            "}\n\n"
        )
        tone_call = "asphalt_tone(h)"
    wrap_uv = (
        "    uv = fract(uv);  // all octaves periodic: keeps float32 lattice coordinates small\n" if periodic else ""
    )
    title = f' "{comment_text(name, ascii_only=True)}"' if name else ""
    tiles = (
        "Every octave is periodic: the texture tiles seamlessly for any uv."
        if periodic
        else "Not every octave is periodic: the texture has a seam at integer uv, and\n"
        "// non-periodic lattice coordinates lose float32 precision for |uv| in the hundreds."
    )
    samples = f" x {s * s} samples" if s > 1 else ""
    calls = "9" if cfg.stencil == "triangles8" else "up to 25"
    tone_note = f" ({len(cfg.tone)} knots)" if cfg.tone else ": none"
    header = "\n".join(
        [
            f"// asphaltfit procedural asphalt{title}: made by asphaltfit.glsl_source from",
            f"// {comment_text(str(cfg.path), ascii_only=True)}",
            "//",
            "// Use: paste (or #include) this after your #version line (GLSL 3.30 core",
            "// or later, 4.x works too) and call",
            "//   float h = asphalt_height(uv);  // [0, 1] height, brighter = higher",
            "//   vec3  n = asphalt_normal(uv);  // unit tangent-space normal, " + _CONVENTION_NOTE[normal_convention],
            f"// uv is in texture units, one tile per unit: (u, v) = (column, row) / {size},",
            "// v = 0 at the top row of the exported PNGs (= the first row uploaded to OpenGL).",
            "// For the original's road, uv = world.xz * repeat (global UVs), and the normal",
            "// goes to world space with T = +x, B = -z, N = +y:",
            "//   vec3 n_world = vec3(n.x, n.z, -n.y);  // n.x T + n.y B + n.z N"
            + ("  (OpenGL n; DirectX: n.y = -n.y first)" if normal_convention == "directx" else ""),
            f"// At texel centres uv = (c + 0.5, r + 0.5) / {size} the height equals the exported",
            f"// height at {size} x {size} pixels (before 8/16-bit storage) to float32 rounding;",
            "// between them it is the continuous noise, not an interpolation of texels.",
            f"// {tiles}",
            f"// asphalt_height evaluates {len(cfg.octaves)} noise octave(s){samples};",
            f"// asphalt_normal evaluates asphalt_height {calls} times. For speed, bake them into",
            "// textures (asphaltfit export) and sample those instead.",
            "//",
            "// Octaves (noise in [-1, 1], weighted by these amplitudes and summed, or max/min-blended where marked):",
            *octave_lines,
            f"// Normalization: h = (raw - {lo:.9g}) / ({hi:.9g} - {lo:.9g}),",
            f"// the raw sum's min and max {measured}; then the tone curve{tone_note}.",
            "",
            "",
        ]
    )
    consts = (
        f"const float ASPHALT_SIZE = {glsl_float(size)};  // texels per texture side\n"
        f"const float ASPHALT_RAW_MIN = {glsl_float(lo)};\n"
        f"const float ASPHALT_RAW_MAX = {glsl_float(hi)};\n" + "".join(decls)
    )
    height_fn = (
        "// The config's height: octave sum at texel coordinates (texel centres at integers),\n"
        "// min/max normalized, toned.\n"
        "// p: texel coordinates, texel (r, c) centre at (c, r)\n"
        "float asphalt_height_texel(vec2 p) {\n"
        + sum_code
        + "\n    float h = (raw - ASPHALT_RAW_MIN) / (ASPHALT_RAW_MAX - ASPHALT_RAW_MIN);\n"
        + f"    return {tone_call};\n}}\n\n"
        "float asphalt_height(vec2 uv) {\n"
        + wrap_uv
        + "    return asphalt_height_texel(uv * ASPHALT_SIZE - 0.5);\n}\n\n"
    )
    normal_fn = _normal_source(cfg, size)
    if normal_convention == "directx":
        normal_fn = normal_fn.replace("vec3 asphalt_normal(vec2 uv) {", "vec3 asphalt_normal_opengl(vec2 uv) {", 1) + (
            "\n// DirectX convention (-Y green): the OpenGL normal with y flipped, as a DirectX normal map stores it.\n"
            "vec3 asphalt_normal(vec2 uv) {\n"
            "    vec3 n = asphalt_normal_opengl(uv);\n"
            "    return vec3(n.x, -n.y, n.z);\n"
            "}\n"
        )
    albedo_fn = _albedo_source(cfg) if is_photo_material(cfg) else ""
    return header + glsl_sources(cfg.octaves) + "\n" + consts + "\n" + tone + height_fn + normal_fn + albedo_fn


def _albedo_source(cfg: Config) -> str:
    """``asphalt_albedo(h)``: the ``[photo]`` albedo ramp, each channel's monotone cubic (``tone.py``)."""
    ramp = np.asarray(cfg.photo.ramp, np.float64).reshape(-1, 3)
    kn = ramp.shape[0]
    slopes = np.stack([tone_tangents(ramp[:, c]) / (kn - 1) for c in range(3)], axis=1)

    def vecs(rows):
        return ", ".join("vec3(" + ", ".join(glsl_float(v) for v in row) + ")" for row in rows)

    return (
        f"\n// Albedo ramp: {kn} linear RGB knots at evenly spaced heights, each channel a monotone cubic\n"
        "// (as the tone curve). Base colour for height h in [0, 1]:\n"
        "//   vec3 albedo = asphalt_albedo(asphalt_height(uv));\n"
        "// sRGB-encode it only when writing to an sRGB target (albedo.png stores it encoded).\n"
        f"const vec3 ASPHALT_ALBEDO[{kn}] = vec3[{kn}]({vecs(ramp)});\n"
        f"const vec3 ASPHALT_ALBEDO_SLOPE[{kn}] = vec3[{kn}]({vecs(slopes)});\n"
        "vec3 asphalt_albedo(float h) {\n"
        f"    float x = clamp(h, 0.0, 1.0) * {glsl_float(kn - 1)};\n"
        f"    int i = clamp(int(floor(x)), 0, {kn - 2});\n"
        "    float t = x - float(i);\n"
        "    float t2 = t * t;\n"
        "    float t3 = t2 * t;\n"
        "    return (2.0 * t3 - 3.0 * t2 + 1.0) * ASPHALT_ALBEDO[i] + (t3 - 2.0 * t2 + t) * ASPHALT_ALBEDO_SLOPE[i]\n"
        "        + (-2.0 * t3 + 3.0 * t2) * ASPHALT_ALBEDO[i + 1] + (t3 - t2) * ASPHALT_ALBEDO_SLOPE[i + 1];\n"
        "}\n"
    )


def _scene_vec(v) -> str:
    return "vec3(" + ", ".join(glsl_float(x) for x in np.asarray(v, np.float64).reshape(3)) + ")"


def road_shader_source(scene, texture_size: int) -> str:
    """A GLSL 3.30 fragment shader rendering ``scene`` (pinhole camera) like ``scene.render``,
    mipmaps aside.

    Uniform ``sampler2D normal_map`` holds the RGB8 normal map (row 0 of the PNG uploaded first,
    OpenGL convention); the shader decodes and renormalizes each of the four nearest texels, filters
    them bilinearly with wrap-around (as ``scene._bilinear``), renormalizes, and shades with
    Blinn-Phong. The output ``frag`` is linear RGB (not clipped) for a ``scene.width x
    scene.height`` viewport; image row 0 is the top (gl_FragCoord.y = height - 0.5).

    Args:
      scene: a pinhole-camera :class:`Scene`.
      texture_size: side of the (square) normal texture in texels.
    """

    if scene.camera.kind != "pinhole":
        raise ValueError("road_shader_source: only the pinhole camera is ported")
    cam = scene.camera
    view = np.asarray(view_matrix(np.asarray(cam.position, np.float32), np.asarray(cam.look_at, np.float32)))
    right, up, back = view[0, :3], view[1, :3], view[2, :3]
    tan_half = math.tan(math.radians(float(cam.fov_deg)) * 0.5)
    effects = scene.effects
    lights = []
    for light in scene.lights:
        d = np.asarray(light.direction, np.float64)
        lights.append((d / np.linalg.norm(d), np.asarray(light.color, np.float64)))
    light_code = []
    for k, (d, c) in enumerate(lights):
        light_code.append(
            f"    {{  // light {k}\n"
            f"        vec3 L = {_scene_vec(d)};\n"
            f"        vec3 C = {_scene_vec(c)};\n"
            "        float cos_l = dot(N, L);\n"
            + ("        diffuse += C * max(cos_l, 0.0);\n" if "diffuse" in effects else "")
            + (
                "        vec3 Hv = L + V;\n"
                "        float hl = length(Hv);\n"
                "        if (cos_l > 0.0 && hl > 0.0) {\n"
                "            float c_h = max(dot(N, Hv / hl), 0.0);\n"
                f"            if (c_h > 1e-19) spec += C * exp({glsl_float(scene.shininess)} * log(c_h));\n"
                "        }\n"
                if "specular" in effects
                else ""
            )
            + "    }\n"
        )
    normal_code = (
        "    vec3 n_tan = fetch_normal(vec2(u, v));\n"
        "    vec3 N = n_tan.x * vec3(1.0, 0.0, 0.0) + n_tan.y * vec3(0.0, 0.0, -1.0)\n"
        "           + n_tan.z * vec3(0.0, 1.0, 0.0);\n"
        if "normal_map" in effects
        else "    vec3 N = vec3(0.0, 1.0, 0.0);\n"
    )
    return f"""#version 330 core
// The road scene of asphaltfit's scene.render: pinhole camera, Blinn-Phong shading,
// wrapping bilinear normal map.
uniform sampler2D normal_map;
out vec4 frag;
const float W = {glsl_float(scene.width)};
const float H = {glsl_float(scene.height)};
const int TEX = {int(texture_size)};
const vec3 POS = {_scene_vec(cam.position)};
const vec3 RIGHT = {_scene_vec(right)};
const vec3 UP = {_scene_vec(up)};
const vec3 BACK = {_scene_vec(back)};
const float SY = {glsl_float(tan_half)};
const float SX = {glsl_float(tan_half * scene.width / scene.height)};
const float REPEAT = {glsl_float(scene.repeat)};
const vec3 BASE = {_scene_vec(scene.base_color)};
const float AMBIENT = {glsl_float(scene.ambient)};
const float SPECULAR = {glsl_float(scene.specular)};

vec3 texel(int r, int c) {{
    vec3 n = texelFetch(normal_map, ivec2(c, r), 0).rgb * 2.0 - 1.0;  // coded c / 255 -> [-1, 1]
    return normalize(n);
}}

vec3 fetch_normal(vec2 uv) {{
    uv = uv - floor(uv);
    vec2 st = uv * float(TEX) - 0.5;  // texel centres at half-integers
    vec2 s0 = floor(st);
    vec2 f = st - s0;
    int x0 = int(s0.x), y0 = int(s0.y);
    int x1 = (x0 + 1 + TEX) % TEX, y1 = (y0 + 1 + TEX) % TEX;
    x0 = (x0 + TEX) % TEX;
    y0 = (y0 + TEX) % TEX;
    vec3 n = (1.0 - f.x) * (1.0 - f.y) * texel(y0, x0) + f.x * (1.0 - f.y) * texel(y0, x1)
           + (1.0 - f.x) * f.y * texel(y1, x0) + f.x * f.y * texel(y1, x1);
    return normalize(n);
}}

void main() {{
    float cx = (2.0 * gl_FragCoord.x / W - 1.0) * SX;
    // image row r has gl_FragCoord.y = H - r - 0.5
    float cy = (2.0 * gl_FragCoord.y / H - 1.0) * SY;
    vec3 d = -BACK + cx * RIGHT + cy * UP;
    bool hit = d.y / length(d) < -1e-6 && POS.y > 0.0;
    if (!hit) {{
        frag = vec4({_scene_vec(scene.background)}, 1.0);
        return;
    }}
    float dist = -POS.y / d.y;
    float u = (POS.x + dist * d.x) * REPEAT;
    float v = (POS.z + dist * d.z) * REPEAT;
{normal_code}    vec3 V = normalize(-d);
    vec3 diffuse = vec3(0.0);
    vec3 spec = vec3(0.0);
{"".join(light_code)}    vec3 color = BASE * (AMBIENT + diffuse)
               + SPECULAR * spec;
    frag = vec4(color, 1.0);
}}
"""
