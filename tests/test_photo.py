"""Photo targets (photo.py): the render against a float64 re-derivation from the module docstring, its
light convention on an analytic slope, what it traces, a fit that recovers a known light, the kind
guess, and the photo material's exports."""

from __future__ import annotations

import dataclasses
import math
import textwrap
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import finite
from jaxpr_tools import primitive_counts
from PIL import Image

from asphaltfit._src.config.document import load_config
from asphaltfit._src.stats import statistics as S
from asphaltfit._src.texture.normals import normal_map
from asphaltfit._src.texture.photo import Photo, albedo_ramp, photo_params, render_photo
from asphaltfit._src.texture.pipeline import target_images, texture_params, texture_spec

SIZE = 64
# Jitted once per test module: eager calls dispatch (and compile) every primitive separately, which costs
# more than one program under load.
RENDER = jax.jit(render_photo, static_argnames="effects")
NORMALS = jax.jit(normal_map, static_argnames=("stencil", "wrap"))


# ----------------------------------------------------------------------------------- the render
def _numpy_render(height, normals, photo: Photo):
    """float64, in world space as the docstring writes it: n_world = T nx + B ny + N nz with (T, B, N) =
    (+x, -z, +y); L from elevation and azimuth; V = +y; H = normalize(L + V); ramp by np.interp of the
    knots (the monotone cubic is tested in test_tone; here a linear ramp has the same knots)."""
    n = np.asarray(normals, np.float64)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    world = np.stack([n[..., 0], n[..., 2], -n[..., 1]], axis=-1)
    e, a = math.radians(photo.elevation_deg), math.radians(photo.azimuth_deg)
    light = np.array([math.cos(e) * math.cos(a), math.sin(e), -math.cos(e) * math.sin(a)])
    half = light + np.array([0.0, 1.0, 0.0])
    half /= np.linalg.norm(half)
    n_dot_l = world @ light
    knots = np.asarray(photo.ramp, np.float64)
    x = np.linspace(0, 1, len(knots))
    albedo = np.stack([np.interp(height, x, knots[:, c]) for c in range(3)], axis=-1)
    shade = photo.ambient + (photo.diffuse * np.maximum(n_dot_l, 0) if "diffuse" in photo.effects else 0.0 * n_dot_l)
    out = albedo * shade[..., None]
    if "specular" in photo.effects:
        lobe = np.where(n_dot_l > 0, np.maximum(world @ half, 0) ** photo.shininess, 0.0)
        out = out + (photo.specular * photo.diffuse * lobe)[..., None]
    return out


def _height(size=32, seed=0):
    r = np.random.default_rng(seed)
    fy, fx = np.fft.fftfreq(size)[:, None], np.fft.fftfreq(size)[None, :]
    field = np.real(np.fft.ifft2(np.fft.fft2(r.standard_normal((size, size))) / (1 + 300 * (fx**2 + fy**2))))
    return ((field - field.min()) / (field.max() - field.min())).astype(np.float32)


# A linear ramp: the monotone cubic through collinear knots is the line, so np.interp is an exact oracle.
LINEAR_RAMP = ((0.05, 0.04, 0.03), (0.10, 0.09, 0.07), (0.15, 0.14, 0.11))


@pytest.mark.parametrize("effects", [("diffuse", "specular"), ("diffuse",), ()])
def test_render_matches_the_world_space_formula(effects):
    h = _height()
    n = NORMALS(jnp.asarray(h), depth=12.0, stencil="4sample", wrap=True)
    photo = Photo(effects=effects, elevation_deg=35.0, azimuth_deg=200.0, specular=0.3, shininess=8.0)
    photo = dataclasses.replace(photo, albedo=LINEAR_RAMP)
    got = RENDER(jnp.asarray(h), n, photo_params(photo), effects=effects)
    want = _numpy_render(h, n, photo)
    assert got.shape == (32, 32, 3) and got.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(got), want, rtol=2e-5, atol=2e-6)
    assert np.std(want[..., 1]) > 1e-3  # the shading varies: the comparison sees the light


