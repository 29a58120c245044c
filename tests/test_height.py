"""Octave height fields against a per-octave NumPy/asphaltfit.simplex oracle, their normalization, degenerate inputs."""

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import DTYPES, finite, precision, weights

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
            fx, fy = (o.frequency * scale / s for s in o.stretch)
            X, Y = np.meshgrid(c * fx + o.offset[0], r * fy + o.offset[1])
            per = tuple(round(o.frequency * base / s) for s in o.stretch) if o.periodic else None
            if o.periodic:
                X = X % per[0]  # offsets are wrapped by the period (exact for periodic noise)
                Y = Y % per[1]
            if o.kind == "2d":
                n = af.simplex2(X, Y, period=per)
            else:
                n = af.simplex3(X, Y, o.z, period=per)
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


def _fold_oracle(amplitude, basis, blends):
    """float64 NumPy fold of the blends, from their definitions (height.combine's docstring)."""
    h = np.zeros(basis.shape[1:])
    for a, b, mode in zip(amplitude, basis, blends, strict=True):
        t = a * b
        h = {"add": h + t, "max": np.maximum(h, t), "min": np.minimum(h, t)}[mode]
    return h


@pytest.mark.parametrize("blends", [("add", "max", "add"), ("max", "add", "min"), ("add", "min", "max")])
def test_blends_match_a_float64_fold_and_keep_gradients_finite(blends):
    rng = np.random.default_rng(7)
    basis = rng.uniform(-1, 1, (3, 16, 16))
    basis[2, :4] = basis[1, :4] * 0.5  # exact ties where a_2 b_2 = a_1 b_1 (amplitudes 0.6 and 0.3 below)
    amps = np.asarray([1.0, 0.3, 0.6])
    with jax.enable_x64():
        got = np.asarray(af.combine(jnp.asarray(amps), jnp.asarray(basis), blends))
        np.testing.assert_allclose(got, _fold_oracle(amps, basis, blends), atol=1e-12)
        g = jax.grad(lambda a: jnp.sum(af.combine(a, jnp.asarray(basis), blends) ** 2))(jnp.asarray(amps))
        assert np.all(np.isfinite(np.asarray(g)))
    got32 = np.asarray(af.combine(jnp.asarray(amps, jnp.float32), jnp.asarray(basis, jnp.float32), blends))
    np.testing.assert_allclose(got32, _fold_oracle(amps, basis, blends), atol=2e-6)
    if "max" in blends:  # a max blend is not a sum: the fold differs from the tensordot somewhere
        assert np.abs(got - np.tensordot(amps, basis, axes=1)).max() > 1e-3


def test_sum_gradient_matches_finite_differences_and_is_the_same_once_vmapped():
    """The all-add sum has a hand-written gradient (one reduction per octave, ``height._weighted_sum``):
    against float64 central differences in both the amplitudes and the basis; and vmapped over amplitudes
    it sums in the same order, so a batch of fits takes the very steps each would take alone."""
    from jax.test_util import check_grads

    rng = np.random.default_rng(8)
    basis = rng.uniform(-1, 1, (3, 12, 10))
    weight = rng.standard_normal((12, 10))
    with jax.enable_x64():
        loss = lambda a, b: jnp.sum(jnp.sin(af.combine(a, b)) * weight)  # noqa: E731
        check_grads(loss, (jnp.asarray([0.7, -0.2, 1.3]), jnp.asarray(basis)), order=1, modes=("rev",), eps=1e-6)
    amps = jnp.asarray(rng.random((4, 3)), jnp.float32)
    b32 = jnp.asarray(basis, jnp.float32)
    grad = jax.grad(lambda a: jnp.sum(jnp.sin(af.combine(a, b32)) * weight.astype(np.float32)))
    one_by_one = np.stack([np.asarray(grad(a)) for a in amps])
    np.testing.assert_array_equal(np.asarray(jax.vmap(grad)(amps)), one_by_one)


