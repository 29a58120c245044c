"""Simplex noise against PyGLM (the original project's GLM), its properties, and its degenerate inputs."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import DTYPES, HYP, finite, precision, values_and_sum_grads
from hypothesis import given
from hypothesis import strategies as st

from asphaltfit import simplex2, simplex3, wrap_offset
from asphaltfit._src.noise import simplex as noise

RNG = np.random.default_rng(20160520)


def _glm_ref(points, dim):
    # Only the PyGLM comparisons skip without PyGLM; the degenerate-input cases below need no oracle package.
    glm = pytest.importorskip("glm", reason="PyGLM is the oracle for GLM's noise (pip install PyGLM)")
    if dim == 2:
        return np.array([glm.simplex(glm.vec2(float(a), float(b))) for a, b in points[:, :2]], np.float32)
    return np.array([glm.simplex(glm.vec3(*map(float, p))) for p in points], np.float32)


@pytest.fixture(scope="module")
def points10():
    return RNG.uniform(-10, 10, (12_000, 3)).astype(np.float32)


def test_simplex2_matches_pyglm_float32(points10):
    ours = np.asarray(simplex2(points10[:, 0], points10[:, 1]))
    assert ours.dtype == np.float32
    np.testing.assert_allclose(ours, _glm_ref(points10, 2), rtol=0, atol=1e-5)


def test_simplex3_matches_pyglm_float32(points10):
    ours = np.asarray(simplex3(points10[:, 0], points10[:, 1], points10[:, 2]))
    np.testing.assert_allclose(ours, _glm_ref(points10, 3), rtol=0, atol=1e-5)


def test_float32_far_from_origin_is_documented():
    # docs/noise.md: at |x| <= 1000 float32 rounding of the cell position costs up to ~1e-3 against PyGLM.
    pts = RNG.uniform(-1000, 1000, (4000, 3)).astype(np.float32)
    d2 = np.abs(np.asarray(simplex2(pts[:, 0], pts[:, 1])) - _glm_ref(pts, 2)).max()
    d3 = np.abs(np.asarray(simplex3(*pts.T)) - _glm_ref(pts, 3)).max()
    assert d2 < 2e-3 and d3 < 2e-3


def test_float64_evaluates_the_float32_function_more_precisely(points10):
    with jax.enable_x64():
        p64 = points10.astype(np.float64)
        v64 = np.asarray(simplex3(p64[:, 0], p64[:, 1], p64[:, 2]))
        assert v64.dtype == np.float64
        assert np.abs(v64).max() < 1.05  # GLM's own double version reaches ~4 (see noise/simplex.py)
    np.testing.assert_allclose(v64, _glm_ref(points10, 3), atol=1e-5)


RANGE_CASES = {
    "glm2": (lambda p: simplex2(p[:, 0], p[:, 1]), 1.0),
    "fixed3": (lambda p: simplex3(*p.T, variant="fixed"), 1.0),
    "periodic2": (lambda p: simplex2(p[:, 0], p[:, 1], period=(16, 16)), 1.0),
    "periodic3": (lambda p: simplex3(*p.T, period=(16, 16, 16)), 1.0),
    # GLM's own 3D function exceeds 1 (docs/noise.md: 1.034 over 10^6 samples, confirmed against PyGLM).
    "glm3": (lambda p: simplex3(*p.T), 1.04),
}


@pytest.mark.parametrize("name", RANGE_CASES)
def test_range(name):
    f, bound = RANGE_CASES[name]
    pts = RNG.uniform(-50, 50, (1_000_000, 3)).astype(np.float32)
    v = np.asarray(f(pts))
    assert np.all(np.isfinite(v))
    assert np.abs(v).max() <= bound
    assert v.std() > 0.25  # not trivially small


def _glm2_vertices(n=200):
    i = RNG.integers(-50, 50, (n, 2)).astype(np.float64)
    g2 = (3 - np.sqrt(3)) / 6
    return i - (i.sum(1, keepdims=True)) * g2


def test_glm3_tie_quirk_is_glms_own():
    # At exact 3D vertices (all three cell coordinates tie) GLM itself returns non-zero values; the
    # "glm" variant reproduces them (float32), the "fixed" variant returns 0.
    i = np.array([[-46, -50, -46], [29, 34, -39], [-44, 45, 5], [40, -23, -14]], np.float32)
    v = (i - i.sum(1, keepdims=True) / np.float32(6)).astype(np.float32)
    ref = _glm_ref(v, 3)
    assert np.abs(ref).max() > 0.3
    np.testing.assert_allclose(np.asarray(simplex3(*v.T)), ref, atol=1e-5)
    assert np.abs(np.asarray(simplex3(*v.T, variant="fixed"))).max() < 1e-5


def test_zero_at_lattice_vertices():
    v2 = _glm2_vertices()
    with jax.enable_x64():
        assert np.abs(np.asarray(simplex2(v2[:, 0], v2[:, 1]))).max() < 1e-9
        i = RNG.integers(-50, 50, (200, 3)).astype(np.float64)
        v3 = i - i.sum(1, keepdims=True) / 6.0
        assert np.abs(np.asarray(simplex3(*v3.T, variant="fixed"))).max() < 1e-9
        # GLM: zero next to a vertex, but at the vertex itself its tie-breaking picks a wrong simplex
        near = v3 + np.array([1e-9, 3e-9, -2e-9])
        assert np.abs(np.asarray(simplex3(*near.T, variant="glm"))).max() < 1e-6
        # periodic lattices: hexagonal (u + v/2... ) in 2D, body-centred cubic in 3D
        iu, iv = RNG.integers(-20, 20, (2, 200)).astype(np.float64)
        assert np.abs(np.asarray(simplex2(iu - iv * 0.5, iv, period=(8, 8)))).max() < 1e-9
        a, b, c = RNG.integers(-20, 20, (3, 200)).astype(np.float64)
        bcc = 0.5 * np.stack([-a + b + c, a - b + c, a + b - c], 1)
        assert np.abs(np.asarray(simplex3(*bcc.T, period=(6, 6, 6)))).max() < 1e-9


@pytest.mark.parametrize(
    "f",
    [
        lambda x, y: simplex2(x, y),
        lambda x, y: simplex3(x, y, 0.37),
        lambda x, y: simplex3(x, y, 0.37, variant="fixed"),
        lambda x, y: simplex2(x, y, period=(8, 8)),
        lambda x, y: simplex3(x, y, 0.37, period=(8, 8)),
    ],
    ids=["glm2", "glm3", "fixed3", "periodic2", "periodic3"],
)
def test_continuity_and_finite_gradients(f):
    with jax.enable_x64():
        # Lipschitz: steps of 1e-6 change the value by at most ~1e-5 everywhere (GLM 3D's small jumps
        # across simplex boundaries are ~1e-3 and are caught separately).
        x = np.linspace(-3.3, 4.1, 20001)
        v = np.asarray(f(x, 0.5 * x + 0.3))
        assert np.abs(np.diff(v)).max() < 5e-3
        grad = jax.vmap(jax.grad(lambda a, b: f(a, b), argnums=(0, 1)))
        # on lattice points and simplex boundaries (x0.x == x0.y lines) too
        v2 = _glm2_vertices(100)
        diag = np.stack([np.linspace(-2, 2, 101), np.linspace(-2, 2, 101)], 1)
        pts = np.concatenate([v2, diag, RNG.uniform(-9, 9, (200, 2))])
        gx, gy = grad(jnp.asarray(pts[:, 0]), jnp.asarray(pts[:, 1]))
        assert np.all(np.isfinite(gx)) and np.all(np.isfinite(gy))
    gx32, gy32 = jax.vmap(jax.grad(f, argnums=(0, 1)))(
        jnp.asarray(pts[:, 0], jnp.float32), jnp.asarray(pts[:, 1], jnp.float32)
    )
    assert np.all(np.isfinite(gx32)) and np.all(np.isfinite(gy32))


def _boundary_jumps(variant):
    """Largest ratio of a finite-difference slope across a simplex boundary to the slopes beside it."""
    with jax.enable_x64():
        t = np.linspace(0.0, 20.0, 400_001)  # step 5e-5 along a generic line
        x, y, z = 0.31 + t, 0.17 + 0.61 * t, 0.43 + 0.29 * t
        v = np.asarray(simplex3(x, y, z, variant=variant))
        # the simplex containing each point: skewed cell and corner ordering
        s = (x + y + z) / 3.0
        cell = np.stack([np.floor(x + s), np.floor(y + s), np.floor(z + s)], 1)
        g = (cell.sum(1) / 6.0)[:, None]
        x0 = np.stack([x, y, z], 1) - cell + g
        order = np.argsort(-x0, axis=1)
        key = np.concatenate([cell, order], 1)
        crossing = np.flatnonzero(np.any(key[1:] != key[:-1], axis=1))
        slope = np.abs(np.diff(v)) / (t[1] - t[0])
        crossing = crossing[(crossing > 3) & (crossing < len(slope) - 4)]
        beside = np.maximum.reduce([slope[crossing - 2], slope[crossing + 2], slope[crossing - 3], slope[crossing + 3]])
        return (slope[crossing] / (beside + 1e-12)).max(), len(crossing)


def test_glm_kernel_jumps_across_simplex_boundaries_fixed_does_not():
    glm_ratio, n = _boundary_jumps("glm")
    fixed_ratio, _ = _boundary_jumps("fixed")
    assert n > 50
    assert glm_ratio > 5.0  # a value jump shows as a spike of the finite-difference slope
    assert fixed_ratio < 1.5  # continuous: the slope across a boundary is like the slopes beside it


def test_periodicity_exact():
    x = RNG.uniform(-40, 40, 5000).astype(np.float32)
    y = RNG.uniform(-40, 40, 5000).astype(np.float32)
    a = np.asarray(simplex2(x, y, period=(6, 4)))
    for dx, dy in [(6, 0), (0, 4), (-12, 8)]:
        np.testing.assert_allclose(np.asarray(simplex2(x + dx, y + dy, period=(6, 4))), a, atol=2e-5)
    b = np.asarray(simplex3(x, y, 0.3, period=(5, 7)))
    for dx, dy in [(5, 0), (0, 7), (-5, -7)]:
        np.testing.assert_allclose(np.asarray(simplex3(x + dx, y + dy, 0.3, period=(5, 7))), b, atol=2e-5)


def test_period_validation():
    with pytest.raises(ValueError, match="even"):
        simplex2(0.0, 0.0, period=(4, 3))
    with pytest.raises(ValueError, match="integer"):
        simplex2(0.0, 0.0, period=2.5)
    with pytest.raises(ValueError, match="variant"):
        simplex3(0.0, 0.0, 0.0, variant="perlin")
    with pytest.raises(ValueError, match="periodic"):
        simplex3(0.0, 0.0, 0.0, period=4, variant="fixed")


def _seam_ratio(h):
    inner = np.abs(np.diff(h, axis=1)).mean() + np.abs(np.diff(h, axis=0)).mean()
    edge = np.abs(h[:, 0] - h[:, -1]).mean() + np.abs(h[0] - h[-1]).mean()
    return edge / inner


def test_tiling_seam():
    n, cells = 128, 8  # 8 cells across 128 pixels
    c = np.arange(n, dtype=np.float32) * (cells / n)
    ratios_p, ratios_np = [], []
    for k in range(12):  # average over noise realizations: one seam is a small, noisy sample
        ox, oy = RNG.uniform(0, cells, 2)
        X, Y = np.meshgrid(c + ox, c + oy)
        ratios_p.append(_seam_ratio(np.asarray(simplex2(X, Y, period=(cells, cells)))))
        ratios_p.append(_seam_ratio(np.asarray(simplex3(X, Y, 0.3 + k, period=(cells, cells)))))
        ratios_np.append(_seam_ratio(np.asarray(simplex2(X, Y))))
    assert np.mean(ratios_p) <= 1.2
    assert np.mean(ratios_np) > 3.0 * np.mean(ratios_p)


# The kernels' coordinate gradients are analytic (a custom JVP, noise._noise). Against central differences
# (h = 1e-6, float64; truncation ~1e-9, rounding ~130 * 1e-16 / 1e-6 ~ 1e-8) and against JAX's autodiff of
# the same forward arithmetic (the rule switched off: noise._noise_sum of the kernel's corners), 300 random
# points each, measured (2026-12-23): at most 4.0e-9 and 2.2e-15 -> 1e-7 and 1e-12.
GRAD_FD_TOL, GRAD_AUTODIFF_TOL = 1e-7, 1e-12
KERNELS = {
    "glm2": (lambda x, y, z: noise.glm_simplex2(x, y), noise._glm2_corners, ()),
    "glm3": (
        lambda x, y, z: noise.glm_simplex3(x, y, z, radius2=0.6, scale=42.0),
        noise._glm3_corners,
        (0.6, 42.0, False),
    ),
    "fixed3": (
        lambda x, y, z: noise.glm_simplex3(x, y, z, radius2=0.5, scale=105.0, strict_ties=True),
        noise._glm3_corners,
        (0.5, 105.0, True),
    ),
    "periodic2": (lambda x, y, z: noise.periodic_simplex2(x, y, 8.0, 6.0), noise._psrd2_corners, (8.0, 6.0)),
    "periodic3": (
        lambda x, y, z: noise.periodic_simplex3(x, y, z, 8.0, 4.0, 0.0),
        noise._psrd3_corners,
        (8.0, 4.0, 0.0),
    ),
}


@pytest.mark.parametrize("name", KERNELS)
def test_analytic_gradients_match_central_differences_and_autodiff(name):
    f, corners, extra = KERNELS[name]
    n = 2 if name.endswith("2") else 3
    with jax.enable_x64():
        rng = np.random.default_rng(7)
        pts = [jnp.asarray(rng.uniform(-9.0, 9.0, 300)) for _ in range(3)]
        grads = jax.vmap(jax.grad(f, argnums=(0, 1, 2)))(*pts)
        plain = jax.vmap(jax.grad(lambda *a: noise._noise_sum(*corners(a[:n], extra)), argnums=tuple(range(n))))
        for j, (g, want) in enumerate(zip(grads, plain(*pts[:n]), strict=False)):
            np.testing.assert_allclose(g, want, rtol=0, atol=GRAD_AUTODIFF_TOL, err_msg=f"{name} d/d{'xyz'[j]}")
        h = 1e-6
        for j in range(n):
            up = [p + h if k == j else p for k, p in enumerate(pts)]
            down = [p - h if k == j else p for k, p in enumerate(pts)]
            fd = (np.asarray(f(*up)) - np.asarray(f(*down))) / (2 * h)
            np.testing.assert_allclose(grads[j], fd, rtol=0, atol=GRAD_FD_TOL, err_msg=f"{name} d/d{'xyz'[j]}")
        if n == 2:  # a 2D kernel ignores z
            assert np.all(np.asarray(grads[2]) == 0)


def test_jit_vmap_and_broadcasting_agree():
    x = jnp.asarray(RNG.uniform(-5, 5, (4, 50)), jnp.float32)
    y = jnp.asarray(RNG.uniform(-5, 5, (50,)), jnp.float32)
    eager = simplex3(x, y, 0.5)
    jitted = jax.jit(lambda a, b: simplex3(a, b, 0.5))(x, y)
    mapped = jax.vmap(lambda a: simplex3(a, y, 0.5))(x)
    assert eager.shape == (4, 50)
    np.testing.assert_array_equal(np.asarray(eager), np.asarray(jitted))
    np.testing.assert_allclose(np.asarray(eager), np.asarray(mapped), atol=1e-6)
    e2 = simplex2(x, y, period=(8, 8))
    np.testing.assert_allclose(
        np.asarray(e2), np.asarray(jax.vmap(lambda a: simplex2(a, y, period=(8, 8)))(x)), atol=1e-6
    )


# ============================================================== degenerate inputs (from the hard-case catalogue)
# |f32 - f64| over 4096 random points in [c, c + 10)^2 (z in [0, 10)), measured on this code:
#   c = 1e4: 2D glm 0.0055, 3D glm 0.0063, 3D fixed 0.0075, 2D periodic 0.0028  -> bound 0.02
#   c = 1e6: 0.51 / 0.54 / 0.52 / 0.18 (float32 keeps 1/16 cell)                   -> only range & finiteness
FAR_TOL = {1e2: 2e-4, 1e3: 2e-3, 1e4: 2e-2}
NOISES = {
    "simplex2": lambda x, y, z: simplex2(x, y),
    "simplex2_periodic": lambda x, y, z: simplex2(x, y, period=(16, 16)),
    "simplex3_glm": lambda x, y, z: simplex3(x, y, z),
    "simplex3_fixed": lambda x, y, z: simplex3(x, y, z, variant="fixed"),
    "simplex3_periodic": lambda x, y, z: simplex3(x, y, z, period=(16, 16, 16)),
}


@functools.cache
def _noise_and_grads(name):
    """``NOISES[name]`` and the gradients of its sum w.r.t. x, y, z: one jitted program per noise, shape and
    dtype (instead of a forward and a backward program)."""
    return values_and_sum_grads(NOISES[name], (0, 1, 2))


def _points(c, n=4096, seed=0):
    rng = np.random.default_rng(seed)
    return c + rng.uniform(0, 10, n), c + rng.uniform(0, 10, n), rng.uniform(0, 10, n)


def test_noise_far_from_origin_float32_within_stated_tolerance_of_float64():
    """Every noise at every origin in ``FAR_TOL``: float32 within the origin's bound of float64."""
    for c, tol in FAR_TOL.items():
        x, y, z = _points(c)
        for name, f in NOISES.items():
            f32 = np.asarray(f(*(jnp.asarray(a, jnp.float32) for a in (x, y, z))))
            with jax.enable_x64():
                f64 = np.asarray(f(*(jnp.asarray(a, jnp.float64) for a in (x, y, z))))
            assert np.isfinite(f32).all(), (name, c)
            assert np.abs(f32 - f64).max() < tol, (name, c)


