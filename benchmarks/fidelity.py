"""Fidelity to the scans: held-out texture statistics for the seed, the unfitted and fitted configs,
a Heeger-Bergen baseline and the floor (another piece of the same road).

Run ``python -m benchmarks.fidelity --out out/bench`` (``--quick``: fewer fit steps and ablations, a few
minutes; ``--steps N``: every config fitted for N steps, to see what steps buy); ``python -m
benchmarks.run`` includes it as a section of its full run. Writes ``fidelity.md``
(the tables), ``fidelity.json`` (every number) and ``fidelity_02.png`` / ``fidelity_04.png`` (scan | HB |
fitted | seed heights, each shown on the same [0, 1] grey scale, not stretched).

Protocol (every image is a [0, 1] height, rows top down):

* **Scale.** The fit compares a 512² texture with the 1024² scan area-resampled to 512² (one texture pixel
  = 2 x 2 scan pixels); every comparison here is at that pixel scale.
* **Crops.** Scores compare 256² crops: the four quadrants of the scan at 512² (= the four non-overlapping
  512² quadrants of the 1024² scan, each area-downsampled to 256²) and the four quadrants of each
  512² candidate. A candidate's score is the mean over the 16 (candidate quadrant, scan quadrant) pairs;
  the **floor** is the mean over the 6 pairs of distinct scan quadrants: how far one piece of the same
  road is from another, at the same size, scale and estimator noise. A candidate at the floor is as
  close to the scan as the scan is to itself. The fit and Heeger-Bergen both saw the whole scan (its
  fingerprint, its spectrum and histogram), so on the statistics they copy they may score below the
  floor. A row "the other scan" (asphalt_02 against asphalt_04) shows what a different real road scores.
* **Held out.** The features are written here with numpy, pyrtools and scikit-image; nothing comes from
  ``asphaltfit._src.stats.statistics``. Some are close relatives of statistics a fit may optimize (the table
  marks them, from the weights of that run's fit); the steerable pyramid's skew, kurtosis, magnitude
  auto-correlation and cross-orientation families are in no asphaltfit statistic.

Scores:

``pyramid``
    pyrtools ``SteerablePyramidFreq(height=4, order=3, is_complex=True)`` of the crop minus its mean: 16
    oriented bands + the high-pass and low-pass residuals. Features: per band (18) the variance in dB
    ``10 log10(var + 1e-12)``, skew and kurtosis (not excess) of the real part; per oriented band (16) the
    auto-correlation of the magnitude ``|c| - mean|c|`` at lags (0, 1), (1, 0), (0, 2), (2, 0) in that
    band's own pixels (periodic roll); per scale (4) the correlation coefficients of the magnitudes of
    the 6 orientation pairs. 142 features in four families (var_db, skew_kurt, mag_autocorr,
    cross_orient). **Normalization:** each feature difference is divided by that feature's spread over
    the floor crops: the pooled within-scan standard deviation over the quadrants of every scan (4 per
    scan, ``sum (x - scan mean)^2 / (n_crops - n_scans)``). A family's distance is the RMS over its
    features; ``pyramid`` is the RMS of the four family distances (each family weighs the same). In
    these units two independent pieces of road differ by about sqrt(2) (1.41): the floor is near that
    by construction, and a candidate's number reads "crop-to-crop spreads".
``spectrum``
    Octave-band power of the Hann-windowed crop (``w = hann(N) hann(N)^T``, the window-weighted mean
    removed, ``|FFT|^2 / sum(w^2)``), bands ``2^-(k+1) <= r < 2^-k`` cycles/pixel for k = 0 .. 7,
    including the lowest (1/256 <= r < 2/256), in dB; distance: RMS dB over all 8 bands.
``mode``
    ``|share_a - share_b|`` of the most common 8-bit level ``round(255 h)``: a posterization spike.
``kurt``
    ``|kurt_a - kurt_b|`` of the pixel values (m4 / m2^2).
``glcm``
    scikit-image ``graycomatrix`` of the crop at 64 grey levels, distances 1, 2, 4, angles 0, 45, 90, 135
    degrees, symmetric and normed; ``graycoprops`` contrast and homogeneity averaged over angles (6
    features), normalized by the floor spread as ``pyramid``, RMS.

Heeger-Bergen (Heeger & Bergen 1995, spectrum + histogram form): white noise's FFT phase (Hermitian,
so the result is real) times the scan's 512² amplitude spectrum, inverse FFT, then the scan's 512²
values assigned by rank (exact histogram match). Seeded; deterministic.

Fit times: ``fit s`` is everything (make_fit, the first step with its compile, the loop); ``steps s`` is
the median step after the first times the step count (compile and setup excluded); both are measured
one fit after another. An untimed 2-step warm-up fit runs first, so the first timed fit does not pay the
process's one-time costs. ``ms/step (interleaved)`` re-times every built fit's step round-robin after
all fits (order rotated each round, median), so a change of machine load falls on all alike: compare
step costs with it. The ablations (``--ablate``, default asphalt_02) drop one [[fit.targets]] weight at
a time. Scans are read from ``$ASPHALTFIT_SCANS`` (default /work/shared/references; the section is
skipped, saying so, where they are missing).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from benchmarks.run import fmt, load

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
SCANS_DIR = Path(os.environ.get("ASPHALTFIT_SCANS", "/work/shared/references"))
# scan name -> (image under SCANS_DIR, fingerprint the fit uses; None: the config's own target)
SCANS = {
    "asphalt_02": ("polyhaven_asphalt_02/asphalt_02_disp_1k.jpg", None),
    "asphalt_04": ("polyhaven_asphalt_04/asphalt_04_disp_1k.jpg", ROOT / "references" / "asphalt_04_height.json"),
}
SIZE = 512  # the fit's and the comparison's image size
CROP = SIZE // 2
HB_SEED = 1995
QUICK_STEPS = 60
CONFIGS_COMPARED = ("asphalt.toml", "structured.toml")
QUICK_ABLATIONS = ("level_histogram", "slope_quantiles")

SCORES = ("pyramid", "spectrum", "mode", "kurt", "glcm")
SCORE_LABELS = {
    "pyramid": "pyramid (spreads)",
    "spectrum": "spectrum (RMS dB)",
    "mode": "Δ mode share",
    "kurt": "Δ kurtosis",
    "glcm": "GLCM (spreads)",
}
# asphaltfit statistics that are close relatives of each held-out score or family (a fit optimizing one
# is marked, and that score does not count as held out for it)
RELATED = {
    "pyramid": ("pyramid_var_db", "pyramid_skew", "pyramid_kurt", "ps_magnitude_autocorr", "ps_cross_orientation"),
    "spectrum": ("hann_band_power_db", "band_power_db", "pyramid_var_db", "ps_band_energy_db"),
    "mode": ("level_histogram",),
    "kurt": ("quantiles", "level_histogram"),
    "glcm": ("slope_quantiles", "ps_lowpass_autocorr"),
    "pyramid.var_db": (
        "pyramid_var_db",
        "hann_band_power_db",
        "band_power_db",
        "ps_band_energy_db",
        "hann_orientation_db",
    ),
    "pyramid.skew_kurt": ("pyramid_skew", "pyramid_kurt"),
    "pyramid.mag_autocorr": ("ps_magnitude_autocorr",),
    "pyramid.cross_orient": ("ps_cross_orientation",),
}
# the texture families a headline "held out" score is made of (each floor-normalized, RMS over those held out)
HELD_FAMILIES = ("pyramid.var_db", "pyramid.skew_kurt", "pyramid.mag_autocorr", "pyramid.cross_orient", "glcm")
PYRAMID_FAMILIES = ("var_db", "skew_kurt", "mag_autocorr", "cross_orient")
_LAGS = ((0, 1), (1, 0), (0, 2), (2, 0))
_GLCM_DISTANCES = (1, 2, 4)
_GLCM_ANGLES = (0.0, np.pi / 4, np.pi / 2, 3 * np.pi / 4)
_GLCM_LEVELS = 64


# ------------------------------------------------------------------------------------------ features
def quadrants(image: np.ndarray) -> list[np.ndarray]:
    """The four non-overlapping (N/2)² quadrants of an N² image, row-major."""
    h, w = image.shape
    return [image[r : r + h // 2, c : c + w // 2] for r in (0, h // 2) for c in (0, w // 2)]


def _moments(x: np.ndarray) -> tuple[float, float, float]:
    c = x - x.mean()
    m2 = float(np.mean(c**2))
    m3, m4 = float(np.mean(c**3)), float(np.mean(c**4))
    return m2, m3 / (m2 + 1e-30) ** 1.5, m4 / (m2 + 1e-30) ** 2


def pyramid_features(crop: np.ndarray) -> dict[str, np.ndarray]:
    """Steerable-pyramid features of one crop, by family (module docstring)."""
    import pyrtools as pt

    pyr = pt.pyramids.SteerablePyramidFreq(crop.astype(np.float64) - crop.mean(), height=4, order=3, is_complex=True)
    coeffs = pyr.pyr_coeffs
    var_db, skew_kurt, autocorr, cross = [], [], [], []
    for band in coeffs.values():
        m2, skew, kurt = _moments(np.real(band))
        var_db.append(10 * np.log10(m2 + 1e-12))
        skew_kurt += [skew, kurt]
    scales = sorted({k[0] for k in coeffs if isinstance(k, tuple)})
    for s in scales:
        mags = [np.abs(coeffs[k]) for k in sorted(k for k in coeffs if isinstance(k, tuple) and k[0] == s)]
        for m in mags:
            c = m - m.mean()
            denom = float(np.mean(c**2)) + 1e-30
            autocorr += [float(np.mean(c * np.roll(c, lag, axis=(0, 1)))) / denom for lag in _LAGS]
        for i in range(len(mags)):
            for j in range(i + 1, len(mags)):
                cross.append(float(np.corrcoef(mags[i].ravel(), mags[j].ravel())[0, 1]))
    return {
        "var_db": np.asarray(var_db),
        "skew_kurt": np.asarray(skew_kurt),
        "mag_autocorr": np.asarray(autocorr),
        "cross_orient": np.asarray(cross),
    }


def band_spectrum_db(crop: np.ndarray) -> np.ndarray:
    """Hann-windowed octave-band power (dB), finest band first, the lowest included (module docstring)."""
    n = crop.shape[0]
    hann = 0.5 - 0.5 * np.cos(2 * np.pi * (np.arange(n) + 0.5) / n)  # symmetric, no zero end samples
    w = np.outer(hann, hann)
    x = crop.astype(np.float64)
    x = (x - np.sum(w * x) / np.sum(w)) * w
    power = np.abs(np.fft.fft2(x)) ** 2 / np.sum(w**2)
    f = np.fft.fftfreq(n)
    r = np.hypot(f[:, None], f[None, :])
    bands = int(np.log2(n))
    out = []
    for k in range(bands):
        sel = (r >= 2.0 ** -(k + 1)) & (r < 2.0**-k)
        out.append(10 * np.log10(power[sel].mean() + 1e-20))
    return np.asarray(out)


def glcm_features(crop: np.ndarray) -> np.ndarray:
    """GLCM contrast and homogeneity at distances 1, 2, 4 (mean over four angles), 64 grey levels."""
    from skimage.feature import graycomatrix, graycoprops

    q = np.clip(np.round(np.clip(crop, 0, 1) * (_GLCM_LEVELS - 1)), 0, _GLCM_LEVELS - 1).astype(np.uint8)
    g = graycomatrix(q, _GLCM_DISTANCES, _GLCM_ANGLES, levels=_GLCM_LEVELS, symmetric=True, normed=True)
    return np.concatenate([graycoprops(g, p).mean(axis=1) for p in ("contrast", "homogeneity")])


def marginal(crop: np.ndarray) -> dict[str, float]:
    levels = np.round(np.clip(crop, 0, 1) * 255).astype(np.int64)
    share = float(np.bincount(levels.ravel(), minlength=256).max() / levels.size)
    return {"mode": share, "kurt": _moments(crop.astype(np.float64))[2]}


def crop_features(crop: np.ndarray) -> dict:
    return {
        "pyramid": pyramid_features(crop),
        "spectrum": band_spectrum_db(crop),
        "glcm": glcm_features(crop),
        "marginal": marginal(crop),
    }


def floor_spreads(per_scan_crops: list[list[dict]]) -> dict:
    """Pooled within-scan standard deviation of every normalized feature over the floor crops."""

    def pooled(get):
        devs, n = [], 0
        for crops in per_scan_crops:
            x = np.stack([get(c) for c in crops])
            devs.append(np.sum((x - x.mean(0)) ** 2, axis=0))
            n += len(crops)
        s = np.sqrt(np.sum(devs, axis=0) / max(n - len(per_scan_crops), 1))
        return np.maximum(s, 1e-9)

    out = {fam: pooled(lambda c, fam=fam: c["pyramid"][fam]) for fam in PYRAMID_FAMILIES}
    out["glcm"] = pooled(lambda c: c["glcm"])
    return out


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def crop_distance(a: dict, b: dict, spreads: dict) -> dict[str, float]:
    fam = {f: _rms((a["pyramid"][f] - b["pyramid"][f]) / spreads[f]) for f in PYRAMID_FAMILIES}
    return {
        "pyramid": _rms(list(fam.values())),
        "spectrum": _rms(a["spectrum"] - b["spectrum"]),
        "mode": abs(a["marginal"]["mode"] - b["marginal"]["mode"]),
        "kurt": abs(a["marginal"]["kurt"] - b["marginal"]["kurt"]),
        "glcm": _rms((a["glcm"] - b["glcm"]) / spreads["glcm"]),
        **{f"pyramid.{f}": v for f, v in fam.items()},
    }


def mean_distance(pairs, spreads) -> dict[str, float]:
    ds = [crop_distance(a, b, spreads) for a, b in pairs]
    return {k: float(np.mean([d[k] for d in ds])) for k in ds[0]}


# ------------------------------------------------------------------------------------------ baselines
def heeger_bergen(scan: np.ndarray, *, seed: int) -> np.ndarray:
    """A texture with ``scan``'s Fourier amplitude spectrum, random phase and exactly its value histogram."""
    rng = np.random.default_rng(seed)
    noise = np.fft.fft2(rng.standard_normal(scan.shape))
    phase = noise / np.maximum(np.abs(noise), 1e-30)  # Hermitian: the FFT of a real image
    x = np.real(np.fft.ifft2(np.abs(np.fft.fft2(scan.astype(np.float64))) * phase))
    out = np.empty(scan.size, np.float64)
    out[np.argsort(x.ravel(), kind="stable")] = np.sort(scan.ravel().astype(np.float64))
    return out.reshape(scan.shape)


