"""Octave height fields: weighted sums of simplex-noise octaves on a pixel grid, and their normalization.

Conventions:

* A height field is an (H, W) array; row ``r`` is image row ``r`` (row 0 at the top), column ``c`` is
  x. Pixel ``(r, c)`` of octave ``k`` samples noise at lattice coordinates
  ``x = c * f_k * s / sx_k + offset_x``, ``y = r * f_k * s / sy_k + offset_y`` (and ``z = z_k`` for 3D
  octaves), where ``f_k`` is the octave's **frequency in lattice cells per pixel at the base size**,
  ``s = base_size / W`` rescales it when the field is rendered at another width (an export at twice the
  base size shows the same texture with twice the pixels), and ``(sx_k, sy_k)`` is its ``stretch``
  (default ``(1, 1)``): features ``sx`` times longer along x, ``sy`` times along y (streaks along a
  lane, roller marks).
* A periodic octave has period ``f_k * base_size / s`` lattice cells across the texture along each
  axis: it must be an integer (even for 2D octaves) so that the texture tiles. Square textures tile
  exactly.
* Raw fields are un-normalized sums; :func:`normalize_minmax` maps them to [0, 1] as the original did.

Octaves of the same kind (2D, 3D) and periodicity are evaluated together as one batched (``vmap``)
kernel per group, whatever the number of octaves; amplitudes enter afterwards through a tensordot.

Aliasing: simplex noise of lattice frequency ``f`` has 99% of its power below ``1.85 f`` (2D GLM;
3D: 1.71 f; measured from a 2048^2 field at 32 samples per cell), so above ``f = 0.5 / 1.85 = 0.27``
cycles per pixel more than 1% of an octave's power lies past the Nyquist limit and folds back into
low-frequency patterns: the "groove-like formations" the original saw above a fourth. Such octaves
warn once (:func:`check_aliasing`); ``supersample`` averages ``s x s`` samples per pixel to suppress it.
"""

from __future__ import annotations

import dataclasses
import functools
import operator
import warnings
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from asphaltfit._src.core.numerics import host_array, materialized, safe_ratio
from asphaltfit._src.noise import registry as bases
from asphaltfit._src.noise import simplex as noise
from asphaltfit._src.runtime import program_cache

__all__ = [
    "Octave",
    "HeightSpec",
    "HeightParams",
    "height_spec",
    "height_params",
    "height_field",
    "noise_basis",
    "combine",
    "combine_jit",
    "whole_cells",
    "BLENDS",
    "normalize_minmax",
    "standardize",
    "quantize",
    "check_aliasing",
    "ALIAS_FREQUENCY",
]

#: How an octave joins the height so far (:func:`combine`).
BLENDS = ("add", "max", "min")

#: lattice frequency (cycles per pixel) above which more than 1% of an octave's power aliases.
ALIAS_FREQUENCY = 0.27


@dataclasses.dataclass(frozen=True)
class Octave:
    """One noise octave, as a config describes it.

    Attributes:
      kind: ``"2d"`` (``simplex2``) or ``"3d"`` (a z-slice of ``simplex3``).
      frequency: lattice cells per pixel at the base size.
      amplitude: weight in the sum (>= 0).
      z: slice position for 3D octaves (lattice units).
      offset: (x, y) shift in lattice units.
      periodic: periodic (tileable) noise with period ``frequency * base_size`` cells.
      jitter: cellular kinds: feature-point displacement in [0, 1] (``noise/registry.py``).
      width: ``"cracks"``: crack half-width in cells.
      sharpness: ``"ridged"``: the ridge exponent.
      warp: domain warp of the octave's coordinates, in lattice cells (0: none; ``noise/registry.py``).
      stretch: ``(sx, sy)``: the lattice runs at ``frequency / sx`` along x and ``frequency / sy``
        along y, so features are ``sx`` / ``sy`` times longer along each axis (anisotropy).
      blend: how the octave joins the height so far (:data:`BLENDS`): ``"add"`` its weighted field,
        ``"max"`` / ``"min"`` the pointwise max / min of the height so far and the weighted field.
    """

    kind: str
    frequency: float
    amplitude: float
    z: float = 0.0
    offset: tuple[float, float] = (0.0, 0.0)
    periodic: bool = False
    jitter: float = 1.0
    width: float = 0.08
    sharpness: float = 2.0
    warp: float = 0.0
    blend: str = "add"
    stretch: tuple[float, float] = (1.0, 1.0)