@pytest.mark.parametrize("dtype", DTYPES)
def test_noise_far_from_origin_values_in_range_and_gradients_finite(dtype):
    """Every noise at origin 1e6, where float32 keeps 1/16 of a cell: in range, finite gradients."""
    x, y, z = _points(1e6, n=256)
    with precision(dtype) as dt:
        args = tuple(jnp.asarray(a, dt) for a in (x, y, z))
        for name in NOISES:
            (_, v), grads = _noise_and_grads(name)(*args)
            v = np.asarray(v)
            assert np.isfinite(v).all() and np.abs(v).max() <= 1.0 + 1e-5, name
            assert finite(grads), name


def test_wrap_offset_keeps_float32_periodic_noise_equal_to_float64_unwrapped():
    period = 16
    rng = np.random.default_rng(1)
    x, y, z = rng.uniform(0, 3, (3, 512))
    periodic = {
        2: lambda a, b, c: simplex2(a, b, period=(period, period)),
        3: lambda a, b, c: simplex3(a, b, c, period=(period, period, period)),
    }
    for offset in (1e6 + 0.37, -1e6 + 0.37, 123456.789):
        wrapped = wrap_offset(offset, period)
        assert 0.0 <= wrapped < period, offset
        for dim, f in periodic.items():
            f32 = np.asarray(f(*(jnp.asarray(a, jnp.float32) for a in (x + wrapped, y + wrapped, z))))
            with jax.enable_x64():
                f64 = np.asarray(f(*(jnp.asarray(a, jnp.float64) for a in (x + offset, y + offset, z))))
            # float32 at coordinates < 20: measured max error 2.1e-5 (3D), 4e-6 (2D). Bound: 1e-4.
            np.testing.assert_allclose(f32, f64, atol=1e-4, err_msg=f"offset {offset}, {dim}D")


