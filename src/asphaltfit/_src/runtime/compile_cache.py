"""JAX's persistent compilation cache, so a repeated command does not compile the same programs again.

XLA compiles every jitted program on first use; on 2 CPU cores the fit step, the statistics, the noise
and the render take most of a short command's time. JAX can keep the compiled executables on disk,
keyed by the program, its shapes, the JAX/XLA version and the device: a second ``asphaltfit fit``,
``export`` or ``preview`` of the same config (or of another config with the same structure and size)
loads them instead. Only the XLA compile is saved: each run still traces and lowers every program
to find it (``program_cache.py`` keeps the texture programs whole, so that a repeated command skips that).

The folder (first match):

* ``ASPHALTFIT_CACHE_DIR``, if set;
* ``$XDG_CACHE_HOME/asphaltfit/jax``, if ``XDG_CACHE_HOME`` is set;
* ``~/.cache/asphaltfit/jax``.

``ASPHALTFIT_NO_CACHE=1`` (or the command line's ``--no-cache``) turns it off. The command line turns
the cache on at start; the Python API leaves JAX's configuration alone unless you call
:func:`enable_compilation_cache` yourself. Nothing is cleaned automatically; deleting the folder is
always safe.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

__all__ = ["default_cache_dir", "enable_compilation_cache", "MIN_COMPILE_SECONDS"]

#: Programs that compile faster than this are not written (JAX's default is 1 s, which would leave out
#: most of ours: each compiles in 0.05-0.7 s on 2 cores, and together they are most of a command's time).
MIN_COMPILE_SECONDS = 0.05


def default_cache_dir(environ=None) -> Path | None:
    """The cache folder (module docstring), or ``None`` when ``ASPHALTFIT_NO_CACHE`` is set to 1."""
    env = os.environ if environ is None else environ
    if env.get("ASPHALTFIT_NO_CACHE", "") not in ("", "0"):
        return None
    if env.get("ASPHALTFIT_CACHE_DIR"):
        return Path(env["ASPHALTFIT_CACHE_DIR"]).expanduser()
    base = Path(env["XDG_CACHE_HOME"]).expanduser() if env.get("XDG_CACHE_HOME") else Path.home() / ".cache"
    return base / "asphaltfit" / "jax"


def enable_compilation_cache(
    path: str | os.PathLike | None = None, *, min_compile_seconds: float = MIN_COMPILE_SECONDS
) -> Path | None:
    """Points JAX's persistent compilation cache at ``path`` (default :func:`default_cache_dir`).

    Call it before the first compilation (JAX reads the setting when it first compiles). A folder that
    cannot be created leaves the cache off (the command still runs, compiling as usual).

    Args:
      path: the folder; ``None`` for :func:`default_cache_dir` (which may say the cache is off).
      min_compile_seconds: keyword-only; programs compiling faster than this are not stored.

    Returns:
      The folder in use, or ``None`` when the cache is off.

    Example::

        from asphaltfit._src.runtime.compile_cache import enable_compilation_cache
        enable_compilation_cache()          # ~/.cache/asphaltfit/jax
    """
    folder = default_cache_dir() if path is None else Path(path)
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_seconds))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder
