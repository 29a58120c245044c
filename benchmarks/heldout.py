"""The held-out report: the current default fits, run through the command line as a user would, on real
scans and photos the project never ships and never tunes on (benchmarks/heldout.toml, HELDOUT.md),
scored by the independent judge (benchmarks/judge.py) against Heeger-Bergen and the quadrant floor.

Run ``python -m benchmarks.heldout --out out/heldout [--steps N] [--size N]``. For every held-out height
scan and the two shipped scans (asphalt_02, asphalt_04 from ``$ASPHALTFIT_SCANS``, else
``$ASPHALTFIT_REFERENCES``, else /work/shared/references):

1. ``asphaltfit fit configs/structured.toml --reference SCAN --kind height --out DIR`` (``--fit-cmd``);
2. ``asphaltfit export DIR/fitted.toml --out DIR/export --size <the scan's size>`` (``--export-cmd``);
3. the judge: the export's ``height.png`` vs the scan, Heeger-Bergen of the scan vs the scan, and the
   floor (the scan's quadrants against each other).

For every held-out photo: ``asphaltfit fit configs/photo.toml --reference PHOTO --kind photo``, then
the same export; the fit's ``photo.png`` (its photo render, at the fit's size) is judged against the photo
resampled to that size (colour, and pyramid and shape on luminance) with Heeger-Bergen per channel as the
baseline; where the set has a normal map, the exported ``normal.png`` (at the photo's size) is compared
with it (tilt), and where it has a height scan, the exported ``height.png`` with that (shape).

Fine-detail correlation (judge.fine_correlation) is reported between every two height fits and every two
photo fits: two fits of different references should not be the same pattern.

Writes ``heldout.md`` (the tables), ``heldout.json`` (every number), ``heldout_heights.png`` and
``heldout_photos.png`` (each row: reference | fit | Heeger-Bergen at 512², then 1:1 crops of the same;
each panel stretched to its own 1-99 % range, since the judge is amplitude-free). Images are read from
``$ASPHALTFIT_HELDOUT`` (default /work/heldout); missing files are skipped, saying so, and a missing
folder skips the whole held-out part. Fit times are wall seconds of the command (process start,
compile and fit), one command after another on a machine shared with others: compare them only within
one run.

``--fit-cmd`` and ``--export-cmd`` are templates (``str.format``) with ``{python}`` (this interpreter),
``{config}``, ``{reference}``, ``{kind}`` (height or photo), ``{out}`` (the fit's folder), ``{size}``
(the reference's side, export only) and ``{extra}`` (``--steps N --size N`` when given); an empty
``--export-cmd`` skips the export, and the judge then reads ``{out}/export/`` or ``{out}/`` as found.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from benchmarks import judge as J
from benchmarks.fidelity import heeger_bergen
from benchmarks.run import fmt, load

ROOT = Path(__file__).resolve().parents[1]
MANIFEST = Path(__file__).with_name("heldout.toml")
HELDOUT_DIR = Path(os.environ.get("ASPHALTFIT_HELDOUT", "/work/heldout"))
SCANS_DIR = Path(
    os.environ.get("ASPHALTFIT_SCANS") or os.environ.get("ASPHALTFIT_REFERENCES") or "/work/shared/references"
)
SHIPPED = {
    "asphalt_02 (shipped)": "polyhaven_asphalt_02/asphalt_02_disp_1k.jpg",
    "asphalt_04 (shipped)": "polyhaven_asphalt_04/asphalt_04_disp_1k.jpg",
}
HEIGHT_CONFIG = ROOT / "configs" / "structured.toml"
PHOTO_CONFIG = ROOT / "configs" / "photo.toml"
FIT_CMD = "{python} -m asphaltfit fit {config} --reference {reference} --kind {kind} --out {out} --quiet {extra}"
EXPORT_CMD = "{python} -m asphaltfit export {out}/fitted.toml --out {out}/export --size {size} --quiet"
HB_SEED = 1995
SHEET_SIZE = 512
CROP = 256


# ------------------------------------------------------------------------------------------ the set
def manifest() -> list[dict]:
    """The entries of benchmarks/heldout.toml."""
    with open(MANIFEST, "rb") as f:
        return tomllib.load(f)["file"]


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def locate(entries: list[dict], notes: list[str]) -> dict[tuple[str, str], Path]:
    """(set, kind) -> path of each held-out file present with its recorded sha256; notes say what is not."""
    found = {}
    for e in entries:
        p = HELDOUT_DIR / e["set"] / e["file"]
        if not p.exists():
            notes.append(f"skipped {e['set']}/{e['file']}: not found under {HELDOUT_DIR}")
        elif sha256(p) != e["sha256"]:
            notes.append(f"skipped {e['set']}/{e['file']}: sha256 differs from heldout.toml")
        else:
            found[(e["set"], e["kind"])] = p
    return found


# ------------------------------------------------------------------------------------------- running
def run_cmd(template: str, timeout: float, **fields) -> tuple[float, str]:
    """Runs one command from ``template``; returns (wall seconds, its last output lines). Raises on failure."""
    cmd = shlex.split(template.format(python=shlex.quote(sys.executable), **fields))
    t = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    dt = time.perf_counter() - t
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stderr[-2000:]}")
    return dt, "\n".join((r.stdout + r.stderr).strip().splitlines()[-3:])


def fit_and_export(args, name: str, config: Path, reference: Path, kind: str, size: int) -> dict:
    """Fits and exports one reference through the command line; returns folder, times and what was said."""
    out = Path(args.out) / "fits" / f"{name.split(' ')[0]}_{kind}"
    if out.exists():  # a fresh fit every run (a checkpoint of another config or step count is refused)
        shutil.rmtree(out)
    out.mkdir(parents=True)
    extra = (f"--steps {args.steps} " if args.steps else "") + (f"--size {args.size}" if args.size else "")
    print(f"[heldout] fitting {name} ({kind})", file=sys.stderr)
    fit_s, said = run_cmd(
        args.fit_cmd, args.timeout, config=config, reference=reference, kind=kind, out=out, extra=extra, size=size
    )
    export_s = None
    if args.export_cmd:
        export_s, _ = run_cmd(
            args.export_cmd,
            args.timeout,
            config=config,
            reference=reference,
            kind=kind,
            out=out,
            extra=extra,
            size=size,
        )
    print(f"[heldout]   fit {fit_s:.0f} s, export {export_s or 0:.0f} s", file=sys.stderr)
    return {"dir": out, "fit_s": fit_s, "export_s": export_s, "said": said}


def _find(out: Path, name: str) -> Path:
    for p in (out / "export" / name, out / name):
        if p.exists():
            return p
    raise FileNotFoundError(f"{name} in neither {out / 'export'} nor {out}")


def _to_size(img: np.ndarray, n: int) -> np.ndarray:
    return img if img.shape[0] == n else J.area_resample(img, n)


# ------------------------------------------------------------------------------------------- heights
def height_section(args, refs: dict[str, Path], notes: list[str]) -> dict:
    """Fits, exports and judges every height scan; returns rows, values and the images for the sheet."""
    scans = {n: J.load_height(p) for n, p in refs.items()}
    feats = {n: J.pyramid_features_of(J.area_resample(s, 512)) for n, s in scans.items()}
    spreads = J.pyramid_spreads(list(feats.values()))
    res, images, heights = {}, {}, {}
    for i, (name, scan) in enumerate(scans.items()):
        try:
            run = fit_and_export(args, name, Path(args.height_config), refs[name], "height", scan.shape[0])
            fit = _to_size(J.load_height(_find(run["dir"], "height.png")), scan.shape[0])
        except Exception as e:  # noqa: BLE001 - one failing candidate must not hide the others
            notes.append(f"{name}: the candidate failed: {e}")
            continue
        hb = heeger_bergen(scan, seed=HB_SEED + i)
        cache = {"pyr": feats[name]}
        cache["shape_q"] = J.quadrant_shape_stats(scan)
        cache["shape"] = J.shape_stats(scan)
        res[name] = {
            "reference": str(refs[name]),
            "size": scan.shape[0],
            "fit_s": run["fit_s"],
            "export_s": run["export_s"],
            "fit_said": run["said"],
            "fit": J.judge_height(fit, scan, spreads=spreads, scan_cache=cache),
            "hb": J.judge_height(hb, scan, spreads=spreads, scan_cache=cache),
            "floor": J.floor_height(scan, spreads=spreads, scan_cache=cache),
        }
        images[name] = (scan, fit, hb)
        heights[name] = fit
    return {"results": res, "images": images, "fits": heights}


# -------------------------------------------------------------------------------------------- photos
def photo_section(args, found: dict, notes: list[str]) -> dict:
    """Fits, exports and judges every held-out photo (module docstring)."""
    sets = sorted({s for s, k in found if k == "photo"})
    photos = {s: J.load_rgb(found[(s, "photo")]) for s in sets}
    res, images, fits = {}, {}, {}
    prepared = {}
    for s, ph in photos.items():
        prepared[s] = J.area_resample(ph, 512)
    lum_feats = {s: J.pyramid_features_of(J.luminance(p)) for s, p in prepared.items()}
    spreads = J.pyramid_spreads(list(lum_feats.values())) if lum_feats else None
    for i, s in enumerate(sets):
        ph = photos[s]
        try:
            run = fit_and_export(args, s, Path(args.photo_config), found[(s, "photo")], "photo", ph.shape[0])
            cand_full = J.load_rgb(_find(run["dir"], "photo.png"))
        except Exception as e:  # noqa: BLE001
            notes.append(f"{s} (photo): the candidate failed: {e}")
            continue
        n = cand_full.shape[0]
        ref = J.area_resample(ph, n)
        cand = cand_full
        hb = J.heeger_bergen_rgb(ref, seed=HB_SEED + 100 + i)
        ref512 = J.area_resample(ref, 512)
        scan_cache = {
            "pyr": lum_feats[s] if n == 512 else J.pyramid_features_of(J.luminance(ref512)),
            "shape_q": J.quadrant_shape_stats(J.luminance(ref)),
            "colour_q": [J.colour_stats(q) for q in _quadrants_rgb(ref)],
        }

        def score(img, scan_cache=scan_cache, n=n):
            lum = J.luminance(img)
            cq = J.quadrant_shape_stats(lum)
            col = [J.colour_stats(q) for q in _quadrants_rgb(img)]
            return {
                **J.pyramid_scores(J.pyramid_features_of(J.area_resample(lum, 512)), scan_cache["pyr"], spreads),
                **J.quadrant_shape_scores(cq, scan_cache["shape_q"]),
                "colour": float(np.mean([J.colour_distance(a, b) for a in col for b in scan_cache["colour_q"]])),
                "colour_stats": J.colour_stats(img),
            }

        cq = scan_cache["colour_q"]
        floor = {
            **J.pyramid_floor(scan_cache["pyr"], spreads),
            **J.quadrant_shape_floor(scan_cache["shape_q"]),
            "colour": float(np.mean([J.colour_distance(cq[a], cq[b]) for a in range(4) for b in range(a + 1, 4)])),
        }
        row = {
            "reference": str(found[(s, "photo")]),
            "size": ph.shape[0],
            "judged_at": n,
            "fit_s": run["fit_s"],
            "export_s": run["export_s"],
            "fit_said": run["said"],
            "fit": score(cand),
            "hb": score(hb),
            "floor": floor,
            "photo_colour_stats": J.colour_stats(ref),
        }
        if (s, "normal") in found:
            try:
                nm = J.load_rgb(_find(run["dir"], "normal.png"))
                scan_nm = J.load_rgb(found[(s, "normal")])
                row["tilt"] = J.tilt_compare(_to_size(nm, scan_nm.shape[0]), scan_nm)
            except FileNotFoundError as e:
                notes.append(f"{s}: no normal map to compare: {e}")
        if (s, "height") in found:
            try:
                hgt = J.load_height(_find(run["dir"], "height.png"))
                scan_h = J.load_height(found[(s, "height")])
                hq = J.quadrant_shape_stats(_to_size(hgt, scan_h.shape[0]))
                row["height_vs_scan"] = J.quadrant_shape_scores(hq, J.quadrant_shape_stats(scan_h))
                row["height_vs_scan_floor"] = J.quadrant_shape_floor(J.quadrant_shape_stats(scan_h))
            except FileNotFoundError as e:
                notes.append(f"{s}: no height to compare: {e}")
        res[s] = row
        images[s] = (ref, cand, hb)
        fits[s] = cand
    return {"results": res, "images": images, "fits": fits}


def _quadrants_rgb(img: np.ndarray) -> list[np.ndarray]:
    h, w = img.shape[:2]
    return [img[r : r + h // 2, c : c + w // 2] for r in (0, h // 2) for c in (0, w // 2)]


def correlations(fits: dict[str, np.ndarray]) -> dict[str, float]:
    """Fine-detail correlation of every two fits ("a vs b")."""
    names = list(fits)
    return {
        f"{a} vs {b}": J.fine_correlation(fits[a], fits[b])
        for i, a in enumerate(names)
        for b in names[i + 1 :]
    }


# ------------------------------------------------------------------------------------------- output
def _stretch(img: np.ndarray) -> np.ndarray:
    lo, hi = np.percentile(img, [1, 99])
    return np.clip((img - lo) / max(hi - lo, 1e-9), 0, 1)


def sheet(path: Path, title: str, rows: dict[str, tuple], labels: tuple[str, str, str], crop_label: str) -> None:
    """Rows of reference | fit | HB at 512², then their top-left ``CROP``² crops at the size judged (1:1 for
    heights: the scan's own size; for photos the fit's size), with matplotlib's object API."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not rows:
        return
    fig = Figure(figsize=(6 * 3.0, 0.6 + 3.2 * len(rows)), dpi=110)
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(rows), 6, squeeze=False)
    for r, (name, imgs) in enumerate(rows.items()):
        for c, (label, img) in enumerate(zip(labels, imgs, strict=True)):
            small = J.area_resample(img, SHEET_SIZE)
            crop = img[:CROP, :CROP]
            for k, (im, what) in enumerate(((small, f"{SHEET_SIZE}²"), (crop, crop_label))):
                ax = axes[r, c + 3 * k]
                disp = _stretch(im) if im.ndim == 2 else np.clip(im, 0, 1)
                ax.imshow(disp, cmap="gray" if im.ndim == 2 else None, vmin=0, vmax=1, interpolation="nearest")
                ax.set_title(f"{name}: {label} ({what})", fontsize=7)
                ax.set_axis_off()
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.25 / (0.6 + 3.2 * len(rows))))
    fig.savefig(path)


