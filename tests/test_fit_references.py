"""With the CC0 scans present: fitting asphalt_02 and asphalt_04 beats the seed config on every statistic."""

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest

from asphaltfit._src import config as config_lib
from asphaltfit._src.fit import make_fit
from asphaltfit._src.references import reference_stats
from asphaltfit._src.stats import image_stats, stat_distance
from asphaltfit._src.texture import texture_height

ROOT = Path(__file__).resolve().parents[1]
SIZE = 256
NAMES = ("band_power_db", "quantiles", "slope_quantiles")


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
    from asphaltfit._src.images import resample

    seed_stats = image_stats(resample(np.asarray(hs), SIZE), kind="height", which=NAMES)
    before = {n: float(stat_distance(n, seed_stats[n], ref[n])) for n in NAMES}

    cfg = config_lib.load_config(ROOT / "configs" / "asphalt.toml")
    cfg = dataclasses.replace(cfg, fit=dataclasses.replace(cfg.fit, size=SIZE))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = make_fit(cfg, size=SIZE, steps=300, reference=path)
    state = fit.init()
    for _ in range(300):
        state, m = fit.step(state)
    after = {n: float(m[f"height.{n}"]) for n in NAMES}
    for n in NAMES:
        assert after[n] < 0.5 * before[n], (n, before, after)  # "well below": at most half the seed's
