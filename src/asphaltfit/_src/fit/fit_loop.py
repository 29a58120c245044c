"""The fit loop with its outputs: checkpoints, resume, history, signals and the fitted config.

``run_fit(cfg, out_dir)`` steps ``fit.make_fit``'s pure ``step`` to completion and writes, in
``out_dir``: ``fitted.toml`` (a complete config that reproduces the result), ``history.csv`` (loss and
every statistic's distance per step), for a photo target ``photo.png`` (the fitted texture rendered
exactly as it was compared with the photo, at the fit size, in the config's own noise realization:
linear RGB clipped to [0, 1], sRGB encoded) and ``checkpoint.npz`` (the whole ``FitState``, written every
``fit.checkpoint_seconds``, so ``resume=True`` continues where a killed fit stopped and reproduces the
uninterrupted fit exactly; ``checkpoint.py``). SIGINT and SIGTERM stop after the current step, keeping
what was reached (``interrupts.py``). A failed write (full disk) stops the fit after that step with its
parameters in memory and the last good checkpoint on disk. Every file is written atomically
(``files.py``).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import os
import time
from pathlib import Path

import jax
import numpy as np

from asphaltfit._src.config import document as config_lib
from asphaltfit._src.core.color import srgb_encode_u8
from asphaltfit._src.core.errors import UserError
from asphaltfit._src.core.safe_text import terminal_text
from asphaltfit._src.fit import checkpoint, search
from asphaltfit._src.fit.step import fit_targets, make_fit
from asphaltfit._src.io import files, inputs
from asphaltfit._src.io.png import write_png
from asphaltfit._src.runtime import interrupts
from asphaltfit._src.runtime.progress import Progress
from asphaltfit._src.stats.statistics import DEFAULT_STATS

__all__ = [
    "COMPILING_USUALLY",
    "MEASURING_USUALLY",
    "FitResult",
    "OUTPUT_NAMES",
    "run_fit",
    "fitted_config",
    "fitted_document",
    "replacement_target",
    "write_history",
]

#: The files a fit writes in its folder (``photo.png`` for a photo target only).
OUTPUT_NAMES = ("fitted.toml", "history.csv", "checkpoint.npz", "photo.png")

#: How long the phases that cannot count usually take, as the progress display says it (the first run of a
#: config compiles its programs; later runs load them from the cache folder: README, Command line).
MEASURING_USUALLY = "3-30 s the first time, 1-5 s once cached"
COMPILING_USUALLY = "5-40 s the first time, 1-5 s once cached"
SEARCHING_USUALLY = "10-60 s: a few rounds of short fits at 256 px"


@dataclasses.dataclass
class FitResult:
    fitted: dict  # the fitted config document
    history: list[dict]
    steps: int
    seconds: float
    interrupted: bool
    stopped: str | None  # a message when the fit stopped early (non-finite step)
    write_error: str | None = None  # "PATH: reason" when a write failed (the fit stopped; fitted is in memory)
    checkpoint_step: int = 0  # the step of the last checkpoint written to disk (0: none)
    photo: Path | None = None  # photo.png, written for a photo target
    search: str | None = None  # the structure search's summary line, when the config asked for one


def replacement_target(cfg: config_lib.Config, reference, kind: str) -> config_lib.Target:
    """The config's first target with its reference replaced (its weights kept where its kind is the same)."""
    return (
        fit_targets(cfg, str(reference))[0]
        if cfg.fit.targets
        else config_lib.Target(str(inputs.resolve(reference)), kind, tuple((n, 1.0) for n in DEFAULT_STATS[kind]))
    )


_SHAPE_LOW = {"jitter": 0.0, "width": 1e-8, "sharpness": 1e-8, "warp": 0.0}  # width, sharpness: > 0 in a config