def _ratio(a, b):
    return None if a is None or b is None or not b or not np.isfinite(a) or not np.isfinite(b) else a / b


def _table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(fmt(v) if not isinstance(v, str) else v for v in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def markdown(meta: dict, heights: dict, photos: dict, corr: dict, notes: list[str]) -> str:
    parts = [
        "## Held-out report",
        "",
        f"_{meta['load_start']} at start; {meta['load_end']} at end; {meta['seconds']:.0f} s in all;"
        f" fit command: `{meta['fit_cmd']}`; export: `{meta['export_cmd']}`_",
        "",
    ]
    hr = heights
    if hr:
        rows = []
        for name, r in hr.items():
            for cand in ("fit", "hb", "floor"):
                sc = r[cand]
                rows.append(
                    [name, {"fit": "fit", "hb": "Heeger-Bergen", "floor": "floor"}[cand]]
                    + [sc.get(k) for k in ("pyramid", "shape", "shape_cc", "shape_ws")]
                    + [_ratio(sc.get(k), r["floor"].get(k)) for k in ("pyramid", "shape")]
                    + [sc.get(f"band {b}") for b in J.FINE_BANDS]
                    + ([r["fit_s"], r["export_s"]] if cand == "fit" else [None, None])
                )
        parts += [
            "### Height scans: the default fit (structured.toml) vs Heeger-Bergen vs the floor",
            "",
            "pyramid: steerable-pyramid families at 512² (floor-normalized spreads; ~1.4 = another piece of"
            " the same road); shape: RMS ln-ratio of the shape statistics at 1:1 (cc: components, ws:"
            " watershed); both on quadrants (16 pairs; the floor 6 pairs of scan quadrants). Lower is closer."
            " dB: the export at the scan's size minus the scan in the finest Hann octave bands (cycles/px)."
            " Times: wall seconds of the fit and export commands.",
            "",
            _table(
                ["scan", "candidate", "pyramid", "shape", "shape cc", "shape ws", "pyramid ÷ floor", "shape ÷ floor"]
                + [f"dB {b}" for b in J.FINE_BANDS]
                + ["fit s", "export s"],
                rows,
            ),
        ]
        vrows = []
        for name, r in hr.items():
            for who, st in (("scan", r["fit"]["scan_stats"]), ("fit", r["fit"]["stats"]), ("HB", r["hb"]["stats"])):
                vrows.append([name, who] + [st[k] for k in J.SHAPE_KEYS])
        parts += [
            "#### Shape statistics of the whole images at 1:1 (judge.py docstring)",
            "",
            _table(["scan", "image"] + [k.replace("_", " ") for k in J.SHAPE_KEYS], vrows),
        ]
    pr = photos
    if pr:
        rows = []
        for name, r in pr.items():
            for cand in ("fit", "hb", "floor"):
                sc = r[cand]
                t = r.get("tilt", {}) if cand == "fit" else {}
                rows.append(
                    [name, {"fit": "fit (photo.png)", "hb": "Heeger-Bergen", "floor": "floor"}[cand]]
                    + [sc.get(k) for k in ("colour", "pyramid", "shape")]
                    + [t.get("tilt_w1_deg"), t.get("tilt_ratio")]
                    + ([r["fit_s"], r["export_s"]] if cand == "fit" else [None, None])
                )
        parts += [
            "### Photos: the default photo fit (photo.toml) vs Heeger-Bergen (per channel) vs the floor",
            "",
            "colour: RMS of the colour features' differences (8-bit levels; NOT held out from photo.toml, whose"
            " loss fits channel and chroma quantiles: read it as a check, and the pyramid and shape on"
            " luminance as the held-out scores); all at the fit's size on quadrants. tilt: the exported normal map"
            " (at the photo's size) against"
            " the set's own normal map: Wasserstein-1 (degrees) and the ratio of mean tilts (1 = same).",
            "",
            _table(
                ["photo", "candidate", "colour", "pyramid (lum)", "shape (lum)", "tilt W1°", "tilt ratio"]
                + ["fit s", "export s"],
                rows,
            ),
        ]
        crows = []
        for name, r in pr.items():
            for who, st in (("photo", r["photo_colour_stats"]), ("fit", r["fit"]["colour_stats"])):
                crows.append([name, who] + [st[k] for k in ("mean_R", "mean_G", "mean_B", "std_R", "chroma_RG",
                                                             "chroma_BG", "lowpass_std_G")])
        parts += [
            "#### Colour of the whole images (8-bit levels)",
            "",
            _table(["photo", "image", "mean R", "mean G", "mean B", "std R", "chroma R-G", "chroma B-G",
                    "low-pass std G"], crows),
        ]
        xrows = [
            [name, r["height_vs_scan"]["shape"], r["height_vs_scan_floor"]["shape"]]
            for name, r in pr.items()
            if "height_vs_scan" in r
        ]
        if xrows:
            parts += [
                "#### Cross-domain: the photo fit's exported height against the set's own height scan (shape)",
                "",
                _table(["set", "shape (fit height vs scan)", "floor"], xrows),
            ]
    if corr:
        crow = [[k.replace(" | ", " vs "), v] for k, v in corr.items()]  # (older JSON used " | ")
        parts += [
            "### Fine-detail correlation between fits (high-pass sigma 2 px, same pixels; 1 = the same pattern)",
            "",
            _table(["fits", "correlation"], crow),
        ]
    if notes:
        parts += ["### Notes", ""] + [f"- {n}" for n in notes] + [""]
    if hr or pr:
        parts.append(
            "Images: heldout_heights.png, heldout_photos.png (reference | fit | Heeger-Bergen, 512² and crops)."
        )
    return "\n".join(parts) + "\n"


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, float | np.floating):
        return None if not np.isfinite(x) else float(x)
    return x