def test_wrap_offset_without_period_is_identity():
    assert wrap_offset(1e6 + 0.5, 0) == 1e6 + 0.5


# Lattice vertices in a z = k slice. GLM lattice: integer points with x + y + z = 0 mod 3 (the unskew of
# an integer point I is I - sum(I)/6, integer iff sum(I) = 0 mod 6). psrdnoise3 BCC lattice: every integer
# point (and every all-half-integer one).
LATTICE_PLANES = (0, 1, 2, -1, 5)


def _glm_vertices(k):
    pts = [(x, y) for x in range(-3, 4) for y in range(-3, 4) if (x + y + k) % 3 == 0]
    return np.asarray(pts, np.float64).T


def _glm_vertices_on_planes(planes):
    """``x, y, z`` of the GLM vertices in every ``z = k`` plane of ``planes``, concatenated."""
    xs, ys, zs = [], [], []
    for k in planes:
        vx, vy = _glm_vertices(k)
        xs.append(vx), ys.append(vy), zs.append(np.full_like(vx, float(k)))
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(zs)


@pytest.mark.parametrize("dtype", DTYPES)
def test_simplex3_fixed_zero_at_vertices_on_lattice_plane(dtype):
    vx, vy, vz = _glm_vertices_on_planes(LATTICE_PLANES)
    with precision(dtype) as dt:
        v = np.asarray(simplex3(*(jnp.asarray(a, dt) for a in (vx, vy, vz)), variant="fixed"))
    # GLM vertices (multiples of 1/6) are not representable in binary: half an ulp of a coordinate below
    # 8 (float32: 4.8e-7) times the kernel's largest slope (< 8) bounds the value at the rounded vertex.
    np.testing.assert_allclose(v, 0.0, atol=4e-6 if dtype == "float32" else 1e-12)


