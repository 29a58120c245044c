"""The independent judge: statistics of a candidate height (or photo, or normal map) against a real scan,
computed without anything from asphaltfit (numpy, scipy, scikit-image, pyrtools, and the held-out
features of :mod:`benchmarks.fidelity`). ``benchmarks.heldout`` runs it on the held-out set
(``benchmarks/HELDOUT.md``); nothing here is ever optimized by a fit.

Every height is a float array in [0, 1], rows top down, brighter = higher. Every statistic is
**amplitude-free**: the shape thresholds are in units of the image's own local standard deviation around
its own local mean, so a candidate that is the scan times 3 plus 0.2 scores the same as the scan.
Pixel scales are stated in pixels of the image measured; ``benchmarks.heldout`` measures shapes at the
scan's own pixel scale (the candidate exported at the scan's size, 1:1) and the pyramid at 512².

Families
========

``pyramid`` (:func:`pyramid_scores`)
    fidelity.py's pyrtools steerable-pyramid families (var_db, skew_kurt, mag_autocorr, cross_orient),
    each floor-normalized, RMS of the four; on the four 256² quadrants of the 512² images: the mean over
    the 16 (candidate quadrant, scan quadrant) pairs; the **floor** is the mean over the 6 pairs of
    distinct scan quadrants. Floor spreads (the normalization) come from the scans given to
    :func:`pyramid_spreads` (pooled within-scan standard deviation over their quadrants, as fidelity.py).

``shape`` (:func:`shape_stats`, :func:`shape_distance`)
    Two standardized images, each ``z = (h_s - m) / s`` with ``h_s`` the image smoothed by a Gaussian of
    ``PRE_SIGMA`` = 1 px, ``m`` = Gaussian(``h_s``, sigma) the local mean and ``s`` = sqrt(Gaussian((h_s -
    m)² + (STD_FLOOR r_rms)², sigma)) the local standard deviation, floored at ``STD_FLOOR`` (0.5) times
    the RMS of ``h_s - m`` over the image, so that a flat stretch of a textured image is not blown up to
    unit variance (mode ``reflect``):

    * ``z_c`` (coarse) with sigma = ``COARSE_SIGMA`` = 32 px: plates, stones and cracks;
    * ``z_f`` (fine) with sigma = ``FINE_SIGMA`` = 4 px and no pre-smoothing: grains and pits.

    Method **(a)**, threshold + connected components (8-connected, ``skimage.measure.label``):

    * ``plate_area_cc``: median area (px²) of the components of ``z_c > T_LIGHT`` (0.5) of at least
      ``MIN_AREA`` (9) px: light plates or stones, whatever their size (the 1 px pre-smoothing and the
      threshold below half height add about a pixel of rim); ``plate_density_cc``: their number per
      1000 px²;
    * ``grain_density_cc``: number of components of ``z_f > T_GRAIN`` (1.0) with ``GRAIN_MIN`` (2) <=
      area <= ``GRAIN_MAX`` (64) px, per 1000 px²;
    * ``crack_width_cc``: the crack mask is the union of components of ``z_c < -T_CRACK`` (1.5) of at
      least ``CRACK_MIN_AREA`` (20) px whose skeleton (``skimage.morphology.skeletonize``) is at least
      ``CRACK_MIN_LENGTH`` (10) px long; width = median over the skeleton pixels of ``2 d - 1``, with
      ``d`` the Euclidean distance transform of the mask (``scipy.ndimage.distance_transform_edt``;
      ``2 d - 1`` is exact for a straight digital stripe of odd width);
    * ``crack_length_cc``: skeleton length (px; an orthogonal neighbour pair counts 1, a diagonal pair
      sqrt 2) per 1000 px² of image;
    * ``crack_straightness_cc``: per skeleton component, the largest distance between two of its end
      points (pixels with exactly one skeleton neighbour) over its skeleton length; the length-weighted
      mean over components (1: straight cracks; a closed loop counts 0);
    * ``pit_density_cc``: components of ``z_f < -T_PIT`` (2.0) with ``GRAIN_MIN`` <= area <=
      ``PIT_MAX`` (50) px, per 1000 px².

    Method **(b)**, watershed / level sets (``skimage.segmentation.watershed``, markers from
    ``skimage.morphology.h_maxima`` / ``h_minima``; here ``z_c`` is smoothed by a further Gaussian of
    1 px, so that one stone gives one marker, and ``z_f`` is used as is):

    * ``plate_area_ws``: watershed of ``-z_c`` from its h-maxima of height ``H_MARK`` (0.5) inside the
      level set ``z_c > T_LIGHT``; median area of the regions of at least ``MIN_AREA`` px (touching
      stones are split at their saddle, which (a) merges); ``plate_density_ws``: their number per 1000 px²;
    * ``grain_density_ws``: number of h-maxima of ``z_f`` of height ``T_GRAIN`` whose peak exceeds
      ``T_GRAIN`` and whose plateau is at most ``GRAIN_MAX`` px, per 1000 px² (no threshold mask);
    * ``crack_length_ws``: the watershed lines (``watershed_line=True``) of ``-z_c`` from all its
      h-maxima of height ``H_MARK`` run along the valleys between light regions; the line pixels with
      ``z_c < -T_CRACK`` are the crack lines (components of at least ``CRACK_MIN_LENGTH`` px kept);
      length per 1000 px² as in (a);
    * ``crack_straightness_ws``: as in (a), on those crack lines;
    * ``crack_width_ws``: area of the level set ``z_c < -T_CRACK`` within ``WIDTH_BAND`` (10) px of the
      crack lines, divided by their length (a mean width);
    * ``pit_density_ws``: h-minima of ``z_f`` of depth ``T_PIT`` whose minimum is below ``-T_PIT`` and
      whose plateau is at most ``PIT_MAX`` px, per 1000 px².

    A statistic is NaN where the image has none of its objects (no cracks: no crack width).
    :func:`shape_distance` is the RMS over the statistics finite in both of ``ln(a / b)`` (each
    clipped to +-ln 10, so one statistic missing by far does not hide the others); like ``pyramid`` it
    is scored on quadrants with a floor (:func:`quadrant_shape_scores`).

``bands`` (:func:`fine_band_db`)
    fidelity.py's Hann-windowed octave-band power (dB) of the whole image for the three finest bands,
    1/4-1/2, 1/8-1/4 and 1/16-1/8 cycles/pixel, candidate minus scan at the same size (the candidate
    exported at the scan's size): 0 dB is the scan's detail at the scan's scale.

``fine correlation`` (:func:`fine_correlation`)
    Pearson correlation of ``x - Gaussian(x, 2 px)`` of two images at the same pixels (same size): two
    fits of different scans that are the same pattern correlate near 1; independent textures near 0.

``colour`` (:func:`colour_stats`, :func:`colour_distance`), for photos (RGB in [0, 1], sRGB coded)
    Features in 8-bit levels (x 255): per channel mean, standard deviation and the 5, 25, 50, 75, 95 %
    quantiles; chroma spread: the standard deviation of ``R - G`` and ``B - G``; low-pass colour: per
    channel the standard deviation of the image area-averaged to 1/16 of its side (a colour-pyramid
    low-pass: the blotches, not the grain). Distance: RMS over the 26 feature differences (levels).
    Luminance (Rec.709 of the coded values) is scored with ``pyramid`` and ``shape`` like a height.

``tilt`` (:func:`tilt_degrees`, :func:`tilt_compare`), for normal maps (RGB coded, ``n = 2 c - 1``,
    normalized; the tilt is the same in OpenGL and DirectX conventions)
    Tilt = angle of ``n`` from +Z in degrees. Reported: the Wasserstein-1 distance between the two tilt
    distributions (degrees; ``scipy.stats.wasserstein_distance``) and the ratio of mean tilts.

Baselines: :func:`heeger_bergen_rgb` (fidelity.heeger_bergen per channel with one shared random phase,
so the channels keep their spectra, histograms and much of their correlation); for heights
``fidelity.heeger_bergen`` itself.
"""

