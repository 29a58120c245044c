"""Cellular noise, ridged/billow shaping and domain warp against float64 NumPy re-derivations, their
periodicity, gradients, relaxation, and the GLSL ports in Mesa.

Tolerances (absolute; coordinates within |x| <= 40):

* f1, f2 vs the float64 oracle: float32 <= 1e-5 (measured 1.4e-6: ulps of the cell position and of
  the hash offsets h / 289), float64 <= 1e-12 (measured 5e-15).
* cell value: equal to float32 rounding (1e-6) wherever the two nearest points are not within 1e-4
  (float32) / 1e-9 (float64) of a tie, where rounding may pick the other cell.
* GLSL (Mesa llvmpipe, LLVM 15) vs JAX float32 at texel centres (128^2 texels in 2D, 64^2 in 3D):
  f1, f2 <= 1e-5 (measured <= 2.4e-7: 1-2 ulps from FMA contraction); cell values within 1e-6
  (measured 6e-8) except at near-ties, where the other cell may win (measured: no pixel flipped);
  ridged <= 3e-6 absolute (measured 9.5e-7 at sharpness 7: llvmpipe's pow), billow <= 1e-6
  (measured 0).

Compiling dominates the runtime, so the tests share a few sample shapes (``_N``) and the period is
data, not a static argument: most tests reuse the programs compiled by the first.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from asphaltfit._src.noise.cellular import billow, ridged, warp, worley2, worley3
from asphaltfit._src.noise.cellular_glsl import glsl_snippets
from asphaltfit._src.noise.simplex import simplex2

_N = {2: 128 * 128, 3: 64 * 64}  # one sample size per dimension (= the GLSL image sizes)


# --- float64 oracle, written from the module docstring's definitions ------------------------------


def _perm(h):
    return ((34 * h + 1) * h) % 289


def _hash(cells):
    """Integer cell indices (already reduced) -> offsets in [-0.5, 0.5) per axis, cell value."""
    d = len(cells)
    h, out = None, []
    for step in range(2 * d + 1):
        c = cells[step % d]
        h = _perm(c if h is None else h + c)
        if step >= d:
            out.append(h)
    return [o / 289.0 - 0.5 for o in out[:d]], out[d] / 144.0 - 1.0


def _oracle_points(coords, jitter, period, radius):
    """Distances [n, (2 radius + 1)^d] and cell values of every feature point in the window."""
    coords = [np.asarray(c, np.float64).ravel() for c in coords]
    period = tuple(period or ()) + (0,) * (len(coords) - len(period or ()))
    base = [np.floor(c).astype(np.int64) for c in coords]
    dist, vals = [], []
    for off in itertools.product(range(-radius, radius + 1), repeat=len(coords)):
        cells = [b + o for b, o in zip(base, off, strict=True)]
        reduced = [(c % p if p else c) % 289 for c, p in zip(cells, period, strict=True)]
        offsets, value = _hash(reduced)
        point = [c + 0.5 + jitter * u for c, u in zip(cells, offsets, strict=True)]
        dist.append(np.sqrt(sum((q - x) ** 2 for q, x in zip(point, coords, strict=True))))
        vals.append(value)
    return np.stack(dist, -1), np.stack(vals, -1)


def _oracle(coords, jitter=1.0, period=None, radius=2):
    """Brute force over a (2 radius + 1)^d window: sorted f1, f2, f3 and the nearest's cell value."""
    dist, vals = _oracle_points(coords, jitter, period, radius)
    order = np.argsort(dist, -1, kind="stable")
    s = np.take_along_axis(dist, order, -1)
    return s[:, 0], s[:, 1], s[:, 2], np.take_along_axis(vals, order[:, :1], -1)[:, 0]


def _worley(d):
    return worley2 if d == 2 else worley3


def _np(w):
    return [np.asarray(v) for v in w]


# --- values -----------------------------------------------------------------------------------------