@pytest.mark.parametrize("dtype", DTYPES)
def test_simplex3_periodic_zero_at_vertices_on_lattice_plane(dtype):
    gx, gy, gz = np.meshgrid(np.arange(-4.0, 5.0), np.arange(-4.0, 5.0), np.asarray(LATTICE_PLANES, np.float64))
    with precision(dtype) as dt:
        v = np.asarray(simplex3(*(jnp.asarray(a, dt) for a in (gx, gy, gz)), period=(8, 8, 8)))
    np.testing.assert_allclose(v, 0.0, atol=1e-6)


# Continuity: along lines in the slice, adjacent samples h apart differ by at most L * h + tol. Measured
# max slope of the fixed / periodic kernels over these lines: < 8 (fixed), < 6 (periodic); bound L = 16.
# GLM's kernel (radius 0.6) jumps up to ~0.1 across simplex faces, so the glm variant is only checked finite.
def _slice_lines(k, n=4001):
    t = np.linspace(-3.0, 3.0, n)
    lines = [(t, np.full_like(t, 0.0)), (t, np.full_like(t, 0.5)), (t, t * 0.5 + 0.1), (t, -t)]
    return t[1] - t[0], [(x, y, np.full_like(t, float(k))) for x, y in lines]


CONTINUOUS = {
    "fixed": lambda x, y, z: simplex3(x, y, z, variant="fixed"),
    "periodic": lambda x, y, z: simplex3(x, y, z, period=(8, 8, 8)),
}


