"""Fingerprints: the shipped JSONs are what the scans measure; reading validates everything."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from asphaltfit._src import fingerprint as F
from asphaltfit._src.errors import UserError

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "references"
NAMES = [f"asphalt_{m}_{k}.json" for m in ("02", "04") for k in ("height", "normal", "photo")]
# Rounding to 6 significant digits moves a value by at most 5e-6 of itself; the float64
# recomputation itself agrees to ~1e-12, which the atol covers for values near 0.
RTOL, ATOL = 5e-6, 1e-10


def _script():
    spec = importlib.util.spec_from_file_location("make_fingerprints", ROOT / "scripts" / "make_fingerprints.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", NAMES)
def test_shipped_fingerprints_are_valid_and_small(name):
    fp = F.read_fingerprint(SHIPPED / name)
    assert fp["licence"] == "CC0 1.0"
    assert fp["image_size"] == [1024, 1024]
    assert fp["tile_size_m"] == (3.0 if "_02_" in name else 4.04)
    assert "Poly Haven" in fp["source"] and fp["author"]
    assert sorted(fp["stats"], key=int) == ["256", "512", "1024"]
    assert (SHIPPED / name).stat().st_size < 16_000


def test_no_scan_is_shipped():
    """Only statistics ship: the CC0 scans stay in ../shared/references."""
    assert set(NAMES) <= {p.name for p in SHIPPED.iterdir()}
    assert all(p.suffix == ".json" for p in SHIPPED.iterdir())


def test_shipped_fingerprints_match_the_scans(references_dir):
    """Recomputes every shipped statistic from the CC0 scans (the script's own provenance table)."""
    for image, kind, provenance, out_name in _script().jobs(references_dir):
        shipped = F.read_fingerprint(SHIPPED / out_name)
        assert shipped["kind"] == kind and shipped["source"] == provenance["source"]
        picture = F.read_image(image, kind=kind)
        for size in (256, 512, 1024):
            fresh = F.measure(picture, kind, size)
            stored = F.stats_at(shipped, size)
            assert sorted(fresh) == sorted(stored)
            for stat, values in fresh.items():
                np.testing.assert_allclose(
                    stored[stat], values, rtol=RTOL, atol=ATOL, err_msg=f"{out_name} {size} {stat}"
                )


# ------------------------------------------------------------------------------- round trip, errors
@pytest.fixture(scope="module")
def small_fp(tmp_path_factory):
    rng = np.random.default_rng(0)
    path = tmp_path_factory.mktemp("fp") / "h.png"
    Image.fromarray(rng.integers(0, 256, (64, 48), dtype=np.uint8)).save(path)
    return F.fingerprint_from_image(
        path, kind="height", sizes=(32, 16), provenance={"licence": "CC0 1.0", "tile_size_m": 1.5}
    )


def test_fingerprint_from_image_and_round_trip(small_fp, tmp_path):
    assert small_fp["image_size"] == [64, 48] and small_fp["source"] == "h.png"
    assert small_fp["author"] == "unknown" and small_fp["tile_size_m"] == 1.5
    assert list(small_fp["stats"]) == ["16", "32"]
    F.write_fingerprint(tmp_path / "fp.json", small_fp)
    again = F.read_fingerprint(tmp_path / "fp.json")
    assert again == small_fp
    at = F.stats_at(again, 32)
    assert at["band_power_db"].shape == (5,) and at["quantiles"].dtype == np.float64
    assert all(float(f"{v:.6g}") == v for values in at.values() for v in values)  # rounded


def test_stats_at_names_the_sizes(small_fp):
    with pytest.raises(UserError, match="no statistics at size 512; this fingerprint has sizes 16, 32"):
        F.stats_at(small_fp, 512)
    with pytest.raises(UserError, match=r"^ref\.json: no statistics at size 8;"):
        F.stats_at(small_fp, 8, where="ref.json")


def test_sizes_larger_than_the_image_are_refused(tmp_path):
    Image.new("L", (32, 32)).save(tmp_path / "s.png")
    with pytest.raises(UserError, match="no upsampling"):
        F.fingerprint_from_image(tmp_path / "s.png", kind="height", sizes=(64,))


def _broken(small_fp, change):
    fp = json.loads(json.dumps(small_fp))
    change(fp)
    return fp


@pytest.mark.parametrize(
    "text, match",
    [
        ("", "not valid fingerprint JSON"),
        ("{not json", "not valid fingerprint JSON"),
        ("[1, 2]", "expected a JSON object"),
        ('{"format": "something-else", "version": 1}', "not an asphaltfit fingerprint"),
        ('{"format": "asphaltfit-fingerprint", "version": 7}', "unknown fingerprint version 7"),
    ],
)
def test_read_rejects_foreign_and_corrupt_files(tmp_path, text, match):
    (tmp_path / "fp.json").write_text(text)
    with pytest.raises(UserError, match=match) as info:
        F.read_fingerprint(tmp_path / "fp.json")
    assert str(info.value).startswith(str(tmp_path / "fp.json") + ": ")


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda fp: fp.pop("licence"), "missing key 'licence'"),
        (lambda fp: fp.update(colour="red"), "unknown key 'colour'"),
        (lambda fp: fp.update(kind="depth"), "kind 'depth'"),
        (lambda fp: fp.update(image_size=[64]), "image_size"),
        (lambda fp: fp["stats"]["32"]["quantiles"].pop(), "has 63 values, expected 64"),
        (lambda fp: fp["stats"]["32"].update(tilt_quantiles=[0.0] * 64), "not a height statistic"),
        (lambda fp: fp["stats"]["32"]["quantiles"].__setitem__(0, "x"), "list of finite numbers"),
        (lambda fp: fp["stats"].update({"abc": {}}), "not a positive integer"),
    ],
)
def test_read_rejects_malformed_fingerprints(tmp_path, small_fp, change, match):
    (tmp_path / "fp.json").write_text(json.dumps(_broken(small_fp, change)))
    with pytest.raises(UserError, match=match):
        F.read_fingerprint(tmp_path / "fp.json")
    with pytest.raises(ValueError, match=match):
        F.write_fingerprint(tmp_path / "out.json", _broken(small_fp, change))


def test_nan_and_missing_file(tmp_path, small_fp):
    text = json.dumps(small_fp).replace(str(small_fp["stats"]["32"]["quantiles"][0]), "NaN", 1)
    (tmp_path / "nan.json").write_text(text)
    with pytest.raises(UserError, match="NaN is not a finite number"):
        F.read_fingerprint(tmp_path / "nan.json")
    with pytest.raises(UserError, match="not found"):
        F.read_fingerprint(tmp_path / "nope.json")
    with pytest.raises(ValueError):
        F.write_fingerprint(tmp_path / "x.json", _broken(small_fp, lambda fp: fp.update(tile_size_m=float("nan"))))
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(UserError, match="cannot read"):
        F.read_fingerprint(tmp_path / "bin.json")
