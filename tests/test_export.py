"""export_textures: file modes and sizes, values against the in-memory pipeline, tiling, seams,
atomicity."""

from __future__ import annotations

import copy
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

from asphaltfit._src.config.document import load_config, parse_config
from asphaltfit._src.core.color import srgb_encode_u8 as srgb_encode
from asphaltfit._src.export import textures as export_lib
from asphaltfit._src.export.textures import export_textures
from asphaltfit._src.texture.normals import decode_normals, encode_normals, normal_map
from asphaltfit._src.texture.pipeline import (
    raw_height,
    raw_height_tiled,
    texture_height,
    texture_params,
    texture_render,
    texture_spec,
)

ROOT = Path(__file__).resolve().parents[1]
NAMES = ("height.png", "normal.png", "render.png", "asphaltfit.toml")
SIZE = 32  # one size for most tests: every new size compiles the tile, normal and render kernels again


def _small(path: Path, doc: dict | None = None):
    """A config with a small render (the scene is not what these tests are about), 64 x 48
    everywhere."""
    doc = copy.deepcopy(load_config(path).doc if doc is None else doc)
    doc["scene"] = {"width": 64, "height": 48}
    return parse_config(doc, path=path)


pytestmark = pytest.mark.filterwarnings("ignore:octave .* aliases")  # small test sizes alias the top octaves


@pytest.fixture(scope="module")
def small_scene():
    return _small(ROOT / "configs" / "asphalt.toml")


def _png(path) -> np.ndarray:
    return np.asarray(Image.open(path))


def test_modes_sizes_and_values(small_scene, tmp_path):
    cfg, size = small_scene, SIZE
    p8 = export_textures(cfg, tmp_path / "e8", size=size, height_bits=8, progress=False)
    p16 = export_textures(cfg, tmp_path / "e16", size=size, height_bits=16, progress=False)
    assert set(p8) == {"height", "normal", "render", "config"}
    for paths, mode in ((p8, "L"), (p16, "I;16")):
        with Image.open(paths["height"]) as im:
            assert (im.mode, im.size, im.format) == (mode, (size, size), "PNG")
        with Image.open(paths["normal"]) as im:
            assert (im.mode, im.size) == ("RGB", (size, size))
        with Image.open(paths["render"]) as im:
            assert (im.mode, im.size) == ("RGB", (64, 48))

    h = np.asarray(texture_height(cfg, size), np.float64)
    f32 = 2 * np.finfo(np.float32).eps  # the float height's own rounding
    assert np.abs(_png(p16["height"]) / 65535 - h).max() <= 0.5 / 65535 + f32
    assert np.abs(_png(p8["height"]) / 255 - h).max() <= 0.5 / 255 + f32

    n_png = _png(p8["normal"])
    n = normal_map(jnp.asarray(h, jnp.float32), depth=cfg.depth, stencil=cfg.stencil, wrap=cfg.wrap)
    assert np.array_equal(n_png, np.asarray(encode_normals(n)))
    decoded = np.asarray(decode_normals(n_png))
    assert np.allclose(np.linalg.norm(decoded, axis=-1), 1.0, atol=1e-6)
    assert np.abs(decoded - np.asarray(n)).max() <= 1.5 / 255  # half a level per component, renormalized

    # render.png: the scene from the decoded normal.png, clipped and sRGB-encoded
    want = srgb_encode(np.asarray(texture_render(cfg, jnp.asarray(decoded))))
    assert np.array_equal(_png(p8["render"]), want)


def test_srgb_encode():
    lin = np.array([0.0, 0.0031308, 0.18, 0.5, 1.0, 2.0, -1.0])
    got = srgb_encode(lin)
    assert got.tolist() == [0, 10, 118, 188, 255, 255, 0]


def test_directx_flips_green(small_scene, tmp_path):
    gl = _png(export_textures(small_scene, tmp_path / "gl", size=SIZE, progress=False)["normal"]).astype(int)
    dx = _png(
        export_textures(small_scene, tmp_path / "dx", size=SIZE, normal_convention="directx", progress=False)["normal"]
    ).astype(int)
    assert np.array_equal(gl[..., [0, 2]], dx[..., [0, 2]])
    # round((1 - n) * 127.5) = 255 - round((1 + n) * 127.5), up to ties at exact halves
    assert np.abs(dx[..., 1] - (255 - gl[..., 1])).max() <= 1
    assert np.mean(dx[..., 1] == 255 - gl[..., 1]) > 0.99


def test_config_reloads_and_reexports_identically(small_scene, tmp_path):
    first = export_textures(small_scene, tmp_path / "a", size=SIZE, height_bits=16, progress=False)
    again = load_config(first["config"])
    assert again.octaves == small_scene.octaves and again.tone == small_scene.tone
    second = export_textures(again, tmp_path / "b", size=SIZE, height_bits=16, progress=False)
    for key in ("height", "normal", "render"):
        assert first[key].read_bytes() == second[key].read_bytes(), key


def test_tiled_export_equals_one_shot(tmp_path):
    for name in ("asphalt.toml", "seed.toml"):
        cfg = _small(ROOT / "configs" / name)
        tiled = export_textures(cfg, tmp_path / f"t-{name}", size=96, tile=32, height_bits=16, progress=False)
        whole = export_textures(cfg, tmp_path / f"w-{name}", size=96, tile=96, height_bits=16, progress=False)
        for key in ("height", "normal", "render"):
            assert tiled[key].read_bytes() == whole[key].read_bytes(), (name, key)
        # and both are the in-memory pipeline's texture, bit for bit before quantization
        spec, params = texture_spec(cfg), texture_params(cfg)
        raw = raw_height_tiled(spec, params, 96, tile=32)
        assert np.array_equal(raw, np.asarray(raw_height(spec, params, 96)))