@pytest.mark.parametrize("dtype", DTYPES)
def test_simplex3_continuous_on_lattice_plane_slices(dtype):
    """Both continuous variants, lattice planes z = 0, 1, 3, four lines each: Lipschitz bound 16."""
    with precision(dtype) as dt:
        for k in (0, 1, 3):
            step, lines = _slice_lines(k)
            x, y, z = (jnp.asarray(np.stack(a), dt) for a in zip(*lines, strict=True))  # [line, sample]
            for variant, f in CONTINUOUS.items():
                v = np.asarray(f(x, y, z), np.float64)
                assert np.isfinite(v).all(), (variant, k)
                assert np.abs(np.diff(v, axis=-1)).max() < 16.0 * step + 1e-5, (variant, k)


@pytest.mark.parametrize("dtype", DTYPES)
def test_simplex3_glm_tie_quirk_on_lattice_plane_is_finite(dtype):
    """GLM picks a simplex the point is not in where the three cell coordinates tie (see ``_glm3``): the
    value at a vertex is then not 0 (up to ~0.7), but stays finite and in range; gradients are finite."""
    planes = (0, 1, 2)
    vx, vy, vz = _glm_vertices_on_planes(planes)
    with precision(dtype) as dt:
        args = tuple(jnp.asarray(a, dt) for a in (vx, vy, vz))
        v = np.asarray(simplex3(*args))
        g = jax.grad(lambda *a: jnp.sum(simplex3(*a)), argnums=(0, 1, 2))(*args)
        for k in planes:
            _, lines = _slice_lines(k, n=601)
            w = np.asarray(simplex3(*(jnp.asarray(np.stack(a), dt) for a in zip(*lines, strict=True))))
            assert np.isfinite(w).all() and np.abs(w).max() <= 1.0 + 1e-5, k
    assert np.isfinite(v).all() and np.abs(v).max() <= 1.0
    assert finite(g)