def fitted_config(cfg: config_lib.Config, values: dict, targets=None) -> config_lib.Config:
    """``cfg`` with the fitted ``values`` (``Fit.decode``) and, if given, ``targets`` in place of its own."""
    octaves = tuple(
        dataclasses.replace(
            o,
            amplitude=round(values["amplitude"][k], 8),
            frequency=o.frequency if o.periodic else round(values["frequency"][k], 10),
            z=round(values["z"][k], 8),
            **{n: max(round(values[n][k], 8), lo) for n, lo in _SHAPE_LOW.items() if n in values},
        )
        for k, o in enumerate(cfg.octaves)
    )
    fit = cfg.fit if targets is None else dataclasses.replace(cfg.fit, targets=tuple(targets))
    photo = cfg.photo
    if "photo" in values:
        v = values["photo"]
        photo = dataclasses.replace(
            photo,
            elevation_deg=round(v["elevation_deg"], 6),
            azimuth_deg=round(v["azimuth_deg"], 6),
            **{k: round(v[k], 8) for k in ("ambient", "diffuse", "specular", "shininess")},
            albedo=tuple(tuple(knot) for knot in v["albedo"]) if "albedo" in cfg.fit.free else photo.albedo,
        )
    return dataclasses.replace(
        cfg,
        photo=photo,
        octaves=octaves,
        tone=tuple(values["tone"]) if "tone" in values else cfg.tone,
        depth=round(values["depth"], 6) if "depth" in values else cfg.depth,
        fit=fit,
    )


def fitted_document(cfg: config_lib.Config, values: dict, out_dir: Path, targets=None) -> dict:
    """The complete config document that reproduces the fit's result, written from typed values, with
    reference paths relative to ``out_dir`` (where it is saved)."""
    return config_lib.config_document(fitted_config(cfg, values, targets), relative_to=out_dir)


def write_history(path: Path, history: list[dict], names: tuple[str, ...]):
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["step", "loss", *names, "seconds"])
    for row in history:
        w.writerow([row["step"], f"{row['loss']:.6g}", *(f"{row[n]:.6g}" for n in names), f"{row['seconds']:.3f}"])
    files.write_text(path, buf.getvalue())


def _write_error(e: OSError, default: Path) -> str:
    """``PATH: the OS's reason`` of a failed write."""
    return f"{e.filename if e.filename is not None else default}: {e.strerror or e}"


def run_fit(
    cfg: config_lib.Config,
    out_dir: str | os.PathLike,
    *,
    steps: int | None = None,
    size: int | None = None,
    reference: str | None = None,
    kind: str | None = None,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
    interrupt: interrupts.Interrupt | None = None,
) -> FitResult:
    """Runs a fit to completion, writing ``fitted.toml``, ``history.csv`` and ``checkpoint.npz`` to ``out_dir``.

    A checkpoint is written every ``fit.checkpoint_seconds``; ``resume=True`` continues from it. Ctrl-C
    (SIGINT) and SIGTERM stop cleanly after the current step, keeping what was reached (``interrupt``:
    the caller's ``interrupts.Interrupt``; by default the signals are taken for the fit's duration).

    A write that fails (a full disk, a folder made read-only) stops the fit after that step without
    losing it: ``FitResult.write_error`` says what failed, ``checkpoint_step`` is the step of the last
    good checkpoint on disk, and ``fitted`` holds the parameters reached, written or not.

    Raises:
      UserError: no ``[fit]`` table, a bad checkpoint for ``resume``, or, without ``resume`` or ``force``,
        a checkpoint of another config, size or reference in ``out_dir``.
    """
    with contextlib.ExitStack() as stack:
        if interrupt is None:
            interrupt = stack.enter_context(interrupts.deferred())
        return _run_fit(cfg, Path(out_dir), steps, size, reference, kind, resume, force, progress, interrupt)


