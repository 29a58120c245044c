"""Tone curves: apply_tone against a float64 NumPy monotone Hermite spline written from tone.py's
definition, its shape guarantees (through the knots, C1, monotone, slope floor), the logit
parametrization and gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import DTYPES, finite, precision
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads

from asphaltfit._src.texture.tone import SLOPE_FLOOR, apply_tone, curve_from_logits, logits_from_curve

# float32 rounds x * (K - 1), t, the Hermite weights and the blend: a few ulp of values <= 1.
TOL = {"float32": 4e-6, "float64": 1e-12}


def oracle(h, curve):
    """Fritsch-Carlson monotone cubic with Fritsch-Butland tangents, float64, knot by knot."""
    c = np.asarray(curve, np.float64)
    k = len(c)
    step = 1.0 / (k - 1)
    secant = np.diff(c) / step
    m = np.empty(k)
    m[0], m[-1] = secant[0], secant[-1]
    for i in range(1, k - 1):
        a, b = secant[i - 1], secant[i]
        m[i] = 2 * a * b / (a + b) if a > 0 and b > 0 else 0.0
    out = []
    for v in np.clip(np.asarray(h, np.float64), 0, 1):
        i = min(int(v / step), k - 2)
        t = (v - i * step) / step
        h00, h10, h01, h11 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2
        out.append(h00 * c[i] + h10 * step * m[i] + h01 * c[i + 1] + h11 * step * m[i + 1])
    return np.asarray(out)


def _random_curve(rng, knots):
    """An increasing curve in [0, 1] with a near-flat stretch, float64."""
    c = np.sort(rng.random(knots))
    if knots > 3:
        c[2] = c[1] + 1e-4
    return c


def _heights(rng, knots):
    """Random heights, every knot, both ends, and values outside [0, 1] (clamped to the ends)."""
    return np.concatenate([rng.random(200), np.linspace(0.0, 1.0, knots), [0.0, 1.0, -0.3, 1.7, 1e-30, 1.0 - 1e-7]])


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("knots", [2, 3, 17])
def test_apply_tone_matches_the_float64_oracle(dtype, knots):
    rng = np.random.default_rng(knots)
    curve, h = _random_curve(rng, knots), _heights(rng, knots)
    with precision(dtype) as dt:
        hj, cj = jnp.asarray(h, dt), jnp.asarray(curve, dt)
        eager = apply_tone(hj, cj)
        jitted = jax.jit(apply_tone)(hj, cj)
        image = apply_tone(hj[:200].reshape(10, 20), cj)  # any input shape
    assert eager.dtype == np.dtype(dtype)
    want = oracle(np.asarray(hj, np.float64), np.asarray(cj, np.float64))
    np.testing.assert_allclose(np.asarray(eager, np.float64), want, rtol=0, atol=TOL[dtype])
    np.testing.assert_allclose(np.asarray(jitted, np.float64), want, rtol=0, atol=TOL[dtype])
    np.testing.assert_allclose(np.asarray(image, np.float64), want[:200].reshape(10, 20), rtol=0, atol=TOL[dtype])


def test_passes_through_the_knots_and_is_c1():
    rng = np.random.default_rng(4)
    curve = _random_curve(rng, 9)
    with jax.enable_x64():
        cj = jnp.asarray(curve)
        knots = jnp.linspace(0.0, 1.0, 9)
        np.testing.assert_allclose(np.asarray(apply_tone(knots, cj)), curve, atol=1e-12)
        # one-sided finite-difference slopes agree at every inner knot: no kinks, so no density steps
        e = 1e-7
        left = (apply_tone(knots[1:-1], cj) - apply_tone(knots[1:-1] - e, cj)) / e
        right = (apply_tone(knots[1:-1] + e, cj) - apply_tone(knots[1:-1], cj)) / e
        np.testing.assert_allclose(np.asarray(left), np.asarray(right), rtol=1e-4, atol=1e-4)


def test_apply_tone_under_vmap_over_curves_matches_one_at_a_time():
    rng = np.random.default_rng(7)
    curves = jnp.asarray(np.stack([_random_curve(rng, 9) for _ in range(4)]), jnp.float32)
    h = jnp.asarray(rng.random((6, 5)), jnp.float32)
    mapped = jax.vmap(apply_tone, in_axes=(None, 0))(h, curves)
    for i in range(4):
        np.testing.assert_allclose(np.asarray(mapped[i]), np.asarray(apply_tone(h, curves[i])), atol=1e-7)


def test_identity_curve_is_the_identity():
    h = jnp.linspace(0.0, 1.0, 1001, dtype=jnp.float32)
    out = apply_tone(h, jnp.linspace(0.0, 1.0, 5, dtype=jnp.float32))
    np.testing.assert_allclose(np.asarray(out), np.asarray(h), atol=4e-7)


@jax.jit
def _values_and_slopes(h, curve):
    """``apply_tone`` and its slope d/dh at each of ``h``, in one jitted program (eager and jitted values agree:
    test_apply_tone_matches_the_float64_oracle)."""
    return apply_tone(h, curve), jax.vmap(jax.grad(apply_tone), in_axes=(0, None))(h, curve)


@pytest.mark.parametrize("dtype", DTYPES)
def test_monotone_with_a_slope_of_at_least_half_the_smallest_secant(dtype):
    rng = np.random.default_rng(3)
    curve = _random_curve(rng, 12)
    with precision(dtype) as dt:
        h = jnp.sort(jnp.asarray(np.concatenate([rng.random(5000), np.linspace(0, 1, 12)]), dt))
        out, slope = _values_and_slopes(h, jnp.asarray(curve, dt))
        out, slope = np.asarray(out, np.float64), np.asarray(slope)[1:-1]
    assert np.diff(out).min() >= -4 * np.finfo(dtype).eps
    smallest = np.diff(curve).min() * 11
    assert slope.min() >= 0.5 * smallest * (1 - 1e-3), (slope.min(), smallest)


@pytest.mark.parametrize("knots", [3, 5, 17])
def test_fitted_curves_obey_the_secant_floor_and_stay_inside_0_1(knots):
    rng = np.random.default_rng(knots)
    for scale in (0.1, 3.0, 30.0):
        logits = jnp.asarray(rng.normal(0.0, scale, knots + 1), jnp.float32)
        c = np.asarray(curve_from_logits(logits), np.float64)
        secants = np.diff(c)
        mean = (c[-1] - c[0]) / (knots - 1)
        assert secants.min() >= SLOPE_FLOOR * mean * (1 - 1e-4), (secants.min(), mean)
        assert c[0] >= 0 and c[-1] <= 1 + knots * np.finfo(np.float32).eps


@pytest.mark.parametrize("knots", [3, 5, 16])
def test_logits_round_trip(knots):
    rng = np.random.default_rng(knots)
    # logits -> curve -> logits -> curve: the same curve (the logits' constant is free)
    logits = rng.normal(0.0, 1.0, knots + 1)
    with jax.enable_x64():
        curve = np.asarray(curve_from_logits(jnp.asarray(logits)))
        back = np.asarray(curve_from_logits(jnp.asarray(logits_from_curve(curve))))
    np.testing.assert_allclose(back, curve, atol=1e-12)
    # a curve below the floor (a flat stretch) becomes the nearest curve that obeys it
    flat = np.linspace(0.2, 0.8, knots)
    flat[1] = flat[0]
    with jax.enable_x64():
        raised = np.asarray(curve_from_logits(jnp.asarray(logits_from_curve(flat))))
    assert np.diff(raised).min() > 0 and abs(raised[0] - 0.2) < 1e-6 and abs(raised[-1] - 0.8) < 1e-6


@jax.jit
def _tone_derivatives(h, curve, logits):
    """d/dh at each of ``h``, the jacobian w.r.t. the curve, and per row of ``logits`` the jacobian of
    ``apply_tone(h, curve_from_logits(row))``: one jitted program per dtype (instead of one per primitive
    op)."""
    dh = jax.vmap(jax.grad(apply_tone), in_axes=(0, None))(h, curve)
    dc = jax.jacrev(apply_tone, argnums=1)(h, curve)
    d_logits = jax.vmap(jax.jacrev(lambda t: apply_tone(h, curve_from_logits(t))))(logits)
    return dh, dc, d_logits


@pytest.mark.parametrize("dtype", DTYPES)
def test_gradients_finite_at_knots_ends_outside_and_for_flat_user_curves(dtype):
    knots = 5
    curve = np.asarray([0.1, 0.2, 0.2, 0.7, 0.9])  # a flat segment, as a user may write one
    h = np.concatenate([np.linspace(0.0, 1.0, knots), [-0.5, 1.5, 0.3]])
    with precision(dtype) as dt:
        hj, cj = jnp.asarray(h, dt), jnp.asarray(curve, dt)
        logits = jnp.asarray([[0.0] * (knots + 1), [-1e3, 0.0, 1e3, 0.0, 0.0, -1e3], [50.0] * (knots + 1)], dt)
        dh, dc, d_logits = _tone_derivatives(hj, cj, logits)
    assert finite(dh) and finite(dc) and finite(d_logits)
    np.testing.assert_array_equal(np.asarray(dh)[knots : knots + 2], 0.0)  # clamped outside [0, 1]
    assert np.asarray(dh).min() >= -1e-6  # a monotone curve never slopes down


@pytest.mark.parametrize("n", [1, 2, 3, 16, 17, 32, 33])
def test_segment_lookup_is_indexing(n):
    """``tone._select`` (the spline's knot look-up: a tree of selects up to ``_SELECT_TREE_MAX`` entries, a
    gather beyond) equals ``table[i]`` bit for bit, for every index, on table lengths on either side of
    powers of two and of the limit."""
    from asphaltfit._src.texture import tone

    table = np.random.default_rng(n).standard_normal(n).astype(np.float32)
    index = np.tile(np.arange(n, dtype=np.int32), 3).reshape(3, n)[:, ::-1]
    np.testing.assert_array_equal(np.asarray(tone._select(jnp.asarray(table), jnp.asarray(index))), table[index])


def test_gradients_match_finite_differences_and_the_plain_formula():
    """``apply_tone``'s hand-written gradient (one scatter over the segments, ``tone._hermite_bwd``)
    against float64 central differences, and against JAX's own transpose of the spline's forward
    formula. Heights away from the knots (where the spline is C1 but the segment switches) and from
    0 and 1 (where the clip has a kink); one below 0 and one above 1 (slope 0 there)."""
    from asphaltfit._src.texture import tone

    rng = np.random.default_rng(21)
    with jax.enable_x64(True):
        curve = jnp.asarray(np.sort(rng.random(9)))
        h = jnp.asarray(np.concatenate([(np.arange(40) + rng.uniform(0.2, 0.8, 40)) / 40, [-0.3, 1.4]]))
        check_grads(apply_tone, (h, curve), order=1, modes=("rev",), eps=1e-6, atol=1e-7, rtol=1e-6)

        def plain(hh, c):
            return tone._hermite_eval(hh, c, tone.tangents(c) / (c.shape[0] - 1))[0]

        g = jnp.asarray(rng.standard_normal(h.shape))
        ours = jax.vjp(apply_tone, h, curve)[1](g)
        theirs = jax.vjp(plain, h, curve)[1](g)
    for a, b in zip(ours, theirs, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-14)


@jax.jit
def _curve_and_tone(logits, h):
    """The curve of ``logits`` and ``h`` through it: one jitted program per pair of lengths (instead of one
    per primitive op and length)."""
    curve = curve_from_logits(logits)
    return curve, apply_tone(h, curve)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    logits=st.lists(
        st.one_of(st.floats(-30.0, 30.0), st.sampled_from([-1e4, -100.0, 0.0, 100.0, 1e4])), min_size=3, max_size=17
    ),
    h=st.lists(st.floats(-0.5, 1.5), min_size=1, max_size=8),
)
def test_property_every_logit_vector_is_a_valid_curve(logits, h):
    """Every parameter value is an increasing curve inside [0, 1] (up to K ulp of rounding), in float32."""
    curve, out = _curve_and_tone(jnp.asarray(logits, jnp.float32), jnp.asarray(h, jnp.float32))
    curve, out = np.asarray(curve, np.float64), np.asarray(out)
    assert curve.shape == (len(logits) - 1,)
    assert np.isfinite(curve).all()
    assert curve.min() >= 0.0 and curve.max() <= 1.0 + len(curve) * np.finfo(np.float32).eps, curve
    assert np.diff(curve).min(initial=0.0) >= 0.0, curve
    ulp = 4 * np.finfo(np.float32).eps
    assert np.isfinite(out).all() and out.min() >= curve.min() - ulp and out.max() <= curve.max() + ulp
