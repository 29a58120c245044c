"""The generated GLSL, run in a real OpenGL (Mesa llvmpipe through EGL, via moderngl), against the
exports.

Tolerances, measured on Mesa llvmpipe (LLVM 15) with the bundled configs at 128 texels, height units
in [0, 1]:

* Height, one fragment per texel centre into an R32F target, vs the float height ``texture_height``
  (what the export quantizes). Periodic config (psrdnoise): measured max 2.4e-7 (2 float32 ulps at
  1), mean 4e-8; asserted max <= 1e-6. GLM config (seed.toml): measured max 3.0e-6, mean 1.4e-7;
  asserted max <= 1e-5, mean <= 5e-7. Both sides run the same float32 operations, but the GPU
  compiler contracts multiply-adds into FMAs, has its own ``sin``/``cos`` (psrdnoise's gradient
  angles reach ~1100 rad) and sums octaves in its own order: a few ulps of a lattice coordinate or
  noise value, times 1 / (raw max - raw min). GLM's 3D kernel (radius 0.6) is cut off while still
  non-zero, so an ulp that moves a point across a simplex boundary picks up a small jump: hence the
  larger GLM maximum.
* Normal (``asphalt_normal``) vs ``normal_map`` of the float height, max component difference:
  measured 6e-7 (periodic) and 7.4e-6 (GLM); asserted 5e-6 and 1e-4 (depth 6 amplifies height
  differences ~6x per step). The GLM config is not periodic: the shader continues the noise past the
  edges where the export wraps, so its border texels are left out.
* Road scene from the exported normal.png through ``road_shader_source`` vs render.png (RGB8 sRGB):
  at most 1 level in any channel (sRGB rounding of values that differ by float32 noise), in fewer
  than 1% of the pixels. The comparison scene has mipmapping off (not ported).
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from asphaltfit._src.config.document import load_config, parse_config
from asphaltfit._src.core.color import srgb_encode_u8 as srgb_encode
from asphaltfit._src.export.glsl import glsl_source, road_shader_source
from asphaltfit._src.export.textures import export_textures
from asphaltfit._src.texture.normals import normal_map
from asphaltfit._src.texture.pipeline import texture_height

ROOT = Path(__file__).resolve().parents[1]

_VERTEX = """#version 330 core
in vec2 pos;
void main() { gl_Position = vec4(pos, 0.0, 1.0); }
"""


@pytest.fixture(scope="module")
def gl():
    moderngl = pytest.importorskip("moderngl", reason="moderngl is not installed (pip install moderngl)")
    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=330)
    except Exception as e:  # noqa: BLE001 - any failure to make a context means: no OpenGL here
        pytest.skip(f"no OpenGL context: {e}")
    yield ctx
    ctx.release()


def _draw(ctx, fragment: str, width: int, height: int, *, components: int, textures=()):
    """Runs ``fragment`` once per pixel of a float32 target; returns [height, width, components],
    row 0 = GL's bottom row (gl_FragCoord.y = 0.5)."""
    prog = ctx.program(vertex_shader=_VERTEX, fragment_shader=fragment)
    vbo = ctx.buffer(np.array([-1, -1, 3, -1, -1, 3], np.float32).tobytes())  # one covering triangle
    vao = ctx.vertex_array(prog, [(vbo, "2f", "pos")])
    target = ctx.texture((width, height), components, dtype="f4")
    fbo = ctx.framebuffer(color_attachments=[target])
    for unit, (name, tex) in enumerate(textures):
        tex.use(unit)
        prog[name].value = unit
    fbo.use()
    ctx.viewport = (0, 0, width, height)
    vao.render()
    data = np.frombuffer(fbo.read(components=components, dtype="f4"), np.float32)
    for obj in (fbo, target, vao, vbo, prog):
        obj.release()
    return data.reshape(height, width, components)


