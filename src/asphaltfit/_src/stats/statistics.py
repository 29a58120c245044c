"""Statistics of one image, to compare procedural asphalt with a scan (JAX, differentiable).

Conventions, stated once for the whole module:

* **One image per call.** A height map is ``[H, W]``; a normal map is ``[H, W, 3]`` (unit vectors in
  the OpenGL tangent frame: x along increasing column, y up = decreasing row, z out of the surface);
  a photo is ``[H, W, 3]`` linear RGB (sRGB decoded) or ``[H, W]`` linear luminance (a grey photo).
  Every scalar statistic of a photo (spectra, quantiles, pyramids) measures its Rec.709 luminance
  ``0.2126 R + 0.7152 G + 0.0722 B``; the colour statistics measure the RGB (a grey photo's is its
  luminance in all three channels). Rows are image y going down, as stored. Batch with ``jax.vmap``; every
  function here is a kernel for one image and vmaps.
* **Pixel units.** Frequencies are in cycles per pixel, slopes in height units per pixel. Two images
  are comparable when they have the same pixel size (compare a 512 texture with the scan resampled
  to 512).
* **Periodic.** Images are taken to tile: FFTs, differences and blurs wrap around. For photos that
  do not tile, ``window=True`` tapers the band-power FFT with a Hann window.
* **Dtype.** float32 or float64 in, the same dtype out; no NaN or Inf in values or gradients for any
  finite input (constant, binary, tiny variance). Options are static Python values closed over at
  trace time.

Statistics (``N = min(H, W)``):

``band_power_db`` [K], ``K = floor(log2 N)``
    ``x = w * (h - mean(h))`` with ``w = 1``, or with ``window=True`` the periodic 2-D Hann window
    ``w(y, x) = sin^2(pi y / H) sin^2(pi x / W)``. ``P(f) = |DFT2(x)(f)|^2 / sum(w^2)``: normalized
    so that white noise of variance s^2 has ``E P(f) = s^2`` at every f != 0, windowed or not (the
    window's power loss, ``sum(w^2) = (3/8)^2 H W`` for Hann, is divided out). Radial frequency ``r
    = sqrt(fy^2 + fx^2)`` with ``fy = fftfreq(H)``, ``fx = fftfreq(W)``. Band ``k = 0 .. K-1`` holds
    ``2^-(k+1) <= r < 2^-k`` (k = 0 is the finest, wavelengths of 1 to 2 pixels, the corners r up to
    0.707 included), value ``10 log10(mean_{f in band k} P(f) + EPS)``: the mean over the full
    frequency plane (both Hermitian halves). DC (r = 0) is in no band and the mean is removed. The
    lowest octave ``1/N <= r < 2/N`` is included although it holds only 8 frequencies (4 independent:
    one sample's value scatters by about 2 dB): it carries the texture's largest features, and a fit
    matches the expected statistics of several noise realizations (``fit.realization = "several"``),
    not one sample's. White noise of variance s^2 gives ``10 log10(s^2)`` in every band.
``hann_band_power_db`` [K]
    ``band_power_db`` with the Hann window, whatever ``window`` says. A texture that tiles measures
    nearly the same either way; a scan or photo that does not quite tile (a brightness trend, a seam)
    does not: its wrap-around step adds power falling as 1/f^2, 5-8 dB in the two lowest bands of
    Poly Haven's asphalt_02 scan. Fit this one to match what the scan's surface holds, not its seams.
``quantiles`` [Q], ``Q = QUANTILE_COUNT = 64``
    Sorted values ``v_0 <= .. <= v_{n-1}`` of the n pixels; at the midpoint probabilities ``p_i = (i
    + 1/2) / Q`` the value at fractional rank ``t_i = p_i n - 1/2`` (clamped to [0, n-1]), linear
    between neighbouring ranks (numpy's ``method="hazen"``). Then ``mean_i |qa_i - qb_i|`` is the
    midpoint-rule Wasserstein-1 distance ``integral_0^1 |Qa(p) - Qb(p)| dp`` between the two value
    distributions.

    ``image_stats(..., quantile_bins=B)`` estimates every quantile statistic from a histogram instead
    of a sort; the fit's loss does (``fit.quantile_bins``: 16384 bins, or one for every 16 pixels where
    that is fewer). The values go into ``B`` equal bins over [min, max], and the ``c_k`` values of bin
    ``k`` are taken as spread evenly over it: the value at fractional rank ``t`` is ``min + (k + (t + 1/2
    - S_k) / c_k) (max - min) / B`` for the bin with ``S_k <= t + 1/2 < S_k + c_k`` (``S_k``: the values
    in the bins below; rank ``r`` stands at ``r + 1/2``), the grouped-data quantile. Its gradient is
    shared evenly by the values of bin ``k``, as a tie's is by the tied values. It is a count, a
    cumulative sum and a look-up, no sort, several times faster than the exact sort (``benchmarks/run.py``,
    section 1; ``benchmarks/HISTORY.md``, "Measured in module docstrings"). With ``B = 16384`` at 512 its W1
    from the exact quantiles of every pixel is 1.9-2.2e-5 for the heights and 7e-6 for the slopes of
    the two shipped scans (the strided sort's: 0.7-1.7e-4 and 6-8e-5), and 4e-6 and 3e-7 on
    asphalt.toml's texture (the strided sort's: 2.3e-4 and 8.2e-4, its lattice beating with the finest
    octave's), against W1 of ~5e-3 left at the end of a fit. A bin is ``(max - min) / B`` wide, so
    outliers that stretch the range coarsen it. Fingerprints are measured exactly, on every pixel.
``level_histogram`` [256]
    The share of pixels at each 8-bit level ``j / 255``: a pixel of value ``v`` (clipped to [0, 1]) adds
    ``1 - frac`` to level ``floor(255 v)`` and ``frac`` to the next (linear binning, so the histogram is
    differentiable in ``v``); divided by the pixel count. Distance: ``sqrt(sum (a - b)^2)``. It sees
    what 64 quantiles cannot: a density spike, one grey level holding 15% of the pixels instead of 3%
    (posterization), costs about 0.12 here and almost nothing in W1.
``slope_quantiles`` [Q]
    Quantiles of ``|grad h| = sqrt(gx^2 + gy^2)``, ``gx = (h[y, x+1] - h[y, x-1]) / 2``, ``gy =
    (h[y+1, x] - h[y-1, x]) / 2`` (periodic central differences, height units per pixel).
``tilt_quantiles``, ``nx_quantiles``, ``ny_quantiles`` [Q] (normal maps)
    Quantiles of ``tilt = atan2(sqrt(nx^2 + ny^2), nz)`` (radians from +z, in [0, pi];
    scale-invariant), of ``nx`` and of ``ny``.
``normal_band_power_db`` [K] (normal maps)
    ``10 log10((B_k(nx) + B_k(ny)) / 2 + EPS)`` with ``B_k`` the band means of ``P`` above: the
    spectrum of the tangential (slope) part of the normals.
``hann_orientation_db`` [S], ``S = ORIENTATIONS = 8``
    How the power is spread over orientations: the Hann-windowed periodogram ``P`` above, in the
    octave bands ``k >= 1`` (inside the Nyquist square) whose lower edge is at least ``4 / N`` (the
    lowest two bands hold too few frequencies to have an orientation) and sectors ``s`` of the
    frequency angle ``theta = atan2(fy, fx) mod pi``, ``|theta - s pi / S| < pi / (2 S)`` (mod pi;
    s = 0 is horizontal frequency, change along the columns), the Nyquist row and column left out
    (their sign, so their angle, is ambiguous); ``D_ks = 10 log10(mean_{band k, sector s} P +
    EPS)``; value ``mean_k (D_ks - mean_s D_ks)``: 0 in every sector for an isotropic image. A
    photo's shading under a directional light is a directional derivative of the height, whose
    power lies along the light's azimuth: this sees the azimuth modulo pi. Of a height: its
    anisotropy (streaks along a lane; stretched octaves can match it).
``channel_quantiles`` [3 Q], ``chroma_quantiles`` [2 Q] (photos)
    The quantiles (as ``quantiles``) of R, of G and of B, concatenated; and of the chromaticities ``r
    = R / (R + G + B)`` and ``g = G / (R + G + B)`` (1/3 where the sum is 0): colour apart from
    brightness.
``pyramid_var_db``, ``pyramid_skew``, ``pyramid_kurt`` [L], ``L = floor(log2 N) - 3``
    Marginal moments of the bands of a filter-subtract-decimate pyramid (Anderson et al. 1984), in
    the spirit of Portilla & Simoncelli's marginal statistics: ``g_0 = h``; ``B`` the separable
    periodic binomial blur ``[1, 4, 6, 4, 1] / 16``; band ``l_k = g_k - B g_k``; ``g_{k+1} = (B
    g_k)[::2, ::2]``. Levels ``k = 0 .. L-1`` (the coarsest is 16 pixels on its short side). With
    ``c = l_k - mean(l_k)`` and ``m_j = mean(c^j)``: ``var_db = 10 log10(m2 + EPS)``, ``skew = m3 /
    (m2 + EPS)^(3/2)``, ``kurt = m4 / (m2 + EPS)^2`` (not excess: Gaussian 3). A flat band gives
    -120 dB, skew 0 and kurt 0; the EPS biases only bands whose RMS is near 1e-6. Odd sizes decimate
    with one irregular wrap step.

``EPS = 1e-12`` (image units squared) is a floor 1e-6 below the 8-bit quantization noise power
``(1/255)^2 / 12 = 1.3e-6``, so it never matters for a real scan and keeps constants finite.

Distances (``stat_distance``), each in its statistic's own units: ``*_db``: RMS difference in dB;
``*quantiles``: mean absolute difference (W1, in image units / radians); ``pyramid_skew`` and
``pyramid_kurt``: RMS difference. Both have gradient 0 (not NaN, not an arbitrary subgradient) where
the two are equal: the RMS through a nested-``where`` square root, the absolute value through a
``where``.

Sorting: quantiles sort the values as integers. A float's IEEE bits, with the non-sign bits flipped
where the sign is set, are a signed integer in the floats' order (``_sortable``), and XLA's CPU sort of
262k int32 keys is several times faster than its float32 sort (a comparator call per comparison). Only
values come out of the sort, so no gradient flows through it; the quantile ``q_j`` then takes its
gradient from the pixels equal to it, averaged over ties (``_attach``: each pixel finds its
candidate rank by ``searchsorted`` among the selected sorted values): where the values are distinct
that is the exact gradient of the order statistic, the pixel at that rank; on ties (a flat image) every
tied pixel shares it, the symmetric subgradient. There is no host callback, so every program that uses
a statistic can go to JAX's persistent compilation cache, and it runs unchanged on any backend. The
binned estimate (``quantile_bins``) does not sort at all.

Example::

    s = image_stats(h, kind="height", which=DEFAULT_STATS["height"])
    loss = sum(stat_distance(k, s[k], ref[k]) for k in s)
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from asphaltfit._src.core.color import luminance
from asphaltfit._src.core.numerics import materialized, safe_ratio, safe_sqrt
from asphaltfit._src.runtime import program_cache
from asphaltfit._src.stats import pyramid

EPS = 1e-12
QUANTILE_COUNT = 64
ORIENTATIONS = 8
HISTOGRAM_LEVELS = 256  # the 8-bit levels

_BINOMIAL = (1.0 / 16, 4.0 / 16, 6.0 / 16, 4.0 / 16, 1.0 / 16)  # [1, 4, 6, 4, 1] / 16, sums to 1


# ------------------------------------------------------------------------------------------ helpers
def _to_db(power: jax.Array) -> jax.Array:
    """``10 log10(power + EPS)``."""
    return 10 * jnp.log10(power + EPS)


def _band_count(shape: tuple[int, ...]) -> int:
    """K = floor(log2 min(H, W)) octave bands, the lowest (1/N <= r < 2/N) included."""
    return max(int(math.floor(math.log2(min(shape)))), 0)


def _level_count(shape: tuple[int, ...]) -> int:
    """L = floor(log2 min(H, W)) - 3 pyramid levels."""
    return max(int(math.floor(math.log2(min(shape)))) - 3, 0)


@functools.lru_cache(maxsize=64)
def _band_layout(height: int, width: int) -> tuple[np.ndarray, np.ndarray, int]:
    """For the rfft2 half plane [H, W//2 + 1]: band id per frequency (K where in no band), the
    Hermitian weight (2 for a column standing for a conjugate pair, else 1) and K.

    Exact at the edges: with integer frequency indices (iy, jx), ``r^2 = s / D`` where ``s = iy^2
    W^2 + jx^2 H^2`` and ``D = H^2 W^2`` are integers (exact in float64 up to 8192 pixels), and
    ``4^-(k+1) <= r^2 < 4^-k`` is tested as ``D 4^-(k+1) <= s < D 4^-k`` (scalings by powers of two
    are exact).
    """
    k_count = _band_count((height, width))
    iy = np.arange(height, dtype=np.int64)
    iy = np.where(iy > (height - 1) // 2, iy - height, iy)[:, None]  # fftfreq(H) * H
    jx = np.arange(width // 2 + 1, dtype=np.int64)[None, :]  # rfftfreq(W) * W
    s = (iy**2 * width**2 + jx**2 * height**2).astype(np.float64)
    d = float(height**2 * width**2)
    ids = np.full(s.shape, k_count, dtype=np.int32)
    for k in range(k_count):
        ids[(s >= d * 0.25 ** (k + 1)) & (s < d * 0.25**k)] = k
    weight = np.full(s.shape, 2.0)
    weight[:, 0] = 1.0
    if width % 2 == 0:
        weight[:, -1] = 1.0  # the Nyquist column is its own conjugate
    return ids, weight, k_count


def _hann(n: int) -> np.ndarray:
    """Periodic Hann window ``sin^2(pi i / n)``, i = 0 .. n-1 (float64)."""
    return np.sin(np.pi * np.arange(n) / n) ** 2


def _band_means(x: jax.Array, *, window: bool) -> jax.Array:
    """Mean normalized periodogram ``P`` per octave band (see the module docstring), shape [K]."""
    height, width = x.shape
    dtype = x.dtype
    x = x - jnp.mean(x)
    if window:
        w = np.outer(_hann(height), _hann(width))
        x = x * jnp.asarray(w, dtype)
        norm = float(np.sum(w**2))
    else:
        norm = float(height * width)
    spectrum = jnp.fft.rfft2(x)
    power = (jnp.real(spectrum) ** 2 + jnp.imag(spectrum) ** 2) / norm
    ids, weight, k_count = _band_layout(height, width)
    sums = jax.ops.segment_sum(
        (power * jnp.asarray(weight, dtype)).ravel(),
        jnp.asarray(ids.ravel()),
        num_segments=k_count + 1,
        indices_are_sorted=False,
    )[:k_count]
    counts = np.bincount(ids.ravel(), weights=weight.ravel(), minlength=k_count + 1)[:k_count]
    return sums / jnp.asarray(counts, dtype)


@functools.lru_cache(maxsize=64)
def _orientation_layout(height: int, width: int) -> tuple[np.ndarray, np.ndarray, int, int]:
    """For the rfft2 half plane: the (band, sector) cell of each frequency (``bands * S`` where in none,
    module docstring), the Hermitian weight, the number of bands used and ``S``."""
    band_ids, weight, k_count = _band_layout(height, width)
    n = min(height, width)
    # bands k >= 1 (r < 1/2: inside the Nyquist square, so every sector holds frequencies) down to the
    # lowest whose lower edge is >= 4 / N
    used_bands = [k for k in range(1, k_count) if 2.0 ** -(k + 1) >= 4.0 / n]
    bands = len(used_bands)
    fy = np.fft.fftfreq(height)[:, None]
    fx = np.fft.rfftfreq(width)[None, :]
    theta = np.mod(np.arctan2(fy, fx), np.pi)
    sector = np.mod(np.floor(theta / (np.pi / ORIENTATIONS) + 0.5), ORIENTATIONS).astype(np.int32)
    # The Nyquist row and column (|f| = 1/2 along an axis, even sides) alias +1/2 and -1/2: their angle is
    # ambiguous, so they are left out (kept, half-plane and full-plane sums would give them different sectors).
    nyquist = (np.abs(fy) == 0.5) | (np.abs(fx) == 0.5)
    used = (band_ids >= 1) & (band_ids <= bands) & ~nyquist
    ids = np.where(used, (band_ids - 1) * ORIENTATIONS + sector, bands * ORIENTATIONS).astype(np.int32)
    counts = np.bincount(ids.ravel(), weights=weight.ravel(), minlength=bands * ORIENTATIONS + 1)
    assert counts[: bands * ORIENTATIONS].min() > 0, (height, width)  # internal: every cell holds frequencies
    return ids, weight, bands, ORIENTATIONS


def hann_orientation_db(image: jax.Array) -> jax.Array:
    """Relative Hann-windowed power per orientation sector, in dB (module docstring), [S]."""
    _check_image(image, 2, "hann_orientation_db")
    height, width = image.shape
    dtype = image.dtype
    w = np.outer(_hann(height), _hann(width))
    x = (image - jnp.mean(image)) * jnp.asarray(w, dtype)
    spectrum = jnp.fft.rfft2(x)
    power = (jnp.real(spectrum) ** 2 + jnp.imag(spectrum) ** 2) / float(np.sum(w**2))
    ids, weight, bands, sectors = _orientation_layout(height, width)
    cells = bands * sectors
    sums = jax.ops.segment_sum((power * jnp.asarray(weight, dtype)).ravel(), jnp.asarray(ids.ravel()), cells + 1)
    counts = np.bincount(ids.ravel(), weights=weight.ravel(), minlength=cells + 1)[:cells]
    db = _to_db(sums[:cells] / jnp.asarray(counts, dtype)).reshape(bands, sectors)
    return jnp.mean(db - jnp.mean(db, axis=1, keepdims=True), axis=0)


def chromaticity(rgb: jax.Array) -> jax.Array:
    """``[..., 2]`` chromaticities ``(R, G) / (R + G + B)`` of linear RGB ``[..., 3]`` (1/3 where the sum is 0)."""
    total = rgb[..., 0] + rgb[..., 1] + rgb[..., 2]
    return jnp.stack([safe_ratio(rgb[..., c], total, 0.0) + jnp.where(total > 0, 0.0, 1.0 / 3) for c in (0, 1)], -1)


def _sortable(x: jax.Array) -> jax.Array:
    """Integer keys in the order of the float values ``x`` (an involution on the bit patterns, so it also
    maps sorted keys back): the IEEE bits, non-sign bits flipped where the sign bit is set."""
    bits = lax.bitcast_convert_type(x, jnp.int32 if x.dtype == jnp.float32 else jnp.int64)
    return jnp.where(bits < 0, bits ^ jnp.asarray(np.iinfo(bits.dtype).max, bits.dtype), bits)


def _order_statistics(flat: jax.Array, ranks: np.ndarray) -> jax.Array:
    """The elements of 1-D ``flat`` (float32 or float64) at the static ``ranks`` of its ascending order,
    through an integer sort (module docstring); no gradient."""
    keys = jnp.sort(_sortable(lax.stop_gradient(flat)))[ranks]
    keys = jnp.where(keys < 0, keys ^ jnp.asarray(np.iinfo(keys.dtype).max, keys.dtype), keys)
    return lax.bitcast_convert_type(keys, flat.dtype)


@functools.partial(jax.custom_vjp, nondiff_argnums=(4,))
def _group_gradient(flat, index, k, c, bins):
    """Zeros like ``k``, whose gradient hands entry ``j``'s cotangent to the finite values of group ``k_j``
    (``flat``'s elements with ``index`` equal to it: a histogram bin, or the values tied with an order
    statistic), ``1 / c_j`` each (``c_j``: the values in the group). The forward pass is no work: written
    as a segment sum of ``flat - stop_gradient(flat)``, its value 0 was a scatter of every pixel per
    quantile statistic."""
    return jnp.zeros(k.shape, flat.dtype)


def _group_gradient_fwd(flat, index, k, c, bins):
    return _group_gradient(flat, index, k, c, bins), (flat, index, k, c)


def _group_gradient_bwd(bins, res, g):
    flat, index, k, c = res
    per_group = jnp.zeros(bins, g.dtype).at[k].add(g / c)
    d = materialized(per_group[index], g[0])  # its own pass: a gather fused into the summed cotangent slows it
    return jnp.where(jnp.isfinite(flat), d, 0), None, None, None


_group_gradient.defvjp(_group_gradient_fwd, _group_gradient_bwd)


def _attach(selected: jax.Array, flat: jax.Array) -> jax.Array:
    """``selected`` (ascending values of ``flat``, no gradient) with each entry's gradient taken from the
    elements of ``flat`` equal to it, averaged over them (module docstring). Equal entries of
    ``selected`` share one group of elements (the first such entry's), so each gets the full gradient."""
    x0 = lax.stop_gradient(flat)
    m = selected.shape[0]
    j = jnp.clip(jnp.searchsorted(selected, x0), 0, m - 1)  # the first selected entry >= each element
    match = x0 == selected[j]
    group = jnp.where(match, j, m)  # elements equal to no entry: group m, which no entry reads
    count = jax.ops.segment_sum(match.astype(jnp.int32), j, num_segments=m)
    first = jnp.searchsorted(selected, selected)  # the entry whose group an equal entry shares
    c = jnp.maximum(count[first], 1).astype(flat.dtype)
    return selected + _group_gradient(flat, group, first, c, m + 1)


# --------------------------------------------------------------------------------------- statistics
def band_power_db(image: jax.Array, *, window: bool = False) -> jax.Array:
    """Radially averaged power in octave bands, in dB (module docstring), for one [H, W] image.

    Args:
      image: [H, W] float, H, W >= 4.
      window: static; taper with a periodic 2-D Hann window (power loss compensated) for non-tiling
        photos.

    Returns:
      [K] with K = floor(log2 min(H, W)); entry k covers 2^-(k+1) <= r < 2^-k cycles/pixel.
    """
    _check_image(image, 2, "band_power_db")
    return _to_db(_band_means(image, window=window))


def quantiles(values: jax.Array, *, count: int = QUANTILE_COUNT, bins: int | None = None) -> jax.Array:
    """Midpoint-probability quantiles ``p_i = (i + 1/2) / count`` of all elements (numpy "hazen").

    Args:
      values: any shape, float; flattened.
      count: static number of quantiles.
      bins: static; None sorts (exact), an int estimates them from that many bins (module docstring).

    Returns:
      [count], ascending.
    """
    flat = jnp.ravel(values)
    n = flat.shape[0]
    if n < 1 or count < 1:
        raise ValueError(f"quantiles: need at least one value and count >= 1, got {n} values, {count=}")
    t = np.clip((np.arange(count) + 0.5) / count * n - 0.5, 0, n - 1)
    if bins is not None:
        return _binned_quantiles(flat, t, bins)
    lo = np.floor(t).astype(np.int64)
    hi = np.minimum(lo + 1, n - 1)
    frac = jnp.asarray(t - lo, flat.dtype)
    ranks, back = np.unique(np.concatenate([lo, hi]), return_inverse=True)
    picked = _attach(_order_statistics(flat, ranks), flat)[back]
    return (1 - frac) * picked[:count] + frac * picked[count:]


def _binned_quantiles(flat: jax.Array, ranks: np.ndarray, bins: int) -> jax.Array:
    """The values of 1-D ``flat`` at the static fractional ``ranks``, estimated from ``bins`` equal bins
    over [min, max] (module docstring). Written so that no intermediate overflows for finite values: the
    bin width is ``max / B - min / B``, a value's place in it a ratio in [0, 1], and the result a convex
    combination of min and max (exactly min where all values are equal)."""
    x0 = lax.stop_gradient(flat)
    lo, hi = jnp.min(x0), jnp.max(x0)
    width = hi * (1.0 / bins) - lo * (1.0 / bins)
    spread = width > 0
    share = jnp.where(spread, (x0 * (1.0 / bins) - lo * (1.0 / bins)) / jnp.where(spread, width, 1), 0)
    index = jnp.clip(jnp.floor(share * bins), 0, bins - 1).astype(jnp.int32)
    counts = jax.ops.segment_sum(jnp.ones(flat.shape, jnp.int32), index, num_segments=bins)
    ends = jnp.cumsum(counts)
    place = jnp.asarray(ranks + 0.5, flat.dtype)  # rank r stands at r + 1/2 of its bin's run
    k = jnp.searchsorted(ends, place, side="right")  # ends[k - 1] <= place < ends[k]: a non-empty bin
    c = counts[k].astype(flat.dtype)
    s = (k.astype(flat.dtype) + (place - (ends[k] - counts[k]).astype(flat.dtype)) / c) / bins
    s = jnp.clip(s, 0, 1)
    return jnp.where(spread, (1 - s) * lo + s * hi, lo) + _group_gradient(flat, index, k, c, bins)


def level_histogram(values: jax.Array, *, levels: int = HISTOGRAM_LEVELS) -> jax.Array:
    """Share of the values at each of ``levels`` evenly spaced levels ``j / (levels - 1)`` of [0, 1]
    (module docstring), by linear (triangle) binning: differentiable in the values, [levels], sums to 1."""
    flat = jnp.ravel(values)
    t = jnp.clip(flat, 0.0, 1.0) * (levels - 1)
    i = jnp.clip(jnp.floor(lax.stop_gradient(t)), 0, levels - 2).astype(jnp.int32)
    frac = t - i.astype(t.dtype)
    return _linear_binning(frac, i, levels) / flat.shape[0]


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def _linear_binning(frac, i, levels):
    """``counts[j] = sum_{i = j} (1 - frac) + sum_{i + 1 = j} frac``, [levels], in one scatter of
    rows ``(1 - frac, frac)``. Its gradient, ``frac``'s cotangent ``G[i + 1] - G[i]``, is one gather of the
    differences, in a pass of its own: JAX's transpose of two segment sums gathered twice, inside the
    fusion that sums every statistic's cotangent, which a gather slows."""
    rows = jnp.zeros((levels - 1, 2), frac.dtype).at[i].add(jnp.stack([1 - frac, frac], -1))
    zero = jnp.zeros((1,), frac.dtype)
    return jnp.concatenate([rows[:, 0], zero]) + jnp.concatenate([zero, rows[:, 1]])


def _linear_binning_fwd(frac, i, levels):
    return _linear_binning(frac, i, levels), i


def _linear_binning_bwd(levels, i, g):
    return materialized((g[1:] - g[:-1])[i], g[0]), None


_linear_binning.defvjp(_linear_binning_fwd, _linear_binning_bwd)


def histogram_distance(a: jax.Array, b: jax.Array) -> jax.Array:
    """Euclidean distance ``sqrt(sum (a - b)^2)`` between two level histograms; gradient 0 where equal.

    Not total variation: with linear binning a pixel's gradient is the difference of the distance's
    slopes at its two levels, which for TV (slopes +-1) vanishes wherever both levels differ the same
    way, so a sparse histogram would not pull at all; squared differences always pull, and most where
    one level holds far more than its share (a spike of 0.12 costs 0.12, spread noise of 0.003 per
    level 0.05).
    """
    return safe_sqrt(jnp.sum((a - b) ** 2))


def wasserstein1(qa: jax.Array, qb: jax.Array) -> jax.Array:
    """Midpoint-rule W1 distance between two quantile vectors at the same probabilities:
    ``mean |qa - qb|``.

    Where ``qa_i == qb_i`` the gradient is 0 (the minimum-norm subgradient; ``jnp.abs`` alone gives
    1).
    """
    d = qa - qb
    return jnp.mean(jnp.where(d == 0, 0, jnp.abs(d)))


def slope_magnitude(height: jax.Array) -> jax.Array:
    """``|grad h|`` by periodic central differences, height units per pixel, [H, W]."""
    gx = _periodic_filter(height, (-0.5, 0.0, 0.5), axis=1)
    gy = _periodic_filter(height, (-0.5, 0.0, 0.5), axis=0)
    return safe_sqrt(gx**2 + gy**2)


def slope_quantiles(height: jax.Array, *, count: int = QUANTILE_COUNT, bins: int | None = None) -> jax.Array:
    """Quantiles of the gradient magnitude of one [H, W] height map (H, W >= 3), [count]; ``bins``
    (static): estimated from that many bins (``quantiles``)."""
    _check_image(height, 2, "slope_quantiles")
    return quantiles(slope_magnitude(height), count=count, bins=bins)


def tilt(normals: jax.Array) -> jax.Array:
    """Angle from +z, ``atan2(sqrt(nx^2 + ny^2), nz)`` in radians, [H, W]; 0 for a zero vector."""
    nx, ny, nz = normals[..., 0], normals[..., 1], normals[..., 2]
    rho = safe_sqrt(nx**2 + ny**2)
    ok = (rho > 0) | (nz != 0)
    return jnp.where(ok, jnp.arctan2(rho, jnp.where(ok, nz, 1)), 0)


def pyramid_moments(image: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(var_db, skew, kurt), each [L], of the filter-subtract-decimate pyramid's bands (module doc).

    Args:
      image: [H, W] float, H, W >= 16.
    """
    _check_image(image, 2, "pyramid_skew")
    level = image
    var_db, skew, kurt = [], [], []
    for _ in range(_level_count(image.shape)):
        blurred = _blur(level)
        band = level - blurred
        c = band - jnp.mean(band)
        c2 = c * c
        m2 = jnp.mean(c2)
        m3 = jnp.mean(c2 * c)
        m4 = jnp.mean(c2 * c2)
        # Multiply by r = 1 / (m2 + EPS) rather than divide by (m2 + EPS)^2: the quotient rule's
        # squared denominator, 1e-48 for a flat band, underflows float32 and turns the gradient into
        # 0/0.
        r = 1 / (m2 + EPS)
        var_db.append(_to_db(m2))
        skew.append(m3 * r * jnp.sqrt(r))
        kurt.append(m4 * r * r)
        level = blurred[::2, ::2]
    return jnp.stack(var_db), jnp.stack(skew), jnp.stack(kurt)


@jax.custom_vjp
def _blur(image: jax.Array) -> jax.Array:
    """Separable periodic binomial blur ``[1, 4, 6, 4, 1] / 16`` along both axes.

    One 2-pixel wrap-around pad of the whole image, then 5 static slices along each axis (XLA fuses
    them); 2.5x faster to run than a sum of ``jnp.roll`` s and quicker to compile than two wrapped
    passes. The kernel is symmetric, so the blur is its own adjoint: its gradient is the blur of the
    cotangent (``_blur_vjp``), one fused pass, where JAX's transpose of the slices was 10 padded copies.
    """
    height, width = image.shape
    padded = jnp.pad(image, 2, mode="wrap")
    rows = sum(c * padded[i : i + height, :] for i, c in enumerate(_BINOMIAL))
    return sum(c * rows[:, j : j + width] for j, c in enumerate(_BINOMIAL))


def _blur_vjp(_, g):
    return (_blur(g),)


_blur.defvjp(lambda image: (_blur(image), None), _blur_vjp)


def _periodic_filter(image: jax.Array, taps: tuple[float, ...], *, axis: int) -> jax.Array:
    """``out[i] = sum_j taps[j] image[i + j - r]`` along ``axis``, indices wrapping;
    ``len(taps) = 2r + 1`` odd.

    One wrap-around pad and ``len(taps)`` static slices (XLA fuses them into one loop). Its adjoint is
    the same filter with the taps reversed, which is what its gradient computes (one fused pass; JAX's
    transpose of the slices was one padded copy per tap).
    """
    return _correlate(image, tuple(taps), axis)


@functools.partial(jax.custom_vjp, nondiff_argnums=(1, 2))
def _correlate(image: jax.Array, taps: tuple[float, ...], axis: int) -> jax.Array:
    n = image.shape[axis]
    r = len(taps) // 2
    take = functools.partial(lax.slice_in_dim, axis=axis)
    padded = jnp.concatenate([take(image, n - r, n), image, take(image, 0, r)], axis=axis)
    return sum(c * take(padded, j, j + n) for j, c in enumerate(taps) if c != 0)


_correlate.defvjp(
    lambda image, taps, axis: (_correlate(image, taps, axis), None),
    lambda taps, axis, _, g: (_correlate(g, taps[::-1], axis),),
)


# -------------------------------------------------------------------------------------- entry point
def _check_image(image, ndim: int, name: str) -> None:
    """Static checks (shape and dtype are known before tracing)."""
    if image.ndim != ndim:
        raise ValueError(f"{name}: expected a {ndim}-D image, got shape {tuple(image.shape)}")
    if not jnp.issubdtype(image.dtype, jnp.floating):
        raise ValueError(f"{name}: expected a float image, got dtype {image.dtype}")
    need = MIN_SIZE[name]
    if min(image.shape[:2]) < need:
        raise ValueError(f"{name}: needs an image of at least {need}x{need} pixels, got {tuple(image.shape[:2])}")


# ------------------------------------------------------------------------------------------ registry
def rms_distance(a: jax.Array, b: jax.Array) -> jax.Array:
    """``sqrt(mean((a - b)^2))``, gradient 0 (not NaN) where ``a == b``."""
    return safe_sqrt(jnp.mean((a - b) ** 2))


@dataclasses.dataclass(frozen=True)
class Statistic:
    """One statistic of the registry.

    Attributes:
      name: its name in configs, fingerprints and metrics.
      kinds: the image kinds it measures (``"height"``: [H, W]; ``"normal"``: [H, W, 3]; ``"photo"``: [H, W, 3]
        linear RGB, whose luminance [H, W] the scalar statistics see).
      min_size: the smallest short side (pixels) it accepts.
      distance: ``(a, b) -> scalar`` in the statistic's own units.
      compute: ``(image, *, window, shared) -> array``; ``shared`` is a dict, new for every call, in which
        statistics of one family store intermediates computed once for all of them (the pyramid).
      default_for: the kinds whose default loss includes it.
      binned: ``compute`` also takes ``bins`` (static): None for the exact quantiles, an int to
        estimate them from that many bins (the quantile statistics, module docstring).
      size_multiple: its sizes must be multiples of this (the steerable pyramid's: ``2^scales``).
      length: ``(H, W) shape -> int``, its length on an [H, W] image, known without computing it (None: its
        shape is found by tracing ``compute``, about 30 ms; ``tests/test_stats.py`` checks every length
        against the traced shape).
    """

    name: str
    kinds: tuple[str, ...]
    min_size: int
    distance: Callable[[jax.Array, jax.Array], jax.Array]
    compute: Callable[..., jax.Array]
    default_for: tuple[str, ...] = ()
    binned: bool = False
    size_multiple: int = 1
    length: Callable[[tuple[int, int]], int] | None = None


#: Every statistic, by name, in a fixed order (fingerprints list them in this order).
STATISTICS: dict[str, Statistic] = {}


def register_statistic(stat: Statistic) -> Statistic:
    """Adds ``stat`` to :data:`STATISTICS` (a name may be registered once)."""
    if stat.name in STATISTICS:
        raise ValueError(f"statistic {stat.name!r} is registered already")
    STATISTICS[stat.name] = stat
    return stat


def _moments(image, shared):
    if "pyramid_moments" not in shared:
        shared["pyramid_moments"] = pyramid_moments(image)
    return shared["pyramid_moments"]


_SCALAR = ("height", "photo")  # heights and photo luminance are both [H, W] scalar images


def _moment(index: int):
    return lambda image, *, shared, **_: _moments(image, shared)[index]


def _rgb(image, shared):
    """The photo's RGB: ``shared["rgb"]`` (set by ``_image_stats`` for an RGB photo), else grey in 3 channels."""
    if "rgb" in shared:
        return shared["rgb"]
    return jnp.stack([image, image, image], axis=-1)


def _quantile_statistic(name, kinds, compute, *, min_size=1, default_for=None, channels=1) -> Statistic:
    """A registry entry of ``channels`` x Q quantiles: W1 distance, estimable from bins (``binned``), in
    the default loss of ``default_for`` (default: every kind it measures)."""
    return Statistic(
        name=name,
        kinds=kinds,
        min_size=min_size,
        distance=wasserstein1,
        compute=compute,
        default_for=kinds if default_for is None else default_for,
        binned=True,
        length=lambda shape: channels * QUANTILE_COUNT,
    )


def _channel_quantiles(image, *, shared, bins, **_):
    rgb = _rgb(image, shared)
    return jnp.concatenate([quantiles(rgb[..., c], bins=bins) for c in range(3)])


def _chroma_quantiles(image, *, shared, bins, **_):
    chroma = chromaticity(_rgb(image, shared))
    return jnp.concatenate([quantiles(chroma[..., c], bins=bins) for c in range(2)])


def _normal_band_power_db(normals, *, window, shared):
    del shared
    both = _band_means(normals[..., 0], window=window) + _band_means(normals[..., 1], window=window)
    return _to_db(both / 2)


for _stat in (
    Statistic(
        name="band_power_db",
        kinds=_SCALAR,
        min_size=4,  # K = floor(log2 N) >= 2
        distance=rms_distance,
        compute=lambda image, *, window, shared: band_power_db(image, window=window),
        length=_band_count,
    ),
    Statistic(
        name="hann_band_power_db",
        kinds=_SCALAR,
        min_size=4,
        distance=rms_distance,
        compute=lambda image, *, window, shared: band_power_db(image, window=True),
        default_for=_SCALAR,
        length=_band_count,
    ),
    _quantile_statistic("quantiles", _SCALAR, lambda image, *, bins, **_: quantiles(image, bins=bins)),
    Statistic(
        name="level_histogram",
        kinds=_SCALAR,
        min_size=1,
        distance=histogram_distance,
        compute=lambda image, **_: level_histogram(image),
        default_for=("height",),
        length=lambda shape: HISTOGRAM_LEVELS,
    ),
    _quantile_statistic(
        "slope_quantiles",
        _SCALAR,
        lambda image, *, bins, **_: slope_quantiles(image, bins=bins),
        min_size=3,  # a central difference needs distinct neighbours
        default_for=("height",),
    ),
    # pyramid_var_db is left out of the defaults: it measures what band_power_db already does.
    *(
        Statistic(
            name=name,
            kinds=_SCALAR,
            min_size=16,  # L = floor(log2 N) - 3 >= 1
            distance=rms_distance,
            compute=_moment(index),
            # photos: left out of the defaults for compile time (13 s on two loaded cores) and step time
            default_for=() if name == "pyramid_var_db" else ("height",),
            length=_level_count,
        )
        for index, name in enumerate(("pyramid_var_db", "pyramid_skew", "pyramid_kurt"))
    ),
    Statistic(
        name="hann_orientation_db",
        kinds=_SCALAR,
        min_size=32,  # at least one band with 4 / N <= 2^-(k+1)
        distance=rms_distance,
        compute=lambda image, **_: hann_orientation_db(image),
        default_for=("photo",),
        length=lambda shape: ORIENTATIONS,
    ),
    _quantile_statistic("channel_quantiles", ("photo",), _channel_quantiles, channels=3),
    _quantile_statistic("chroma_quantiles", ("photo",), _chroma_quantiles, channels=2),
    Statistic(
        name="normal_band_power_db",
        kinds=("normal",),
        min_size=4,
        distance=rms_distance,
        compute=_normal_band_power_db,
        default_for=("normal",),
        length=_band_count,
    ),
    *(
        _quantile_statistic(name, ("normal",), fn)
        for name, fn in (
            ("tilt_quantiles", lambda normals, *, bins, **_: quantiles(tilt(normals), bins=bins)),
            ("nx_quantiles", lambda normals, *, bins, **_: quantiles(normals[..., 0], bins=bins)),
            ("ny_quantiles", lambda normals, *, bins, **_: quantiles(normals[..., 1], bins=bins)),
        )
    ),
):
    register_statistic(_stat)


def _texture_group(name: str):
    def compute(image, *, shared, **_):
        if "texture_statistics" not in shared:
            shared["texture_statistics"] = pyramid.texture_statistics(image)
        return shared["texture_statistics"][name]

    return compute


# Portilla-Simoncelli joint statistics of the complex steerable pyramid (pyramid.py: 4 scales, 4
# orientations, 7 x 7 auto-correlations): not in the default loss, since they cost about 0.5 s a step at
# 512^2 on two CPU cores (value and gradient); weight them in a config to fit structure, or use them
# to score a fit they did not drive.
for _name in pyramid.STAT_NAMES:
    register_statistic(
        Statistic(
            name=_name,
            kinds=_SCALAR,
            min_size=128,
            distance=rms_distance,
            compute=_texture_group(_name),
            size_multiple=2**pyramid.SCALES,
        )
    )

#: The statistics this module defines, as registered: only their programs are kept on disk
#: (``program_cache``), since a statistic registered or replaced at run time is code the cache key
#: does not cover.
_BUILTIN_STATISTICS = dict(STATISTICS)


def _builtin(which: tuple[str, ...]) -> bool:
    """Whether every statistic of ``which`` is one of this module's, as it defined it."""
    return all(STATISTICS.get(n) is _BUILTIN_STATISTICS.get(n) is not None for n in which)


KINDS = ("height", "normal", "photo")


def available_stats(kind: str) -> tuple[str, ...]:
    """The statistics that measure images of ``kind``, in registry order."""
    return tuple(n for n, s in STATISTICS.items() if kind in s.kinds)


def default_stats(kind: str) -> tuple[str, ...]:
    """The statistics of ``kind``'s default loss."""
    return tuple(n for n, s in STATISTICS.items() if kind in s.default_for)


# Views of the registry, for callers that index by kind or name.
AVAILABLE_STATS: dict[str, tuple[str, ...]] = {k: available_stats(k) for k in KINDS}
DEFAULT_STATS: dict[str, tuple[str, ...]] = {k: default_stats(k) for k in KINDS}
MIN_SIZE: dict[str, int] = {n: s.min_size for n, s in STATISTICS.items()}


def measurable(name: str, size: int) -> bool:
    """Whether statistic ``name`` can be measured on a ``size`` x ``size`` image."""
    stat = STATISTICS[name]
    return size >= stat.min_size and size % stat.size_multiple == 0


def _validate(image, kind: str, which: tuple[str, ...]) -> None:
    if kind not in KINDS:
        raise ValueError(f"image_stats: kind must be one of {sorted(KINDS)}, got {kind!r}")
    unknown = [w for w in which if w not in STATISTICS or kind not in STATISTICS[w].kinds]
    if unknown:
        raise ValueError(f"image_stats: {unknown} not statistics of kind {kind!r}; available: {available_stats(kind)}")
    if not which:
        raise ValueError("image_stats: which is empty")
    if kind == "normal" and (image.ndim != 3 or image.shape[-1] != 3):
        raise ValueError(f"image_stats: a normal map is [H, W, 3], got shape {tuple(image.shape)}")
    if kind == "photo" and not (image.ndim == 2 or (image.ndim == 3 and image.shape[-1] == 3)):
        raise ValueError(f"image_stats: a photo is [H, W, 3] linear RGB or [H, W] luminance, got {tuple(image.shape)}")
    ndim = 3 if kind == "normal" else 2
    probe = image[..., 0] if kind == "photo" and image.ndim == 3 else image
    for name in which:
        _check_image(probe, ndim, name)


@program_cache.program(
    static_argnames=("which", "window", "rgb_photo", "bins"), cacheable=lambda s: _builtin(s["which"])
)
def _image_stats(image, *, which, window, rgb_photo, bins):
    shared: dict = {}
    if rgb_photo:  # scalar statistics see the luminance, colour statistics the RGB
        shared["rgb"] = image
        image = luminance(image)

    def one(stat: Statistic):
        extra = {"bins": bins} if stat.binned else {}
        return stat.compute(image, window=window, shared=shared, **extra)

    return {name: one(STATISTICS[name]) for name in which}


def image_stats(
    image: jax.Array,
    *,
    kind: str,
    which: Sequence[str],
    window: bool = False,
    quantile_bins: int | None = None,
) -> dict[str, jax.Array]:
    """The named statistics of one image (module docstring for each definition).

    Traceable (call it inside a jitted, differentiated loss) and jitted itself; vmap for a batch.

    Args:
      image: "height": [H, W] float; "normal": [H, W, 3] float unit vectors; "photo": [H, W, 3] linear RGB
        (or [H, W] luminance).
      kind: static, "height", "normal" or "photo".
      which: static sequence of names from ``available_stats(kind)`` (``default_stats(kind)`` is a good
        start).
      window: static; Hann-taper the band-power FFTs (photos that do not tile).
      quantile_bins: static; None (the default) computes the quantile statistics exactly, by sorting;
        a positive int estimates them from that many bins (module docstring: the fit's estimator).

    Returns:
      ``{name: Array}`` in the order of ``which``, same dtype as ``image``.

    Raises:
      ValueError: before tracing, for an unknown kind or name, a wrong rank or dtype, or an image
        smaller than a statistic needs (``MIN_SIZE``).
    """
    which = tuple(which)
    image = jnp.asarray(image) if not isinstance(image, jax.Array) else image
    _validate(image, kind, which)
    # "photo" statistics are the "height" definitions on luminance (an RGB photo's taken inside).
    rgb_photo = kind == "photo" and image.ndim == 3
    bins = quantile_bins
    if bins is not None and (isinstance(bins, bool) or not isinstance(bins, (int, np.integer)) or bins < 1):
        raise ValueError(f"image_stats: quantile_bins must be None or a positive int, got {bins!r}")
    out = _image_stats(
        image, which=which, window=bool(window), rgb_photo=rgb_photo, bins=None if bins is None else int(bins)
    )
    return {name: out[name] for name in which}


def stat_distance(name: str, a: jax.Array, b: jax.Array) -> jax.Array:
    """Distance between two values of statistic ``name``, in its own units (module docstring).

    ``*_db``, ``pyramid_skew``, ``pyramid_kurt``: ``sqrt(mean((a - b)^2))`` (gradient 0 where a ==
    b); ``*quantiles``: ``mean |a - b|`` (W1). Scalar; finite gradient for finite inputs.
    """
    a = jnp.asarray(a)
    b = jnp.asarray(b)
    if a.shape != b.shape:
        raise ValueError(f"stat_distance({name!r}): shapes differ, {a.shape} vs {b.shape}")
    if name not in STATISTICS:
        raise ValueError(f"stat_distance: unknown statistic {name!r}; known: {tuple(STATISTICS)}")
    return STATISTICS[name].distance(a, b)


def stat_shapes(kind: str, size: tuple[int, int], which: tuple[str, ...] | None = None) -> dict[str, tuple[int, ...]]:
    """Shapes of the statistics ``which`` (default every one of ``AVAILABLE_STATS[kind]``) that an
    image of ``size = (H, W)`` pixels allows (:func:`measurable`; the others are left out): the
    registry's ``length`` where it has one, else found by ``jax.eval_shape`` one statistic at a time
    (nothing is computed, and asking for the band powers does not trace the steerable pyramid)."""
    if kind not in KINDS:
        raise ValueError(f"stat_shapes: kind must be one of {sorted(AVAILABLE_STATS)}, got {kind!r}")
    names = AVAILABLE_STATS[kind] if which is None else which
    return {
        n: _stat_shape(kind, tuple(size), n)
        for n in names
        if n in AVAILABLE_STATS[kind] and all(measurable(n, side) for side in size)
    }


@functools.lru_cache(maxsize=1024)
def _stat_shape(kind: str, size: tuple[int, int], name: str) -> tuple[int, ...]:
    height, width = size
    if STATISTICS[name].length is not None:
        return (int(STATISTICS[name].length(size)),)
    shape = (height, width, 3) if kind in ("normal", "photo") else (height, width)
    spec = jax.ShapeDtypeStruct(shape, jnp.float32)
    out = jax.eval_shape(functools.partial(image_stats, kind=kind, which=(name,)), spec)
    return tuple(out[name].shape)