def test_all_add_blends_are_the_sum_and_one_spec():
    octs = [Octave("2d", 1 / 8, 1.0), Octave("2d", 1 / 4, 0.5, blend="add")]
    assert af.height_spec(octs, base_size=32) == af.height_spec(octs[:1] + [Octave("2d", 1 / 4, 0.5)], base_size=32)
    with pytest.raises(ValueError, match="blend must be one of"):
        af.height_spec([Octave("2d", 1 / 8, 1.0, blend="sum")], base_size=32)
    with pytest.raises(ValueError, match="supersample = 1"):
        af.height_spec([Octave("2d", 1 / 8, 1.0, blend="max")], base_size=32, supersample=2)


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


STRETCHED = [
    Octave("3d", 1 / 16, 1.0, z=0.37, periodic=True, stretch=(2.0, 1.0), offset=(0.5, 1.5)),
    Octave("2d", 1 / 8, 0.5, periodic=True, stretch=(1.0, 4.0)),
    Octave("2d", 1 / 16, 0.3, stretch=(0.5, 3.0), offset=(2.0, -1.0)),
]


def test_stretched_octaves_match_the_oracle_tile_per_axis_and_stretch_their_spectrum():
    """``stretch = (sx, sy)``: the lattice runs at frequency / s along each axis (the float64 oracle),
    the periods are whole cells per axis (the texture still tiles), and the power spectrum of an
    octave stretched 4x along y has its features 4x longer along y: its mean |k| along each axis, in
    the ratio of the stretches (1 for the unstretched octave)."""
    spec = af.height_spec(STRETCHED, base_size=64)
    assert spec.periods == ((2, 4), (8, 2), (0, 0)) and spec.stretch(1) == (1.0, 4.0)
    field = np.asarray(af.height_field(af.height_params(STRETCHED), spec, 64))
    # float32 against float64: measured max 2.3e-5, all from the periodic 3D kernel (unstretched too,
    # test_noise's float32 bound for it is 1e-4); the 2D octaves alone are within 7e-7
    np.testing.assert_allclose(field, _oracle(STRETCHED, 64, 64, 64), atol=1e-4)
    flat = STRETCHED[1:]
    flat_field = np.asarray(af.height_field(af.height_params(flat), af.height_spec(flat, base_size=64), 64))
    np.testing.assert_allclose(flat_field, _oracle(flat, 64, 64, 64), atol=4e-6)
    periodic = STRETCHED[:2]
    pspec = af.height_spec(periodic, base_size=64)
    tiled = np.asarray(af.noise_basis(af.height_params(periodic), pspec, (64, 64), origin=(64, 64), width=64))
    np.testing.assert_array_equal(tiled, np.asarray(af.noise_basis(af.height_params(periodic), pspec, 64)))

    def mean_k(stretch):
        o = [Octave("2d", 1 / 8, 1.0, periodic=True, stretch=stretch)]
        n = np.asarray(af.noise_basis(af.height_params(o), af.height_spec(o, base_size=256), 256))[0]
        power = np.abs(np.fft.fft2(n - n.mean())) ** 2
        k = np.abs(np.fft.fftfreq(256))
        return (power.sum(0) @ k) / power.sum(), (power.sum(1) @ k) / power.sum()  # along x, along y

    kx, ky = mean_k((1.0, 1.0))
    assert kx / ky == pytest.approx(1.0, rel=0.1)
    kx, ky = mean_k((1.0, 4.0))
    assert kx / ky == pytest.approx(4.0, rel=0.1)


