"""Large exports render their scene from the finest mip level it reads, never the full float texture."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from asphaltfit._src.config.document import load_config
from asphaltfit._src.export import textures as export
from asphaltfit._src.texture import scene as S
from asphaltfit._src.texture.normals import decode_normals
from asphaltfit._src.texture.pipeline import texture_render

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "asphalt.toml"


def _normal_rgb(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (n, n, 3), dtype=np.uint8)
    rgb[..., 2] = rng.integers(128, 256, (n, n), dtype=np.uint8)  # pointing out of the surface
    return rgb


@pytest.mark.parametrize("mip_levels", [None, 6])
def test_render_from_the_finest_read_level_equals_the_full_texture_render(mip_levels):
    """The default road scene at 1024² reads mip level 1 and finer levels get zero weight: rendering
    from level 1 (built band by band) gives the full render (measured 1e-6: float32 rounding of the
    level of detail), with and without a cap on the pyramid's levels."""
    cfg = load_config(CONFIG)
    cfg = dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, mip_levels=mip_levels))
    rgb = _normal_rgb(1024)
    level = S.finest_mip_level(cfg.scene, rgb.shape[:2])
    assert level == 1
    full = np.asarray(texture_render(cfg, decode_normals(jnp.asarray(rgb), bits=8)))
    coarse = export._decoded_level(rgb, level, "opengl", band_texels=1024 * 96)  # 11 bands, the last short
    assert coarse.shape == (512, 512, 3)
    small = np.asarray(texture_render(dataclasses.replace(cfg, scene=S.coarser_scene(cfg.scene, level)), coarse))
    np.testing.assert_allclose(small, full, atol=1e-5)


def test_finest_level_grows_with_the_texture_and_is_zero_without_mipmaps():
    cfg = load_config(CONFIG)
    levels = [S.finest_mip_level(cfg.scene, (n, n)) for n in (256, 1024, 2048, 16384)]
    assert levels == sorted(levels) and levels[0] == 0 and levels[-1] - levels[1] == 4  # one per doubling
    no_mip = dataclasses.replace(cfg.scene, effects=tuple(e for e in cfg.scene.effects if e != "mipmap"))
    assert S.finest_mip_level(no_mip, (16384, 16384)) == 0
    capped = dataclasses.replace(cfg.scene, mip_levels=3)
    assert S.finest_mip_level(capped, (16384, 16384)) == 2  # the coarsest level of a 3-level pyramid
