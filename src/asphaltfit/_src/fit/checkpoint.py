"""Checkpoints of a fit: the whole ``FitState`` and the history, in one ``.npz``, tagged with what they belong to.

A checkpoint records a digest of the fit it belongs to (``fit_digest``: the config less its step count, the
fitting size and the reference), so that ``--resume`` refuses another fit's checkpoint and a new fit
refuses to overwrite one (``check_overwrite``) unless forced. Files are written atomically
(``files.write_bytes``); the state is stored leaf by leaf (``leaf0`` ...), loaded with no pickle.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from asphaltfit._src.config import document as config_lib
from asphaltfit._src.core.errors import UserError
from asphaltfit._src.core.safe_text import terminal_text
from asphaltfit._src.fit.step import FitState
from asphaltfit._src.io import files, inputs

__all__ = ["check_overwrite", "fit_digest", "load_checkpoint", "read_digest", "save_checkpoint"]


def fit_digest(cfg: config_lib.Config, size: int, reference: str | None, kind: str | None = None) -> str:
    """What a checkpoint must belong to: the config (its step count aside), the fitting size, reference and
    the reference's kind when given on the command line."""
    doc = config_lib.config_document(dataclasses.replace(cfg, fit=dataclasses.replace(cfg.fit, steps=1)))
    blob = json.dumps([doc, size, reference] + ([kind] if kind else []), sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def save_checkpoint(path: Path, state: FitState, history: list[dict], digest: str) -> None:
    """Writes ``state`` and ``history`` to ``path`` atomically, tagged with ``digest``."""
    leaves = jax.tree_util.tree_leaves(state)
    buf = io.BytesIO()
    np.savez(
        buf,
        digest=np.asarray(digest),
        history=np.asarray(json.dumps(history)),
        **{f"leaf{i}": np.asarray(v) for i, v in enumerate(leaves)},
    )
    files.write_bytes(path, buf.getvalue())


def load_checkpoint(path: Path, template: FitState, digest: str) -> tuple[FitState, list[dict]]:
    """The state (shaped and typed as ``template``) and history in ``path``.

    Raises:
      UserError: another fit's checkpoint, an unreadable one, or one holding NaN or infinite values (a fit
        never writes those: it stops at the last finite parameters).
    """
    try:
        with inputs.open_input(path, what="checkpoint") as f, np.load(f, allow_pickle=False) as z:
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
    bad = sum(int(np.size(a) - np.count_nonzero(np.isfinite(a))) for a in leaves if np.asarray(a).dtype.kind in "fc")
    if bad:
        raise UserError(
            str(path), f"checkpoint holds {bad} NaN or infinite values (a damaged file); remove it or drop --resume"
        )
    leaves = [jnp.asarray(a, dtype=jnp.asarray(b).dtype) for a, b in zip(leaves, leaves_t, strict=True)]
    return jax.tree_util.tree_unflatten(treedef, leaves), history


def read_digest(path: Path) -> str | None:
    """The digest a checkpoint file records, or ``None`` when it cannot be read as one."""
    try:
        with inputs.open_input(path, what="checkpoint") as f, np.load(f, allow_pickle=False) as z:
            return str(z["digest"])
    except Exception:  # corrupt, truncated, foreign file
        return None


def check_overwrite(ckpt: Path, digest: str, *, resume: bool, force: bool) -> None:
    """Refuses to start a new fit over the checkpoint of another fit (``force`` allows it)."""
    if resume or force or not ckpt.exists():
        return
    if read_digest(ckpt) != digest:
        raise UserError(
            str(ckpt),
            "holds the checkpoint of another config, size or reference; choose another --out,"
            " or replace it with --force",
        )
    print(
        f"asphaltfit: starting over in {terminal_text(ckpt.parent)}: its checkpoint of this fit will be replaced"
        " (--resume continues it instead)",
        file=sys.stderr,
    )
