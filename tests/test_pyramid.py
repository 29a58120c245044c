"""pyramid.py against pyrtools' SteerablePyramidFreq and an independent float64 NumPy re-derivation of the
statistics from pyrtools' coefficients; the tight-frame identity; invariances; edges/lines against random
phase; jit, no-jit and vmap variants; finite values and gradients at degenerate images.

Compile time dominates this file (XLA's CPU compiler takes tens of milliseconds per kernel, and the
statistics' gradient has about 200), so the tests share one shape (64 x 96, non-square so that an axis
mix-up shows) in float64 and float32, and one batched gradient at a smaller (2-scale) configuration that
serves both the vmap and the gradient tests. Calling the statistics with jit disabled runs them op by op
(about 40 s here), so the no-jit check covers the pyramid, and the statistics are checked under an outer
jit with vmap instead.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from asphaltfit._src.stats import pyramid as P

pt = pytest.importorskip("pyrtools")

SCALES, ORIENTATIONS, AUTOCORR = 3, 4, 7
SHAPE = (64, 96)  # the coarsest scale is 8 x 12 pixels, the least AUTOCORR = 7 allows

# Measured here, with ~4x margin or more: the masks are closed forms where pyrtools interpolates lookup
# tables, so the pyramids agree to 5.4e-6 of each band's largest coefficient (float64 and float32 alike);
# the float64 statistics match the oracle to 4e-6 (correlations) and 4e-5 dB; float32 matches float64 to
# 1.3e-6 and 4e-6 dB.
PYRTOOLS_RTOL = {np.float64: 2e-5, np.float32: 2e-5}  # max |ours - pyrtools| / max |pyrtools|, per band
REFERENCE_ATOL = {"correlation": 2e-5, "db": 2e-4}  # float64 statistics against the NumPy oracle
FLOAT32_ATOL = {"correlation": 2e-5, "db": 1e-4}  # float32 against float64, and float32 invariances


def stats64(image):
    return P.texture_statistics(jnp.asarray(image, jnp.float64), scales=SCALES, orientations=ORIENTATIONS)


def stats32(image):
    return P.texture_statistics(jnp.asarray(image, jnp.float32), scales=SCALES, orientations=ORIENTATIONS)


def texture(shape, seed=0):
    """A smooth random field plus a few sharp features: broadband, non-Gaussian, not symmetric."""
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal(shape)
    fy = np.fft.fftfreq(shape[0])[:, None]
    fx = np.fft.fftfreq(shape[1])[None, :]
    smooth = np.real(np.fft.ifft2(np.fft.fft2(noise) / (0.02 + np.hypot(fy, fx))))
    smooth = (smooth - smooth.mean()) / smooth.std()
    image = 0.5 + 0.1 * smooth + 0.05 * rng.standard_normal(shape)
    image[shape[0] // 3, :] += 0.4  # one bright line
    image[:, : shape[1] // 4] -= 0.2  # two step edges
    return image


# ------------------------------------------------------------------------------ float64 NumPy oracle
def ref_pyramid(image):
    return pt.pyramids.SteerablePyramidFreq(image, height=SCALES, order=ORIENTATIONS - 1, is_complex=True)


def ref_acf(x, half_lags):
    """Normalized central auto-correlation by a full FFT, fftshift and a crop; the lags after the centre."""
    x = x - x.mean()
    acf = np.fft.fftshift(np.real(np.fft.ifft2(np.abs(np.fft.fft2(x)) ** 2)) / x.size)
    cy, cx = x.shape[0] // 2, x.shape[1] // 2
    window = acf[cy - half_lags : cy + half_lags + 1, cx - half_lags : cx + half_lags + 1].ravel()
    return window[window.size // 2 + 1 :] / window[window.size // 2]


def fourier_resample(x, shape):
    """Exact resampling of a band-limited image by cropping or zero-padding its centred spectrum."""
    spectrum = np.fft.fftshift(np.fft.fft2(x))
    out = np.zeros(shape, complex)
    (h, w), (H, W) = x.shape, shape
    if H >= h:  # upsample
        out[H // 2 - h // 2 : H // 2 - h // 2 + h, W // 2 - w // 2 : W // 2 - w // 2 + w] = spectrum
    else:
        out = spectrum[h // 2 - H // 2 : h // 2 - H // 2 + H, w // 2 - W // 2 : w // 2 - W // 2 + W]
    return np.fft.ifft2(np.fft.ifftshift(out))


def pearson(x, y):
    """Complex-safe Pearson correlation of two flattened arrays."""
    x, y = x.ravel() - x.mean(), y.ravel() - y.mean()
    return np.vdot(y, x) / np.sqrt(np.vdot(x, x).real * np.vdot(y, y).real)  # E[x conj y] / (sx sy)


def ref_statistics(image):
    """The module docstring's definitions, in float64 NumPy, from pyrtools' coefficients."""
    image = np.asarray(image, np.float64)
    image = image - image.mean()
    pyr = ref_pyramid(image)
    half_lags = (AUTOCORR - 1) // 2
    bands = [[pyr.pyr_coeffs[(s, b)] for b in range(ORIENTATIONS)] for s in range(SCALES)]
    shape_at = [bands[s][0].shape for s in range(SCALES)] + [pyr.pyr_coeffs["residual_lowpass"].shape]

    lowpass = []
    for s in range(SCALES + 1):
        # pyrtools' own reconstruction from scale s down (no high-pass), back to the scale's size.
        levels = list(range(s, SCALES)) + ["residual_lowpass"]
        full = pyr.recon_pyr(levels=levels)
        lowpass.append(ref_acf(np.real(fourier_resample(full, shape_at[s])), half_lags))

    magnitude_acf, orientation, cross_magnitude, cross_phase = [], [], [], []
    for s in range(SCALES):
        mags = [np.abs(z) for z in bands[s]]
        magnitude_acf += [ref_acf(m, half_lags) for m in mags]
        orientation += [pearson(mags[i], mags[j]).real for i, j in zip(*np.triu_indices(ORIENTATIONS, 1), strict=True)]
        if s + 1 < SCALES:
            parents = [fourier_resample(p, shape_at[s]) for p in bands[s + 1]]
            doubled = [p**2 / np.abs(p) for p in parents]
            cross_magnitude += [pearson(m, np.abs(p)).real for m in mags for p in parents]
            rho = np.array([[pearson(z, q) for q in doubled] for z in bands[s]])
            cross_phase += list(rho.real.ravel()) + list(rho.imag.ravel())

    shares = [np.mean(pyr.pyr_coeffs["residual_highpass"] ** 2)]
    shares += [np.mean(np.abs(z) ** 2) / (2 * 16.0**s) for s in range(SCALES) for z in bands[s]]
    shares += [np.var(pyr.pyr_coeffs["residual_lowpass"]) / 16.0**SCALES]
    return {
        "ps_lowpass_autocorr": np.concatenate(lowpass),
        "ps_magnitude_autocorr": np.concatenate(magnitude_acf),
        "ps_cross_orientation": np.array(orientation),
        "ps_cross_scale_magnitude": np.array(cross_magnitude),
        "ps_cross_scale_phase": np.array(cross_phase),
        "ps_band_energy_db": 10 * np.log10(np.array(shares) + P.EPS),
    }


def atol_for(name, table):
    return table["db"] if name.endswith("_db") else table["correlation"]


def rms(v):
    return float(np.sqrt(np.mean(np.square(np.asarray(v, np.float64)))))


# ---------------------------------------------------------------------------------- the pyramid
@pytest.mark.parametrize(
    "dtype,shape,scales,orientations",
    [
        (np.float64, SHAPE, SCALES, ORIENTATIONS),
        (np.float32, SHAPE, SCALES, ORIENTATIONS),
        (np.float64, (32, 64), 2, 3),
    ],
)
def test_pyramid_matches_pyrtools(dtype, shape, scales, orientations):
    """Same band order (bands[s][b] is pyr_coeffs[(s, b)]), same sign, no conjugation. Measured max
    |diff| / max |coef|: 5.4e-6 (the tables' interpolation; float32 adds ~1e-7). With pyrtools' own
    tables in place of the closed forms the difference was 1e-12, so the rest of the construction
    (grids, crops, DC, signs) is the same."""
    image = texture(shape, seed=1)
    ref = pt.pyramids.SteerablePyramidFreq(image, height=scales, order=orientations - 1, is_complex=True)
    with jax.enable_x64(dtype == np.float64):
        pyr = P.steerable_pyramid(jnp.asarray(image, dtype), scales=scales, orientations=orientations)
        assert pyr.highpass.dtype == dtype and pyr.lowpass.dtype == dtype
        assert pyr.bands[0].dtype == (np.complex128 if dtype == np.float64 else np.complex64)
        pairs = [(pyr.highpass, ref.pyr_coeffs["residual_highpass"]), (pyr.lowpass, ref.pyr_coeffs["residual_lowpass"])]
        for s in range(scales):
            assert pyr.bands[s].shape == (orientations, shape[0] >> s, shape[1] >> s)
            pairs += [(pyr.bands[s][b], ref.pyr_coeffs[(s, b)]) for b in range(orientations)]
        for ours, theirs in pairs:
            assert np.asarray(ours).shape == theirs.shape
            error = np.max(np.abs(np.asarray(ours, np.complex128) - theirs)) / np.max(np.abs(theirs))
            assert error < PYRTOOLS_RTOL[dtype]


def test_pyramid_is_a_tight_frame():
    """Parseval: the energies of the high-pass, the bands' real parts (weights 4^-s for the cropped
    grids) and the low-pass add up to the image's; the one-sided bands hold twice their real part's."""
    image = texture(SHAPE, seed=2)
    with jax.enable_x64(True):
        pyr = P.steerable_pyramid(jnp.asarray(image), scales=SCALES, orientations=ORIENTATIONS)
    bands = [np.asarray(b) for b in pyr.bands]
    energy = np.sum(np.asarray(pyr.highpass) ** 2) + np.sum(np.asarray(pyr.lowpass) ** 2) * 4.0**-SCALES
    energy += sum(np.sum(b.real**2) * 4.0**-s for s, b in enumerate(bands))
    np.testing.assert_allclose(energy, np.sum(image**2), rtol=1e-12)
    for b in bands:
        np.testing.assert_allclose(np.sum(np.abs(b) ** 2, axis=(1, 2)), 2 * np.sum(b.real**2, axis=(1, 2)), rtol=1e-12)


# ------------------------------------------------------------------------------------ statistics
def test_statistics_match_numpy_reference():
    """Float64 JAX against the NumPy oracle on pyrtools' coefficients (measured max |diff| 4e-6 in the
    correlations, 4e-5 dB: the mask tables again)."""
    image = texture(SHAPE, seed=3)
    expected = ref_statistics(image)
    with jax.enable_x64(True):
        got = {k: np.asarray(v) for k, v in stats64(image).items()}
    assert list(got) == list(P.STAT_NAMES)
    for name in P.STAT_NAMES:
        assert got[name].shape == expected[name].shape, name
        np.testing.assert_allclose(got[name], expected[name], rtol=0, atol=atol_for(name, REFERENCE_ATOL), err_msg=name)
    assert np.max(np.abs(got["ps_cross_scale_phase"])) > 0.1  # the oracle is not comparing zeros
    # The shares add up to the variance (Parseval).
    np.testing.assert_allclose(np.sum(10 ** (got["ps_band_energy_db"] / 10) - P.EPS), image.var(), rtol=1e-10)


def test_group_lengths_at_512():
    spec = jax.ShapeDtypeStruct((512, 512), jnp.float32)
    shapes = jax.eval_shape(P.texture_statistics, spec)
    assert {k: v.shape for k, v in shapes.items()} == {
        "ps_lowpass_autocorr": (120,),  # (S+1) 2L(L+1)
        "ps_magnitude_autocorr": (384,),  # S K 2L(L+1)
        "ps_cross_orientation": (24,),  # S K(K-1)/2
        "ps_cross_scale_magnitude": (48,),  # (S-1) K^2
        "ps_cross_scale_phase": (96,),  # (S-1) 2 K^2
        "ps_band_energy_db": (18,),  # S K + 2
    }


def test_float32_matches_float64():
    image = texture(SHAPE, seed=4)
    with jax.enable_x64(True):
        want = stats64(image)
        want = {k: np.asarray(v) for k, v in want.items()}
    got = stats32(image)
    for name in P.STAT_NAMES:
        assert got[name].dtype == np.float32
        np.testing.assert_allclose(got[name], want[name], rtol=0, atol=atol_for(name, FLOAT32_ATOL), err_msg=name)


def test_contrast_offset_and_translation_invariance():
    image = texture(SHAPE, seed=5)
    base = stats32(image)
    step = 2 ** (SCALES - 1)  # shifts by multiples of 2^(S-1) leave every group unchanged
    variants = [(2.5 * image + 0.3, 20 * np.log10(2.5)), (np.roll(image, (step, -3 * step), (0, 1)), 0.0)]
    for variant, energy_shift in variants:
        got = stats32(variant)
        for name in P.STAT_NAMES:
            want = np.asarray(base[name]) + (energy_shift if name == "ps_band_energy_db" else 0)
            np.testing.assert_allclose(got[name], want, rtol=0, atol=atol_for(name, FLOAT32_ATOL), err_msg=name)
    # An odd shift: the power-spectrum groups and the finest scale's groups stay; coarser ones move a
    # little (measured up to 7e-3).
    odd = stats32(np.roll(image, (5, -11), (0, 1)))
    k, m = ORIENTATIONS, 2 * 3 * 4  # M = 2 L (L + 1) lags
    finest = {"ps_magnitude_autocorr": k * m, "ps_cross_orientation": 6, "ps_cross_scale_magnitude": k * k}
    finest["ps_cross_scale_phase"] = 2 * k * k
    for name in P.STAT_NAMES:
        n = finest.get(name, len(base[name]))
        atol = atol_for(name, FLOAT32_ATOL)
        np.testing.assert_allclose(odd[name][:n], base[name][:n], rtol=0, atol=atol, err_msg=name)
        np.testing.assert_allclose(odd[name], base[name], rtol=0, atol=0.03, err_msg=name)
    # A negative contrast flips only the sign of the phase statistic (q is even in z, z is odd).
    flipped = stats32(-image)
    for name in P.STAT_NAMES:
        sign = -1 if name == "ps_cross_scale_phase" else 1
        atol = atol_for(name, FLOAT32_ATOL)
        np.testing.assert_allclose(flipped[name], sign * np.asarray(base[name]), rtol=0, atol=atol, err_msg=name)


def randomize_phase(image, seed):
    """The same amplitude spectrum with the (Hermitian) phases of white noise; DC kept."""
    spectrum = np.fft.fft2(image)
    phase = np.angle(np.fft.fft2(np.random.default_rng(seed).standard_normal(image.shape)))
    out = np.abs(spectrum) * np.exp(1j * phase)
    out[0, 0] = spectrum[0, 0]
    return np.real(np.fft.ifft2(out))


def lines_image(shape, count, seed):
    """Thin bright lines (one polarity) on a dark ground: rows, columns and diagonals (which break
    where the 64-periodic diagonal meets the 96 wide frame)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[: shape[0], : shape[1]]
    image = np.zeros(shape)
    for _ in range(count):
        kind, c = rng.integers(4), rng.integers(shape[0])
        lines = [
            y == rng.integers(shape[0]),
            x == rng.integers(shape[1]),
            (x + y) % shape[0] == c,
            (x - y) % shape[0] == c,
        ]
        image[lines[kind]] = 1.0
    return image


