"""The held-out judge (benchmarks/judge.py) on analytic images: discs of known radius (both shape
methods agree on their count and area), one straight crack of known width (width, length and
straightness recovered by both), and the fine-detail correlation and tilt on images whose answer is
known."""

import numpy as np
import pytest

pytest.importorskip("skimage")
pytest.importorskip("pyrtools")
pytest.importorskip("scipy")

from benchmarks import judge as J  # noqa: E402

N = 512


def _discs(radius=8, step=96, noise=0.002, seed=0):
    yy, xx = np.mgrid[:N, :N]
    h = np.full((N, N), 0.4)
    centres = [(64 + step * i, 64 + step * j) for i in range(5) for j in range(5)]
    for cy, cx in centres:
        h[(yy - cy) ** 2 + (xx - cx) ** 2 <= radius * radius] = 0.8
    return h + np.random.default_rng(seed).normal(0, noise, h.shape), len(centres)


def _crack(width=5, noise=0.002, seed=1):
    h = np.full((N, N), 0.6)
    h[:, 250 : 250 + width] = 0.1
    return h + np.random.default_rng(seed).normal(0, noise, h.shape)


def test_discs_both_methods_agree_on_count_and_area():
    h, count = _discs()
    s = J.shape_stats(h)
    expected_density = count * J.PER_AREA / h.size
    assert s["plate_density_cc"] == pytest.approx(expected_density, rel=1e-6)
    assert s["plate_density_ws"] == pytest.approx(expected_density, rel=1e-6)
    true_area = np.pi * 8**2
    for k in ("plate_area_cc", "plate_area_ws"):  # a pixel of rim from the smoothing: within 1.5x
        assert true_area <= s[k] <= 1.5 * true_area, (k, s[k])
    assert s["plate_area_cc"] == pytest.approx(s["plate_area_ws"], rel=0.15)
    assert np.isnan(s["crack_width_cc"]) and np.isnan(s["crack_width_ws"])  # discs are no cracks


def test_straight_crack_width_length_straightness():
    h = _crack(width=5)
    s = J.shape_stats(h)
    for m in ("cc", "ws"):
        assert s[f"crack_width_{m}"] == pytest.approx(5.0, rel=0.1)
        assert s[f"crack_length_{m}"] == pytest.approx(N * J.PER_AREA / h.size, rel=0.05)
        assert s[f"crack_straightness_{m}"] > 0.95


def test_amplitude_free():
    h, _ = _discs()
    a, b = J.shape_stats(h), J.shape_stats(0.1 + 0.5 * h)
    assert J.shape_distance(a, b) < 1e-6


def test_fine_correlation_same_and_independent():
    rng = np.random.default_rng(3)
    a, b = rng.random((256, 256)), rng.random((256, 256))
    assert J.fine_correlation(a, a) == pytest.approx(1.0)
    assert abs(J.fine_correlation(a, b)) < 0.05


def test_tilt_of_flat_and_tilted_normals():
    flat = np.zeros((64, 64, 3))
    flat[..., :2], flat[..., 2] = 0.5, 1.0
    t = np.radians(30.0)
    tilted = np.zeros((64, 64, 3))
    tilted[..., 0], tilted[..., 1], tilted[..., 2] = (np.sin(t) + 1) / 2, 0.5, (np.cos(t) + 1) / 2
    r = J.tilt_compare(tilted, flat)
    assert r["tilt_mean_cand"] == pytest.approx(30.0, abs=0.5)
    assert r["tilt_w1_deg"] == pytest.approx(30.0, abs=0.5)


def test_fine_bands_of_the_scan_itself_are_zero():
    h, _ = _discs()
    assert all(abs(v) < 1e-9 for v in J.fine_band_db(h, h).values())


def test_heldout_manifest_records_provenance_and_licence():
    from benchmarks import heldout

    entries = heldout.manifest()
    assert len({e["set"] for e in entries if e["kind"] == "height"}) >= 3
    assert len({e["set"] for e in entries if e["kind"] == "photo"}) >= 3
    for e in entries:
        assert e["licence"] == "CC0-1.0"
        assert e["kind"] in ("height", "normal", "photo")
        assert len(e["commit"]) == 40 and len(e["sha256"]) == 64
        assert e["material"] not in ("asphalt_02", "asphalt_04")  # the shipped training references
        for k in ("source_repo", "path", "author", "pixels", "looks"):
            assert e[k]
