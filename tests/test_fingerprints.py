"""Fingerprints: the shipped JSONs are what the scans measure; reading validates everything."""

from __future__ import annotations

import base64
import importlib.util
import io
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from asphaltfit._src.core.errors import UserError
from asphaltfit._src.references import fingerprint as F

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
    # statistics ~35 KB (Portilla-Simoncelli groups), the thumbnail; a photo's add its colour statistics
    # (channel and chroma quantiles, 5 x 64 numbers per size) and an RGB thumbnail of noisy asphalt
    assert (SHIPPED / name).stat().st_size < (100_000 if "photo" in name else 80_000)
    thumb = F.fingerprint_thumbnail(fp)
    assert thumb.dtype == np.uint8 and thumb.shape == ((128, 128) if "height" in name else (128, 128, 3))


def test_no_scan_is_shipped():
    """Only statistics and 128-pixel thumbnails ship: the CC0 scans stay in ../shared/references."""
    assert set(NAMES) <= {p.name for p in SHIPPED.iterdir()}
    assert all(p.suffix == ".json" for p in SHIPPED.iterdir())


@pytest.mark.slow
def test_shipped_fingerprints_match_the_scans(references_dir):
    """Recomputes every shipped statistic at 512 px (the fit's default size) from the CC0 scans (the
    script's own provenance table). The other sizes come from the same script run; test_derive ties them to
    these (512 derived from 256 and 1024 within each rule's measured error), so each size is not measured
    again here: at 1024 the compilation and the pyramid cost 45 s of the suite's budget."""
    for image, kind, provenance, out_name in _script().jobs(references_dir):
        shipped = F.read_fingerprint(SHIPPED / out_name)
        assert shipped["kind"] == kind and shipped["source"] == provenance["source"]
        picture = F.read_image(image, kind=kind, rgb=kind == "photo")  # a photo's colour statistics need RGB
        for size in (512,):
            fresh = F.measure(picture, kind, size)
            stored = F.stats_at(shipped, size)
            assert sorted(fresh) == sorted(stored)
            for stat, values in fresh.items():
                np.testing.assert_allclose(
                    stored[stat], values, rtol=RTOL, atol=ATOL, err_msg=f"{out_name} {size} {stat}"
                )


def _block_mean(a: np.ndarray, side: int) -> np.ndarray:
    """Area downsampling of a square [N, N, ...] array by whole blocks, in float64 (the oracle)."""
    n = a.shape[0] // side
    return a.astype(np.float64).reshape(side, n, side, n, *a.shape[2:]).mean(axis=(1, 3))


def _srgb_decode(c):
    return np.where(c <= 0.04045, c / 12.92, ((np.maximum(c, 0.04045) + 0.055) / 1.055) ** 2.4)


def _srgb_encode(v):
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.maximum(v, 0.0031308) ** (1 / 2.4) - 0.055)


def _expected_thumbnail(path: Path, kind: str, side: int) -> np.ndarray:
    """The thumbnail of a square image re-derived from its 8-bit codes with NumPy alone (fingerprint
    module docstring): block means of grey levels, of unit normal vectors (renormalized), of linear
    RGB."""
    with Image.open(path) as im:
        codes = np.asarray(im.convert("L" if kind == "height" else "RGB"), dtype=np.float64) / 255
    if kind == "height":
        levels = _block_mean(codes, side)
    elif kind == "normal":
        n = 2 * codes - 1
        n = _block_mean(n / np.linalg.norm(n, axis=-1, keepdims=True), side)
        levels = (n / np.linalg.norm(n, axis=-1, keepdims=True) + 1) / 2
    else:
        levels = _srgb_encode(np.clip(_block_mean(_srgb_decode(codes), side), 0, 1))
    return np.round(levels * 255)


def test_shipped_thumbnails_are_the_scans_downsampled(references_dir):
    """Each shipped thumbnail is its scan area-downsampled to 128 pixels, within one 8-bit level."""
    for image, kind, _, out_name in _script().jobs(references_dir):
        thumb = F.fingerprint_thumbnail(F.read_fingerprint(SHIPPED / out_name))
        assert np.max(np.abs(thumb - _expected_thumbnail(image, kind, 128))) <= 1, out_name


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


@pytest.mark.parametrize("kind", ["height", "normal", "photo"])
def test_thumbnail_round_trip(tmp_path, kind):
    """Written, read back and decoded, the thumbnail is the image area-downsampled (within 1 level)."""
    rng = np.random.default_rng(1)
    path = tmp_path / "scan.png"
    if kind == "height":
        Image.fromarray(rng.integers(0, 256, (64, 64), dtype=np.uint8)).save(path)
    else:  # colours with z > 0 for a normal map, any for a photo
        low = (0, 0, 150) if kind == "normal" else (0, 0, 0)
        Image.fromarray(rng.integers(low, 256, (64, 64, 3), dtype=np.uint8)).save(path)
    fp = F.fingerprint_from_image(path, kind=kind, sizes=(32,), thumbnail=16)
    F.write_fingerprint(tmp_path / "fp.json", fp)
    thumb = F.fingerprint_thumbnail(F.read_fingerprint(tmp_path / "fp.json"))
    assert fp["thumbnail"]["size"] == [16, 16] and thumb.dtype == np.uint8
    assert thumb.shape == ((16, 16) if kind == "height" else (16, 16, 3))
    assert np.max(np.abs(thumb - _expected_thumbnail(path, kind, 16))) <= 1


