"""The fit loop with its outputs: checkpoints, resume, history, signals and the fitted config.

``run_fit(cfg, out_dir)`` steps ``fit.make_fit``'s pure ``step`` to completion and writes, in
``out_dir``: ``fitted.toml`` (a complete config that reproduces the result), ``history.csv`` (loss and
every statistic's distance per step), for a photo target ``photo.png`` (the fitted texture rendered
exactly as it was compared with the photo, at the fit size, in the config's own noise realization:
linear RGB clipped to [0, 1], sRGB encoded) and ``checkpoint.npz`` (the whole ``FitState``, written every
``fit.checkpoint_seconds``, so ``resume=True`` continues where a killed fit stopped and reproduces the
uninterrupted fit exactly). SIGINT and SIGTERM stop after the current step, keeping what was reached.
Every file is written atomically (``files.py``).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from asphaltfit._src import config as config_lib
from asphaltfit._src import files
from asphaltfit._src.color import srgb_encode_u8
from asphaltfit._src.errors import UserError
from asphaltfit._src.fit import FitState, fit_targets, make_fit
from asphaltfit._src.progress import Progress
from asphaltfit._src.stats import DEFAULT_STATS

__all__ = ["FitResult", "run_fit", "fitted_config", "fitted_document", "replacement_target", "write_history"]


@dataclasses.dataclass
class FitResult:
    fitted: dict  # the fitted config document
    history: list[dict]
    steps: int
    seconds: float
    interrupted: bool
    stopped: str | None  # a message when the fit stopped early (non-finite step)
    photo: Path | None = None  # photo.png, written for a photo target


def replacement_target(cfg: config_lib.Config, reference, kind: str) -> config_lib.Target:
    """The config's first target with its reference replaced (its weights kept where its kind is the same)."""
    return (
        fit_targets(cfg, str(reference))[0]
        if cfg.fit.targets
        else config_lib.Target(str(Path(reference).resolve()), kind, tuple((n, 1.0) for n in DEFAULT_STATS[kind]))
    )