from __future__ import annotations

import math
from itertools import combinations
from pathlib import Path

import numpy as np

from benchmarks.fidelity import (
    PYRAMID_FAMILIES,
    band_spectrum_db,
    crop_features,
    floor_spreads,
    heeger_bergen,
    mean_distance,
    quadrants,
)

# -------------------------------------------------------------------------------------- constants
PRE_SIGMA = 1.0
COARSE_SIGMA = 32.0
FINE_SIGMA = 4.0
STD_FLOOR = 0.5
T_LIGHT = 0.5
T_GRAIN = 1.0
T_CRACK = 1.5
T_PIT = 2.0
H_MARK = 0.5
MIN_AREA = 9
GRAIN_MIN = 2
GRAIN_MAX = 64
PIT_MAX = 50
CRACK_MIN_AREA = 20
CRACK_MIN_LENGTH = 10.0
WIDTH_BAND = 10.0
FINE_HP_SIGMA = 2.0
LOG_CLIP = math.log(10.0)
PER_AREA = 1000.0

SHAPE_CC = (
    "plate_area_cc",
    "plate_density_cc",
    "grain_density_cc",
    "crack_width_cc",
    "crack_length_cc",
    "crack_straightness_cc",
    "pit_density_cc",
)
SHAPE_WS = (
    "plate_area_ws",
    "plate_density_ws",
    "grain_density_ws",
    "crack_width_ws",
    "crack_length_ws",
    "crack_straightness_ws",
    "pit_density_ws",
)
SHAPE_KEYS = SHAPE_CC + SHAPE_WS
FINE_BANDS = ("1/4-1/2", "1/8-1/4", "1/16-1/8")  # cycles/pixel, finest first (fidelity's band order)