def test_thumbnail_is_never_larger_than_the_image(small_fp, tmp_path):
    assert small_fp["thumbnail"]["size"] == [48, 48]  # a 64 x 48 image: its centred 48-pixel square
    assert F.fingerprint_thumbnail(small_fp).shape == (48, 48)
    Image.new("L", (32, 32)).save(tmp_path / "s.png")
    assert "thumbnail" not in F.fingerprint_from_image(tmp_path / "s.png", kind="height", sizes=(32,), thumbnail=None)
    with pytest.raises(ValueError, match="thumbnail must be"):
        F.fingerprint_from_image(tmp_path / "s.png", kind="height", sizes=(32,), thumbnail=0)


def test_old_fingerprint_without_thumbnail_loads(tmp_path, small_fp):
    old = _broken(small_fp, lambda fp: fp.pop("thumbnail"))
    (tmp_path / "old.json").write_text(json.dumps(old))
    fp = F.read_fingerprint(tmp_path / "old.json")
    assert "thumbnail" not in fp and F.fingerprint_thumbnail(fp) is None
    assert F.stats_at(fp, 32)["quantiles"].shape == (64,)


def _png(array: np.ndarray) -> str:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode()


@pytest.mark.parametrize(
    "thumbnail, match",
    [
        ({"size": [48, 48], "png": "not base64 at all!"}, "'thumbnail' png is not valid base64"),
        ({"size": [48, 48], "png": base64.b64encode(b"GIF89a, not a PNG").decode()}, "not a readable PNG"),
        ({"size": [4, 4], "png": _png(np.full((4, 4), 9, np.uint8))[:60]}, "not a readable PNG"),
        ({"size": [4, 4], "png": _png(np.zeros((4, 4, 3), np.uint8))}, "4x4 RGB image, but a height thumbnail"),
        ({"size": [8, 4], "png": _png(np.zeros((4, 4), np.uint8))}, "4x4 L image, but"),
        ({"size": [48], "png": ""}, "'thumbnail' size must be"),
        ({"size": [48, 48], "png": 7}, "must be a base64 string"),
        ("iVBORw0KGgo=", "'thumbnail' must be an object"),
    ],
)
def test_corrupt_thumbnail_is_a_clear_error(tmp_path, small_fp, thumbnail, match):
    broken = _broken(small_fp, lambda fp: fp.update(thumbnail=thumbnail))
    (tmp_path / "fp.json").write_text(json.dumps(broken))
    with pytest.raises(UserError, match=match) as info:
        F.read_fingerprint(tmp_path / "fp.json")
    assert str(info.value).startswith(str(tmp_path / "fp.json") + ": ")
    with pytest.raises(ValueError, match=match):
        F.write_fingerprint(tmp_path / "out.json", broken)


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
        # 136 >= 128 but not a multiple of 16: the pyramid cannot halve it 4 times (it used to raise inside)
        (lambda fp: fp["stats"].update({"136": {"ps_band_energy_db": [0.0] * 18}}), "height statistic at size 136"),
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


def test_a_reader_at_one_stored_size_checks_the_lengths_there(tmp_path, small_fp):
    """A fit at 32 checks the lengths stored at 32 (each costs a trace), not at 16; a size the file lacks
    checks every size (a derivation reads them all)."""
    (tmp_path / "fp.json").write_text(json.dumps(_broken(small_fp, lambda fp: fp["stats"]["16"]["quantiles"].pop())))
    F.read_fingerprint(tmp_path / "fp.json", sizes=(32,))
    for sizes in (None, (16,), (24,)):
        with pytest.raises(UserError, match=r"stats\['16'\]\['quantiles'\] has 63 values, expected 64"):
            F.read_fingerprint(tmp_path / "fp.json", sizes=sizes)


def test_nan_and_missing_file(tmp_path, small_fp):
    text = json.dumps(small_fp).replace(str(small_fp["stats"]["32"]["quantiles"][0]), "NaN", 1)
    (tmp_path / "nan.json").write_text(text)
    with pytest.raises(UserError, match="NaN is not a finite number"):
        F.read_fingerprint(tmp_path / "nan.json")
    with pytest.raises(UserError, match="not found"):
        F.read_fingerprint(tmp_path / "nope.json")
    with pytest.raises(ValueError):
        F.write_fingerprint(tmp_path / "x.json", _broken(small_fp, lambda fp: fp.update(tile_size_m=float("nan"))))
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00")  # a UTF-16 byte-order mark
    with pytest.raises(UserError, match="is UTF-16 text"):
        F.read_fingerprint(tmp_path / "bin.json")
