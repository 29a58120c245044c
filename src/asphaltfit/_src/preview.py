"""Preview figures: a config's textures and statistics next to a reference and a "before" config.

``preview_figure(cfg, reference=..., compare=..., history=...)`` returns a matplotlib ``Figure``
(Agg, no display, no pyplot state) laid out as:

* image rows, top to bottom: **reference** (only for an image file; a fingerprint JSON has no
  pixels, only curves), **before** (``compare``, e.g. ``seed.toml``), **after** (``cfg``); columns:
  height map (grey, 0 = black, 1 = white), normal map (its 8-bit OpenGL RGB encoding), and the
  config's road scene (pinhole camera, linear RGB clipped and sRGB-encoded, as ``render.png``);
* one row of plots with a curve per row above (and the fingerprint's): octave-band power spectra (x:
  band centre ``2^-(k + 1/2)`` cycles/pixel, log axis; y: dB), value quantiles (x: probability; y:
  value), slope distributions (cumulative distribution of ``|grad h|`` in height units per pixel),
  and, when a fit history CSV is given, the loss per step (log y), its statistic terms thin.

Statistics are ``stats.image_stats`` at ``size`` pixels of the kind of the reference ("height"
without one): height and photo references compare height statistics (photo: of the top-down render's
luminance); a normal reference compares normal-map statistics (band power of nx, ny; tilt quantiles;
the tilt's distribution). Textures are generated at ``size`` pixels (the same texture as at
``texture.size``, fewer pixels), so statistics are per pixel at that size, like a fingerprint's
entry for it.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from asphaltfit._src import files
from asphaltfit._src.color import luminance, srgb_encode
from asphaltfit._src.config import Config
from asphaltfit._src.errors import UserError
from asphaltfit._src.fingerprint import stats_at
from asphaltfit._src.images import resample, unit_normals
from asphaltfit._src.normals import encode_normals, normal_map
from asphaltfit._src.references import fingerprint_kind, is_fingerprint, read_reference
from asphaltfit._src.scene import Camera, render
from asphaltfit._src.stats import QUANTILE_COUNT, image_stats
from asphaltfit._src.texture import texture_height, texture_normals, texture_render

__all__ = ["preview_figure", "write_preview"]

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
    row = {
        "height": np.asarray(h),
        "normal": np.asarray(encode_normals(n)),
        "render": _srgb(texture_render(cfg, n)),
    }
    row["stats"] = _row_stats(cfg, h, n, kind)
    return row


def _row_stats(cfg: Config, h, n, kind: str) -> dict[str, np.ndarray]:
    which = tuple(dict.fromkeys(_PANELS[kind]))
    if kind == "height":
        image = h
    elif kind == "normal":
        image = n
    else:  # photo: luminance of the texture seen straight down (top-down camera, config's lights)
        top = dataclasses.replace(cfg.scene, camera=Camera(kind="topdown"))
        image = luminance(render(top, {"normal": n}))
    return {k: np.asarray(v, np.float64) for k, v in image_stats(image, kind=kind, which=which).items()}


def _reference_kind(cfg: Config, path: Path, kind: str | None) -> str:
    if kind is not None:
        return kind
    if cfg.fit is not None:
        for t in cfg.fit.targets:
            if Path(t.reference).resolve() == path.resolve():
                return t.kind
    return "height"


def _reference_row(cfg: Config, path: Path, size: int, kind: str | None) -> tuple[str, dict]:
    """(kind, row) of a reference: an image (pixels and curves) or a fingerprint JSON (curves
    only)."""
    if is_fingerprint(path):
        kind = fingerprint_kind(path, "height")
        ref = read_reference(path, kind)
        return kind, {"stats": stats_at(ref.fingerprint, size), "source": ref.source}
    kind = _reference_kind(cfg, path, kind)
    image = resample(read_reference(path, kind).image, size).astype(np.float32)
    row: dict = {"source": path.name}
    if kind == "height":
        h = jnp.asarray(image)
        n = normal_map(h, depth=cfg.depth, stencil=cfg.stencil, wrap=cfg.wrap)
        row.update(height=image, normal=np.asarray(encode_normals(n)), render=_srgb(texture_render(cfg, n)))
        row["stats"] = {
            k: np.asarray(v, np.float64) for k, v in image_stats(h, kind="height", which=_PANELS["height"]).items()
        }
    elif kind == "normal":
        n = jnp.asarray(unit_normals(image), jnp.float32)
        row.update(normal=np.asarray(encode_normals(n)), render=_srgb(texture_render(cfg, n)))
        which = tuple(dict.fromkeys(_PANELS["normal"]))
        row["stats"] = {k: np.asarray(v, np.float64) for k, v in image_stats(n, kind="normal", which=which).items()}
    else:
        row.update(photo=image)
        which = tuple(dict.fromkeys(_PANELS["photo"]))
        row["stats"] = {
            k: np.asarray(v, np.float64) for k, v in image_stats(jnp.asarray(image), kind="photo", which=which).items()
        }
    return kind, row


def _read_history(path: Path) -> dict[str, np.ndarray]:
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        raise UserError(str(path), f"cannot read the fit history ({e.strerror})") from None
    if not rows or "step" not in rows[0] or "loss" not in rows[0]:
        raise UserError(str(path), "not a fit history: expected a CSV with columns step, loss, ..., seconds")
    try:
        return {k: np.asarray([float(r[k]) for r in rows]) for k in rows[0]}
    except (TypeError, ValueError):
        raise UserError(str(path), "fit history has a non-numeric value") from None


def preview_figure(
    cfg: Config,
    *,
    reference: str | os.PathLike | None = None,
    compare: Config | None = None,
    history: str | os.PathLike | None = None,
    size: int = 256,
    reference_kind: str | None = None,
) -> Figure:
    """A figure comparing ``cfg`` ("after") with ``compare`` ("before") and a reference (module
    docstring).

    Args:
      cfg: the config to show (e.g. a fit's ``fitted.toml``).
      reference: an image (height, normal map or photo) or a fingerprint JSON.
      compare: a second config, shown as "before" (e.g. ``configs/seed.toml``).
      history: a fit's ``history.csv``; adds the loss panel.
      size: pixels per side of the textures and of the statistics (a fingerprint must have this
      size). reference_kind: the kind of a reference image; by default the kind of the fit target
      with that path,
        else "height". A fingerprint states its own.

    Returns:
      A ``matplotlib.figure.Figure`` (not attached to pyplot; save it or let it be garbage
      collected).

    Example:
      >>> fig = preview_figure(load_config("out/demo/fitted.toml"),
      compare=load_config("configs/seed.toml"),
      ...                      reference="references/asphalt_02_height.json",
      history="out/demo/history.csv")
    """
    size = int(size)
    if size < 16:
        raise UserError("--size", f"a preview needs at least 16 pixels per side, got {size}")
    rows: dict[str, dict] = {}
    kind = "height"
    if reference is not None:
        kind, ref = _reference_row(cfg, Path(reference), size, reference_kind)
        rows["reference"] = ref
    if compare is not None:
        rows["before"] = _config_row(compare, size, kind)
    rows["after"] = _config_row(cfg, size, kind)
    hist = _read_history(Path(history)) if history is not None else None

    image_rows = [name for name, row in rows.items() if any(k in row for k in ("height", "normal", "render", "photo"))]
    n_img = len(image_rows)
    n_plots = 4 if hist is not None else 3
    fig = Figure(figsize=(4.2 * max(3, n_plots), 3.9 * n_img + 4.2), dpi=100, layout="constrained")
    grid = fig.add_gridspec(n_img + 1, 12, height_ratios=[1.0] * n_img + [1.05])
    for i, name in enumerate(image_rows):
        row = rows[name]
        for j, (key, what) in enumerate(
            (("height", "height map"), ("normal", "normal map (RGB)"), ("render", "road scene"))
        ):
            ax = fig.add_subplot(grid[i, 4 * j : 4 * j + 4])
            ax.set_xticks([])
            ax.set_yticks([])
            label = f"{name}: {what}"
            if key == "height" and "photo" in row:
                ax.imshow(_srgb(row["photo"]), cmap="gray", vmin=0, vmax=1)
                label = f"{name}: photo"
            elif key in row:
                extra = {"cmap": "gray", "vmin": 0.0, "vmax": 1.0} if key == "height" else {}
                ax.imshow(row[key], interpolation="nearest" if key != "render" else "antialiased", **extra)
            else:
                ax.text(
                    0.5,
                    0.5,
                    "not available",
                    ha="center",
                    va="center",
                    transform=ax.transAxes,
                    color="0.4",
                )
            ax.set_title(label, fontsize=11)
            if j == 0:
                ax.set_ylabel(f"{name}" + (f"\n{row['source']}" if "source" in row else ""), fontsize=10)

    spec_name, value_name, dist_name = _PANELS[kind]
    value_label, dist_label = _LABELS[kind]
    width = 12 // n_plots
    axes = [fig.add_subplot(grid[n_img, k * width : (k + 1) * width]) for k in range(n_plots)]
    probs = (np.arange(QUANTILE_COUNT) + 0.5) / QUANTILE_COUNT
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
        if dist_name in st:
            axes[2].plot(st[dist_name], probs, style, color=color, label=label)
    axes[0].set_xscale("log")
    axes[0].set_title("octave-band power spectrum" + (" (nx, ny)" if kind == "normal" else ""))
    axes[0].set_xlabel("frequency (cycles / pixel)")
    axes[0].set_ylabel("band power (dB)")
    axes[1].set_title("tilt quantiles" if kind == "normal" else "value quantiles")
    axes[1].set_xlabel("probability")
    axes[1].set_ylabel(value_label)
    axes[2].set_title("tilt distribution" if kind == "normal" else "slope distribution")
    axes[2].set_xlabel(dist_label)
    axes[2].set_ylabel("cumulative probability")
    if hist is not None:
        ax = axes[3]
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
    )
    return fig


def write_preview(path: str | os.PathLike, cfg: Config, **kwargs) -> Path:
    """Saves ``preview_figure(cfg, **kwargs)`` as a PNG at ``path``, atomically; returns the
    path."""
    fig = preview_figure(cfg, **kwargs)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    files.write_bytes(path, buf.getvalue())
    return Path(path)