# ------------------------------------------------------------------------------------------- images
def load_height(path: str | Path) -> np.ndarray:
    """A height image as float64 [0, 1]: 8-bit / 16-bit coded values divided by their maximum, colour
    files by their Rec.709 luminance of coded values (a height map is data, not colour)."""
    from PIL import Image

    with Image.open(path) as im:
        if im.mode in ("I;16", "I;16B", "I;16L", "I"):
            return np.asarray(im, np.float64) / 65535.0
        a = np.asarray(im.convert("RGB") if im.mode not in ("L", "RGB") else im, np.float64) / 255.0
    return a if a.ndim == 2 else a[..., :3] @ np.array([0.2126, 0.7152, 0.0722])


def load_rgb(path: str | Path) -> np.ndarray:
    """An RGB image as float64 [H, W, 3] of coded values in [0, 1] (8- or 16-bit)."""
    from PIL import Image

    with Image.open(path) as im:
        if im.mode in ("I;16", "I;16B", "I;16L", "I"):
            g = np.asarray(im, np.float64) / 65535.0
            return np.repeat(g[..., None], 3, axis=2)
        return np.asarray(im.convert("RGB"), np.float64) / 255.0


def luminance(rgb: np.ndarray) -> np.ndarray:
    """Rec.709 weights on coded values (what a viewer's grey of the photo is)."""
    return rgb[..., :3] @ np.array([0.2126, 0.7152, 0.0722])


def area_resample(img: np.ndarray, size: int) -> np.ndarray:
    """``img`` resampled to ``size`` x ``size`` by area averaging (Pillow BOX on float32 per channel)."""
    from PIL import Image

    if img.shape[0] == size and img.shape[1] == size:
        return img.astype(np.float64)
    if img.ndim == 3:
        return np.stack([area_resample(img[..., c], size) for c in range(img.shape[2])], axis=2)
    im = Image.fromarray(img.astype(np.float32), mode="F").resize((size, size), Image.Resampling.BOX)
    return np.asarray(im, np.float64)


# ------------------------------------------------------------------------------------------ pyramid
def pyramid_features_of(img512: np.ndarray) -> list[dict]:
    """fidelity.py's crop features of the four quadrants of a 512² image."""
    return [crop_features(q) for q in quadrants(img512)]


def pyramid_spreads(scan_feats: list[list[dict]]) -> dict:
    """Floor spreads pooled over the scans' quadrant features (fidelity.floor_spreads)."""
    return floor_spreads(scan_feats)


def pyramid_scores(cand_feats: list[dict], scan_feats: list[dict], spreads: dict) -> dict[str, float]:
    """Mean over the 16 (candidate quadrant, scan quadrant) pairs: ``pyramid`` (RMS of the four families)
    and each family ``pyramid.<name>``; also ``glcm`` and ``spectrum`` as fidelity.py defines them."""
    d = mean_distance([(a, b) for a in cand_feats for b in scan_feats], spreads)
    keep = ["pyramid", "glcm", "spectrum"] + [f"pyramid.{f}" for f in PYRAMID_FAMILIES]
    return {k: d[k] for k in keep}


def pyramid_floor(scan_feats: list[dict], spreads: dict) -> dict[str, float]:
    """The same scores over the 6 pairs of distinct scan quadrants."""
    d = mean_distance([(scan_feats[i], scan_feats[j]) for i, j in combinations(range(len(scan_feats)), 2)], spreads)
    keep = ["pyramid", "glcm", "spectrum"] + [f"pyramid.{f}" for f in PYRAMID_FAMILIES]
    return {k: d[k] for k in keep}