@dataclasses.dataclass(frozen=True)
class HeightSpec:
    """The static structure of a height field (hashable: it is closed over at trace time).

    Attributes:
      kinds: per octave, its basis kind (``bases.BASES``).
      periods: per octave, ``(px, py)``: the period in lattice cells across the texture along x and
        y, or ``(0, 0)`` (not periodic).
      base_size: the width in pixels at which frequencies are given.
      variant: the 3D kernel of non-periodic octaves, ``"glm"`` or ``"fixed"``.
      supersample: samples per pixel along each axis (box-averaged).
    """

    kinds: tuple[str, ...]
    periods: tuple[tuple[int, int], ...]
    base_size: int
    variant: str = "glm"
    supersample: int = 1
    warped: tuple[bool, ...] = ()  # per octave, whether it has a domain warp (empty: none has)
    blends: tuple[str, ...] = ()  # per octave, its :data:`BLENDS` entry (empty: every octave adds)
    stretches: tuple[tuple[float, float], ...] = ()  # per octave, its (sx, sy) (empty: none is stretched)

    def __post_init__(self):
        if not self.warped:
            object.__setattr__(self, "warped", (False,) * len(self.kinds))
        # one canonical form each: all-add, unstretched specs compare and hash alike
        if all(b == "add" for b in self.blends):
            object.__setattr__(self, "blends", ())
        if all(tuple(st) == (1.0, 1.0) for st in self.stretches):
            object.__setattr__(self, "stretches", ())

    @property
    def periodic(self) -> tuple[bool, ...]:
        """Per octave, whether it is periodic."""
        return tuple(p[0] > 0 for p in self.periods)

    def stretch(self, k: int) -> tuple[float, float]:
        """Octave ``k``'s ``(sx, sy)``."""
        return self.stretches[k] if self.stretches else (1.0, 1.0)

    @property
    def groups(self) -> tuple[tuple[str, bool, tuple[int, ...]], ...]:
        """Octave indices grouped by (kind, periodic), in first-appearance order."""
        out: dict[tuple[str, bool], list[int]] = {}
        for k, (kind, periodic) in enumerate(zip(self.kinds, self.periodic, strict=True)):
            out.setdefault((kind, periodic), []).append(k)
        return tuple((kind, per, tuple(ix)) for (kind, per), ix in out.items())


class HeightParams(NamedTuple):
    """Traced octave parameters (a pytree); K octaves."""

    amplitude: jax.Array  # (K,) float, >= 0
    frequency: jax.Array  # (K,) float, lattice cells per pixel at the base size
    z: jax.Array  # (K,) float, 3D slice positions (ignored for 2D octaves)
    offset: jax.Array  # (K, 2) float, (x, y) lattice offsets
    jitter: jax.Array  # (K,) float, cellular feature-point jitter in [0, 1]
    width: jax.Array  # (K,) float, crack half-width in cells
    sharpness: jax.Array  # (K,) float, ridge exponent > 0
    warp: jax.Array  # (K,) float, domain-warp amount in cells


