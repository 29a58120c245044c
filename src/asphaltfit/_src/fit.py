"""The differentiable fit: tune octave coefficients until the texture's statistics match a reference.

The loop is a pure ``init`` / ``step`` pair over an explicit :class:`FitState`::

    fit = make_fit(config)
    state = fit.init()
    for _ in range(100):
        state, metrics = fit.step(state)      # jitted once; never recompiles
    fitted = fit.decode(state.params)         # plain Python values for a config

Parametrization (all unconstrained, so any optimizer step is valid):

* amplitudes ``a = A0 * softmax(theta)``: positive, and the fixed total ``A0`` (the start's sum) removes
  the one direction the min/max-normalized texture cannot see (a common scale), so amplitudes stay
  identifiable and bounded;
* frequencies ``f = exp(phi)`` (non-periodic octaves only: a periodic octave's period is static);
* z slices as they are; normal-map depth ``exp(psi)``; the tone curve by softplus logits (``tone.py``).

Only what the loss needs is computed: a fit with height targets never builds the normal map or the
render; a fit whose free parameters do not move the noise (amplitudes, tone, depth) with a fixed noise
realization evaluates the noise once (the basis), and with new offsets every step evaluates it forward
only, without differentiating it.

The texture compared with a reference is the normalized, toned height ``tone(normalize_minmax(h))``
(what ``export`` writes), its normal map, or its top-down render, each at the fitting resolution; the
reference is resampled to that resolution by area averaging (``images.resample``) or, for a
fingerprint, taken at that size.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import signal
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from asphaltfit._src import config as config_lib
from asphaltfit._src import files, tone
from asphaltfit._src.errors import UserError
from asphaltfit._src.height import (
    HeightParams,
    check_aliasing,
    combine,
    noise_basis,
    normalize_minmax,
)
from asphaltfit._src.normals import normal_map
from asphaltfit._src.stats import image_stats, stat_distance

__all__ = ["FitState", "Fit", "make_fit", "reference_stats", "run_fit", "FitResult", "TONE_KNOTS"]

TONE_KNOTS = 17
_NONPERIODIC_OFFSET_RANGE = 256.0  # random offsets for GLM octaves: keeps float32 coordinates < 300


class FitState(NamedTuple):
    """Everything the loop carries; a pytree."""

    params: dict  # {name: float array}: unconstrained free parameters (module docstring)
    opt_state: Any  # optax state of ``params``
    step: jax.Array  # () int32, steps taken
    key: jax.Array  # (2,) uint32 PRNG key for random noise realizations


@dataclasses.dataclass(frozen=True)
class Fit:
    """A built fit: pure functions closed over the static problem."""

    init: Callable[[], FitState]
    step: Callable[[FitState], tuple[FitState, dict]]
    decode: Callable[[dict], dict]
    loss: Callable[[dict, jax.Array], tuple[jax.Array, dict]]
    texture: Callable[[dict, jax.Array], jax.Array]
    names: tuple[str, ...]  # metric names, "kind.statistic"
    size: int
    step_refs: Callable[[FitState, Any], tuple[FitState, dict]]  # step with the references as an argument
    refs: tuple  # per target, {statistic: array}: the references ``step`` closes over


def _check_reference_kind(fp: dict, kind: str, path: str):
    if fp.get("kind") != kind:
        raise UserError(path, f"is a {fp.get('kind')} fingerprint, but the target's kind is {kind!r}")


def reference_stats(path: str, kind: str, size: int, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The reference's statistics at ``size`` pixels, from an image or a fingerprint JSON."""
    from asphaltfit._src import fingerprint as fp_lib
    from asphaltfit._src import images

    if str(path).lower().endswith(".json"):
        fp = fp_lib.read_fingerprint(path)
        _check_reference_kind(fp, kind, path)
        stats = fp_lib.stats_at(fp, size)
    else:
        image = images.read_image(path, kind=kind)
        if min(image.shape[:2]) < size:
            warnings.warn(
                f"{path}: reference is {image.shape[1]}x{image.shape[0]}, smaller than the fitting size {size};"
                " it is upsampled, which adds no detail",
                stacklevel=2,
            )
        stats = fp_lib.measure(image, kind, size)
    missing = [n for n in names if n not in stats]
    if missing:
        raise UserError(path, f"has no statistics {missing} at size {size}")
    for n in names:
        if not np.all(np.isfinite(stats[n])):
            raise UserError(path, f"statistic {n!r} is not finite")
    return {n: np.asarray(stats[n]) for n in names}