# -------------------------------------------------------------------------------------------- shape
def standardize(h: np.ndarray, sigma: float, pre_sigma: float = 0.0) -> np.ndarray:
    """``(h_s - local mean) / local std``, both Gaussian-weighted with ``sigma`` (module docstring)."""
    from scipy.ndimage import gaussian_filter

    x = gaussian_filter(h.astype(np.float64), pre_sigma, mode="reflect") if pre_sigma > 0 else h.astype(np.float64)
    r = x - gaussian_filter(x, sigma, mode="reflect")
    floor = STD_FLOOR * float(np.sqrt(np.mean(r * r)))  # flat stretches are not blown up to unit variance
    s = np.sqrt(gaussian_filter(r * r, sigma, mode="reflect") + floor * floor)
    return r / max_pos(s)


def max_pos(s: np.ndarray) -> np.ndarray:
    """``s`` with zeros (a constant image) replaced by 1, so that a flat image standardizes to 0."""
    return np.where(s > 0, s, 1.0)


def skeleton_length(skel: np.ndarray) -> float:
    """Length of a one-pixel skeleton: orthogonal neighbour pairs count 1, diagonal pairs sqrt 2."""
    s = skel.astype(bool)
    orth = np.sum(s[:, 1:] & s[:, :-1]) + np.sum(s[1:, :] & s[:-1, :])
    diag = np.sum(s[1:, 1:] & s[:-1, :-1]) + np.sum(s[1:, :-1] & s[:-1, 1:])
    return float(orth + math.sqrt(2.0) * diag)


def _neighbours(s: np.ndarray) -> np.ndarray:
    from scipy.ndimage import convolve

    k = np.ones((3, 3), np.int32)
    k[1, 1] = 0
    return convolve(s.astype(np.int32), k, mode="constant")


