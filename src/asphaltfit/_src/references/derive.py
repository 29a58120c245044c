"""Statistics at a size a fingerprint was not measured at, derived from the sizes it was.

A fingerprint holds each statistic at a few square sizes of its scan (256, 512 and 1024 by default), the scan
area-resampled to each (``images.resample``). ``derive_stats(table, size, names)`` derives them at a
``size`` between the smallest and the largest measured, by one rule per statistic (:data:`RULES`), from the
nearest measured sizes ``lo < size < hi``; what no rule derives is refused, with the reason.
``references.fingerprint_stats`` measures the scan itself instead where the fingerprint records it and the file
is at hand: derivation is for when it is not.

Rules, with ``s`` the size asked, ``t = log2(s / lo) / log2(hi / lo)`` and ``R = hi / s``:

``spectrum`` (``band_power_db``, ``hann_band_power_db``, ``normal_band_power_db``, ``pyramid_var_db``)
    Band powers are in cycles per pixel, so a band at ``s`` holds other wavelengths of the scan than the same
    band at ``hi``, and the resampling filter shapes the finest bands. The rule rebuilds an isotropic power
    spectrum on the ``hi`` x ``hi`` DFT grid, log-linear in log radius between knots at the bands' centres,
    calibrated (``_CALIBRATION_ROUNDS``) until its band means are the ``hi`` values; then takes its expected
    value after area resampling to ``s``: each output frequency sums the power at its aliases on the ``hi``
    grid, weighted by the block mean's response ``(sin(pi R f) / (R sin(pi f)))^2`` per axis (``f`` in cycles
    per ``hi`` pixel), over ``R^2``; and measures that spectrum's band means at ``s``. ``pyramid_var_db`` is
    the variance of each band of the pyramid (``stats/statistics.py``) of that spectrum, taken through the same binomial
    filters and decimations, from ``band_power_db``. Not modelled: the Hann window's smoothing of the
    spectrum (``hann_band_power_db``'s band means are taken as the spectrum's), and the renormalization of
    resampled normals (``normal_band_power_db`` comes out about 0.15 dB low). When ``R`` is a power of two
    each band at ``s`` is a band at ``hi``, and the rule errs only through the spectrum's assumed shape inside
    the bands (how the filter and the aliases weigh it: the finest band); otherwise the lowest bands at ``s``
    hold other DFT frequencies than any band at ``hi`` (a few each, whose powers no band mean tells), and
    Pillow's box filter, which ``images.resample`` uses for such ratios, is not the block mean.
``interpolate`` (``quantiles``, ``level_histogram``, ``slope_quantiles``, ``tilt_quantiles``,
``nx_quantiles``, ``ny_quantiles``, ``channel_quantiles``, ``chroma_quantiles``, ``hann_orientation_db``)
    ``(1 - t) v_lo + t v_hi`` per element: value distributions narrow smoothly as resampling averages more
    pixels (a histogram so interpolated still sums to 1).
``levels`` (``pyramid_skew``, ``pyramid_kurt``)
    Level ``k`` at ``s`` is level ``k + log2(R)`` at ``hi`` (the same wavelengths of the scan), linear between
    levels. Higher moments have no spectrum to rebuild.
refused (``ps_*``, the Portilla-Simoncelli groups, and any statistic without a rule)
    Interpolating them errs by about as much as taking the nearest measured size (at 512 from 256 and 1024:
    ``ps_magnitude_autocorr`` 0.044-0.060 against 0.035-0.092 for either neighbour), so a derived value would
    pass for a measured one it is not.

Measured errors: each rule against the statistics measured at that size, in each statistic's own distance
(``stats.stat_distance``), over the six shipped fingerprints (asphalt_02 and asphalt_04; height, normal,
photo): at 512 derived from 256 and 1024 (``tests/test_derive.py`` holds these to 2 significant
digits, rounded up), and at 300, 384 (from 256 and 512), 600 and 724 (from 512 and 1024) measured from the
scans. In brackets, the error of taking the nearest measured size's values as they are, where their length
is the same; for the band powers at 512, shifting the bands by one octave (the cycles-per-pixel change
alone) errs by 0.36-1.2 dB.

=====================  ===================================  ===================================
statistic              512 (from 256, 1024)                 300, 384, 600, 724
=====================  ===================================  ===================================
band_power_db          0.012-0.064 dB                       0.19-1.0 dB (0.77-2.8)
hann_band_power_db     0.023-0.062 dB                       0.20-0.68 dB (0.83-2.3)
normal_band_power_db   0.13-0.23 dB                         0.51-1.1 dB (1.5-3.9)
pyramid_var_db         0.070-0.27 dB                        0.076-0.23 dB (0.53-2.2)
pyramid_skew           0.012-0.093                          0.049-0.22 (0.094-0.45)
pyramid_kurt           0.31-0.63                            0.31-1.7 (0.51-2.1)
quantiles              0.00027-0.0021 (0.00049-0.011)       0.00013-0.00069 (0.00013-0.0051)
level_histogram        0.0019-0.027 (0.0017-0.054)          0.0012-0.0073 (0.0013-0.029)
slope_quantiles        0.00048-0.0022 (0.00045-0.013)       0.000081-0.00095 (0.000075-0.0057)
tilt_quantiles         0.0027-0.0031 rad (0.023-0.066)      0.00074-0.0043 rad (0.0044-0.032)
nx_quantiles           0.0023-0.0037 (0.014-0.040)          0.00020-0.0027 (0.0030-0.020)
ny_quantiles           0.0010-0.0020 (0.016-0.044)          0.00063-0.0027 (0.0027-0.020)
channel_quantiles      0.00037-0.0021 (0.0069-0.011)        0.00017-0.00081 (0.0014-0.0050)
chroma_quantiles       0.00022-0.00029 (0.00028-0.0012)     0.000083-0.00024 (0.000042-0.00074)
hann_orientation_db    0.017-0.062 dB (0.077-0.23)          0.14-0.28 dB (0.13-0.28) (photos)
=====================  ===================================  ===================================

At the other sizes the band powers err most in their lowest bands (a few DFT frequencies, module text above)
and, without the window, by the seam Pillow's non-periodic resampling leaves in the measured scan; the
orientation spectrum there is no better than the nearest size's. A fit's own residual is about 1 dB in
``hann_band_power_db`` (docs/fit.md), and one noise realization's lowest band scatters by about 2 dB
(``stats/statistics.py``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping, Sequence

import numpy as np

from asphaltfit._src.stats.statistics import EPS, STATISTICS

__all__ = ["RULES", "Derived", "derive_stats"]

#: Statistic -> how it is derived at an unmeasured size (module docstring); a statistic not listed is refused.
RULES: dict[str, str] = {
    **dict.fromkeys(("band_power_db", "hann_band_power_db", "normal_band_power_db", "pyramid_var_db"), "spectrum"),
    **dict.fromkeys(
        (
            "quantiles",
            "level_histogram",
            "slope_quantiles",
            "tilt_quantiles",
            "nx_quantiles",
            "ny_quantiles",
            "channel_quantiles",
            "chroma_quantiles",
            "hann_orientation_db",
        ),
        "interpolate",
    ),
    **dict.fromkeys(("pyramid_skew", "pyramid_kurt"), "levels"),
}
_REFUSED = {
    "ps_": "the Portilla-Simoncelli statistics at one size are not an interpolation of those at others",
}
_CALIBRATION_ROUNDS = 20  # the band means come within 3e-6 dB (asphalt_02 at 1024; the gap halves each round)
_PYRAMID_SPECTRUM = "band_power_db"  # the spectrum pyramid_var_db is derived from (periodic, as the pyramid)


@dataclasses.dataclass(frozen=True)
class Derived:
    """What ``derive_stats`` derived: ``stats`` ``{name: float64 [n]}``, ``refused`` ``{name: why}`` and the
    measured sizes ``(lo, hi)`` it used."""

    stats: dict[str, np.ndarray]
    refused: dict[str, str]
    sizes: tuple[int, int]


def derive_stats(table: Mapping[int, Mapping[str, Sequence[float]]], size: int, names: Sequence[str]) -> Derived:
    """The statistics ``names`` at ``size`` pixels from a fingerprint's ``table`` ``{size: {name: values}}``.

    Args:
      table: the measured sizes (ints) and their statistics, as a fingerprint stores them (one kind's).
      size: strictly between two measured sizes (a measured size is looked up, not derived).
      names: the statistics wanted.

    Returns:
      A :class:`Derived`; every name is in exactly one of ``stats`` and ``refused``.

    Raises:
      ValueError: ``size`` is measured or outside the measured sizes (a caller's check; the message says
        which sizes there are).

    Example::

        table = {int(s): v for s, v in read_fingerprint("references/asphalt_02_height.json")["stats"].items()}
        derive_stats(table, 300, ("quantiles",)).stats["quantiles"]  # (64,), from 256 and 512
    """
    sizes = sorted(int(s) for s in table)
    below = [s for s in sizes if s < size]
    above = [s for s in sizes if s > size]
    if int(size) in sizes or not below or not above:
        raise ValueError(f"derive_stats: size {size} is not strictly between measured sizes {sizes}")
    lo, hi = below[-1], above[0]
    stats: dict[str, np.ndarray] = {}
    refused: dict[str, str] = {}
    for name in names:
        why = _why_not(name, table[lo], table[hi])
        if why:
            refused[name] = why
            continue
        rule = RULES[name]
        if rule == "interpolate":
            t = math.log2(size / lo) / math.log2(hi / lo)
            below, above = (np.asarray(table[s][name], np.float64) for s in (lo, hi))
            stats[name] = (1 - t) * below + t * above
        elif rule == "levels":
            stats[name] = _levels(np.asarray(table[hi][name], np.float64), hi, size)
        elif name == "pyramid_var_db":
            stats[name] = _pyramid_var_db(_spectrum(table[hi][_PYRAMID_SPECTRUM], hi), hi, size)
        else:
            stats[name] = _band_db(_resampled(_spectrum(table[hi][name], hi), hi, size), size)
    return Derived(stats=stats, refused=refused, sizes=(lo, hi))


def _why_not(name: str, at_lo: Mapping, at_hi: Mapping) -> str:
    for prefix, why in _REFUSED.items():
        if name.startswith(prefix):
            return why
    if name not in RULES:
        return "no rule derives it at other sizes" if name in STATISTICS else "not a statistic"
    needs = (_PYRAMID_SPECTRUM,) if name == "pyramid_var_db" else (name,)
    missing = [n for n in needs if n not in at_hi or (RULES[name] == "interpolate" and n not in at_lo)]
    if missing:
        return f"needs {', '.join(missing)} at the measured sizes around it"
    if RULES[name] == "interpolate" and len(at_lo[name]) != len(at_hi[name]):
        return "its length differs between the measured sizes around it"
    return ""


# ---------------------------------------------------------------------------------------------- levels
def _levels(values: np.ndarray, hi: int, size: int) -> np.ndarray:
    """Pyramid levels at ``size`` from those at ``hi``: level k <- level k + log2(hi / size), linearly."""
    count = max(int(math.floor(math.log2(size))) - 3, 0)  # stats/statistics.py: L = floor(log2 N) - 3
    where = np.arange(count) + math.log2(hi / size)
    return np.interp(where, np.arange(len(values)), values)


# -------------------------------------------------------------------------------------------- spectrum
@functools.lru_cache(maxsize=8)
def _radii(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """The n x n DFT grid by distinct radius: ``r2`` (``r^2 n^2 = iy^2 + ix^2``, integers, ascending), how many
    frequencies have it, its band (K for DC), each grid frequency's index into ``r2`` (flat), and K. Bands as
    ``stats.band_power_db``'s: ``2^-(k+1) <= r < 2^-k`` cycles per pixel, tested on the integers."""
    k_count = max(int(math.floor(math.log2(n))), 0)
    index = np.rint(np.fft.fftfreq(n) * n).astype(np.int64)
    r2, where, count = np.unique(index[:, None] ** 2 + index[None, :] ** 2, return_inverse=True, return_counts=True)
    band = np.full(r2.shape, k_count, dtype=np.int64)
    for k in range(k_count):
        band[(r2 * 4 ** (k + 1) >= n * n) & (r2 * 4**k < n * n)] = k
    return r2, count, band, where.ravel(), k_count


def _band_means(power: np.ndarray, n: int) -> np.ndarray:
    """Mean of ``power`` (n x n, DFT order) over each band's frequencies."""
    _, count, band, where, k_count = _radii(n)
    ids = band[where]
    sums = np.bincount(ids, weights=power.ravel(), minlength=k_count + 1)[:k_count]
    return sums / np.bincount(band, weights=count, minlength=k_count + 1)[:k_count]


def _spectrum(band_db: Sequence[float], n: int) -> np.ndarray:
    """An isotropic spectrum on the n x n DFT grid (DC 0) whose band means are ``band_db`` (module docstring)."""
    target = 10.0 ** (np.asarray(band_db, np.float64) / 10)
    r2, count, band, where, k_count = _radii(n)
    if len(target) != k_count:
        raise ValueError(f"_spectrum: {len(target)} bands for a {n}-pixel grid, expected {k_count}")
    log_r = 0.5 * np.log2(np.maximum(r2, 1) / n**2)  # log2 of the radius in cycles per pixel (DC as 1 / n)
    knots = -(np.arange(k_count)[::-1] + 0.5)  # log2 of the bands' centres 2^-(k + 1/2), ascending
    weight = np.bincount(band, weights=count, minlength=k_count + 1)[:k_count]
    log_power = np.log(target[::-1])
    for _ in range(_CALIBRATION_ROUNDS):
        power = np.exp(np.interp(log_r, knots, log_power))
        means = np.bincount(band, weights=power * count, minlength=k_count + 1)[:k_count] / weight
        log_power += np.log(target / means)[::-1]
    power = np.exp(np.interp(log_r, knots, log_power))
    power[r2 == 0] = 0.0
    return power[where].reshape(n, n)


def _box_response(f: np.ndarray, ratio: float) -> np.ndarray:
    """``(sin(pi R f) / (R sin(pi f)))^2``: the block mean of R pixels, at f cycles per pixel (1 at f = 0)."""
    den = ratio * np.sin(np.pi * f)
    ok = np.abs(den) > 1e-12
    return np.where(ok, np.sin(np.pi * ratio * f) / np.where(ok, den, 1.0), 1.0) ** 2


def _alias_matrix(n: int, m: int, response: np.ndarray) -> np.ndarray:
    """[m, n], both axes in DFT order: sampling an n-pixel period at m points takes input frequency ``u``
    (cycles per period) to output frequency ``u mod m``; row v sums its aliases, each times ``response[u]``
    (the filter's squared response before the sampling)."""
    u = np.rint(np.fft.fftfreq(n) * n).astype(np.int64)
    v = (u + m // 2) % m - m // 2  # the alias's representative in fftfreq(m) * m
    rows = np.where(v >= 0, v, v + m)  # its position in DFT order
    matrix = np.zeros((m, n))
    matrix[rows, np.arange(n)] = response
    return matrix


def _resampled(power: np.ndarray, n: int, m: int) -> np.ndarray:
    """The expected spectrum of the n x n field with ``power`` area-resampled to m x m (module docstring)."""
    ratio = n / m
    alias = _alias_matrix(n, m, _box_response(np.fft.fftfreq(n), ratio))
    return alias @ power @ alias.T / ratio**2


def _band_db(power: np.ndarray, n: int) -> np.ndarray:
    return 10.0 * np.log10(_band_means(power, n) + EPS)


def _pyramid_var_db(power: np.ndarray, n: int, size: int) -> np.ndarray:
    """``pyramid_var_db`` at ``size`` of the field of spectrum ``power`` on the n grid: resampled to ``size``,
    then per level the variance of ``g - B g`` and the spectrum of ``(B g)[::2, ::2]`` (``stats/statistics.py``; ``B``'s
    response is ``cos(pi f)^4`` per axis, of the [1, 4, 6, 4, 1] / 16 taps)."""
    side = size
    power = _resampled(power, n, size)
    out = []
    for _ in range(max(int(math.floor(math.log2(size))) - 3, 0)):
        blur = np.cos(np.pi * np.fft.fftfreq(side)) ** 4
        band = power * (1.0 - blur[:, None] * blur[None, :]) ** 2
        out.append(10.0 * np.log10(band.sum() / side**2 + EPS))  # mean(x^2) = sum(P) / (H W)
        smaller = (side + 1) // 2
        alias = _alias_matrix(side, smaller, blur**2)
        power = alias @ power @ alias.T / (side / smaller) ** 2
        side = smaller
    return np.asarray(out)