def _seam_ratio(h: np.ndarray) -> float:
    """Mean |difference| across the wrap edges of a 2 x 2 tiling / mean |difference| of interior
    neighbours."""
    n = h.shape[0]
    t = np.tile(h.astype(np.float64), (2, 2))
    across = np.concatenate([np.abs(t[:, n] - t[:, n - 1]), np.abs(t[n, :] - t[n - 1, :])])
    inside = np.concatenate([np.abs(np.diff(h, axis=1)).ravel(), np.abs(np.diff(h, axis=0)).ravel()])
    return float(across.mean() / inside.mean())


def _mean_seam_ratio(path: Path, tmp_path: Path, *, exports: int = 4, size: int = 256) -> float:
    """One seam holds only 2 x 256 differences, a noisy sample: average over exports whose octave
    offsets differ (the same texture statistics, independent realizations)."""
    base = load_config(path)
    ratios = []
    for seed in range(exports):
        doc = copy.deepcopy(base.doc)
        rng = np.random.default_rng(seed)
        for octave in doc["octaves"]:
            octave["offset"] = [float(v) for v in rng.uniform(0.0, 100.0, 2)]
        cfg = _small(path, doc)
        paths = export_textures(cfg, tmp_path / f"{path.stem}{seed}", size=size, height_bits=16, progress=False)
        ratios.append(_seam_ratio(_png(paths["height"]) / 65535))
    return float(np.mean(ratios))


def test_periodic_export_tiles_without_seam(tmp_path):
    periodic = _mean_seam_ratio(ROOT / "configs" / "asphalt.toml", tmp_path)  # measured 0.97
    glm = _mean_seam_ratio(ROOT / "configs" / "seed.toml", tmp_path)  # measured 5.1
    assert periodic <= 1.2, periodic
    assert glm > 3.0, glm


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.mark.parametrize("error", [RuntimeError("disk on fire"), KeyboardInterrupt()])
def test_interrupted_export_leaves_no_partial_files(small_scene, tmp_path, monkeypatch, error):
    out = tmp_path / "out"
    real = export_lib._write_png
    calls = []

    def failing(path, array, mode):
        calls.append(path)
        if len(calls) == 2:  # height.png is written; fail while writing normal.png
            Path(path).write_bytes(b"partial")
            raise error
        real(path, array, mode)

    monkeypatch.setattr(export_lib, "_write_png", failing)
    with pytest.raises(type(error)):
        export_textures(small_scene, out, size=SIZE, progress=False)
    assert list(out.iterdir()) == []  # neither the finished height.png nor any temporary file

    # over an existing export: the old files stay as they were
    monkeypatch.setattr(export_lib, "_write_png", real)
    export_textures(small_scene, out, size=SIZE, progress=False)
    before = _snapshot(out)
    calls.clear()
    monkeypatch.setattr(export_lib, "_write_png", failing)
    with pytest.raises(type(error)):
        export_textures(small_scene, out, size=SIZE, height_bits=16, progress=False)
    assert _snapshot(out) == before


def test_export_replaces_files_and_writes_glsl(small_scene, tmp_path):
    out = tmp_path / "out"
    export_textures(small_scene, out, size=SIZE, progress=False)
    paths = export_textures(small_scene, out, size=SIZE, height_bits=16, glsl=out / "asphalt.glsl", progress=False)
    with Image.open(paths["height"]) as im:
        assert (im.mode, im.size) == ("I;16", (SIZE, SIZE))
    assert sorted(p.name for p in out.iterdir()) == sorted((*NAMES, "asphalt.glsl"))
    src = paths["glsl"].read_text()
    assert "float asphalt_height(vec2 uv)" in src and "const float ASPHALT_SIZE = 3.2e+01;" in src
    text = paths["config"].read_text()
    assert text.startswith(f"# Written by asphaltfit export ({SIZE} x {SIZE} pixels)")


def test_bad_arguments(small_scene, tmp_path):
    from asphaltfit._src.core.errors import UserError

    with pytest.raises(UserError, match="height-bits"):
        export_textures(small_scene, tmp_path, height_bits=12, progress=False)
    with pytest.raises(UserError, match="normal-convention"):
        export_textures(small_scene, tmp_path, normal_convention="vulkan", progress=False)
    with pytest.raises(UserError, match="size"):
        export_textures(small_scene, tmp_path, size=2, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_render_size_sets_render_png_only(small_scene, tmp_path):
    from asphaltfit._src.core.errors import UserError

    paths = export_textures(small_scene, tmp_path / "r", size=SIZE, render_size=(40, 30), progress=False)
    with Image.open(paths["render"]) as im:
        assert im.size == (40, 30)
    with Image.open(paths["height"]) as im:
        assert im.size == (SIZE, SIZE)
    # the written config keeps the scene's own size (the render size is an export option)
    assert "width = 64" in paths["config"].read_text()
    with pytest.raises(UserError, match="render-size"):
        export_textures(small_scene, tmp_path / "bad", render_size=(0, 30), progress=False)