def _run_fit(cfg, out, steps, size, reference, kind, resume, force, progress, interrupt) -> FitResult:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(str(out), f"cannot create the output folder ({e.strerror or e})") from None
    fc = cfg.fit
    if fc is None:
        raise UserError(cfg.path, "no [fit] table: nothing to fit")
    total_steps = int(steps or fc.steps)
    # the loop stops on a signal, rather than raising; piped, a line per phase (progress.py)
    bar = Progress(total_steps, "fit", enabled=progress, lines=True)
    ckpt = out / "checkpoint.npz"
    try:
        if fc.search:
            bar.phase("structure search", usually=SEARCHING_USUALLY)
        cfg, searched = search.prepare_start(cfg, reference=reference, kind=kind)  # as written where asked nothing
        bar.phase("measuring the reference, evaluating the noise", usually=MEASURING_USUALLY)
        fit = make_fit(cfg, size=size, steps=total_steps, reference=reference, kind=kind)
        state = fit.init()
        interrupt.check()  # a signal before the first step: nothing to keep yet
        digest = checkpoint.fit_digest(cfg, fit.size, reference, kind)
        checkpoint.check_overwrite(ckpt, digest, resume=resume, force=force)
        history: list[dict] = []
        if resume and ckpt.exists():
            state, history = checkpoint.load_checkpoint(ckpt, state, digest)
        elif resume:
            bar.write(f"asphaltfit: no checkpoint in {terminal_text(out)}; starting a new fit")
        bar.phase("compiling the fit step", usually=COMPILING_USUALLY)
    except BaseException:  # the bar's line ends before the error is printed
        bar.close()
        raise

    checkpoint_step = int(state.step) if resume and history else 0
    t_offset = history[-1]["seconds"] if history else 0.0
    t0 = time.perf_counter()
    last_ckpt = time.monotonic()
    stopped = write_error = None
    try:
        while int(state.step) < total_steps and not interrupt.requested:
            state, m = fit.step(state)
            m = jax.device_get(m)
            if not bool(m["finite"]):
                stopped = (
                    f"fit stopped at step {int(state.step)}: the loss or its gradient is not finite;"
                    " kept the last finite parameters (try a lower fit.learning_rate)"
                )
                break
            row = {"step": int(state.step), "loss": float(m["loss"]), "seconds": t_offset + time.perf_counter() - t0}
            row.update({n: float(m[n]) for n in fit.names})
            history.append(row)
            bar.update(row["step"], loss=f"{row['loss']:.4g}")
            if time.monotonic() - last_ckpt >= fc.checkpoint_seconds:
                try:
                    checkpoint.save_checkpoint(ckpt, state, history, digest)
                    checkpoint_step = int(state.step)
                    write_history(out / "history.csv", history, fit.names)
                except OSError as e:  # keep the state in memory, stop here
                    write_error = _write_error(e, ckpt)
                    break
                last_ckpt = time.monotonic()
    finally:
        bar.close()
    values = fit.decode(state.params)
    doc = fitted_document(cfg, values, out, fit.targets)
    if write_error is None:
        try:
            checkpoint.save_checkpoint(ckpt, state, history, digest)
            checkpoint_step = int(state.step)
            write_history(out / "history.csv", history, fit.names)
            files.write_text(out / "fitted.toml", config_lib.dump_config(doc))
        except OSError as e:
            write_error = _write_error(e, out)
    photo = None
    if write_error is None and any(t.kind == "photo" for t in fit.targets):
        try:
            photo = out / "photo.png"
            write_png_rgb(photo, srgb_encode_u8(fit.images(state.params)["photo"]))
        except OSError as e:
            photo, write_error = None, _write_error(e, out)
    seconds = history[-1]["seconds"] if history else 0.0
    return FitResult(
        fitted=doc,
        history=history,
        steps=int(state.step),
        seconds=seconds,
        interrupted=interrupt.requested,
        stopped=stopped,
        write_error=write_error,
        checkpoint_step=checkpoint_step,
        photo=photo,
        search=None if searched is None else searched.summary(),
    )


def write_png_rgb(path: Path, rgb8: np.ndarray) -> None:
    """Writes an [H, W, 3] uint8 array as an RGB PNG, atomically."""
    rgb8 = np.asarray(rgb8, dtype=np.uint8)
    if rgb8.ndim != 3 or rgb8.shape[-1] != 3:
        raise ValueError(f"write_png_rgb: expected [H, W, 3], got shape {rgb8.shape}")
    buf = io.BytesIO()
    write_png(buf, rgb8)
    files.write_bytes(path, buf.getvalue())
