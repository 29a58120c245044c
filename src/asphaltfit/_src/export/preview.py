"""Preview figures: a config's textures and statistics next to a reference and a "before" config.

``preview_figure(cfg, reference=..., compare=..., history=...)`` returns a matplotlib ``Figure``
(Agg, no display, no pyplot state) laid out as:

* image rows, top to bottom: **reference**, **before** (``compare``, e.g. ``seed.toml``), **after**
  (``cfg``); columns: height map (grey, 0 = black, 1 = white), normal map (its 8-bit OpenGL RGB
  encoding), and the config's road scene (pinhole camera, linear RGB clipped and sRGB-encoded, as
  ``render.png``). An image reference shows the image (a photo in the first column, sRGB-coded) and
  what can be made from it; a fingerprint JSON shows its 128-pixel thumbnail
  (``fingerprint.fingerprint_thumbnail``) in its kind's column, enlarged to the panel's pixels by
  nearest neighbour (or area-averaged when the panel is smaller), captioned "thumbnail"; an old
  fingerprint without one adds no image row, only curves;
* one row of plots with a curve per row above (and the fingerprint's): octave-band power spectra (x:
  band centre ``2^-(k + 1/2)`` cycles/pixel, log axis; y: dB), value quantiles (x: probability; y:
  value), the value density, slope distributions (cumulative distribution of ``|grad h|`` in height
  units per pixel), and, when a fit history CSV is given, the loss per step (log y), its statistic
  terms thin.

The value density is the share of pixels per 8-bit level ``j / 255`` (``stats.level_histogram``, the
fit's statistic; for a normal reference: per bin of 1/256 of the tilt range shown), on a log y axis,
so that posterization (one level holding 10-20% of the pixels, where a smooth texture has under 1%)
stands out as a spike. A fingerprint's comes from its ``level_histogram``; one without it (older
fingerprints, normal maps) gives the density implied by its quantiles (the piecewise-linear
cumulative distribution through them, differenced over the bins), which smooths a spike over a
quantile interval.

Statistics are ``stats.image_stats`` at ``size`` pixels of the kind of the reference ("height"
without one): height and photo references compare height statistics (photo: of the luminance of the
top-down photo render ``texture.texture_photo``, which the before and after rows show in the first
column, under the photo); a normal reference compares normal-map statistics (band power of nx, ny; tilt quantiles;
the tilt's distribution). Textures are generated at ``size`` pixels (the same texture as at
``texture.size``, fewer pixels), so statistics are per pixel at that size, like a fingerprint's
entry for it.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from asphaltfit._src.config.document import Config
from asphaltfit._src.core import limits
from asphaltfit._src.core.color import srgb_encode
from asphaltfit._src.core.errors import UserError
from asphaltfit._src.io import files, inputs
from asphaltfit._src.io.images import resample, unit_normals
from asphaltfit._src.io.png import write_png
from asphaltfit._src.references.fingerprint import fingerprint_thumbnail
from asphaltfit._src.references.reference import fingerprint_kind, fingerprint_stats, is_fingerprint, read_reference
from asphaltfit._src.runtime.progress import Progress
from asphaltfit._src.stats.statistics import HISTOGRAM_LEVELS, QUANTILE_COUNT, image_stats, tilt
from asphaltfit._src.texture.normals import decode_normals, encode_normals, normal_map
from asphaltfit._src.texture.pipeline import texture_height, texture_normals, texture_photo, texture_render

__all__ = ["PREVIEW_FORMATS", "preview_figure", "write_preview"]

# (spectrum, values, distribution) statistic per kind, with axis labels
_PANELS = {
    "height": ("band_power_db", "quantiles", "slope_quantiles"),
    "photo": ("band_power_db", "quantiles", "slope_quantiles"),
    "normal": ("normal_band_power_db", "tilt_quantiles", "tilt_quantiles"),
}
_LABELS = {
    "height": ("height", "slope |grad h| (height units / pixel)"),
    "photo": ("luminance (linear)", "luminance slope (per pixel)"),
    "normal": ("tilt from +z (rad)", "tilt from +z (rad)"),
}
# The value density per kind: the level-histogram statistic (None: from pixels or quantiles), its
# quantiles and the y label.
_DENSITY = {
    "height": ("level_histogram", "quantiles", "share of pixels per 8-bit level"),
    "photo": ("level_histogram", "quantiles", "share of pixels per 8-bit level"),
    "normal": (None, "tilt_quantiles", "share of pixels per tilt bin"),
}
_DENSITY_BINS = 256
# a thumbnail's own panel, by what the derived panels come from (_from_thumbnail)
_THUMBNAIL_KEY = {"height": "height", "normal map": "normal"}
#: The largest fit history read (a million-step fit's history.csv is about 100 MiB).
HISTORY_LIMIT = 1 << 30
_ROW_STYLE = {
    "reference": ("black", "-"),
    "before": ("tab:orange", "--"),
    "after": ("tab:blue", "-"),
}


def _srgb(linear) -> np.ndarray:
    return srgb_encode(np.clip(np.asarray(linear, np.float64), 0.0, 1.0))


def _config_row(cfg: Config, size: int, kind: str) -> dict:
    # Generated at the config's own size (at least) and area-downsampled, as the reference scans are:
    # sampling the texture directly at a smaller size would alias its finest octaves.
    full = max(size, cfg.size)
    h = texture_height(cfg, full)
    if full != size:
        h = jnp.asarray(resample(np.asarray(h), size))
    n = texture_normals(cfg, h)
    row = {"height": np.asarray(h), "normal": np.asarray(encode_normals(n))}
    if kind == "photo":  # the top-down photo render the fit compares (photo.py), beside the photo
        linear = texture_photo(cfg, h, n)
        row["photo"] = _srgb(linear)
        row["stats"] = _measured(linear, "photo")
        return row
    row["render"] = _srgb(texture_render(cfg, n))
    row["stats"] = _row_stats(cfg, h, n, kind)
    return row


def _which(kind: str) -> tuple[str, ...]:
    """The statistics the panels of ``kind`` plot."""
    level_stat = _DENSITY[kind][0]
    return tuple(dict.fromkeys(_PANELS[kind] + ((level_stat,) if level_stat else ())))


def _measured(image, kind: str) -> dict[str, np.ndarray]:
    stats = {k: np.asarray(v, np.float64) for k, v in image_stats(image, kind=kind, which=_which(kind)).items()}
    if kind == "normal":  # the tilt of every pixel, for its density
        stats["tilt"] = np.asarray(tilt(image), np.float64).ravel()
    return stats


def _row_stats(cfg: Config, h, n, kind: str) -> dict[str, np.ndarray]:
    if kind == "height":
        image = h
    elif kind == "normal":
        image = n
    else:  # photo
        image = texture_photo(cfg, h, n)
    return _measured(image, kind)


def _panel_pixels(pixels: np.ndarray, size: int) -> np.ndarray:
    """An [h, w] or [h, w, 3] picture at ``size`` x ``size``: enlarged by nearest neighbour (each
    stored pixel a visible block, nothing invented), or area-averaged (``images.resample``) when
    the panel is smaller."""
    h, w = pixels.shape[:2]
    if size < min(h, w):
        return resample(pixels, size)
    rows = np.arange(size) * h // size
    cols = np.arange(size) * w // size
    return pixels[rows][:, cols]


def _reference_kind(cfg: Config, path: Path, kind: str | None) -> str:
    if kind is not None:
        return kind
    if cfg.fit is not None:
        for t in cfg.fit.targets:
            if inputs.resolve(t.reference) == inputs.resolve(path):
                return t.kind
    return "height"


def _reference_row(cfg: Config, path: Path, size: int, kind: str | None) -> tuple[str, dict]:
    """(kind, row) of a reference: an image (pixels and curves) or a fingerprint JSON (curves
    only)."""
    if is_fingerprint(path):
        kind = fingerprint_kind(path, "height")
        # only the statistics the panels plot are checked (each check traces the statistic's shape)
        ref = read_reference(path, kind, _which(kind))
        row: dict = {"stats": fingerprint_stats(ref, size, _which(kind), where=str(path)), "source": ref.source}
        thumb = fingerprint_thumbnail(ref.fingerprint)
        if thumb is not None:  # coded 8-bit values: grey heights, normal-map RGB, sRGB photo
            row["photo" if kind == "photo" else kind] = _panel_pixels(thumb.astype(np.float32) / 255, size)
            row["thumbnail"] = thumb.shape[:2]
            row.update(_from_thumbnail(cfg, thumb, kind, size))
        return kind, row
    kind = _reference_kind(cfg, path, kind)
    image = resample(read_reference(path, kind).image, size).astype(np.float32)
    row: dict = {"source": path.name}
    if kind == "height":
        h = jnp.asarray(image)
        n = normal_map(h, depth=cfg.depth, stencil=cfg.stencil, wrap=cfg.wrap)
        row.update(height=image, normal=np.asarray(encode_normals(n)), render=_srgb(texture_render(cfg, n)))
        row["stats"] = _measured(h, "height")
    elif kind == "normal":
        n = jnp.asarray(unit_normals(image), jnp.float32)
        row.update(normal=np.asarray(encode_normals(n)), render=_srgb(texture_render(cfg, n)))
        row["stats"] = _measured(n, "normal")
    else:
        row.update(photo=_srgb(image))  # linear RGB, shown sRGB-coded
        row["stats"] = _measured(jnp.asarray(image), "photo")
    return kind, row


def _from_thumbnail(cfg: Config, thumb: np.ndarray, kind: str, size: int) -> dict:
    """The panels a fingerprint's thumbnail gives beyond itself, made as the config makes its own: from a
    height thumbnail (enlarged smoothly to ``size``, ``images.resample``) the normal map through the
    config's stencil, depth and wrap, and the road scene from it; from a normal-map thumbnail the road
    scene. ``derived`` names them, for their captions."""
    if kind == "height":
        h = jnp.asarray(resample(thumb.astype(np.float32) / 255, size))
        n = normal_map(h, depth=cfg.depth, stencil=cfg.stencil, wrap=cfg.wrap)
        return {"normal": np.asarray(encode_normals(n)), "render": _srgb(texture_render(cfg, n)), "derived": "height"}
    if kind == "normal":
        n = decode_normals(thumb, bits=8)
        return {"render": _srgb(texture_render(cfg, n)), "derived": "normal map"}
    return {}


def _density_from_quantiles(q: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Share of the pixels in each bin between ``edges``, from quantiles at the midpoint probabilities
    ``(i + 1/2) / Q``: the piecewise-linear cumulative distribution through them (half a quantile
    step of probability beyond each end, over half the end interval), differenced at the edges. A
    value held by many quantiles is a jump of the distribution: its whole share falls in one bin."""
    q = np.sort(np.asarray(q, np.float64))
    count = len(q)
    p = (np.arange(count) + 0.5) / count
    lo = q[0] - (q[1] - q[0]) / 2 if count > 1 else q[0]
    hi = q[-1] + (q[-1] - q[-2]) / 2 if count > 1 else q[-1]
    x = np.concatenate([[lo], q, [hi]])
    y = np.concatenate([[0.0], p, [1.0]])
    # F(e) between the last knot <= e and the first knot > e (side="right"): tied knots (a plateau)
    # are a jump, never a division by a zero interval.
    j = np.clip(np.searchsorted(x, edges, side="right") - 1, 0, len(x) - 2)
    left, right = x[j], x[j + 1]
    t = np.clip((edges - left) / np.where(right > left, right - left, 1.0), 0.0, 1.0)
    cdf = np.where(edges < x[0], 0.0, np.where(edges >= x[-1], 1.0, y[j] + t * (y[j + 1] - y[j])))
    return np.diff(cdf)