def test_light_azimuth_convention_on_an_analytic_slope():
    """Height rising toward image right: the normal leans toward image left (-x). A light at azimuth 180
    (toward image left) lights it more than one at 0; at 90 / 270 (image top / bottom) it is lit as
    the flat road (N.L = sin e cos t for both)."""
    cols = np.arange(16, dtype=np.float32)
    h = jnp.asarray(np.tile(cols / 15.0, (16, 1)))
    n = NORMALS(h, depth=15.0, stencil="4sample", wrap=False)
    white = ((1.0, 1.0, 1.0), (1.0, 1.0, 1.0))

    def lum(az):
        p = Photo(effects=("diffuse",), elevation_deg=30.0, azimuth_deg=az, ambient=0.0, albedo=white)
        return float(RENDER(h, n, photo_params(p), effects=("diffuse",))[8, 8, 0])

    tilt = math.atan(1.0)  # slope 15 / 15 pixels: 45 degrees
    np.testing.assert_allclose(lum(180.0), math.sin(math.radians(30.0) + tilt), rtol=1e-5)
    assert abs(lum(0.0)) < 1e-6  # N.L = sin(30 - 45 degrees) < 0: unlit (no ambient)
    np.testing.assert_allclose(lum(90.0), lum(270.0), rtol=1e-6)
    np.testing.assert_allclose(lum(90.0), math.sin(math.radians(30.0)) * math.cos(tilt), rtol=1e-5)


def test_gradients_finite_at_degenerate_inputs():
    """A flat height (every normal +z), a light at the zenith (L = V: H = L) and grazing, zero shininess
    floor, zero specular: finite values and finite gradients in every parameter."""
    h = jnp.zeros((8, 8))

    @jax.jit
    def value_and_grads(p, h):
        return jax.value_and_grad(lambda p, h: jnp.sum(render_photo(h, normal_map(h, depth=4.0), p)), (0, 1))(p, h)

    for elevation in (math.pi / 2, 1e-6):
        params = photo_params(Photo(specular=0.0, shininess=1e-6))._replace(elevation=jnp.float32(elevation))
        value, g = value_and_grads(params, h)
        assert finite(value) and finite(g), elevation


def test_albedo_ramp_is_monotone_and_vmaps():
    knots = jnp.asarray(((0.0, 0.1, 0.2), (0.3, 0.3, 0.2), (0.9, 0.5, 0.4)))
    h = jnp.linspace(0.0, 1.0, 101).reshape(1, 101)
    ramp = jax.jit(albedo_ramp)
    out = np.asarray(ramp(h, knots))[0]
    assert np.all(np.diff(out, axis=0) >= -1e-7)
    np.testing.assert_allclose(out[[0, 50, 100]], np.asarray(knots), atol=1e-6)
    batch = jax.jit(jax.vmap(lambda x: albedo_ramp(x, knots)))(jnp.stack([h, 1 - h]))
    np.testing.assert_allclose(np.asarray(batch[1, 0]), out[::-1], atol=1e-6)


# ---------------------------------------------------------------------------------- what is traced
PHOTO_TOML = """
[texture]
size = {size}
[[octaves]]
kind = "2d"
frequency = 0.0625
amplitude = 1.0
periodic = true
[[octaves]]
kind = "2d"
frequency = 0.125
amplitude = 0.5
offset = [3.0, 7.0]
periodic = true
[[octaves]]
kind = "2d"
frequency = 0.25
amplitude = 0.3
offset = [11.0, 5.0]
periodic = true
[normal]
depth = 8.0
stencil = "4sample"
[photo]
effects = {effects}
elevation_deg = {elevation}
azimuth_deg = {azimuth}
ambient = 0.2
specular = 0.05
shininess = 12.0
albedo = [[0.04, 0.04, 0.035], [0.1, 0.1, 0.09], [0.2, 0.19, 0.17]]
[fit]
steps = {steps}
size = {size}
learning_rate = {lr}
free = {free}
[[fit.targets]]
reference = "truth.npy"
kind = "{kind}"
weights = {weights}
"""
PHOTO_WEIGHTS = "{ hann_band_power_db = 1.0, hann_orientation_db = 1.0, quantiles = 200.0, channel_quantiles = 200.0 }"


