"""Scenes: a float64 NumPy oracle (rays through GLM's lookAt), jaxpr contents, stability, TOML."""

import dataclasses
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tomli_w
from helpers import DTYPES, finite, height_image, precision, weights
from jaxpr_tools import primitive_counts

from asphaltfit._src.config.tables import parse_scene, read_scene, scene_table
from asphaltfit._src.config.validate import Checker
from asphaltfit._src.core.errors import ConfigErrors
from asphaltfit._src.texture.normals import normal_map
from asphaltfit._src.texture.scene import (
    EFFECTS,
    Camera,
    Light,
    Scene,
    _bilinear,
    default_scene,
    mip_pyramid,
    render,
)

W, H = 64, 48  # output image
TEX = 32  # texture side


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _textures(seed=0, depth=4.0, dtype=jnp.float32):
    rng = np.random.default_rng(seed)
    n = normal_map(jnp.asarray(rng.random((TEX, TEX)), dtype), depth=depth)
    return {"normal": n, "albedo": jnp.asarray(0.5 + rng.random((TEX, TEX)), dtype)}


def _scene(effects=EFFECTS, **kw):
    base = dict(
        effects=effects,
        width=W,
        height=H,
        camera=Camera(position=(0.3, 1.6, 0.2), look_at=(0.5, 0.0, -6.0), fov_deg=60.0),
        lights=(
            Light((0.25, 0.45, -0.86), (1.0, 0.96, 0.9)),
            Light((-0.6, 0.3, 0.2), (0.2, 0.25, 0.4)),
        ),
        specular=0.5,
        shininess=24.0,
    )
    base.update(kw)
    return Scene(**base)


# --------------------------------------------------------------------------------------------------
# The float64 oracle: rays un-projected through GLM's lookAt and a textbook OpenGL perspective
# matrix.


def _perspective(fov_deg, aspect, near, far):
    f = 1.0 / np.tan(np.deg2rad(fov_deg) / 2)
    return np.array(
        [
            [f / aspect, 0, 0, 0],
            [0, f, 0, 0],
            [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)],
            [0, 0, -1, 0],
        ]
    )


def _oracle_uv(scene, row, col):
    """(u, v, to_view) of the ray through pixel position (row, col) (centres at +0.5), or None."""
    glm = pytest.importorskip("glm")
    cam = scene.camera
    view = np.array(glm.lookAt(glm.dvec3(*cam.position), glm.dvec3(*cam.look_at), glm.dvec3(0, 1, 0)))
    proj = _perspective(cam.fov_deg, scene.width / scene.height, 0.5, 2.0)  # well conditioned
    inv = np.linalg.inv(proj @ view)
    ndc_x = 2 * col / scene.width - 1
    ndc_y = 1 - 2 * row / scene.height  # image row 0 is the top; NDC y points up
    ends = []
    for z in (-1.0, 1.0):
        p = inv @ np.array([ndc_x, ndc_y, z, 1.0])
        ends.append(p[:3] / p[3])
    origin, d = ends[0], ends[1] - ends[0]
    if d[1] >= 0:
        return None
    t = -origin[1] / d[1]
    hit = origin + t * d
    return hit[0] * scene.repeat, hit[2] * scene.repeat, _unit(np.asarray(cam.position) - hit)


def _oracle_bilinear(tex, u, v):
    rows, cols = tex.shape[:2]
    s = (u % 1.0) * cols - 0.5
    t = (v % 1.0) * rows - 0.5
    x0, y0 = int(np.floor(s)), int(np.floor(t))
    fx, fy = s - x0, t - y0
    out = 0.0
    for dy, wy in ((0, 1 - fy), (1, fy)):
        for dx, wx in ((0, 1 - fx), (1, fx)):
            out = out + wy * wx * tex[(y0 + dy) % rows, (x0 + dx) % cols]
    return out