def test_lines_against_random_phase():
    """Same amplitude spectrum, so the same band energies and low-pass auto-correlations; the
    cross-scale phase statistic tells the lines from random phases. Measured: scale pair 0 RMS 0.23
    for the lines, 0.06-0.09 for three phase randomizations (RMS differences 0.20-0.23); energies
    equal to 2e-6 dB. Lines rather than step edges: in a periodic image up- and down-steps come in
    equal measure and their contributions cancel (measured on 64 x 64: twelve bright rectangles gave
    0.05 at scale pair 0, their randomizations 0.02-0.04), while lines of one polarity add up."""
    image = lines_image(SHAPE, 16, seed=2)
    lines = stats32(image)
    pair0 = slice(0, 2 * ORIENTATIONS**2)
    for seed in range(3):
        random = stats32(randomize_phase(image, seed))
        assert rms(lines["ps_band_energy_db"] - random["ps_band_energy_db"]) < 1e-3
        np.testing.assert_allclose(random["ps_lowpass_autocorr"], lines["ps_lowpass_autocorr"], atol=1e-5)
        assert rms(lines["ps_cross_scale_phase"][pair0]) > 2 * rms(random["ps_cross_scale_phase"][pair0])
        assert rms(lines["ps_cross_scale_phase"] - random["ps_cross_scale_phase"]) > 0.1


