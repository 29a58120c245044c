"""Batch fits: one fit per reference, vmapped over references and sharded over the available devices.

A material library fits many references with the same octave structure. The fit step is ``vmap``-ed over
a leading batch axis of the state and of the reference statistics; the batch is laid out over a 1-D
device mesh (``jax.sharding.Mesh``, axis ``"batch"``) with ``NamedSharding(mesh, P("batch"))`` and
``jax.shard_map`` runs each device's slice of references on that device; no home-made scheduler. The batch is padded
to a multiple of the device count by repeating the last reference (the padding is dropped).

On one host with several GPUs the devices are found automatically; across hosts, call
``jax.distributed.initialize()`` first (``asphaltfit fit`` does when ``ASPHALTFIT_DISTRIBUTED=1``), and
every host runs the same command. For testing on a CPU, ``XLA_FLAGS=--xla_force_host_platform_device_count=4``
makes four CPU devices.
"""

from __future__ import annotations

import contextlib
import glob
import os
import sys
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from asphaltfit._src.config import document as config_lib
from asphaltfit._src.core.errors import UserError
from asphaltfit._src.fit import checkpoint
from asphaltfit._src.fit.fit_loop import (
    COMPILING_USUALLY,
    MEASURING_USUALLY,
    fitted_document,
    replacement_target,
    write_history,
)
from asphaltfit._src.fit.step import make_fit
from asphaltfit._src.io import files, inputs
from asphaltfit._src.references.reference import reference_stats
from asphaltfit._src.runtime import interrupts
from asphaltfit._src.runtime.progress import Progress

__all__ = ["expand_references", "run_batch_fit", "batch_mesh"]

_SUFFIXES = (".json", ".png", ".jpg", ".jpeg", ".tif", ".tiff", ".npy")


