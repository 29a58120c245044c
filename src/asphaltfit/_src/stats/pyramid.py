"""Complex steerable pyramid and Portilla-Simoncelli joint texture statistics (JAX, differentiable).

Conventions, stated once for the whole module:

* **One image per call.** An image is ``[H, W]``, rows are image y going down, as stored. Batch
  with ``jax.vmap``; every function here is a kernel for one image.
* **Periodic.** The pyramid is built in the Fourier domain (the image is taken to tile), and every
  auto-correlation and every shift wraps around.
* **Dtype.** float32 or float64 in; the pyramid's bands are complex64 or complex128, everything
  else the input dtype. No NaN or Inf in values or gradients for any finite input (constant,
  binary, tiny variance, one bright pixel). Options (``scales``, ``orientations``,
  ``autocorr_size``) are static Python ints: the masks are computed once in NumPy float64 at trace
  time and closed over as constants.

The pyramid (``steerable_pyramid``)
    The construction of pyrtools' ``SteerablePyramidFreq(image, height=S, order=K-1,
    is_complex=True)`` (Simoncelli & Freeman 1995; Portilla & Simoncelli 2000), with ``S = scales``
    and ``K = orientations``. ``X = DFT2(image)``. Frequencies in pyrtools' normalized units: ``u =
    2 kx / W``, ``v = 2 ky / H`` (integer DFT indices ``kx, ky`` of the full-size grid, so ``u, v``
    lie in [-1, 1), 1 = Nyquist), radius ``r = sqrt(u^2 + v^2)``, angle ``theta = atan2(v, u)``
    (measured from the +x axis towards +y = down; for non-square images in these normalized units,
    as pyrtools does). With ``t_j(r) = clip(log2 r + j + 1, -1, 0)``:

    * radial masks ``hi_j = cos(pi/2 t_j)``, ``lo_j = |sin(pi/2 t_j)|`` (``hi_j^2 + lo_j^2 = 1``;
      ``hi_j`` rises from 0 at ``r = 2^-(j+2)`` to 1 at ``r = 2^-(j+1)``); at DC ``hi_j = 0``,
      ``lo_j = 1``;
    * angular masks ``A_b(theta) = 2 sqrt(c) cos(theta - pi b / K)^n [|wrap(theta - pi b / K)| <
      pi/2]``, ``b = 0 .. K-1``, ``n = K - 1``, ``c = 4^n (n!)^2 / (K (2n)!)`` (the one-sided,
      "complex" masks: ``sum_b (A_b(theta)^2 + A_b(theta + pi)^2) / 4 = 1``).

    ``highpass = IDFT(X hi_{-1})``; ``L_0 = X lo_{-1}``; for ``s = 0 .. S-1``: ``Y_{s,b} = (-i)^n
    L_s A_b hi_s``, ``bands[s][b] = IDFT(Y_{s,b})`` at the size of ``L_s``; ``L_{s+1} = crop(L_s)
    lo_s`` where ``crop`` keeps the central half of the frequencies along each axis (the
    ``H_s/2 x W_s/2`` lowest, ``ky`` in ``[-H_s/4, H_s/4)``), so scale ``s`` is ``H/2^s x W/2^s``
    pixels; ``lowpass = IDFT(L_S)``. The masks are the closed forms above, where pyrtools
    interpolates lookup tables (259 and 3074 entries): the two agree to about 1e-5 of a
    coefficient's size (``tests/test_pyramid.py`` measures it). Band order ``bands[s][b]`` is
    pyrtools' ``pyr_coeffs[(s, b)]``, with the same sign and no conjugation. The IDFT on a grid of
    ``n`` pixels has the ``1/n`` factor, and cropping keeps the spectrum's values, so a scale-``s``
    coefficient is ``4^s`` times the full-size filter's response. Tight frame (Parseval): ``sum
    highpass^2 + sum_s 4^-s sum_b sum Re(bands[s][b])^2 + 4^-S sum lowpass^2 = sum image^2``, and
    ``sum |z|^2 = 2 sum Re(z)^2`` for every band (one-sided spectrum).

Statistics (``texture_statistics``; ``L = (autocorr_size - 1) / 2``, ``N = H W``)
    The image's mean is removed first (the statistics do not see it). Correlation coefficients,
    each in [-1, 1], with the Pearson normalization ``rho(x, y) = E[(x - Ex) conj(y - Ey)] /
    sqrt(E|x - Ex|^2 E|y - Ey|^2)`` (``E`` = mean over a band's pixels; computed as ``E[x conj y] -
    Ex conj Ey``) and ``rho = 0`` where either variance is at most ``VAR_FLOOR``. Auto-correlations
    are periodic, ``a(d) = E[x(p) x(p + d)]`` with x mean-removed, from the power spectrum ``P =
    |DFT2(x)|^2`` (an FFT; for the low-pass images, the pyramid's own spectra) as ``a(d) = sum_f
    P(f) cos(2 pi (fy dy / H_s + fx dx / W_s)) / N_s^2``, evaluated only at the central lags
    ``|dy|, |dx| <= L`` by two small matrix products (no inverse FFT); normalized ``a(d) / a(0)``.
    ``a(d) = a(-d)``, so only the lags after the centre in row-major order are kept (``dy > 0``, or
    ``dy = 0`` and ``dx > 0``): ``M = 2 L (L + 1)`` of them (24 for ``autocorr_size = 7``), order
    ``dy`` then ``dx`` ascending.

    ``ps_lowpass_autocorr`` [(S+1) M]
        Auto-correlation of the low-pass image at each scale ``s = 0 .. S`` (``H/2^s x W/2^s``
        pixels): spectrum ``L_s lo_{s-1}`` with DC removed (``lo_{-1}`` at ``s = 0``), which is
        what Portilla & Simoncelli's reconstruction (the coarser image expanded plus the real parts
        of the bands at ``s``, pushed back through the synthesis masks) equals, since ``hi^2 + lo^2 =
        1`` and ``lo_{s-1} = 1`` wherever ``lo_s > 0``. ``s = S`` is the low-pass residual filtered
        once more by its own mask.
    ``ps_magnitude_autocorr`` [S K M]
        Auto-correlation of ``|bands[s][b]| - E|bands[s][b]|``, (s, b) with s major.
    ``ps_cross_orientation`` [S K(K-1)/2]
        ``rho(|z_{s,b}|, |z_{s,b'}|)`` for ``b < b'`` (``numpy.triu_indices(K, 1)`` order), per s.
    ``ps_cross_scale_magnitude`` [(S-1) K^2]
        ``rho(|z_{s,b}|, |p_{s,b'}|)``, all (b, b') row-major, per ``s = 0 .. S-2``, with the
        parent ``p_{s,b'} = IDFT(embed(Y_{s+1,b'}))`` the coarser band upsampled exactly to scale
        ``s`` by zero-padding its spectrum (Portilla & Simoncelli's ``expand``).
    ``ps_cross_scale_phase`` [(S-1) 2 K^2]
        ``rho(z_{s,b}, q_{s,b'})`` (complex) with the phase-doubled parent ``q = p^2 / |p|`` (its
        magnitude, with twice its phase; 0 where ``|p|^2 <= VAR_FLOOR``): per s, the real parts of
        the K x K matrix (b, b') row-major, then the imaginary parts. Where a band and its parent
        see one line or edge, the child's phase moves twice as fast as the parent's, so ``z conj q``
        keeps one phase across the feature: for ``K = 4`` (``(-i)^3 = i``) a line gives an
        imaginary ``rho``, negative for bright lines and positive for dark, and a step edge a real
        one, its sign the step's direction along the band's orientation. Features of one polarity
        (bright cracks, a sawtooth) add up to a large ``|rho|``; random phases give about 0, and so
        do up- and down-steps in equal measure. (Portilla & Simoncelli correlate only ``Re z`` with
        ``Re q`` and ``Im q``, unnormalized, and their MATLAB's ``atan2(real, imag)`` makes their
        ``q`` equal ``-conj`` of ours.)
    ``ps_band_energy_db`` [S K + 2]
        ``10 log10(v + EPS)`` with ``v`` each band's share of the image variance: ``v = sum_f
        |X(f) mask(f)|^2 / N^2`` (over the band's own grid; for the one-sided complex bands halved,
        the share of its real part), i.e. ``mean(highpass^2)``, ``mean |z_{s,b}|^2 / (2 16^s)``,
        ``var(lowpass) / 16^S``; order highpass, (s, b) with s major, lowpass. The shares add up to
        ``var(image)`` (Parseval). The only group that sees contrast: ``a h + c`` adds ``20 log10
        |a|`` dB.

    Invariances. Every correlation group is invariant to ``a h + c`` for ``a > 0``; ``a < 0`` flips
    the sign of ``ps_cross_scale_phase`` (``q`` is even in ``z``, ``z`` odd in h) and leaves the
    others unchanged. ``ps_lowpass_autocorr`` and ``ps_band_energy_db`` depend on power spectra
    only, so any periodic translation (np.roll) leaves them unchanged; the other groups are
    nonlinear functions sampled on scale s's grid (``2^s`` image pixels apart), so they are
    unchanged by shifts that are multiples of ``2^(S-1)`` pixels, and other shifts move the values
    of scales ``s >= 1`` slightly (as in Portilla & Simoncelli).

Cost. Only real FFTs: each complex band is two real inverse FFTs of the half-plane spectrum, by
the even and odd parts of its mask (``_plan``). Per scale, one batched FFT per part (bands, parents,
magnitudes); the low-pass images' auto-correlations all come from the full-size spectrum, whose
masks vanish outside each scale's crop, at lags ``2^s`` times larger. At 512 x 512 with the
defaults that is about 27 full-size real FFTs for the values and as many again for a gradient.

``EPS = 1e-12`` (image units squared) floors the energies in dB, as in ``stats/statistics.py``. ``VAR_FLOOR =
1e-18`` (coefficient units squared; RMS 1e-9, below float32's resolution of values near 1): at or
below it a variance counts as zero. It keeps ``1 / VAR_FLOOR^2 = 1e36`` inside float32, so a
quotient's derivative stays finite.

Distances (``texture_distance``): per group, ``sqrt(mean((a - b)^2))``, in correlation units (or dB),
gradient 0 (not NaN) where equal (nested-``where`` square root).

Example::

    ref = texture_statistics(scan)  # scan: [512, 512] float32
    loss = lambda h: sum(texture_distance(texture_statistics(h), ref).values())
    value, grad = jax.jit(jax.value_and_grad(loss))(h)
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

EPS = 1e-12
SCALES = 4  # texture_statistics' default: images must be multiples of 2^SCALES = 16 pixels
VAR_FLOOR = 1e-18

STAT_NAMES = (
    "ps_lowpass_autocorr",
    "ps_magnitude_autocorr",
    "ps_cross_orientation",
    "ps_cross_scale_magnitude",
    "ps_cross_scale_phase",
    "ps_band_energy_db",
)


class Pyramid(NamedTuple):
    """A complex steerable pyramid of one ``[H, W]`` image (module docstring)."""

    highpass: jax.Array  # [H, W] real, the input dtype
    bands: tuple[jax.Array, ...]  # S arrays, scale s: [K, H/2^s, W/2^s] complex
    lowpass: jax.Array  # [H/2^S, W/2^S] real


# ------------------------------------------------------------------------------------- numpy plans
class _Plan(NamedTuple):
    """Static float64 masks for one (H, W, S, K) on rfft half planes ``[H_s, W_s//2 + 1]``."""

    hi0: np.ndarray  # [H, W//2 + 1]  hi_{-1}
    lo0: np.ndarray  # [H, W//2 + 1]  lo_{-1}
    re_masks: tuple[np.ndarray, ...]  # S of [K, H_s, W_s//2 + 1]: Re z_b = irfft2(X re_factor re_mask)
    im_masks: tuple[np.ndarray, ...]  # S of [K, H_s, W_s//2 + 1]: Im z_b = irfft2(X im_factor im_mask)
    re_factor: complex  # 1, -1, i or -i
    im_factor: complex
    lo_masks: tuple[np.ndarray, ...]  # S of [H_{s+1}, W_{s+1}//2 + 1]  lo_s
    power_masks: np.ndarray  # [S + 3, H, W//2 + 1] squared masks on the full grid (below)


def _frequency_index(n: int) -> np.ndarray:
    """Integer DFT frequencies of an n-point grid in numpy's order: 0, 1, .., -2, -1."""
    return np.rint(np.fft.fftfreq(n) * n)


def _radius_angle(height: int, width: int, scale: int) -> tuple[np.ndarray, np.ndarray]:
    """pyrtools' normalized radius and angle on the full grid of scale ``scale`` (H/2^s x W/2^s)."""
    v = 2 * _frequency_index(height >> scale)[:, None] / height
    u = 2 * _frequency_index(width >> scale)[None, :] / width
    v, u = np.broadcast_arrays(v, u)
    return np.sqrt(u**2 + v**2), np.arctan2(v, u)


def _radial(radius: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray]:
    """(hi_j, lo_j): ``cos`` and ``|sin|`` of ``pi/2 clip(log2 r + j + 1, -1, 0)``; DC: (0, 1)."""
    with np.errstate(divide="ignore"):
        t = np.clip(np.log2(radius) + j + 1, -1.0, 0.0)
    hi = np.cos(np.pi / 2 * t)
    lo = np.abs(np.sin(np.pi / 2 * t))
    dc = radius == 0
    hi[dc] = 0.0
    lo[dc] = 1.0
    return hi, lo


def _angular(angle: np.ndarray, orientations: int) -> np.ndarray:
    """The one-sided angular masks A_b, [K, ...] (module docstring)."""
    n = orientations - 1
    c = 4.0**n * math.factorial(n) ** 2 / (orientations * math.factorial(2 * n))
    masks = []
    for b in range(orientations):
        delta = angle - np.pi * b / orientations
        wrapped = np.mod(delta + np.pi, 2 * np.pi) - np.pi
        masks.append(2 * np.sqrt(c) * np.cos(delta) ** n * (np.abs(wrapped) < np.pi / 2))
    return np.stack(masks)


def _negate_frequency(a: np.ndarray) -> np.ndarray:
    """``a(-f)`` on the full grid (numpy order) of the last two axes: index ``-k mod n``."""
    return np.roll(np.flip(a, axis=(-2, -1)), 1, axis=(-2, -1))


def _half(a: np.ndarray) -> np.ndarray:
    """The rfft half plane ``kx = 0 .. W//2`` of a full-grid array."""
    return np.ascontiguousarray(a[..., : a.shape[-1] // 2 + 1])


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@functools.lru_cache(maxsize=32)
def _plan(height: int, width: int, scales: int, orientations: int) -> _Plan:
    """The masks, as read-only float64 arrays.

    A band ``z = IDFT(c X M)`` (``c = (-i)^n``, ``M = A_b hi_s`` one-sided, X the spectrum of a real
    image, so ``conj X(-f) = X(f)``) has ``Re z = IDFT(X (c M + conj(c) M(-f)) / 2)`` and ``Im z =
    IDFT(X (c M - conj(c) M(-f)) / 2i)``: two real images, each a real inverse FFT (half the work of
    a complex one) of the half plane of X times a unit factor times the even part ``(M + M(-f)) /
    2`` or the odd part ``(M - M(-f)) / 2`` of the mask.
    """
    n = orientations - 1
    c = (-1j) ** n
    if n % 2:  # c = +-i: Re z takes the odd part, Im z the even part
        re_factor, im_factor = 1j * c.imag, c.imag
    else:  # c = +-1
        re_factor, im_factor = c.real, -1j * c.real
    hi0, lo0 = _radial(_radius_angle(height, width, 0)[0], -1)
    re_masks, im_masks, lo_masks = [], [], []
    for s in range(scales):
        radius, angle = _radius_angle(height, width, s)
        hi, _ = _radial(radius, s)
        mask = _angular(angle, orientations) * hi[None, :, :]
        even = (mask + _negate_frequency(mask)) / 2
        odd = (mask - _negate_frequency(mask)) / 2
        re_mask, im_mask = (odd, even) if n % 2 else (even, odd)
        re_masks.append(_read_only(_half(re_mask)))
        im_masks.append(_read_only(_half(im_mask)))
        _, lo = _radial(_radius_angle(height, width, s + 1)[0], s)
        lo_masks.append(_read_only(_half(lo)))
    # On the full grid (each mask is a function of pyrtools' r, and zero outside the crops that
    # follow it): the low-pass images s = 0 .. S, |L_s lo_{s-1}|^2 = |X|^2 (lo_{-1} .. lo_{s-1}
    # lo_{s-1})^2, DC removed; then hi_{-1}^2 and the low-pass residual's |L_S / X|^2, DC removed.
    radius = _radius_angle(height, width, 0)[0]
    low = lo0.copy()  # L_s / X
    power_masks = []
    for s in range(scales + 1):
        outer = lo0 if s == 0 else _radial(radius, s - 1)[1]
        power_masks.append((low * outer) ** 2)
        if s < scales:
            low = low * _radial(radius, s)[1]
    power_masks += [hi0**2, low**2]
    power_masks = _half(np.stack(power_masks))
    power_masks[: scales + 1, 0, 0] = 0.0
    power_masks[-1, 0, 0] = 0.0
    return _Plan(
        hi0=_read_only(_half(hi0)),
        lo0=_read_only(_half(lo0)),
        re_masks=tuple(re_masks),
        im_masks=tuple(im_masks),
        re_factor=complex(re_factor),
        im_factor=complex(im_factor),
        lo_masks=tuple(lo_masks),
        power_masks=_read_only(power_masks),
    )


def _hermitian_weight(width: int) -> np.ndarray:
    """[W//2 + 1]: how many columns of the full plane each rfft column stands for (2 for a conjugate
    pair; 1 for column 0 and, W even, the Nyquist column, each its own conjugate)."""
    weight = np.full(width // 2 + 1, 2.0)
    weight[0] = 1.0
    if width % 2 == 0:
        weight[-1] = 1.0
    return weight


@functools.lru_cache(maxsize=64)
def _lag_tables(height: int, width: int, half_lags: int, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(rows [2(L+1), H], cols [2(2L+1), W//2 + 1]): the cosines then the sines of ``2 pi ky dy /
    H`` for ``dy = 0, stride, .., L stride`` and of ``2 pi kx dx / W`` for ``dx = -L stride .. L
    stride`` (the Hermitian weights folded into the columns), so that an auto-correlation's central
    lags are two blocks of ``rows P cols^T`` for a half-plane power spectrum P. A stride ``2^s`` on
    the full grid gives the lags of scale s, for a spectrum that is zero outside scale s's crop."""
    ky = _frequency_index(height)
    kx = np.arange(width // 2 + 1)
    arg_y = 2 * np.pi * np.outer(stride * np.arange(half_lags + 1), ky) / height
    arg_x = 2 * np.pi * np.outer(stride * np.arange(-half_lags, half_lags + 1), kx) / width
    weight = _hermitian_weight(width)[None, :]
    rows = np.concatenate([np.cos(arg_y), np.sin(arg_y)])
    cols = np.concatenate([np.cos(arg_x), np.sin(arg_x)]) * weight
    return _read_only(rows), _read_only(cols)


# ----------------------------------------------------------------------------------------- helpers
def _inv_sqrt(x: jax.Array) -> jax.Array:
    """``1 / sqrt(x)`` where ``x > VAR_FLOOR``, else 0; finite gradient everywhere (nested where)."""
    ok = x > VAR_FLOOR
    return jnp.where(ok, jax.lax.rsqrt(jnp.where(ok, x, 1)), 0)


def _inverse(x: jax.Array) -> jax.Array:
    """``1 / x`` where ``x > VAR_FLOOR``, else 0; finite gradient everywhere (nested where)."""
    ok = x > VAR_FLOOR
    return jnp.where(ok, 1 / jnp.where(ok, x, 1), 0)


def _safe_sqrt(x: jax.Array) -> jax.Array:
    """``sqrt(x)`` for ``x >= 0`` with gradient 0 at 0 (not Inf); below the smallest normal float
    (which the CPU may flush to zero) it returns 0."""
    ok = x > jnp.finfo(x.dtype).tiny
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1)), 0)


def _abs2(z: jax.Array) -> jax.Array:
    return jnp.real(z) ** 2 + jnp.imag(z) ** 2


def _crop(half: jax.Array) -> jax.Array:
    """Keep the lowest half of the frequencies of half-plane spectra [..., H, W//2 + 1] (numpy
    order): rows ``ky in [-floor(m/2), ceil(m/2))`` of the new height ``m = H/2``, columns ``kx = 0
    .. W/4``. (The dropped conjugates and the new Nyquist column are zero under every mask that
    follows a crop.)"""
    n = half.shape[-2]
    m = n // 2
    rows = jnp.concatenate([half[..., : (m + 1) // 2, :], half[..., n - m // 2 :, :]], axis=-2)
    new_width = half.shape[-1] - 1  # W/2, from W//2 + 1 columns of an even W
    return rows[..., : new_width // 2 + 1]


def _embed(half: jax.Array, *, width: int) -> jax.Array:
    """Inverse of ``_crop``: zero-pad half-plane spectra [..., m, w//2 + 1] to [..., 2m, width//2 +
    1] (``width = 2 w``), the upsampling of an image by 2 with no new frequencies."""
    m = half.shape[-2]
    zeros = jnp.zeros(half.shape[:-2] + (m, half.shape[-1]), half.dtype)
    rows = jnp.concatenate([half[..., : (m + 1) // 2, :], zeros, half[..., (m + 1) // 2 :, :]], axis=-2)
    pad = width // 2 + 1 - half.shape[-1]
    return jnp.concatenate([rows, jnp.zeros(rows.shape[:-1] + (pad,), half.dtype)], axis=-1)


class _Parts(NamedTuple):
    """The pyramid of one image as real arrays and half-plane spectra."""

    half: jax.Array  # [H, W//2 + 1] complex: rfft2 of the image
    band_re: tuple[jax.Array, ...]  # S of [K, H_s, W_s]: Re z_b
    band_im: tuple[jax.Array, ...]  # S of [K, H_s, W_s]: Im z_b
    parent_re: tuple[jax.Array, ...]  # S - 1 (or none) of [K, H_s, W_s]: Re of scale s + 1 upsampled
    parent_im: tuple[jax.Array, ...]  # to scale s; and Im
    lowpass_spectra: tuple[jax.Array, ...]  # S + 1 of [H_s, W_s//2 + 1] complex: L_s


def _pyramid_parts(image: jax.Array, *, scales: int, orientations: int, parents: bool) -> _Parts:
    """The bands (and with ``parents`` each coarser band upsampled exactly to the next finer scale,
    by zero-padding its spectrum), each part by its own batched real inverse FFT (separate arrays,
    not slices of one: slicing's transpose is a pad, and the gradient's pads fuse into kernels that
    XLA is slow to compile)."""
    height, width = image.shape
    real_dtype = image.dtype
    plan = _plan(height, width, scales, orientations)
    half = jnp.fft.rfft2(image)
    low = half * jnp.asarray(plan.lo0, real_dtype)
    re_spectra, im_spectra, lowpass_spectra = [], [], [low]
    for s in range(scales):
        for spectra, masks, factor in (
            (re_spectra, plan.re_masks, plan.re_factor),
            (im_spectra, plan.im_masks, plan.im_factor),
        ):
            spectra.append(low[None, :, :] * jnp.asarray(masks[s], real_dtype) * jnp.asarray(factor, half.dtype))
        low = _crop(low) * jnp.asarray(plan.lo_masks[s], real_dtype)
        lowpass_spectra.append(low)
    sizes = [(height >> s, width >> s) for s in range(scales)]
    band_re = tuple(jnp.fft.irfft2(y, s=size) for y, size in zip(re_spectra, sizes, strict=True))
    band_im = tuple(jnp.fft.irfft2(y, s=size) for y, size in zip(im_spectra, sizes, strict=True))
    parent_re, parent_im = (), ()
    if parents:
        parent_re = tuple(
            jnp.fft.irfft2(_embed(re_spectra[s + 1], width=sizes[s][1]), s=sizes[s]) for s in range(scales - 1)
        )
        parent_im = tuple(
            jnp.fft.irfft2(_embed(im_spectra[s + 1], width=sizes[s][1]), s=sizes[s]) for s in range(scales - 1)
        )
    return _Parts(
        half=half,
        band_re=band_re,
        band_im=band_im,
        parent_re=parent_re,
        parent_im=parent_im,
        lowpass_spectra=tuple(lowpass_spectra),
    )


# ----------------------------------------------------------------------------------------- pyramid
def _is_int(x) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool)


def _check(image, *, scales, orientations, name: str, min_coarse: int = 4) -> None:
    """Static checks, in Python, before tracing."""
    if image.ndim != 2:
        raise ValueError(f"{name}: expected one [H, W] image, got shape {tuple(image.shape)}")
    if image.dtype not in (jnp.float32, jnp.float64):
        raise ValueError(f"{name}: expected a float32 or float64 image, got dtype {image.dtype}")
    if not _is_int(scales) or scales < 1:
        raise ValueError(f"{name}: scales must be an int >= 1, got {scales!r}")
    if not _is_int(orientations) or not 2 <= orientations <= 16:
        raise ValueError(f"{name}: orientations must be an int in [2, 16], got {orientations!r}")
    height, width = image.shape
    step = 2**scales
    if height % step or width % step:
        raise ValueError(f"{name}: H and W must be divisible by 2^scales = {step}, got {height}x{width}")
    if min(height, width) // step < min_coarse:
        raise ValueError(
            f"{name}: the coarsest scale would be {height // step}x{width // step} pixels, need at least "
            f"{min_coarse} on its short side (image {height}x{width}, {scales=})"
        )


@functools.partial(jax.jit, static_argnames=("scales", "orientations"))
def _steerable_pyramid(image, *, scales, orientations):
    height, width = image.shape
    parts = _pyramid_parts(image, scales=scales, orientations=orientations, parents=False)
    plan = _plan(height, width, scales, orientations)
    highpass = jnp.fft.irfft2(parts.half * jnp.asarray(plan.hi0, image.dtype), s=(height, width))
    bands = tuple(jax.lax.complex(re, im) for re, im in zip(parts.band_re, parts.band_im, strict=True))
    coarse = (height >> scales, width >> scales)
    lowpass = jnp.fft.irfft2(parts.lowpass_spectra[-1], s=coarse)
    return Pyramid(highpass=highpass, bands=bands, lowpass=lowpass)


def steerable_pyramid(image: jax.Array, *, scales: int = 4, orientations: int = 4) -> Pyramid:
    """The complex steerable pyramid of one image (module docstring): pyrtools'
    ``SteerablePyramidFreq(image, height=scales, order=orientations - 1, is_complex=True)``.

    Traceable, jitted, differentiable; vmap for a batch.

    Args:
      image: [H, W] float32 or float64; H and W divisible by ``2^scales``, and ``min(H, W) /
        2^scales >= 4``.
      scales: static, the number S of band-pass scales (pyrtools' ``height``).
      orientations: static, the number K of orientations per scale, 2 .. 16 (pyrtools' ``order +
        1``).

    Returns:
      ``Pyramid(highpass [H, W], bands (S of [K, H/2^s, W/2^s] complex), lowpass [H/2^S, W/2^S])``.

    Raises:
      ValueError: before tracing, for a wrong rank, dtype, option or size.

    Example::

        pyr = steerable_pyramid(jnp.ones((64, 64)), scales=3)
        pyr.bands[1].shape  # (4, 32, 32)
    """
    image = jnp.asarray(image) if not isinstance(image, jax.Array) else image
    _check(image, scales=scales, orientations=orientations, name="steerable_pyramid")
    return _steerable_pyramid(image, scales=int(scales), orientations=int(orientations))


# -------------------------------------------------------------------------------------- statistics
def _normalized_lags(blocks: jax.Array, *, half_lags: int, scale) -> jax.Array:
    """``a(d) / a(0)`` for the ``2 L (L + 1)`` lags after the centre, [..., 2 L (L + 1)], from the
    blocks [..., 2(L+1), 2(2L+1)] of ``rows P cols^T`` (``_lag_tables``); ``a = scale (cos cos - sin
    sin)`` in coefficient units squared (``scale`` broadcasts against [..., L+1, 2L+1])."""
    ny, nx = half_lags + 1, 2 * half_lags + 1
    # a(d) = sum_f P(f) cos(2 pi (fy dy / H + fx dx / W)), with cos(a + b) = cos a cos b - sin a sin b
    lags = (blocks[..., :ny, :nx] - blocks[..., ny:, nx:]) * scale
    lags = lags.reshape(lags.shape[:-2] + (-1,))
    centre = half_lags  # (dy, dx) = (0, 0) is entry L of the first row
    return lags[..., centre + 1 :] * _inverse(lags[..., centre : centre + 1])


def _zero_dc(power: jax.Array) -> jax.Array:
    """``power`` [..., H, F] with its (0, 0) frequency set to 0 (an elementwise select, so it fuses
    with what produced it)."""
    shape = power.shape[-2:]
    dc = (jax.lax.broadcasted_iota(jnp.int32, shape, 0) == 0) & (jax.lax.broadcasted_iota(jnp.int32, shape, 1) == 0)
    return jnp.where(dc, 0, power)


def _db(power: jax.Array) -> jax.Array:
    return 10 * jnp.log10(power + EPS)


class _Moments(NamedTuple):
    """The raw moments of one scale, in coefficient units (``E`` = mean over the scale's pixels)."""

    lag_blocks: jax.Array  # [K, 2(L+1), 2(2L+1)] rows P cols^T of |DFT(|z| - E|z|)|^2, divided by n^2
    means: jax.Array  # [7K] E of |z|, |p|, |p|^2, Re z, Im z, Re q, Im q
    magnitude_gram: jax.Array  # [K, 2K] E[|z_b| |z_b'|], E[|z_b| |p_b'|]
    phase_gram: jax.Array  # [2K, 2K] E of (Re z, Im z) times (Re q, Im q)


def _scale_moments(re: jax.Array, im: jax.Array, pr: jax.Array, pi: jax.Array, *, half_lags: int) -> _Moments:
    """The moments of one scale from its bands ``z = re + i im`` and upsampled parents ``p = pr + i pi``,
    each [K, H_s, W_s]. Only large reductions happen here; everything small is done once for all
    scales stacked (XLA compiles one kernel per small op, and its compile time is what they cost)."""
    k, height, width = re.shape
    n = height * width
    re, im, pr, pi = (x.reshape(k, n) for x in (re, im, pr, pi))
    magnitude = _safe_sqrt(re**2 + im**2)
    spectrum = _zero_dc(_abs2(jnp.fft.rfft2(magnitude.reshape(k, height, width))))  # of |z| - E|z|
    rows, cols = (jnp.asarray(t, re.dtype) for t in _lag_tables(height, width, half_lags))
    lag_blocks = jnp.einsum("yh,khf,xf->kyx", rows, spectrum, cols) / float(n) ** 2

    parent_power = pr**2 + pi**2
    parent_magnitude = _safe_sqrt(parent_power)
    inv_magnitude = _inv_sqrt(parent_power)  # q = p^2 / |p| = (pr^2 - pi^2, 2 pr pi) / |p|
    qr, qi = (pr**2 - pi**2) * inv_magnitude, 2 * pr * pi * inv_magnitude
    means = jnp.mean(jnp.stack([magnitude, parent_magnitude, parent_power, re, im, qr, qi]), axis=-1)
    return _Moments(
        lag_blocks=lag_blocks,
        means=means.reshape(-1),
        magnitude_gram=magnitude @ jnp.concatenate([magnitude, parent_magnitude]).T / n,
        phase_gram=jnp.concatenate([re, im]) @ jnp.concatenate([qr, qi]).T / n,
    )


def _correlations(moments: _Moments, *, half_lags: int) -> dict[str, jax.Array]:
    """Normalize the moments of all scales, stacked on a leading axis S (``cov = E[x y] - E[x]
    E[y]``). Returns per-scale arrays [S, ...]."""
    k = moments.magnitude_gram.shape[-2]
    means = [moments.means[:, j * k : (j + 1) * k] for j in range(7)]
    mean_magnitude, mean_parent, parent_power, mean_re, mean_im, mean_qr, mean_qi = means

    def outer(a, b):
        return a[:, :, None] * b[:, None, :]

    second_moment = jnp.diagonal(moments.magnitude_gram[:, :, :k], axis1=-2, axis2=-1)  # E|z|^2
    inv_std = _inv_sqrt(second_moment - mean_magnitude**2)
    inv_std_parent = _inv_sqrt(parent_power - mean_parent**2)
    cov = moments.magnitude_gram[:, :, :k] - outer(mean_magnitude, mean_magnitude)
    orientation = cov * outer(inv_std, inv_std)
    cov = moments.magnitude_gram[:, :, k:] - outer(mean_magnitude, mean_parent)
    magnitude = cov * outer(inv_std, inv_std_parent)
    # rho(z, q) = (E[z conj q] - E z conj E q) / (std z std q), with |q| = |p|.
    gram = moments.phase_gram
    real = gram[:, :k, :k] + gram[:, k:, k:] - (outer(mean_re, mean_qr) + outer(mean_im, mean_qi))
    imag = gram[:, k:, :k] - gram[:, :k, k:] - (outer(mean_im, mean_qr) - outer(mean_re, mean_qi))
    inv_std_z = _inv_sqrt(second_moment - mean_re**2 - mean_im**2)
    inv_std_q = _inv_sqrt(parent_power - mean_qr**2 - mean_qi**2)
    scale = outer(inv_std_z, inv_std_q)
    upper = np.triu_indices(k, 1)
    return {
        "magnitude_acf": _normalized_lags(moments.lag_blocks, half_lags=half_lags, scale=1.0),
        "cross_orientation": orientation[:, upper[0], upper[1]],
        "cross_magnitude": magnitude,
        "cross_phase": jnp.stack([real * scale, imag * scale], axis=1),
        "energy": second_moment,
    }


@functools.partial(jax.jit, static_argnames=("scales", "orientations", "autocorr_size"))
def _texture_statistics(image, *, scales, orientations, autocorr_size):
    height, width = image.shape
    n_pixels = float(height * width)
    real_dtype = image.dtype
    half_lags = (autocorr_size - 1) // 2
    plan = _plan(height, width, scales, orientations)
    parts = _pyramid_parts(image - jnp.mean(image), scales=scales, orientations=orientations, parents=True)

    # Power spectra on the full grid: the low-pass images s = 0 .. S (zero outside their crops, so
    # the lags of scale s are the full grid's lags times 2^s), the high-pass, the low-pass residual.
    powers = _abs2(parts.half)[None, :, :] * jnp.asarray(plan.power_masks, real_dtype)
    tables = [_lag_tables(height, width, half_lags, 2**s) for s in range(scales + 1)]
    rows = jnp.asarray(np.stack([t[0] for t in tables]), real_dtype)
    cols = jnp.asarray(np.stack([t[1] for t in tables]), real_dtype)
    blocks = jnp.einsum("syh,shf,sxf->syx", rows, powers[: scales + 1], cols)
    pixels_at = np.array([float((height >> s) * (width >> s)) for s in range(scales + 1)])
    scale = jnp.asarray(pixels_at**-2, real_dtype)[:, None, None]
    lowpass_acf = _normalized_lags(blocks, half_lags=half_lags, scale=scale)

    # The coarsest scale has no parent: zeros stand in, and its cross-scale results are dropped.
    zeros = jnp.zeros_like(parts.band_re[-1])
    per_scale = [
        _scale_moments(re, im, pr, pi, half_lags=half_lags)
        for re, im, pr, pi in zip(
            parts.band_re, parts.band_im, (*parts.parent_re, zeros), (*parts.parent_im, zeros), strict=True
        )
    ]
    stats = _correlations(jax.tree.map(lambda *x: jnp.stack(x), *per_scale), half_lags=half_lags)

    # Each band's share of the image variance (module docstring).
    weight = jnp.asarray(_hermitian_weight(width), real_dtype)[None, None, :]
    residual_shares = jnp.sum(powers[scales + 1 :] * weight, axis=(-2, -1)) / n_pixels**2  # high, low
    band_shares = stats["energy"] / jnp.asarray(2 * 16.0 ** np.arange(scales), real_dtype)[:, None]
    shares = jnp.concatenate([residual_shares[:1], band_shares.ravel(), residual_shares[1:]])

    return {
        "ps_lowpass_autocorr": lowpass_acf.ravel(),
        "ps_magnitude_autocorr": stats["magnitude_acf"].ravel(),
        "ps_cross_orientation": stats["cross_orientation"].ravel(),
        "ps_cross_scale_magnitude": stats["cross_magnitude"][:-1].ravel(),
        "ps_cross_scale_phase": stats["cross_phase"][:-1].ravel(),
        "ps_band_energy_db": _db(shares),
    }


def texture_statistics(
    image: jax.Array, *, scales: int = SCALES, orientations: int = 4, autocorr_size: int = 7
) -> dict[str, jax.Array]:
    """Portilla-Simoncelli joint statistics of one image, as correlation coefficients (module
    docstring for each group's definition and order).

    Traceable, jitted, differentiable; vmap for a batch.

    Args:
      image: [H, W] float32 or float64; H and W divisible by ``2^scales``, and the coarsest scale,
        ``min(H, W) / 2^scales`` pixels, at least ``autocorr_size + 1``.
      scales: static, S >= 2 (the cross-scale groups need a parent).
      orientations: static, K in 2 .. 16.
      autocorr_size: static, odd, >= 3: the auto-correlations' central window is ``autocorr_size``
        squared lags.

    Returns:
      ``{name: [n] vector}`` in the order of ``STAT_NAMES``, the input dtype; with ``M = 2 L (L +
      1)``, ``L = (autocorr_size - 1) / 2``: ``(S+1) M``, ``S K M``, ``S K(K-1)/2``, ``(S-1) K^2``,
      ``(S-1) 2 K^2``, ``S K + 2`` values (120, 384, 24, 48, 96, 18 for the defaults).

    Raises:
      ValueError: before tracing, for a wrong rank, dtype, option or size.
    """
    image = jnp.asarray(image) if not isinstance(image, jax.Array) else image
    if not _is_int(autocorr_size) or autocorr_size < 3 or autocorr_size % 2 == 0:
        raise ValueError(f"texture_statistics: autocorr_size must be an odd int >= 3, got {autocorr_size!r}")
    if _is_int(scales) and scales < 2:
        raise ValueError(f"texture_statistics: scales must be >= 2 (cross-scale statistics), got {scales}")
    _check(
        image,
        scales=scales,
        orientations=orientations,
        name="texture_statistics",
        min_coarse=autocorr_size + 1,
    )
    out = _texture_statistics(
        image, scales=int(scales), orientations=int(orientations), autocorr_size=int(autocorr_size)
    )
    return {name: out[name] for name in STAT_NAMES}


def texture_distance(a: dict[str, jax.Array], b: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """Per group, the RMS difference ``sqrt(mean((a - b)^2))`` of two ``texture_statistics``
    results (correlation units; dB for ``ps_band_energy_db``). Scalars; the gradient is 0, not NaN,
    where the two are equal.

    Raises:
      ValueError: when the two hold different groups or shapes.
    """
    if set(a) != set(b):
        raise ValueError(f"texture_distance: groups differ, {sorted(a)} vs {sorted(b)}")
    out = {}
    for name in a:
        x, y = jnp.asarray(a[name]), jnp.asarray(b[name])
        if x.shape != y.shape:
            raise ValueError(f"texture_distance({name!r}): shapes differ, {x.shape} vs {y.shape}")
        out[name] = _safe_sqrt(jnp.mean((x - y) ** 2))
    return out