# ------------------------------------------------------------------------------ jit, no-jit, vmap
def test_pyramid_jit_no_jit_and_vmap():
    images = np.stack([texture(SHAPE, seed=s) for s in range(3)]).astype(np.float32)
    with jax.disable_jit():
        eager = P.steerable_pyramid(images[0], scales=SCALES)
    jitted = P.steerable_pyramid(images[0], scales=SCALES)
    batched = jax.vmap(functools.partial(P.steerable_pyramid, scales=SCALES))(images)
    for e, j, b in zip(jax.tree.leaves(eager), jax.tree.leaves(jitted), jax.tree.leaves(batched), strict=True):
        np.testing.assert_allclose(e, j, rtol=0, atol=1e-6)
        np.testing.assert_allclose(b[0], j, rtol=0, atol=1e-6)


# ------------------------------------------ vmap and gradients, float32, one compiled batched gradient
GRAD_SHAPE, GRAD_SCALES = (32, 48), 2  # a smaller program: the gradient is the costliest compile here


def degenerate_images(shape):
    rng = np.random.default_rng(7)
    pixel = np.zeros(shape)
    pixel[shape[0] // 2, 5] = 1.0
    return {
        "flat": np.full(shape, 0.5),
        "binary": (rng.random(shape) > 0.5).astype(float),
        "tiny variance": 0.5 + 1e-6 * rng.standard_normal(shape),
        "tinier variance": 1e-12 * rng.standard_normal(shape),  # band variances near VAR_FLOOR
        "single pixel": pixel,
    }


@pytest.fixture(scope="module")
def batched():
    """Values, statistics and gradients of the distance to a fixed reference, for the degenerate
    images and three textures, by one ``jit(vmap(value_and_grad))`` (so one compile serves the vmap
    and the gradient tests)."""
    images = degenerate_images(GRAD_SHAPE) | {f"texture {i}": texture(GRAD_SHAPE, seed=10 + i) for i in range(3)}
    spec = jax.ShapeDtypeStruct(GRAD_SHAPE, jnp.float32)
    shapes = jax.eval_shape(functools.partial(P.texture_statistics, scales=GRAD_SCALES), spec)
    rng = np.random.default_rng(8)
    reference = {k: jnp.asarray(rng.uniform(-1, 1, v.shape), jnp.float32) for k, v in shapes.items()}

    def loss(image):
        stats = P.texture_statistics(image, scales=GRAD_SCALES)
        return sum(P.texture_distance(stats, reference).values()), stats

    stack = jnp.asarray(np.stack(list(images.values())), jnp.float32)
    (values, stats), grads = jax.jit(jax.vmap(jax.value_and_grad(loss, has_aux=True)))(stack)
    return list(images), stack, values, stats, grads


def test_statistics_vmap_and_outer_jit_match_single_calls(batched):
    """Each image's public call (its own jit) against the batched program (an outer jit of vmap)."""
    names, stack, _, stats, _ = batched
    for i, name in enumerate(names):
        single = P.texture_statistics(stack[i], scales=GRAD_SCALES)
        for group in P.STAT_NAMES:
            assert stats[group].shape == (len(names),) + single[group].shape
            atol = atol_for(group, FLOAT32_ATOL)
            np.testing.assert_allclose(stats[group][i], single[group], rtol=0, atol=atol, err_msg=f"{name} {group}")


def test_no_nan_in_values_and_gradients(batched):
    names, _, values, stats, grads = batched
    for i, name in enumerate(names):
        assert np.isfinite(values[i]), name
        assert all(np.all(np.isfinite(v[i])) for v in stats.values()), name
        assert np.all(np.isfinite(grads[i])), name
        assert np.any(grads[i] != 0) or name == "flat", name  # a gradient that says something
    flat = names.index("flat")
    for group in ("ps_cross_orientation", "ps_cross_scale_magnitude", "ps_cross_scale_phase"):
        assert np.all(stats[group][flat] == 0), group  # no variance: correlation 0 by definition


def test_texture_distance():
    a = {"x": jnp.array([1.0, 2.0]), "y": jnp.array([0.0, 3.0])}
    b = {"x": jnp.array([1.0, 4.0]), "y": jnp.array([0.0, 3.0])}

    @jax.jit
    def distance_and_grad(a, b):
        return P.texture_distance(a, b), jax.grad(lambda a: sum(P.texture_distance(a, b).values()))(a)

    distance, grad = distance_and_grad(a, b)
    np.testing.assert_allclose(distance["x"], np.sqrt(2.0))
    np.testing.assert_allclose(grad["x"], [0.0, -1 / np.sqrt(2.0)], rtol=1e-6)
    assert distance["y"] == 0 and np.all(grad["y"] == 0)  # equal: gradient 0, not NaN
    with pytest.raises(ValueError, match="groups differ"):
        P.texture_distance(a, {"x": a["x"]})
    with pytest.raises(ValueError, match="shapes differ"):
        P.texture_distance(a, {"x": a["x"][:1], "y": a["y"]})


@pytest.mark.parametrize(
    "call,match",
    [
        (lambda: P.steerable_pyramid(jnp.zeros((60, 64)), scales=3), "divisible"),
        (lambda: P.steerable_pyramid(jnp.zeros((64, 64, 1)), scales=3), r"\[H, W\]"),
        (lambda: P.steerable_pyramid(jnp.zeros((64, 64), jnp.int32), scales=3), "float32 or float64"),
        (lambda: P.steerable_pyramid(jnp.zeros((64, 64)), scales=3, orientations=1), "orientations"),
        (lambda: P.steerable_pyramid(jnp.zeros((32, 32)), scales=4), "coarsest"),
        (lambda: P.texture_statistics(jnp.zeros((32, 32)), scales=3), "coarsest"),
        (lambda: P.texture_statistics(jnp.zeros((64, 64)), scales=1), "scales"),
        (lambda: P.texture_statistics(jnp.zeros((64, 64)), scales=3, autocorr_size=6), "autocorr_size"),
    ],
)
def test_invalid_input_raises(call, match):
    with pytest.raises(ValueError, match=match):
        call()
