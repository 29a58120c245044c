"""Scenes: a normal-mapped road under a pinhole (or top-down) camera, rendered with Blinn-Phong.

Conventions (stated once, used by every function here):

- World space: right-handed, **+y up**; the road is the plane ``y = 0`` seen from above. The road's
  tangent frame is ``T = +x``, ``B = -z``, ``N = +y`` (see :mod:`asphaltfit._src.texture.shading`).
- Global UVs, as in the original: ``(u, v) = (x, z) * repeat`` (default 0.25: a 4 x 4 world area
  holds one texture, which repeats beyond). Texture column grows with ``u`` and row with ``v``;
  texel ``(r, c)`` covers ``u`` in ``[c, c + 1) / W`` and ``v`` in ``[r, r + 1) / H``. So texture
  row 0 (tangent-space +y) faces world -z, the direction the default camera looks.
- Textures: ``"normal"`` ``[H, W, 3]`` unit tangent-space normals (x right, y toward row 0, z out;
  OpenGL) and an optional ``"albedo"`` ``[H, W]`` or ``[H, W, 3]`` multiplier of the base colour.
  Look-ups wrap (the texture tiles) and filter bilinearly between texel centres. With ``"mipmap"``
  every look-up is trilinear in a box-filtered mip pyramid, the level chosen from the pixel's screen
  footprint (the OpenGL rule ``rho = max(|d(s,t)/dx|, |d(s,t)/dy|)`` in texels per pixel, computed
  analytically for the plane). Filtered normals are renormalized.
- Images are ``[height, width, 3]`` linear RGB, row 0 at the top, **not clipped** (highlights may
  exceed 1). Pixels whose ray misses the road (at or above the horizon) get ``Scene.background``.
- Dtype follows the textures: float32 by default, float64 under x64.

Static versus traced: :class:`Scene` is a frozen, hashable dataclass and a JAX pytree. Its *static*
  fields
(``effects``, ``width``, ``height``, ``mip_levels`` and ``Camera.kind``) are pytree metadata, so
changing them retraces; every numeric field is a pytree leaf, so ``jax.grad`` can differentiate a
render with respect to the camera, lights, colours, ``repeat``, ``specular`` and ``shininess``, and
``jax.jit(render)`` does not recompile when only numbers change. Effects not asked for are not
traced at all.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from asphaltfit._src.core.numerics import materialized, sum_last
from asphaltfit._src.runtime import program_cache
from asphaltfit._src.texture import shading
from asphaltfit._src.texture.normals import safe_normalize

__all__ = [
    "CAMERA_KINDS",
    "EFFECTS",
    "Camera",
    "Light",
    "Scene",
    "default_scene",
    "mip_pyramid",
    "render",
]

EFFECTS: tuple[str, ...] = ("normal_map", "diffuse", "specular", "mipmap")
"""Effect names, in their canonical order."""

CAMERA_KINDS: tuple[str, ...] = ("pinhole", "topdown")
"""``"pinhole"``: perspective, vertical field of view ``fov_deg``. ``"topdown"``: orthographic,
straight down, one output pixel per texel covering one texture tile (output size = texture size; the
camera's position, look-at and field of view and the scene's width and height are then unused)."""

# Rays whose direction has y >= -_HORIZON_EPS (unit-length direction units) count as missing the
# road: beyond it the hit distance exceeds about 1e6 camera heights and float32 UVs lose all
# precision.
_HORIZON_EPS = 1e-6
#: A cap on ``mip_levels`` above any pyramid's depth (a ``limits.MAX_SIDE`` texture has 15 levels).
MAX_MIP_LEVELS = 32


def _tupled(x):
    """Lists (from TOML) become tuples so scenes stay hashable; arrays and numbers pass through."""
    return tuple(_tupled(e) for e in x) if isinstance(x, list | tuple) else x


@dataclasses.dataclass(frozen=True)
class Camera:
    """A camera. ``kind`` is static; the rest are numbers (Python floats or arrays, differentiable).

    Attributes:
      kind: one of :data:`CAMERA_KINDS`.
      position: ``[3]`` world position (a pinhole camera sees the road only from ``y > 0``).
      look_at: ``[3]`` world point at the image centre.
      fov_deg: vertical field of view in degrees, in ``(0, 180)``.
    """

    kind: str = "pinhole"
    position: tuple = (0.0, 1.6, 0.0)
    look_at: tuple = (0.0, 0.0, -8.0)
    fov_deg: float = 60.0

    def __post_init__(self):
        if self.kind not in CAMERA_KINDS:
            raise ValueError(f"Camera: kind must be one of {CAMERA_KINDS}, got {self.kind!r}")
        object.__setattr__(self, "position", _tupled(self.position))
        object.__setattr__(self, "look_at", _tupled(self.look_at))


@dataclasses.dataclass(frozen=True)
class Light:
    """A directional light.

    Attributes:
      direction: ``[3]`` world direction **toward** the light (any non-zero length).
      color: ``[3]`` linear RGB intensity.
    """

    direction: tuple = (0.25, 0.45, -0.86)
    color: tuple = (1.0, 0.96, 0.9)

    def __post_init__(self):
        object.__setattr__(self, "direction", _tupled(self.direction))
        object.__setattr__(self, "color", _tupled(self.color))


@dataclasses.dataclass(frozen=True)
class Scene:
    """Everything :func:`render` needs besides the textures (defaults: :func:`default_scene`).

    Attributes:
      effects: static subset of :data:`EFFECTS`, stored in canonical order.
      width, height: static output size in pixels (pinhole camera).
      mip_levels: static cap on the mip pyramid's levels (``None``: down to the smallest level).
      camera: the :class:`Camera`.
      lights: tuple of :class:`Light`.
      repeat: texture repeats per world unit (UV = world (x, z) * repeat).
      ambient: ambient intensity (white), multiplies the base colour.
      base_color: ``[3]`` linear RGB material colour.
      specular: specular strength.
      shininess: Blinn-Phong exponent, ``> 0`` (up to 1e4 is safe).
      background: ``[3]`` linear RGB of pixels that miss the road.
    """

    effects: tuple[str, ...] = EFFECTS
    width: int = 320
    height: int = 240
    mip_levels: int | None = None
    camera: Camera = Camera()
    lights: tuple[Light, ...] = (Light(),)
    repeat: float = 0.25
    ambient: float = 0.08
    base_color: tuple = (0.22, 0.22, 0.23)
    specular: float = 0.25
    shininess: float = 32.0
    background: tuple = (0.6, 0.7, 0.8)

    def __post_init__(self):
        effects = tuple(self.effects)
        unknown = [e for e in effects if e not in EFFECTS]
        if unknown or len(set(effects)) != len(effects):
            raise ValueError(f"Scene: effects must be distinct names from {EFFECTS}, got {effects!r}")
        object.__setattr__(self, "effects", tuple(e for e in EFFECTS if e in effects))
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"Scene: {name} must be a positive int, got {value!r}")
        m = self.mip_levels
        if m is not None and (isinstance(m, bool) or not isinstance(m, int) or m < 1):
            raise ValueError(f"Scene: mip_levels must be None or an int >= 1, got {m!r}")
        object.__setattr__(self, "lights", tuple(self.lights))
        object.__setattr__(self, "base_color", _tupled(self.base_color))
        object.__setattr__(self, "background", _tupled(self.background))


def _register(cls, meta: tuple[str, ...]):
    """Registers ``cls`` as a pytree: ``meta`` fields are static, every other field is a leaf."""
    data = [f.name for f in dataclasses.fields(cls) if f.name not in meta]
    jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=list(meta))


_register(Camera, ("kind",))
_register(Light, ())
_register(Scene, ("effects", "width", "height", "mip_levels"))


def default_scene() -> Scene:
    """The original's look: a road seen from a driver's eye height.

    The camera is 1.6 units up, looking 8 units ahead and down; one low warm sun ahead and to the
    right; normal map, diffuse, specular and mipmapping on; 320 x 240 pixels.
    """
    return Scene()


# --------------------------------------------------------------------------------------------------
# Texture look-ups


def mip_pyramid(texture, *, levels: int | None = None) -> list[jax.Array]:
    """Box-filtered mip levels: each level averages 2 x 2 texels of the previous one.

    Halving stops when a side is odd or 1 (or at ``levels``); level 0 is the texture itself.

    Args:
      texture: ``[H, W, C]`` float texture.
      levels: maximum number of levels, ``None`` for all.

    Returns:
      List of ``[H / 2**k, W / 2**k, C]`` arrays, ``k = 0, 1, ...``.
    """
    out = [jnp.asarray(texture)]
    while levels is None or len(out) < levels:
        h, w = out[-1].shape[:2]
        if h % 2 or w % 2 or h < 2 or w < 2:
            break
        q = out[-1].reshape(h // 2, 2, w // 2, 2, -1)
        # Mean of pairs, then of pairs of pairs: exact for equal texels (constants stay constant). Indexed
        # adds, not jnp.mean over the size-2 axes: the same sums (halving is exact), and a 512^2 RGB
        # pyramid with its atlas took 1.3 ms instead of 5.2 (XLA CPU's reduction over a short minor axis).
        out.append(((q[:, 0, :, 0] + q[:, 0, :, 1]) * 0.5 + (q[:, 1, :, 0] + q[:, 1, :, 1]) * 0.5) * 0.5)
    return out


def _wrap01(x):
    return x - jnp.floor(x)


def _wrap_texel(i, n):
    """``i mod n`` for a texel index ``i`` in ``[-1, n]`` (``u, v`` in ``[0, 1]`` put the taps at most one
    texel outside the level): two selects, not an integer division, which a mip level's per-pixel size
    ``n`` made a real division per tap (one trilinear level 3.1-3.4 -> 1.9 ms at 320 x 240). Clipped, so
    that any int (a NaN coordinate's) stays a valid index."""
    i = jnp.where(i < 0, i + n, i)
    i = jnp.where(i >= n, i - n, i)
    return jnp.clip(i, 0, n - 1)


def _bilinear(flat, u, v, rows, cols, offset):
    """Bilinear, wrapping look-up of one level stored row-major in ``flat [N, C]`` from ``offset``.

    ``u, v`` in ``[0, 1]`` (``[h, w]``); ``rows, cols, offset`` Python ints or ``[h, w]`` int
    arrays. Returns ``[h, w, C]``.
    """
    s = u * cols - 0.5  # texel centres at half-integers
    t = v * rows - 0.5
    s0, t0 = jnp.floor(s), jnp.floor(t)
    fx, fy = s - s0, t - t0
    x0, y0 = s0.astype(jnp.int32), t0.astype(jnp.int32)
    x0, x1 = _wrap_texel(x0, cols), _wrap_texel(x0 + 1, cols)
    y0, y1 = _wrap_texel(y0, rows), _wrap_texel(y0 + 1, rows)
    base0, base1 = offset + y0 * cols, offset + y1 * cols
    idx = jnp.stack([base0 + x0, base0 + x1, base1 + x0, base1 + x1])
    weights = jnp.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy])
    # The taps' indices and weights once per pixel, in buffers of their own: fused into the [h, w, C] loop
    # below, they were computed again for every channel.
    idx, weights = (materialized(a, u.ravel()[0]) for a in (idx, weights))
    # Four gathers of [h, w] rows, not one of [h, w, 4]: on XLA CPU that one took 4.6-6.6 ms for a
    # 320 x 240 view, these 0.6 ms. Every index was wrapped into range above. Not einsum: no TF32 on GPUs.
    out = None
    for k in range(4):
        term = weights[k][..., None] * flat.at[idx[k]].get(mode="promise_in_bounds")  # [h, w, C]
        out = term if out is None else out + term
    return out