# -------------------------------------------------------------------------------------------- fits
def _block(x):
    import jax

    return jax.block_until_ready(x)


def run_one_fit(cfg, *, steps: int, reference: str | None, size: int | None = SIZE) -> dict:
    """Fits ``cfg`` for ``steps`` steps at ``size`` (None: the config's fit.size); returns the fitted
    texture's 512² height (the same texture, whatever size it was fitted at), timings and the last loss."""
    from asphaltfit._src.fit.fit_loop import fitted_config
    from asphaltfit._src.fit.step import make_fit
    from asphaltfit._src.texture.pipeline import texture_height

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        fit = make_fit(cfg, size=size, steps=steps, reference=reference)
        t_setup = time.perf_counter() - t0
        state = fit.init()
        t = time.perf_counter()
        state, m = fit.step(state)
        _block(m["loss"])
        t_first = time.perf_counter() - t
        per = []
        for _ in range(steps - 1):
            t = time.perf_counter()
            state, m = fit.step(state)
            _block(m["loss"])
            per.append(time.perf_counter() - t)
        total = time.perf_counter() - t0
        fitted = fitted_config(cfg, fit.decode(state.params))
        height = np.asarray(texture_height(fitted, SIZE), np.float64)
    step_s = statistics.median(per) if per else t_first
    return {
        "height": height,
        "values": {"amplitude": [o.amplitude for o in fitted.octaves], "tone": list(fitted.tone or ())},
        "_fit": fit,  # kept for the interleaved timing, then dropped
        "_state": state,
        "fit_s": total,
        "steps_s": step_s * steps,
        "setup_s": t_setup,
        "first_step_s": t_first,
        "step_ms": step_s * 1e3,
        "steps": steps,
        "fit_size": fit.size,
        "loss": float(m["loss"]),
        "finite": bool(m["finite"]),
    }