def height_spec(octaves: Sequence[Octave], *, base_size: int, variant: str = "glm", supersample: int = 1) -> HeightSpec:
    """Validates octaves and returns their static structure.

    Raises:
      ValueError: unknown kind or variant, non-positive frequency or stretch, negative amplitude, or a
        periodic octave whose period ``frequency * base_size / stretch`` is not a whole number of cells
        along each axis (even for 2D).
    """
    if not octaves:
        raise ValueError("a height field needs at least one octave")
    if variant not in ("glm", "fixed"):
        raise ValueError(f"variant must be 'glm' or 'fixed', got {variant!r}")
    if int(supersample) != supersample or supersample < 1:
        raise ValueError(f"supersample must be a positive integer, got {supersample!r}")
    if int(base_size) != base_size or base_size < 1:
        raise ValueError(f"base_size must be a positive integer, got {base_size!r}")
    kinds, periods, stretches = [], [], []
    for k, o in enumerate(octaves):
        if o.kind not in bases.BASES:
            raise ValueError(f"octave {k}: kind must be one of {sorted(bases.BASES)}, got {o.kind!r}")
        if not 0.0 <= o.jitter <= 1.0 or not o.width > 0 or not o.sharpness > 0 or not np.isfinite(o.warp):
            raise ValueError(
                f"octave {k}: needs jitter in [0, 1], width > 0, sharpness > 0 and a finite warp, got"
                f" {o.jitter!r}, {o.width!r}, {o.sharpness!r}, {o.warp!r}"
            )
        if not (np.isfinite(o.frequency) and o.frequency > 0):
            raise ValueError(f"octave {k}: frequency must be a positive number, got {o.frequency!r}")
        if not (np.isfinite(o.amplitude) and o.amplitude >= 0):
            raise ValueError(f"octave {k}: amplitude must be >= 0, got {o.amplitude!r}")
        stretch = tuple(float(v) for v in o.stretch)
        if len(stretch) != 2 or not all(np.isfinite(v) and v > 0 for v in stretch):
            raise ValueError(f"octave {k}: stretch must be two positive numbers (sx, sy), got {o.stretch!r}")
        period = (0, 0)
        if o.periodic:
            period = tuple(_whole_period(k, o, base_size, axis, sv) for axis, sv in zip("xy", stretch, strict=True))
        kinds.append(o.kind)
        periods.append(period)
        stretches.append(stretch)
    blends = tuple(o.blend for o in octaves)
    for k, b in enumerate(blends):
        if b not in BLENDS:
            raise ValueError(f"octave {k}: blend must be one of {', '.join(BLENDS)}, got {b!r}")
    if supersample > 1 and any(b != "add" for b in blends):
        raise ValueError(
            "a max or min blend needs supersample = 1 (the box average of a max is not the max of box averages)"
        )
    warped = tuple(bool(o.warp != 0) for o in octaves)
    return HeightSpec(
        tuple(kinds), tuple(periods), int(base_size), variant, int(supersample), warped, blends, tuple(stretches)
    )


def whole_cells(frequency: float, base_size: int, stretch: float = 1.0) -> tuple[float, int, bool]:
    """The rule a periodic octave obeys along one axis: ``(cells, period, whole)`` with ``cells =
    frequency * base_size / stretch``, ``period`` its nearest integer and ``whole`` whether ``cells`` is
    that positive integer (to 1e-6 relative). The 2D kinds also need an even period (``bases``)."""
    cells = frequency * base_size / stretch
    period = int(round(cells))
    return cells, period, period >= 1 and abs(cells - period) <= 1e-6 * max(1.0, cells)


def _whole_period(k: int, o: Octave, base_size: int, axis: str, stretch: float) -> int:
    """Periodic octave ``k``'s period along ``axis``: ``frequency * base_size / stretch`` whole cells (even
    for the hexagonal 2D lattice), or a ValueError that says which frequency would do."""
    cells, period, whole = whole_cells(o.frequency, base_size, stretch)
    along = "" if stretch == 1.0 else f" / stretch {stretch:g} (along {axis})"
    if not whole:
        raise ValueError(
            f"octave {k}: a periodic octave needs frequency * base_size{' / stretch' if along else ''} to be a"
            f" whole number of cells, got {o.frequency!r} * {base_size}{along} = {cells:g};"
            f" try frequency = {max(1, period) * stretch:g}/{base_size}"
        )
    if bases.basis(o.kind).even_period and period % 2:
        raise ValueError(
            f"octave {k}: a periodic 2D octave needs an even period (the hexagonal lattice repeats every"
            f" two rows), got {period} cells{along and ' along ' + axis}; try frequency ="
            f" {(period + 1) * stretch:g}/{base_size}"
        )
    return period