def _height_shader(source: str, size: int, what: str) -> str:
    out = "float" if what == "height" else "vec3"
    call = "asphalt_height(uv)" if what == "height" else "asphalt_normal(uv)"
    return f"""#version 330 core
out {out} frag;
{source}
void main() {{
    // texel centre (c + 0.5, r + 0.5) / N; GL row r = image row r
    vec2 uv = gl_FragCoord.xy / {float(size)!r};
    frag = {call};
}}
"""


# (height max, height mean, normal max) per config; see the module docstring
_TOL = {
    "configs/asphalt.toml": (1e-6, 1e-7, 5e-6),
    "configs/seed.toml": (1e-5, 5e-7, 1e-4),
}


@pytest.mark.filterwarnings("ignore:octave .* aliases")
@pytest.mark.parametrize("path", sorted(_TOL))
def test_height_and_normal_match_export(gl, path):
    size = 128
    tol_max, tol_mean, tol_normal = _TOL[path]
    cfg = load_config(ROOT / path)
    source = glsl_source(cfg, size=size, raw_range=_raw_range(cfg, size))
    got = _draw(gl, _height_shader(source, size, "height"), size, size, components=1)[..., 0]
    want = np.asarray(texture_height(cfg, size))
    err = np.abs(got.astype(np.float64) - want)
    assert err.mean() <= tol_mean, err.mean()
    assert err.max() <= tol_max, err.max()

    normals = _draw(gl, _height_shader(source, size, "normal"), size, size, components=3)
    want_n = np.asarray(normal_map(want, depth=cfg.depth, stencil=cfg.stencil, wrap=cfg.wrap))
    if not all(cfg.spec.periodic):  # the shader continues the noise past the edges; the
        normals, want_n = (
            normals[1:-1, 1:-1],
            want_n[1:-1, 1:-1],
        )  # export wraps: compare the interior
    assert np.abs(normals - want_n).max() <= tol_normal
    assert np.allclose(np.linalg.norm(normals, axis=-1), 1.0, atol=1e-5)


_EVERY_KIND = """
name = "every kind"
[texture]
size = 64
[[octaves]]
kind = "3d"
frequency = 0.0625
amplitude = 1.0
z = 0.3
periodic = true
stretch = [2.0, 1.0]
[[octaves]]
kind = "cracks"
frequency = 0.0625
amplitude = 0.5
width = 0.1
warp = 0.3
periodic = true
stretch = [1.0, 2.0]
[[octaves]]
kind = "plates"
frequency = 0.0625
amplitude = 0.3
jitter = 0.8
periodic = true
blend = "max"
[[octaves]]
kind = "spots"
frequency = 0.125
amplitude = 0.4
width = 0.3
periodic = true
[[octaves]]
kind = "ridged"
frequency = 0.125
amplitude = 0.2
sharpness = 3.0
periodic = true
stretch = [1.0, 0.5]
[[octaves]]
kind = "billow"
frequency = 0.25
amplitude = 0.1
periodic = true
[[octaves]]
kind = "2d"
frequency = 0.25
amplitude = 0.1
periodic = true
blend = "min"
[[octaves]]
kind = "patches"
frequency = 0.0625
amplitude = 0.3
width = 0.15
warp = 0.2
periodic = true
"""


def test_every_octave_kind_and_blend_matches_export(gl):
    """Each registry kind (cellular ones warped, blended and stretched too) through glsl_source, at 64 texels.
    Measured max 2.3e-6 (Mesa llvmpipe): float32 ulps times 1 / range, no cell flipped at a near-tie."""
    import tomllib

    from asphaltfit._src.noise.registry import BASES

    size = 64
    cfg = parse_config(tomllib.loads(_EVERY_KIND), path="every_kind.toml")
    assert {o.kind for o in cfg.octaves} == set(BASES)
    assert set(cfg.spec.blends) == {"add", "max", "min"}
    assert {(2, 4), (4, 2), (8, 16)} <= set(cfg.spec.periods)  # stretched: a period per axis
    source = glsl_source(cfg, size=size, raw_range=_raw_range(cfg, size))
    assert "raw = max(raw, " in source and "raw = min(raw, " in source
    got = _draw(gl, _height_shader(source, size, "height"), size, size, components=1)[..., 0]
    want = np.asarray(texture_height(cfg, size))
    assert np.ptp(want) > 0.5
    assert np.abs(got.astype(np.float64) - want).max() <= 1e-5