def _sample(texture, u, v, footprint, mip_levels):
    """Wrapping bilinear (``footprint is None``) or trilinear mip-mapped look-up of ``[H, W, C]``.

    ``footprint``: ``(du/dx, dv/dx, du/dy, dv/dy)`` per pixel (screen x = column, y = row), each
    ``[h, w]``.
    """
    rows, cols, chans = texture.shape
    u, v = _wrap01(u), _wrap01(v)
    if footprint is None:
        return _bilinear(texture.reshape(-1, chans), u, v, rows, cols, 0)
    levels = mip_pyramid(texture, levels=mip_levels)
    atlas = jnp.concatenate([lv.reshape(-1, chans) for lv in levels], axis=0)
    dudx, dvdx, dudy, dvdy = footprint
    rho2 = jnp.maximum((dudx * cols) ** 2 + (dvdx * rows) ** 2, (dudy * cols) ** 2 + (dvdy * rows) ** 2)
    tiny = np.finfo(rho2.dtype).tiny
    # log2(rho) = 0.5 * ln(rho2) / ln 2; rho2 = 0 (never on a hit) would mean level 0.
    lod = jnp.log(jnp.where(rho2 > tiny, rho2, jnp.ones_like(rho2))) * (0.5 / math.log(2.0))
    lod = jnp.clip(lod, 0.0, float(len(levels) - 1))
    k0 = jnp.floor(lod)
    frac = (lod - k0)[..., None]
    k0 = k0.astype(jnp.int32)
    k1 = jnp.minimum(k0 + 1, len(levels) - 1)

    def level(k):
        # Level k is (rows >> k) x (cols >> k) and starts after levels 0..k-1, whose sizes form a
        # geometric series (ratio 1/4): offset_k = 4 * (rows * cols - rows_k * cols_k) / 3, exact.
        rows_k, cols_k = jnp.right_shift(rows, k), jnp.right_shift(cols, k)
        offset_k = (4 * (rows * cols - rows_k * cols_k)) // 3
        return _bilinear(atlas, u, v, rows_k, cols_k, offset_k)

    near = level(k0)
    return near + frac * (level(k1) - near)