_TOL = {np.float32: (1e-5, 1e-4), np.float64: (1e-12, 1e-9)}  # (distance, tie margin for the cell)
_CASES = {  # (d, jitter, period)
    np.float32: [
        (2, 1.0, None),
        (2, 0.0, None),
        (2, 0.6, (3, 5)),
        (3, 1.0, None),
        (3, 0.8, (4, 6, 3)),
        (3, 1.0, (5, 7)),
    ],
    np.float64: [(2, 1.0, None), (3, 0.8, (4, 6, 3))],
}


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_matches_float64_brute_force(dtype):
    rng = np.random.default_rng(7089)
    tol, margin = _TOL[dtype]
    for d, jitter, period in _CASES[dtype]:
        pts = rng.uniform(-40, 40, (d, _N[d])).astype(dtype)
        with jax.enable_x64(dtype == np.float64):
            got = _np(_worley(d)(*pts, jitter=jitter, period=period))
        assert all(v.dtype == dtype for v in got)
        f1, f2, _, cell = _oracle(pts, jitter, period, radius=2)
        # the 3^d window is exact wherever the value it finds is <= 1 (points 2 cells away are
        # further); elsewhere it may miss a nearer point (rare: see test_window_misses_are_rare)
        for name, g, want in (("f1", got[0], f1), ("f2", got[1], f2)):
            bad = np.abs(g - want) > tol
            assert not np.any(bad & (g <= 1.0)), (d, jitter, period, name, np.abs(g - want)[g <= 1.0].max())
            assert bad.mean() <= 1e-3, (d, jitter, period, name, bad.mean())
        clear = (f2 - f1 > margin) & (np.abs(got[0] - f1) <= tol)
        assert clear.mean() > 0.99
        np.testing.assert_allclose(got[2][clear], cell[clear], rtol=0, atol=1e-6)


def test_window_misses_are_rare():
    # module docstring (4e6 / 1e6 points): at jitter 1 the 3^d window misses a nearer point at ~4 in
    # 10^6 points (F1) and ~1.2 in 10^4 (F2) in 2D, ~2 in 10^6 and ~4 in 10^5 in 3D. Float64 only;
    # fewer points here, so the rates are loose upper bounds and the structure is the real check.
    rng = np.random.default_rng(9410)
    for d, n, max_f1, max_f2 in ((2, 100_000, 5e-5, 5e-4), (3, 10_000, 2e-4, 5e-4)):
        pts = rng.uniform(0, 289, (d, n))
        near = _oracle(pts, 1.0, None, radius=1)
        wide = _oracle(pts, 1.0, None, radius=2)
        miss1 = np.abs(near[0] - wide[0]) > 1e-12
        miss2 = np.abs(near[1] - wide[1]) > 1e-12
        assert miss1.mean() <= max_f1 and miss2.mean() <= max_f2, (d, miss1.mean(), miss2.mean())
        assert np.all(near[0] >= wide[0]) and np.all(near[1] >= wide[1])
        assert np.all(near[0][miss1] > 1.0) and np.all(near[1][miss2] > 1.0)  # only past distance 1


# (f1, f2, f2 - f1) per (d, jitter): the window's hard bounds, and the medians and 99th percentiles of
# the module docstring's table (jitter 0: the square grid's exact maxima, no percentiles)
_RANGES = {
    (2, 1.0): ((math.sqrt(2), 1.81, 1.81), (0.425, 0.702, 0.229), (0.864, 1.091, 0.815)),
    (3, 1.0): ((math.sqrt(3), 2.07, 2.07), (0.524, 0.721, 0.158), (0.895, 1.028, 0.656)),
    (2, 0.0): ((math.sqrt(0.5), 1.0, 1.0), None, None),
    (3, 0.0): ((math.sqrt(0.75), 1.0, 1.0), None, None),
}