def interleaved_step_ms(runs: list[dict], *, rounds: int, steps: int) -> None:
    """Times ``steps`` more steps of every built fit per round, round-robin (the order rotated each round),
    so that a change of machine load falls on all alike; stores the median ms/step as
    ``step_ms_interleaved``. The steps continue from each fit's final state and are discarded."""
    times: list[list[float]] = [[] for _ in runs]
    for r in range(rounds):
        order = list(range(len(runs)))
        order = order[r % len(order) :] + order[: r % len(order)]
        for i in order:
            fit, state = runs[i]["_fit"], runs[i]["_state"]
            t = time.perf_counter()
            for _ in range(steps):
                state, m = fit.step(state)
            _block(m["loss"])
            times[i].append((time.perf_counter() - t) / steps)
    for run_, ts in zip(runs, times, strict=True):
        run_["step_ms_interleaved"] = statistics.median(ts) * 1e3


def with_weights(cfg, weights: tuple):
    t0 = dataclasses.replace(cfg.fit.targets[0], weights=tuple(weights))
    return dataclasses.replace(cfg, fit=dataclasses.replace(cfg.fit, targets=(t0, *cfg.fit.targets[1:])))


# ------------------------------------------------------------------------------------------- output
def _table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _marks(weights) -> dict[str, str]:
    names = {n for n, w in weights if w > 0}
    return {s: "†" if names & set(RELATED[s]) else "" for s in RELATED}