def _config(tmp_path, **kw):
    values = dict(
        size=SIZE,
        effects='["diffuse", "specular"]',
        elevation=40.0,
        azimuth=60.0,
        steps=10,
        lr=0.05,
        free='["amplitudes"]',
        kind="photo",
        weights=PHOTO_WEIGHTS,
    )
    values.update(kw)
    path = tmp_path / f"photo_{abs(hash(tuple(sorted(values.items()))))}.toml"
    path.write_text(PHOTO_TOML.format(**values))
    return load_config(path)


def _zeros_like_stats(cfg):
    t = cfg.fit.targets[0]
    shapes = S.stat_shapes(t.kind, (cfg.fit.size, cfg.fit.size), tuple(n for n, _ in t.weights))
    return [{n: np.zeros(shape, np.float32) for n, shape in shapes.items()}]


def test_photo_without_specular_traces_no_pow_or_exp(tmp_path):
    """The images (as texture.target_images) and a whole fit step: with "specular" off, the photo adds no
    exp/log/pow to what a normal-map fit with the same free parameters traces; with it, it does."""
    from asphaltfit._src.fit.step import make_fit

    def image_prims(effects):
        cfg = _config(tmp_path, effects=effects)
        spec, params = texture_spec(cfg), texture_params(cfg)
        c = primitive_counts(lambda p: target_images(spec, p, ("photo",), 32), params)
        return {k: c.get(k, 0) for k in ("exp", "log", "pow")}

    assert image_prims('["diffuse"]') == {"exp": 0, "log": 0, "pow": 0}
    assert image_prims("[]") == {"exp": 0, "log": 0, "pow": 0}
    assert image_prims('["diffuse", "specular"]')["exp"] >= 1  # the highlight's exp(s log N.H)

    def step_prims(**kw):
        cfg = _config(tmp_path, free='["amplitudes", "depth", "light_direction"]', **kw)
        fit = make_fit(cfg, ref_stats=_zeros_like_stats(cfg))
        c = primitive_counts(fit.step, fit.init())
        return {k: c.get(k, 0) for k in ("exp", "log", "pow")}

    diffuse_only = step_prims(effects='["diffuse"]')
    with_specular = step_prims(effects='["diffuse", "specular"]')
    normal_cfg = _config(tmp_path, free='["amplitudes", "depth"]', kind="normal", weights="{ tilt_quantiles = 1.0 }")
    normal_fit = make_fit(normal_cfg, ref_stats=_zeros_like_stats(normal_cfg))
    normal = primitive_counts(normal_fit.step, normal_fit.init())
    # the photo's statistics take logs (dB) that a normal fit's tilt quantiles do not: compare exp and pow
    assert diffuse_only["exp"] == normal.get("exp", 0) and diffuse_only["pow"] == normal.get("pow", 0)
    assert with_specular["exp"] > diffuse_only["exp"]


# --------------------------------------------------------------------------------------- recovery
def test_fit_recovers_light_direction_and_statistics(tmp_path):
    """A photo rendered from known coefficients, light and albedo at 64 px; the fit starts from
    amplitudes x (1.4, 0.7, 1.3), the light 20 degrees off in azimuth and 12 in elevation, and
    recovers the statistics and the light: azimuth modulo 180 (the statistics see the shading's axis,
    not its sign: a light from the opposite side gives the same statistics), elevation within a few
    degrees (depth fixed: it trades off with elevation)."""
    from asphaltfit._src.fit.step import make_fit

    truth_cfg = _config(tmp_path, elevation=40.0, azimuth=60.0)
    truth = target_images(texture_spec(truth_cfg), texture_params(truth_cfg), ("photo",), SIZE)["photo"]
    names = tuple(n for n, _ in truth_cfg.fit.targets[0].weights)
    ref = {k: np.asarray(v) for k, v in S.image_stats(truth, kind="photo", which=names).items()}

    start = _config(
        tmp_path, elevation=52.0, azimuth=80.0, steps=150, lr=0.04, free='["amplitudes", "light_direction"]'
    )
    amps = (1.4, 0.7, 1.3)
    start = dataclasses.replace(
        start,
        octaves=tuple(
            dataclasses.replace(o, amplitude=o.amplitude * s) for o, s in zip(start.octaves, amps, strict=True)
        ),
    )
    fit = make_fit(start, ref_stats=[ref])
    state = fit.init()
    state, first = fit.step(state)
    for _ in range(149):
        state, metrics = fit.step(state)
    values = fit.decode(state.params)
    azimuth_error = (values["photo"]["azimuth_deg"] - 60.0 + 90.0) % 180.0 - 90.0
    assert abs(azimuth_error) < 3.0, values["photo"]
    assert abs(values["photo"]["elevation_deg"] - 40.0) < 3.0, values["photo"]
    for name in names:
        key = f"photo.{name}"
        assert float(metrics[key]) < 0.2 * float(first[key]), (key, float(first[key]), float(metrics[key]))


