"""Normal maps: analytic planes, a float64 NumPy oracle, jit/vmap, encoding, reference scans, degenerate inputs."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import DTYPES, HYP, finite, height_image, precision, weights
from hypothesis import given
from hypothesis import strategies as st
from jax.test_util import check_grads

from asphaltfit._src.texture.normals import (
    STENCILS,
    decode_normals,
    encode_normals,
    normal_map,
    safe_normalize,
)

# Per-dtype tolerance on unit-normal components. float32: heights up to ~5 carry ~3e-7 rounding,
# slopes are differences of them scaled by depth ~2, so components agree to ~1e-6; float64 the same
# at ~1e-15.
ATOL = {jnp.float32: 5e-6, jnp.float64: 1e-12}

# One map size for most tests, so each (stencil, edge mode, dtype) compiles once for all of them.
SHAPE = (12, 14)


def _plane(a, b, shape=SHAPE, dtype=np.float64):
    """h = a*x + b*y with x = column, y toward row 0: h[r, c] = a*c - b*r + const."""
    r, c = np.mgrid[0 : shape[0], 0 : shape[1]]
    return (a * c - b * r + 0.3).astype(dtype)


def _expected_plane_normal(a, b, depth):
    v = np.array([-a * depth, -b * depth, 1.0])
    return v / np.linalg.norm(v)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
@pytest.mark.parametrize("wrap", [True, False])
@pytest.mark.parametrize("stencil", STENCILS)
def test_tilted_plane_every_stencil(stencil, wrap, dtype):
    a, b, depth = 0.31, -0.17, 2.0
    with jax.enable_x64(dtype == jnp.float64):
        h = jnp.asarray(_plane(a, b), dtype)
        n = normal_map(h, depth=depth, stencil=stencil, wrap=wrap)
        assert n.dtype == dtype and n.shape == h.shape + (3,)
        inner = np.asarray(n)[2:-2, 2:-2]  # the plane does not tile: edges excluded
    np.testing.assert_allclose(
        inner, np.broadcast_to(_expected_plane_normal(a, b, depth), inner.shape), atol=ATOL[dtype]
    )


def _reference_triangles8(h, depth, wrap):
    """Independent float64 re-derivation: np.roll or clipped indexing, np.cross, no pixel loop."""
    h = np.asarray(h, np.float64)
    rows, cols = np.arange(h.shape[0]), np.arange(h.shape[1])

    def neighbour(dx, dy):  # pixel at (x, y) offset (dx, dy): row r - dy, column c + dx
        if wrap:
            return np.roll(h, shift=(dy, -dx), axis=(0, 1))
        r = np.clip(rows - dy, 0, h.shape[0] - 1)
        c = np.clip(cols + dx, 0, h.shape[1] - 1)
        return h[r[:, None], c[None, :]]

    ring = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)]
    centre = np.stack([np.zeros_like(h), np.zeros_like(h), depth * h], axis=-1)
    pts = [np.stack([np.full_like(h, dx), np.full_like(h, dy), depth * neighbour(dx, dy)], -1) for dx, dy in ring]
    total = np.zeros(h.shape + (3,))
    for i in range(8):
        face = np.cross(pts[i] - centre, pts[(i + 1) % 8] - centre)
        total += face / np.linalg.norm(face, axis=-1, keepdims=True)
    return total / np.linalg.norm(total, axis=-1, keepdims=True)


@pytest.mark.parametrize("wrap", [True, False])
def test_triangles8_matches_numpy_float64(wrap):
    rng = np.random.default_rng(1)
    h = rng.random(SHAPE)
    want = _reference_triangles8(h, 3.7, wrap)
    with jax.enable_x64(True):
        got64 = normal_map(jnp.asarray(h), depth=3.7, wrap=wrap)
        assert got64.dtype == jnp.float64
        np.testing.assert_allclose(np.asarray(got64), want, atol=1e-13)
    got32 = normal_map(jnp.asarray(h, jnp.float32), depth=3.7, wrap=wrap)
    assert got32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(got32), want, atol=2e-6)


def test_wrap_really_wraps_and_clamp_replicates():
    rng = np.random.default_rng(2)
    h = jnp.asarray(rng.random(SHAPE), jnp.float32)
    rolled = jnp.roll(h, (3, 5), axis=(0, 1))
    # A tiling texture's normals move with it; a clamped one's do not at the seam.
    np.testing.assert_allclose(normal_map(rolled), jnp.roll(normal_map(h), (3, 5), axis=(0, 1)), atol=1e-6)
    assert not np.allclose(normal_map(h, wrap=False)[0], normal_map(h, wrap=True)[0])


def test_jit_nojit_and_vmap_agree():
    rng = np.random.default_rng(3)
    batch = jnp.asarray(rng.random((3,) + SHAPE), jnp.float32)
    depths = jnp.asarray([0.5, 2.0, 7.0], jnp.float32)
    one = [normal_map(hgt, depth=dep) for hgt, dep in zip(batch, depths, strict=True)]
    with jax.disable_jit():
        eager = normal_map(batch[2], depth=depths[2])
    np.testing.assert_allclose(eager, one[2], atol=1e-6)
    jitted = jax.jit(lambda hgt, dep: normal_map(hgt, depth=dep))
    np.testing.assert_allclose(jitted(batch[1], depths[1]), one[1], atol=1e-6)
    mapped = jax.vmap(lambda hgt, dep: normal_map(hgt, depth=dep))(batch, depths)
    np.testing.assert_allclose(mapped, jnp.stack(one), atol=1e-6)


@pytest.mark.parametrize("stencil", ["triangles8", "sobel5"])
def test_gradients_match_finite_differences(stencil):
    rng = np.random.default_rng(4)
    with jax.enable_x64(True):
        h = jnp.asarray(rng.random((4, 5)))
        w = jnp.asarray(rng.standard_normal((4, 5, 3)))

        def f(hgt, depth):
            return jnp.sum(normal_map(hgt, depth=depth, stencil=stencil) * w)

        check_grads(jax.jit(f), (h, jnp.asarray(2.5)), order=1, modes=["rev"], atol=1e-6, rtol=1e-6)


def test_safe_normalize_zero_and_huge():
    v = jnp.array([[0.0, 0.0, 0.0], [1e-30, 0.0, 0.0], [3e30, 4e30, 0.0], [3.0, 4.0, 0.0]], jnp.float32)
    n = safe_normalize(v, fallback=jnp.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(n, [[0, 0, 1], [0, 0, 1], [0.6, 0.8, 0], [0.6, 0.8, 0]], atol=1e-6)
    g = jax.jit(jax.jacrev(lambda x: safe_normalize(x)))(v)
    assert bool(jnp.all(jnp.isfinite(g)))


def _unit_normals(seed, shape=(16, 16)):
    v = np.random.default_rng(seed).standard_normal(shape + (3,))
    v[..., 2] = np.abs(v[..., 2]) + 0.1
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.mark.parametrize("bits", [8, 16])
def test_encode_decode_round_trip(bits):
    n = _unit_normals(6)
    top = 2**bits - 1
    exact = np.round((n + 1) / 2 * top).astype(np.int64)
    with jax.enable_x64(True):
        np.testing.assert_array_equal(np.asarray(encode_normals(jnp.asarray(n), bits=bits)), exact)
    rgb = encode_normals(jnp.asarray(n, jnp.float32), bits=bits)
    assert rgb.dtype == (jnp.uint8 if bits == 8 else jnp.uint16)
    # float32 carries (n + 1) / 2 * top to ~top * 6e-8 (0.004 at 16 bits): it may round the other
    # way, by one step, only where the exact value is that close to a tie.
    scaled = (np.asarray(jnp.asarray(n, jnp.float32), np.float64) + 1) / 2 * top
    off = np.asarray(rgb, np.int64) != np.round(scaled)
    assert np.all(np.abs(np.asarray(rgb, np.int64) - np.round(scaled)) <= 1)
    assert np.all(np.abs(scaled[off] % 1.0 - 0.5) < top * 2e-7)
    back = decode_normals(rgb)
    assert back.dtype == jnp.float32
    np.testing.assert_allclose(jnp.linalg.norm(back, axis=-1), 1.0, atol=1e-6)
    # Each component is off by at most half a step (1 / top); renormalizing at most doubles the
    # vector error.
    err = np.linalg.norm(np.asarray(back, np.float64) - n, axis=-1)
    assert err.max() <= 2 * np.sqrt(3) / top + 1e-6
    assert err.max() > 0.1 / top  # the bound is not vacuous: there is quantization to see


def test_directx_is_opengl_with_green_flipped():
    rng = np.random.default_rng(7)
    n = normal_map(jnp.asarray(rng.random(SHAPE), jnp.float32), depth=4.0)
    flip = jnp.array([1.0, -1.0, 1.0])[None, None, :]
    np.testing.assert_array_equal(encode_normals(n, convention="directx"), encode_normals(n * flip))
    gl = encode_normals(n)
    dx = encode_normals(n, convention="directx")
    np.testing.assert_array_equal(gl[..., [0, 2]], dx[..., [0, 2]])
    np.testing.assert_array_equal(gl[..., 1].astype(int) + dx[..., 1].astype(int), 255)  # no ties here
    # g / 255 * 2 - 1 versus 1 - (255 - g) / 255 * 2 differ by float32 rounding (an ulp or two)
    # only.
    np.testing.assert_allclose(decode_normals(dx, convention="directx"), decode_normals(gl), atol=1e-6)
    np.testing.assert_allclose(decode_normals(gl, convention="directx"), decode_normals(gl) * flip, atol=1e-6)


def test_decode_degenerate_inputs():
    mid = jnp.full((2, 2, 3), 127.5)  # decodes to exactly (0, 0, 0)
    np.testing.assert_array_equal(decode_normals(mid, bits=8), jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), (2, 2, 3)))
    near = jnp.full((2, 2, 3), 128, jnp.uint8)  # decodes to a short (0.004, 0.004, 0.004)
    np.testing.assert_allclose(decode_normals(near), jnp.full((2, 2, 3), 1 / np.sqrt(3)), atol=1e-6)
    rgba = jnp.concatenate([near, jnp.zeros((2, 2, 1), jnp.uint8)], axis=-1)
    np.testing.assert_array_equal(decode_normals(rgba), decode_normals(near))


def test_python_errors():
    with pytest.raises(ValueError, match="unknown stencil"):
        normal_map(jnp.zeros((4, 4)), stencil="sobel7")
    with pytest.raises(ValueError, match="float array"):
        normal_map(jnp.zeros((4, 4), jnp.uint8))
    with pytest.raises(ValueError, match=r"\[H, W\]"):
        normal_map(jnp.zeros((4, 4, 3)))
    with pytest.raises(ValueError, match="bits"):
        encode_normals(jnp.zeros((2, 2, 3)), bits=12)
    with pytest.raises(ValueError, match="convention"):
        decode_normals(jnp.zeros((2, 2, 3), jnp.uint8), convention="vulkan")
    with pytest.raises(ValueError, match="bits="):
        decode_normals(jnp.zeros((2, 2, 3)))
    with pytest.raises(TypeError):
        normal_map(jnp.zeros((4, 4)), 2.0)  # options are keyword-only


def _corr(a, b):
    a = a - a.mean()
    b = b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def test_matches_polyhaven_normal_map(references_dir):
    """Our normals from Poly Haven's height map correlate with Poly Haven's own OpenGL normal map.

    Measured (Pillow 13 JPEG decoding, triangles8): x / y correlation 0.789 / 0.815 at depth 3,
    0.794 / 0.817 at depth 10 (where our normals' spread, std 0.15 / 0.17, also matches theirs, 0.16
    / 0.17) and 0.780 / 0.802 at depth 30. Poly Haven bakes its normal map from the scan, not from
    this 8-bit JPEG height map, so ~0.8 is the ceiling. Threshold 0.75: well above anything a wrong
    axis gives (a flipped y scores -0.8, swapped x and y score 0.016), with margin for JPEG decoder
    differences.
    """
    from PIL import Image

    folder = references_dir / "polyhaven_asphalt_02"
    height = np.asarray(Image.open(folder / "asphalt_02_disp_1k.jpg").convert("L"), np.float32) / 255.0
    rgb = np.asarray(Image.open(folder / "asphalt_02_nor_gl_1k.jpg").convert("RGB"))
    ref = np.asarray(decode_normals(rgb))
    h = jnp.asarray(height)
    scores, normals = {}, {}
    for depth in (3.0, 10.0, 30.0):
        n = normals[depth] = np.asarray(normal_map(h, depth=depth))
        scores[depth] = (_corr(n[..., 0], ref[..., 0]), _corr(n[..., 1], ref[..., 1]))
    best = max(scores, key=lambda d: sum(scores[d]))
    cx, cy = scores[best]
    assert cx > 0.75 and cy > 0.75, scores
    assert best == 10.0, scores
    # Axes not swapped: our x against their y and our y against their x are unrelated.
    n = normals[best]
    cross = (_corr(n[..., 0], ref[..., 1]), _corr(n[..., 1], ref[..., 0]))
    assert max(abs(c) for c in cross) < 0.1, cross


# ============================================================== degenerate inputs (from the hard-case catalogue)
# |n| - 1: float32 3e-7 measured -> 2e-6; float64 -> 1e-12.
UNIT_TOL = {"float32": 2e-6, "float64": 1e-12}
# Where every slope is 0 (a flat map, or depth 0) the normal is (0, 0, 1) exactly: atol 1e-12 in both dtypes.
UP_TOL = 1e-12
# triangles8 against the float64 NumPy oracle above, on these maps (cliffs up to depth 1e4):
# float32 measured 6.5e-8 -> 1e-6; float64 measured 3.3e-13 -> 1e-12.
ORACLE_TOL = {"float32": 1e-6, "float64": 1e-12}
NORMAL_DEPTHS = (0.0, 1.0, 1e4)
# 8x8: evaluated together under vmap. "diagonal" is a 0-to-1 cliff along the anti-diagonal (r + c > 7).
SQUARE_CASES = ("flat", "cliff", "spike", "checker", "diagonal")


def _degenerate_height(case, dt):
    if case == "diagonal":
        return jnp.asarray(np.add.outer(np.arange(8), np.arange(8)) > 7, dt)
    return height_image(case, dt)


def _normal_groups(dtype):
    """``(stencil, cases)`` groups of one image shape each.

    Every stencil on the 8x8 maps; the tiny maps for triangles8 (the original's) and sobel5 (the widest
    footprint), the 1x1 map for the others; float64 on triangles8 and, on the 8x8 maps, sobel5 (the separable
    kernels differ only in constant weights).
    """
    if dtype == "float64":
        return (
            ("triangles8", SQUARE_CASES),
            ("triangles8", ("1x1",)),
            ("triangles8", ("2x2",)),
            ("sobel5", SQUARE_CASES),
        )
    out = []
    for stencil in STENCILS:
        out.append((stencil, SQUARE_CASES))
        tiny = ("1x1", "2x2", "3x3", "1x5") if stencil in ("triangles8", "sobel5") else ("1x1",)
        out.extend((stencil, (case,)) for case in tiny)
    return tuple(out)


@functools.cache
def _normals_and_grads(groups):
    """One jitted program for the whole grid: per group and edge mode (wrap, clamp), the ``[case, depth]``
    normals and gradients of ``sum(w * n)`` w.r.t. height and depth.

    Stencil and edge mode stay static (each group's pair is its own sub-computation); one program instead of
    one per (stencil, shape, edge mode) saves XLA's per-program overhead (suite-time budget).
    """

    def per_group(stencil, wrap):
        def one(h, depth, w):
            n = normal_map(h, depth=depth, stencil=stencil, wrap=wrap)
            return jnp.sum(w * n), n

        f = jax.vmap(jax.value_and_grad(one, argnums=(0, 1), has_aux=True), in_axes=(0, 0, None))

        def every_case_at_every_depth(h, depths, w):  # one vmap over the (case, depth) pairs: a nested
            cases, d = h.shape[0], depths.shape[0]  # second one batched every primitive again (trace 6.7 -> 5.4 s)
            out = f(jnp.repeat(h, d, axis=0), jnp.tile(depths, cases), w)
            return jax.tree_util.tree_map(lambda v: v.reshape(cases, d, *v.shape[1:]), out)

        return every_case_at_every_depth

    def grid(heights, weights_, depths):
        return [
            [per_group(stencil, wrap)(h, depths, w) for wrap in (True, False)]
            for (stencil, _), h, w in zip(groups, heights, weights_, strict=True)
        ]

    return jax.jit(grid)


@pytest.mark.slow
@pytest.mark.parametrize("dtype", DTYPES)
def test_normal_map_degenerate_heights_unit_length_with_finite_gradients(dtype):
    """Flat, cliff (along x and diagonal), spike, checker and tiny (1x1 to 3x3, 1x5) maps, wrapped and clamped,
    depth 0, 1, 1e4: finite unit normals pointing out of the surface, finite gradients, exactly up where
    every slope is 0, triangles8 equal to the float64 oracle, and at depth 1e4 the normals at the foot of
    the x cliff lean to -x."""
    groups = _normal_groups(dtype)
    with precision(dtype) as dt:
        depths = jnp.asarray(NORMAL_DEPTHS, dt)
        heights = [jnp.stack([_degenerate_height(c, dt) for c in cases]) for _, cases in groups]
        grid_weights = [weights(h.shape[1:] + (3,), dt) for h in heights]
        results = _normals_and_grads(groups)(heights, grid_weights, depths)
    for (stencil, cases), h, by_wrap in zip(groups, heights, results, strict=True):
        for wrap, ((_, n), (gh, gd)) in zip((True, False), by_wrap, strict=True):
            group = f"{stencil} {'wrap' if wrap else 'clamp'} {cases}"
            assert n.dtype == np.dtype(dtype), group
            assert n.shape == (len(cases), len(depths)) + h.shape[1:] + (3,), group
            assert finite(gh) and finite(gd), group
            n = np.asarray(n, np.float64)
            for i, case in enumerate(cases):
                for j, depth in enumerate(NORMAL_DEPTHS):
                    where = f"{stencil}-{case}-{'wrap' if wrap else 'clamp'}-depth{depth:g}"
                    m = n[i, j]
                    assert np.isfinite(m).all(), where
                    np.testing.assert_allclose(np.linalg.norm(m, axis=-1), 1.0, atol=UNIT_TOL[dtype], err_msg=where)
                    assert (m[..., 2] > 0).all(), where  # a height field's normal never points into the surface
                    if depth == 0.0 or case == "flat":
                        up = np.broadcast_to([0.0, 0.0, 1.0], m.shape)
                        np.testing.assert_allclose(m, up, atol=UP_TOL, err_msg=where)
                    if case == "cliff" and depth == 1e4:  # column 3 is the foot of the step rising toward +x
                        assert float(np.max(m[:, 3, 0])) < -0.5, where
                    if stencil == "triangles8":
                        want = _reference_triangles8(np.asarray(h[i]), depth, wrap)
                        np.testing.assert_allclose(m, want, atol=ORACLE_TOL[dtype], err_msg=where)


@functools.cache
def _cliff_normals_every_stencil():
    """Normals of the 0 -> 1 cliff at depth 1e4 for every stencil (default edge mode): one jit, compiled
    once per dtype."""
    return jax.jit(lambda h: [normal_map(h, depth=1e4, stencil=stencil) for stencil in STENCILS])


def test_normal_map_cliff_depth_1e4_float32_matches_float64():
    """A 0 -> 1 step at depth 1e4, every stencil: normals nearly horizontal; float32 within 1e-5 of float64
    (measured 1e-7)."""
    with jax.enable_x64():
        ref = [np.asarray(n) for n in _cliff_normals_every_stencil()(height_image("cliff", jnp.float64))]
    got = _cliff_normals_every_stencil()(height_image("cliff", jnp.float32))
    for stencil, want, n in zip(STENCILS, ref, got, strict=True):
        assert want.dtype == np.float64 and n.dtype == jnp.float32, stencil
        np.testing.assert_allclose(np.asarray(n, np.float64), want, atol=1e-5, err_msg=stencil)


@functools.cache
def _normals_and_slope_grads(stencil, wrap):
    """The normals and the gradients of the sum of their x and y components w.r.t. height and depth, in one
    jitted program per (stencil, edge mode): the examples change only numbers."""

    def slopes(h, depth):
        n = normal_map(h, depth=depth, stencil=stencil, wrap=wrap)
        return jnp.sum(n[..., :2]), n

    return jax.jit(jax.value_and_grad(slopes, argnums=(0, 1), has_aux=True))


@pytest.mark.slow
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
    (_, n), (gh, gd) = _normals_and_slope_grads(stencil, wrap)(h, d)
    assert finite(n) and finite(gh) and finite(gd)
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