def held_out(scores: dict, weights) -> float | None:
    """RMS over the texture families (:data:`HELD_FAMILIES`) that no statistic in ``weights`` is related to:
    the score a fit with those weights was not optimized for. None when every family is related."""
    marks = _marks(weights)
    fams = [f for f in HELD_FAMILIES if not marks[f]]
    return _rms([scores[f] for f in fams]) if fams else None


def sheet(path: Path, title: str, panels: list[tuple[str, np.ndarray]]) -> None:
    """A row of heights on one [0, 1] grey scale (matplotlib's object API, no pyplot state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.4 * len(panels), 5.9), dpi=100)  # a little over 512 px per panel: no downsampling
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(panels))
    for ax, (name, img) in zip(axes, panels, strict=True):
        ax.imshow(img, cmap="gray", vmin=0.0, vmax=1.0, interpolation="nearest")
        ax.set_title(name, fontsize=10)
        ax.set_axis_off()
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path)


# --------------------------------------------------------------------------------------------- main
def run(
    out: Path,
    *,
    quick: bool = False,
    ablation_scans: tuple[str, ...] = ("asphalt_02",),
    number: str = "",
    configs: tuple[str, ...] = CONFIGS_COMPARED,
    steps: int | None = None,
):
    """Runs the fidelity benchmark, writes fidelity.md/.json/_NN.png into ``out``; returns the Markdown.

    ``configs`` (files in configs/) are each fitted to every scan at their own fit.size; the first one's
    weights are the ones ablated. ``steps`` replaces every config's fit.steps (and ``quick``'s).

    ``number`` prefixes the section titles (``"5. "`` inside ``benchmarks.run``).
    """
    import jax

    from asphaltfit._src.config.document import load_config
    from asphaltfit._src.io.images import read_image, resample
    from asphaltfit._src.texture.pipeline import texture_height

    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    load_start = load()
    missing = [str(SCANS_DIR / p) for p, _ in SCANS.values() if not (SCANS_DIR / p).exists()]
    if missing:
        text = f"### {number}Fidelity\n\nskipped: scans not found: {', '.join(missing)} (set ASPHALTFIT_SCANS)\n"
        (out / "fidelity.md").write_text(text)
        return text

    seed_cfg = load_config(CONFIGS / "seed.toml")
    cfgs = {name: load_config(CONFIGS / name) for name in configs}
    first = configs[0]
    cfg = cfgs[first]
    steps_of = {n: steps or (QUICK_STEPS if quick else c.fit.steps) for n, c in cfgs.items()}
    steps = steps_of[first]
    weights = tuple(cfg.fit.targets[0].weights)
    groups = [n for n, _ in weights]
    ablate = [g for g in groups if not quick or g in QUICK_ABLATIONS]
    if quick and not ablate:
        ablate = groups[:2]

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fixed = {"seed.toml": np.asarray(texture_height(seed_cfg, SIZE), np.float64)}
        for n, c in cfgs.items():
            fixed[f"{n} unfitted"] = np.asarray(texture_height(c, SIZE), np.float64)

    # a 2-step warm-up fit absorbs the process's one-time costs (backend start, eager-op compiles), so the
    # first timed fit is not charged for them and every timed fit compiles its own step alike
    print("[fidelity] warm-up fit (2 steps, untimed)", file=sys.stderr)
    run_one_fit(cfg, steps=2, reference=None, size=None)
    scans, fits, ablations = {}, {}, {}
    for i, (name, (rel, fingerprint)) in enumerate(SCANS.items()):
        scan = resample(read_image(SCANS_DIR / rel, kind="height"), SIZE).astype(np.float64)
        reference = None if fingerprint is None else str(fingerprint)
        scans[name] = {"scan": scan, "hb": heeger_bergen(scan, seed=HB_SEED + i)}
        for n, c in cfgs.items():
            print(f"[fidelity] fitting {n} to {name} ({steps_of[n]} steps at {c.fit.size}²)", file=sys.stderr)
            fits[(n, name)] = run_one_fit(c, steps=steps_of[n], reference=reference, size=None)
            print(f"[fidelity]   {fits[(n, name)]['fit_s']:.0f}s", file=sys.stderr)
        if name in ablation_scans:
            for g in ablate:
                print(f"[fidelity] fitting {first} to {name} without {g}", file=sys.stderr)
                w = tuple((n, v) for n, v in weights if n != g)
                ablations[(name, g)] = run_one_fit(with_weights(cfg, w), steps=steps, reference=reference, size=None)

    built = list(fits.values()) + list(ablations.values())
    print(f"[fidelity] interleaved step timing of {len(built)} fits", file=sys.stderr)
    interleaved_step_ms(built, rounds=3 if quick else 5, steps=5 if quick else 10)
    for fr in built:
        del fr["_fit"], fr["_state"]

    # features: the floor crops first (they set the normalization), then every candidate's quadrants
    scan_feats = {name: [crop_features(q) for q in quadrants(s["scan"])] for name, s in scans.items()}
    spreads = floor_spreads(list(scan_feats.values()))
    cache: dict[str, list[dict]] = {}  # candidate key -> its quadrants' features

    def score(key, img, name):
        if key not in cache:
            cache[key] = [crop_features(q) for q in quadrants(img)]
        return mean_distance([(a, b) for a in cache[key] for b in scan_feats[name]], spreads)

    def floor(name):
        f = scan_feats[name]
        return mean_distance([(f[i], f[j]) for i in range(len(f)) for j in range(i + 1, len(f))], spreads)

    results = {}
    for name in SCANS:
        cands = {"seed.toml": (fixed["seed.toml"], None)}
        for n in cfgs:
            cands[f"{n} unfitted"] = (fixed[f"{n} unfitted"], None)
            cands[f"{n} fitted"] = (fits[(n, name)]["height"], fits[(n, name)])
        cands["Heeger-Bergen"] = (scans[name]["hb"], None)
        key = {c: c if c in fixed else f"{name}/{c}" for c in cands}  # seed and unfitted: one image for all scans
        rows = {c: {"scores": score(key[c], img, name), "fit": _fit_json(fr)} for c, (img, fr) in cands.items()}
        others = [o for o in SCANS if o != name]
        for o in others:  # another road, for scale: a real asphalt that is not this one
            rows[f"the other scan ({o})"] = {"scores": score(f"scan/{o}", scans[o]["scan"], name), "fit": None}
        rows["floor (scan quadrant vs quadrant)"] = {"scores": floor(name), "fit": None}
        values = {c: _whole_values(img, scans[name]["scan"]) for c, (img, _) in cands.items()}
        values["scan"] = _whole_values(scans[name]["scan"], scans[name]["scan"])
        results[name] = {"rows": rows, "values": values}
    abl = {}
    for (name, g), fr in ablations.items():
        abl.setdefault(name, {})[g] = {"scores": score(f"{name}/-{g}", fr["height"], name), "fit": _fit_json(fr)}

    for name in SCANS:
        s = scans[name]
        sc = results[name]["rows"]
        sheet(
            out / f"fidelity_{name.split('_')[-1]}.png",
            f"{name} at {SIZE}² (one [0, 1] grey scale); pyramid distance, floor "
            f"{sc['floor (scan quadrant vs quadrant)']['scores']['pyramid']:.2f}",
            [(f"scan ({name}, area-resampled)", s["scan"])]
            + [(f"{n} fitted ({sc[f'{n} fitted']['scores']['pyramid']:.2f})", fits[(n, name)]["height"]) for n in cfgs]
            + [
                (f"Heeger-Bergen ({sc['Heeger-Bergen']['scores']['pyramid']:.2f})", s["hb"]),
                (f"seed.toml ({sc['seed.toml']['scores']['pyramid']:.2f})", fixed["seed.toml"]),
            ],
        )

    seconds = time.perf_counter() - t_start
    meta = {
        "quick": quick,
        "steps": steps,
        "size": SIZE,
        "crop": CROP,
        "weights": dict(weights),
        "configs": {
            n: {"steps": steps_of[n], "fit_size": c.fit.size, "weights": dict(c.fit.targets[0].weights)}
            for n, c in cfgs.items()
        },
        "ablated": ablate,
        "ablation_scans": list(ablation_scans),
        "jax": jax.__version__,
        "platform": jax.devices()[0].platform,
        "load_start": load_start,
        "load_end": load(),
        "seconds": seconds,
        "hb_seed": HB_SEED,
    }
    md = _markdown(meta, results, abl, weights, number)
    (out / "fidelity.md").write_text(md)
    spreads_json = {k: v.tolist() for k, v in spreads.items()}
    (out / "fidelity.json").write_text(
        json.dumps({"meta": meta, "scans": results, "ablations": abl, "floor_spreads": spreads_json}, indent=1)
    )
    return md


def _fit_json(fr):
    return None if fr is None else {k: v for k, v in fr.items() if k not in ("height", "_fit", "_state")}


#: circular shifts (rows, columns) of a 512² image over which the whole-image Hann spectrum is averaged
_SHIFTS = ((0, 0), (128, 0), (0, 256), (256, 384), (384, 128))


def _hann_512(img: np.ndarray) -> np.ndarray:
    """Hann-windowed octave-band power (dB) of the whole image, all bands, averaged over :data:`_SHIFTS`:
    one window's lowest bands swing by several dB with where the window falls on the scan."""
    return np.mean([band_spectrum_db(np.roll(img, sh, axis=(0, 1))) for sh in _SHIFTS], axis=0)


