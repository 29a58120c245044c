"""Detail at the scan's own scale: configs/native.toml, fitted to a shipped 1K scan with its own settings and
exported at the scan's size, carries the scan's finest octave bands (issue 40's rows for the shipped scans).

The oracle is a float64 numpy re-derivation of the Hann-windowed octave-band power, written here from its
definition (nothing from asphaltfit.stats): ``w = hann(N) hann(N)^T`` (the symmetric numpy window), the
window-weighted mean removed, ``|FFT2(w x)|^2 / sum(w^2)``, mean over ``2^-(k+1) <= r < 2^-k`` cycles per
pixel, in dB. The bound is the issue's: each of the three finest bands within 3 dB of the scan's.
"""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from asphaltfit._src.cli import main as cli

SCANS = {
    "asphalt_02": "polyhaven_asphalt_02/asphalt_02_disp_1k.jpg",
    "asphalt_04": "polyhaven_asphalt_04/asphalt_04_disp_1k.jpg",
}
BANDS = ((0.25, 0.5), (0.125, 0.25), (0.0625, 0.125))  # cycles per pixel: the three finest octaves


def band_db(image: np.ndarray) -> np.ndarray:
    x = np.asarray(image, np.float64)
    n, m = x.shape
    w = np.outer(np.hanning(n), np.hanning(m))
    x = w * (x - np.sum(w * x) / np.sum(w))
    power = np.abs(np.fft.fft2(x)) ** 2 / np.sum(w**2)
    r = np.hypot(*np.meshgrid(np.fft.fftfreq(n), np.fft.fftfreq(m), indexing="ij"))
    return np.asarray([10 * np.log10(power[(r >= lo) & (r < hi)].mean()) for lo, hi in BANDS])


def _grey(path) -> np.ndarray:
    with Image.open(path) as im:
        a = np.asarray(im.convert("I;16") if im.mode == "I;16" else im.convert("L"), np.float64)
    return a / (65535.0 if a.max() > 255 else 255.0)


def test_band_db_of_white_noise_is_its_variance():
    """The oracle itself: white noise of variance s^2 has 10 log10(s^2) dB in every band."""
    rng = np.random.default_rng(0)
    got = band_db(rng.normal(0, 0.1, (512, 512)))
    assert np.abs(got - 10 * np.log10(0.01)).max() < 0.3


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SCANS))
def test_native_fit_carries_the_scans_finest_bands(references_dir, tmp_path, name, capsys):
    scan_path = references_dir / SCANS[name]
    out = tmp_path / name
    status = cli.main(["fit", "configs/native.toml", "--reference", str(scan_path), "--out", str(out), "--quiet"])
    assert status == 0, capsys.readouterr().err
    scan = _grey(scan_path)
    texture = _grey(out / "height.png")
    assert texture.shape == scan.shape  # the export is at the scan's own size
    diff = band_db(texture) - band_db(scan)
    assert np.abs(diff).max() <= 3.0, diff