def height_params(octaves: Sequence[Octave], *, dtype=jnp.float32) -> HeightParams:
    """Stacks octave values into traced parameter arrays (numpy first, then one transfer per field)."""

    def stack(values, shape=(-1,)):
        return host_array(np.asarray(values, np.float64).reshape(shape), dtype)

    return HeightParams(
        amplitude=stack([o.amplitude for o in octaves]),
        frequency=stack([o.frequency for o in octaves]),
        z=stack([o.z for o in octaves]),
        offset=stack([tuple(o.offset) for o in octaves], (len(octaves), 2)),
        jitter=stack([o.jitter for o in octaves]),
        width=stack([o.width for o in octaves]),
        sharpness=stack([o.sharpness for o in octaves]),
        warp=stack([o.warp for o in octaves]),
    )


_warned: set[tuple] = set()


def check_aliasing(spec: HeightSpec, frequencies: Sequence[float], width: int) -> list[int]:
    """Warns once per octave whose effective frequency at ``width`` pixels aliases; returns their indices."""
    scale = spec.base_size / width / spec.supersample
    bad = []
    for k, f in enumerate(frequencies):
        eff = float(f) * scale / min(spec.stretch(k))  # the finer axis
        if eff > ALIAS_FREQUENCY:
            bad.append(k)
            key = (k, spec.kinds[k], round(eff, 6))
            if key not in _warned:
                _warned.add(key)
                warnings.warn(
                    f"octave {k} ({spec.kinds[k]}, {eff:.3g} cycles/pixel at {width} px) aliases: simplex"
                    f" noise has 1% of its power above 1.85x its lattice frequency, past Nyquist above"
                    f" {ALIAS_FREQUENCY} cycles/pixel; lower its frequency or raise supersample",
                    stacklevel=2,
                )
    return bad


#: Octave kinds whose kernels ``_noise_window`` broadcasts over a group's octaves instead of vmapping.
_BROADCAST_KINDS = frozenset({"2d", "3d"})