def fitted_config(cfg: config_lib.Config, values: dict, targets=None) -> config_lib.Config:
    """``cfg`` with the fitted ``values`` (``Fit.decode``) and, if given, ``targets`` in place of its own."""
    octaves = tuple(
        dataclasses.replace(
            o,
            amplitude=round(values["amplitude"][k], 8),
            frequency=o.frequency if o.periodic else round(values["frequency"][k], 10),
            z=round(values["z"][k], 8),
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


def _digest(cfg: config_lib.Config, size: int, reference: str | None, kind: str | None = None) -> str:
    """What a checkpoint must belong to: the config (its step count aside), the fitting size and reference."""
    doc = config_lib.config_document(dataclasses.replace(cfg, fit=dataclasses.replace(cfg.fit, steps=1)))
    blob = json.dumps([doc, size, reference] + ([kind] if kind else []), sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def _save_checkpoint(path: Path, state: FitState, history: list[dict], digest: str):
    leaves = jax.tree_util.tree_leaves(state)
    buf = io.BytesIO()
    np.savez(
        buf,
        digest=np.asarray(digest),
        history=np.asarray(json.dumps(history)),
        **{f"leaf{i}": np.asarray(v) for i, v in enumerate(leaves)},
    )
    files.write_bytes(path, buf.getvalue())


def _load_checkpoint(path: Path, template: FitState, digest: str) -> tuple[FitState, list[dict]]:
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["digest"]) != digest:
                raise UserError(
                    str(path), "checkpoint belongs to another config, size or reference; remove it or drop --resume"
                )
            leaves_t, treedef = jax.tree_util.tree_flatten(template)
            leaves = [z[f"leaf{i}"] for i in range(len(leaves_t))]
            history = json.loads(str(z["history"]))
    except UserError:
        raise
    except Exception as e:  # corrupt, truncated, foreign file
        raise UserError(str(path), f"unreadable checkpoint ({type(e).__name__}); remove it or drop --resume") from None
    for a, b in zip(leaves, leaves_t, strict=True):
        if a.shape != np.shape(b):
            raise UserError(str(path), "checkpoint does not match this fit's parameters; remove it or drop --resume")
    leaves = [jnp.asarray(a, dtype=jnp.asarray(b).dtype) for a, b in zip(leaves, leaves_t, strict=True)]
    return jax.tree_util.tree_unflatten(treedef, leaves), history


def write_history(path: Path, history: list[dict], names: tuple[str, ...]):
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["step", "loss", *names, "seconds"])
    for row in history:
        w.writerow([row["step"], f"{row['loss']:.6g}", *(f"{row[n]:.6g}" for n in names), f"{row['seconds']:.3f}"])
    files.write_text(path, buf.getvalue())


def run_fit(
    cfg: config_lib.Config,
    out_dir: str | os.PathLike,
    *,
    steps: int | None = None,
    size: int | None = None,
    reference: str | None = None,
    kind: str | None = None,
    resume: bool = False,
    progress: bool = True,
) -> FitResult:
    """Runs a fit to completion, writing ``fitted.toml``, ``history.csv`` and ``checkpoint.npz`` to ``out_dir``.

    A checkpoint is written every ``fit.checkpoint_seconds``; ``resume=True`` continues from it. Ctrl-C
    (SIGINT) and SIGTERM stop cleanly after the current step, keeping what was reached.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fc = cfg.fit
    if fc is None:
        raise UserError(cfg.path, "no [fit] table: nothing to fit")
    total_steps = int(steps or fc.steps)
    bar = Progress(total_steps, "fit", enabled=progress)
    bar.phase("measuring the reference, noise")
    try:
        fit = make_fit(cfg, size=size, steps=total_steps, reference=reference, kind=kind)
        state = fit.init()
        digest = _digest(cfg, fit.size, reference, kind)
        ckpt = out / "checkpoint.npz"
        history: list[dict] = []
        if resume and ckpt.exists():
            state, history = _load_checkpoint(ckpt, state, digest)
        elif resume:
            print(f"asphaltfit: no checkpoint in {out}; starting a new fit", file=sys.stderr)
    except BaseException:  # the bar's line ends before the error is printed
        bar.close()
        raise

    stop = {"signal": None}

    def handler(signum, frame):
        stop["signal"] = signum

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)} if _main_thread() else {}
    bar.phase("compiling")
    t_offset = history[-1]["seconds"] if history else 0.0
    t0 = time.perf_counter()
    last_ckpt = time.monotonic()
    stopped = None
    try:
        while int(state.step) < total_steps and stop["signal"] is None:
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
                _save_checkpoint(ckpt, state, history, digest)
                write_history(out / "history.csv", history, fit.names)
                last_ckpt = time.monotonic()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        bar.close()
    _save_checkpoint(ckpt, state, history, digest)
    write_history(out / "history.csv", history, fit.names)
    values = fit.decode(state.params)
    doc = fitted_document(cfg, values, out, fit.targets)
    files.write_text(out / "fitted.toml", config_lib.dump_config(doc))
    photo = None
    if any(t.kind == "photo" for t in fit.targets):
        photo = out / "photo.png"
        write_png_rgb(photo, srgb_encode_u8(fit.images(state.params)["photo"]))
    seconds = history[-1]["seconds"] if history else 0.0
    return FitResult(
        fitted=doc,
        history=history,
        steps=int(state.step),
        seconds=seconds,
        interrupted=stop["signal"] is not None,
        stopped=stopped,
        photo=photo,
    )


def write_png_rgb(path: Path, rgb8: np.ndarray) -> None:
    """Writes an [H, W, 3] uint8 array as an RGB PNG, atomically."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb8, dtype=np.uint8), mode="RGB").save(buf, format="PNG")
    files.write_bytes(path, buf.getvalue())


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()