def finest_mip_level(scene: Scene, texture_shape: tuple[int, int]) -> int:
    """The finest mip level a render of ``scene`` reads from a ``(rows, cols)`` texture.

    0 unless the scene is mip-mapped through a pinhole camera. Then every road pixel's level of detail
    ``log2 rho`` is at least ``lod_min`` (``_sample``), so levels below ``floor(lod_min)`` get weight 0:
    rendering from that level as the texture (with ``mip_levels`` reduced to match) reads the same texels
    with the same weights. A margin of 1/64 of a level keeps float32 rounding of the level of detail on
    the safe side; the result is capped at the pyramid's coarsest level. Host-side (not traced): an
    exporter uses it to build only the levels a 16K texture's 320 x 240 render needs.
    """
    if scene.camera.kind != "pinhole" or "mipmap" not in scene.effects:
        return 0
    rows, cols = (int(v) for v in texture_shape)
    # the static arguments render passes (jnp.dtype, not the class jnp.float32; the view vector where the
    # scene has specular): the render of this scene then reuses this program instead of tracing another
    view = _view_geometry(scene, jnp.dtype(jnp.float32), "specular" in scene.effects, True)
    hit, _, _, _, (dudx, dvdx, dudy, dvdy) = view
    hit = np.asarray(hit)
    if not hit.any():
        return 0
    d = [np.asarray(a, np.float64)[hit] for a in (dudx, dvdx, dudy, dvdy)]
    rho2 = np.maximum((d[0] * cols) ** 2 + (d[1] * rows) ** 2, (d[2] * cols) ** 2 + (d[3] * rows) ** 2)
    lod_min = 0.5 * np.log2(max(float(rho2.min()), np.finfo(np.float32).tiny))
    levels = 1
    while scene.mip_levels is None or levels < scene.mip_levels:
        h, w = rows >> (levels - 1), cols >> (levels - 1)
        if h % 2 or w % 2 or h < 2 or w < 2:
            break
        levels += 1
    return int(min(max(np.floor(lod_min - 1.0 / 64), 0), levels - 1))