def test_period_validation_names_the_octave():
    with pytest.raises(ValueError, match="octave 0.*whole number"):
        af.height_spec([Octave("2d", 0.013, 1.0, periodic=True)], base_size=64)
    with pytest.raises(ValueError, match="octave 0.*even"):
        af.height_spec([Octave("2d", 3 / 64, 1.0, periodic=True)], base_size=64)
    af.height_spec([Octave("3d", 3 / 64, 1.0, periodic=True)], base_size=64)  # any whole period in 3D
    with pytest.raises(ValueError, match="octave 0.*3 cells along y.*frequency = 8/64"):
        af.height_spec([Octave("2d", 6 / 64, 1.0, periodic=True, stretch=(1.0, 2.0))], base_size=64)
    with pytest.raises(ValueError, match="octave 0.*stretch 3 \\(along x\\)"):
        af.height_spec([Octave("3d", 4 / 64, 1.0, periodic=True, stretch=(3.0, 1.0))], base_size=64)
    with pytest.raises(ValueError, match="octave 0: stretch must be two positive"):
        af.height_spec([Octave("2d", 4 / 64, 1.0, stretch=(0.0, 1.0))], base_size=64)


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
    # docs/noise.md's claim: simplex noise keeps 99% of its power below ~1.85x its lattice frequency.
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


# ============================================================== degenerate inputs (from the hard-case catalogue)
TWO_OCTAVES = (("3d", 1 / 8, 0.3), ("2d", 1 / 4, 0.0))


def _octaves(amps, *, periodic=False, base=16):
    return [
        Octave(kind, freq if not periodic else 4 / base, a, z=z, offset=(0.3, 1.7), periodic=periodic)
        for (kind, freq, z), a in zip(TWO_OCTAVES, amps, strict=True)
    ]


NORMALIZERS = (af.normalize_minmax, af.standardize)


@functools.partial(jax.jit, static_argnums=(1, 2))
def _field_grads(params, spec, shape):
    """The raw field, and the parameter gradients of a fixed weighting of the normalized and of the
    standardized field; jitted (one compile per spec, shape and dtype: amplitudes are traced).

    Both gradients share one backward pass through the noise: the chain rule ``grad(L o field) = vjp(field)(
    grad L)``, exactly what ``jax.grad`` of each loss computes, with the two cotangents ``grad L`` batched (the
    noise's backward pass is most of the compile time). Normalized values are computed eagerly from the raw
    field, see ``_height_case``."""
    w = weights(shape, params.amplitude.dtype)
    raw, pullback = jax.vjp(lambda p: af.height_field(p, spec, shape), params)
    cotangents = jnp.stack(
        [jax.grad(lambda h, normalize=normalize: jnp.sum(w * normalize(h)))(raw) for normalize in NORMALIZERS]
    )
    g = jax.vmap(lambda c: pullback(c)[0])(cotangents)
    g_minmax, g_std = (jax.tree_util.tree_map(lambda leaf, i=i: leaf[i], g) for i in range(len(NORMALIZERS)))
    return raw, g_minmax, g_std


def _height_case(amps, shape, dtype, *, periodic=False, base=16):
    """Normalized field, its parameter gradient, standardized field, its gradient (two octaves, ``amps``)."""
    octs = _octaves(amps, periodic=periodic, base=base)
    spec = af.height_spec(octs, base_size=base)
    with precision(dtype) as dt:
        raw, g, g_std = _field_grads(af.height_params(octs, dtype=dt), spec, tuple(shape))
        return np.asarray(af.normalize_minmax(raw)), g, np.asarray(af.standardize(raw)), g_std


@pytest.mark.slow
def test_height_frequency_at_and_above_nyquist_finite_values_and_gradients():
    """0.5 and 8 cycles/pixel, 2D and 3D, plain and periodic (float32): finite values and gradients."""
    size = 8
    for freq in (0.5, 8.0):
        for kind in ("2d", "3d"):
            for periodic in (False, True):
                where = f"freq {freq:g} cycles/pixel, {kind}, periodic={periodic}"
                octs = [Octave(kind, freq, 1.0, z=0.25, periodic=periodic)]
                spec = af.height_spec(octs, base_size=size)
                params = af.height_params(octs, dtype=jnp.float32)
                v, g, g_std = _field_grads(params, spec, (size, size))
                std = af.standardize(v)
                assert v.dtype == jnp.float32 and v.shape == (size, size), where
                assert finite(v) and np.abs(np.asarray(v)).max() <= 1.0 + 1e-5, where
                if periodic:  # the period fixes the frequency: its gradient is not defined
                    g, g_std = g._replace(frequency=jnp.zeros(1)), g_std._replace(frequency=jnp.zeros(1))
                assert finite(g) and finite(std) and finite(g_std), where