def _densities(rows: dict[str, dict], kind: str) -> tuple[np.ndarray, dict[str, tuple[np.ndarray, str]]]:
    """(bin centres, {row: (share per bin, how)}) of the value density panel (module docstring)."""
    level_stat, quantile_stat, _ = _DENSITY[kind]
    if level_stat is not None:  # the 8-bit levels j / 255, each bin one level wide around it
        centres = np.arange(HISTOGRAM_LEVELS) / (HISTOGRAM_LEVELS - 1)
        edges = (np.arange(HISTOGRAM_LEVELS + 1) - 0.5) / (HISTOGRAM_LEVELS - 1)
    else:  # tilt: bins over [0, 1.25 x the largest top quantile], at most pi / 2
        top = max(float(np.max(r["stats"][quantile_stat])) for r in rows.values() if quantile_stat in r["stats"])
        edges = np.linspace(0.0, min(1.25 * top, np.pi / 2) or 1.0, _DENSITY_BINS + 1)
        centres = (edges[1:] + edges[:-1]) / 2
    out = {}
    for name, row in rows.items():
        st = row["stats"]
        if level_stat is not None and level_stat in st:
            out[name] = (st[level_stat], "")
        elif "tilt" in st:
            out[name] = (np.histogram(st["tilt"], bins=edges)[0] / st["tilt"].size, "")
        elif quantile_stat in st:
            out[name] = (_density_from_quantiles(st[quantile_stat], edges), " (from quantiles)")
    return centres, out