@program_cache.program(static_argnames=("spec", "width", "window"))
def _noise_window(params: HeightParams, spec: HeightSpec, r0, c0, *, width: int, window: tuple[int, int]):
    """Each octave's unit noise on pixel rows ``r0 .. r0 + h``, columns ``c0 .. c0 + w`` of a grid
    ``width`` pixels wide: (K, h, w). ``r0``, ``c0`` are traced int32 (moving the window does not
    recompile); pixel indices are exact integers in float32 up to 2^24, so a window's values equal the
    full grid's at the same pixels, bit for bit."""
    h, w = window
    s = spec.supersample
    dtype = params.frequency.dtype
    scale = spec.base_size / width
    sub = (jnp.arange(s, dtype=dtype) + 0.5) / s - 0.5  # sub-pixel sample positions
    cols = ((c0 + jnp.arange(w, dtype=jnp.int32)).astype(dtype)[:, None] + sub[None, :]).reshape(-1)
    rows = ((r0 + jnp.arange(h, dtype=jnp.int32)).astype(dtype)[:, None] + sub[None, :]).reshape(-1)
    grid_shape = (h * s, w * s)
    parts, order = [], []
    for kind, periodic, idx in spec.groups:
        ix = np.asarray(idx)
        periods = jnp.asarray([spec.periods[k] for k in idx], dtype).reshape(len(idx), 2)
        shapes = bases.Shape(params.jitter[ix], params.width[ix], params.sharpness[ix], params.warp[ix])
        freq = params.frequency[ix] * scale
        if spec.stretches:  # per-axis lattice frequencies (dividing by 1.0 would be exact, but is skipped)
            stretch = np.asarray([spec.stretch(k) for k in idx], np.float64)
            fx, fy = freq / jnp.asarray(stretch[:, 0], dtype), freq / jnp.asarray(stretch[:, 1], dtype)
        else:
            fx = fy = freq
        xs = (fx, fy, params.z[ix], params.offset[ix, 0], params.offset[ix, 1], periods, shapes)
        kernel = bases.basis(kind).kernel
        warped = any(spec.warped[k] for k in idx)

        def one(fx, fy, z, ox, oy, period, shape, kernel=kernel, periodic=periodic, warped=warped):
            if periodic:  # offsets wrapped by the period keep float32 coordinates small and exact
                ox, oy = noise.wrap_lattice(ox, period[0]), noise.wrap_lattice(oy, period[1])
            x = jnp.broadcast_to((cols * fx + ox)[None, :], grid_shape)
            y = jnp.broadcast_to((rows * fy + oy)[:, None], grid_shape)
            if warped:
                x, y = bases.warp(x, y, period, shape.warp, periodic=periodic)
            n = kernel(x, y, z, period, shape, periodic=periodic, variant=spec.variant)
            if s > 1:
                n = n.reshape(h, s, w, s).mean(axis=(1, 3))
            return n

        def many(fx, fy, z, ox, oy, period, shape, kernel=kernel, periodic=periodic):
            """``one`` on all of the group's octaves at once, by broadcasting over a leading octave axis. Only
            for the simplex kernels: the cellular ones add a trailing neighbour axis, against which (K, 1, 1)
            per-octave values do not broadcast, so they take ``one``'s scalars under vmap."""
            k = fx.shape[0]
            px, py, z, ox, oy = (v[:, None, None] for v in (period[:, 0], period[:, 1], z, ox, oy))
            if periodic:
                ox, oy = noise.wrap_lattice(ox, px), noise.wrap_lattice(oy, py)
            x = jnp.broadcast_to(cols[None, None, :] * fx[:, None, None] + ox, (k, *grid_shape))
            y = jnp.broadcast_to(rows[None, :, None] * fy[:, None, None] + oy, (k, *grid_shape))
            n = kernel(x, y, z, (px, py), shape, periodic=periodic, variant=spec.variant)
            return n.reshape(k, h, s, w, s).mean(axis=(2, 4)) if s > 1 else n

        # One batched kernel per group of octaves. The simplex kernels are elementwise in every argument,
        # so they broadcast over the octaves: tracing them under vmap took twice as long (0.19-0.24 against
        # 0.10 s for a 2D group), most of a warm command's noise program. The others stay vmapped.
        ys = many(*xs) if kind in _BROADCAST_KINDS and not warped else jax.vmap(one)(*xs)
        parts.append(ys)
        order.extend(idx)
    basis = jnp.concatenate(parts, axis=0) if len(parts) > 1 else parts[0]
    inverse = np.argsort(np.asarray(order))
    return basis[inverse] if not np.array_equal(inverse, np.arange(len(order))) else basis


def noise_basis(
    params: HeightParams,
    spec: HeightSpec,
    shape: int | tuple[int, int],
    *,
    origin: tuple[int, int] = (0, 0),
    width: int | None = None,
) -> jax.Array:
    """Each octave's unit-amplitude noise on the pixel grid: a (K, H, W) array.

    ``height_field`` is ``tensordot(amplitude, noise_basis)``: amplitudes enter linearly, so a fit whose
    only free octave parameters are amplitudes differentiates a tensordot, never the noise, and can
    compute the basis once for a fixed noise realization.

    Args:
      params: octave parameters (traced).
      spec: static structure.
      shape: ``N`` or ``(H, W)``: the pixels to evaluate.
      origin: ``(row, column)`` of the first pixel: a window of a larger grid (tiled exports).
      width: the full grid's width in pixels (frequencies scale with it); ``W`` when ``None``.
    """
    shape = _shape2(shape)
    width = shape[1] if width is None else int(width)
    # host ints as NumPy scalars (jnp.int32 would compile a conversion per call); arrays, traced too, as they are
    r0, c0 = (np.int32(v) if isinstance(v, (int, np.integer)) else jnp.asarray(v, jnp.int32) for v in origin)
    return _noise_window(params, spec, r0, c0, width=width, window=shape)