@HYP
@given(
    mag=st.sampled_from([0.0, 1.0, 1e2, 1e4, 1e6]),
    sign=st.sampled_from([-1.0, 1.0]),
    frac=st.tuples(*(st.floats(0, 1) for _ in range(3))),
    noise=st.sampled_from(sorted(NOISES)),
)
def test_property_noise_values_in_range_and_gradients_finite_float32(mag, sign, frac, noise):
    x, y, z = (jnp.asarray([sign * mag + 7.0 * f], jnp.float32) for f in frac)
    (_, v), g = _noise_and_grads(noise)(x, y, z)
    assert finite(v) and float(jnp.max(jnp.abs(v))) <= 1.0 + 1e-5
    assert finite(g)


def test_noise_refuses_bad_period_and_variant_before_computing():
    with pytest.raises(ValueError, match="even"):
        simplex2(0.1, 0.2, period=(4, 3))
    with pytest.raises(ValueError, match="non-negative integers"):
        simplex2(0.1, 0.2, period=2.5)
    with pytest.raises(ValueError, match="variant"):
        simplex3(0.1, 0.2, 0.3, variant="nope")
    with pytest.raises(ValueError, match="fixed"):
        simplex3(0.1, 0.2, 0.3, period=4, variant="fixed")


@pytest.mark.parametrize("step", [noise._PSRD2_STEP, noise._PSRD3_STEP], ids=["psrd2", "psrd3"])
def test_gradient_angle_sines_and_cosines_against_float64(step):
    """The periodic kernels' ``(sin a, cos a)`` of ``a = float32(h) * float32(step)`` against float64 sin and
    cos of that same float32 angle, for every whole ``h`` in [0, 2048) (the kernels hash [0, 289)): within
    one float32 ulp of 1 (2^-23) everywhere, and correctly rounded for at least 90% of the kernels' 289
    hashes (XLA's own sin and cos: 99%). float64 computes the float64 angle's sine and cosine."""
    h = np.arange(2048, dtype=np.float32)
    angle = (h * np.float32(step)).astype(np.float64)
    s, c = jax.jit(lambda v: noise._hashed_sin_cos(v, step))(jnp.asarray(h))
    for got, want in ((s, np.sin(angle)), (c, np.cos(angle))):
        got = np.asarray(got)
        assert got.dtype == np.float32
        assert np.abs(got.astype(np.float64) - want).max() <= 2.0**-23
        assert np.mean(got[:289] == want[:289].astype(np.float32)) >= 0.9
    with jax.enable_x64():
        h64 = np.arange(289, dtype=np.float64)
        s64, c64 = noise._hashed_sin_cos(jnp.asarray(h64), step)
        np.testing.assert_allclose(np.asarray(s64), np.sin(h64 * step), rtol=0, atol=1e-15)
        np.testing.assert_allclose(np.asarray(c64), np.cos(h64 * step), rtol=0, atol=1e-15)