def _read_history(path: Path) -> dict[str, np.ndarray]:
    data = inputs.read_bytes(path, what="fit history", limit=HISTORY_LIMIT)
    try:
        rows = list(csv.DictReader(io.StringIO(data.decode("utf-8"), newline="")))
    except (UnicodeDecodeError, csv.Error):  # an image or other binary file
        raise UserError(str(path), "not a fit history: expected a CSV with columns step, loss, ..., seconds") from None
    if not rows or "step" not in rows[0] or "loss" not in rows[0]:
        raise UserError(str(path), "not a fit history: expected a CSV with columns step, loss, ..., seconds")
    try:
        return {k: np.asarray([float(r[k]) for r in rows]) for k in rows[0]}
    except (TypeError, ValueError):
        raise UserError(str(path), "fit history has a non-numeric value") from None


#: How long each of the sheet's rows usually takes (its programs compile on the first run), as the bar says.
_PHASE_USUALLY = "1-15 s"


def _rows(cfg, reference, compare, size, reference_kind, bar) -> tuple[str, dict[str, dict]]:
    """(statistics kind, {row name: row}) of the sheet: reference, before, after, in that order."""
    rows: dict[str, dict] = {}
    kind = "height"
    if reference is not None:
        bar.phase(f"measuring {Path(reference).name}", usually=_PHASE_USUALLY)
        kind, ref = _reference_row(cfg, Path(reference), size, reference_kind)
        rows["reference"] = ref
    bar.advance()
    if compare is not None:
        bar.phase(f"texture and statistics of {Path(compare.path).name}", usually=_PHASE_USUALLY)
        rows["before"] = _config_row(compare, size, kind)
    bar.advance()
    bar.phase(f"texture and statistics of {Path(cfg.path).name}", usually=_PHASE_USUALLY)
    rows["after"] = _config_row(cfg, size, kind)
    bar.advance()
    return kind, rows


