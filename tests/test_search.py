"""What a fit starts from (search.py): the pattern drawn from the reference, the structure search, and the
patches layer the search can choose.

Oracles: the patches field against a float64 numpy smoothstep of the registry's own simplex values (the
simplex kernels have their own oracles in test_noise.py); the pattern against the periods it must respect
and against the fine-detail correlation of two textures; the search against a reference rendered from a
known structure, which it must recover.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from asphaltfit._src.config.document import parse_config
from asphaltfit._src.fit import search
from asphaltfit._src.noise.registry import BASES, Shape, basis
from asphaltfit._src.texture.pipeline import texture_height

SIZE = 128  # the smallest size the search's Portilla-Simoncelli scores measure


def _shape(dtype, width):
    one = jnp.asarray(1.0, dtype)
    return Shape(jitter=one, width=jnp.asarray(width, dtype), sharpness=one, warp=0 * one)


@pytest.mark.parametrize("periodic", [True, False])
def test_patches_is_the_smoothstep_of_the_simplex(periodic):
    rng = np.random.default_rng(3)
    x, y = (jnp.asarray(rng.uniform(0, 8, 4096), jnp.float32) for _ in range(2))
    period = jnp.asarray([8.0, 8.0], jnp.float32)
    width = 0.15
    kw = dict(periodic=periodic, variant="glm")
    n = np.asarray(basis("2d").kernel(x, y, None, period, _shape(jnp.float32, width), **kw), np.float64)
    got = np.asarray(basis("patches").kernel(x, y, None, period, _shape(jnp.float32, width), **kw), np.float64)
    u = np.clip((n + width) / (2 * width), 0, 1)
    want = u * u * (3 - 2 * u)
    assert np.abs(got - want).max() <= 1e-6
    assert got.min() >= 0.0 and got.max() <= 1.0
    assert 0.2 < np.mean(got > 0.5) < 0.8  # about half the area raised
    assert np.mean((got == 0.0) | (got == 1.0)) > 0.5  # flat tops and a flat base, not a ramp


def test_patches_gradients_are_finite_at_degenerate_widths():
    x = jnp.linspace(0.0, 4.0, 64, dtype=jnp.float32)

    def total(width):
        shape = _shape(jnp.float32, width)
        period = jnp.asarray([4.0, 4.0], jnp.float32)
        return jnp.sum(basis("patches").kernel(x, x * 0.5, None, period, shape, periodic=True, variant="glm"))

    for width in (1e-8, 0.1, 1.0, 30.0):
        g = jax.grad(total)(jnp.asarray(width, jnp.float32))
        assert np.isfinite(float(g))


def test_shaped_kinds_come_from_the_registry():
    """fit/step.py asks the registry which kinds a freed shape moves: a new kind needs no second list."""
    assert {k for k, b in BASES.items() if b.shaped} == {"ridged", "cracks", "plates", "spots", "patches"}


_CONFIG = """
name = "search"
[texture]
size = {size}
[[octaves]]
kind = "2d"
frequency = {f4}
amplitude = 1.0
periodic = true
[[octaves]]
kind = "2d"
frequency = {f16}
amplitude = 0.3
periodic = true
[[octaves]]
name = "cracks"
kind = "cracks"
frequency = {f8}
amplitude = {cracks}
width = 0.08
periodic = true
[[octaves]]
name = "spots"
kind = "spots"
frequency = {f16}
amplitude = {spots}
width = 0.3
periodic = true
[fit]
steps = 20
size = {size}
learning_rate = 0.1
free = ["amplitudes", "tone"]
{fit_extra}
[[fit.targets]]
reference = "{reference}"
kind = "height"
weights = {{ hann_band_power_db = 1.0, quantiles = 50.0, slope_quantiles = 20.0 }}
"""


def _config(tmp_path, *, cracks=0.5, spots=0.5, reference="ref.npy", fit_extra="", name="c.toml"):
    text = _CONFIG.format(
        size=SIZE,
        f4=4 / SIZE,
        f8=8 / SIZE,
        f16=16 / SIZE,
        cracks=cracks,
        spots=spots,
        reference=reference,
        fit_extra=fit_extra,
    )
    return parse_config(tomllib.loads(text), path=str(tmp_path / name))


def _highpass(h):
    h = np.asarray(h, np.float64)
    blur = sum(np.roll(np.roll(h, dy, 0), dx, 1) for dy in (-1, 0, 1) for dx in (-1, 0, 1)) / 9
    return (h - blur).ravel()


def test_reference_pattern_is_the_references_own_and_tiles(tmp_path):
    a, b = tmp_path / "a.npy", tmp_path / "b.npy"
    np.save(a, np.zeros((4, 4)))
    np.save(b, np.ones((4, 4)))
    cfg = _config(tmp_path, fit_extra='pattern = "reference"')
    pa, pa2, pb = (search.reference_pattern(cfg, str(p)) for p in (a, a, b))
    assert pa == pa2  # the same file, the same pattern
    assert pa.fit.pattern == "config"  # the drawn offsets are the config's now: a refit keeps them
    periods = np.asarray(cfg.spec.periods, np.float64)
    offsets = np.asarray([o.offset for o in pa.octaves])
    assert np.all(offsets >= 0) and np.all(offsets < periods)
    # the seed is the file's SHA-256, not its name: a copy under another name draws the same
    c = tmp_path / "copy_of_a.npy"
    c.write_bytes(a.read_bytes())
    assert search.reference_pattern(cfg, str(c)).octaves == pa.octaves
    assert hashlib.sha256(a.read_bytes()).digest() != hashlib.sha256(b.read_bytes()).digest()
    ha, hb, h0 = (np.asarray(texture_height(x, SIZE)) for x in (pa, pb, cfg))
    # two patterns of one structure: independent fine detail (the correlation of the same one is 1)
    assert abs(np.corrcoef(_highpass(ha), _highpass(hb))[0, 1]) < 0.3
    assert abs(np.corrcoef(_highpass(ha), _highpass(h0))[0, 1]) < 0.3
    # still tiles: the wrap-around step is no larger than the steps inside
    for h in (ha, hb):
        inside = np.abs(np.diff(h, axis=1)).max()
        assert np.abs(h[:, 0] - h[:, -1]).max() <= inside + 1e-6


def test_search_recovers_the_structure_of_a_rendered_reference(tmp_path):
    """A reference made with cracks and without spots: the search drops the spots and keeps the cracks."""
    truth = _config(tmp_path, cracks=0.6, spots=0.0)
    np.save(tmp_path / "ref.npy", np.asarray(texture_height(truth, SIZE), np.float64))
    cfg = _config(tmp_path, cracks=0.3, spots=0.3)
    lines = []
    result = search.search_structure(cfg, size=SIZE, steps=20, rounds=2, seconds=600, report=lines.append)
    assert result.dropped == ("spots",) and result.kept == ("cracks",)
    assert [o.kind for o in result.config.octaves] == ["2d", "2d", "cracks"]
    assert result.config.octave_names == ("", "", "cracks")
    assert result.tried >= 3 and len(lines) == result.rounds
    assert "kept cracks; dropped spots" in result.summary()


def test_search_without_layers_changes_nothing(tmp_path):
    cfg = _config(tmp_path)
    plain = dataclasses.replace(cfg, octaves=cfg.octaves[:2], octave_names=cfg.octave_names[:2])
    result = search.search_structure(plain)
    assert result.config is plain and result.tried == 0


def test_reference_pattern_of_a_fifo_is_one_error_not_a_hang(tmp_path):
    """The pattern's hash reads the reference through the one input seam (regular files only): a FIFO is
    refused at once instead of blocking the fit."""
    from asphaltfit._src.core.errors import UserError

    fifo = tmp_path / "ref.png"
    os.mkfifo(fifo)
    with pytest.raises(UserError, match="ref.png"):
        search.reference_pattern(_config(tmp_path, fit_extra='pattern = "reference"'), str(fifo))
