"""Shading: tangent frame, view matrix (against PyGLM), Blinn-Phong (float64 NumPy), stability."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxpr_tools import primitive_counts

from asphaltfit._src.shading import (
    blinn_phong,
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


def _reference_blinn_phong(n, v, lights, colors, base, ambient, strength, shininess, diffuse=True, specular=True):
    """Float64, one pixel at a time."""
    out = np.zeros(n.shape)
    for idx in np.ndindex(n.shape[:-1]):
        nn = _unit(n[idx])
        vv = _unit(v[idx])
        c = base[idx] * ambient
        for light, col in zip(lights, colors, strict=True):
            ll = _unit(light)
            ndl = nn @ ll
            if diffuse:
                c = c + base[idx] * col * max(ndl, 0.0)
            hh = _unit(ll + vv)
            if specular and ndl > 0:
                c = c + strength * col * max(nn @ hh, 0.0) ** shininess
        out[idx] = c
    return out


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