def preview_figure(
    cfg: Config,
    *,
    reference: str | os.PathLike | None = None,
    compare: Config | None = None,
    history: str | os.PathLike | None = None,
    size: int = 256,
    reference_kind: str | None = None,
    progress: bool = False,
) -> Figure:
    """A figure comparing ``cfg`` ("after") with ``compare`` ("before") and a reference (module
    docstring).

    Args:
      cfg: the config to show (e.g. a fit's ``fitted.toml``).
      reference: an image (height, normal map or photo) or a fingerprint JSON.
      compare: a second config, shown as "before" (e.g. ``configs/seed.toml``).
      history: a fit's ``history.csv``; adds the loss panel.
      size: pixels per side of the textures and of the statistics (a fingerprint must have this
        size).
      reference_kind: the kind of a reference image; by default the kind of the fit target with
        that path, else "height". A fingerprint states its own.
      progress: show what is being computed on stderr (``progress.Progress`` rules).

    Returns:
      A ``matplotlib.figure.Figure`` (not attached to pyplot; save it or let it be garbage
      collected).

    Example:
      >>> fig = preview_figure(load_config("out/demo/fitted.toml"),
      compare=load_config("configs/seed.toml"),
      ...                      reference="references/asphalt_02_height.json",
      history="out/demo/history.csv")
    """
    size = limits.check_side(size, "--size", lo=16)
    hist = _read_history(Path(history)) if history is not None else None  # a bad file: before any work
    with Progress(3, "preview", enabled=progress) as bar:
        kind, rows = _rows(cfg, reference, compare, size, reference_kind, bar)

    image_rows = [name for name, row in rows.items() if any(k in row for k in ("height", "normal", "render", "photo"))]
    n_img = len(image_rows)
    n_plots = 5 if hist is not None else 4
    width, height = 4.0 * n_plots, 3.9 * n_img + 4.2
    fig = Figure(figsize=(width, height), dpi=100)  # a fixed layout: "constrained" took 0.6 s a sheet
    grid = fig.add_gridspec(n_img + 1, 12, height_ratios=[1.0] * n_img + [1.05], **_margins(width, height, n_img + 1))
    for i, name in enumerate(image_rows):
        row = rows[name]
        columns = (("height", "height map"), ("normal", "normal map (RGB)"), ("render", "road scene"))
        if kind == "photo":  # the photo renders in the first column, under the photo
            columns = (("photo", "photo render (as fitted)"), ("height", "height map"), ("normal", "normal map (RGB)"))
        for j, (key, what) in enumerate(columns):
            ax = fig.add_subplot(grid[i, 4 * j : 4 * j + 4])
            ax.set_xticks([])
            ax.set_yticks([])
            label = f"{name}: {what}"
            shown = "photo" if key == "height" and "photo" in row and kind != "photo" else key
            if shown in row:
                extra = {"cmap": "gray", "vmin": 0.0, "vmax": 1.0} if row[shown].ndim == 2 else {}
                ax.imshow(row[shown], interpolation="nearest" if key != "render" else "antialiased", **extra)
                if shown == "photo":
                    label = f"{name}: photo" if name == "reference" else f"{name}: {what}"
                if "thumbnail" in row:
                    derived = (
                        "derived" in row and shown in ("normal", "render") and shown != _THUMBNAIL_KEY[row["derived"]]
                    )
                    if derived:  # made from the thumbnail as the config makes its own (_from_thumbnail)
                        label = f"{name}: {what.removesuffix(' (RGB)')}, from the thumbnail's {row['derived']}"
                    else:
                        label += f" (thumbnail, {row['thumbnail'][1]} x {row['thumbnail'][0]} px)"
            else:  # nothing to show (a photo fingerprint's height): an empty square, no frame
                ax.set_box_aspect(1)  # square, as the pictures beside it
                ax.set_axis_off()
                label = ""
            ax.set_title(label, fontsize=11)
            if j == 0:
                ax.set_ylabel(f"{name}" + (f"\n{row['source']}" if "source" in row else ""), fontsize=10)

    spec_name, value_name, dist_name = _PANELS[kind]
    value_label, dist_label = _LABELS[kind]
    plot_width = (width - _LEFT - _RIGHT - (n_plots - 1) * _PLOT_GAP) / n_plots
    plots = grid[n_img, :].subgridspec(1, n_plots, wspace=_PLOT_GAP / plot_width)
    axes = [fig.add_subplot(plots[0, k]) for k in range(n_plots)]
    probs = (np.arange(QUANTILE_COUNT) + 0.5) / QUANTILE_COUNT
    density_x, densities = _densities(rows, kind)
    for name, row in rows.items():
        color, style = _ROW_STYLE[name]
        label = name if name != "reference" else f"reference ({str(row.get('source', '')).split(',')[0]})"
        st = row["stats"]
        if spec_name in st:
            bands = st[spec_name]
            centres = 2.0 ** -(np.arange(len(bands)) + 0.5)
            axes[0].plot(centres, bands, style, color=color, marker="o", ms=3, label=label)
        if value_name in st:
            axes[1].plot(probs, st[value_name], style, color=color, label=label)
        if name in densities:
            share, how = densities[name]
            shown = np.where(share > 0, share, np.nan)  # empty bins: gaps on the log axis
            axes[2].plot(density_x, shown, style, color=color, lw=1.0, drawstyle="steps-mid", label=label + how)
        if dist_name in st:
            axes[3].plot(st[dist_name], probs, style, color=color, label=label)
    axes[0].set_xscale("log")
    axes[0].set_title("octave-band power spectrum" + (" (nx, ny)" if kind == "normal" else ""))
    axes[0].set_xlabel("frequency (cycles / pixel)")
    axes[0].set_ylabel("band power (dB)")
    axes[1].set_title("tilt quantiles" if kind == "normal" else "value quantiles")
    axes[1].set_xlabel("probability")
    axes[1].set_ylabel(value_label)
    axes[2].set_title("tilt density" if kind == "normal" else "value density")
    axes[2].set_xlabel(value_label)
    axes[2].set_ylabel(_DENSITY[kind][2] + " (log)")
    axes[2].set_yscale("log")
    if densities:  # four decades below the highest bin: the tails stay in view, a spike stands out
        top = max(float(np.max(d)) for d, _ in densities.values())
        axes[2].set_ylim(max(top, 1e-3) * 1e-4, max(top, 1e-3) * 2.0)
    axes[3].set_title("tilt distribution" if kind == "normal" else "slope distribution")
    axes[3].set_xlabel(dist_label)
    axes[3].set_ylabel("cumulative probability")
    if hist is not None:
        ax = axes[4]
        steps = hist["step"]
        for col, values in hist.items():
            if col in ("step", "loss", "seconds"):
                continue
            ok = values > 0
            ax.plot(steps[ok], values[ok], lw=0.8, alpha=0.8, label=col)
        ok = hist["loss"] > 0
        ax.plot(steps[ok], hist["loss"][ok], color="black", lw=2, label="loss")
        ax.set_yscale("log")
        ax.set_title("fit loss")
        ax.set_xlabel("step")
        ax.set_ylabel("loss (log)")
    for ax in axes:
        ax.grid(True, alpha=0.3, which="both")
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(
        f"asphaltfit preview: {Path(cfg.path).name}"
        + (f" vs {Path(compare.path).name}" if compare is not None else "")
        + f" ({size} x {size} pixels, {kind} statistics)",
        fontsize=13,
        y=1 - 0.12 / height,
        va="top",
    )
    return fig


