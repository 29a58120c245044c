"""With the CC0 scans present: fitting the default config (structured.toml, what `make demo` fits) to
asphalt_02 and asphalt_04 beats the seed config on every statistic,
and the fitted texture looks like the scan where posterization and outliers showed: the most common 8-bit
level holds at most 1.5 times the scan's share, and the pixel kurtosis is within 20% of the scan's
(both measured here with NumPy on the 8-bit images, not with asphaltfit's statistics)."""

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest

from asphaltfit._src.config import document as config_lib
from asphaltfit._src.fit.step import make_fit
from asphaltfit._src.references.reference import reference_stats
from asphaltfit._src.stats.statistics import image_stats, stat_distance
from asphaltfit._src.texture.pipeline import texture_height

ROOT = Path(__file__).resolve().parents[1]
SIZE = 256
NAMES = ("hann_band_power_db", "quantiles", "slope_quantiles")


@pytest.mark.slow
@pytest.mark.parametrize(
    "scan", ["polyhaven_asphalt_02/asphalt_02_disp_1k.jpg", "polyhaven_asphalt_04/asphalt_04_disp_1k.jpg"]
)
def test_fit_to_real_scan_beats_seed_on_every_statistic(references_dir, scan):
    path = str(references_dir / scan)
    ref = reference_stats(path, "height", SIZE, NAMES)  # the image itself, area-resampled to 256
    seed = config_lib.load_config(ROOT / "configs" / "seed.toml")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # seed's finest octave aliases at 256 px; that is part of "before"
        hs = texture_height(seed, seed.size)
    from asphaltfit._src.io.images import resample

    seed_stats = image_stats(resample(np.asarray(hs), SIZE), kind="height", which=NAMES)
    before = {n: float(stat_distance(n, seed_stats[n], ref[n])) for n in NAMES}

    cfg = config_lib.load_config(ROOT / "configs" / "structured.toml")
    cfg = dataclasses.replace(cfg, fit=dataclasses.replace(cfg.fit, size=SIZE))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = make_fit(cfg, size=SIZE, reference=path)
    state = fit.init()
    for _ in range(cfg.fit.steps):
        state, m = fit.step(state)
    after = {n: float(m[f"height.{n}"]) for n in NAMES}
    for n in NAMES:
        assert after[n] < 0.5 * before[n], (n, before, after)  # "well below": at most half the seed's

    from asphaltfit._src.fit.fit_loop import fitted_config
    from asphaltfit._src.io.images import read_image

    fitted = np.asarray(texture_height(fitted_config(cfg, fit.decode(state.params)), SIZE), np.float64)
    scan_image = resample(read_image(path, kind="height"), SIZE).astype(np.float64)
    ours, theirs = _marginals(fitted), _marginals(scan_image)
    assert ours["mode_share"] <= 1.5 * theirs["mode_share"], (ours, theirs)
    assert abs(ours["kurtosis"] / theirs["kurtosis"] - 1) <= 0.2, (ours, theirs)


def _marginals(h: np.ndarray) -> dict[str, float]:
    """The share of the most common 8-bit level and the pixel kurtosis (Gaussian: 3) of a [0, 1] height."""
    levels = np.round(np.clip(h, 0, 1) * 255).astype(int)
    c = h - h.mean()
    return {
        "mode_share": float(np.bincount(levels.ravel(), minlength=256).max() / levels.size),
        "kurtosis": float((c**4).mean() / (c**2).mean() ** 2),
    }
