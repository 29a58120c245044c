"""Fingerprint statistics at sizes they were not measured at: derived (``derive.py``) against the measured ones,
and measured on the scan a fingerprint records while it is at hand (``references.fingerprint_stats``)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

from asphaltfit._src.core.errors import UserError
from asphaltfit._src.references import derive as D
from asphaltfit._src.references import fingerprint as F
from asphaltfit._src.references import reference as R
from asphaltfit._src.stats import statistics as S

SHIPPED = Path(__file__).resolve().parents[1] / "references"
NAMES = [f"asphalt_{m}_{k}.json" for m in ("02", "04") for k in ("height", "normal", "photo")]

# The largest error of each rule at 512, derived from 256 and 1024, over the six shipped fingerprints (the
# derive.py table), in stat_distance units, rounded up to 2 significant digits: a change to a rule, a
# statistic or the fingerprints that makes a derivation worse shows here. Re-measure (the table's numbers)
# when the fingerprints are measured again; do not widen a bound to pass.
TOLERANCE_512 = {
    "band_power_db": 0.064,  # dB
    "hann_band_power_db": 0.062,
    "normal_band_power_db": 0.23,
    "pyramid_var_db": 0.27,
    "pyramid_skew": 0.093,
    "pyramid_kurt": 0.63,
    "quantiles": 0.0021,
    "level_histogram": 0.027,
    "slope_quantiles": 0.0022,
    "tilt_quantiles": 0.0031,  # radians
    "nx_quantiles": 0.0037,
    "ny_quantiles": 0.0020,
    "channel_quantiles": 0.0021,
    "chroma_quantiles": 0.00029,
    "hann_orientation_db": 0.063,  # heights: 0.062 (asphalt_02's anisotropy falls 3.8 -> 3.0 -> 2.4 dB); photos 0.040
}


def _table(fp: dict, sizes=None) -> dict[int, dict]:
    return {int(s): v for s, v in fp["stats"].items() if sizes is None or int(s) in sizes}


@pytest.mark.parametrize("name", NAMES)
def test_512_derived_from_256_and_1024_is_within_the_measured_error(name):
    fp = F.read_fingerprint(SHIPPED / name)
    measured = F.stats_at(fp, 512)
    derived = D.derive_stats(_table(fp, (256, 1024)), 512, tuple(measured))
    assert set(derived.refused) == {n for n in measured if n.startswith("ps_")}
    assert derived.sizes == (256, 1024)
    for stat, values in derived.stats.items():
        assert values.shape == measured[stat].shape, stat
        with jax.enable_x64():
            error = float(S.stat_distance(stat, jnp.asarray(values), jnp.asarray(measured[stat])))
        assert error <= TOLERANCE_512[stat], (stat, error)


def test_the_band_rule_is_the_spectrum_not_an_octave_shift():
    """Shifting the bands by one octave (cycles per pixel halve with the size) is what the spectrum rule
    improves on: at 512 it errs by 1.2 dB on asphalt_02's height, the rule by 0.06."""
    fp = F.read_fingerprint(SHIPPED / "asphalt_02_height.json")
    measured = F.stats_at(fp, 512)["band_power_db"]
    shifted = np.asarray(F.stats_at(fp, 1024)["band_power_db"][1:]) + 20 * np.log10(0.5)  # power scales as N^2
    shift_error = float(np.sqrt(np.mean((shifted - measured) ** 2)))
    rule = D.derive_stats(_table(fp, (256, 1024)), 512, ("band_power_db",)).stats["band_power_db"]
    assert shift_error > 1.0 and float(np.sqrt(np.mean((rule - measured) ** 2))) < 0.1 * shift_error