def expand_references(spec: str) -> list[Path]:
    """A folder (its images and fingerprints), a glob pattern, or one file -> sorted reference paths."""
    p = Path(spec)
    if p.is_dir():
        out = sorted(q for q in p.iterdir() if q.suffix.lower() in _SUFFIXES and q.is_file())
        where = f"folder {p}"
    elif any(ch in spec for ch in "*?["):
        out = sorted(Path(q) for q in glob.glob(spec) if Path(q).suffix.lower() in _SUFFIXES)
        where = f"pattern {spec!r}"
    else:
        return [p]
    if not out:
        raise UserError(spec, f"no references (images or fingerprint JSONs) in {where}")
    names = [q.stem for q in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UserError(spec, f"references share the names {dup}; outputs are written per name")
    return out


def batch_mesh(devices=None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: all), axis name ``"batch"``."""
    devices = list(devices if devices is not None else jax.devices())
    return Mesh(np.asarray(devices), ("batch",))


def run_batch_fit(
    cfg: config_lib.Config,
    references: list[Path],
    out_dir: str | os.PathLike,
    *,
    steps: int | None = None,
    size: int | None = None,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
    devices=None,
    interrupt: interrupts.Interrupt | None = None,
) -> dict:
    """Fits ``cfg`` to each reference at once; writes ``out_dir/<name>/fitted.toml``, ``history.csv`` and
    ``checkpoint.npz``.

    Each reference's fit is checkpointed in its folder every ``fit.checkpoint_seconds`` like a single
    fit's (``checkpoint.py``), so ``resume=True`` continues each from its own checkpoint (a reference
    without one starts from scratch; one already at ``steps`` waits for the others). A signal
    (``interrupt``; by default SIGINT/SIGTERM are taken for the fit's duration) stops after the
    current step and writes every reference's outputs; a failed write stops it likewise, the last good
    checkpoints kept.

    Returns:
      ``{"names": [...], "states": the final batched FitState (sharded), "history": {name: rows},
      "mesh": the Mesh, "seconds": float, "interrupted": bool, "write_error": "PATH: reason" or None}``.

    Raises:
      UserError: no ``[fit]``, several targets, or (without ``resume`` or ``force``) a reference folder
        holding another fit's checkpoint.
    """
    with contextlib.ExitStack() as stack:
        if interrupt is None:
            interrupt = stack.enter_context(interrupts.deferred())
        return _run_batch_fit(cfg, references, Path(out_dir), steps, size, resume, force, progress, devices, interrupt)


@jax.jit
def _keep_finished(old, new, total):
    """``new`` where a reference had steps left before this step, ``old`` where it had reached ``total``."""
    live = old.step < total  # [B]

    def pick(a, b):
        return jnp.where(live.reshape(live.shape + (1,) * (a.ndim - 1)), b, a)

    return jax.tree_util.tree_map(pick, old, new)


def _run_batch_fit(cfg, references, out, steps, size, resume, force, progress, devices, interrupt) -> dict:
    fc = cfg.fit
    if fc is None:
        raise UserError(cfg.path, "no [fit] table: nothing to fit")
    if len(fc.targets) > 1:
        raise UserError(
            cfg.path, "a batch fit replaces the config's one target by each reference; this config has several"
        )
    kind = fc.targets[0].kind if fc.targets else "height"
    size = int(size or fc.size)
    steps = int(steps or fc.steps)
    if fc.search:  # one structure (and one pattern, the config's) for the whole vmapped batch
        warnings.warn(f"{cfg.path}: fit.search applies to single fits; a batch fit keeps every layer", stacklevel=2)
    names = [r.stem for r in references]
    folders = [out / name for name in names]
    # the loop stops on a signal, rather than raising; piped, a line per phase (progress.py)
    bar = Progress(steps, "batch fit", enabled=progress, lines=True)
    try:
        return _run_batch(
            cfg, references, kind, size, steps, names, folders, resume, force, progress, devices, interrupt, bar
        )
    finally:
        bar.close()


def _run_batch(cfg, references, kind, size, steps, names, folders, resume, force, progress, devices, interrupt, bar):
    """The batch fit after the checks, its progress shown on ``bar`` (closed by the caller)."""
    fc = cfg.fit
    bar.phase("measuring the references, evaluating the noise", usually=MEASURING_USUALLY)
    first = make_fit(cfg, size=size, steps=steps, reference=str(references[0]))
    weights_names = tuple(n.split(".", 1)[1] for n in first.names)
    stats = []
    for r in references:
        stats.append(reference_stats(str(r), kind, size, weights_names))
        interrupt.check()  # before the first step: nothing to keep yet
    digests = [checkpoint.fit_digest(cfg, first.size, str(inputs.resolve(r))) for r in references]
    for folder, digest in zip(folders, digests, strict=True):
        checkpoint.check_overwrite(folder / "checkpoint.npz", digest, resume=resume, force=force)

    state0 = first.init()
    starts, history = [], {}
    for name, folder, digest in zip(names, folders, digests, strict=True):
        ckpt = folder / "checkpoint.npz"
        if resume and ckpt.exists():
            state, rows = checkpoint.load_checkpoint(ckpt, state0, digest)
        else:
            state, rows = state0, []
        starts.append(state)
        history[name] = rows

    mesh = batch_mesh(devices)
    n_dev = mesh.devices.size
    b = len(stats)
    padded = b + (-b) % n_dev
    stats = stats + [stats[-1]] * (padded - b)
    starts = starts + [starts[-1]] * (padded - b)
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    dtype = first.refs[0][weights_names[0]].dtype
    refs = ({n: jnp.stack([jnp.asarray(s[n], dtype) for s in stats]) for n in weights_names},)
    states = jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *starts)
    states, refs = jax.device_put((states, refs), sharding)
    # shard_map: each device steps its own slice of references (vmapped); no cross-device collectives.
    # check_vma off: the octave sum's hand-written gradient (height._weighted_sum) returns a cotangent
    # for the noise basis that varies over the batch while the basis, a constant here, does not; the
    # check refuses that type, and nothing reads the cotangent.
    spec = PartitionSpec("batch")
    local = jax.shard_map(jax.vmap(first.step_refs), mesh=mesh, in_specs=(spec, spec), out_specs=spec, check_vma=False)
    step = jax.jit(local, in_shardings=(sharding, sharding), out_shardings=sharding)
    total = jnp.int32(steps)

    def write_all(states) -> None:
        host = jax.device_get(states)
        for i, (name, folder, digest) in enumerate(zip(names, folders, digests, strict=True)):
            one = jax.tree_util.tree_map(lambda x, i=i: x[i], host)
            checkpoint.save_checkpoint(folder / "checkpoint.npz", one, history[name], digest)
            write_history(folder / "history.csv", history[name], first.names)

    bar.phase("compiling the fit step", usually=COMPILING_USUALLY)
    t0 = time.perf_counter()
    offsets = {name: (rows[-1]["seconds"] if rows else 0.0) for name, rows in history.items()}
    last_ckpt = time.monotonic()
    write_error = None
    try:
        while int(np.min(np.asarray(jax.device_get(states.step))[:b])) < steps and not interrupt.requested:
            new, m = step(states, refs)
            live = np.asarray(jax.device_get(states.step)) < steps
            states = _keep_finished(states, new, total)
            m = jax.device_get(m)
            secs = time.perf_counter() - t0
            for i, name in enumerate(names):
                if not live[i] or not bool(m["finite"][i]):
                    continue
                row = {"step": len(history[name]) + 1, "loss": float(m["loss"][i]), "seconds": offsets[name] + secs}
                row.update({k: float(m[k][i]) for k in first.names})
                history[name].append(row)
            bar.update(min(len(history[n]) for n in names), mean_loss=f"{float(np.mean(m['loss'][:b])):.4g}")
            if time.monotonic() - last_ckpt >= fc.checkpoint_seconds:
                try:
                    write_all(states)
                except OSError as e:  # the state stays in memory; stop with the last good checkpoints
                    write_error = f"{e.filename}: {e.strerror or e}"
                    break
                last_ckpt = time.monotonic()
    finally:
        bar.close()
    params = jax.device_get(states.params)
    if write_error is None:
        try:
            write_all(states)
            for i, (folder, ref) in enumerate(zip(folders, references, strict=True)):
                values = first.decode({k: jnp.asarray(v[i]) for k, v in params.items()})
                doc = fitted_document(cfg, values, folder, [replacement_target(cfg, ref, kind)])
                files.write_text(folder / "fitted.toml", config_lib.dump_config(doc))
        except OSError as e:
            write_error = f"{e.filename}: {e.strerror or e}"
    if progress:
        secs = time.perf_counter() - t0
        print(f"batch: {b} references on {n_dev} device(s), {steps} steps in {secs:.1f} s", file=sys.stderr)
    return {
        "names": names,
        "states": states,
        "history": history,
        "mesh": mesh,
        "seconds": time.perf_counter() - t0,
        "interrupted": interrupt.requested,
        "write_error": write_error,
    }
