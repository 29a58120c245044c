"""Tone curves: apply_tone against np.interp (float64), monotonicity, the logit parametrization, gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import DTYPES, finite, precision
from hypothesis import given, settings
from hypothesis import strategies as st

from asphaltfit._src.tone import apply_tone, curve_from_logits, logits_from_curve

# apply_tone against np.interp on the same (dtype-rounded) inputs: float32 rounds x * (K - 1), t and the
# blend (a few ulp of values <= 1); float64 the same at 1e-16.
TOL = {"float32": 2e-6, "float64": 1e-13}


def _random_curve(rng, knots):
    """A non-decreasing curve in [0, 1] with a flat stretch and a jump, float64."""
    c = np.sort(rng.random(knots))
    c[1:3] = c[1]  # a flat segment
    return c


def _heights(rng, knots):
    """Random heights, every knot, both ends, and values outside [0, 1] (clamped to the ends)."""
    return np.concatenate(
        [rng.random(200), np.linspace(0.0, 1.0, knots), [0.0, 1.0, -0.3, 1.7, 1e-30, 1.0 - 1e-7, -1e30, 1e30]]
    )


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("knots", [2, 3, 17])
def test_apply_tone_matches_np_interp(dtype, knots):
    rng = np.random.default_rng(knots)
    curve, h = _random_curve(rng, knots), _heights(rng, knots)
    with precision(dtype) as dt:
        hj, cj = jnp.asarray(h, dt), jnp.asarray(curve, dt)
        eager = apply_tone(hj, cj)
        jitted = jax.jit(apply_tone)(hj, cj)
        image = apply_tone(hj[:200].reshape(10, 20), cj)  # any input shape
    assert eager.dtype == np.dtype(dtype)
    # The oracle sees the dtype-rounded inputs, in float64; np.interp clamps outside the knots as apply_tone does.
    x, c = np.asarray(hj, np.float64), np.asarray(cj, np.float64)
    want = np.interp(x, np.linspace(0.0, 1.0, knots), c)
    np.testing.assert_allclose(np.asarray(eager, np.float64), want, rtol=0, atol=TOL[dtype])
    np.testing.assert_allclose(np.asarray(jitted, np.float64), want, rtol=0, atol=TOL[dtype])
    np.testing.assert_allclose(np.asarray(image, np.float64), want[:200].reshape(10, 20), rtol=0, atol=TOL[dtype])


def test_apply_tone_under_vmap_over_curves_matches_one_at_a_time():
    rng = np.random.default_rng(7)
    curves = jnp.asarray(np.stack([_random_curve(rng, 9) for _ in range(4)]), jnp.float32)
    h = jnp.asarray(rng.random((6, 5)), jnp.float32)
    mapped = jax.vmap(apply_tone, in_axes=(None, 0))(h, curves)
    for i in range(4):
        np.testing.assert_array_equal(np.asarray(mapped[i]), np.asarray(apply_tone(h, curves[i])))


def test_identity_curve_is_the_identity():
    h = jnp.linspace(0.0, 1.0, 1001, dtype=jnp.float32)
    out = apply_tone(h, jnp.linspace(0.0, 1.0, 5, dtype=jnp.float32))
    np.testing.assert_allclose(np.asarray(out), np.asarray(h), atol=2e-7)


@pytest.mark.parametrize("dtype", DTYPES)
def test_apply_tone_is_monotone_for_a_non_decreasing_curve(dtype):
    rng = np.random.default_rng(3)
    curve = _random_curve(rng, 12)
    with precision(dtype) as dt:
        h = jnp.sort(jnp.asarray(np.concatenate([rng.random(5000), np.linspace(0, 1, 12), [-1.0, 2.0]]), dt))
        out = np.asarray(apply_tone(h, jnp.asarray(curve, dt)), np.float64)
    # the blend c[i] (1 - t) + c[i+1] t rounds; an ulp of a value <= 1 is the most it may step back
    assert np.diff(out).min() >= -np.finfo(dtype).eps
    assert out[0] == pytest.approx(curve[0], abs=TOL[dtype]) and out[-1] == pytest.approx(curve[-1], abs=TOL[dtype])


@pytest.mark.parametrize("knots", [2, 5, 16])
def test_logits_round_trip(knots):
    rng = np.random.default_rng(knots)
    # curve -> logits -> curve: exact (to float32) for gaps above the 1e-6 floor
    curve = np.sort(rng.uniform(0.01, 0.99, knots))
    curve[1:] += np.arange(1, knots) * 1e-4  # every gap well above the floor
    curve /= curve.max() + 0.005
    back = np.asarray(curve_from_logits(jnp.asarray(logits_from_curve(curve), jnp.float32)), np.float64)
    np.testing.assert_allclose(back, curve, atol=1e-6)
    with jax.enable_x64():
        back64 = np.asarray(curve_from_logits(jnp.asarray(logits_from_curve(curve))))
    np.testing.assert_allclose(back64, curve, atol=1e-14)
    # logits -> curve -> logits: the same logits up to the constant softmax ignores
    logits = rng.normal(0.0, 1.0, knots + 1)  # every softmax gap far above the 1e-6 floor
    with jax.enable_x64():
        again = logits_from_curve(np.asarray(curve_from_logits(jnp.asarray(logits))))
    np.testing.assert_allclose(again - again.mean(), logits - logits.mean(), atol=1e-9)


def test_logits_from_curve_raises_small_gaps_to_the_floor():
    """The identity [0, .., 1] has empty gaps below the first and above the last knot; flat curves have more.
    Each is raised to 1e-6, so the curve moves by at most (K + 1) * 1e-6."""
    for curve in (np.linspace(0.0, 1.0, 6), np.full(6, 0.4), np.asarray([0.0, 0.0, 1.0, 1.0])):
        logits = logits_from_curve(curve)
        assert logits.shape == (len(curve) + 1,) and np.isfinite(logits).all()
        assert logits.min() == pytest.approx(np.log(1e-6))
        with jax.enable_x64():
            back = np.asarray(curve_from_logits(jnp.asarray(logits)))
        np.testing.assert_allclose(back, curve, atol=(len(curve) + 1) * 1e-6)
    # values outside [0, 1] are clipped first
    np.testing.assert_array_equal(logits_from_curve([-0.5, 0.5, 1.5]), logits_from_curve([0.0, 0.5, 1.0]))


@pytest.mark.parametrize("dtype", DTYPES)
def test_gradients_finite_at_knots_ends_and_outside(dtype):
    knots = 5
    curve = np.asarray([0.1, 0.2, 0.2, 0.7, 0.9])  # a flat segment: zero slope on one side of knot 2
    h = np.concatenate([np.linspace(0.0, 1.0, knots), [-0.5, 1.5, 0.3]])
    with precision(dtype) as dt:
        hj, cj = jnp.asarray(h, dt), jnp.asarray(curve, dt)
        dh = jax.vmap(jax.grad(apply_tone), in_axes=(0, None))(hj, cj)
        dc = jax.jacrev(apply_tone, argnums=1)(hj, cj)
        logits = jnp.asarray([[0.0] * (knots + 1), [-1e3, 0.0, 1e3, 0.0, 0.0, -1e3], [50.0] * (knots + 1)], dt)
        d_logits = jax.vmap(jax.jacrev(lambda t: apply_tone(hj, curve_from_logits(t))))(logits)
    assert finite(dh) and finite(dc) and finite(d_logits)
    dh = np.asarray(dh, np.float64)
    slopes = np.diff(curve) * (knots - 1)  # d out / d h on each segment
    for i in range(1, knots - 1):  # at an inner knot the derivative is one of the two one-sided slopes
        sides = (slopes[i - 1], slopes[i])
        assert min(abs(dh[i] - s) for s in sides) < 1e-5, (h[i], dh[i], sides)
    # At 0 and 1 the clip ties: JAX splits a tie's gradient (half the one-sided slope); any value between
    # 0 (the clamped side) and the slope is a valid one-sided derivative.
    for i, s in ((0, slopes[0]), (knots - 1, slopes[-1])):
        assert -1e-7 <= dh[i] <= s + 1e-5, (h[i], dh[i], s)
    np.testing.assert_array_equal(dh[knots : knots + 2], 0.0)  # clamped outside [0, 1]
    np.testing.assert_allclose(dh[-1], slopes[1], rtol=1e-5)
    # d out / d curve: the interpolation weights, summing to 1 at every input
    np.testing.assert_allclose(np.asarray(dc, np.float64).sum(axis=1), 1.0, atol=1e-6)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    logits=st.lists(
        st.one_of(st.floats(-30.0, 30.0), st.sampled_from([-1e4, -100.0, 0.0, 100.0, 1e4])), min_size=2, max_size=17
    ),
    h=st.lists(st.floats(-0.5, 1.5), min_size=1, max_size=8),
)
def test_property_every_logit_vector_is_a_valid_curve(logits, h):
    """Every parameter value is a non-decreasing curve inside [0, 1] (tone.py's promise), in float32.

    The top may round above 1 by a few ulp (the cumulative sum of K float32 weights): allowed here up to
    K ulp, and pinned as a known failure of the exact promise in the test below.
    """
    curve = np.asarray(curve_from_logits(jnp.asarray(logits, jnp.float32)), np.float64)
    assert curve.shape == (len(logits) - 1,)
    assert np.isfinite(curve).all()
    assert curve.min() >= 0.0 and curve.max() <= 1.0 + len(curve) * np.finfo(np.float32).eps, curve
    assert np.diff(curve).min(initial=0.0) >= 0.0, curve  # a sum of non-negative weights never steps back
    out = np.asarray(apply_tone(jnp.asarray(h, jnp.float32), jnp.asarray(curve, jnp.float32)))
    ulp = np.finfo(np.float32).eps  # the blend c[i] (1 - t) + c[i+1] t may round by an ulp
    assert np.isfinite(out).all() and out.min() >= curve.min() - ulp and out.max() <= curve.max() + ulp


@pytest.mark.xfail(
    reason="tone.py promises curves inside [0, 1]; cumsum(softmax)[:-1] in float32 rounds to 1 + 1 ulp here "
    "(and up to ~3 ulp at 17-33 knots) when almost no weight is above the last knot",
    strict=False,  # the rounding depends on the backend's cumsum
)
def test_curve_from_logits_never_exceeds_one_in_float32():
    curve = np.asarray(curve_from_logits(jnp.asarray([-1.0, -3.3, 0.3, -30.0], jnp.float32)))
    assert curve.max() <= 1.0, curve.max() - 1.0