def test_the_spectrum_reproduces_its_band_means():
    fp = F.read_fingerprint(SHIPPED / "asphalt_04_height.json")
    for size in (256, 1024):
        target = F.stats_at(fp, size)["hann_band_power_db"]
        np.testing.assert_allclose(D._band_db(D._spectrum(target, size), size), target, atol=1e-5)
        same = D._resampled(D._spectrum(target, size), size, size)  # no resampling: the same spectrum
        np.testing.assert_allclose(D._band_db(same, size), target, atol=1e-5)


def test_white_noise_block_means_lose_the_box_response():
    """Oracle: white noise of variance 1 averaged over 2 x 2 blocks has variance 1/4 and the spectrum
    ``cos^2(pi fy) cos^2(pi fx) / 4`` summed over aliases; for white noise the aliases sum to exactly 1/4
    (cos^2 + sin^2), so every band at the half size holds 1/4: -6.02 dB."""
    flat = D._spectrum(np.zeros(6), 64)  # 0 dB in every band: the white spectrum
    np.testing.assert_allclose(flat[1:, :], 1.0, rtol=1e-6)
    half = D._band_db(D._resampled(flat, 64, 32), 32)
    np.testing.assert_allclose(half, 10 * np.log10(0.25), atol=1e-6)


def test_every_statistic_has_a_rule_or_is_refused_with_a_reason():
    fp = F.read_fingerprint(SHIPPED / "asphalt_02_photo.json")
    names = tuple(F.stats_at(fp, 512))
    derived = D.derive_stats(_table(fp), 300, names)
    assert set(derived.stats) | set(derived.refused) == set(names)
    assert all(why for why in derived.refused.values())
    assert D.derive_stats(_table(fp), 300, ("no_such",)).refused == {"no_such": "not a statistic"}
    with pytest.raises(ValueError, match="not strictly between"):
        D.derive_stats(_table(fp), 512, names)
    with pytest.raises(ValueError, match="not strictly between"):
        D.derive_stats(_table(fp), 2048, names)


# ------------------------------------------------------------------------------ the scan, when at hand
@pytest.fixture()
def scan(tmp_path) -> Path:
    rng = np.random.default_rng(7)
    smooth = np.cumsum(np.cumsum(rng.standard_normal((64, 64)), 0), 1)
    smooth = (smooth - smooth.min()) / (smooth.max() - smooth.min())
    path = tmp_path / "scans" / "scan.png"
    path.parent.mkdir()
    Image.fromarray(np.round(smooth * 255).astype(np.uint8)).save(path)
    return path


def _fingerprint(scan: Path, out: Path, *, image: bool = True) -> Path:
    F.write_fingerprint(out, F.fingerprint_from_image(scan, kind="height", sizes=(32, 64), image=image))
    return out


def test_the_scan_is_recorded_relative_to_the_file_and_read_back_absolute(scan, tmp_path):
    fp = F.fingerprint_from_image(scan, kind="height", sizes=(32,))
    assert fp["image"] == {"path": str(scan.resolve()), "sha256": F.file_sha256(scan)}
    (tmp_path / "fps").mkdir()
    F.write_fingerprint(tmp_path / "fps" / "fp.json", fp)
    assert json.loads((tmp_path / "fps" / "fp.json").read_text())["image"]["path"] == "../scans/scan.png"
    assert F.read_fingerprint(tmp_path / "fps" / "fp.json") == fp
    assert "image" not in F.fingerprint_from_image(scan, kind="height", sizes=(32,), image=False)


@pytest.mark.parametrize(
    "image, match",
    [
        ({"path": "a.png"}, "'image' must be an object"),
        ({"path": "", "sha256": "0" * 64}, "path must be a non-empty string"),
        ({"path": "a.png", "sha256": "XYZ"}, "sha256 must be 64 lowercase hex digits"),
    ],
)
def test_a_malformed_image_entry_is_refused(scan, tmp_path, image, match):
    fp = json.loads(json.dumps(F.fingerprint_from_image(scan, kind="height", sizes=(32,))))
    fp["image"] = image
    (tmp_path / "fp.json").write_text(json.dumps(fp))
    with pytest.raises(UserError, match=match):
        F.read_fingerprint(tmp_path / "fp.json")