def _oracle_levels(tex):
    levels = [tex]
    while levels[-1].shape[0] > 1:
        a = levels[-1]
        levels.append(a.reshape(a.shape[0] // 2, 2, a.shape[1] // 2, 2, -1).mean(axis=(1, 3)))
    return levels


def _oracle_lookup(scene, tex, row, col, mipmap):
    u, v, _ = _oracle_uv(scene, row, col)
    if not mipmap:
        return _oracle_bilinear(tex, u, v)
    # Footprint by central differences of the un-projected UVs (independent of the analytic
    # formula).
    step = 1e-4
    du = [
        (np.array(_oracle_uv(scene, row + dr, col + dc)[:2]) - np.array(_oracle_uv(scene, row - dr, col - dc)[:2]))
        / (2 * step)
        for dr, dc in ((0, step), (step, 0))
    ]
    size = np.array([tex.shape[1], tex.shape[0]])
    rho = max(np.linalg.norm(du[0] * size), np.linalg.norm(du[1] * size))
    levels = _oracle_levels(tex)
    lod = np.clip(np.log2(rho), 0, len(levels) - 1)
    k = int(np.floor(lod))
    f = lod - k
    a = _oracle_bilinear(levels[k], u, v)
    b = _oracle_bilinear(levels[min(k + 1, len(levels) - 1)], u, v)
    return a * (1 - f) + b * f


def _oracle_pixel(scene, textures, i, j):
    """Float64 colour of output pixel (i, j)."""
    hit = _oracle_uv(scene, i + 0.5, j + 0.5)
    if hit is None:
        return np.asarray(scene.background, float)
    _, _, to_view = hit
    mip = "mipmap" in scene.effects
    if "normal_map" in scene.effects:
        nt = _unit(_oracle_lookup(scene, textures["normal"], i + 0.5, j + 0.5, mip))
        n = np.array([nt[0], nt[2], -nt[1]])  # T = +x, B = -z, N = +y
    else:
        n = np.array([0.0, 1.0, 0.0])
    base = np.asarray(scene.base_color, float)
    if "albedo" in textures:
        base = base * _oracle_lookup(scene, textures["albedo"][..., None], i + 0.5, j + 0.5, mip)
    color = base * scene.ambient
    for light in scene.lights:
        ll = _unit(np.asarray(light.direction, float))
        ndl = n @ ll
        if "diffuse" in scene.effects:
            color = color + base * np.asarray(light.color) * max(ndl, 0.0)
        if "specular" in scene.effects and ndl > 0:
            hh = _unit(ll + to_view)
            color = color + scene.specular * np.asarray(light.color) * max(n @ hh, 0.0) ** scene.shininess
    return color


def _sample_pixels(seed, count):
    rng = np.random.default_rng(seed)
    return list(zip(rng.integers(0, H, count), rng.integers(0, W, count), strict=True))


@pytest.mark.parametrize(
    "effects",
    [EFFECTS, ("normal_map", "diffuse", "specular"), ("diffuse", "specular")],
)
def test_render_matches_float64_oracle(effects):
    scene = _scene(effects)
    with jax.enable_x64(True):
        tex = _textures(dtype=jnp.float64)
        img = np.asarray(render(scene, tex))
        assert img.dtype == np.float64 and img.shape == (H, W, 3)
    tex = {k: np.asarray(v) for k, v in tex.items()}
    pixels = _sample_pixels(1, 40) + [(0, 0), (H - 1, W // 2), (H // 2 - 3, 5)]
    hits = 0
    for i, j in pixels:
        want = _oracle_pixel(scene, tex, i, j)
        hits += _oracle_uv(scene, i + 0.5, j + 0.5) is not None
        # Without mipmapping both sides are exact float64 (~1e-13). The oracle's footprint is a
        # central difference with step 1e-4 px, accurate to ~1e-8 in rho, hence in the trilinear
        # blend.
        atol = 1e-7 if "mipmap" in effects else 1e-11
        np.testing.assert_allclose(img[i, j], want, rtol=0, atol=atol, err_msg=f"pixel {(i, j)}")
    assert 10 < hits < len(pixels)  # both road and sky were checked


def test_render_float32_close_to_float64():
    scene = _scene()
    with jax.enable_x64(True):
        tex64 = _textures(dtype=jnp.float64)
        ref = np.asarray(render(scene, tex64))
    tex32 = {k: jnp.asarray(v, jnp.float32) for k, v in tex64.items()}
    img = render(scene, tex32)
    assert img.dtype == jnp.float32
    # Measured: at most 4.3e-6 (bottom rows, where the magnified texture's bilinear slopes and the
    # shininess-24 highlight amplify float32 rounding most). With mipmapping even the horizon is
    # well conditioned (2e-8 in the sky, ~1e-6 at the horizon), so the whole image is compared.
    np.testing.assert_allclose(np.asarray(img), ref, rtol=0, atol=1e-5)


# --------------------------------------------------------------------------------------------------
# Top-down camera: analytic colours.


def test_topdown_flat_normal_map_is_analytic_n_dot_l():
    flat = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), (TEX, TEX, 3))
    lights = (Light((0.3, 0.8, -0.2), (1.0, 0.9, 0.8)), Light((0.0, -1.0, 0.0), (5.0, 5.0, 5.0)))
    scene = Scene(effects=("normal_map", "diffuse"), camera=Camera(kind="topdown"), lights=lights)
    img = render(scene, {"normal": flat})
    assert img.shape == (TEX, TEX, 3)
    cos = 0.8 / np.linalg.norm([0.3, 0.8, -0.2])  # the light below the road adds nothing
    want = np.asarray(scene.base_color) * (scene.ambient + np.array([1.0, 0.9, 0.8]) * cos)
    np.testing.assert_allclose(img, np.broadcast_to(want, img.shape), rtol=1e-6)
    # With specular and the orthographic view straight down: H = normalize(L + up).
    spec_scene = dataclasses.replace(scene, effects=("normal_map", "diffuse", "specular"), lights=lights[:1])
    l_unit = _unit(np.array([0.3, 0.8, -0.2]))
    hh = _unit(l_unit + [0, 1, 0])
    want = want + scene.specular * np.array([1.0, 0.9, 0.8]) * hh[1] ** scene.shininess
    np.testing.assert_allclose(render(spec_scene, {"normal": flat})[3, 5], want, rtol=1e-6)


def test_topdown_orientation_texture_up_faces_world_minus_z():
    # Tangent normals leaning toward texture row 0 (+y, green) face world -z, so a light from -z
    # finds them.
    tilt = jnp.asarray(_unit(np.array([0.0, 0.6, 0.8])), jnp.float32)
    tex = {"normal": jnp.broadcast_to(tilt, (4, 6, 3))}
    lit = Scene(
        effects=("normal_map", "diffuse"),
        camera=Camera(kind="topdown"),
        ambient=0.0,
        base_color=(1.0, 1.0, 1.0),
        lights=(Light((0.0, 0.0, -1.0), (1.0, 1.0, 1.0)),),
    )
    np.testing.assert_allclose(render(lit, tex), 0.6, rtol=1e-6)
    dark = dataclasses.replace(lit, lights=(Light((0.0, 0.0, 1.0), (1.0, 1.0, 1.0)),))
    np.testing.assert_array_equal(render(dark, tex), 0.0)
    right = dataclasses.replace(lit, lights=(Light((1.0, 0.0, 0.0), (1.0, 1.0, 1.0)),))
    x_tilt = {"normal": jnp.broadcast_to(jnp.array([0.6, 0.0, 0.8]), (4, 6, 3))}  # +x tangent = +x world
    np.testing.assert_allclose(render(right, x_tilt), 0.6, rtol=1e-6)


# --------------------------------------------------------------------------------------------------
# Mipmapping.


def test_mip_pyramid_box_filters():
    rng = np.random.default_rng(3)
    tex = rng.random((16, 8, 3))
    levels = mip_pyramid(jnp.asarray(tex))
    want = [
        tex,
        tex.reshape(8, 2, 4, 2, 3).mean((1, 3)),
        tex.reshape(4, 4, 2, 4, 3).mean((1, 3)),
        tex.reshape(2, 8, 1, 8, 3).mean((1, 3)),
    ]
    assert [lv.shape for lv in levels] == [w.shape for w in want]  # stops when the width is 1
    for got, exp in zip(levels, want, strict=True):
        np.testing.assert_allclose(got, exp, rtol=1e-6)
    assert len(mip_pyramid(jnp.asarray(tex), levels=2)) == 2


def _bilinear_oracle(tex, u, v):
    """Wrapping bilinear look-up in float64 NumPy: texel centres at half-integers, np.mod wrapping."""
    rows, cols = tex.shape[:2]
    s, t = u * cols - 0.5, v * rows - 0.5
    x0, y0 = np.floor(s).astype(int), np.floor(t).astype(int)
    fx, fy = (s - x0)[..., None], (t - y0)[..., None]
    at = lambda y, x: tex[np.mod(y, rows), np.mod(x, cols)]  # noqa: E731
    return (
        (1 - fx) * (1 - fy) * at(y0, x0)
        + fx * (1 - fy) * at(y0, x0 + 1)
        + (1 - fx) * fy * at(y0 + 1, x0)
        + fx * fy * at(y0 + 1, x0 + 1)
    )


def test_look_ups_wrap_at_the_edges_of_every_mip_level():
    """Every level of a 12 x 20 atlas (sizes not powers of two), a level per look-up (per-pixel level sizes,
    as the trilinear look-up has them), at u, v = 0, 1 (what wrapping a tiny negative coordinate gives in
    float32), just inside both edges and at random: equal to the float64 oracle. The taps wrap by selects
    (scene._wrap_texel), not by an integer division. float32 against float64: measured 4.0e-7 -> atol 1e-6."""
    rng = np.random.default_rng(11)
    tex = rng.random((12, 20, 3))
    levels = [np.asarray(lv, np.float64) for lv in mip_pyramid(jnp.asarray(tex, jnp.float32))]
    atlas = jnp.concatenate([jnp.asarray(lv.reshape(-1, 3), jnp.float32) for lv in levels])
    edges = np.array([0.0, 1.0, np.nextafter(np.float32(1), np.float32(0)), 1e-7, 0.5])
    u = np.concatenate([np.repeat(edges, len(edges)), rng.random(200)]).astype(np.float32)
    v = np.concatenate([np.tile(edges, len(edges)), rng.random(200)]).astype(np.float32)
    k = np.arange(u.size) % len(levels)  # a level per look-up, as the mip-mapped road has
    rows_k, cols_k = 12 >> k, 20 >> k
    offset_k = (4 * (12 * 20 - rows_k * cols_k)) // 3  # the atlas layout scene._sample uses
    assert [lv.shape[:2] for lv in levels] == [(12, 20), (6, 10), (3, 5)]
    got = jax.jit(_bilinear)(atlas, jnp.asarray(u), jnp.asarray(v), rows_k, cols_k, offset_k)
    for level, lv in enumerate(levels):
        at = k == level
        want = _bilinear_oracle(lv, u[at].astype(np.float64), v[at].astype(np.float64))
        np.testing.assert_allclose(np.asarray(got)[at], want, rtol=0, atol=1e-6, err_msg=f"level {level}")


def test_mipmap_keeps_constant_textures_and_calms_the_far_road():
    plain, mip = _scene(("normal_map", "diffuse", "specular")), _scene(EFFECTS)
    with jax.enable_x64(True):  # float64: float32 ulps in the filtered normal, times shininess 24, show
        const = {
            "normal": jnp.broadcast_to(jnp.asarray(_unit(np.array([0.2, -0.1, 1.0]))), (TEX, TEX, 3)),
            "albedo": jnp.full((TEX, TEX), 0.8),
        }
        np.testing.assert_allclose(render(mip, const), render(plain, const), rtol=0, atol=1e-13)
    # Shimmer: move the camera by a fraction of a texel; far pixels (many texels each) flicker
    # without mipmapping, and hardly at all with it.
    tex = _textures(5, depth=8.0)
    far = slice(H // 2 - 6, H // 2)  # rows just below the horizon
    flicker = {}
    for name, scene in (("plain", plain), ("mip", mip)):
        moved = dataclasses.replace(scene, camera=dataclasses.replace(scene.camera, position=(0.337, 1.6, 0.2)))
        flicker[name] = float(jnp.mean(jnp.abs(render(scene, tex)[far] - render(moved, tex)[far])))
    assert flicker["mip"] < 0.25 * flicker["plain"], flicker


# --------------------------------------------------------------------------------------------------
# What is traced.


def _primitive_counts(fn, *args):
    return dict(primitive_counts(fn, *args))


def test_jaxpr_holds_only_the_effects_asked_for():
    tex = _textures()
    normal_only = {"normal": tex["normal"]}

    def prims(effects, textures=normal_only):
        c = _primitive_counts(lambda t: render(_scene(effects), t), textures)
        return {k: c.get(k, 0) for k in ("gather", "exp", "log", "pow")}

    flat = prims(("diffuse",))
    assert flat == {"gather": 0, "exp": 0, "log": 0, "pow": 0}
    flat_spec = prims(("diffuse", "specular"))
    assert flat_spec == {
        "gather": 0,
        "exp": 1,
        "log": 1,
        "pow": 0,
    }  # the highlight's exp(s * log(N.H))
    mapped = prims(("normal_map", "diffuse"))
    assert mapped["gather"] >= 1 and mapped["exp"] == mapped["log"] == 0
    mip = prims(("normal_map", "diffuse", "mipmap"))
    assert mip["gather"] > mapped["gather"] and mip["log"] == 1 and mip["exp"] == 0  # log2 of the footprint
    everything = prims(EFFECTS)
    assert everything["log"] == mip["log"] + 1 and everything["exp"] == 1 and everything["pow"] == 0
    with_albedo = prims(("normal_map", "diffuse"), tex)
    assert with_albedo["gather"] > mapped["gather"]


def test_view_geometry_computes_only_what_the_effects_read():
    """The pinhole's own program returns hit, u and v, plus the view vector ([h, w, 3]) with specular and
    the four footprint planes with mip-mapping: each output is a pass over the image."""
    normal_only = {"normal": _textures()["normal"]}

    def pinhole_outputs(effects):
        jaxpr = jax.make_jaxpr(lambda t: render(_scene(effects), t))(normal_only).jaxpr
        (eqn,) = [e for e in jaxpr.eqns if e.primitive.name in ("pjit", "jit") and e.params["name"] == "_pinhole"]
        return [v.aval.shape for v in eqn.outvars]

    h, w = H, W
    assert pinhole_outputs(("normal_map", "diffuse")) == [(h, w)] * 3
    assert pinhole_outputs(("normal_map", "diffuse", "specular")) == [(h, w)] * 3 + [(h, w, 3)]
    assert pinhole_outputs(("normal_map", "diffuse", "mipmap")) == [(h, w)] * 7
    assert pinhole_outputs(EFFECTS) == [(h, w)] * 3 + [(h, w, 3)] + [(h, w)] * 4


def test_finest_mip_level_and_the_render_share_one_view_geometry_program(monkeypatch):
    """The exporter asks finest_mip_level for the scene's footprint, then renders it: both call the view
    geometry with the same static arguments, so the second call reuses the first one's program."""
    from asphaltfit._src.texture import scene as scene_lib

    calls = []
    real = scene_lib._view_geometry

    def recording(scene, *static):
        calls.append(static)
        return real(scene, *static)

    monkeypatch.setattr(scene_lib, "_view_geometry", recording)
    scene = _scene(EFFECTS)  # every effect: the view vector too
    scene_lib.finest_mip_level(scene, (256, 256))
    render(scene, {"normal": _textures()["normal"]})
    assert len(calls) == 2 and calls[0] == calls[1], calls


def test_normal_texture_unused_without_normal_map():
    tex = _textures()
    scene = _scene(("diffuse", "specular"))
    other = dict(tex, normal=_textures(9)["normal"])
    np.testing.assert_array_equal(render(scene, tex), render(scene, other))
    jaxpr = jax.make_jaxpr(lambda n: render(scene, dict(tex, normal=n)))(tex["normal"]).jaxpr
    assert not [e for e in jaxpr.eqns if jaxpr.invars[0] in e.invars]  # the normal texture feeds nothing


@pytest.mark.slow
def test_render_with_and_without_jit_and_no_retrace_for_numbers():
    from asphaltfit._src.texture.scene import _render

    tex = _textures()
    scene = _scene()
    first = render(scene, tex)
    compiled = _render._cache_size()
    brighter = dataclasses.replace(scene, ambient=0.3, shininess=50.0, camera=Camera(fov_deg=50.0))
    assert not np.allclose(render(brighter, tex), first)
    assert _render._cache_size() == compiled  # numbers are pytree leaves: no recompilation
    # Inside a user's jit, as a static argument, and op by op (no XLA program at all), on a small
    # top-down scene: cheap op by op, and well conditioned (near a pinhole camera's horizon a UV is
    # ~1e3 and float32 rounding differences move the look-up by up to ~1e-3 texel).
    top = Scene(effects=("normal_map", "diffuse", "specular"), camera=Camera(kind="topdown"))
    small = {"normal": tex["normal"][:4, :4], "albedo": tex["albedo"][:4, :4]}
    ref = render(top, small)
    traces = []

    def counted(s, t):
        traces.append(1)
        return render(s, t)

    jitted = jax.jit(counted)
    # The highlight N.H ** 32 turns one float32 ulp of N.H (1.2e-7) into 32 ulps (4e-6) of a value.
    np.testing.assert_allclose(jitted(top, small), ref, rtol=1e-5)
    shinier = dataclasses.replace(top, shininess=40.0, lights=(Light((0.1, 1.0, 0.3)),))
    np.testing.assert_allclose(jitted(shinier, small), render(shinier, small), rtol=1e-5)
    assert len(traces) == 1
    np.testing.assert_allclose(jax.jit(render, static_argnums=0)(top, small), ref, rtol=1e-5)
    with jax.disable_jit():
        slow = render(top, small)
    np.testing.assert_allclose(slow, ref, rtol=1e-5)
    # One texture set per call; vmap for a batch.
    batch = {k: jnp.stack([v, v[::-1]]) for k, v in small.items()}
    both = jax.vmap(lambda t: render(top, t))(batch)
    np.testing.assert_allclose(both[0], ref, rtol=1e-5)
    flipped = render(top, {k: v[::-1] for k, v in small.items()})
    np.testing.assert_allclose(both[1], flipped, rtol=1e-5)


# --------------------------------------------------------------------------------------------------
# Stability and gradients.


def test_gradient_with_respect_to_scene_numbers():
    flat = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), (4, 4, 3))
    scene = Scene(effects=("normal_map", "diffuse"), camera=Camera(kind="topdown"))
    g = jax.grad(lambda s: jnp.sum(render(s, {"normal": flat})))(scene)
    assert isinstance(g, Scene) and g.effects == scene.effects
    np.testing.assert_allclose(g.ambient, 16 * sum(scene.base_color), rtol=1e-6)  # d/d ambient = base per pixel


def _stability_scenes():
    """Degenerate variants of one scene, all with its two lights: one pytree structure."""
    s = _scene(EFFECTS)
    cam, second = s.camera, s.lights[1]

    def light(direction):
        return dataclasses.replace(s, lights=(Light(direction, (1.0, 1.0, 1.0)), second))

    def camera(**kw):
        return dataclasses.replace(s, camera=dataclasses.replace(cam, **kw))

    yield "grazing light", light((1.0, 1e-7, 0.0))
    yield "light below horizon", light((0.2, -1.0, -0.3))
    yield "zero-length light", light((0.0, 0.0, 0.0))
    yield "light opposite the view", light((-0.3, 1.6, 6.2))  # at the image centre, L = -V
    yield "grazing camera", camera(position=(0.0, 1e-3, 0.0), look_at=(0.0, 1e-3, -5.0))
    yield "camera below road", camera(position=(0.0, -1.0, 0.0))
    yield "camera on the road", camera(position=(0.0, 0.0, 0.0))
    yield "look_at = position", camera(look_at=cam.position)
    yield "straight down", camera(look_at=(0.3, 0.0, 0.2))
    yield "shininess 1", dataclasses.replace(s, shininess=1.0)
    yield "shininess 1e4", dataclasses.replace(s, shininess=1e4)


@pytest.mark.slow
def test_degenerate_scenes_give_finite_values_and_gradients():
    tex = _textures()

    def loss(scene, textures):
        img = render(scene, textures)
        return jnp.sum(img * jnp.linspace(0.5, 1.5, img.size).reshape(img.shape)), img

    grad = jax.jit(jax.grad(loss, argnums=(0, 1), has_aux=True))  # one compile: only numbers change
    for name, scene in _stability_scenes():
        (g_scene, g_tex), img = grad(scene, tex)
        assert bool(jnp.all(jnp.isfinite(img))), name
        for leaf in jax.tree_util.tree_leaves((g_scene, g_tex)):
            assert bool(jnp.all(jnp.isfinite(leaf))), name
    assert grad._cache_size() == 1
    below = dict(_stability_scenes())["camera below road"]
    np.testing.assert_allclose(render(below, tex), np.broadcast_to(below.background, (H, W, 3)))


# Degenerate cameras and lights (from the hard-case catalogue).
CAMERAS = {
    "default": Camera(),
    "grazing_1e-3": Camera(position=(0.0, 1e-3, 0.0), look_at=(0.0, 0.0, -8.0)),
    "grazing_1e-6": Camera(position=(0.0, 1e-6, 0.0), look_at=(0.0, 0.0, -8.0)),
    "on_road": Camera(position=(0.0, 0.0, 0.0), look_at=(0.0, 0.0, -8.0)),
    "below_road": Camera(position=(0.0, -1.0, 0.0), look_at=(0.0, 0.0, -8.0)),
    "looking_up": Camera(position=(0.0, 1.6, 0.0), look_at=(0.0, 10.0, -1.0)),
    "straight_down": Camera(position=(0.0, 2.0, 0.0), look_at=(0.0, 0.0, 0.0)),
    "fov_179": Camera(fov_deg=179.0),
    "topdown": Camera(kind="topdown"),
}
LIGHTS = {
    "default": (Light(),),
    "grazing": (Light(direction=(1.0, 1e-7, 0.0)),),
    "below": (Light(direction=(0.0, -1.0, 0.2)),),
    "two_mixed": (Light(direction=(0.3, -0.01, -1.0)), Light(direction=(0.0, 1.0, 0.0))),
    "none": (),
}
# Suite-time budget: every camera with the default light and every light with the 1e-6 grazing camera in
# float32 (shininess 1e4); two combinations in float64 (shininess 32).
GRAZING_RENDER_CASES = {
    "float32": [(c, "default") for c in CAMERAS] + [("grazing_1e-6", li) for li in LIGHTS if li != "default"],
    "float64": [("grazing_1e-6", "grazing"), ("topdown", "two_mixed")],
}


@jax.jit
def _render_and_grads(scene, normal):
    """The image and the gradients of a fixed weighting of it w.r.t. every scene number and the normal texture;
    one compile per scene structure (camera kind, light count) and dtype."""

    def f(s, n):
        img = render(s, {"normal": n})
        return jnp.sum(img * weights(img.shape, img.dtype)), img

    (g_scene, g_tex), img = jax.grad(f, argnums=(0, 1), has_aux=True)(scene, normal)
    return img, g_scene, g_tex


@pytest.mark.slow
@pytest.mark.parametrize("dtype", DTYPES)
def test_render_grazing_cameras_and_lights_finite_values_and_gradients(dtype):
    shininess = 1e4 if dtype == "float32" else 32.0
    for camera, lights in GRAZING_RENDER_CASES[dtype]:
        where = f"camera {camera}, lights {lights}"
        scene = dataclasses.replace(
            default_scene(), width=12, height=8, camera=CAMERAS[camera], lights=LIGHTS[lights], shininess=shininess
        )
        with precision(dtype) as dt:
            normal = normal_map(height_image("cliff", dt), depth=1e4, stencil="triangles8")
            numbers = jax.tree_util.tree_map(lambda v, dt=dt: jnp.asarray(v, dt), scene)
            img, g_scene, g_tex = _render_and_grads(numbers, normal)
        img = np.asarray(img)
        assert img.dtype == np.dtype(dtype), where
        assert np.isfinite(img).all(), where
        assert finite(g_scene) and finite(g_tex), where
        if camera in ("below_road", "on_road", "looking_up"):  # no ray meets the road: all background
            np.testing.assert_allclose(img, np.broadcast_to(scene.background, img.shape), rtol=1e-6, err_msg=where)


# --------------------------------------------------------------------------------------------------
# Scene objects and TOML tables.


def test_scene_is_hashable_with_canonical_effects():
    a = Scene(effects=("specular", "normal_map"))
    b = Scene(effects=["normal_map", "specular"], base_color=[0.22, 0.22, 0.23])
    assert a == b and hash(a) == hash(b) and a.effects == ("normal_map", "specular")
    assert {default_scene(): 1}[default_scene()] == 1
    d = default_scene()
    assert d.effects == EFFECTS and d.camera.position[1] == pytest.approx(1.6) and len(d.lights) == 1
    with pytest.raises(ValueError, match="effects"):
        Scene(effects=("bloom",))
    with pytest.raises(ValueError, match="width"):
        Scene(width=0)
    with pytest.raises(ValueError, match="kind"):
        Camera(kind="fisheye")


def test_render_rejects_bad_textures():
    with pytest.raises(ValueError, match="no 'normal'"):
        render(_scene(), {})
    with pytest.raises(ValueError, match=r"\[H, W, 3\]"):
        render(_scene(), {"normal": jnp.zeros((4, 4))})
    with pytest.raises(ValueError, match="unknown texture"):
        render(_scene(), {"normal": jnp.zeros((4, 4, 3)), "roughness": jnp.zeros((4, 4))})
    with pytest.raises(ValueError, match="float"):
        render(_scene(), {"normal": jnp.zeros((4, 4, 3), jnp.uint8)})


FULL_TABLE = {
    "effects": ["normal_map", "diffuse", "specular", "mipmap"],
    "repeat": 0.25,
    "width": 320,
    "height": 240,
    "ambient": 0.08,
    "background": [0.6, 0.7, 0.8],
    "base_color": [0.22, 0.22, 0.23],
    "specular": 0.25,
    "shininess": 32.0,
    "camera": {"kind": "pinhole", "position": [0, 1.6, 0], "look_at": [0, 0, -8], "fov_deg": 60},
    "lights": [{"direction": [0.3, 0.5, -1.0], "color": [1, 1, 1]}, {"direction": [0, 1, 0]}],
}


def test_parse_scene_full_table_and_defaults():
    scene = parse_scene(FULL_TABLE)
    assert scene.width == 320 and scene.camera.fov_deg == 60.0 and scene.camera.position == (0.0, 1.6, 0.0)
    assert scene.lights[0] == Light((0.3, 0.5, -1.0), (1.0, 1.0, 1.0))
    assert scene.lights[1].color == default_scene().lights[0].color  # missing key: default
    assert parse_scene({}) == default_scene()
    assert parse_scene({"lights": []}).lights == ()
    hash(scene)


def test_parse_scene_collects_every_problem():
    """Every message's wording is in tests/test_config.py (CASES); here: all of a table's problems at once,
    with the file and the table's dotted key, through the public function."""
    table = {
        "efects": [],
        "width": "big",
        "camera": {"fov_deg": 180},
        "lights": [{"color": [-1, 0, 0]}],
    }
    with pytest.raises(ConfigErrors) as info:
        parse_scene(table, at="road.scene", path="road.toml")
    assert [p.key for p in info.value.details] == [
        "road.scene.efects",
        "road.scene.width",
        "road.scene.camera.fov_deg",
        "road.scene.lights[0].color",
    ]
    assert info.value.lines[0].startswith("road.toml: road.scene.efects: unknown key; expected one of effects,")
    with pytest.raises(ConfigErrors, match='<scene>: scene: got "nope"; expected a table'):
        parse_scene("nope")
    checker = Checker()
    assert read_scene(checker, table) is None and len(checker.problems) == 4


@pytest.mark.parametrize(
    "scene",
    [
        default_scene(),
        Scene(effects=("diffuse",), mip_levels=2, lights=(), camera=Camera(kind="topdown", fov_deg=30.0)),
        parse_scene(FULL_TABLE),
    ],
)
def test_scene_table_reads_back_as_the_same_scene(scene):
    table = scene_table(scene)
    assert parse_scene(table) == scene
    assert set(table) <= {f.name for f in dataclasses.fields(Scene)}
    assert set(table) | {"mip_levels"} == {f.name for f in dataclasses.fields(Scene)}  # every key but a None
    assert parse_scene(tomllib.loads(tomli_w.dumps({"scene": table}))["scene"]) == scene
