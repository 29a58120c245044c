"""stats/statistics.py against independent float64 NumPy re-derivations, analytic cases, jit/vmap variants and
gradients at degenerate inputs."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import DTYPES, HYP, finite, precision
from hypothesis import given
from hypothesis import strategies as st
from jax.test_util import check_grads

from asphaltfit._src.stats import statistics as S
from asphaltfit._src.texture.normals import normal_map

# Every statistic but the Portilla-Simoncelli groups, which need 128 pixels and are checked against
# pyrtools in test_pyramid.py. For heights, also but hann_orientation_db: it needs 32 pixels where the
# height cases here go down to 16, and is the function the photo cases test (on their luminance);
# test_height_orientation_is_measured_as_on_a_photo checks a height reaches it.
ALL = {
    kind: tuple(n for n in names if not n.startswith("ps_") and not (kind == "height" and n == "hann_orientation_db"))
    for kind, names in S.AVAILABLE_STATS.items()
}

# Per-dtype tolerances for a comparison with the float64 NumPy oracle: (rtol, atol in the stat's
# units).
TOL = {
    np.float32: dict(db=2e-3, value=2e-6, moment=2e-4),
    np.float64: dict(db=1e-9, value=1e-12, moment=1e-9),
}


# ---------------------------------------------------------------------------- float64 NumPy oracles
def ref_band_power_db(h, window=False):
    """np.fft.fft2 on the full plane, float radii, masks from the band definition."""
    h = np.asarray(h, np.float64)
    height, width = h.shape
    x = h - h.mean()
    w = np.ones_like(x)
    if window:
        w = np.outer(np.hanning(height + 1)[:-1], np.hanning(width + 1)[:-1])  # periodic Hann
    power = np.abs(np.fft.fft2(w * x)) ** 2 / np.sum(w**2)
    iy = np.rint(np.fft.fftfreq(height) * height)[:, None]
    jx = np.rint(np.fft.fftfreq(width) * width)[None, :]
    r = np.sqrt((iy / height) ** 2 + (jx / width) ** 2)
    k_count = int(np.floor(np.log2(min(height, width))))  # the lowest band 1/N <= r < 2/N included
    out = []
    for k in range(k_count):
        mask = (r >= 2.0 ** -(k + 1)) & (r < 2.0**-k)
        out.append(10 * np.log10(power[mask].mean() + 1e-12))
    return np.array(out)


def ref_quantiles(x, count=64):
    return np.quantile(np.asarray(x, np.float64).ravel(), (np.arange(count) + 0.5) / count, method="hazen")


def ref_slope(h):
    h = np.asarray(h, np.float64)
    gx = (np.roll(h, -1, 1) - np.roll(h, 1, 1)) / 2
    gy = (np.roll(h, -1, 0) - np.roll(h, 1, 0)) / 2
    return np.hypot(gx, gy)


def ref_pyramid(h):
    h = np.asarray(h, np.float64)
    taps = np.array([1, 4, 6, 4, 1]) / 16

    def blur(a):
        for axis in (0, 1):
            a = sum(t * np.roll(a, s, axis) for t, s in zip(taps, (2, 1, 0, -1, -2), strict=True))
        return a

    var, skew, kurt = [], [], []
    for _ in range(int(np.floor(np.log2(min(h.shape)))) - 3):
        b = blur(h)
        c = (h - b) - (h - b).mean()
        m2, m3, m4 = (c**2).mean(), (c**3).mean(), (c**4).mean()
        var.append(10 * np.log10(m2 + 1e-12))
        skew.append(m3 / (m2 + 1e-12) ** 1.5)
        kurt.append(m4 / (m2 + 1e-12) ** 2)
        h = b[::2, ::2]
    return np.array(var), np.array(skew), np.array(kurt)


def ref_level_histogram(x, levels=256):
    """Linear binning at the levels j / (levels - 1), float64, written from the definition."""
    t = np.clip(np.asarray(x, np.float64).ravel(), 0, 1) * (levels - 1)
    i = np.minimum(np.floor(t).astype(int), levels - 2)
    frac = t - i
    out = np.zeros(levels)
    np.add.at(out, i, 1 - frac)
    np.add.at(out, i + 1, frac)
    return out / t.size


def ref_stats(image, kind, window=False):
    image = np.asarray(image, np.float64)
    if kind == "normal":
        nx, ny, nz = image[..., 0], image[..., 1], image[..., 2]
        bx = 10 ** (ref_band_power_db(nx, window) / 10) - 1e-12
        by = 10 ** (ref_band_power_db(ny, window) / 10) - 1e-12
        return {
            "normal_band_power_db": 10 * np.log10((bx + by) / 2 + 1e-12),
            "tilt_quantiles": ref_quantiles(np.arctan2(np.hypot(nx, ny), nz)),
            "nx_quantiles": ref_quantiles(nx),
            "ny_quantiles": ref_quantiles(ny),
        }
    var, skew, kurt = ref_pyramid(image)
    return {
        "band_power_db": ref_band_power_db(image, window),
        "hann_band_power_db": ref_band_power_db(image, True),
        "quantiles": ref_quantiles(image),
        "level_histogram": ref_level_histogram(image),
        "slope_quantiles": ref_quantiles(ref_slope(image)),
        "pyramid_var_db": var,
        "pyramid_skew": skew,
        "pyramid_kurt": kurt,
    }


def assert_matches_reference(got, want, dtype):
    tol = TOL[dtype]
    for name, value in got.items():
        value = np.asarray(value)
        assert value.dtype == dtype, name
        if name.endswith("_db"):
            np.testing.assert_allclose(value, want[name], rtol=0, atol=tol["db"], err_msg=name)
        elif name.endswith("quantiles") or name == "level_histogram":
            np.testing.assert_allclose(value, want[name], rtol=tol["value"], atol=tol["value"], err_msg=name)
        else:  # skew and kurt: float32 roundoff in m3, m4 relative to m2^1.5, m2^2
            np.testing.assert_allclose(value, want[name], rtol=tol["moment"], atol=tol["moment"], err_msg=name)


# -------------------------------------------------------------------------------------- test images
def smooth_random(rng, shape, dtype=np.float32):
    """A correlated random field in [0, 1] (like a height map: not white)."""
    white = rng.standard_normal(shape)
    fy = np.fft.fftfreq(shape[0])[:, None]
    fx = np.fft.fftfreq(shape[1])[None, :]
    field = np.real(np.fft.ifft2(np.fft.fft2(white) / (1 + 400 * (fx**2 + fy**2))))
    field = (field - field.min()) / (field.max() - field.min())
    return field.astype(dtype)


def random_normals(rng, shape, dtype=np.float32):
    v = rng.standard_normal((*shape, 3)) * [0.3, 0.3, 1.0] + [0, 0, 2.0]
    return (v / np.linalg.norm(v, axis=-1, keepdims=True)).astype(dtype)


def x64(dtype):
    return jax.enable_x64(True) if dtype == np.float64 else jax.enable_x64(False)


# ------------------------------------------------------------------------------- oracle comparisons
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("shape", [(64, 64), (48, 40)])
@pytest.mark.parametrize("window", [False, True])
def test_height_stats_match_numpy(dtype, shape, window):
    rng = np.random.default_rng(1)
    h = smooth_random(rng, shape, dtype)
    which = ("band_power_db",) if window else ALL["height"]  # the window changes only that
    with x64(dtype):
        got = S.image_stats(jnp.asarray(h), kind="height", which=which, window=window)
    assert list(got) == list(which)  # the order of `which`
    assert_matches_reference(got, ref_stats(h, "height", window), dtype)


@pytest.mark.parametrize("shape", [(64, 64), (48, 40)])
def test_height_orientation_is_measured_as_on_a_photo(shape):
    """A height's hann_orientation_db: the float64 oracle's, the grey photo's, finite gradients (a stretched
    field: 4x longer along y, so its power sits at horizontal frequencies, sector 0)."""
    rng = np.random.default_rng(5)
    h = smooth_random(rng, (shape[0] // 4 + 1, shape[1]), np.float64)
    h = np.repeat(h, 4, axis=0)[: shape[0]]  # features 4x longer along y
    with jax.enable_x64():
        got = np.asarray(
            S.image_stats(jnp.asarray(h), kind="height", which=("hann_orientation_db",))["hann_orientation_db"]
        )
        photo = S.image_stats(jnp.asarray(h), kind="photo", which=("hann_orientation_db",))["hann_orientation_db"]
        grad = jax.grad(lambda x: S.stat_distance("hann_orientation_db", S.hann_orientation_db(x), jnp.zeros(8)))(
            jnp.asarray(h)
        )
    np.testing.assert_allclose(got, ref_orientation_db(h), rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(got, np.asarray(photo))
    assert got[0] == got.max() and got[0] > 3.0 and np.isfinite(np.asarray(grad)).all()


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_normal_stats_match_numpy(dtype):
    n = random_normals(np.random.default_rng(2), (32, 64), dtype)
    with x64(dtype):
        got = S.image_stats(jnp.asarray(n), kind="normal", which=ALL["normal"])
    assert_matches_reference(got, ref_stats(n, "normal"), dtype)


def ref_orientation_db(image, sectors=8):
    """From stats/statistics.py's definition, on the full fft2 plane: Hann-windowed power, per (octave band with lower
    edge >= 4 / N and k >= 1, angle sector of atan2(fy, fx) mod pi; Nyquist row and column out), dB, centred per band,
    averaged over bands."""
    h = np.asarray(image, np.float64)
    height, width = h.shape
    w = np.outer(np.sin(np.pi * np.arange(height) / height) ** 2, np.sin(np.pi * np.arange(width) / width) ** 2)
    power = np.abs(np.fft.fft2(w * (h - h.mean()))) ** 2
    fy, fx = np.fft.fftfreq(height)[:, None], np.fft.fftfreq(width)[None, :]
    r = np.hypot(fy, fx)
    theta = np.mod(np.arctan2(fy, fx), np.pi)
    sector = np.mod(np.rint(theta / (np.pi / sectors)), sectors)
    rows = []
    for k in range(1, int(np.log2(min(height, width)))):
        if 2.0 ** -(k + 1) < 4.0 / min(height, width):
            break
        band = (r >= 2.0 ** -(k + 1)) & (r < 2.0**-k) & (np.abs(fy) != 0.5) & (np.abs(fx) != 0.5)
        d = np.array([10 * np.log10(power[band & (sector == s)].mean() / np.sum(w**2) + 1e-12) for s in range(sectors)])
        rows.append(d - d.mean())
    return np.mean(rows, axis=0)


def ref_photo_stats(rgb):
    rgb = np.asarray(rgb, np.float64)
    lum = rgb @ np.array([0.2126, 0.7152, 0.0722])
    total = rgb.sum(-1)
    chroma = [np.where(total > 0, rgb[..., c] / np.where(total > 0, total, 1.0), 1 / 3) for c in (0, 1)]
    return {
        **ref_stats(lum, "height"),
        "hann_orientation_db": ref_orientation_db(lum),
        "channel_quantiles": np.concatenate([ref_quantiles(rgb[..., c]) for c in range(3)]),
        "chroma_quantiles": np.concatenate([ref_quantiles(c) for c in chroma]),
    }


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_photo_stats_match_numpy(dtype):
    """An RGB photo: the scalar statistics are the height oracle's on Rec.709 luminance; orientation, channel
    and chroma quantiles from their definitions (a directional, coloured image, non-square)."""
    rng = np.random.default_rng(3)
    base = smooth_random(rng, (48, 64), np.float64)
    ramp = np.roll(base, 1, axis=1) - base  # a directional derivative: anisotropic power
    rgb = np.stack([0.3 + 0.5 * base, 0.2 + 0.4 * base + ramp, 0.1 + 0.2 * base], axis=-1).astype(dtype)
    rgb[0, 0] = 0.0  # a black pixel: chromaticity 1/3
    with x64(dtype):
        got = S.image_stats(jnp.asarray(rgb), kind="photo", which=ALL["photo"])
    want = ref_photo_stats(rgb)
    assert abs(want["hann_orientation_db"]).max() > 1.0  # the test image is anisotropic enough to matter
    assert_matches_reference(got, want, dtype)


def test_grey_photo_is_its_luminance_in_three_channels():
    """[H, W] grey = the same grey in 3 channels (float32 roundoff of the luma weights' sum), and its
    scalar statistics are exactly the height definitions."""
    p = smooth_random(np.random.default_rng(3), (32, 32))
    a = S.image_stats(p, kind="photo", which=ALL["photo"])
    b = S.image_stats(np.repeat(p[..., None], 3, axis=-1), kind="photo", which=ALL["photo"])
    c = S.image_stats(p, kind="height", which=ALL["height"])
    assert_matches_reference(b, {k: np.asarray(v, np.float64) for k, v in a.items()}, np.float32)  # roundoff
    for k in a:
        if k in c:
            np.testing.assert_array_equal(a[k], c[k])


def test_quantiles_of_few_values_and_ties():
    x = jnp.asarray([3.0, 1.0, 2.0, 2.0, 2.0])
    np.testing.assert_allclose(S.quantiles(x, count=7), ref_quantiles([3, 1, 2, 2, 2], 7), rtol=1e-6)
    np.testing.assert_allclose(S.quantiles(jnp.asarray([0.25]), count=4), [0.25] * 4)
    with pytest.raises(ValueError):
        S.quantiles(jnp.zeros((0,)))


def ref_quantile_gradient(x, weights, count):
    """d(sum_i weights_i q_i)/dx for distinct values, float64 numpy: quantile i interpolates the order
    statistics at ranks lo and hi (numpy "hazen"), whose gradient is 1 at the element holding that rank."""
    flat = np.ravel(x)
    n = flat.size
    order = np.argsort(flat, kind="stable")
    t = np.clip((np.arange(count) + 0.5) / count * n - 0.5, 0, n - 1)
    lo = np.floor(t).astype(int)
    hi = np.minimum(lo + 1, n - 1)
    grad = np.zeros(n)
    np.add.at(grad, order[lo], weights * (1 - (t - lo)))
    np.add.at(grad, order[hi], weights * (t - lo))
    return grad.reshape(np.shape(x))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_quantile_gradient_is_the_order_statistics(dtype):
    """Distinct values: the gradient goes to the elements at the selected ranks (the order statistics'
    exact gradient); negative, positive and signed-zero values cover the integer sort keys' two halves."""
    with x64(dtype):
        rng = np.random.default_rng(11)
        x = rng.permutation(np.linspace(-3.0, 2.0, 37 * 29)).reshape(37, 29)  # distinct in float32 too
        x[0, 0] = -0.0
        w = rng.normal(size=16)
        xj = jnp.asarray(x, dtype)
        got = jax.grad(lambda v: jnp.sum(S.quantiles(v, count=16) * jnp.asarray(w, dtype)))(xj)
        assert got.dtype == dtype
        np.testing.assert_allclose(got, ref_quantile_gradient(x, w, 16), rtol=TOL[dtype]["value"], atol=1e-7)
        want = ref_quantiles(np.asarray(xj, np.float64), 16)
        np.testing.assert_allclose(S.quantiles(xj, count=16), want, rtol=TOL[dtype]["value"])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_level_histogram_gradient_is_the_linear_binnings(dtype):
    """The gradient of ``sum_j w_j level_histogram(v)_j``: a value at ``t = 255 v`` between levels ``i`` and
    ``i + 1`` gives ``frac = t - i`` to level ``i + 1`` and ``1 - frac`` to level ``i``, so its gradient is
    ``255 (w_(i+1) - w_i) / n``; 0 where the clip to [0, 1] holds it. A float64 NumPy oracle, and the
    histogram itself against ``ref_level_histogram``."""
    with x64(dtype):
        rng = np.random.default_rng(17)
        v = rng.uniform(-0.1, 1.1, size=(37, 41))  # some outside [0, 1]; none on a level (measure zero)
        w = rng.normal(size=256)
        vj = jnp.asarray(v, dtype)
        got = jax.grad(lambda x: jnp.sum(S.level_histogram(x) * jnp.asarray(w, dtype)))(vj)
        assert got.dtype == dtype
        t = np.clip(v, 0, 1) * 255
        i = np.minimum(np.floor(t).astype(int), 254)
        want = np.where((v > 0) & (v < 1), 255 * (w[i + 1] - w[i]) / v.size, 0.0)
        np.testing.assert_allclose(got, want, rtol=TOL[dtype]["value"], atol=1e-7 * np.abs(want).max())
        np.testing.assert_allclose(S.level_histogram(vj), ref_level_histogram(v), rtol=0, atol=1e-7)


def test_quantile_gradient_on_ties_is_shared():
    """Ties: each quantile's gradient is spread evenly over the elements equal to it, so shifting every
    element by c shifts every quantile by c (gradient sums are exact), also on a flat image."""
    x = jnp.asarray([[1.0, 2.0, 2.0, 2.0], [3.0, 3.0, 0.5, 2.0]])
    for image in (x, jnp.zeros((16, 16)), jnp.full((5, 7), -2.5)):
        for i in range(8):
            g = jax.grad(lambda v, i=i: S.quantiles(v, count=8)[i])(image)
            np.testing.assert_allclose(float(jnp.sum(g)), 1.0, rtol=1e-6)
            q = float(S.quantiles(image, count=8)[i])
            on = np.asarray(image) == q  # exactly representable values: ranks lo and hi hold q
            assert np.all(np.asarray(g)[~on] == 0) and np.allclose(np.asarray(g)[on], 1.0 / on.sum())


def ref_binned_quantiles(x, bins, count=64):
    """float64 NumPy re-derivation of the grouped-data quantiles (module docstring): equal bins over [min,
    max], a bin's values spread evenly over it, rank r at r + 1/2."""
    x = np.asarray(x, np.float64).ravel()
    n, lo, hi = x.size, x.min(), x.max()
    if hi == lo:
        return np.full(count, lo)
    index = np.minimum(np.floor((x - lo) / (hi - lo) * bins), bins - 1).astype(int)
    counts = np.bincount(index, minlength=bins)
    ends = np.cumsum(counts)
    place = np.clip((np.arange(count) + 0.5) / count * n - 0.5, 0, n - 1) + 0.5
    k = np.searchsorted(ends, place, side="right")
    return lo + (k + (place - (ends[k] - counts[k])) / counts[k]) * (hi - lo) / bins


def test_binned_quantile_statistics_match_numpy_and_stay_within_a_bin_of_the_exact_ones():
    """``quantile_bins=B``: every quantile statistic equals a float64 NumPy re-derivation of the grouped-data
    estimate; each estimate lies within one bin width of the exact order statistics around its rank (the
    module docstring's bound); a quantile's gradient is shared evenly by the values of its bin; the other
    statistics do not change."""
    rng = np.random.default_rng(5)
    h = rng.uniform(size=(24, 20)) ** 3  # skewed: bins of very different counts
    hj = jnp.asarray(h, jnp.float32)
    names = ("quantiles", "slope_quantiles", "band_power_db", "level_histogram")
    full = S.image_stats(hj, kind="height", which=names)
    for bins in (7, 64, 4096):
        got = S.image_stats(hj, kind="height", which=names, quantile_bins=bins)
        np.testing.assert_allclose(got["quantiles"], ref_binned_quantiles(h, bins), rtol=1e-5, atol=1e-7)
        want = ref_binned_quantiles(ref_slope(h), bins)
        np.testing.assert_allclose(got["slope_quantiles"], want, rtol=1e-5, atol=1e-7)
        for n in ("band_power_db", "level_histogram"):  # another program: XLA may fuse it differently
            np.testing.assert_allclose(got[n], full[n], rtol=1e-6, atol=1e-9)
        # within a bin width of v_a or v_(a+1), the two order statistics the exact quantile interpolates
        v = np.sort(h.ravel())
        t = np.clip((np.arange(64) + 0.5) / 64 * v.size - 0.5, 0, v.size - 1)
        a, b = v[np.floor(t).astype(int)], v[np.minimum(np.floor(t).astype(int) + 1, v.size - 1)]
        width = (v[-1] - v[0]) / bins
        q = np.asarray(got["quantiles"], np.float64)
        assert np.all((q >= a - width - 1e-6) & (q <= b + width + 1e-6)), bins

        g = np.asarray(jax.grad(lambda x, b=bins: S.quantiles(x, bins=b)[40])(hj), np.float64)
        index = np.minimum(np.floor((h - v[0]) / (v[-1] - v[0]) * bins), bins - 1)
        support = g != 0
        assert len(np.unique(index[support])) == 1, bins  # one bin: all of its values, evenly
        np.testing.assert_array_equal(support, index == index[support][0])
        np.testing.assert_allclose(g[support], 1.0 / support.sum(), rtol=1e-6)
    n = np.asarray(normal_map(hj, depth=3.0), np.float64)
    tilt = np.arctan2(np.hypot(n[..., 0], n[..., 1]), n[..., 2])
    got = S.image_stats(
        jnp.asarray(n, jnp.float32), kind="normal", which=("tilt_quantiles", "nx_quantiles"), quantile_bins=64
    )
    np.testing.assert_allclose(got["tilt_quantiles"], ref_binned_quantiles(tilt, 64), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(got["nx_quantiles"], ref_binned_quantiles(n[..., 0], 64), rtol=1e-5, atol=1e-6)
    rgb = rng.uniform(size=(16, 16, 3))
    got = S.image_stats(jnp.asarray(rgb, jnp.float32), kind="photo", which=("channel_quantiles",), quantile_bins=64)
    want = np.concatenate([ref_binned_quantiles(rgb[..., c], 64) for c in range(3)])
    np.testing.assert_allclose(got["channel_quantiles"], want, rtol=1e-5, atol=1e-7)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="quantile_bins"):
            S.image_stats(hj, kind="height", which=("quantiles",), quantile_bins=bad)


@pytest.mark.parametrize("case", ["constant", "one_pixel", "levels16", "tiny_variance"])
def test_binned_quantiles_of_degenerate_and_extreme_images_are_finite(case):
    """The fit's estimator on the hard cases: finite values and gradients, the constant image's quantiles
    exactly its value with the gradient shared by every pixel, and values of +-3e38 (whose range overflows
    float32) still finite, ascending, inside [min, max] and those of the unscaled image, scaled."""
    img = _stat_image(case, jnp.float32)
    quantiles = []
    for image in (img, (2 * img - 1) * 3e38):
        g = jax.grad(lambda x: jnp.sum(S.quantiles(x, bins=16384) * jnp.arange(64.0)))(image)
        q = S.quantiles(image, bins=16384)
        assert finite(q) and finite(g), case
        assert bool(jnp.all((q >= jnp.min(image)) & (q <= jnp.max(image)))), case
        assert bool(jnp.all(jnp.diff(q) >= 0)), case
        quantiles.append(np.asarray(q, np.float64))
    # the bins span [min, max], so the estimate commutes with an affine map of the values
    np.testing.assert_allclose(quantiles[1] / 3e38, 2 * quantiles[0] - 1, atol=1e-5)
    if case == "constant":
        for value in (0.5, 0.1, -2.7, 3e38):
            np.testing.assert_array_equal(
                S.quantiles(jnp.full((32, 32), value, jnp.float32), bins=16384), np.float32(value)
            )
        g = jax.grad(lambda x: S.quantiles(x, bins=16384)[3])(img)
        np.testing.assert_allclose(g, 1.0 / img.size, rtol=1e-6)


# ----------------------------------------------------------------------------------- analytic cases
@pytest.mark.parametrize("window", [False, True])
@pytest.mark.parametrize("cycles", [(0, 1 * 3), (5, 12), (40, 20), (64, 64), (0, 64)])
def test_sinusoid_power_lands_in_its_band(cycles, window):
    n = 128
    cy, cx = cycles
    y, x = np.mgrid[0:n, 0:n]
    amplitude = 0.25
    h = amplitude * np.cos(2 * np.pi * (cy * y + cx * x) / n + 0.3) + 0.5  # phase: Nyquist ones too
    bands = np.asarray(S.band_power_db(jnp.asarray(h, jnp.float32), window=window))
    f = np.hypot(cy, cx) / n
    k = int(np.ceil(-np.log2(f))) - 1  # 2^-(k+1) <= f < 2^-k
    assert 2.0 ** -(k + 1) <= f < 2.0**-k
    assert int(np.argmax(bands)) == k
    if not window:  # all of the power in one band: the others at the -120 dB floor
        others = np.delete(bands, k)
        assert np.all(others < -100), bands
        # Parseval: sum_f P(f) = H W var(h), all in band k: band mean = H W var(h) /
        # (the number of frequencies in band k).
        ids, weight, _ = S._band_layout(n, n)
        count = weight[ids == k].sum()
        np.testing.assert_allclose(bands[k], 10 * np.log10(np.var(h) * n * n / count), atol=1e-3)


@pytest.mark.parametrize("window", [False, True])
def test_white_noise_gives_flat_bands_at_its_variance(window):
    sigma, n, count = 0.1, 128, 32
    rng = np.random.default_rng(4)
    images = jnp.asarray(sigma * rng.standard_normal((count, n, n)), jnp.float32)
    db = jax.vmap(functools.partial(S.band_power_db, window=window))(images)
    mean_power = np.mean(10 ** (np.asarray(db, np.float64) / 10), axis=0)
    # E P(f) = s^2 in every band. Each conjugate pair of frequencies gives an exponential (chi^2_2 /
    # 2) value; a band of m pairs over `count` images has relative std 1 / sqrt(m count), times
    # sqrt(3.75) with the Hann window (neighbouring bins correlate: power correlation 0.44 at one
    # bin, 0.03 at two, (1 + 2 * 0.44 + 2 * 0.03)^2 = 3.75 in 2-D). Allow 5 standard deviations in
    # dB (4.34 per unit).
    ids, weight, k_count = S._band_layout(n, n)
    pairs = np.array([weight[ids == k].sum() / 2 for k in range(k_count)])
    sigma_db = 10 / np.log(10) * np.sqrt((3.75 if window else 1.0) / (pairs * count))
    deviation = 10 * np.log10(mean_power) - 10 * np.log10(sigma**2)
    assert np.all(np.abs(deviation) < 5 * sigma_db), (deviation, sigma_db)


def test_constant_and_binary_images_give_finite_values():
    for image in (
        jnp.full((16, 16), 0.3),
        jnp.zeros((16, 16)),
        (jnp.arange(16 * 16).reshape(16, 16) % 7 < 3) * 1.0,
    ):
        out = S.image_stats(image, kind="height", which=ALL["height"])
        assert all(bool(jnp.all(jnp.isfinite(v))) for v in out.values())
    flat = S.image_stats(jnp.full((16, 16), 0.3), kind="height", which=ALL["height"])
    np.testing.assert_allclose(flat["band_power_db"], -120, atol=1e-3)
    np.testing.assert_array_equal(flat["pyramid_skew"], 0)
    np.testing.assert_array_equal(flat["slope_quantiles"], 0)
    normals = S.image_stats(jnp.zeros((16, 16, 3)), kind="normal", which=ALL["normal"])
    assert all(bool(jnp.all(jnp.isfinite(v))) for v in normals.values())


def test_tilt_of_known_normals():
    angle = 0.3
    n = jnp.broadcast_to(jnp.asarray([np.sin(angle), 0.0, np.cos(angle)], jnp.float32), (4, 4, 3))
    np.testing.assert_allclose(S.tilt(n), angle, rtol=1e-6)
    np.testing.assert_allclose(S.tilt(-n), np.pi - angle, rtol=1e-6)
    np.testing.assert_allclose(S.tilt(jnp.zeros((2, 2, 3))), 0)


def test_wasserstein_of_identical_and_shifted():
    x = jnp.asarray(smooth_random(np.random.default_rng(5), (64, 64)))
    q = S.quantiles(x)
    assert float(S.stat_distance("quantiles", q, S.quantiles(x))) == 0.0
    np.testing.assert_allclose(S.stat_distance("quantiles", S.quantiles(x + 0.125), q), 0.125, rtol=1e-6)
    np.testing.assert_allclose(S.wasserstein1(q - 0.25, q), 0.25, rtol=1e-6)


def test_distances_are_in_their_units():
    a, b = jnp.zeros(4), jnp.asarray([3.0, -3.0, 3.0, -3.0])
    assert float(S.stat_distance("band_power_db", a, b)) == pytest.approx(3.0)
    assert float(S.stat_distance("pyramid_kurt", a, b)) == pytest.approx(3.0)
    assert float(S.stat_distance("slope_quantiles", a, b)) == pytest.approx(3.0)
    with pytest.raises(ValueError, match="unknown statistic"):
        S.stat_distance("nope", a, b)
    with pytest.raises(ValueError, match="shapes differ"):
        S.stat_distance("quantiles", a, jnp.zeros(3))


# -------------------------------------------------------------------------------- jit, vmap, no jit
@pytest.mark.slow
@pytest.mark.parametrize("kind", ["height", "normal"])
def test_same_with_and_without_jit_and_under_vmap(kind):
    rng = np.random.default_rng(6)
    make = random_normals if kind == "normal" else smooth_random
    batch = np.stack([make(rng, (16, 16)) for _ in range(2)])
    which = ALL[kind]
    stats = functools.partial(S.image_stats, kind=kind, which=which)
    jitted = [stats(jnp.asarray(b)) for b in batch]
    with jax.disable_jit():  # op by op: slow, so one image
        eager = [stats(jnp.asarray(batch[0]))]
    vmapped = jax.vmap(stats)(jnp.asarray(batch))
    for i in range(len(batch)):
        for name in which:
            np.testing.assert_allclose(vmapped[name][i], jitted[i][name], rtol=2e-6, atol=2e-5, err_msg=name)
    for name in which:
        np.testing.assert_allclose(eager[0][name], jitted[0][name], rtol=2e-6, atol=2e-5, err_msg=name)


def test_compiles_once_per_shape():
    h = jnp.asarray(smooth_random(np.random.default_rng(7), (32, 32)))
    which = S.DEFAULT_STATS["height"]
    S.image_stats(h, kind="height", which=which)
    before = S._image_stats._cache_size()
    for scale in (0.5, 0.7, 0.9):
        S.image_stats(h * scale, kind="height", which=list(which))
    assert S._image_stats._cache_size() == before


# ---------------------------------------------------------------------------------------- gradients
def _images(dtype):
    rng = np.random.default_rng(8)
    return {
        "constant": np.full((16, 16), 0.5, dtype),
        "zeros": np.zeros((16, 16), dtype),
        "binary": (rng.random((16, 16)) < 0.5).astype(dtype),
        "random": rng.random((16, 16)).astype(dtype),
    }


def _distances(kind, window, which):
    """x -> the distances of each statistic in ``which`` to three targets: the image's own stats,
    those + 1, and zeros."""

    def distances(x):
        stats = S.image_stats(x, kind=kind, which=which, window=window)
        out = []
        for name in which:
            here = jax.lax.stop_gradient(stats[name])
            for target in (here, here + 1, jnp.zeros_like(here)):
                out.append(S.stat_distance(name, stats[name], target))
        return jnp.stack(out)

    return distances


# "photo" runs the very same functions as "height" (test_photo_stats_are_the_height_definitions) and
# window=True changes only the band powers, so those are the cases that need their own gradients.
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize(
    "kind, window, which",
    [
        ("height", False, None),
        ("normal", False, None),
        ("height", True, ("band_power_db",)),
        ("normal", True, ("normal_band_power_db",)),
    ],
)
def test_gradients_of_every_distance_are_finite(dtype, kind, window, which):
    # The gradient of the sum of all the distances: a NaN or Inf in any one gradient reaches the sum
    # (one compiled program instead of a jacobian's vmapped backward pass, 3x quicker to build).
    which = ALL[kind] if which is None else which
    distances = _distances(kind, window, which)
    with x64(dtype):
        fn = jax.jit(jax.value_and_grad(lambda x: (jnp.sum(d := distances(x)), d), has_aux=True))
        for label, image in _images(dtype).items():
            if kind == "normal":  # flat, degenerate (zero) and random normal maps
                image = np.stack([image - 0.5, 0.5 - image, np.ones_like(image) * (label != "zeros")], -1)
            (_, values), grad = fn(jnp.asarray(image))
            assert grad.dtype == dtype
            assert bool(jnp.all(jnp.isfinite(values))), label
            assert bool(jnp.all(jnp.isfinite(grad))), label


def test_gradient_at_equality_is_zero():
    h = jnp.asarray(smooth_random(np.random.default_rng(9), (16, 16)))
    which = ALL["height"]
    jacobian = jax.jit(jax.jacrev(_distances("height", False, which)))(h)
    np.testing.assert_array_equal(jacobian[0::3], 0)  # rows 0, 3, ...: distance to its own statistics
    assert bool(jnp.all(jnp.any(jacobian[1::3] != 0, axis=(1, 2))))  # and the others do pull


def test_gradients_match_finite_differences():
    # Quantile statistics are piecewise linear in the pixels (kinks where two ranks swap); among 256
    # random tilts two lie within 1e-6 of each other, so the difference quotient uses eps = 1e-8:
    # float64 roundoff then costs ~1e-16 |f| / 1e-8 ~ 1e-7 for |f| ~ 20 dB, well inside atol.
    with jax.enable_x64(True):
        h = jnp.asarray(smooth_random(np.random.default_rng(10), (16, 16), np.float64))
        n = jnp.asarray(random_normals(np.random.default_rng(11), (16, 16), np.float64))
        for kind, image in (("height", h), ("normal", n)):
            bands = tuple(k for k in ALL[kind] if k.endswith("band_power_db"))
            for which, window in ((ALL[kind], False), (bands, True)):
                f = functools.partial(S.image_stats, kind=kind, which=which, window=window)
                check_grads(f, (image,), order=1, modes=("rev",), eps=1e-8, atol=1e-5, rtol=1e-5)


def test_blur_and_slope_gradients_match_finite_differences():
    """The periodic filters carry hand-written adjoints (the blur is its own; a filter's is its reversed
    taps): checked through the whole statistic, at 64 x 48 (3 pyramid levels, not square)."""
    with jax.enable_x64(True):
        h = jnp.asarray(smooth_random(np.random.default_rng(12), (64, 48), np.float64))
        check_grads(S.pyramid_moments, (h,), order=1, modes=("rev",), eps=1e-6, atol=1e-6, rtol=1e-6)
        check_grads(S.slope_magnitude, (h,), order=1, modes=("rev",), eps=1e-6, atol=1e-7, rtol=1e-6)


# ----------------------------------------------------------------------------- sizes and validation
def test_small_images_allowed_where_the_statistic_allows():
    tiny = jnp.asarray([[0.5]])
    assert S.image_stats(tiny, kind="height", which=("quantiles",))["quantiles"].shape == (64,)
    g = jax.grad(lambda x: S.stat_distance("quantiles", S.quantiles(x), jnp.zeros(64)))(tiny)
    assert bool(jnp.all(jnp.isfinite(g)))
    three = jnp.asarray(np.random.default_rng(12).random((3, 3)), jnp.float32)
    assert S.image_stats(three, kind="height", which=("slope_quantiles",))["slope_quantiles"].shape == (64,)
    assert S.band_power_db(jnp.ones((4, 4))).shape == (2,)  # K = floor(log2 4), the lowest band included
    for shape, name in [
        ((3, 3), "band_power_db"),
        ((2, 2), "slope_quantiles"),
        ((15, 40), "pyramid_skew"),
    ]:
        with pytest.raises(ValueError, match="at least"):
            S.image_stats(jnp.zeros(shape), kind="height", which=(name,))


def test_validation_errors():
    h = jnp.zeros((32, 32))
    with pytest.raises(ValueError, match="kind"):
        S.image_stats(h, kind="depth", which=("quantiles",))
    with pytest.raises(ValueError, match="not statistics"):
        S.image_stats(h, kind="height", which=("tilt_quantiles",))
    with pytest.raises(ValueError, match=r"\[H, W, 3\]"):
        S.image_stats(h, kind="normal", which=("tilt_quantiles",))
    with pytest.raises(ValueError, match="float"):
        S.image_stats(jnp.zeros((32, 32), jnp.int32), kind="height", which=("quantiles",))
    with pytest.raises(TypeError):
        S.image_stats(h, "height", ("quantiles",))  # options are keyword-only


def test_shapes_and_defaults():
    assert S.stat_shapes("height", (512, 512)) == {
        "band_power_db": (9,),
        "hann_band_power_db": (9,),
        "quantiles": (64,),
        "level_histogram": (256,),
        "slope_quantiles": (64,),
        "pyramid_var_db": (6,),
        "pyramid_skew": (6,),
        "pyramid_kurt": (6,),
        "hann_orientation_db": (8,),
        "ps_lowpass_autocorr": (120,),
        "ps_magnitude_autocorr": (384,),
        "ps_cross_orientation": (24,),
        "ps_cross_scale_magnitude": (48,),
        "ps_cross_scale_phase": (96,),
        "ps_band_energy_db": (18,),
    }
    assert S.stat_shapes("normal", (1024, 1024))["normal_band_power_db"] == (10,)
    for kind, names in S.DEFAULT_STATS.items():
        assert set(names) <= set(S.AVAILABLE_STATS[kind])


@pytest.mark.parametrize("size", [(16, 16), (48, 40), (256, 256)])
def test_registered_lengths_are_the_traced_shapes(size):
    """A statistic's registered ``length`` (what fingerprint validation uses, without tracing) is the
    shape ``image_stats`` returns, for every kind, on square and non-square images."""
    with_length = 0
    for kind, names in S.AVAILABLE_STATS.items():
        shape = size + (3,) if kind in ("normal", "photo") else size
        image = jax.ShapeDtypeStruct(shape, jnp.float32)
        for name in names:
            stat = S.STATISTICS[name]
            if stat.length is None or not all(S.measurable(name, side) for side in size):
                continue
            traced = jax.eval_shape(functools.partial(S.image_stats, kind=kind, which=(name,)), image)[name]
            assert (stat.length(size),) == traced.shape, (kind, name, size)
            with_length += 1
    assert with_length >= 12  # every family but the steerable pyramid's has a length


# ------------------------------------------------------ degenerate inputs (from the hard-case catalogue)
def _stat_image(case, dt, size=32):
    r, c = np.indices((size, size))
    return {
        "constant": jnp.full((size, size), 0.5, dt),
        "zeros": jnp.zeros((size, size), dt),
        "binary": jnp.asarray((r // 3 + c // 5) % 2, dt),
        "one_pixel": jnp.zeros((size, size), dt).at[5, 7].set(1.0),
        "levels16": jnp.asarray(np.choose((r * 7 + c * 3) % 3, [0, 20000, 65535]) / 65535.0, dt),
        "tiny_variance": jnp.asarray(0.5 + 1e-7 * ((r + c) % 2), dt),
        "non_square": jnp.asarray(np.random.default_rng(0).random((size, size + 9)), dt),
    }[case]


STAT_CASES = ["constant", "zeros", "binary", "one_pixel", "levels16", "tiny_variance", "non_square"]
# Suite-time budget: every case for heights and normals in float32, two for photos; float64 on two cases.
DEGENERATE_STAT_CASES = {
    "float32": [(c, k) for c in STAT_CASES for k in ("height", "normal")]
    + [("constant", "photo"), ("binary", "photo")],
    "float64": [(c, k) for c in ("constant", "one_pixel") for k in ("height", "normal")],
}


def _stat_input(case, kind, dt):
    """The image of ``case`` as ``kind`` wants it: normals of the height image (depth 4) for ``normal``."""
    img = _stat_image(case, dt)
    return normal_map(img, depth=4.0) if kind == "normal" else img


@functools.partial(jax.jit, static_argnames=("kind", "which"))
def _stats_and_distance_grads(img, ref_img, *, kind, which):
    """The statistics of ``img`` and the gradients w.r.t. ``img`` of the summed distances to those of ``ref_img``
    and to its own (held constant): one compile per kind, shape and dtype.

    Both gradients share one backward pass through the statistics: ``grad_x loss(x, t) = vjp(stats)(grad_s
    loss(s, t))``, the chain rule ``jax.grad`` applies, with the two cotangents batched.
    """

    def loss_of_stats(s, target):
        return sum(S.stat_distance(k, s[k], target[k]) for k in which)

    ref = S.image_stats(ref_img, kind=kind, which=which)
    stats, pullback = jax.vjp(lambda x: S.image_stats(x, kind=kind, which=which), img)
    targets = (ref, jax.lax.stop_gradient(stats))
    cotangents = jax.tree_util.tree_map(lambda *c: jnp.stack(c), *(jax.grad(loss_of_stats)(stats, t) for t in targets))
    g_other, g_self = jax.vmap(lambda c: pullback(c)[0])(cotangents)
    return stats, g_other, g_self


@pytest.mark.slow
@pytest.mark.parametrize("dtype", DTYPES)
def test_stats_degenerate_images_finite_values_and_distance_gradients(dtype):
    """Every statistic of the kind: finite, of the input's dtype; distance gradients finite against another
    image and against itself (distance 0: gradient 0, not NaN)."""
    for case, kind in DEGENERATE_STAT_CASES[dtype]:
        where = f"{case}-{kind}"
        which = ALL[kind]
        with precision(dtype) as dt:
            img = _stat_input(case, kind, dt)
            other = "binary" if img.shape[:2] == _stat_image("binary", dt).shape else "non_square"
            ref_img = _stat_input(other, kind, dt) * (1.0 if other == "binary" else 0.5)
            stats, g_other, g_self = _stats_and_distance_grads(img, ref_img, kind=kind, which=which)
            self_distance = sum(float(S.stat_distance(k, stats[k], stats[k])) for k in which)
        assert set(stats) == set(which), where
        assert finite(stats), where
        assert all(np.asarray(v).dtype == np.dtype(dtype) for v in stats.values()), where
        assert g_other.shape == img.shape and g_self.shape == img.shape, where
        assert finite(g_other) and finite(g_self), where
        assert self_distance == 0.0, (where, self_distance)


@pytest.mark.parametrize("dtype", DTYPES)
def test_stats_constant_image_documented_values(dtype):
    """stats/statistics.py's docstring: a flat image gives -120 dB powers, skew 0 and kurt 0; its quantiles are
    its value."""
    with precision(dtype) as dt:
        s = S.image_stats(_stat_image("constant", dt), kind="height", which=ALL["height"])
        s = {k: np.asarray(v) for k, v in s.items()}
    np.testing.assert_allclose(s["band_power_db"], -120.0, atol=1e-3)
    np.testing.assert_allclose(s["quantiles"], 0.5, atol=1e-7)
    np.testing.assert_allclose(s["slope_quantiles"], 0.0, atol=1e-7)
    np.testing.assert_allclose(s["pyramid_var_db"], -120.0, atol=1e-3)
    np.testing.assert_allclose(s["pyramid_skew"], 0.0, atol=1e-6)
    np.testing.assert_allclose(s["pyramid_kurt"], 0.0, atol=1e-6)


def test_stats_float32_match_float64():
    """The 16-bit three-level, binary and one-pixel images: dB stats atol 1e-3 dB (measured 2e-5), pyramid
    moments 1e-4, others 1e-5."""
    which = ALL["height"]
    for case in ("levels16", "binary", "one_pixel"):
        s32 = S.image_stats(_stat_image(case, jnp.float32), kind="height", which=which)
        with jax.enable_x64():
            s64 = S.image_stats(_stat_image(case, jnp.float64), kind="height", which=which)
            s64 = {k: np.asarray(v) for k, v in s64.items()}
        for k in which:
            tol = 1e-3 if k.endswith("_db") else 1e-4 if k.startswith("pyramid") else 1e-5
            np.testing.assert_allclose(np.asarray(s32[k], np.float64), s64[k], atol=tol, err_msg=f"{case}: {k}")


def test_stats_image_smaller_than_needed_raises_value_error_before_computing():
    """Every statistic that needs more than one pixel, for each kind it belongs to, one row short."""
    checked = 0
    for kind in ("height", "normal"):
        for name in S.AVAILABLE_STATS[kind]:
            need = S.MIN_SIZE[name]
            if need <= 1:
                continue
            shape = (need - 1, need + 5) + ((3,) if kind == "normal" else ())
            img = jnp.full(shape, jnp.nan, jnp.float32)  # NaN: a result would show that it computed
            with pytest.raises(ValueError, match=f"at least {need}x{need}"):
                S.image_stats(img, kind=kind, which=(name,))
            checked += 1
    assert checked, "the loop checked nothing"


@pytest.mark.parametrize("dtype", DTYPES)
def test_stats_one_pixel_images_for_statistics_that_allow_it(dtype):
    for kind in ("height", "normal"):
        which = tuple(n for n in S.AVAILABLE_STATS[kind] if S.MIN_SIZE[n] <= 1)
        assert which, kind
        with precision(dtype) as dt:
            img = jnp.asarray([[[0.0, 0.0, 1.0]]], dt) if kind == "normal" else jnp.full((1, 1), 0.3, dt)
            s = S.image_stats(img, kind=kind, which=which)
            g = jax.grad(
                lambda x, kind=kind, which=which: sum(
                    jnp.sum(v) for v in S.image_stats(x, kind=kind, which=which).values()
                )
            )(img)
        assert finite(s) and finite(g), kind


def test_stat_distance_refuses_mismatched_shapes_and_unknown_names():
    with pytest.raises(ValueError, match="shapes differ"):
        S.stat_distance("quantiles", jnp.zeros(3), jnp.zeros(4))
    with pytest.raises(ValueError, match="unknown"):
        S.stat_distance("median", jnp.zeros(3), jnp.zeros(3))


@pytest.mark.slow
@HYP
@given(seed=st.integers(0, 2**31 - 1), levels=st.sampled_from([1, 2, 3, 256]), size=st.sampled_from([16, 17, 24]))
def test_property_stat_distance_gradients_finite_for_quantized_images(seed, levels, size):
    rng = np.random.default_rng(seed)
    which = ALL["height"]
    img = jnp.asarray(rng.integers(0, levels, (size, size)) / max(levels - 1, 1), jnp.float32)
    ref = S.image_stats(jnp.asarray(rng.random((size, size)), jnp.float32), kind="height", which=which)
    v, g = _height_distance_and_grad(img, ref)
    assert finite(v) and finite(g)


@jax.jit
def _height_distance_and_grad(img, ref):
    """The summed distances of every height statistic of ``img`` to ``ref`` and its gradient w.r.t. ``img``: one
    jitted program per image size (the examples change only numbers)."""

    def loss(x):
        s = S.image_stats(x, kind="height", which=ALL["height"])
        return sum(S.stat_distance(k, s[k], ref[k]) for k in s)

    return jax.value_and_grad(loss)(img)