def test_at_an_unmeasured_size_the_scan_at_hand_is_measured_as_an_image_reference_is(scan, tmp_path):
    path = _fingerprint(scan, tmp_path / "fp.json")
    names = ("band_power_db", "quantiles", "level_histogram")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # measured: nothing to warn about
        got = R.reference_stats(path, "height", 48, names)
    want = R.reference_stats(scan, "height", 48, names)
    for n in names:
        np.testing.assert_array_equal(got[n], want[n])


@pytest.mark.parametrize("change", ["moved", "edited", "not recorded"])
def test_without_the_scan_the_statistics_are_derived_and_the_warning_says_why(scan, tmp_path, change):
    path = _fingerprint(scan, tmp_path / "fp.json", image=change != "not recorded")
    if change == "moved":
        scan.rename(scan.with_name("elsewhere.png"))
    elif change == "edited":
        Image.fromarray(np.zeros((64, 64), np.uint8)).save(scan)
    with pytest.warns(UserWarning, match="derived from the measured sizes 32 and 64, not measured") as caught:
        stats = R.reference_stats(path, "height", 48, ("quantiles", "band_power_db"))
    why = {"moved": "is not at hand", "edited": "has changed since", "not recorded": "records no scan"}[change]
    assert len(caught) == 1 and why in str(caught[0].message)
    assert stats["band_power_db"].shape == (5,)  # floor(log2 48)


def test_what_cannot_be_derived_is_refused_naming_the_sizes(scan, tmp_path):
    path = _fingerprint(scan, tmp_path / "fp.json", image=False)
    for size, needle in ((16, "below the smallest"), (128, "above the largest")):
        with pytest.raises(UserError, match=f"no statistics at size {size}; this fingerprint has sizes 32, 64") as e:
            R.reference_stats(path, "height", size, ("quantiles",))
        assert needle in str(e.value)
    fp = F.read_fingerprint(SHIPPED / "asphalt_02_height.json")  # 256, 512, 1024: the ps_* groups exist
    ref = R.Reference(SHIPPED / "asphalt_02_height.json", "height", fingerprint=fp)
    with pytest.raises(UserError, match="ps_magnitude_autocorr cannot be derived") as e:
        R.fingerprint_stats(ref, 300, ("quantiles", "ps_magnitude_autocorr"))
    assert "sizes 256, 512, 1024" in str(e.value) and "--sizes 256,300,512,1024" in str(e.value)


def test_a_pyramid_statistic_at_a_size_the_pyramid_cannot_split_is_one_line(scan):
    """The steerable pyramid halves the image 4 times: measuring ps_* at 136 px (>= 128, not a multiple of
    16) is refused in one line naming both conditions, not a ValueError from inside the pyramid."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the 64 px scan is upsampled
        with pytest.raises(UserError, match=r"ps_magnitude_autocorr needs a size of at least 128 and a multiple of 16"):
            R.reference_stats(scan, "height", 136, ("quantiles", "ps_magnitude_autocorr"))
        assert set(R.reference_stats(scan, "height", 144, ("quantiles", "ps_magnitude_autocorr"))) == {
            "quantiles",
            "ps_magnitude_autocorr",
        }


def test_stats_records_the_scan_unless_told_not_to(scan, tmp_path, capsys):
    from asphaltfit._src.cli import main as cli

    for flag, recorded in (((), True), (("--no-image",), False)):
        out = tmp_path / f"fp{recorded}.json"
        assert (
            cli.main(["stats", str(scan), "--kind", "height", "--sizes", "32", "--quiet", "--out", str(out), *flag])
            == 0
        )
        entry = json.loads(out.read_text()).get("image")
        assert (entry == {"path": "scans/scan.png", "sha256": F.file_sha256(scan)}) if recorded else entry is None
    capsys.readouterr()
