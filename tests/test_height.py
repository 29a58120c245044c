"""Octave height fields against a per-octave NumPy/asphaltfit.simplex oracle, and their normalization."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import asphaltfit as af
from asphaltfit import Octave

OCTS = [
    Octave("3d", 1 / 32, 1.0, z=0.37, offset=(1.5, -2.0)),
    Octave("2d", 1 / 16, 0.5, offset=(0.25, 3.0)),
    Octave("2d", 1 / 8, 0.25),
    Octave("3d", 1 / 16, 0.3, z=1.7, periodic=True, offset=(0.5, 0.5)),
    Octave("2d", 1 / 8, 0.2, periodic=True),
]


def _oracle(octs, base, h, w):
    """The definition in height.py, octave by octave with the public noise functions (float64)."""
    with jax.enable_x64():
        scale = base / w
        c = np.arange(w, dtype=np.float64)
        r = np.arange(h, dtype=np.float64)
        total = np.zeros((h, w))
        for o in octs:
            f = o.frequency * scale
            X, Y = np.meshgrid(c * f + o.offset[0], r * f + o.offset[1])
            per = round(o.frequency * base) if o.periodic else None
            if o.periodic:
                X = X % per  # offsets are wrapped by the period (exact for periodic noise)
                Y = Y % per
            if o.kind == "2d":
                n = af.simplex2(X, Y, period=None if per is None else (per, per))
            else:
                n = af.simplex3(X, Y, o.z, period=None if per is None else (per, per))
            total += o.amplitude * np.asarray(n)
        return total


def test_height_field_matches_per_octave_oracle():
    spec = af.height_spec(OCTS, base_size=64)
    with jax.enable_x64():
        h = np.asarray(af.height_field(af.height_params(OCTS, dtype=jnp.float64), spec, (48, 64)))
    np.testing.assert_allclose(h, _oracle(OCTS, 64, 48, 64), atol=1e-9)
    h32 = np.asarray(af.height_field(af.height_params(OCTS), spec, (48, 64)))
    assert h32.dtype == np.float32
    np.testing.assert_allclose(h32, _oracle(OCTS, 64, 48, 64), atol=2e-5)


def test_basis_is_linear_in_amplitudes():
    spec = af.height_spec(OCTS, base_size=64)
    p = af.height_params(OCTS)
    basis = af.noise_basis(p, spec, 64)
    assert basis.shape == (len(OCTS), 64, 64)
    np.testing.assert_allclose(
        np.asarray(af.combine(p.amplitude, basis)), np.asarray(af.height_field(p, spec, 64)), atol=1e-6
    )


def test_rendering_at_twice_the_size_refines_the_same_texture():
    spec = af.height_spec(OCTS, base_size=64)
    p = af.height_params(OCTS)
    small = np.asarray(af.height_field(p, spec, 64))
    big = np.asarray(af.height_field(p, spec, 128))
    np.testing.assert_allclose(big[::2, ::2], small, atol=2e-5)


def test_periodic_field_tiles_exactly():
    octs = [o for o in OCTS if o.periodic]
    spec = af.height_spec(octs, base_size=64)
    field = np.asarray(af.height_field(af.height_params(octs), spec, 64))
    # one pixel past the right and bottom edges (the oracle on a 65-pixel grid at the same scale)
    # repeats the first column and row: the texture tiles
    with jax.enable_x64():
        total = np.zeros((65, 65))
        for o in octs:
            per = round(o.frequency * 64)
            c = np.arange(65) * o.frequency
            X, Y = np.meshgrid((c + o.offset[0]) % per, (c + o.offset[1]) % per)
            f = af.simplex2 if o.kind == "2d" else (lambda a, b, period, z=o.z: af.simplex3(a, b, z, period=period))
            total += o.amplitude * np.asarray(f(X, Y, period=(per, per)))
    np.testing.assert_allclose(total[:64, :64], field, atol=2e-5)
    np.testing.assert_allclose(total[:, 64], total[:, 0], atol=1e-9)
    np.testing.assert_allclose(total[64, :], total[0, :], atol=1e-9)


def test_period_validation_names_the_octave():
    with pytest.raises(ValueError, match="octave 0.*whole number"):
        af.height_spec([Octave("2d", 0.013, 1.0, periodic=True)], base_size=64)
    with pytest.raises(ValueError, match="octave 0.*even"):
        af.height_spec([Octave("2d", 3 / 64, 1.0, periodic=True)], base_size=64)
    af.height_spec([Octave("3d", 3 / 64, 1.0, periodic=True)], base_size=64)  # any whole period in 3D


def test_jit_and_vmap_over_parameters():
    spec = af.height_spec(OCTS, base_size=32)
    p = af.height_params(OCTS)
    batch = jax.tree_util.tree_map(lambda a: jnp.stack([a, a * 1.1]), p)
    out = jax.vmap(lambda q: af.height_field(q, spec, 32))(batch)
    np.testing.assert_allclose(np.asarray(out[0]), np.asarray(af.height_field(p, spec, 32)), atol=1e-6)
    jitted = jax.jit(lambda q: af.height_field(q, spec, 32))(p)
    np.testing.assert_allclose(np.asarray(jitted), np.asarray(af.height_field(p, spec, 32)), atol=1e-6)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_normalize_minmax_and_standardize(dtype):
    with jax.enable_x64(dtype == jnp.float64):
        x = jnp.asarray(np.random.default_rng(0).normal(size=(16, 16)), dtype)
        n = af.normalize_minmax(x)
        assert float(n.min()) == 0.0 and abs(float(n.max()) - 1.0) < 1e-6
        np.testing.assert_allclose(
            np.asarray(n), (np.asarray(x) - np.asarray(x).min()) / np.ptp(np.asarray(x)), atol=1e-6
        )
        s = af.standardize(x)
        assert abs(float(s.mean())) < 1e-5 and abs(float(s.std()) - 1.0) < 1e-5
        for flat in (jnp.zeros((8, 8), dtype), jnp.full((8, 8), 3.0, dtype)):
            for f in (af.normalize_minmax, af.standardize):
                assert np.all(np.asarray(f(flat)) == 0.0)
                g = jax.grad(lambda a, f=f: jnp.sum(f(a) * jnp.arange(64.0, dtype=dtype).reshape(8, 8)))(flat)
                assert np.all(np.isfinite(np.asarray(g)))


def test_quantize_is_exact_with_straight_through_gradient():
    h = jnp.linspace(0.0, 1.0, 1001)
    for bits in (8, 16):
        levels = 2**bits - 1
        q = np.asarray(af.quantize(h, bits=bits))
        expect = np.round(np.asarray(h) * np.float32(levels)) / np.float32(levels)  # float32, as stored
        np.testing.assert_allclose(q, expect, atol=1e-7)
        g = jax.grad(lambda a, b=bits: jnp.sum(af.quantize(a, bits=b) * 2.0))(h)
        np.testing.assert_array_equal(np.asarray(g), 2.0)
    with pytest.raises(ValueError):
        af.quantize(h, bits=12)


def test_aliasing_warns_once_naming_the_octave():
    octs = [Octave("2d", 1 / 8, 1.0), Octave("2d", 0.4, 0.1)]
    spec = af.height_spec(octs, base_size=64)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert af.check_aliasing(spec, [o.frequency for o in octs], 64) == [1]
        af.check_aliasing(spec, [o.frequency for o in octs], 64)
    msgs = [str(x.message) for x in w]
    assert len(msgs) == 1 and "octave 1" in msgs[0]
    # the same octave at twice the resolution is 0.2 cycles/pixel: no aliasing
    assert af.check_aliasing(spec, [o.frequency for o in octs], 128) == []


def test_aliasing_explanation_power_above_nyquist():
    # The README's claim: simplex noise keeps 99% of its power below ~1.85x its lattice frequency.
    n, s = 512, 1 / 16
    c = np.arange(n) * s
    X, Y = np.meshgrid(c, c)
    v = np.asarray(af.simplex2(X, Y), np.float64)
    p = np.abs(np.fft.fft2(v - v.mean())) ** 2
    fx = np.fft.fftfreq(n, d=s)
    r = np.hypot(*np.meshgrid(fx, fx))
    frac_above = p[r > 1.85].sum() / p.sum()
    assert 0.003 < frac_above < 0.02


def test_supersampling_removes_aliased_power():
    octs = [Octave("2d", 0.45, 1.0)]  # well above the 0.27 threshold
    fields = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for ss in (1, 4, 16):
            spec = af.height_spec(octs, base_size=128, supersample=ss)
            fields[ss] = np.asarray(af.height_field(af.height_params(octs), spec, 128), np.float64)
    # 16x16 samples per pixel is the box-filtered field; 4x4 is much closer to it than one sample
    err1 = np.sqrt(np.mean((fields[1] - fields[16]) ** 2))
    err4 = np.sqrt(np.mean((fields[4] - fields[16]) ** 2))
    assert err4 < 0.3 * err1