# --------------------------------------------------------------------------------------------- main
def run(args) -> str:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    load_start = load()
    notes: list[str] = []
    if not HELDOUT_DIR.is_dir():
        notes.append(f"held-out folder {HELDOUT_DIR} not found (set ASPHALTFIT_HELDOUT): held-out files skipped")
        found = {}
    else:
        found = locate(manifest(), notes)
    only = set(args.only.split(",")) if args.only else None
    refs = {}
    for name, rel in SHIPPED.items():
        if (SCANS_DIR / rel).exists():
            refs[name] = SCANS_DIR / rel
        else:
            notes.append(f"skipped {name}: {SCANS_DIR / rel} not found (set ASPHALTFIT_SCANS)")
    for (s, k), p in sorted(found.items()):
        if k == "height":
            refs[s] = p
    if only:
        refs = {n: p for n, p in refs.items() if n.split(" ")[0] in only or n in only}
        found = {(s, k): p for (s, k), p in found.items() if s in only}
    heights = height_section(args, refs, notes) if refs and not args.no_heights else {"results": {}, "images": {}}
    photos = (
        photo_section(args, found, notes) if not args.no_photos else {"results": {}, "images": {}, "fits": {}}
    )
    corr = {}
    corr.update(correlations(heights.get("fits", {})))
    corr.update(correlations(photos.get("fits", {})))
    sheet(out / "heldout_heights.png", "height scans: scan | fit | Heeger-Bergen (each panel stretched 1-99 %)",
          heights["images"], ("scan", "fit", "HB"), f"1:1 crop {CROP}²")
    sheet(out / "heldout_photos.png", "photos: photo | fit photo.png | Heeger-Bergen (sRGB as coded)",
          photos["images"], ("photo", "fit", "HB"), f"crop {CROP}² at the fit's size")
    meta = {
        "load_start": load_start,
        "load_end": load(),
        "seconds": time.perf_counter() - t0,
        "fit_cmd": args.fit_cmd,
        "export_cmd": args.export_cmd,
        "steps": args.steps,
        "size": args.size,
        "height_config": str(args.height_config),
        "photo_config": str(args.photo_config),
        "heldout_dir": str(HELDOUT_DIR),
        "scans_dir": str(SCANS_DIR),
    }
    md = markdown(meta, heights["results"], photos["results"], corr, notes)
    (out / "heldout.md").write_text(md)
    (out / "heldout.json").write_text(
        json.dumps(
            _jsonable({"meta": meta, "heights": heights["results"], "photos": photos["results"],
                       "fine_correlation": corr, "notes": notes}),
            indent=1,
        )
    )
    return md


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.heldout", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/heldout")
    p.add_argument("--steps", type=int, help="fit steps (default: each config's fit.steps)")
    p.add_argument("--size", type=int, help="fitting resolution (default: each config's fit.size)")
    p.add_argument("--fit-cmd", default=FIT_CMD, help=f"fit command template (default: {FIT_CMD!r})")
    p.add_argument(
        "--export-cmd", default=EXPORT_CMD, help=f"export command template ('' skips; default {EXPORT_CMD!r})"
    )
    p.add_argument("--height-config", default=str(HEIGHT_CONFIG))
    p.add_argument("--photo-config", default=str(PHOTO_CONFIG))
    p.add_argument("--only", default="", help="comma-separated set names (e.g. polyhaven_asphalt_01,asphalt_02)")
    p.add_argument("--no-photos", action="store_true")
    p.add_argument("--no-heights", action="store_true")
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds per command")
    p.add_argument("--markdown-from", metavar="JSON", help="only re-render heldout.md from a heldout.json (no fits)")
    a = p.parse_args(argv)
    if a.markdown_from:
        d = json.loads(Path(a.markdown_from).read_text())
        text = markdown(d["meta"], d["heights"], d["photos"], d["fine_correlation"], d["notes"])
        Path(a.out).mkdir(parents=True, exist_ok=True)
        (Path(a.out) / "heldout.md").write_text(text)
        print(text)
        return 0
    for k in ("steps", "size"):
        v = getattr(a, k)
        if v is not None and v < 1:
            p.error(f"--{k}: expected a positive integer, got {v}")
    text = run(a)
    print(text)
    print(f"wrote {Path(a.out) / 'heldout.md'}, heldout.json, heldout_heights.png, heldout_photos.png", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