def coarser_scene(scene: Scene, level: int) -> Scene:
    """``scene`` for rendering from mip level ``level`` as its texture (``finest_mip_level``)."""
    if level == 0 or scene.mip_levels is None:
        return scene
    return dataclasses.replace(scene, mip_levels=scene.mip_levels - level)


# --------------------------------------------------------------------------------------------------
# Rendering


def _check_texture(name, tex):
    if not jnp.issubdtype(tex.dtype, jnp.floating):
        raise ValueError(f"render: textures[{name!r}] must be a float array, got dtype {tex.dtype}")
    ok = tex.ndim == 3 and tex.shape[-1] == 3 if name == "normal" else tex.ndim in (2, 3)
    if name == "albedo" and tex.ndim == 3 and tex.shape[-1] not in (1, 3):
        ok = False
    if not ok:
        want = "[H, W, 3]" if name == "normal" else "[H, W] or [H, W, 3]"
        raise ValueError(f"render: textures[{name!r}] must be {want}, got shape {tex.shape}")


def render(scene: Scene, textures: Mapping[str, jax.Array]) -> jax.Array:
    """Renders the lit road (conventions in the module docstring).

    Args:
      scene: the :class:`Scene` (static effects and size; numeric fields may be traced).
      textures: ``{"normal": [H, W, 3], "albedo": [H, W] or [H, W, 3] (optional)}``; ``"normal"`` is
        required when ``scene.effects`` has ``"normal_map"`` (and unused otherwise).

    Returns:
      ``[height, width, 3]`` linear RGB image (texture size for the top-down camera), not clipped,
      in the textures' float dtype.

    Example:
      >>> img = render(default_scene(), {"normal": normal_map(height, depth=10.0)})
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"render: scene must be a Scene, got {type(scene).__name__}")
    if not isinstance(textures, Mapping):
        raise ValueError(f"render: textures must be a dict, got {type(textures).__name__}")
    unknown = sorted(set(textures) - {"normal", "albedo"})
    if unknown:
        raise ValueError(f"render: unknown texture(s) {unknown}; expected 'normal' and optional 'albedo'")
    tex = {k: jnp.asarray(v) for k, v in textures.items()}
    for name, t in tex.items():
        _check_texture(name, t)
    if "normal_map" in scene.effects and "normal" not in tex:
        raise ValueError("render: the scene's effects include 'normal_map' but textures has no 'normal'")
    if "normal_map" not in scene.effects:
        tex.pop("normal", None)
    if "albedo" in tex and tex["albedo"].ndim == 2:
        tex["albedo"] = tex["albedo"][..., None]
    if scene.camera.kind == "topdown":
        shapes = {t.shape[:2] for t in textures.values()}
        if not shapes:
            raise ValueError("render: the topdown camera takes its size from a texture; got none")
        if len(shapes) != 1:
            raise ValueError(f"render: the topdown camera needs textures of one size, got {sorted(shapes)}")
        size = shapes.pop()
    else:
        size = (scene.height, scene.width)
    dtypes = [t.dtype for t in tex.values()] or [jnp.result_type(float)]
    dtype = jnp.result_type(*dtypes)
    tex = {k: t.astype(dtype) for k, t in tex.items()}
    # The view geometry is its own program where sampled textures are shaded (_view_geometry); a render
    # that shades none (ambient only: its normals are unused) stays one program, one dispatch.
    shaded = "albedo" in tex or ("normal" in tex and bool({"diffuse", "specular"} & set(scene.effects)))
    view = None
    if scene.camera.kind != "topdown" and shaded:
        effects = scene.effects
        view = _view_geometry(scene, jnp.dtype(dtype), "specular" in effects, "mipmap" in effects)
    return _render(scene, tex, view, size=size, dtype=jnp.dtype(dtype))


def _vec(x, dtype):
    return jnp.asarray(x, dtype).reshape(3)


def _lights(scene, dtype):
    if not scene.lights:
        return jnp.zeros((0, 3), dtype), jnp.zeros((0, 3), dtype)
    dirs = jnp.stack([_vec(light.direction, dtype) for light in scene.lights])
    cols = jnp.stack([_vec(light.color, dtype) for light in scene.lights])
    return dirs, cols


def _pinhole(scene, dtype, to_view: bool = True, footprint: bool = True):
    """Per pixel: ``hit [h, w]``, ``u, v [h, w]``, ``to_view [h, w, 3]`` and the UV footprint; ``to_view``
    and ``footprint`` (static) False give ``None`` in their place."""
    cam, hgt, wid = scene.camera, scene.height, scene.width
    pos = _vec(cam.position, dtype)
    view = shading.view_matrix(pos, _vec(cam.look_at, dtype))
    right, up, back = view[0, :3], view[1, :3], view[2, :3]
    tan_half = jnp.tan(jnp.deg2rad(jnp.asarray(cam.fov_deg, dtype)) * 0.5)
    sy = tan_half  # image-plane half height at distance 1
    sx = tan_half * (wid / hgt)
    cols = (2.0 * (jnp.arange(wid, dtype=dtype) + 0.5) / wid - 1.0) * sx  # pixel centres
    rows = (1.0 - 2.0 * (jnp.arange(hgt, dtype=dtype) + 0.5) / hgt) * sy
    d = (
        -back[None, None, :] + cols[None, :, None] * right[None, None, :] + rows[:, None, None] * up[None, None, :]
    )  # [h, w, 3], unnormalized ray directions
    dy = d[..., 1]
    cos_y = dy * jax.lax.rsqrt(sum_last(d * d))  # |d| >= 1: always safe
    hit = (cos_y < -_HORIZON_EPS) & (pos[1] > 0)
    dy_safe = jnp.where(hit, dy, -jnp.ones_like(dy))
    dist = -pos[1] / dy_safe  # ray parameter of the hit (in units of d)
    # Once per pixel, in a buffer of its own: each of the outputs below is a loop of its own on XLA CPU,
    # and each computed the rays and the hit again.
    packed = materialized(jnp.stack([d[..., 0], d[..., 1], d[..., 2], dy_safe, dist]), pos[1])
    d, dy_safe, dist = jnp.stack([packed[0], packed[1], packed[2]], -1), packed[3], packed[4]
    repeat = jnp.asarray(scene.repeat, dtype)
    u = (pos[0] + dist * d[..., 0]) * repeat
    v = (pos[2] + dist * d[..., 2]) * repeat
    # dP/da = dist * (e - d * e_y / d_y) for a screen step a with dd/da = e (analytic footprint).
    e_x = right * (2.0 * sx / wid)  # one pixel to the right
    e_y = -up * (2.0 * sy / hgt)  # one pixel down

    def step(e):
        k = e[1] / dy_safe
        return (repeat * dist * (e[0] - d[..., 0] * k), repeat * dist * (e[2] - d[..., 2] * k))

    planes = (*step(e_x), *step(e_y)) if footprint else None  # (du/dx, dv/dx, du/dy, dv/dy)
    return hit, u, v, safe_normalize(-d) if to_view else None, planes


#: The pinhole's rays, UVs and footprint as their own program, computed once per render. The scene's
#: numbers are traced (no retrace per camera), and inside one program XLA recomputed the rays and the
#: bilinear weights in every consumer of the sampled textures: the diffuse road at 320 x 240 took 4.8 ms,
#: 2.3 ms with the scene folded in as constants. XLA CPU drops ``optimization_barrier``; a program
#: boundary keeps them computed once. Under an outer ``jit`` (a fit's loss) it is inlined again. It
#: computes only what the scene's effects read (``to_view``: specular; ``footprint``: mipmap): each output
#: is a pass over the image, and the diffuse road's unused five took a fifth to a quarter of its render.
_view_geometry = program_cache.program(_pinhole, static_argnums=(1, 2, 3))


@program_cache.program(static_argnames=("size", "dtype"))
def _render(scene: Scene, tex, view, *, size, dtype):
    effects = scene.effects
    t_axis, b_axis, n_axis = shading.road_tangent_frame(dtype)
    if scene.camera.kind == "topdown":
        # One pixel per texel at its centre: bilinear weights are exactly (1, 0, 0, 0) and the
        # footprint is one texel (mip level 0), so the look-up is the texture itself.
        hit = None
        to_view = n_axis
        fetch = {k: t for k, t in tex.items()}
    else:
        hit, u, v, to_view, footprint = _pinhole(scene, dtype) if view is None else view
        fp = footprint if "mipmap" in effects else None
        # Each look-up into a buffer of its own: fused into its readers, its gathers ran once per reader
        # (the normal's three components, its length): the diffuse road at 320 x 240 took 2.8 ms, 1.3 ms
        # with the samples materialized.
        fetch = {k: materialized(_sample(t, u, v, fp, scene.mip_levels), u[0, 0]) for k, t in tex.items()}
    shape = size + (3,)
    if "normal" in fetch:
        n_tan = safe_normalize(fetch["normal"], fallback=jnp.array([0.0, 0.0, 1.0], dtype))
        normal = shading.tangent_to_world(n_tan, t_axis, b_axis, n_axis)
        if hit is not None:  # once per pixel: fused into the [h, w, 3] shading, it was normalized per channel
            normal = materialized(normal, u[0, 0])
    else:
        normal = jnp.broadcast_to(n_axis, shape)
    base = jnp.broadcast_to(_vec(scene.base_color, dtype)[None, None, :], shape)
    if "albedo" in fetch:
        base = base * fetch["albedo"]  # [h, w, 1] or [h, w, 3]
    light_dirs, light_colors = _lights(scene, dtype)
    color = shading.blinn_phong(
        normal,
        to_view,
        light_dirs,
        light_colors,
        base_color=base,
        ambient=jnp.asarray(scene.ambient, dtype),
        specular_strength=jnp.asarray(scene.specular, dtype),
        shininess=jnp.asarray(scene.shininess, dtype),
        diffuse="diffuse" in effects,
        specular="specular" in effects,
    )
    if hit is None:
        return color
    background = jnp.broadcast_to(_vec(scene.background, dtype)[None, None, :], shape)
    return jnp.where(hit[..., None], color, background)