def test_value_ranges():
    # 4e5 points per case, in batches of _N (one compiled function per dimension)
    rng = np.random.default_rng(7818)
    for (d, jitter), (hard, median, p99) in _RANGES.items():
        batches = [
            _np(_worley(d)(*rng.uniform(0, 289, (d, _N[d])).astype(np.float32), jitter=jitter))
            for _ in range(400_000 // _N[d])
        ]
        f1, f2, cell = (np.concatenate(v) for v in zip(*batches, strict=True))
        v = np.stack([f1, f2, f2 - f1])
        assert v.min() >= 0 and np.all(v.max(1) <= np.asarray(hard) + 1e-6), (d, jitter, v.max(1))
        if median is not None:
            np.testing.assert_allclose(np.median(v, 1), median, atol=0.01)
            np.testing.assert_allclose(np.quantile(v, 0.99, axis=1), p99, atol=0.015)
        else:  # the grid's maxima are reached
            assert np.all(v.max(1)[:2] >= np.asarray(hard)[:2] - 0.02), (d, v.max(1))
        assert -1 <= cell.min() < -0.99 and 0.99 < cell.max() <= 1


def test_jitter_zero_is_the_square_grid():
    rng = np.random.default_rng(9348)
    x, y = rng.uniform(-5, 5, (2, _N[2])).astype(np.float32)
    f1 = np.asarray(worley2(x, y, jitter=0.0).f1)
    np.testing.assert_allclose(f1, np.hypot(x - np.floor(x) - 0.5, y - np.floor(y) - 0.5), atol=1e-6)


@pytest.mark.parametrize(
    "d, period, shifts",
    [
        (2, (3, 5), [(3, 0), (0, 5), (-6, 10)]),
        (2, (8, 8), [(8, 0), (0, -8), (24, 16)]),
        (2, (1, 2), [(1, 0), (0, 2)]),
        (3, (4, 6, 3), [(4, 0, 0), (0, 6, 0), (0, 0, 3), (-8, 12, 6)]),
        (3, (5, 7), [(5, 0, 0), (0, 7, 0), (-10, 14, 0)]),
    ],
)
def test_periodicity_exact(d, period, shifts):
    rng = np.random.default_rng(541)
    pts = rng.uniform(0, 10, (d, _N[d])).astype(np.float32)
    f = _worley(d)
    ref = _np(f(*pts, period=period))
    tie = ref[1] - ref[0] < 1e-4
    for shift in shifts:
        moved = _np(f(*[p + np.float32(s) for p, s in zip(pts, shift, strict=True)], period=period))
        np.testing.assert_allclose(moved[0], ref[0], rtol=0, atol=1e-5)
        np.testing.assert_allclose(moved[1], ref[1], rtol=0, atol=1e-5)
        np.testing.assert_array_equal(moved[2][~tie], ref[2][~tie])


def test_periodic_far_from_origin_and_unwrapped_axis():
    # a whole number of periods away: the same field, to float32 precision of the coordinate
    rng = np.random.default_rng(6760)
    x, y = rng.uniform(0, 8, (2, _N[2])).astype(np.float32)
    near = np.asarray(worley2(x, y, period=(8, 8)).f1)
    far = np.asarray(worley2(x + np.float32(8 * 2**12), y, period=(8, 8)).f1)
    np.testing.assert_allclose(far, near, rtol=0, atol=5e-3)  # x + 32768 is known to 4e-3
    # period 0 on z: z does not wrap
    x3, y3 = x[: _N[3]], y[: _N[3]]
    a = np.asarray(worley3(x3, y3, np.float32(0.3), period=(5, 7)).f1)
    b = np.asarray(worley3(x3, y3, np.float32(8.3), period=(5, 7)).f1)
    assert np.abs(a - b).max() > 0.1


# --- gradients --------------------------------------------------------------------------------------


def _clear_points(d, n, jitter, margin=0.02, seed=0):
    """Points whose f1, f2 - f1, f3 - f2 all exceed ``margin`` and that are not near a cell face:
    the exact F1 and F2 are smooth around them."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-6, 6, (d, 50 * n))
    f1, f2, f3, _ = _oracle(pts, jitter, None, radius=2)
    frac = pts - np.floor(pts)
    ok = (f1 > margin) & (f2 - f1 > margin) & (f3 - f2 > margin) & np.all(np.abs(frac - 0.5) < 0.5 - 1e-3, 0)
    return pts[:, ok][:, :n]


@pytest.mark.slow
def test_check_grads():
    """f1, f2, f2 - f1 wrt coordinates and jitter (2D to second order, 3D first), the relaxed field
    wrt softness too, ridged wrt n and sharpness, billow through 0, warp wrt amount."""
    rng = np.random.default_rng(9710)
    opts = {"modes": ("rev",), "eps": 1e-6, "atol": 1e-5, "rtol": 1e-5}
    with jax.enable_x64():
        for d, order in ((2, 2), (3, 1)):
            pts = jnp.asarray(_clear_points(d, 16, 0.7))

            def fields(p, j, d=d):
                w = _worley(d)(*p, jitter=j)
                return jnp.stack([w.f1, w.f2, w.f2 - w.f1])

            check_grads(fields, (pts, jnp.asarray(0.7)), order=order, **opts)

        def relaxed(p, j, s):
            w = worley2(*p, jitter=j, softness=s)
            return jnp.stack([w.f1, w.f2, w.f2 - w.f1, w.cell])

        check_grads(
            relaxed, (jnp.asarray(_clear_points(2, 16, 0.9)), jnp.asarray(0.9), jnp.asarray(0.05)), order=1, **opts
        )

        n = jnp.asarray(np.concatenate([rng.uniform(0.02, 0.98, 30), rng.uniform(-0.98, -0.02, 30), [0.0, 1e-5]]))
        check_grads(lambda v, p: ridged(v, sharpness=p), (n, jnp.asarray(2.5)), order=1, **opts)
        check_grads(billow, (n,), order=1, **opts)
        check_grads(lambda v, a: warp(v, v, v * v, -v, amount=a)[0], (n, jnp.asarray(0.3)), order=1, **opts)


def _degenerate_points():
    """Float32 points where things could break: cell faces and corners, feature points (exact at
    jitter 0: cell centres), points equidistant from two or four feature points, huge coordinates."""
    xs = [0.0, 3.0, -2.0, 3.5, 3.5, 1.0e6, -1.0e6, 1.0e6 + 0.25, 1.0e30, 7.25, 0.5]
    ys = [0.0, 7.5, 0.0, 7.5, 7.0, 1.0e6, 3.0, -1.0e6 + 0.5, -1.0e30, 7.0, 1.0]
    # jitter 1: a feature point and the midpoint of two neighbouring ones (from the oracle's hash)
    (ox, oy), _ = _hash([np.int64(5), np.int64(9)])
    (qx, qy), _ = _hash([np.int64(6), np.int64(9)])
    px, py, qx, qy = 5.5 + ox, 9.5 + oy, 6.5 + qx, 9.5 + qy
    xs += [px, (px + qx) / 2]
    ys += [py, (py + qy) / 2]
    return np.asarray(xs, np.float32), np.asarray(ys, np.float32)


@pytest.mark.parametrize("relaxed, period", [(False, None), (False, (8, 8)), (True, (8, 8))])
def test_finite_values_and_gradients_at_degenerate_points(relaxed, period):
    """Values and first derivatives (coordinates, jitter, softness) of 2D and 3D fields; second
    derivatives along x of the exact 2D field; the relaxed field in 2D (its code is the same in 3D)."""
    x, y = _degenerate_points()

    def fields(x, y, j, s):
        if relaxed:
            w = worley2(x, y, jitter=j, period=period, softness=s)
            return jnp.stack([w.f1, w.f2, w.f2 - w.f1, w.cell])
        w = worley2(x, y, jitter=j, period=period)
        w3 = worley3(x, y, x * 0.5, jitter=j, period=period)
        return jnp.stack([w.f1, w.f2, w.f2 - w.f1, w.cell, w3.f1, w3.f2, w3.cell])

    @jax.jit
    def everything(x, y, j, s):
        # elementwise fields: the gradient of the total holds every point's derivatives, and a NaN
        # or Inf in any of them reaches it
        grads = jax.grad(lambda *a: fields(*a).sum(), argnums=(0, 1, 2, 3))(x, y, j, s)
        if relaxed or period is not None:
            return fields(x, y, j, s), grads
        hess = jax.grad(lambda a: jax.grad(lambda b: fields(b, y, j, s)[:3].sum())(a).sum())(x)
        return fields(x, y, j, s), grads, hess

    for jitter in (0.0, 1.0):
        for softness in (0.0, 0.03) if relaxed else (0.0,):
            out = everything(x, y, jnp.float32(jitter), jnp.float32(softness))
            for leaf in jax.tree_util.tree_leaves(out):
                assert np.all(np.isfinite(np.asarray(leaf))), (jitter, softness)
            if relaxed and softness == 0.0:  # a traced softness of 0 is the exact function
                exact = np.stack(_np(worley2(x, y, jitter=jitter, period=period))[:2])
                np.testing.assert_array_equal(np.asarray(out[0][:2]), exact)


def test_shaping_finite_and_defined():
    n = jnp.asarray([-2.0, -1.0, -1e-20, 0.0, 1e-20, 0.5, 1.0, 1.001, 1.5], jnp.float32)
    for p in (0.5, 2.0, 7.0):
        v, (gn, gp) = jax.jit(jax.value_and_grad(lambda v, q: ridged(v, sharpness=q).sum(), argnums=(0, 1)))(n, p)
        assert all(np.all(np.isfinite(np.asarray(a))) for a in (v, gn, gp))
    v, g = jax.jit(jax.value_and_grad(lambda v: billow(v).sum()))(n)
    assert np.all(np.isfinite(np.asarray(g))) and float(jax.grad(billow)(0.0)) == 0.0
    e = 1e-3
    n64 = np.linspace(-1.2, 1.2, 2001)
    want_billow = np.sqrt(n64**2 + e * e) - e
    with jax.enable_x64():
        np.testing.assert_allclose(np.asarray(billow(n64)), want_billow, rtol=0, atol=1e-15)
        for p in (0.5, 2.0, 7.0):
            want = np.maximum(1 - want_billow, 0) ** p
            np.testing.assert_allclose(np.asarray(ridged(n64, sharpness=p)), want, rtol=1e-13, atol=1e-300)
    assert np.abs(want_billow - np.abs(n64)).max() <= e
    assert float(billow(0.0)) == 0.0 and float(ridged(0.0)) == 1.0


# --- relaxation -------------------------------------------------------------------------------------


def test_relaxation_converges_and_bounds_hold():
    rng = np.random.default_rng(3161)
    # module docstring table (2D, jitter 1): max |relaxed - exact| f1 ~1.1 s, f2 ~1.3 s for s <= 0.03
    with jax.enable_x64():
        x, y = rng.uniform(0, 60, (2, _N[2]))
        exact = _np(worley2(x, y))
        dist, _ = _oracle_points((x, y), 1.0, None, radius=1)
        pair_i, pair_j = np.triu_indices(9, 1)
        pairs = dist[:, pair_i] + dist[:, pair_j]
        errors = []
        for s in (0.1, 0.03, 0.01, 0.003, 0.001):
            w = _np(worley2(x, y, softness=s))
            # against the definition: log-sum-exp over the 9 distances and over the 36 pairs
            lse1 = dist.min(1) - s * np.log(np.exp(-(dist - dist.min(1, keepdims=True)) / s).sum(1))
            lse2 = pairs.min(1) - s * np.log(np.exp(-(pairs - pairs.min(1, keepdims=True)) / s).sum(1))
            np.testing.assert_allclose(w[0], lse1, rtol=0, atol=1e-12)
            np.testing.assert_allclose(w[1], lse2 - lse1, rtol=0, atol=1e-12)
            e1, e2 = np.abs(w[0] - exact[0]).max(), np.abs(w[1] - exact[1]).max()
            # closed-form bounds, then the measured ones
            assert np.all(w[0] <= exact[0] + 1e-12) and e1 <= s * math.log(9) and e2 <= s * math.log(36)
            if s <= 0.03:
                assert e1 <= 1.3 * s and e2 <= 1.5 * s, (s, e1, e2)
            errors.append((e1, e2))
        assert all(a[0] > b[0] and a[1] > b[1] for a, b in itertools.pairwise(errors)), errors
        # the softmax cell value is the exact one except near crack lines: off by > 0.01 at s = 0.01
        # only where f2 - f1 < 7 s (weight of the runner-up exp(-7) * 2 < 0.01)
        cell = np.asarray(worley2(x, y, softness=0.01).cell)
        off = np.abs(cell - exact[2]) > 0.01
        assert np.all((exact[1] - exact[0])[off] < 0.07)
    # float32 at a tiny softness stays finite and close
    f1 = np.asarray(worley2(x.astype(np.float32), y.astype(np.float32), softness=1e-4).f1)
    assert np.abs(f1 - exact[0]).max() < 2e-4


# --- transforms -------------------------------------------------------------------------------------


def test_jit_and_vmap_agree_with_eager():
    rng = np.random.default_rng(6769)
    x, y = rng.uniform(-8, 8, (2, _N[2])).astype(np.float32)
    eager = _np(worley2(x, y, jitter=0.8, period=(8, 8)))
    jitted = _np(jax.jit(lambda a, b, j: worley2(a, b, jitter=j, period=(8, 8)))(x, y, 0.8))
    mapped = _np(jax.vmap(lambda a, b: worley2(a, b, jitter=0.8, period=(8, 8)))(x.reshape(16, -1), y.reshape(16, -1)))
    for e, jt, m in zip(eager, jitted, mapped, strict=True):
        np.testing.assert_allclose(jt, e, rtol=0, atol=1e-6)
        np.testing.assert_allclose(m.ravel(), e, rtol=0, atol=1e-6)
    # a batch of jitters through vmap vs one call each (relaxed)
    jitters = np.asarray([0.0, 0.5, 1.0], np.float32)
    batched = np.asarray(jax.vmap(lambda j: worley2(x, y, jitter=j, softness=0.05).f2)(jitters))
    for k, j in enumerate(jitters):
        one = np.asarray(worley2(x, y, jitter=float(j), softness=0.05).f2)
        np.testing.assert_allclose(batched[k], one, rtol=0, atol=1e-6)
    n = jnp.linspace(-1, 1, 50)
    np.testing.assert_allclose(jax.jit(lambda v: ridged(v, sharpness=3.0))(n), ridged(n, sharpness=3.0), atol=1e-6)
    np.testing.assert_allclose(jax.vmap(billow)(n), billow(n), atol=1e-7)


def test_periodic_warp_keeps_tiling():
    rng = np.random.default_rng(8218)
    x, y = rng.uniform(0, 8, (2, _N[2])).astype(np.float32)

    def cracks(x, y, amount):
        wx = simplex2(x * 0.5, y * 0.5, period=(4, 4))
        wy = simplex2(x * 0.5 + 17.0, y * 0.5, period=(4, 4))
        w = worley2(*warp(x, y, wx, wy, amount=amount), period=(8, 8))
        return w.f2 - w.f1

    cracks = jax.jit(cracks)
    ref = np.asarray(cracks(x, y, 0.3))
    assert np.abs(ref - np.asarray(cracks(x, y, 0.0))).max() > 0.1  # the warp does something
    tie = np.asarray(cracks(x, y, 0.3)) < 0  # never: f2 >= f1
    assert not tie.any()
    for sx, sy in ((8, 0), (0, 8), (-16, 24)):
        moved = np.asarray(cracks(x + np.float32(sx), y + np.float32(sy), 0.3))
        np.testing.assert_allclose(moved, ref, rtol=0, atol=1e-4)
    g = jax.jit(jax.grad(lambda a: cracks(x, y, a).sum()))(jnp.float32(0.3))
    assert np.isfinite(float(g))


def test_validation():
    with pytest.raises(ValueError, match="jitter"):
        worley2(0.0, 0.0, jitter=1.5)
    with pytest.raises(ValueError, match="softness"):
        worley2(0.0, 0.0, softness=-0.1)
    with pytest.raises(ValueError, match="period"):
        worley2(0.0, 0.0, period=(3,))
    with pytest.raises(ValueError, match="period"):
        worley3(0.0, 0.0, 0.0, period=(2.5, 3))
    with pytest.raises(ValueError, match="sharpness"):
        ridged(0.0, sharpness=0.0)


# --- GLSL in Mesa -----------------------------------------------------------------------------------

_VERTEX = """#version 330 core
in vec2 pos;
void main() { gl_Position = vec4(pos, 0.0, 1.0); }
"""


@pytest.fixture(scope="module")
def gl():
    moderngl = pytest.importorskip("moderngl", reason="moderngl is not installed (pip install moderngl)")
    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=330)
    except Exception as e:  # noqa: BLE001 - any failure to make a context means: no OpenGL here
        pytest.skip(f"no OpenGL context: {e}")
    yield ctx
    ctx.release()


def _draw(ctx, body: str, source: str, size: int, components: int) -> np.ndarray:
    """Runs ``body`` (GLSL statements setting ``frag`` from ``vec2 t = gl_FragCoord.xy``, the texel
    centre in pixels) once per pixel of a float32 target (R32F or RGB32F); returns
    [size, size, components] with row r at t.y = r + 0.5."""
    out = {1: "float", 3: "vec3"}[components]
    fragment = (
        f"#version 330 core\nout {out} frag;\n{source}\nvoid main() {{\n    vec2 t = gl_FragCoord.xy;\n{body}\n}}\n"
    )
    prog = ctx.program(vertex_shader=_VERTEX, fragment_shader=fragment)
    vbo = ctx.buffer(np.array([-1, -1, 3, -1, -1, 3], np.float32).tobytes())  # one covering triangle
    vao = ctx.vertex_array(prog, [(vbo, "2f", "pos")])
    target = ctx.texture((size, size), components, dtype="f4")
    fbo = ctx.framebuffer(color_attachments=[target])
    fbo.use()
    ctx.viewport = (0, 0, size, size)
    vao.render()
    data = np.frombuffer(fbo.read(components=components, dtype="f4"), np.float32)
    for obj in (fbo, target, vao, vbo, prog):
        obj.release()
    return data.reshape(size, size, components)


def _glsl_float(v) -> str:
    return np.format_float_scientific(np.float32(v), unique=True)


def _texel_centres(size):
    t = np.arange(size, dtype=np.float32) + np.float32(0.5)
    tx, ty = np.meshgrid(t, t)  # tx[r, c] = c + 0.5, ty[r, c] = r + 0.5
    return tx.ravel(), ty.ravel()


@pytest.mark.parametrize(
    "d, jitter, period, origin",
    [(2, 1.0, None, -37.0), (2, 0.7, (16, 6), 0.0), (3, 1.0, None, 5.0), (3, 0.9, (8, 8, 4), -3.0)],
)
def test_glsl_worley_matches_jax(gl, d, jitter, period, origin):
    size = int(math.isqrt(_N[d]))  # 128 (2D) / 64 (3D) texels, 8 texels per cell
    scale, z = 0.125, 0.4375  # exact in float32, as is origin + t * scale
    pv = ", ".join(f"{float(p)!r}" for p in tuple(period or ()) + (0,) * (d - len(period or ())))
    p = f"vec2({origin!r}) + t * {scale!r}"
    if d == 2:
        call = f"asphalt_worley2({p}, {jitter!r}, vec2({pv}))"
    else:
        call = f"asphalt_worley3(vec3({p}, {z!r}), {jitter!r}, vec3({pv}))"
    got = _draw(gl, f"    frag = {call};", glsl_snippets()[f"worley{d}"], size, 3).reshape(-1, 3)
    tx, ty = _texel_centres(size)
    coords = [np.float32(origin) + tx * np.float32(scale), np.float32(origin) + ty * np.float32(scale)]
    if d == 3:
        coords.append(np.full_like(tx, z))
    f1, f2, cell = _np(_worley(d)(*coords, jitter=jitter, period=period))
    assert np.abs(got[:, 0] - f1).max() <= 1e-5  # measured <= 2.4e-7 (FMA contraction)
    assert np.abs(got[:, 1] - f2).max() <= 1e-5
    flipped = np.abs(got[:, 2] - cell) > 1e-6  # measured: none; allowed only at near-ties
    assert np.all((f2 - f1)[flipped] < 1e-4), "a cell value differs away from a tie"
    assert flipped.mean() <= 1e-3


def test_glsl_shaping_matches_jax(gl):
    source = glsl_snippets()["ridged"] + glsl_snippets()["billow"]  # the shared helper is guarded
    tx, _ = _texel_centres(128)
    n = (tx - np.float32(64)) * np.float32(1 / 60)  # -1.058 .. 1.058, exact in float32
    head = f"    float n = (t.x - 64.0) * {_glsl_float(1 / 60)};\n"
    for p in (0.5, 2.0, 7.0):
        got = _draw(gl, head + f"    frag = asphalt_ridged(n, {p!r});", source, 128, 1).ravel()
        np.testing.assert_allclose(got, np.asarray(ridged(n, sharpness=p)), rtol=0, atol=3e-6)  # llvmpipe pow
    got = _draw(gl, head + "    frag = asphalt_billow(n);", source, 128, 1).ravel()
    np.testing.assert_allclose(got, np.asarray(billow(n)), rtol=0, atol=1e-6)


def test_glsl_snippets_concatenate_with_the_noise_source(gl):
    from asphaltfit._src.config.document import load_config
    from asphaltfit._src.export.glsl import glsl_source

    cfg = load_config(Path(__file__).resolve().parents[1] / "configs" / "asphalt.toml")
    snippets = "".join(glsl_snippets().values())
    source = glsl_source(cfg, size=64, raw_range=(0.0, 1.0)) + snippets + snippets  # guards: twice is fine
    body = (
        "    vec3 a = asphalt_worley2(t * 0.1, 1.0, vec2(0.0));\n"
        "    vec3 b = asphalt_worley3(vec3(t * 0.1, 0.5), 1.0, vec3(0.0));\n"
        "    frag = a.x + b.y + asphalt_ridged(0.3, 2.0) + asphalt_billow(0.3) + asphalt_height(t / 64.0);"
    )
    assert np.all(np.isfinite(_draw(gl, body, source, 64, 1)))


# --- the registry's cellular kinds, through height_field, against the oracle ----------------------
def _smoothstep_np(edge, t):
    u = np.clip(t / edge, 0.0, 1.0)
    return u * u * (3 - 2 * u)


@pytest.mark.parametrize("periodic", [False, True])
def test_cellular_kinds_match_their_definitions_on_the_oracle(periodic):
    """``cracks``, ``plates`` and ``spots`` octaves (noise/registry.py's table) = their formulas applied to the
    float64 brute-force F1, F2 and cell value, at the pixel lattice coordinates height.py documents."""
    from asphaltfit._src.texture.height import Octave, height_field, height_params, height_spec

    size, cells, jitter, width = 64, 8, 0.9, 0.12
    formulas = {
        "cracks": lambda f1, f2, cell: _smoothstep_np(width, f2 - f1) - 1.0,
        "plates": lambda f1, f2, cell: cell,
        "spots": lambda f1, f2, cell: 1.0 - _smoothstep_np(width, f1),
    }
    c = np.arange(size, dtype=np.float64) * cells / size
    x, y = np.meshgrid(c, c)  # x[r, c] = column * f, y[r, c] = row * f
    f1, f2, _, cell = _oracle((x, y), jitter, (cells, cells) if periodic else None)
    near_tie = (f2 - f1 < 1e-4).reshape(size, size)
    for kind, formula in formulas.items():
        octs = [Octave(kind, cells / size, 1.0, periodic=periodic, jitter=jitter, width=width)]
        with jax.enable_x64():
            got = np.asarray(
                height_field(height_params(octs, dtype=jnp.float64), height_spec(octs, base_size=size), size)
            )
        want = formula(f1, f2, cell).reshape(size, size)
        keep = ~near_tie if kind == "plates" else np.ones_like(near_tie)
        np.testing.assert_allclose(got[keep], want[keep], atol=1e-9, err_msg=kind)
        assert np.ptp(want) > 0.5, kind  # the field varies: the comparison means something