def _shape2(shape) -> tuple[int, int]:
    shape = (int(shape), int(shape)) if np.ndim(shape) == 0 else tuple(int(v) for v in shape)
    if len(shape) != 2 or min(shape) < 1:
        raise ValueError(f"shape must be N or (H, W) with positive sizes, got {shape!r}")
    return shape


def height_field(params: HeightParams, spec: HeightSpec, shape: int | tuple[int, int], **window) -> jax.Array:
    """The raw weighted sum of octaves on an (H, W) pixel grid (``window``: ``noise_basis``'s origin, width).

    Args:
      params: amplitudes, frequencies, z slices and offsets (traced; differentiable).
      spec: static structure from :func:`height_spec`.
      shape: ``N`` or ``(H, W)`` pixels.

    Returns:
      (H, W) array in the params' dtype (not normalized).

    Example:
      >>> octs = [Octave("3d", 1 / 64, 1.0, z=0.5), Octave("2d", 1 / 8, 0.3)]
      >>> h = height_field(height_params(octs), height_spec(octs, base_size=256), 256)
    """
    return combine_jit(params.amplitude, noise_basis(params, spec, shape, **window), spec.blends)


def combine(amplitude: jax.Array, basis: jax.Array, blends: tuple[str, ...] = ()) -> jax.Array:
    """The height field from a precomputed noise basis ``(K, ...)``.

    With every octave adding (``blends`` empty or all ``"add"``) this is ``sum_k amplitude[k] * basis[k]``,
    written as an unrolled sum so that XLA fuses it into one pass over the pixels (and fuses a dynamic
    slice of a stack of bases into it: a tensordot copied the (K, H, W) operand twice). Otherwise a fold
    in octave order, from ``h_0 = 0``::

        h_{k+1} = h_k + a_k b_k          "add"
        h_{k+1} = max(h_k, a_k b_k)      "max"   (plates: raise the surface to a plate's level)
        h_{k+1} = min(h_k, a_k b_k)      "min"   (cut down to a field: carve flat-bottomed pits)

    ``max``/``min`` are exact (the GLSL export computes the same); their gradient at a tie is split
    between the two sides, so it stays finite. ``blends`` is static.
    """
    amplitude = amplitude.astype(basis.dtype)
    if all(b == "add" for b in blends):
        return _weighted_sum(amplitude, basis)
    h = jnp.zeros(basis.shape[1:], basis.dtype)
    for k, b in enumerate(blends):
        term = amplitude[k] * basis[k]
        h = h + term if b == "add" else jnp.maximum(h, term) if b == "max" else jnp.minimum(h, term)
    return h


@jax.custom_vjp
def _weighted_sum(amplitude: jax.Array, basis: jax.Array) -> jax.Array:
    """``sum_k amplitude[k] basis[k]``, unrolled so that XLA fuses it into one pass over the pixels."""
    return functools.reduce(operator.add, [amplitude[k] * basis[k] for k in range(basis.shape[0])])