def _whole_values(img: np.ndarray, scan: np.ndarray) -> dict[str, float]:
    v = marginal(img)
    return {
        "mode": v["mode"],
        "kurt": v["kurt"],
        "min": float(img.min()),
        "max": float(img.max()),
        "hann_db": _rms(_hann_512(img) - _hann_512(scan)),  # RMS dB over all bands, against the scan
    }


def _markdown(meta, results, abl, weights, number) -> str:
    floor_key = "floor (scan quadrant vs quadrant)"
    cfg_meta = meta["configs"]
    header = ["scan", "candidate"] + [SCORE_LABELS[s] for s in SCORES]
    header += ["pyramid × floor", "fit s (all)", "steps s (excl. compile)", "ms/step (interleaved)"]
    rows = []
    for name, res in results.items():
        fl = res["rows"][floor_key]["scores"]["pyramid"]
        for cand, r in res["rows"].items():
            sc, fit = r["scores"], r["fit"]
            cn = cand.removesuffix(" fitted")
            marks = _marks(tuple(cfg_meta[cn]["weights"].items())) if cn in cfg_meta and cand.endswith("fitted") else {}
            rows.append(
                [name, cand]
                + [f"{fmt(sc[s])}{marks.get(s, '')}" for s in SCORES]
                + [sc["pyramid"] / fl]
                + ([None] * 3 if fit is None else [fit["fit_s"], fit["steps_s"], fit["step_ms_interleaved"]])
            )
    opts = "; ".join(
        f"**{n}** ({c['steps']} steps at {c['fit_size']}²): " + ", ".join(f"{k} {w:g}" for k, w in c["weights"].items())
        for n, c in cfg_meta.items()
    )
    parts = [
        f"### {number}Fidelity to the scans: held-out scores{' (--quick)' if meta['quick'] else ''}",
        "",
        f"_{meta['load_start']} at start; {meta['load_end']} at end; jax {meta['jax']} on {meta['platform']};"
        f" {meta['seconds']:.0f} s in all_",
        "",
        f"The fits optimized (adam): {opts}. asphalt_02 is fitted to each config's own fingerprint,"
        " asphalt_04 to references/asphalt_04_height.json; seed.toml and the unfitted configs are the same"
        " images for both scans; every texture is scored at 512², whatever size it was fitted at. Scores: mean"
        " over the 16 pairs of 256² quadrants (candidate × scan); floor: the 6 pairs of distinct scan quadrants."
        " Lower is closer; at the floor is as close as another piece of the same road. † on a fitted row: that"
        " score is a close relative of a statistic its fit optimized (not held out).",
        "",
    ]
    held_rows = []
    for cn, c in cfg_meta.items():
        w = tuple(c["weights"].items())
        marks = _marks(w)
        fams = [f for f in HELD_FAMILIES if not marks[f]]
        for name, res in results.items():
            r = res["rows"]
            held_rows.append(
                [cn, ", ".join(f.removeprefix("pyramid.") for f in fams) or "none", name]
                + [held_out(r[k]["scores"], w) for k in (f"{cn} fitted", "Heeger-Bergen", "seed.toml", floor_key)]
            )
    parts += [
        "#### Held out: the texture families each fit did not optimize",
        "",
        "RMS of the floor-normalized families (pyrtools steerable-pyramid families and GLCM) that no statistic"
        " in that config's loss is related to (`RELATED`); Heeger-Bergen, seed and the floor scored on the same"
        " families. Lower is closer; the fit beats Heeger-Bergen where its number is the smaller.",
        "",
        _table(["config", "held-out families", "scan", "fitted", "Heeger-Bergen", "seed.toml", "floor"], held_rows),
        "#### All scores",
        "",
        _table(header, rows),
    ]
    fam_rows = []
    for name, res in results.items():
        for cand, r in res["rows"].items():
            fam_rows.append([name, cand] + [r["scores"][f"pyramid.{f}"] for f in PYRAMID_FAMILIES])
    parts += [
        "#### Steerable-pyramid families (RMS of floor-normalized differences; compare the floor row)",
        "",
        "var_db overlaps the band spectrum; skew_kurt is near pyramid_skew/pyramid_kurt, mag_autocorr near"
        " ps_magnitude_autocorr, cross_orient near ps_cross_orientation (asphaltfit statistics a config may weight).",
        "",
        _table(["scan", "candidate", *PYRAMID_FAMILIES], fam_rows),
    ]
    val_rows = []
    for name, res in results.items():
        for cand, v in res["values"].items():
            val_rows.append([name, cand, v["mode"], v["kurt"], v["min"], v["max"], v["hann_db"]])
    parts += [
        "#### Marginal values and spectrum of the whole 512² images",
        "",
        "Hann dB: RMS over all octave bands (the lowest included) of the Hann-windowed whole-image band power"
        " minus the scan's, each averaged over 5 circular shifts of the window.",
        "",
        _table(["scan", "image", "mode share", "kurtosis", "min", "max", "Hann dB vs scan"], val_rows),
    ]
    first = next(iter(cfg_meta))
    marks = _marks(weights)
    for name, groups in abl.items():
        default = results[name]["rows"][f"{first} fitted"]
        fl = results[name]["rows"][floor_key]["scores"]
        arows = []
        for label, res in [("all (default)", default)] + [(f"without {g}", v) for g, v in groups.items()]:
            fit = res["fit"]
            arows.append([label, fit["fit_s"], fit["steps_s"], fit["step_ms_interleaved"], fit["loss"]])
            arows[-1] += [res["scores"][s] for s in SCORES]
        arows.append(["floor", None, None, None, None] + [fl[s] for s in SCORES])
        parts += [
            f"#### What each statistic group costs and buys ({first}, {name}, {meta['steps']} steps)",
            "",
            "The default weights minus one group at a time; fit s includes setup and compile, steps s is the"
            " median step × steps, both measured one fit after another; ms/step (interleaved) times every fit's"
            " step round-robin after all fits, so load changes fall on all alike: compare costs with it. The"
            " final loss sums only that fit's own terms (not comparable across rows). † marks a score near an"
            " optimized statistic in the default fit; without that group it is held out too.",
            "",
            _table(
                ["fit", "fit s (all)", "steps s", "ms/step (interleaved)", "final loss (its own terms)"]
                + [SCORE_LABELS[s] + marks[s] for s in SCORES],
                arows,
            ),
        ]
    parts.append(
        "Images: fidelity_02.png, fidelity_04.png (scan | each config fitted | Heeger-Bergen | seed, one [0, 1]"
        " grey scale)."
    )
    return "\n".join(parts) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.fidelity", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/bench")
    p.add_argument("--quick", action="store_true", help=f"{QUICK_STEPS} fit steps, two ablations (a few minutes)")
    p.add_argument(
        "--ablate",
        default="asphalt_02",
        help="comma-separated scans to run the one-group-out ablations on (default asphalt_02; '' for none)",
    )
    p.add_argument("--steps", type=int, help="fit steps for every config (default: each config's fit.steps)")
    p.add_argument(
        "--configs",
        default=",".join(CONFIGS_COMPARED),
        help="comma-separated configs in configs/ to fit and score (the first is ablated)",
    )
    a = p.parse_args(argv)
    configs = tuple(c for c in a.configs.split(",") if c)
    missing = [c for c in configs if not (CONFIGS / c).exists()]
    if missing or not configs:
        p.error(f"--configs: not in {CONFIGS}: {missing or 'none given'}")
    scans = tuple(s for s in a.ablate.split(",") if s)
    unknown = [s for s in scans if s not in SCANS]
    if unknown:
        p.error(f"--ablate: unknown scans {unknown}; choose from {list(SCANS)}")
    if a.steps is not None and a.steps < 1:
        p.error(f"--steps: expected a positive integer, got {a.steps}")
    text = run(Path(a.out), quick=a.quick, ablation_scans=scans, configs=configs, steps=a.steps)
    print(text)
    print(f"wrote {Path(a.out) / 'fidelity.md'}, fidelity.json, fidelity_02.png, fidelity_04.png", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