def test_check_aliasing_warns_at_nyquist():
    octs = [Octave("2d", 0.5, 1.0)]
    spec = af.height_spec(octs, base_size=8)
    with pytest.warns(UserWarning, match="aliases"):
        assert af.check_aliasing(spec, [0.5], 8) == [0]


SHAPES = {"1x1": (1, 1), "2x2": (2, 2), "3x3": (3, 3), "1x7": (1, 7), "5x2": (5, 2), "16x16": (16, 16)}
# Suite-time budget: every shape plain in float32; periodic and float64 on the smallest and a non-square one.
TINY_CASES = {
    "float32": [(s, False) for s in SHAPES] + [("1x1", True), ("5x2", True)],
    "float64": [("1x1", False), ("5x2", True)],
}


@pytest.mark.slow
@pytest.mark.parametrize("dtype", DTYPES)
def test_height_tiny_and_non_square_images_finite_values_and_param_gradients(dtype):
    for shape, periodic in TINY_CASES[dtype]:
        where = f"{shape}, periodic={periodic}"
        n, g, std, g_std = _height_case((1.0, 0.5), SHAPES[shape], dtype, periodic=periodic)
        assert n.shape == SHAPES[shape], where
        assert np.isfinite(n).all() and n.min() >= 0.0 and n.max() <= 1.0, where
        assert finite(g) and finite(std) and finite(g_std), where