def _weighted_sum_bwd(res, g):
    """``(sum_pixels basis[k] g, amplitude[k] g)``, with ``g`` computed once. JAX's own transpose of the
    unrolled sum made XLA copy every ``basis[k]`` out (the forward sum and the k-th reduction both read
    it): 18 copies of 1 MB and 54 small programs at 512^2. The K sums are one reduction over the pixel
    axes: K reductions of ``basis[k] * g`` also copied each ``basis[k]`` out first (0.5 ms apiece in the
    fit step at 512^2). Not a matrix-vector product: a product sums in another order once vmapped,
    which drifted a batch fit 2e-4 from the same fit run alone (``tests/test_batch.py``); the reduction
    does not."""
    amplitude, basis = res
    g = materialized(g, amplitude[0])
    da = jnp.sum(basis * g[None], axis=tuple(range(1, basis.ndim)))
    return da, amplitude.reshape((-1,) + (1,) * g.ndim) * g[None]


_weighted_sum.defvjp(lambda a, b: (_weighted_sum(a, b), (a, b)), _weighted_sum_bwd)


#: ``combine`` as one program (``blends`` static), for callers outside a trace: eager, its sum of K
#: octaves was 2K dispatches and as many programs to load on every command. The noise stays its own
#: program (``noise_basis``), shared with the fit's.
combine_jit = program_cache.program(combine, static_argnums=(2,))


@jax.jit
def normalize_minmax(h: jax.Array) -> jax.Array:
    """Maps ``h`` to [0, 1] by its min and range, as the original did; a flat field maps to zeros.

    A field whose range is below ``4 eps`` of its peak magnitude counts as flat (float32: 4.8e-7): at
    that level the range is rounding noise of the values.

    The gradient reaches all pixels through ``h`` but only two pixels through the min and max, and the
    result does not change when ``h`` is scaled: amplitudes are identifiable only up to a common factor.
    The division is guarded (nested ``where``) so values and gradients stay finite for flat fields.
    """
    # The result does not change when h is scaled, so h is first divided by its (gradient-free) peak
    # magnitude: with amplitudes near 1e30, range**-2 in the quotient's gradient would underflow in
    # float32 and silently drop the gradient through the min and max pixels.
    peak = jax.lax.stop_gradient(jnp.max(jnp.abs(h)))
    h = h / jnp.where(peak > 0, peak, 1.0)
    lo, hi = jnp.min(h), jnp.max(h)
    tiny = jnp.finfo(h.dtype).eps * 4  # relative to the peak now: a range below this is flat
    # Under jit XLA may compute h/peak once for the min and again, rounded differently, for h - lo: the
    # min pixel then came out -1.5e-8 in float32. The clip keeps the promise; it changes no gradient, as
    # the min and max pixels' outputs are constant (0 and 1) whatever the parameters.
    return jnp.clip(safe_ratio(h - lo, hi - lo, tiny), 0.0, 1.0)


@jax.jit
def standardize(h: jax.Array) -> jax.Array:
    """``(h - mean) / std`` with a guarded division (zeros for a flat field).

    Every pixel contributes to the statistics, so gradients are spread over the whole field; used by
    statistics that should not depend on the two extreme pixels.
    """
    m = jnp.mean(h)
    d = h - m
    var = jnp.mean(d * d)
    tiny = jnp.sqrt(jnp.finfo(h.dtype).tiny)
    sd = jnp.sqrt(jnp.where(var > tiny * tiny, var, 1.0))  # sqrt'(0) is infinite: guard it too
    return safe_ratio(d, jnp.where(var > tiny * tiny, sd, 0.0), tiny)


@functools.partial(jax.jit, static_argnames=("bits",))
def quantize(h: jax.Array, *, bits: int = 8) -> jax.Array:
    """Rounds [0, 1] heights to ``bits``-bit levels (x255 or x65535) with a straight-through gradient.

    The forward value is ``round(h * L) / L`` (``L = 2**bits - 1``), exactly what storing the height
    as bytes does; the gradient is the identity, so a fit can see the terracing quantization causes.
    """
    if bits not in (8, 16):
        raise ValueError(f"bits must be 8 or 16, got {bits!r}")
    levels = float(2**bits - 1)
    q = jnp.round(jnp.clip(h, 0.0, 1.0) * levels) / levels
    return h + jax.lax.stop_gradient(q - h)
