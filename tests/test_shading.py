"""Shading: tangent frame, view matrix (against PyGLM), Blinn-Phong (float64 NumPy), stability, degenerate inputs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import DTYPES, finite, height_image, precision, values_and_sum_grads, weights
from jaxpr_tools import primitive_counts

from asphaltfit._src.texture.normals import normal_map
from asphaltfit._src.texture.shading import (
    blinn_phong,
    blinn_specular,
    road_tangent_frame,
    safe_pow,
    tangent_to_world,
    to_camera,
    view_matrix,
)

TOL = {jnp.float32: dict(rtol=2e-5, atol=2e-6), jnp.float64: dict(rtol=1e-12, atol=1e-13)}


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_road_tangent_frame_is_right_handed_and_documented():
    t, b, n = (np.asarray(v) for v in road_tangent_frame())
    np.testing.assert_array_equal(t, [1, 0, 0])  # U grows with world x
    np.testing.assert_array_equal(n, [0, 1, 0])
    np.testing.assert_array_equal(b, [0, 0, -1])  # texture up (row 0, green +) faces world -z
    np.testing.assert_allclose(np.cross(n, t), b)
    np.testing.assert_allclose(np.cross(t, b), n)


def test_tangent_to_world_maps_the_axes():
    t, b, n = road_tangent_frame()
    eye = jnp.eye(3)
    np.testing.assert_allclose(tangent_to_world(eye, t, b, n), jnp.stack([t, b, n]))
    rng = np.random.default_rng(0)
    nt = _unit(rng.standard_normal((4, 5, 3))).astype(np.float32)
    world = tangent_to_world(nt, t, b, n)
    np.testing.assert_allclose(world, np.stack([nt[..., 0], nt[..., 2], -nt[..., 1]], -1), atol=1e-7)
    per_pixel = [jnp.broadcast_to(v, nt.shape) for v in (t, b, n)]  # an interpolated frame, as the original
    np.testing.assert_allclose(tangent_to_world(nt, *per_pixel), world, atol=1e-7)


def test_view_matrix_matches_glm_look_at():
    glm = pytest.importorskip("glm")
    cases = [((0.0, 1.6, 0.0), (0.0, 0.0, -8.0)), ((3.0, 2.0, 1.0), (-1.0, 0.5, 4.0))]
    with jax.enable_x64(True):
        for eye, centre in cases:
            want = np.array(glm.lookAt(glm.dvec3(*eye), glm.dvec3(*centre), glm.dvec3(0, 1, 0)))
            got = np.asarray(view_matrix(jnp.asarray(eye), jnp.asarray(centre)))
            np.testing.assert_allclose(got, want, atol=1e-14)
            # The look-at point lies on the camera's -z axis.
            p = np.asarray(to_camera(jnp.asarray(centre), jnp.asarray(got), points=True))
            np.testing.assert_allclose(p[:2], 0.0, atol=1e-14)
            assert p[2] < 0


def _unit_or_zero(v):
    """Float64 unit vectors along the last axis; a zero vector stays zero (shading.py: contributes nothing)."""
    v = np.asarray(v, np.float64)
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(norm > 0, v / np.where(norm > 0, norm, 1.0), 0.0)


def _reference_blinn_phong(n, v, lights, colors, base, ambient, strength, shininess, diffuse=True, specular=True):
    """Float64 NumPy, from the formula in shading.py's docstrings (written independently of its code).

    ``base * (ambient + sum_l c_l max(N.L_l, 0)) + strength * sum_l c_l [N.L_l > 0] max(N.H_l, 0) ** s`` with
    ``L_l, V`` normalized, ``H_l = norm(L_l + V)``. ``n [..., 3]`` is used as given (unit), ``v`` and ``base``
    broadcast against it, ``lights, colors [L, 3]``.
    """
    n = np.asarray(n, np.float64)
    ll = _unit_or_zero(lights)  # [L, 3]
    vv = np.broadcast_to(_unit_or_zero(v), n.shape)[..., None, :]  # [..., 1, 3]
    colors = np.asarray(colors, np.float64)
    base = np.asarray(base, np.float64)
    n_dot_l = np.sum(n[..., None, :] * ll, axis=-1)  # [..., L]
    n_dot_h = np.sum(n[..., None, :] * _unit_or_zero(ll + vv), axis=-1)  # [..., L]
    out = base * ambient
    if diffuse:
        out = out + base * np.sum(np.maximum(n_dot_l, 0.0)[..., None] * colors, axis=-2)
    if specular:
        lobe = np.where(n_dot_l > 0, np.maximum(n_dot_h, 0.0) ** shininess, 0.0)
        out = out + strength * np.sum(lobe[..., None] * colors, axis=-2)
    return np.broadcast_to(out, n.shape)


def _random_shading_inputs(seed, shape=(6, 7)):
    rng = np.random.default_rng(seed)
    n = _unit(rng.standard_normal(shape + (3,)) + [0, 0, 2.0])
    v = rng.standard_normal(shape + (3,)) + [0, 0, 1.0]
    lights = np.array([[0.3, 0.2, 1.0], [-0.5, 0.1, 0.4]])
    colors = np.array([[1.0, 0.9, 0.8], [0.2, 0.3, 0.5]])
    base = rng.random(shape + (3,))
    return n, v, lights, colors, base


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
@pytest.mark.parametrize("terms", [(True, True), (True, False), (False, True)])
def test_blinn_phong_matches_numpy(dtype, terms):
    diffuse, specular = terms
    n, v, lights, colors, base = _random_shading_inputs(1)
    want = _reference_blinn_phong(n, v, lights, colors, base, 0.08, 0.4, 24.0, diffuse, specular)
    with jax.enable_x64(dtype == jnp.float64):
        a = [jnp.asarray(x, dtype) for x in (n, v, lights, colors, base)]

        @jax.jit
        def shade(n, v, lights, colors, base):
            return blinn_phong(
                n,
                v,
                lights,
                colors,
                base_color=base,
                ambient=0.08,
                specular_strength=0.4,
                shininess=24.0,
                diffuse=diffuse,
                specular=specular,
            )

        got = shade(*a)
        assert got.dtype == dtype
    np.testing.assert_allclose(np.asarray(got), want, **TOL[dtype])


def test_shading_is_the_same_in_camera_space():
    n, v, lights, colors, base = _random_shading_inputs(2)
    with jax.enable_x64(True):
        view = view_matrix(jnp.array([1.0, 2.0, 3.0]), jnp.array([0.0, 0.0, -5.0]))
        shade = jax.jit(
            lambda n, v, ld: blinn_phong(
                n,
                v,
                ld,
                colors,
                base_color=base,
                ambient=0.1,
                specular_strength=0.3,
                shininess=16.0,
            )
        )
        world = shade(n, v, lights)
        cam = shade(to_camera(n, view), to_camera(v, view), to_camera(lights, view))
    np.testing.assert_allclose(cam, world, rtol=1e-12, atol=1e-14)


def test_safe_pow_values_and_gradients():
    x = jnp.array([0.0, 1e-30, 1e-3, 0.5, 1.0], jnp.float32)
    for p in (0.5, 1.0, 32.0, 1e4):
        want = np.where(np.asarray(x, np.float64) > 1.1e-19, np.asarray(x, np.float64) ** p, 0.0)
        np.testing.assert_allclose(safe_pow(x, p), want, rtol=1e-5, atol=1e-30)
        gx, gp = jax.vmap(jax.grad(safe_pow, argnums=(0, 1)), (0, None))(x, jnp.float32(p))
        assert bool(jnp.all(jnp.isfinite(gx))) and bool(jnp.all(jnp.isfinite(gp))), p
    np.testing.assert_allclose(jax.grad(safe_pow)(jnp.float32(0.5), 3.0), 3 * 0.25, rtol=1e-6)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_degenerate_directions_give_finite_values_and_gradients(dtype):
    """Every value and gradient finite at degenerate directions.

    Lights grazing, below the horizon, zero length, opposite the viewer; views grazing, zero, from
    below (N.H <= 0); shininess 1 and 1e4.
    """
    up = [0.0, 1.0, 0.0]
    normals = np.array([up, up, up, up, up, _unit(np.array([1.0, 1.0, 0.0]))])
    views = np.array([[0.0, 1.0, 1.0], [1.0, 1e-7, 0.0], [0.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.3, -1.0, 0.0], up])
    lights = np.array([[1.0, 1e-7, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 0.0], [0.0, -1.0, -1.0], [0.2, 1.0, 0.1]])
    colors = np.ones((5, 3))
    with jax.enable_x64(dtype == jnp.float64):
        args = [jnp.asarray(x, dtype) for x in (normals, views, lights, colors)]

        def f(n, v, ld, lc, base, ambient, strength, shininess):
            c = blinn_phong(
                n,
                v,
                ld,
                lc,
                base_color=base,
                ambient=ambient,
                specular_strength=strength,
                shininess=shininess,
            )
            return jnp.sum(c), c

        grad = jax.jit(jax.grad(f, argnums=tuple(range(8)), has_aux=True))
        for shininess in (1.0, 1e4):
            scalars = [jnp.asarray(x, dtype) for x in (0.1, 0.5, shininess)]
            grads, color = grad(*args, jnp.asarray([0.2, 0.2, 0.2], dtype), *scalars)
            assert bool(jnp.all(jnp.isfinite(color))), shininess
            for g in grads:
                assert bool(jnp.all(jnp.isfinite(g))), shininess
    # Below the horizon and zero-length lights light nothing on the flat road; N.H <= 0 gives no
    # highlight.
    shade = jax.jit(
        lambda n, v, ld, lc, base: blinn_phong(
            n, v, ld, lc, base_color=base, ambient=0.0, specular_strength=1.0, shininess=1.0
        )
    )
    below_and_zero = jnp.asarray([[0.0, -1.0, 0.0], [0.0, 0.0, 0.0]])
    lone = shade(
        jnp.asarray([up]),
        jnp.asarray([[0.0, 1.0, 1.0]]),
        below_and_zero,
        jnp.ones((2, 3)),
        jnp.ones(3),
    )
    np.testing.assert_array_equal(lone, 0.0)
    # View from below: H = normalize(L + V) points down, N.H < 0 (and a black base: no diffuse).
    from_below = jnp.asarray([[0.0, -1.0, 0.0]])
    behind = shade(
        jnp.asarray([up]),
        from_below,
        jnp.asarray([[0.1, 0.2, 0.0]]),
        jnp.ones((1, 3)),
        jnp.zeros(3),
    )
    np.testing.assert_array_equal(behind, 0.0)


def _primitive_names(fn, *args):
    return list(primitive_counts(fn, *args).elements())


def test_terms_switched_off_are_not_traced():
    n, v, lights, colors, base = (jnp.asarray(x, jnp.float32) for x in _random_shading_inputs(3))

    def prims(diffuse, specular):
        def fn(n):
            return blinn_phong(
                n,
                v,
                lights,
                colors,
                base_color=base,
                ambient=0.1,
                specular_strength=0.3,
                shininess=8.0,
                diffuse=diffuse,
                specular=specular,
            )

        return _primitive_names(fn, n)

    none, diff, spec = prims(False, False), prims(True, False), prims(False, True)
    for names in (none, diff):
        assert not {"exp", "log", "pow"} & set(names)
    assert spec.count("exp") == 1 and spec.count("log") == 1 and "pow" not in spec
    assert diff.count("max") > none.count("max")  # max(N.L, 0)


# ============================================================== degenerate inputs (from the hard-case catalogue)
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
SHININESS = (1.0, 32.0, 1e4)
LIGHT_COLOR = (1.0, 0.9, 0.8)
# Blinn-Phong against the float64 NumPy formula on the grid below, per dtype (absolute, colours up to ~0.7).
# Measured max error: float32 3.8e-7 (at shininess 32), float64 2.0e-15; bounds with ~5x headroom. The exponent
# multiplies the relative rounding of N.H by the shininess, but on this grid the lobes at shininess 1e4 are
# either exactly 1 (N.H = 1) or below 1e-19 (checked): measured 4.3e-8 there.
BP_TOL = {"float32": 2e-6, "float64": 1e-14}


def _normals_world(dt):
    """World normals of the 8x8 cliff (flat pixels, and two columns tilted toward -x and +x)."""
    n_tan = normal_map(height_image("cliff", dt), depth=3.0, stencil="sobel3")
    t, b, nn = road_tangent_frame(dt)
    return tangent_to_world(n_tan, t, b, nn)


def _bp(n, v, ld, lc, s):
    return blinn_phong(
        n, v, ld, lc, base_color=jnp.full((3,), 0.2, n.dtype), ambient=0.1, specular_strength=0.5, shininess=s
    )


@jax.jit
def _bp_grid(normal, views, lights, colors, shininess):
    """Colours ``[light, view, shininess, H, W, 3]`` and gradients of ``sum(w * colour)`` w.r.t. every input."""
    w = weights(normal.shape, normal.dtype)

    def one(v, ld, s):
        out = _bp(normal, v, ld, colors, s)
        grads = jax.grad(lambda *a: jnp.sum(w * _bp(*a)), argnums=(0, 1, 2, 3, 4))(normal, v, ld, colors, s)
        return out, grads

    per_shininess = jax.vmap(one, in_axes=(None, None, 0))
    per_view = jax.vmap(per_shininess, in_axes=(0, None, None))
    return jax.vmap(per_view, in_axes=(None, 0, None))(views, lights, shininess)


def _bp_reference_grid(normal, views, lights, shininess):
    """The float64 NumPy formula at every (light, view, shininess) of the grid: ``[L, V, S, H, W, 3]``."""
    base = np.full(3, 0.2)
    return np.asarray(
        [
            [
                [_reference_blinn_phong(normal, v, light, [LIGHT_COLOR], base, 0.1, 0.5, s) for s in shininess]
                for v in views
            ]
            for light in lights
        ]
    )


@pytest.mark.parametrize("dtype", DTYPES)
def test_blinn_phong_grazing_and_below_horizon_finite_values_and_gradients(dtype):
    """Every light x view x shininess of GRAZING x GRAZING x SHININESS on the cliff's normals, evaluated at once:
    matches the float64 formula within BP_TOL, is >= 0, and every gradient is finite."""
    with precision(dtype) as dt:
        normal = _normals_world(dt)
        views = jnp.asarray(list(GRAZING.values()), dt)  # [V, 3]
        lights = jnp.asarray(list(GRAZING.values()), dt)[:, None, :]  # [L, 1, 3]: one light per grid point
        out, grads = _bp_grid(normal, views, lights, jnp.asarray([LIGHT_COLOR], dt), jnp.asarray(SHININESS, dt))
    out = np.asarray(out, np.float64)
    assert out.shape == (len(GRAZING), len(GRAZING), len(SHININESS)) + normal.shape
    # The oracle sees the very inputs the function saw (float32-rounded normals and directions), in float64.
    want = _bp_reference_grid(
        np.asarray(normal, np.float64), np.asarray(views, np.float64), np.asarray(lights, np.float64), SHININESS
    )
    err = np.abs(out - want)
    worst = np.unravel_index(np.argmax(err), err.shape)
    assert err[worst] <= BP_TOL[dtype], (
        f"light {list(GRAZING)[worst[0]]}, view {list(GRAZING)[worst[1]]}, shininess {SHININESS[worst[2]]:g}: "
        f"error {err[worst]:.3g} > {BP_TOL[dtype]:g}"
    )
    assert np.isfinite(out).all() and (out >= 0).all()
    assert finite(grads)
    for light in ("nadir", "zero_length"):  # light straight below / no direction: ambient only
        np.testing.assert_allclose(out[list(GRAZING).index(light)], 0.2 * 0.1, rtol=1e-5, err_msg=light)


# blinn_specular and the gradients of its sum w.r.t. every input, shininess included: one program per dtype
_specular_and_grads = values_and_sum_grads(
    lambda n, v, ld, lc, s: blinn_specular(n, v, ld, lc, shininess=s), (0, 1, 2, 3, 4)
)


@pytest.mark.parametrize("dtype", DTYPES)
def test_blinn_specular_n_dot_h_zero_gives_zero_and_finite_gradients(dtype):
    """N = +z, L = (1, 0, 0.5), V = (1, 0, -0.5): H = +x is perpendicular to N while N.L > 0."""
    for shininess in (1.0, 1e4):
        with precision(dtype) as dt:
            args = (
                jnp.asarray([[0.0, 0.0, 1.0]], dt),
                jnp.asarray([1.0, 0.0, -0.5], dt),
                jnp.asarray([[1.0, 0.0, 0.5]], dt),
                jnp.ones((1, 3), dt),
                jnp.asarray(shininess, dt),
            )
            (_, out), grads = _specular_and_grads(*args)
        assert np.all(np.asarray(out) == 0) and finite(grads), shininess


@pytest.mark.parametrize("dtype", DTYPES)
def test_blinn_specular_light_opposite_viewer_zero_half_vector_finite(dtype):
    with precision(dtype) as dt:
        args = (
            jnp.asarray([[0.0, 1.0, 0.0]], dt),
            jnp.asarray([1.0, 0.0, 0.0], dt),
            jnp.asarray([[-1.0, 0.0, 0.0]], dt),
            jnp.ones((1, 3), dt),
        )
        (_, out), grads = _specular_and_grads(*args, jnp.asarray(1e4, dt))
    assert np.all(np.asarray(out) == 0) and finite(grads)


@pytest.mark.parametrize("dtype", DTYPES)
def test_safe_pow_at_zero_one_and_huge_exponent_against_float64(dtype):
    x = np.asarray([0.0, 1e-40 if dtype == "float64" else 0.0, 1e-19, 1e-10, 0.5, 0.999, 1.0, 1.0 - 1e-7])
    p = np.asarray([1.0, 2.0, 32.0, 1e4])
    with precision(dtype) as dt:
        xs, ps = jnp.asarray(x, dt)[:, None], jnp.asarray(p, dt)[None, :]
        v = safe_pow(jnp.broadcast_to(xs, (8, 4)), ps)
        gx, gp = jax.grad(lambda a, b: jnp.sum(safe_pow(jnp.broadcast_to(a, (8, 4)), b)), argnums=(0, 1))(xs, ps)
    assert finite(v) and finite(gx) and finite(gp)
    ref = np.power(x[:, None], p[None, :])
    np.testing.assert_allclose(np.asarray(v, np.float64), ref, rtol=2e-3 if dtype == "float32" else 1e-10, atol=1e-18)