def straightness(skel: np.ndarray, min_length: float = CRACK_MIN_LENGTH) -> tuple[float, float]:
    """(length-weighted mean of chord / length over skeleton components >= ``min_length``, their total
    length). The chord is the largest distance between two end points; a component without two end
    points (a loop) counts 0. NaN when no component is long enough."""
    from scipy.ndimage import find_objects
    from skimage.measure import label

    s = skel.astype(bool)
    ends = s & (_neighbours(s) == 1)
    lab = label(s, connectivity=2)
    num = tot = 0.0
    for k, sl in enumerate(find_objects(lab), start=1):  # each component within its bounding box
        if sl is None:
            continue
        comp = lab[sl] == k
        length = skeleton_length(comp)
        if length < min_length:
            continue
        pts = np.argwhere(ends[sl] & comp).astype(np.float64)
        if len(pts) > 64:  # a heavily branched component: a subset of its end points is enough
            pts = pts[np.argsort(pts[:, 0] + pts[:, 1])][:: max(len(pts) // 64, 1)]
        chord = 0.0
        if len(pts) >= 2:
            dd = np.sqrt(((pts[:, None, :] - pts[None, :, :]) ** 2).sum(-1))
            chord = float(dd.max())
        num += min(chord / length, 1.0) * length
        tot += length
    return (num / tot if tot > 0 else float("nan")), tot


def _long_components(mask: np.ndarray, lab: np.ndarray, skel: np.ndarray, min_length: float) -> np.ndarray:
    """The components of ``lab`` whose part of ``skel`` is at least ``min_length`` long (as a mask)."""
    from scipy.ndimage import find_objects

    out = np.zeros(mask.shape, bool)
    for k, sl in enumerate(find_objects(lab), start=1):
        if sl is not None and skeleton_length(skel[sl] & (lab[sl] == k)) >= min_length:
            out[sl] |= lab[sl] == k
    return out


def _components(mask: np.ndarray, lo: int, hi: int | None = None):
    """(labels, areas) of the 8-connected components of ``mask`` with lo <= area (<= hi)."""
    from skimage.measure import label

    lab = label(mask, connectivity=2)
    areas = np.bincount(lab.ravel())[1:]
    ok = areas >= lo
    if hi is not None:
        ok &= areas <= hi
    keep = np.zeros(len(areas) + 1, bool)
    keep[1:] = ok
    return np.where(keep[lab], lab, 0), areas[ok]


def _median(x) -> float:
    x = np.asarray(x, np.float64)
    return float(np.median(x)) if x.size else float("nan")


def crack_mask_cc(zc: np.ndarray) -> np.ndarray:
    """Method (a)'s crack mask: dark components of ``z_c`` big and long enough (module docstring)."""
    from skimage.morphology import skeletonize

    lab, _ = _components(zc < -T_CRACK, CRACK_MIN_AREA)
    return _long_components(lab > 0, lab, skeletonize(lab > 0), CRACK_MIN_LENGTH)


def shape_stats_cc(h: np.ndarray) -> dict[str, float]:
    """Method (a): threshold + connected components (module docstring)."""
    from scipy.ndimage import distance_transform_edt
    from skimage.morphology import skeletonize

    area = h.size
    zc = standardize(h, COARSE_SIGMA, PRE_SIGMA)
    zf = standardize(h, FINE_SIGMA)
    _, plate_areas = _components(zc > T_LIGHT, MIN_AREA)
    _, grain_areas = _components(zf > T_GRAIN, GRAIN_MIN, GRAIN_MAX)
    _, pit_areas = _components(zf < -T_PIT, GRAIN_MIN, PIT_MAX)
    cracks = crack_mask_cc(zc)
    skel = skeletonize(cracks)
    d = distance_transform_edt(cracks)
    length = skeleton_length(skel)
    straight, _ = straightness(skel)
    return {
        "plate_area_cc": _median(plate_areas),
        "plate_density_cc": len(plate_areas) * PER_AREA / area,
        "grain_density_cc": len(grain_areas) * PER_AREA / area,
        "crack_width_cc": _median(2.0 * d[skel] - 1.0) if skel.any() else float("nan"),
        "crack_length_cc": length * PER_AREA / area if skel.any() else float("nan"),
        "crack_straightness_cc": straight,
        "pit_density_cc": len(pit_areas) * PER_AREA / area,
    }


def _extrema_count(z: np.ndarray, depth: float, level: float, max_area: int, maxima: bool) -> int:
    """Number of h-extrema of ``z`` (depth ``depth``) beyond ``level`` with plateaus of <= ``max_area``."""
    from skimage.measure import label
    from skimage.morphology import h_maxima, h_minima

    ext = (h_maxima(z, depth) if maxima else h_minima(z, depth)).astype(bool)
    lab = label(ext, connectivity=2)
    if lab.max() == 0:
        return 0
    areas = np.bincount(lab.ravel())[1:]
    vals = np.zeros(lab.max() + 1)
    if maxima:
        np.maximum.at(vals, lab.ravel(), z.ravel())
        beyond = vals[1:] > level
    else:
        vals[:] = np.inf
        np.minimum.at(vals, lab.ravel(), z.ravel())
        beyond = vals[1:] < level
    return int(np.sum(beyond & (areas <= max_area)))


def shape_stats_ws(h: np.ndarray) -> dict[str, float]:
    """Method (b): watershed from h-extrema markers and level sets (module docstring)."""
    from scipy.ndimage import distance_transform_edt, gaussian_filter
    from skimage.measure import label
    from skimage.morphology import h_maxima
    from skimage.segmentation import watershed

    area = h.size
    zc = gaussian_filter(standardize(h, COARSE_SIGMA, PRE_SIGMA), 1.0)
    zf = standardize(h, FINE_SIGMA)
    markers = label(h_maxima(zc, H_MARK), connectivity=2)
    # plates/stones: watershed inside the light level set
    light = zc > T_LIGHT
    regions = watershed(-zc, np.where(light, markers, 0), mask=light)
    ra = np.bincount(regions.ravel())[1:]
    ra = ra[ra >= MIN_AREA]
    # cracks: the watershed lines between light regions, where they run through dark valleys
    lines = watershed(-zc, markers, watershed_line=True) == 0
    lines &= zc < -T_CRACK
    lab, _ = _components(lines, 2)
    keep = _long_components(lines, lab, lines, CRACK_MIN_LENGTH)
    length = skeleton_length(keep)
    straight, _ = straightness(keep)
    if keep.any():
        band = distance_transform_edt(~keep) <= WIDTH_BAND
        width = float(np.sum(band & (zc < -T_CRACK))) / max(length, 1e-9)
    else:
        width = float("nan")
    return {
        "plate_area_ws": _median(ra),
        "plate_density_ws": len(ra) * PER_AREA / area,
        "grain_density_ws": _extrema_count(zf, T_GRAIN, T_GRAIN, GRAIN_MAX, True) * PER_AREA / area,
        "crack_width_ws": width,
        "crack_length_ws": length * PER_AREA / area if keep.any() else float("nan"),
        "crack_straightness_ws": straight,
        "pit_density_ws": _extrema_count(zf, T_PIT, -T_PIT, PIT_MAX, False) * PER_AREA / area,
    }


def shape_stats(h: np.ndarray) -> dict[str, float]:
    """Both methods' shape statistics of one height image (module docstring)."""
    return {**shape_stats_cc(h), **shape_stats_ws(h)}


def shape_distance(a: dict, b: dict, keys=SHAPE_KEYS) -> float:
    """RMS over the statistics finite and positive in both of ln(a / b), each clipped to +-ln 10.
    A statistic present in one and absent (NaN, or zero) in the other counts ln 10."""
    terms = []
    for k in keys:
        x, y = a.get(k, float("nan")), b.get(k, float("nan"))
        fx, fy = np.isfinite(x) and x > 0, np.isfinite(y) and y > 0
        if fx and fy:
            terms.append(float(np.clip(math.log(x / y), -LOG_CLIP, LOG_CLIP)))
        elif fx != fy:
            terms.append(LOG_CLIP)
    return float(np.sqrt(np.mean(np.square(terms)))) if terms else float("nan")


def quadrant_shape_stats(h: np.ndarray) -> list[dict]:
    """Shape statistics of the four quadrants of ``h``."""
    return [shape_stats(q) for q in quadrants(h)]


def quadrant_shape_scores(cand_q: list[dict], scan_q: list[dict]) -> dict[str, float]:
    """``shape`` (both methods), ``shape_cc`` and ``shape_ws``: mean over the 16 quadrant pairs."""
    pairs = [(a, b) for a in cand_q for b in scan_q]
    return _shape_pair_means(pairs)


def quadrant_shape_floor(scan_q: list[dict]) -> dict[str, float]:
    """The same over the 6 pairs of distinct scan quadrants."""
    return _shape_pair_means([(scan_q[i], scan_q[j]) for i, j in combinations(range(len(scan_q)), 2)])


def _shape_pair_means(pairs) -> dict[str, float]:
    def m(keys):
        v = [shape_distance(a, b, keys) for a, b in pairs]
        v = [x for x in v if np.isfinite(x)]
        return float(np.mean(v)) if v else float("nan")

    return {"shape": m(SHAPE_KEYS), "shape_cc": m(SHAPE_CC), "shape_ws": m(SHAPE_WS)}


# -------------------------------------------------------------------------------------------- bands
def fine_band_db(cand: np.ndarray, scan: np.ndarray) -> dict[str, float]:
    """Candidate minus scan (dB) in the three finest Hann octave bands; both at the same size."""
    if cand.shape != scan.shape:
        raise ValueError(f"fine_band_db: sizes differ {cand.shape} vs {scan.shape}: export at the scan's size")
    d = band_spectrum_db(cand) - band_spectrum_db(scan)
    return {name: float(d[k]) for k, name in enumerate(FINE_BANDS)}


# ------------------------------------------------------------------------------------- correlation
def highpass(x: np.ndarray, sigma: float = FINE_HP_SIGMA) -> np.ndarray:
    from scipy.ndimage import gaussian_filter

    x = x.astype(np.float64)
    return x - gaussian_filter(x, sigma, mode="wrap")


def fine_correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation of the two images' high-pass (image minus Gaussian sigma 2 px) at the same
    pixels; resampled to the smaller size first if they differ."""
    if a.shape[:2] != b.shape[:2]:
        n = min(a.shape[0], b.shape[0])
        a, b = area_resample(a, n), area_resample(b, n)
    if a.ndim == 3:
        a = luminance(a)
    if b.ndim == 3:
        b = luminance(b)
    x, y = highpass(a).ravel(), highpass(b).ravel()
    x, y = x - x.mean(), y - y.mean()
    den = math.sqrt(float(x @ x) * float(y @ y))
    return float(x @ y) / den if den > 0 else float("nan")


# --------------------------------------------------------------------------------------------- colour
COLOUR_QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
LOWPASS_FACTOR = 16


def colour_stats(rgb: np.ndarray) -> dict[str, float]:
    """Colour features of an RGB image in 8-bit levels (module docstring)."""
    x = rgb[..., :3].astype(np.float64) * 255.0
    out: dict[str, float] = {}
    for c, name in enumerate("RGB"):
        ch = x[..., c]
        out[f"mean_{name}"] = float(ch.mean())
        out[f"std_{name}"] = float(ch.std())
        for q, v in zip(COLOUR_QUANTILES, np.quantile(ch, COLOUR_QUANTILES), strict=True):
            out[f"q{int(q * 100):02d}_{name}"] = float(v)
    out["chroma_RG"] = float(np.std(x[..., 0] - x[..., 1]))
    out["chroma_BG"] = float(np.std(x[..., 2] - x[..., 1]))
    n = max(x.shape[0] // LOWPASS_FACTOR, 1)
    low = area_resample(x, n)
    for c, name in enumerate("RGB"):
        out[f"lowpass_std_{name}"] = float(low[..., c].std())
    return out


def colour_distance(a: dict, b: dict) -> float:
    """RMS over the colour features' differences (8-bit levels)."""
    return float(np.sqrt(np.mean([(a[k] - b[k]) ** 2 for k in a])))


# ---------------------------------------------------------------------------------------------- tilt
def tilt_degrees(normal_rgb: np.ndarray) -> np.ndarray:
    """Angle from +Z (degrees) of each pixel's normal, ``n = normalize(2 c - 1)`` of coded RGB in [0, 1]."""
    n = 2.0 * normal_rgb[..., :3].astype(np.float64) - 1.0
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    return np.degrees(np.arccos(np.clip(n[..., 2], -1.0, 1.0)))


def tilt_compare(cand_rgb: np.ndarray, scan_rgb: np.ndarray) -> dict[str, float]:
    """Wasserstein-1 (degrees) between the tilt distributions and the mean tilts and their ratio."""
    from scipy.stats import wasserstein_distance

    a, b = tilt_degrees(cand_rgb).ravel(), tilt_degrees(scan_rgb).ravel()
    step = max(1, a.size // 262144)
    a, b = a[::step], b[:: max(1, b.size // 262144)]
    return {
        "tilt_w1_deg": float(wasserstein_distance(a, b)),
        "tilt_mean_cand": float(a.mean()),
        "tilt_mean_scan": float(b.mean()),
        "tilt_ratio": float(a.mean() / max(b.mean(), 1e-9)),
    }


# ---------------------------------------------------------------------------------------- baselines
def heeger_bergen_rgb(rgb: np.ndarray, *, seed: int) -> np.ndarray:
    """Heeger-Bergen per channel with one shared random phase (the same ``seed`` for every channel)."""
    return np.stack([heeger_bergen(rgb[..., c], seed=seed) for c in range(3)], axis=2)


# ------------------------------------------------------------------------------------- whole verdict
def judge_height(cand: np.ndarray, scan: np.ndarray, *, spreads: dict, scan_cache: dict | None = None) -> dict:
    """Every height score of ``cand`` against ``scan`` (same size: the scan's own): pyramid at 512² on
    quadrants, shape on quadrants at 1:1, fine bands, and the whole-image shape statistics of both.
    ``scan_cache`` (a dict) keeps the scan's features between candidates."""
    sc = scan_cache if scan_cache is not None else {}
    if "pyr" not in sc:
        sc["pyr"] = pyramid_features_of(area_resample(scan, 512))
        sc["shape_q"] = quadrant_shape_stats(scan)
        sc["shape"] = shape_stats(scan)
    cpyr = pyramid_features_of(area_resample(cand, 512))
    cq = quadrant_shape_stats(cand)
    return {
        **pyramid_scores(cpyr, sc["pyr"], spreads),
        **quadrant_shape_scores(cq, sc["shape_q"]),
        **{f"band {k}": v for k, v in fine_band_db(cand, scan).items()},
        "stats": shape_stats(cand),
        "scan_stats": sc["shape"],
    }


def floor_height(scan: np.ndarray, *, spreads: dict, scan_cache: dict) -> dict:
    """The floor row: the scan's quadrants against each other (pyramid and shape)."""
    if "pyr" not in scan_cache:
        judge_height(scan, scan, spreads=spreads, scan_cache=scan_cache)
    return {**pyramid_floor(scan_cache["pyr"], spreads), **quadrant_shape_floor(scan_cache["shape_q"])}