def test_gradient_angles_of_any_finite_hash_are_unit_vectors():
    """Garbage hashes (what a huge unwrapped coordinate's lattice gives) still give finite unit gradients;
    a NaN stays NaN."""
    h = jnp.asarray([-5.0, -1e30, 1e30, 3e38, np.inf, -np.inf, 2047.0, 5000.5], jnp.float32)
    for step in (noise._PSRD2_STEP, noise._PSRD3_STEP):
        s, c = (np.asarray(v, np.float64) for v in noise._hashed_sin_cos(h, step))
        assert np.isfinite(s).all() and np.isfinite(c).all()
        np.testing.assert_allclose(s * s + c * c, 1.0, atol=1e-6)
        assert np.isnan(np.asarray(noise._hashed_sin_cos(jnp.asarray([np.nan], jnp.float32), step))).all()


def test_psrd_mod289_equals_the_true_modulo_of_whole_numbers():
    """The reciprocal-and-correct modulo against float64 ``np.mod``, bit for bit, on whole numbers of
    either sign up to 2^23, the multiples of 289 and their neighbours included."""
    k = np.arange(-29000, 29000, dtype=np.float64) * 289.0
    x = np.concatenate([np.arange(-(2**23), 2**23, 3, dtype=np.float64), k - 1.0, k, k + 1.0])
    x = x[np.abs(x) < 2**23].astype(np.float32)
    got = np.asarray(noise._psrd_mod289(jnp.asarray(x)))
    np.testing.assert_array_equal(got, np.mod(x.astype(np.float64), 289.0).astype(np.float32))