def _plain_normalize_grad(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """float64 autodiff of the unguarded formula ``sum(w (x - min) / (max - min))`` (distinct values)."""

    def loss(a):
        return jnp.sum(jnp.asarray(w) * (a - jnp.min(a)) / (jnp.max(a) - jnp.min(a)))

    with jax.enable_x64():
        return np.asarray(jax.grad(loss)(jnp.asarray(x, jnp.float64)))


@pytest.mark.parametrize("dtype", DTYPES)
def test_normalize_minmax_gradient_is_the_derivative_and_keeps_shift_and_scale_invariance(dtype):
    """The gradient (through the peak scaling, the guarded division and the clip) against float64
    autodiff of the plain formula ``(x - min) / (max - min)`` on distinct values (float64 to 1e-12,
    float32 to 1e-5 of the largest entry), jitted or not, at scales 1e-20 to 1e25. With tied minima and
    maxima (no derivative there) it is a subgradient that keeps the result's invariances: it sums to 0
    (shifting every pixel changes nothing) and ``sum x_i g_i = 0`` (nor does scaling them); a flat
    field's is 0."""
    rng = np.random.default_rng(11)
    w = rng.standard_normal((23, 17))
    tol = 1e-12 if dtype == "float64" else 1e-5
    with precision(dtype) as dt:
        ours = jax.grad(lambda a: jnp.sum(jnp.asarray(w, dt) * af.normalize_minmax(a)))
        for scale in (1.0, 1e-20, 1e25):
            x = np.asarray(rng.standard_normal((23, 17)) * scale, dt)
            want = _plain_normalize_grad(x, w)
            for got in (ours(jnp.asarray(x)), jax.jit(ours)(jnp.asarray(x))):
                np.testing.assert_allclose(np.asarray(got, np.float64), want, atol=tol * np.abs(want).max())
        tied = np.clip(np.round(rng.standard_normal((23, 17)) * 2) / 2, -1, 1)  # many pixels at the min and max
        g = np.asarray(ours(jnp.asarray(tied, dt)), np.float64)
        assert finite(g) and np.abs(g).max() > 0
        np.testing.assert_allclose(g.sum(), 0.0, atol=tol * np.abs(g).sum())
        np.testing.assert_allclose((g * tied).sum(), 0.0, atol=tol * np.abs(g * tied).sum())
        assert not np.any(np.asarray(ours(jnp.full(w.shape, 0.25, dt))))


def test_normalize_minmax_under_jit_stays_in_the_unit_interval():
    """Without the final clip, the min pixel of this 3x3 field came out -1.5e-8 under jit in float32 (eager:
    exactly 0): XLA rounded h / peak differently for the min and for h - min."""
    octs = _octaves((1.0, 0.5))
    h = af.height_field(af.height_params(octs), af.height_spec(octs, base_size=16), (3, 3))
    n = np.asarray(jax.jit(af.normalize_minmax)(h))
    assert n.min() >= 0.0 and n.max() <= 1.0, (n.min(), n.max() - 1.0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_height_all_amplitudes_zero_gives_zeros_and_zero_gradients(dtype):
    n, g, std, g_std = _height_case((0.0, 0.0), (16, 16), dtype)
    assert np.all(n == 0) and np.all(std == 0)
    assert finite(g) and finite(g_std)
    assert all(np.all(np.asarray(v) == 0) for v in (g.frequency, g.z, g.offset))


def _flat_and_spiky(dt):
    return {
        "constant": jnp.full((8, 8), 3.5, dt),
        "one_pixel": jnp.zeros((8, 8), dt).at[3, 4].set(1.0),
        "two_levels": jnp.asarray(np.indices((8, 8)).sum(0) % 2, dt),
        "1x1": jnp.full((1, 1), -2.0, dt),
    }


@pytest.mark.parametrize("dtype", DTYPES)
def test_normalization_of_flat_and_spiky_fields_finite_with_gradients(dtype):
    with precision(dtype) as dt:
        for case, h in _flat_and_spiky(dt).items():
            for name in ("normalize_minmax", "standardize"):
                f = getattr(af, name)
                out = f(h)
                jac = jax.jacrev(f)(h)
                assert finite(out) and finite(jac), (case, name)
                if case in ("constant", "1x1"):
                    assert np.all(np.asarray(out) == 0), (case, name)
                if case == "one_pixel" and name == "normalize_minmax":
                    assert float(out[3, 4]) == 1.0 and float(jnp.sum(out)) == 1.0
                if case == "two_levels":  # independent oracle: NumPy float64 on the same input
                    x = np.asarray(h, np.float64)
                    ref = (x - x.min()) / np.ptp(x) if name == "normalize_minmax" else (x - x.mean()) / x.std()
                    np.testing.assert_allclose(np.asarray(out, np.float64), ref, atol=1e-6, err_msg=name)


# Amplitude sweep. normalize_minmax divides by the field's peak magnitude first, so it is scale invariant
# over the whole float range (a field counts as flat only when its range is below 4 eps of its peak).
# Values vs float64: atol 2e-6 (measured 8e-7).
AMPS = [1e-30, 1e-20, 1e-10, 1e-3, 1.0, 1e3, 1e10, 1e20, 1e30]


@pytest.mark.parametrize("dtype", DTYPES)
def test_height_amplitude_sweep_values_match_unit_amplitude_and_gradients_finite(dtype):
    ref, *_ = _height_case((1.0, 1.0), (16, 16), "float64")
    for amp in AMPS:
        n, g, std, g_std = _height_case((amp, amp), (16, 16), dtype)
        assert np.isfinite(n).all() and finite(g) and finite(std) and finite(g_std), amp
        np.testing.assert_allclose(n, ref, atol=2e-6, err_msg=f"amplitude {amp:g}")


def test_height_gradients_float32_match_float64():
    """Moderate amplitudes: rtol 1e-3 of the largest gradient component (measured 3e-6)."""
    for amp in (1e-10, 1.0, 1e10):
        _, g32, _, _ = _height_case((amp, amp), (16, 16), "float32")
        _, g64, _, _ = _height_case((amp, amp), (16, 16), "float64")
        for name, a, b in zip(g32._fields, g32, g64, strict=True):
            a, b = np.asarray(a, np.float64), np.asarray(b)
            np.testing.assert_allclose(a, b, atol=1e-3 * max(np.abs(b).max(), 1e-30), err_msg=f"{name}, {amp:g}")


def test_height_gradients_float32_match_float64_at_extreme_amplitudes():
    """Was a bug: d/d(range) = -num * range**-2 underflowed to 0 in float32 for a range ~1e30, silently
    losing the gradient through the min and max pixels. Fixed by normalizing by the peak magnitude first."""
    for amp in (1e-30, 1e30):
        _, g32, _, _ = _height_case((amp, amp), (16, 16), "float32")
        _, g64, _, _ = _height_case((amp, amp), (16, 16), "float64")
        for name in ("frequency", "z", "offset"):
            a, b = np.asarray(getattr(g32, name), np.float64), np.asarray(getattr(g64, name))
            np.testing.assert_allclose(a, b, atol=1e-3 * np.abs(b).max(), err_msg=f"{name}, {amp:g}")


@pytest.mark.parametrize("dtype", DTYPES)
def test_height_one_octave_dominating_by_1e8_keeps_gradient_of_the_small_one(dtype):
    n, g, std, g_std = _height_case((1e8, 1.0), (16, 16), dtype)
    _, g64, _, _ = _height_case((1e8, 1.0), (16, 16), "float64")
    assert np.isfinite(n).all() and finite(g) and finite(std) and finite(g_std)
    # the small octave is below float32 resolution in the values, but its gradients are linear: rtol 1e-3
    np.testing.assert_allclose(np.asarray(g.amplitude[1], np.float64), np.asarray(g64.amplitude[1]), rtol=1e-3)
    np.testing.assert_allclose(np.asarray(g.offset[1], np.float64), np.asarray(g64.offset[1]), rtol=1e-3, atol=1e-12)


@pytest.mark.parametrize("dtype", DTYPES)
def test_quantize_degenerate_heights_finite_straight_through_gradient(dtype):
    with precision(dtype) as dt:
        h = jnp.asarray([[0.0, 1.0, 0.5, 1e-30], [-1.0, 2.0, 1.0 - 1e-7, 0.0]], dt)
        for bits in (8, 16):
            q = af.quantize(h, bits=bits)
            jac = jax.jacrev(lambda x, b=bits: af.quantize(x, bits=b))(h)
            assert finite(q) and finite(jac), bits
            np.testing.assert_array_equal(np.asarray(jac).reshape(8, 8), np.eye(8))


def test_height_refuses_unstable_inputs_before_computing():
    with pytest.raises(ValueError, match="amplitude"):
        af.height_spec([Octave("2d", 0.1, -1.0)], base_size=16)
    with pytest.raises(ValueError, match="amplitude"):
        af.height_spec([Octave("2d", 0.1, float("nan"))], base_size=16)
    with pytest.raises(ValueError, match="frequency"):
        af.height_spec([Octave("2d", 0.0, 1.0)], base_size=16)
    with pytest.raises(ValueError, match="frequency"):
        af.height_spec([Octave("2d", float("inf"), 1.0)], base_size=16)
    with pytest.raises(ValueError, match="at least one octave"):
        af.height_spec([], base_size=16)
    octs = [Octave("2d", 0.1, 1.0)]
    with pytest.raises(ValueError, match="shape"):
        af.height_field(af.height_params(octs), af.height_spec(octs, base_size=16), (0, 4))
    with pytest.raises(ValueError, match="bits"):
        af.quantize(jnp.zeros((2, 2)), bits=4)