# The sheet's margins and gaps, in inches: room for the title, the row titles, the first column's
# two-line label, and the plots' tick labels and axis labels.
_TOP, _BOTTOM, _LEFT, _RIGHT, _ROW_GAP, _PLOT_GAP = 0.62, 0.55, 0.72, 0.25, 0.42, 0.78


def _margins(width: float, height: float, rows: int) -> dict:
    """``gridspec`` keyword arguments that place the sheet's margins and row gaps at fixed inches."""
    inside = height - _TOP - _BOTTOM
    axis = (inside - (rows - 1) * _ROW_GAP) / rows
    return {
        "left": _LEFT / width,
        "right": 1 - _RIGHT / width,
        "top": 1 - _TOP / height,
        "bottom": _BOTTOM / height,
        "hspace": _ROW_GAP / axis,
        "wspace": 0.0,
    }


#: Sheet formats by file suffix (matplotlib's Agg, PDF and SVG backends).
PREVIEW_FORMATS = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg", ".pdf": "pdf", ".svg": "svg"}


def write_preview(
    path: str | os.PathLike, cfg: Config, *, transaction: files.Transaction | None = None, **kwargs
) -> Path:
    """Saves ``preview_figure(cfg, **kwargs)`` at ``path``, atomically, in the format of its suffix
    (:data:`PREVIEW_FORMATS`: PNG, JPEG, PDF, SVG); returns the path.

    ``interrupt`` (an ``interrupts.Interrupt``): after a signal, ``KeyboardInterrupt`` before the sheet is
    drawn or written, so an interrupted preview leaves the old file. ``transaction`` (a
    ``files.Transaction``): the rename is left to it, to commit the sheet with other files.

    Raises:
      UserError: an unknown suffix or a folder at ``path`` (before anything is computed).
    """
    interrupt = kwargs.pop("interrupt", None)
    fmt = PREVIEW_FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise UserError(str(path), "unknown preview format; expected a file ending in " + ", ".join(PREVIEW_FORMATS))
    if Path(path).is_dir():
        raise UserError(str(path), "is a folder; --out names the preview file to write")
    fig = preview_figure(cfg, **kwargs)
    with Progress(
        1, f"preview: drawing {Path(path).name}", enabled=kwargs.get("progress", False), interrupt=interrupt
    ) as bar:
        bar.check()
        if fmt == "png":
            data = _png_bytes(fig)
        else:
            buf = io.BytesIO()
            fig.savefig(buf, format=fmt, dpi=100)
            data = buf.getvalue()
        bar.check()
        files.write_bytes(path, data, transaction=transaction)
    return Path(path)


def _png_bytes(fig: Figure) -> bytes:
    """The sheet drawn by Agg at its own 100 dpi, encoded by ``png.write_png``: the pixels ``savefig`` gives,
    in a third of its encoding time (0.10-0.13 s against 0.3 s for a 1600 x 1590 sheet), RGB where every
    pixel is opaque."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    pixels = rgba[..., :3] if (rgba[..., 3] == 255).all() else rgba
    buf = io.BytesIO()
    write_png(buf, pixels)
    return buf.getvalue()