# ------------------------------------------------------------------------------------ kind guess
def test_kind_guess_from_the_image(tmp_path):
    from asphaltfit._src.io.images import guess_kind

    r = np.random.default_rng(0)
    grey = (r.random((32, 32)) * 255).astype(np.uint8)
    Image.fromarray(grey).save(tmp_path / "h.png")
    Image.fromarray(np.stack([grey] * 3, -1)).save(tmp_path / "grey_rgb.png")
    tilt = r.normal(0, 0.2, (32, 32, 2))
    n = np.concatenate([tilt, np.ones((32, 32, 1))], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    Image.fromarray(np.round((n + 1) / 2 * 255).astype(np.uint8)).save(tmp_path / "n.png")
    photo = np.stack([grey * 0.5 + 40, grey * 0.45 + 38, grey * 0.4 + 30], -1).astype(np.uint8)
    Image.fromarray(photo).save(tmp_path / "p.jpg", quality=90)
    assert guess_kind(tmp_path / "h.png")[0] == "height"
    assert guess_kind(tmp_path / "grey_rgb.png")[0] == "height"
    assert guess_kind(tmp_path / "n.png")[0] == "normal"
    kind, why = guess_kind(tmp_path / "p.jpg")
    assert kind == "photo" and "mean RGB" in why


def test_cli_fit_guesses_the_kind_in_one_line_and_kind_overrides(tmp_path, capsys, monkeypatch):
    """One real fit (2 steps at 32 px: photo.png at the fit size); the override and the errors with run_fit
    replaced by a recorder (what the CLI passes on is what is tested there)."""
    from asphaltfit._src.cli.main import main
    from asphaltfit._src.fit import fit_loop

    cfg = _config(tmp_path, steps=2, size=32, effects='["diffuse"]', weights="{ quantiles = 1.0 }")  # compiles less
    photo = np.random.default_rng(1).integers(30, 120, (48, 48, 3)).astype(np.uint8)
    photo[..., 2] //= 2  # brownish: not grey, not a normal map
    Image.fromarray(photo).save(tmp_path / "road.png")
    out = tmp_path / "out"
    args = ["fit", str(cfg.path), "--reference", str(tmp_path / "road.png"), "--quiet", "--no-export"]
    assert main([*args, "--out", str(out)]) == 0
    captured = capsys.readouterr()
    guessed = [line for line in captured.err.splitlines() if "taken as" in line]
    assert len(guessed) == 1 and "a photo" in guessed[0] and "--kind overrides" in guessed[0]
    with Image.open(out / "photo.png") as im:
        assert im.size == (32, 32) and im.mode == "RGB"
    assert "photo.png" in captured.out  # listed with the files written

    seen = {}

    def recorder(cfg, out_dir, **kw):
        seen.update(kw)
        raise KeyboardInterrupt  # stop here: exit 130, nothing fitted

    monkeypatch.setattr(fit_loop, "run_fit", recorder)
    assert main([*args, "--out", str(tmp_path / "h"), "--kind", "height"]) == 130
    assert seen["kind"] == "height" and "taken as" not in capsys.readouterr().err
    assert main(["fit", str(cfg.path), "--kind", "photo", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert "--kind" in capsys.readouterr().err


# ------------------------------------------------------------------------------------ cross-domain
CROSS_SIZE = 128
CROSS_STEPS = 80


@pytest.mark.slow
def test_photo_fit_recovers_geometry_closer_to_the_scan_normal_map_than_seed(references_dir, tmp_path):
    """Fitting only asphalt_02's photo (from seed's octaves, photo.toml's light and free parameters) at
    128 px, 80 steps: the fitted normal map's tilt quantiles and normal band power are closer to Poly
    Haven's own asphalt_02_nor_gl_1k.jpg (area-resampled to 128 px, renormalized) than seed's normal
    map (512 px, resampled the same way) is. The fit never sees a normal map or a height.

    Why 80 steps: the photo (Poly Haven's diffuse map) carries little shading, so the fit lowers the depth
    steadily (6 -> 2.1 at step 40 -> 1.6 at step 80) and the tilt distance falls with it, but slowly: at
    step 40 it ties seed's (0.092 against 0.092, which side depends on the CPU's rounding), by step 80 it
    is 0.068 and still falling (measured; seed's and the fit's median tilt are both ~5x the scan's).
    Slow: about 25 s on two idle cores, most of it compiling the photo step at 128 px."""
    from asphaltfit._src.fit.fit_loop import fitted_config
    from asphaltfit._src.fit.step import make_fit
    from asphaltfit._src.io.images import read_image, resample, unit_normals
    from asphaltfit._src.texture.pipeline import texture_height, texture_normals

    root = Path(__file__).resolve().parents[1]
    photo = references_dir / "polyhaven_asphalt_02" / "asphalt_02_diff_1k.jpg"
    nor = references_dir / "polyhaven_asphalt_02" / "asphalt_02_nor_gl_1k.jpg"
    shipped = load_config(root / "configs" / "photo.toml")
    path = tmp_path / "from_seed.toml"
    free = ", ".join(f'"{f}"' for f in shipped.fit.free)
    path.write_text(
        textwrap.dedent(
            f"""
            base = "{root / "configs" / "seed.toml"}"
            [photo]
            elevation_deg = {shipped.photo.elevation_deg}
            azimuth_deg = {shipped.photo.azimuth_deg}
            [fit]
            steps = {CROSS_STEPS}
            size = {CROSS_SIZE}
            learning_rate = {shipped.fit.learning_rate}
            free = [{free}]
            [[fit.targets]]
            reference = "{photo}"
            kind = "photo"
            weights = {{ {", ".join(f"{n} = {w}" for n, w in shipped.fit.targets[0].weights)} }}
            """
        )
    )
    cfg = load_config(path)
    names = ("tilt_quantiles", "normal_band_power_db")
    scan = resample(read_image(nor, kind="normal"), CROSS_SIZE).astype(np.float32)
    ref = S.image_stats(jnp.asarray(unit_normals(scan), jnp.float32), kind="normal", which=names)

    def distances(normals):
        ours = S.image_stats(jnp.asarray(normals, jnp.float32), kind="normal", which=names)
        return {n: float(S.stat_distance(n, ours[n], ref[n])) for n in names}

    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # seed's finest octave aliases below 512 px: part of "before"
        seed = load_config(root / "configs" / "seed.toml")
        seed_normals = np.asarray(texture_normals(seed, texture_height(seed, seed.size)))
        before = distances(unit_normals(resample(seed_normals, CROSS_SIZE)))
        fit = make_fit(cfg)
        state = fit.init()
        for _ in range(CROSS_STEPS):
            state, _metrics = fit.step(state)
        fitted = fitted_config(cfg, fit.decode(state.params))
        after = distances(texture_normals(fitted, texture_height(fitted, CROSS_SIZE)))
    for n in names:
        assert after[n] < before[n], (n, before, after)


# ------------------------------------------------------------------------------------------ export
def test_export_of_a_photo_material_adds_albedo_roughness_and_their_material_slots(tmp_path):
    """albedo.png decodes (sRGB) to the ramp of the exported 16-bit height (a linear ramp: np.interp is
    exact), to 8-bit rounding; roughness.png is (2 / (n + 2))^(1/4) everywhere; glTF and Blender name
    them in their slots; the GLSL's asphalt_albedo constants evaluate to the same ramp."""
    import json
    import re

    from asphaltfit._src.core.color import srgb_encode
    from asphaltfit._src.export.glsl import glsl_source
    from asphaltfit._src.export.textures import export_textures

    cfg = _config(tmp_path)
    ramp = ((0.02, 0.02, 0.015), (0.11, 0.1, 0.085), (0.2, 0.18, 0.155))  # collinear per channel
    cfg = dataclasses.replace(cfg, photo=dataclasses.replace(cfg.photo, albedo=ramp, shininess=30.0))
    out = tmp_path / "export"
    paths = export_textures(cfg, out, size=32, height_bits=16, gltf=True, blender=True, progress=False)
    assert {"albedo", "roughness"} <= set(paths)
    with Image.open(out / "height.png") as im:
        h = np.asarray(im, np.float64) / 65535
    with Image.open(out / "albedo.png") as im:
        assert im.mode == "RGB"
        albedo = np.asarray(im, np.int64)
    want = np.stack([np.interp(h, [0, 0.5, 1], np.asarray(ramp)[:, c]) for c in range(3)], -1)
    coded = np.round(srgb_encode(want) * 255).astype(np.int64)  # the 16-bit height's rounding: at most 1 level
    assert np.abs(albedo - coded).max() <= 1
    with Image.open(out / "roughness.png") as im:
        rough = np.asarray(im)
    assert im.mode == "L" and np.all(rough == round(255 * (2 / 32) ** 0.25))
    doc = json.loads((out / "material.gltf").read_text())
    pbr = doc["materials"][0]["pbrMetallicRoughness"]
    uri = {i: doc["images"][doc["textures"][t["index"]]["source"]]["uri"] for i, t in pbr.items() if "Texture" in i}
    assert uri == {"baseColorTexture": "albedo.png", "metallicRoughnessTexture": "roughness.png"}
    assert pbr["metallicFactor"] == 0.0  # roughness.png is grey: its B (metallic) must not count
    script = (out / "material.py").read_text()
    assert "'albedo': 'albedo.png'" in script and "'roughness': 'roughness.png'" in script

    source = glsl_source(cfg, size=32)
    knots = re.search(r"ASPHALT_ALBEDO\[3\] = vec3\[3\]\((.*)\);", source).group(1)
    values = np.asarray([float(v) for v in re.findall(r"[-+0-9.e]+(?=[,)])", knots)]).reshape(3, 3)
    np.testing.assert_allclose(values, np.asarray(ramp), rtol=1e-6)
    assert "vec3 asphalt_albedo(float h)" in source
    plain = dataclasses.replace(cfg, photo=dataclasses.replace(cfg.photo, albedo=None), fit=None)
    assert "asphalt_albedo" not in glsl_source(plain, size=32)
    assert "albedo" not in export_textures(plain, tmp_path / "plain", size=16, progress=False)


def test_photo_target_with_no_colour_parameter_free_warns():
    """A height config (structured.toml frees amplitudes and tone) fitted to a photo cannot move the
    render's colour or brightness: one warning says so and names the config that can; photo.toml is quiet."""
    from asphaltfit._src.config.document import Target
    from asphaltfit._src.fit.step import _check_free

    root = Path(__file__).resolve().parents[1] / "configs"
    photo_target = [Target("road.jpg", "photo", (("quantiles", 1.0),))]
    with pytest.warns(UserWarning, match=r"none of albedo, diffuse or ambient.*configs/photo\.toml"):
        _check_free(load_config(root / "structured.toml"), photo_target)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _check_free(load_config(root / "photo.toml"), photo_target)
        _check_free(load_config(root / "structured.toml"), [Target("scan.png", "height", (("quantiles", 1.0),))])