def _optimizer(fc: config_lib.FitConfig, steps: int) -> optax.GradientTransformation:
    lr = fc.learning_rate
    if fc.schedule == "cosine":
        lr = optax.cosine_decay_schedule(lr, max(steps, 1), alpha=0.05)
    elif fc.schedule == "warmup_cosine":
        lr = optax.warmup_cosine_decay_schedule(0.0, lr, max(1, steps // 10), max(steps, 2), end_value=lr * 0.05)
    make = {"adam": optax.adam, "adamw": optax.adamw, "sgd": optax.sgd, "lamb": optax.lamb}[fc.optimizer]
    return optax.chain(optax.clip_by_global_norm(10.0), make(lr))


def make_fit(
    cfg: config_lib.Config,
    *,
    size: int | None = None,
    steps: int | None = None,
    reference: str | None = None,
    dtype=jnp.float32,
    ref_stats: list[dict[str, np.ndarray]] | None = None,
) -> Fit:
    """Builds the fit described by ``cfg.fit`` (``size``/``steps``/``reference`` override it).

    Raises:
      UserError: the config has no [fit] or no targets, a free parameter that cannot be fitted, or a bad
        reference.
    """
    fc = cfg.fit
    if fc is None:
        raise UserError(cfg.path, "no [fit] table: nothing to fit")
    targets = list(fc.targets)
    if reference is not None:
        if not targets:
            targets = [config_lib.Target(str(Path(reference).resolve()), "height", ())]
        kind = targets[0].kind
        if str(reference).lower().endswith(".json"):
            from asphaltfit._src import fingerprint as fp_lib

            kind = fp_lib.read_fingerprint(reference).get("kind", kind)
        targets[0] = dataclasses.replace(targets[0], reference=str(Path(reference).resolve()), kind=kind)
    if not targets:
        raise UserError(cfg.path, "fit: no [[fit.targets]] and no --reference: nothing to compare with")
    from asphaltfit._src.stats import DEFAULT_STATS

    targets = [
        t if t.weights else dataclasses.replace(t, weights=tuple((n, 1.0) for n in DEFAULT_STATS[t.kind]))
        for t in targets
    ]
    size = int(size or fc.size)
    steps = int(steps or fc.steps)
    spec = cfg.spec
    free = set(fc.free)
    periodic = np.asarray([p > 0 for p in spec.periods])
    if "frequencies" in free and periodic.all():
        raise UserError(
            cfg.path, "fit.free: 'frequencies' but every octave is periodic (periods are whole cells, fixed)"
        )
    if "depth" in free and not any(t.kind in ("normal", "photo") for t in targets):
        raise UserError(cfg.path, "fit.free: 'depth' only matters for normal or photo targets")
    if any(t.kind == "photo" for t in targets):
        raise UserError(cfg.path, "fit: photo targets are not supported yet (use height or normal targets)")
    check_aliasing(spec, [o.frequency for o in cfg.octaves], size)

    if ref_stats is None:
        ref_stats = [reference_stats(t.reference, t.kind, size, tuple(n for n, _ in t.weights)) for t in targets]
    refs = [{n: jnp.asarray(v, dtype) for n, v in r.items()} for r in ref_stats]

    amps0 = np.asarray([o.amplitude for o in cfg.octaves], np.float64)
    if not np.any(amps0 > 0):
        warnings.warn(f"{cfg.path}: all octave amplitudes are zero; the fit starts from equal amplitudes", stacklevel=2)
        amps0 = np.ones_like(amps0)
    total = float(amps0.sum())
    tiny = amps0.max() * 1e-12
    theta0 = np.log(np.maximum(amps0, tiny) / total)
    freq0 = np.asarray([o.frequency for o in cfg.octaves], np.float64)
    z0 = np.asarray([o.z for o in cfg.octaves], np.float64)
    off0 = np.asarray([o.offset for o in cfg.octaves], np.float64).reshape(-1, 2)
    tone0 = tone.logits_from_curve(_resample_curve(cfg.tone, TONE_KNOTS) if cfg.tone else np.linspace(0, 1, TONE_KNOTS))
    depth0 = max(cfg.depth, 1e-6)

    params0: dict[str, np.ndarray] = {"log_amp": theta0}
    if "tone" in free:
        params0["tone"] = tone0
    if "frequencies" in free:
        params0["log_freq"] = np.log(freq0)
    if "z" in free:
        params0["z"] = z0
    if "depth" in free:
        params0["log_depth"] = np.asarray(math.log(depth0))
    params0 = {k: jnp.asarray(v, dtype) for k, v in params0.items()}

    moves_noise = bool(free & {"frequencies", "z"})
    random_real = fc.realization == "random"
    period_arr = jnp.asarray([float(p) for p in spec.periods], dtype)
    off_range = jnp.where(period_arr > 0, period_arr, _NONPERIODIC_OFFSET_RANGE)
    needs_normals = any(t.kind == "normal" for t in targets)
    tx = _optimizer(fc, steps)

    def octave_params(p, key):
        freq = jnp.asarray(freq0, dtype)
        if "log_freq" in p:
            freq = jnp.where(jnp.asarray(periodic), freq, jnp.exp(p["log_freq"]))
        z = p["z"] if "z" in p else jnp.asarray(z0, dtype)
        off = jnp.asarray(off0, dtype)
        if random_real:
            off = jax.random.uniform(key, off.shape, dtype) * off_range[:, None]
        amp = total * jax.nn.softmax(p["log_amp"])
        return HeightParams(amp.astype(dtype), freq, z, off)

    fixed_basis = None
    if not moves_noise and not random_real:
        fixed_basis = noise_basis(octave_params(params0, jax.random.PRNGKey(0)), spec, size)

    def texture(p, key):
        hp = octave_params(p, key)
        if fixed_basis is not None:
            basis = fixed_basis
        elif moves_noise:
            basis = noise_basis(hp, spec, size)
        else:
            basis = jax.lax.stop_gradient(noise_basis(hp, spec, size))
        h = normalize_minmax(combine(hp.amplitude, basis))
        if "tone" in p:
            h = tone.apply_tone(h, tone.curve_from_logits(p["tone"]))
        elif cfg.tone:
            h = tone.apply_tone(h, jnp.asarray(_resample_curve(cfg.tone, len(cfg.tone)), dtype))
        return h

    def loss_refs(p, key, refs):
        h = texture(p, key)
        depth = jnp.exp(p["log_depth"]) if "log_depth" in p else jnp.asarray(depth0, dtype)
        normals = normal_map(h, depth=depth, stencil=cfg.stencil, wrap=cfg.wrap) if needs_normals else None
        dists, total_loss = {}, jnp.zeros((), dtype)
        for t, ref in zip(targets, refs, strict=True):
            image = h if t.kind == "height" else normals
            names = tuple(n for n, _ in t.weights)
            ours = image_stats(image, kind=t.kind, which=names)
            for n, w in t.weights:
                d = stat_distance(n, ours[n], ref[n])
                dists[f"{t.kind}.{n}"] = d
                total_loss = total_loss + w * d
        return total_loss, dists

    names = tuple(f"{t.kind}.{n}" for t in targets for n, _ in t.weights)

    def init() -> FitState:
        return FitState(params0, tx.init(params0), jnp.zeros((), jnp.int32), jax.random.PRNGKey(fc.seed))

    def loss(p, key):
        return loss_refs(p, key, refs)

    def step_refs(state: FitState, refs):
        key, sub = jax.random.split(state.key)
        (value, dists), grads = jax.value_and_grad(loss_refs, has_aux=True)(state.params, sub, refs)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        new_params = optax.apply_updates(state.params, updates)
        leaves = [value] + jax.tree_util.tree_leaves(grads) + jax.tree_util.tree_leaves(new_params)
        ok = jnp.all(jnp.asarray([jnp.all(jnp.isfinite(v)) for v in leaves]))
        # a non-finite step is not taken: the state stays at the last good point and the loop stops
        params = jax.tree_util.tree_map(lambda n, o: jnp.where(ok, n, o), new_params, state.params)
        opt_state = jax.tree_util.tree_map(lambda n, o: jnp.where(ok, n, o), opt_state, state.opt_state)
        metrics = {"loss": value, "finite": ok, **dists}
        return FitState(params, opt_state, state.step + ok.astype(jnp.int32), key), metrics

    step = jax.jit(lambda state: step_refs(state, refs))

    def decode(p) -> dict:
        hp = octave_params(p, jax.random.PRNGKey(0))
        out = {
            "amplitude": [float(v) for v in np.asarray(hp.amplitude)],
            "frequency": [float(v) for v in np.asarray(hp.frequency)],
            "z": [float(v) for v in np.asarray(hp.z)],
        }
        if "tone" in p:
            out["tone"] = [round(float(v), 6) for v in np.asarray(tone.curve_from_logits(p["tone"]))]
        if "log_depth" in p:
            out["depth"] = float(np.exp(np.asarray(p["log_depth"])))
        return out

    return Fit(init, step, decode, loss, texture, names, size, step_refs, tuple(refs))


def _resample_curve(curve, knots: int) -> np.ndarray:
    c = np.asarray(curve, np.float64)
    x = np.linspace(0, 1, len(c))
    return np.interp(np.linspace(0, 1, knots), x, c)


# --- the loop with outputs, checkpoints and resume ----------------------------------------------------


@dataclasses.dataclass
class FitResult:
    fitted: dict  # the fitted config document
    history: list[dict]
    steps: int
    seconds: float
    interrupted: bool
    stopped: str | None  # a message when the fit stopped early (non-finite step)


def replacement_target(cfg: config_lib.Config, reference, kind: str) -> dict:
    """The config's first [[fit.targets]] table with its reference replaced (its weights kept)."""
    target = {"reference": str(Path(reference).resolve()), "kind": kind}
    raw = cfg.doc.get("fit", {}).get("targets", [])
    if raw and isinstance(raw[0], dict) and "weights" in raw[0]:
        target["weights"] = raw[0]["weights"]
    return target


def fitted_document(cfg: config_lib.Config, values: dict, out_dir: Path, targets_override=None) -> dict:
    """The complete config that reproduces the fit's result (``base`` merged in, paths relative)."""
    doc = json.loads(json.dumps(cfg.doc))  # deep copy of plain data
    doc.pop("base", None)
    octs = doc.get("octaves", [])
    for k, o in enumerate(octs):
        o["amplitude"] = round(values["amplitude"][k], 8)
        if not o.get("periodic", False):
            o["frequency"] = round(values["frequency"][k], 10)
        o["z"] = round(values["z"][k], 8)
    if "tone" in values:
        doc["tone"] = {"curve": values["tone"]}
    if "depth" in values:
        doc.setdefault("normal", {})["depth"] = round(values["depth"], 6)
    fit = doc.get("fit")
    if isinstance(fit, dict):
        targets = targets_override if targets_override is not None else fit.get("targets", [])
        for t in targets:
            if isinstance(t.get("reference"), str):
                ref = Path(t["reference"])
                if not ref.is_absolute():
                    ref = (Path(cfg.path).resolve().parent / ref).resolve()
                t["reference"] = os.path.relpath(ref, out_dir.resolve())
        fit["targets"] = targets
    return doc


def _digest(cfg: config_lib.Config, size: int, reference: str | None) -> str:
    doc = json.loads(json.dumps(cfg.doc))
    doc.get("fit", {}).pop("steps", None)
    blob = json.dumps([doc, size, reference], sort_keys=True).encode()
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


class _Progress:
    def __init__(self, total: int, stream=sys.stderr, enabled: bool = True):
        self.total, self.stream, self.enabled = total, stream, enabled
        self.tty = enabled and hasattr(stream, "isatty") and stream.isatty()
        self.last = 0.0
        self.shown = -1

    def update(self, step: int, loss: float, seconds: float, force: bool = False):
        if not self.enabled:
            return
        now = time.monotonic()
        if step == self.shown or (not force and now - self.last < (0.1 if self.tty else 5.0) and step < self.total):
            return
        self.last, self.shown = now, step
        width = 30
        done = int(width * min(step, self.total) / max(self.total, 1))
        line = f"fit [{'#' * done}{'.' * (width - done)}] {step}/{self.total} loss {loss:.4g} {seconds:.1f}s"
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        self.stream.flush()

    def close(self):
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def run_fit(
    cfg: config_lib.Config,
    out_dir: str | os.PathLike,
    *,
    steps: int | None = None,
    size: int | None = None,
    reference: str | None = None,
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
    fit = make_fit(cfg, size=size, steps=total_steps, reference=reference)
    digest = _digest(cfg, fit.size, reference)
    ckpt = out / "checkpoint.npz"
    state = fit.init()
    history: list[dict] = []
    if resume and ckpt.exists():
        state, history = _load_checkpoint(ckpt, state, digest)
    elif resume:
        print(f"asphaltfit: no checkpoint in {out}; starting a new fit", file=sys.stderr)

    stop = {"signal": None}

    def handler(signum, frame):
        stop["signal"] = signum

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)} if _main_thread() else {}
    bar = _Progress(total_steps, enabled=progress)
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
            bar.update(row["step"], row["loss"], row["seconds"])
            if time.monotonic() - last_ckpt >= fc.checkpoint_seconds:
                _save_checkpoint(ckpt, state, history, digest)
                write_history(out / "history.csv", history, fit.names)
                last_ckpt = time.monotonic()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if history:
            bar.update(history[-1]["step"], history[-1]["loss"], history[-1]["seconds"], force=True)
        bar.close()
    _save_checkpoint(ckpt, state, history, digest)
    write_history(out / "history.csv", history, fit.names)
    values = fit.decode(state.params)
    targets_override = None
    if reference is not None:
        kind = fit.names[0].split(".")[0] if fit.names else "height"
        raw_targets = cfg.doc.get("fit", {}).get("targets", [])
        targets_override = [replacement_target(cfg, reference, kind)] + [dict(t) for t in raw_targets[1:]]
    doc = fitted_document(cfg, values, out, targets_override)
    files.write_text(out / "fitted.toml", config_lib.dump_config(doc))
    seconds = history[-1]["seconds"] if history else 0.0
    return FitResult(doc, history, int(state.step), seconds, stop["signal"] is not None, stopped)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()