def _raw_range(cfg, size):
    from asphaltfit._src.texture.pipeline import raw_height_tiled, texture_params, texture_spec

    raw = raw_height_tiled(texture_spec(cfg), texture_params(cfg), size)
    return float(raw.min()), float(raw.max())


def test_default_constants_are_measured_at_texture_size():
    cfg = load_config(ROOT / "configs/asphalt.toml")
    src = glsl_source(cfg)
    raw = _raw_range(cfg, cfg.size)
    assert f"ASPHALT_RAW_MIN = {np.format_float_scientific(np.float32(raw[0]), unique=True)};" in src
    assert "float asphalt_height(vec2 uv)" in src and "vec3 asphalt_normal(vec2 uv)" in src
    assert src.startswith("// asphaltfit procedural asphalt")


@pytest.mark.filterwarnings("ignore:octave .* aliases")
def test_road_scene_matches_render_png(gl, tmp_path):
    doc = copy.deepcopy(load_config(ROOT / "configs/asphalt.toml").doc)
    # no mipmapping (not ported); camera pitched down 36 degrees (half the 60-degree field of view
    # is 30) so the horizon, where float32 UVs of rays grazing the road lose all precision, is out
    # of view
    doc["scene"] = {
        "effects": ["normal_map", "diffuse", "specular"],
        "width": 160,
        "height": 120,
        "camera": {"position": [0.3, 1.6, 0.2], "look_at": [0.0, 0.0, -2.0]},
    }
    cfg = parse_config(doc, path=ROOT / "configs" / "test_scene.toml")
    size = 128
    paths = export_textures(cfg, tmp_path, size=size, progress=False)
    rgb = np.asarray(Image.open(paths["normal"]).convert("RGB"))
    tex = gl.texture((size, size), 3, rgb.tobytes())  # PNG row 0 uploaded first: t = 0
    got = _draw(
        gl,
        road_shader_source(cfg.scene, size),
        160,
        120,
        components=3,
        textures=[("normal_map", tex)],
    )[::-1]
    tex.release()
    got8 = srgb_encode(got).astype(int)
    want8 = np.asarray(Image.open(paths["render"]).convert("RGB")).astype(int)
    diff = np.abs(got8 - want8)
    assert diff.max() <= 1, diff.max()
    assert np.mean(diff.any(axis=-1)) < 0.01, np.mean(diff.any(axis=-1))


def test_directx_normal_flips_y_and_says_so_in_the_header(gl):
    size = 64
    cfg = load_config(ROOT / "configs/asphalt.toml")
    raw = _raw_range(cfg, size)
    opengl = glsl_source(cfg, size=size, raw_range=raw)
    directx = glsl_source(cfg, size=size, raw_range=raw, normal_convention="directx")
    assert "OpenGL (+y green" in opengl.split("\n\n")[0] and "DirectX" not in opengl
    assert "DirectX (-y green" in directx.split("\n\n")[0]
    got = _draw(gl, _height_shader(directx, size, "normal"), size, size, components=3)
    want = np.asarray(normal_map(texture_height(cfg, size), depth=cfg.depth, stencil=cfg.stencil, wrap=cfg.wrap))
    want = want * np.asarray([1.0, -1.0, 1.0], np.float32)  # DirectX stores -y (green flipped)
    assert np.abs(got - want).max() <= 5e-6  # the OpenGL tolerance of this config (module docstring)
