"""Catalogue of degenerate inputs: each case checks finite values and gradients in float32 and float64.

Every test id says what it checks. Float64 runs inside ``jax.enable_x64()``; where a float64 reference makes
sense the float32 result is compared with it under a tolerance stated next to the case (``TOL``), measured on
this code and given ~2-3x headroom. The table in the module's final report lists them all.

Cases that cannot be made stable must refuse with a ``ValueError`` (or ``UserError`` for files) before any
computation; those are tested too.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import asphaltfit as af
from asphaltfit._src import config as config_lib
from asphaltfit._src import height as H
from asphaltfit._src import shading
from asphaltfit._src.errors import UserError
from asphaltfit._src.fit import make_fit
from asphaltfit._src.images import read_image
from asphaltfit._src.normals import STENCILS, normal_map
from asphaltfit._src.scene import Camera, Light, default_scene, render
from asphaltfit._src.stats import AVAILABLE_STATS, MIN_SIZE, image_stats, stat_distance

ROOT = Path(__file__).resolve().parents[1]
DTYPES = ("float32", "float64")
HYP = settings(max_examples=20, deadline=None, derandomize=True)


@contextlib.contextmanager
def precision(name: str):
    """float64 needs x64 switched on; float32 runs with the default config."""
    if name == "float64":
        with jax.enable_x64():
            yield jnp.float64
    else:
        yield jnp.float32


def _finite(tree) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(v)))) for v in jax.tree_util.tree_leaves(tree))


def _weights(shape, dtype):
    """A fixed, non-symmetric weighting so sum(w * f) has a non-trivial gradient."""
    n = int(np.prod(shape))
    return jnp.asarray(np.cos(np.arange(n) * 0.7).reshape(shape), dtype)


# ================================================================================================= noise
# |f32 - f64| over 4096 random points in [c, c + 10)^2 (z in [0, 10)), measured on this code:
#   c = 1e4: 2D glm 0.0055, 3D glm 0.0063, 3D fixed 0.0075, 2D periodic 0.0028  -> bound 0.02
#   c = 1e6: 0.51 / 0.54 / 0.52 / 0.18 (float32 keeps 1/16 cell)                   -> only range & finiteness
FAR_TOL = {1e2: 2e-4, 1e3: 2e-3, 1e4: 2e-2}
NOISES = {
    "simplex2": lambda x, y, z: af.simplex2(x, y),
    "simplex2_periodic": lambda x, y, z: af.simplex2(x, y, period=(16, 16)),
    "simplex3_glm": lambda x, y, z: af.simplex3(x, y, z),
    "simplex3_fixed": lambda x, y, z: af.simplex3(x, y, z, variant="fixed"),
    "simplex3_periodic": lambda x, y, z: af.simplex3(x, y, z, period=(16, 16, 16)),
}


def _points(c, n=4096, seed=0):
    rng = np.random.default_rng(seed)
    return c + rng.uniform(0, 10, n), c + rng.uniform(0, 10, n), rng.uniform(0, 10, n)


@pytest.mark.parametrize("noise", list(NOISES))
@pytest.mark.parametrize("c", list(FAR_TOL), ids=lambda c: f"origin{c:g}")
def test_noise_far_from_origin_float32_within_stated_tolerance_of_float64(noise, c):
    x, y, z = _points(c)
    f32 = np.asarray(NOISES[noise](*(jnp.asarray(a, jnp.float32) for a in (x, y, z))))
    with jax.enable_x64():
        f64 = np.asarray(NOISES[noise](*(jnp.asarray(a, jnp.float64) for a in (x, y, z))))
    assert np.isfinite(f32).all()
    assert np.abs(f32 - f64).max() < FAR_TOL[c]


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("noise", list(NOISES))
@pytest.mark.parametrize("c", [1e6], ids=lambda c: f"origin{c:g}")
def test_noise_far_from_origin_values_in_range_and_gradients_finite(noise, c, dtype):
    x, y, z = _points(c, n=256)
    with precision(dtype) as dt:
        args = tuple(jnp.asarray(a, dt) for a in (x, y, z))
        f = NOISES[noise]
        v = np.asarray(f(*args))
        grads = jax.grad(lambda *a: jnp.sum(f(*a)), argnums=(0, 1, 2))(*args)
    assert np.isfinite(v).all() and np.abs(v).max() <= 1.0 + 1e-5
    assert _finite(grads)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("offset", [1e6 + 0.37, -1e6 + 0.37, 123456.789])
def test_wrap_offset_keeps_float32_periodic_noise_equal_to_float64_unwrapped(offset, dim):
    period = 16
    rng = np.random.default_rng(1)
    x, y, z = rng.uniform(0, 3, (3, 512))
    wrapped = af.wrap_offset(offset, period)
    assert 0.0 <= wrapped < period
    if dim == 2:
        f = lambda a, b, c: af.simplex2(a, b, period=(period, period))  # noqa: E731
    else:
        f = lambda a, b, c: af.simplex3(a, b, c, period=(period, period, period))  # noqa: E731
    f32 = np.asarray(f(*(jnp.asarray(a, jnp.float32) for a in (x + wrapped, y + wrapped, z))))
    with jax.enable_x64():
        f64 = np.asarray(f(*(jnp.asarray(a, jnp.float64) for a in (x + offset, y + offset, z))))
    # float32 at coordinates < 20: measured max error 2.1e-5 (3D), 4e-6 (2D). Bound: 1e-4.
    np.testing.assert_allclose(f32, f64, atol=1e-4)


def test_wrap_offset_without_period_is_identity():
    assert af.wrap_offset(1e6 + 0.5, 0) == 1e6 + 0.5


@pytest.mark.parametrize("dtype", ["float32"])
@pytest.mark.parametrize("kind", ["2d", "3d"])
@pytest.mark.parametrize("periodic", [False, True], ids=["plain", "periodic"])
@pytest.mark.parametrize("freq", [0.5, 8.0], ids=lambda f: f"freq{f:g}cpp")
def test_height_frequency_at_and_above_nyquist_finite_values_and_gradients(freq, periodic, kind, dtype):
    size = 8
    octs = [H.Octave(kind, freq, 1.0, z=0.25, periodic=periodic)]
    spec = H.height_spec(octs, base_size=size)
    with precision(dtype) as dt:
        params = H.height_params(octs, dtype=dt)
        w = _weights((size, size), dt)

        def loss(p):
            return jnp.sum(w * H.normalize_minmax(H.height_field(p, spec, size)))

        v = H.height_field(params, spec, size)
        g = jax.grad(loss)(params)
    assert _finite(v) and np.abs(np.asarray(v)).max() <= 1.0 + 1e-5
    grads = g if not periodic else g._replace(frequency=jnp.zeros(1))  # period fixes frequency
    assert _finite(grads)


def test_check_aliasing_warns_at_nyquist():
    octs = [H.Octave("2d", 0.5, 1.0)]
    spec = H.height_spec(octs, base_size=8)
    with pytest.warns(UserWarning, match="aliases"):
        assert H.check_aliasing(spec, [0.5], 8) == [0]


# Lattice vertices in a z = k slice. GLM lattice: integer points with x + y + z = 0 mod 3 (the unskew of
# an integer point I is I - sum(I)/6, integer iff sum(I) = 0 mod 6). psrdnoise3 BCC lattice: every integer
# point (and every all-half-integer one).
def _glm_vertices(k):
    pts = [(x, y) for x in range(-3, 4) for y in range(-3, 4) if (x + y + k) % 3 == 0]
    return np.asarray(pts, np.float64).T


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("k", [0, 1, 2, -1, 5])
def test_simplex3_fixed_zero_at_vertices_on_lattice_plane(k, dtype):
    vx, vy = _glm_vertices(k)
    with precision(dtype) as dt:
        v = np.asarray(
            af.simplex3(jnp.asarray(vx, dt), jnp.asarray(vy, dt), jnp.asarray(float(k), dt), variant="fixed")
        )
    # GLM vertices (multiples of 1/6) are not representable in binary: half an ulp of a coordinate below
    # 8 (float32: 4.8e-7) times the kernel's largest slope (< 8) bounds the value at the rounded vertex.
    np.testing.assert_allclose(v, 0.0, atol=4e-6 if dtype == "float32" else 1e-12)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("k", [0, 1, 2, -1, 5])
def test_simplex3_periodic_zero_at_vertices_on_lattice_plane(k, dtype):
    gx, gy = np.meshgrid(np.arange(-4.0, 5.0), np.arange(-4.0, 5.0))
    with precision(dtype) as dt:
        v = np.asarray(
            af.simplex3(jnp.asarray(gx, dt), jnp.asarray(gy, dt), jnp.asarray(float(k), dt), period=(8, 8, 8))
        )
    np.testing.assert_allclose(v, 0.0, atol=1e-6)


# Continuity: along lines in the slice, adjacent samples h apart differ by at most L * h + tol. Measured
# max slope of the fixed / periodic kernels over these lines: < 8 (fixed), < 6 (periodic); bound L = 16.
# GLM's kernel (radius 0.6) jumps up to ~0.1 across simplex faces, so the glm variant is only checked finite.
def _slice_lines(k, n=4001):
    t = np.linspace(-3.0, 3.0, n)
    lines = [(t, np.full_like(t, 0.0)), (t, np.full_like(t, 0.5)), (t, t * 0.5 + 0.1), (t, -t)]
    return t[1] - t[0], [(x, y, np.full_like(t, float(k))) for x, y in lines]


CONTINUOUS = {
    "fixed": lambda x, y, z: af.simplex3(x, y, z, variant="fixed"),
    "periodic": lambda x, y, z: af.simplex3(x, y, z, period=(8, 8, 8)),
}


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("variant", list(CONTINUOUS))
@pytest.mark.parametrize("k", [0, 1, 3])
def test_simplex3_continuous_on_lattice_plane_slices(k, variant, dtype):
    step, lines = _slice_lines(k)
    with precision(dtype) as dt:
        for x, y, z in lines:
            v = np.asarray(CONTINUOUS[variant](*(jnp.asarray(a, dt) for a in (x, y, z))), np.float64)
            assert np.isfinite(v).all()
            assert np.abs(np.diff(v)).max() < 16.0 * step + 1e-5


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("k", [0, 1, 2])
def test_simplex3_glm_tie_quirk_on_lattice_plane_is_finite(k, dtype):
    """GLM picks a simplex the point is not in where the three cell coordinates tie (see ``_glm3``): the
    value at a vertex is then not 0 (up to ~0.7), but stays finite and in range; gradients are finite."""
    vx, vy = _glm_vertices(k)
    step, lines = _slice_lines(k, n=601)
    with precision(dtype) as dt:
        args = (jnp.asarray(vx, dt), jnp.asarray(vy, dt), jnp.full(vx.shape, float(k), dt))
        v = np.asarray(af.simplex3(*args))
        g = jax.grad(lambda *a: jnp.sum(af.simplex3(*a)), argnums=(0, 1, 2))(*args)
        for x, y, z in lines:
            w = np.asarray(af.simplex3(*(jnp.asarray(a, dt) for a in (x, y, z))))
            assert np.isfinite(w).all() and np.abs(w).max() <= 1.0 + 1e-5
    assert np.isfinite(v).all() and np.abs(v).max() <= 1.0
    assert _finite(g)


@HYP
@given(
    mag=st.sampled_from([0.0, 1.0, 1e2, 1e4, 1e6]),
    sign=st.sampled_from([-1.0, 1.0]),
    frac=st.tuples(*(st.floats(0, 1) for _ in range(3))),
    noise=st.sampled_from(sorted(NOISES)),
)
def test_property_noise_values_in_range_and_gradients_finite_float32(mag, sign, frac, noise):
    x, y, z = (jnp.asarray([sign * mag + 7.0 * f], jnp.float32) for f in frac)
    f = NOISES[noise]
    v = f(x, y, z)
    g = jax.grad(lambda *a: jnp.sum(f(*a)), argnums=(0, 1, 2))(x, y, z)
    assert _finite(v) and float(jnp.max(jnp.abs(v))) <= 1.0 + 1e-5
    assert _finite(g)


def test_noise_refuses_bad_period_and_variant_before_computing():
    with pytest.raises(ValueError, match="even"):
        af.simplex2(0.1, 0.2, period=(4, 3))
    with pytest.raises(ValueError, match="non-negative integers"):
        af.simplex2(0.1, 0.2, period=2.5)
    with pytest.raises(ValueError, match="variant"):
        af.simplex3(0.1, 0.2, 0.3, variant="nope")
    with pytest.raises(ValueError, match="fixed"):
        af.simplex3(0.1, 0.2, 0.3, period=4, variant="fixed")


# ================================================================================================ heights
TWO_OCTAVES = (("3d", 1 / 8, 0.3, False), ("2d", 1 / 4, 0.0, False))


def _octaves(amps, *, periodic=False, base=16):
    out = []
    for (kind, freq, z, _), a in zip(TWO_OCTAVES, amps, strict=True):
        out.append(H.Octave(kind, freq if not periodic else 4 / base, a, z=z, offset=(0.3, 1.7), periodic=periodic))
    return out


def _height_loss(spec, shape, dt):
    w = _weights(shape, dt)

    def loss(p):
        return jnp.sum(w * H.normalize_minmax(H.height_field(p, spec, shape)))

    return loss


def _height_case(amps, shape, dtype, *, periodic=False, base=16):
    octs = _octaves(amps, periodic=periodic, base=base)
    spec = H.height_spec(octs, base_size=base)
    with precision(dtype) as dt:
        params = H.height_params(octs, dtype=dt)
        loss = _height_loss(spec, shape, dt)
        n = H.normalize_minmax(H.height_field(params, spec, shape))
        g = jax.grad(loss)(params)
        std = H.standardize(H.height_field(params, spec, shape))
        g_std = jax.grad(lambda p: jnp.sum(_weights(shape, dt) * H.standardize(H.height_field(p, spec, shape))))(params)
    return np.asarray(n), g, np.asarray(std), g_std


SHAPES = {"1x1": (1, 1), "2x2": (2, 2), "3x3": (3, 3), "1x7": (1, 7), "5x2": (5, 2), "16x16": (16, 16)}


# Suite-time budget: every shape plain in float32; periodic and float64 on the smallest and a non-square one.
@pytest.mark.parametrize(
    ("shape", "periodic", "dtype"),
    [(s, False, "float32") for s in SHAPES]
    + [("1x1", True, "float32"), ("5x2", True, "float32"), ("1x1", False, "float64"), ("5x2", True, "float64")],
)
def test_height_tiny_and_non_square_images_finite_values_and_param_gradients(shape, periodic, dtype):
    n, g, std, g_std = _height_case((1.0, 0.5), SHAPES[shape], dtype, periodic=periodic)
    assert n.shape == SHAPES[shape]
    assert np.isfinite(n).all() and n.min() >= 0.0 and n.max() <= 1.0
    assert _finite(g) and _finite(std) and _finite(g_std)


@pytest.mark.parametrize("dtype", DTYPES)
def test_height_all_amplitudes_zero_gives_zeros_and_zero_gradients(dtype):
    n, g, std, g_std = _height_case((0.0, 0.0), (16, 16), dtype)
    assert np.all(n == 0) and np.all(std == 0)
    assert _finite(g) and _finite(g_std)
    assert all(np.all(np.asarray(v) == 0) for v in (g.frequency, g.z, g.offset))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("fn", ["normalize_minmax", "standardize"])
@pytest.mark.parametrize("case", ["constant", "one_pixel", "two_levels", "1x1"])
def test_normalization_of_flat_and_spiky_fields_finite_with_gradients(case, fn, dtype):
    f = getattr(H, fn)
    with precision(dtype) as dt:
        h = {
            "constant": jnp.full((8, 8), 3.5, dt),
            "one_pixel": jnp.zeros((8, 8), dt).at[3, 4].set(1.0),
            "two_levels": jnp.asarray(np.indices((8, 8)).sum(0) % 2, dt),
            "1x1": jnp.full((1, 1), -2.0, dt),
        }[case]
        out = f(h)
        jac = jax.jacrev(f)(h)
    assert _finite(out) and _finite(jac)
    if case in ("constant", "1x1"):
        assert np.all(np.asarray(out) == 0)
    if case == "one_pixel" and fn == "normalize_minmax":
        assert float(out[3, 4]) == 1.0 and float(jnp.sum(out)) == 1.0


# Amplitude sweep. normalize_minmax divides by the field's peak magnitude first, so it is scale invariant
# over the whole float range (a field counts as flat only when its range is below 4 eps of its peak).
# Values vs float64: atol 2e-6 (measured 8e-7).
AMPS = [1e-30, 1e-20, 1e-10, 1e-3, 1.0, 1e3, 1e10, 1e20, 1e30]


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("amp", AMPS, ids=lambda a: f"amp{a:g}")
def test_height_amplitude_sweep_values_match_unit_amplitude_and_gradients_finite(amp, dtype):
    n, g, std, g_std = _height_case((amp, amp), (16, 16), dtype)
    ref, *_ = _height_case((1.0, 1.0), (16, 16), "float64")
    assert np.isfinite(n).all() and _finite(g) and _finite(std) and _finite(g_std)
    np.testing.assert_allclose(n, ref, atol=2e-6)


# Gradients vs float64 for moderate amplitudes: rtol 1e-3 of the largest gradient component (measured 3e-6).
@pytest.mark.parametrize("amp", [1e-10, 1.0, 1e10], ids=lambda a: f"amp{a:g}")
def test_height_gradients_float32_match_float64(amp):
    _, g32, _, _ = _height_case((amp, amp), (16, 16), "float32")
    _, g64, _, _ = _height_case((amp, amp), (16, 16), "float64")
    for a, b in zip(g32, g64, strict=True):
        a, b = np.asarray(a, np.float64), np.asarray(b)
        np.testing.assert_allclose(a, b, atol=1e-3 * max(np.abs(b).max(), 1e-30))


# Was a bug: d/d(range) = -num * range**-2 underflowed to 0 in float32 for a range ~1e30, silently losing
# the gradient through the min and max pixels. Fixed by normalizing by the peak magnitude first.
@pytest.mark.parametrize("amp", [1e-30, 1e30], ids=lambda a: f"amp{a:g}")
def test_height_gradients_float32_match_float64_at_extreme_amplitudes(amp):
    _, g32, _, _ = _height_case((amp, amp), (16, 16), "float32")
    _, g64, _, _ = _height_case((amp, amp), (16, 16), "float64")
    for name in ("frequency", "z", "offset"):
        a, b = np.asarray(getattr(g32, name), np.float64), np.asarray(getattr(g64, name))
        np.testing.assert_allclose(a, b, atol=1e-3 * np.abs(b).max())


@pytest.mark.parametrize("dtype", DTYPES)
def test_height_one_octave_dominating_by_1e8_keeps_gradient_of_the_small_one(dtype):
    n, g, std, g_std = _height_case((1e8, 1.0), (16, 16), dtype)
    _, g64, _, _ = _height_case((1e8, 1.0), (16, 16), "float64")
    assert np.isfinite(n).all() and _finite(g) and _finite(std) and _finite(g_std)
    # the small octave is below float32 resolution in the values, but its gradients are linear: rtol 1e-3
    np.testing.assert_allclose(np.asarray(g.amplitude[1], np.float64), np.asarray(g64.amplitude[1]), rtol=1e-3)
    np.testing.assert_allclose(np.asarray(g.offset[1], np.float64), np.asarray(g64.offset[1]), rtol=1e-3, atol=1e-12)


@pytest.mark.parametrize("dtype", DTYPES)
def test_quantize_degenerate_heights_finite_straight_through_gradient(dtype):
    with precision(dtype) as dt:
        h = jnp.asarray([[0.0, 1.0, 0.5, 1e-30], [-1.0, 2.0, 1.0 - 1e-7, 0.0]], dt)
        for bits in (8, 16):
            q = H.quantize(h, bits=bits)
            jac = jax.jacrev(lambda x, b=bits: H.quantize(x, bits=b))(h)
            assert _finite(q) and _finite(jac)
            np.testing.assert_array_equal(np.asarray(jac).reshape(8, 8), np.eye(8))


def test_height_refuses_unstable_inputs_before_computing():
    with pytest.raises(ValueError, match="amplitude"):
        H.height_spec([H.Octave("2d", 0.1, -1.0)], base_size=16)
    with pytest.raises(ValueError, match="amplitude"):
        H.height_spec([H.Octave("2d", 0.1, float("nan"))], base_size=16)
    with pytest.raises(ValueError, match="frequency"):
        H.height_spec([H.Octave("2d", 0.0, 1.0)], base_size=16)
    with pytest.raises(ValueError, match="frequency"):
        H.height_spec([H.Octave("2d", float("inf"), 1.0)], base_size=16)
    with pytest.raises(ValueError, match="at least one octave"):
        H.height_spec([], base_size=16)
    with pytest.raises(ValueError, match="shape"):
        octs = [H.Octave("2d", 0.1, 1.0)]
        H.height_field(H.height_params(octs), H.height_spec(octs, base_size=16), (0, 4))
    with pytest.raises(ValueError, match="bits"):
        H.quantize(jnp.zeros((2, 2)), bits=4)


# ================================================================================================ normals
def _height_image(case, dt):
    r, c = np.indices((8, 8))
    return {
        "flat": jnp.zeros((8, 8), dt),
        "cliff": jnp.asarray(c >= 4, dt),
        "spike": jnp.zeros((8, 8), dt).at[4, 4].set(1.0),
        "checker": jnp.asarray((r + c) % 2, dt),
        "1x1": jnp.ones((1, 1), dt),
        "2x2": jnp.asarray([[0.0, 1.0], [1.0, 0.0]], dt),
        "3x3": jnp.asarray(np.arange(9.0).reshape(3, 3) % 2, dt),
        "1x5": jnp.asarray([[0.0, 1.0, 0.0, 1.0, 1.0]], dt),
    }[case]


@functools.cache
def _normal_grad(stencil, wrap):
    return jax.jit(
        jax.grad(lambda a, b, w: jnp.sum(w * normal_map(a, depth=b, stencil=stencil, wrap=wrap)), argnums=(0, 1))
    )


NORMAL_CASES = ["flat", "cliff", "spike", "checker", "1x1", "2x2", "3x3", "1x5"]
# |n| - 1: float32 3e-7 measured -> 2e-6; float64 -> 1e-12.
UNIT_TOL = {"float32": 2e-6, "float64": 1e-12}


def _normal_grid():
    # Suite-time budget: every case for triangles8 (the original's) and sobel5 (the widest footprint);
    # the other stencils on the cliff, the spike and the 1x1 image; float64 on cliff, 1x1, 2x2.
    out = []
    for stencil in STENCILS:
        cases = NORMAL_CASES if stencil in ("triangles8", "sobel5") else ["cliff", "spike", "1x1"]
        for case in cases:
            for dtype in ("float32",) + (
                ("float64",) if case in ("cliff", "1x1", "2x2") and stencil == "triangles8" else ()
            ):
                for wrap in (True, False):
                    for depth in (0.0, 1e4) if wrap else (1.0,):
                        out.append(
                            pytest.param(
                                stencil,
                                case,
                                dtype,
                                wrap,
                                depth,
                                id=f"{stencil}-{case}-{dtype}-{'wrap' if wrap else 'clamp'}-depth{depth:g}",
                            )
                        )
    return out


@pytest.mark.parametrize(("stencil", "case", "dtype", "wrap", "depth"), _normal_grid())
def test_normal_map_degenerate_heights_unit_length_with_finite_gradients(stencil, case, dtype, wrap, depth):
    with precision(dtype) as dt:
        h = _height_image(case, dt)
        d = jnp.asarray(depth, dt)
        n = normal_map(h, depth=d, stencil=stencil, wrap=wrap)
        w = _weights(n.shape, dt)
        gh, gd = _normal_grad(stencil, wrap)(h, d, w)
    n = np.asarray(n, np.float64)
    assert n.shape == h.shape + (3,)
    assert np.isfinite(n).all() and _finite(gh) and _finite(gd)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=UNIT_TOL[dtype])
    assert (n[..., 2] > 0).all()  # a height field's normal never points into the surface
    if depth == 0.0 or case == "flat":
        np.testing.assert_allclose(n, np.broadcast_to([0.0, 0.0, 1.0], n.shape), atol=UNIT_TOL[dtype])


@pytest.mark.parametrize("stencil", STENCILS)
def test_normal_map_cliff_depth_1e4_float32_matches_float64(stencil):
    """A 0 -> 1 step at depth 1e4: normals nearly horizontal; float32 within 1e-5 of float64 (measured 1e-7)."""
    with jax.enable_x64():
        ref = np.asarray(normal_map(_height_image("cliff", jnp.float64), depth=1e4, stencil=stencil))
    got = np.asarray(normal_map(_height_image("cliff", jnp.float32), depth=1e4, stencil=stencil), np.float64)
    np.testing.assert_allclose(got, ref, atol=1e-5)


@HYP
@given(
    seed=st.integers(0, 2**31 - 1),
    log_depth=st.floats(-6, 6),
    scale=st.sampled_from([0.0, 1e-20, 1.0, 1e10]),
    stencil=st.sampled_from(STENCILS),
    wrap=st.booleans(),
)
def test_property_normal_map_unit_length_and_finite_gradients(seed, log_depth, scale, stencil, wrap):
    h = jnp.asarray(np.random.default_rng(seed).random((5, 6)) * scale, jnp.float32)
    d = jnp.asarray(10.0**log_depth, jnp.float32)
    n = normal_map(h, depth=d, stencil=stencil, wrap=wrap)
    gh, gd = jax.grad(
        lambda a, b: jnp.sum(normal_map(a, depth=b, stencil=stencil, wrap=wrap)[..., :2]), argnums=(0, 1)
    )(h, d)
    assert _finite(n) and _finite(gh) and _finite(gd)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(n, np.float64), axis=-1), 1.0, atol=2e-6)


def test_normal_map_refuses_bad_inputs_before_computing():
    with pytest.raises(ValueError, match="float"):
        normal_map(jnp.zeros((4, 4), jnp.uint8))
    with pytest.raises(ValueError, match=r"\[H, W\]"):
        normal_map(jnp.zeros((4,)))
    with pytest.raises(ValueError, match="stencil"):
        normal_map(jnp.zeros((4, 4)), stencil="sobel7")
    with pytest.raises(ValueError, match="scalar"):
        normal_map(jnp.zeros((4, 4)), depth=jnp.ones(2))


# ================================================================================================ shading
# Directions toward the light / camera at grazing angles and below the horizon (world +y is up).
GRAZING = {
    "overhead": (0.0, 1.0, 0.0),
    "grazing_1e-3": (1.0, 1e-3, 0.0),
    "grazing_1e-7": (1.0, 1e-7, 0.0),
    "horizon": (1.0, 0.0, 0.0),
    "below_1e-7": (1.0, -1e-7, 0.0),
    "below": (0.3, -1.0, 0.2),
    "nadir": (0.0, -1.0, 0.0),
    "zero_length": (0.0, 0.0, 0.0),
}


def _normals_world(dt):
    n_tan = normal_map(_height_image("cliff", dt), depth=3.0, stencil="sobel3")
    t, b, nn = shading.road_tangent_frame(dt)
    return shading.tangent_to_world(n_tan, t, b, nn)


def _bp(n, v, ld, lc, s):
    return shading.blinn_phong(
        n, v, ld, lc, base_color=jnp.full((3,), 0.2, n.dtype), ambient=0.1, specular_strength=0.5, shininess=s
    )


@jax.jit
def _bp_value_and_grad(*args):
    out = _bp(*args)
    w = _weights(out.shape, out.dtype)
    return out, jax.grad(lambda *a: jnp.sum(w * _bp(*a)), argnums=(0, 1, 2, 3, 4))(*args)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shininess", [1.0, 32.0, 1e4], ids=lambda s: f"shin{s:g}")
@pytest.mark.parametrize("view", list(GRAZING), ids=lambda v: f"view_{v}")
@pytest.mark.parametrize("light", list(GRAZING), ids=lambda v: f"light_{v}")
def test_blinn_phong_grazing_and_below_horizon_finite_values_and_gradients(light, view, shininess, dtype):
    with precision(dtype) as dt:
        normal = _normals_world(dt)
        args = (
            normal,
            jnp.asarray(GRAZING[view], dt),
            jnp.asarray([GRAZING[light]], dt),
            jnp.asarray([[1.0, 0.9, 0.8]], dt),
            jnp.asarray(shininess, dt),
        )

        def f(n, v, ld, lc, s):
            return shading.blinn_phong(
                n,
                v,
                ld,
                lc,
                base_color=jnp.asarray([0.2, 0.2, 0.2], dt),
                ambient=0.1,
                specular_strength=0.5,
                shininess=s,
            )

        out, grads = _bp_value_and_grad(*args)
    out = np.asarray(out)
    assert np.isfinite(out).all() and (out >= 0).all()
    assert _finite(grads)
    if light in ("nadir", "zero_length"):  # light straight below / no direction: ambient only
        np.testing.assert_allclose(out, 0.2 * 0.1, rtol=1e-5)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shininess", [1.0, 1e4], ids=lambda s: f"shin{s:g}")
def test_blinn_specular_n_dot_h_zero_gives_zero_and_finite_gradients(shininess, dtype):
    """N = +z, L = (1, 0, 0.5), V = (1, 0, -0.5): H = +x is perpendicular to N while N.L > 0."""
    with precision(dtype) as dt:
        args = (
            jnp.asarray([[0.0, 0.0, 1.0]], dt),
            jnp.asarray([1.0, 0.0, -0.5], dt),
            jnp.asarray([[1.0, 0.0, 0.5]], dt),
            jnp.ones((1, 3), dt),
            jnp.asarray(shininess, dt),
        )
        f = lambda n, v, ld, lc, s: shading.blinn_specular(n, v, ld, lc, shininess=s)  # noqa: E731
        out = f(*args)
        grads = jax.grad(lambda *a: jnp.sum(f(*a)), argnums=(0, 1, 2, 3, 4))(*args)
    assert np.all(np.asarray(out) == 0) and _finite(grads)


@pytest.mark.parametrize("dtype", DTYPES)
def test_blinn_specular_light_opposite_viewer_zero_half_vector_finite(dtype):
    with precision(dtype) as dt:
        args = (
            jnp.asarray([[0.0, 1.0, 0.0]], dt),
            jnp.asarray([1.0, 0.0, 0.0], dt),
            jnp.asarray([[-1.0, 0.0, 0.0]], dt),
            jnp.ones((1, 3), dt),
        )
        f = lambda n, v, ld, lc: shading.blinn_specular(n, v, ld, lc, shininess=1e4)  # noqa: E731
        out = f(*args)
        grads = jax.grad(lambda *a: jnp.sum(f(*a)), argnums=(0, 1, 2, 3))(*args)
    assert np.all(np.asarray(out) == 0) and _finite(grads)


@pytest.mark.parametrize("dtype", DTYPES)
def test_safe_pow_at_zero_one_and_huge_exponent_against_float64(dtype):
    x = np.asarray([0.0, 1e-40 if dtype == "float64" else 0.0, 1e-19, 1e-10, 0.5, 0.999, 1.0, 1.0 - 1e-7])
    p = np.asarray([1.0, 2.0, 32.0, 1e4])
    with precision(dtype) as dt:
        xs, ps = jnp.asarray(x, dt)[:, None], jnp.asarray(p, dt)[None, :]
        v = shading.safe_pow(jnp.broadcast_to(xs, (8, 4)), ps)
        gx, gp = jax.grad(lambda a, b: jnp.sum(shading.safe_pow(jnp.broadcast_to(a, (8, 4)), b)), argnums=(0, 1))(
            xs, ps
        )
    assert _finite(v) and _finite(gx) and _finite(gp)
    ref = np.power(x[:, None], p[None, :])
    np.testing.assert_allclose(np.asarray(v, np.float64), ref, rtol=2e-3 if dtype == "float32" else 1e-10, atol=1e-18)


def _scene_grad(scene, tex):
    leaves, treedef = jax.tree_util.tree_flatten(scene)
    dt = tex["normal"].dtype
    arrs = [jnp.asarray(v, dt) for v in leaves]

    def f(a, n):
        img = render(jax.tree_util.tree_unflatten(treedef, a), {"normal": n})
        return jnp.sum(img * _weights(img.shape, dt))

    return render(scene, tex), jax.grad(f, argnums=(0, 1))(arrs, tex["normal"])


CAMERAS = {
    "default": Camera(),
    "grazing_1e-3": Camera(position=(0.0, 1e-3, 0.0), look_at=(0.0, 0.0, -8.0)),
    "grazing_1e-6": Camera(position=(0.0, 1e-6, 0.0), look_at=(0.0, 0.0, -8.0)),
    "on_road": Camera(position=(0.0, 0.0, 0.0), look_at=(0.0, 0.0, -8.0)),
    "below_road": Camera(position=(0.0, -1.0, 0.0), look_at=(0.0, 0.0, -8.0)),
    "looking_up": Camera(position=(0.0, 1.6, 0.0), look_at=(0.0, 10.0, -1.0)),
    "straight_down": Camera(position=(0.0, 2.0, 0.0), look_at=(0.0, 0.0, 0.0)),
    "fov_179": Camera(fov_deg=179.0),
    "topdown": Camera(kind="topdown"),
}
LIGHTS = {
    "default": (Light(),),
    "grazing": (Light(direction=(1.0, 1e-7, 0.0)),),
    "below": (Light(direction=(0.0, -1.0, 0.2)),),
    "two_mixed": (Light(direction=(0.3, -0.01, -1.0)), Light(direction=(0.0, 1.0, 0.0))),
    "none": (),
}


@pytest.mark.parametrize(
    ("camera", "lights", "dtype"),
    [(c, "default", "float32") for c in CAMERAS]
    + [("grazing_1e-6", li, "float32") for li in LIGHTS if li != "default"]
    + [("grazing_1e-6", "grazing", "float64"), ("topdown", "two_mixed", "float64")],
)
def test_render_grazing_cameras_and_lights_finite_values_and_gradients(camera, lights, dtype):
    shininess = 1e4 if dtype == "float32" else 32.0
    scene = dataclasses.replace(
        default_scene(), width=12, height=8, camera=CAMERAS[camera], lights=LIGHTS[lights], shininess=shininess
    )
    with precision(dtype) as dt:
        tex = {"normal": normal_map(_height_image("cliff", dt), depth=1e4, stencil="triangles8")}
        img, (g_scene, g_tex) = _scene_grad(scene, tex)
    assert np.isfinite(np.asarray(img)).all()
    assert _finite(g_scene) and _finite(g_tex)
    if camera in ("below_road", "on_road", "looking_up"):
        np.testing.assert_allclose(np.asarray(img), np.broadcast_to(scene.background, img.shape), rtol=1e-6)


# ============================================================================================== statistics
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


def _normals_of(case, dt):
    h = _stat_image(case, dt)
    return normal_map(h, depth=4.0)


@pytest.mark.parametrize(
    ("case", "kind", "dtype"),
    [(c, k, "float32") for c in STAT_CASES for k in ("height", "normal")]
    + [(c, "photo", "float32") for c in ("constant", "binary")]
    + [(c, k, "float64") for c in ("constant", "one_pixel") for k in ("height", "normal")],
)
def test_stats_degenerate_images_finite_values_and_distance_gradients(case, kind, dtype):
    which = AVAILABLE_STATS[kind]
    with precision(dtype) as dt:
        img = _normals_of(case, dt) if kind == "normal" else _stat_image(case, dt)
        ref_img = _normals_of("binary", dt) if kind == "normal" else _stat_image("binary", dt)
        if img.shape != ref_img.shape:
            ref_img = _normals_of("non_square", dt) * 0.5 if kind == "normal" else _stat_image("non_square", dt) * 0.5
        ref = image_stats(ref_img, kind=kind, which=which)
        stats = image_stats(img, kind=kind, which=which)
        self_ref = {k: v for k, v in stats.items()}

        def loss(x, target):
            s = image_stats(x, kind=kind, which=which)
            return sum(stat_distance(k, s[k], target[k]) for k in which)

        g_other = jax.grad(loss)(img, ref)
        g_self = jax.grad(loss)(img, self_ref)  # distance 0: gradient 0, not NaN
    assert _finite(stats)
    assert all(np.asarray(v).dtype == np.dtype(dtype) for v in stats.values())
    assert _finite(g_other) and _finite(g_self)
    assert float(loss_value := sum(float(stat_distance(k, stats[k], self_ref[k])) for k in which)) == 0.0, loss_value


@pytest.mark.parametrize("dtype", DTYPES)
def test_stats_constant_image_documented_values(dtype):
    with precision(dtype):
        s = image_stats(
            _stat_image("constant", jnp.float32 if dtype == "float32" else jnp.float64),
            kind="height",
            which=AVAILABLE_STATS["height"],
        )
    np.testing.assert_allclose(np.asarray(s["band_power_db"]), -120.0, atol=1e-3)
    np.testing.assert_allclose(np.asarray(s["quantiles"]), 0.5, atol=1e-7)
    np.testing.assert_allclose(np.asarray(s["slope_quantiles"]), 0.0, atol=1e-7)
    np.testing.assert_allclose(np.asarray(s["pyramid_var_db"]), -120.0, atol=1e-3)
    np.testing.assert_allclose(np.asarray(s["pyramid_skew"]), 0.0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(s["pyramid_kurt"]), 0.0, atol=1e-6)


# float32 vs float64 for the 16-bit three-level image: dB stats atol 1e-3 dB (measured 2e-5), others 1e-5.
@pytest.mark.parametrize("case", ["levels16", "binary", "one_pixel"])
def test_stats_float32_match_float64(case):
    which = AVAILABLE_STATS["height"]
    s32 = image_stats(_stat_image(case, jnp.float32), kind="height", which=which)
    with jax.enable_x64():
        s64 = image_stats(_stat_image(case, jnp.float64), kind="height", which=which)
        s64 = {k: np.asarray(v) for k, v in s64.items()}
    for k in which:
        tol = 1e-3 if k.endswith("_db") else 1e-4 if k.startswith("pyramid") else 1e-5
        np.testing.assert_allclose(np.asarray(s32[k], np.float64), s64[k], atol=tol, err_msg=k)


@pytest.mark.parametrize("kind", ["height", "normal"])
@pytest.mark.parametrize("name", sorted(MIN_SIZE))
def test_stats_image_smaller_than_needed_raises_value_error_before_computing(name, kind):
    if name not in AVAILABLE_STATS[kind]:
        pytest.skip(f"{name} is not a {kind} statistic")
    need = MIN_SIZE[name]
    if need <= 1:
        pytest.skip(f"{name} works on one pixel")
    shape = (need - 1, need + 5) + ((3,) if kind == "normal" else ())
    img = jnp.full(shape, jnp.nan, jnp.float32)  # NaN: a result would show that it computed
    with pytest.raises(ValueError, match=f"at least {need}x{need}"):
        image_stats(img, kind=kind, which=(name,))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", ["height", "normal"])
def test_stats_one_pixel_images_for_statistics_that_allow_it(kind, dtype):
    which = tuple(n for n in AVAILABLE_STATS[kind] if MIN_SIZE[n] <= 1)
    with precision(dtype) as dt:
        img = jnp.asarray([[[0.0, 0.0, 1.0]]], dt) if kind == "normal" else jnp.full((1, 1), 0.3, dt)
        s = image_stats(img, kind=kind, which=which)
        g = jax.grad(lambda x: sum(jnp.sum(v) for v in image_stats(x, kind=kind, which=which).values()))(img)
    assert _finite(s) and _finite(g)


def test_stat_distance_refuses_mismatched_shapes_and_unknown_names():
    with pytest.raises(ValueError, match="shapes differ"):
        stat_distance("quantiles", jnp.zeros(3), jnp.zeros(4))
    with pytest.raises(ValueError, match="unknown"):
        stat_distance("median", jnp.zeros(3), jnp.zeros(3))


@HYP
@given(seed=st.integers(0, 2**31 - 1), levels=st.sampled_from([1, 2, 3, 256]), size=st.sampled_from([16, 17, 24]))
def test_property_stat_distance_gradients_finite_for_quantized_images(seed, levels, size):
    rng = np.random.default_rng(seed)
    img = jnp.asarray(rng.integers(0, levels, (size, size)) / max(levels - 1, 1), jnp.float32)
    ref = image_stats(
        jnp.asarray(rng.random((size, size)), jnp.float32), kind="height", which=AVAILABLE_STATS["height"]
    )

    def loss(x):
        s = image_stats(x, kind="height", which=AVAILABLE_STATS["height"])
        return sum(stat_distance(k, s[k], ref[k]) for k in s)

    v, g = jax.value_and_grad(loss)(img)
    assert _finite(v) and _finite(g)


# ============================================================================================== references
def _png(path, array, mode=None):
    from PIL import Image

    Image.fromarray(array, mode=mode).save(path) if mode else Image.fromarray(array).save(path)
    return path


@pytest.mark.parametrize(
    "case",
    ["constant_png", "binary_png", "levels16_png", "constant_npy"],
)
def test_read_reference_degenerate_images_give_finite_stats(case, tmp_path):
    r, c = np.indices((32, 32))
    if case == "constant_png":
        path = _png(tmp_path / "c.png", np.full((32, 32), 128, np.uint8))
        want = {128 / 255.0}
    elif case == "binary_png":
        path = _png(tmp_path / "b.png", ((r + c) % 2 * 255).astype(np.uint8))
        want = {0.0, 1.0}
    elif case == "levels16_png":
        a = np.choose((r + 2 * c) % 3, [0, 30000, 65535]).astype(np.uint16)
        path = _png(tmp_path / "l.png", a)
        want = {0.0, 30000 / 65535.0, 1.0}
    else:
        path = tmp_path / "c.npy"
        np.save(path, np.full((32, 32), 0.25, np.float64))
        want = {0.25}
    h = read_image(path, kind="height")
    assert h.dtype == np.float32 and h.shape == (32, 32)
    np.testing.assert_allclose(sorted(set(np.unique(h).tolist())), sorted(want), atol=1e-6)
    s = image_stats(jnp.asarray(h), kind="height", which=AVAILABLE_STATS["height"])
    assert _finite(s)


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", "all_nan"])
def test_read_npy_with_nan_or_inf_raises_clear_user_error(bad, tmp_path):
    a = np.full((32, 32), 0.5, np.float32)
    if bad == "all_nan":
        a[:] = np.nan
    else:
        a[3, 4] = float(bad)
    path = tmp_path / "bad.npy"
    np.save(path, a)
    with pytest.raises(UserError, match="NaN or infinite") as info:
        read_image(path, kind="height")
    assert str(path) in str(info.value)


@pytest.mark.parametrize("shape", [(8, 8), (1, 64), (15, 40)], ids=lambda s: f"{s[0]}x{s[1]}")
@pytest.mark.parametrize("fmt", ["png", "npy"])
def test_read_reference_smaller_than_statistics_need_raises_user_error(shape, fmt, tmp_path):
    if fmt == "png":
        path = _png(tmp_path / "s.png", np.zeros(shape, np.uint8))
    else:
        path = tmp_path / "s.npy"
        np.save(path, np.zeros(shape, np.float32))
    with pytest.raises(UserError, match="at least 16x16"):
        read_image(path, kind="height")


def test_read_normal_map_with_zero_vectors_raises_user_error(tmp_path):
    path = tmp_path / "n.npy"
    np.save(path, np.zeros((16, 16, 3), np.float32))
    with pytest.raises(UserError, match="zero-length"):
        read_image(path, kind="normal")


# ===================================================================================================== fit
FIT_SIZE = 32
FIT_DOC = {
    "texture": {"size": FIT_SIZE},
    "octaves": [
        {"kind": "3d", "frequency": 4 / FIT_SIZE, "amplitude": 1.0, "z": 0.37, "periodic": True},
        {"kind": "2d", "frequency": 2 / FIT_SIZE, "amplitude": 0.5, "periodic": True},
        {"kind": "2d", "frequency": 8 / FIT_SIZE, "amplitude": 0.3, "periodic": True},
    ],
    "fit": {"steps": 20, "size": FIT_SIZE, "learning_rate": 0.1, "free": ["amplitudes"]},
}
FIT_NAMES = ("band_power_db", "quantiles", "slope_quantiles", "pyramid_skew", "pyramid_kurt")


def _fit_cfg(amps, **fit):
    doc = {k: (dict(v) if isinstance(v, dict) else [dict(o) for o in v]) for k, v in FIT_DOC.items()}
    doc["octaves"] = [dict(o, amplitude=a) for o, a in zip(doc["octaves"], amps, strict=True)]
    doc["fit"] = {**doc["fit"], **fit}
    cfg = config_lib.parse_config(doc, path=ROOT / "tests" / "hard_cases.toml")
    target = config_lib.Target("<synthetic>", "height", tuple((n, 1.0) for n in FIT_NAMES))
    return dataclasses.replace(cfg, fit=dataclasses.replace(cfg.fit, targets=(target,)))


def _synthetic_ref():
    rng = np.random.default_rng(3)
    img = jnp.asarray(rng.random((FIT_SIZE, FIT_SIZE)), jnp.float32)
    return {k: np.asarray(v) for k, v in image_stats(img, kind="height", which=FIT_NAMES).items()}


@pytest.mark.parametrize(
    ("amps", "free", "lr"),
    [
        pytest.param((0.0, 0.0, 0.0), ("amplitudes",), 10.0, id="zero_amplitudes-lr10"),
        pytest.param((0.0, 0.0, 0.0), ("amplitudes", "tone", "z"), 0.1, id="zero_amplitudes-all_free"),
        pytest.param((1e30, 1e30, 1e30), ("amplitudes", "tone", "z"), 10.0, id="huge_amplitudes-lr10"),
        pytest.param((1e30, 1.0, 1e-30), ("amplitudes", "tone", "z"), 10.0, id="amplitudes_1e30_to_1e-30-lr10"),
        pytest.param((1e30, 1.0, 1e-30), ("amplitudes",), 0.1, id="amplitudes_1e30_to_1e-30"),
    ],
)
def test_fit_degenerate_starts_no_nan_in_any_step(amps, free, lr):
    cfg = _fit_cfg(amps, free=list(free), learning_rate=lr)
    ctx = pytest.warns(UserWarning, match="zero") if max(amps) == 0 else contextlib.nullcontext()
    with ctx:
        fit = make_fit(cfg, ref_stats=[_synthetic_ref()])
    state = fit.init()
    for _ in range(8):
        state, m = fit.step(state)
        assert _finite(state.params) and _finite(state.opt_state)
        # a non-finite step is not taken; when it is taken, every metric is finite
        if bool(m["finite"]):
            assert all(np.isfinite(np.asarray(m[n])) for n in fit.names) and np.isfinite(float(m["loss"]))
    assert int(state.step) >= 1  # at least one step was taken
    assert _finite(fit.texture(state.params, state.key))
    assert all(np.isfinite(v).all() for v in fit.decode(state.params).values() if isinstance(v, list))


def test_fit_non_finite_step_is_not_taken():
    """A NaN reference makes every loss NaN: no step is taken and the parameters stay where they were."""
    cfg = _fit_cfg((1.0, 0.5, 0.3), learning_rate=10.0)
    ref = {k: np.full_like(v, np.nan) for k, v in _synthetic_ref().items()}
    fit = make_fit(cfg, ref_stats=[ref])
    state0 = fit.init()
    state, m = fit.step(state0)
    assert not bool(m["finite"]) and int(state.step) == 0
    for a, b in zip(jax.tree_util.tree_leaves(state.params), jax.tree_util.tree_leaves(state0.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_fit_float64_degenerate_start_finite():
    with jax.enable_x64():
        cfg = _fit_cfg((1e30, 1.0, 1e-30), learning_rate=10.0, free=["amplitudes", "tone"])
        fit = make_fit(cfg, ref_stats=[_synthetic_ref()], dtype=jnp.float64)
        state = fit.init()
        for _ in range(5):
            state, m = fit.step(state)
            assert bool(m["finite"]) and _finite(state.params)
        assert all(np.asarray(v).dtype == np.float64 for v in jax.tree_util.tree_leaves(state.params))
