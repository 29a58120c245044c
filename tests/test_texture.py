"""The one pipeline (texture/pipeline.py) against an independent assembly of its parts, and its static rules."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxpr_tools import primitive_counts

from asphaltfit import simplex2, simplex3
from asphaltfit._src.config.document import load_config
from asphaltfit._src.texture.normals import normal_map
from asphaltfit._src.texture.pipeline import (
    TARGET_KINDS,
    TextureParams,
    raw_height,
    raw_height_tiled,
    target_images,
    texture_params,
    texture_spec,
)

ROOT = Path(__file__).resolve().parents[1]
SIZE = 64


@pytest.fixture(scope="module")
def cfg():
    return load_config(ROOT / "configs" / "asphalt.toml")


def _oracle_height(cfg, size: int) -> np.ndarray:
    """The pipeline assembled from the public noise functions, in float64 NumPy after the noise:
    sum_k a_k noise_k, min/max normalized, then the tone curve by np.interp."""
    raw = np.zeros((size, size))
    cols, rows = np.meshgrid(np.arange(size, dtype=np.float32), np.arange(size, dtype=np.float32))
    scale = cfg.size / size
    for o, (px, py) in zip(cfg.octaves, cfg.spec.periods, strict=True):
        f = np.float32(o.frequency * scale)
        ox, oy = (np.float32(v % q) if q else np.float32(v) for v, q in zip(o.offset, (px, py), strict=True))
        x, y = cols * f + ox, rows * f + oy
        p = (px, py) if px else None
        n = simplex2(x, y, period=p) if o.kind == "2d" else simplex3(x, y, np.float32(o.z), period=p)
        raw += o.amplitude * np.asarray(n, np.float64)
    h = (raw - raw.min()) / (raw.max() - raw.min())
    if cfg.tone:
        h = np.interp(h, np.linspace(0, 1, len(cfg.tone)), cfg.tone)
    return h


def test_height_target_equals_independent_assembly(cfg):
    got = np.asarray(target_images(texture_spec(cfg), texture_params(cfg), ("height",), SIZE)["height"])
    assert got.shape == (SIZE, SIZE) and got.dtype == np.float32
    assert np.max(np.abs(got - _oracle_height(cfg, SIZE))) < 2e-5


def test_normal_target_is_the_normal_map_of_the_height_target(cfg):
    spec, params = texture_spec(cfg), texture_params(cfg)
    out = target_images(spec, params, ("height", "normal"), SIZE)
    want = normal_map(out["height"], depth=cfg.depth, stencil=cfg.stencil, wrap=cfg.wrap)
    assert np.array_equal(np.asarray(out["normal"]), np.asarray(want))


def test_only_the_requested_kinds_are_computed(cfg):
    spec, params = texture_spec(cfg), texture_params(cfg)

    def counts(kinds):
        return primitive_counts(lambda p: target_images(spec, p, kinds, 32), params)

    height_only, with_normals = counts(("height",)), counts(("normal",))
    raw_only = primitive_counts(lambda p: raw_height(spec, p, 32), params)

    def roots(c):  # normal_map normalizes vectors; normalization and tone take no square root
        return c["sqrt"] + c["rsqrt"]

    assert roots(height_only) == roots(raw_only)  # only the noise's own (periodic 3D gradients)
    assert roots(with_normals) > roots(height_only)
    assert set(target_images(spec, params, ("height",), 16)) == {"height"}


def test_a_precomputed_basis_gives_the_same_images(cfg):
    from asphaltfit._src.texture.height import noise_basis

    spec, params = texture_spec(cfg), texture_params(cfg)
    basis = noise_basis(params.height, spec.height, SIZE)
    a = target_images(spec, params, ("normal",), SIZE)["normal"]
    b = target_images(spec, params, ("normal",), SIZE, basis=basis)["normal"]
    assert np.array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize(("tile", "size"), [(8, 48), (16, 40), (64, 64)])
def test_tiled_raw_height_joins_bit_for_bit(cfg, tile, size):
    spec, params = texture_spec(cfg), texture_params(cfg)
    whole = np.asarray(raw_height(spec, params, size))
    assert np.array_equal(raw_height_tiled(spec, params, size, tile=tile), whole)
    window = np.asarray(raw_height(spec, params, (5, 16), origin=(3, 8), width=size))
    assert np.array_equal(window, whole[3:8, 8:24])


def test_tiles_whose_width_is_not_a_multiple_of_8_differ_only_in_their_last_column(cfg):
    """XLA's CPU code computes the last columns of a row that does not fill an 8-wide vector with other
    instructions (measured: 1 float32 ulp, in the last column of a 7- or 15-wide tile only). Exports use
    tiles of 1024 and 256 pixels, so their tiles join bit for bit wherever the size is a multiple of 8."""
    spec, params = texture_spec(cfg), texture_params(cfg)
    whole = np.asarray(raw_height(spec, params, 30))
    tiled = raw_height_tiled(spec, params, 30, tile=7)
    differs = np.argwhere(tiled != whole)
    assert all(c % 7 == 6 for _, c in differs)  # the last column of a tile, nothing else
    assert np.max(np.abs(tiled - whole)) <= 2 * np.finfo(np.float32).eps * np.max(np.abs(whole))


def test_jit_and_vmap_agree_with_eager(cfg):
    spec, params = texture_spec(cfg), texture_params(cfg)

    def height(amplitude):
        p = params._replace(height=params.height._replace(amplitude=amplitude))
        return target_images(spec, p, ("height",), 32)["height"]

    amps = jnp.stack([params.height.amplitude * s for s in (1.0, 0.5)] + [params.height.amplitude[::-1]])
    eager = np.stack([np.asarray(height(a)) for a in amps])
    np.testing.assert_allclose(np.asarray(jax.jit(height)(amps[2])), eager[2], atol=1e-6)
    np.testing.assert_allclose(np.asarray(jax.vmap(height)(amps)), eager, atol=1e-6)
    np.testing.assert_allclose(eager[0], eager[1], atol=1e-6)  # normalization hides a common scale


def test_gradients_finite_at_zero_amplitudes_and_zero_depth(cfg):
    spec, params = texture_spec(cfg), texture_params(cfg)
    zero = TextureParams(
        params.height._replace(amplitude=jnp.zeros_like(params.height.amplitude)), params.tone, jnp.float32(0.0)
    )

    def loss(p):
        out = target_images(spec, p, ("height", "normal"), 16)
        return jnp.sum(out["height"] ** 2) + jnp.sum(out["normal"][..., :2] ** 2)

    value, grads = jax.value_and_grad(loss)(zero)
    assert np.isfinite(float(value))
    assert all(np.all(np.isfinite(np.asarray(g))) for g in jax.tree_util.tree_leaves(grads))


def test_unknown_kind_is_refused_before_computing(cfg):
    with pytest.raises(ValueError, match="unknown kinds"):
        target_images(texture_spec(cfg), texture_params(cfg), ("depth",), 16)
    assert set(TARGET_KINDS) >= {"height", "normal"}
