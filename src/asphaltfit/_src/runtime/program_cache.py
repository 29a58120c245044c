"""Compiled programs kept on disk whole, so that a repeated command neither traces nor lowers them.

JAX's persistent compilation cache (``compile_cache.py``) saves the XLA compile, but its key is computed
from the lowered program: every command still traces each program in Python and lowers it to StableHLO
before it can look it up. In a warm ``export`` or ``preview`` that was most of the command: tracing and
lowering the noise, the height, the normals, the statistics and the road scene.

``program(fn, static_argnames=...)`` is ``jax.jit(fn, static_argnames=...)``. While :func:`enabled` (the
command line turns it on for the duration of a command, in a ``programs`` folder inside the
compilation cache's; the Python API does only inside ``using(folder)``), a call with concrete arguments
is looked up by a key computed without tracing:

* what the program is made from: the source of every module of this package, and the versions of
  Python, JAX, jaxlib and NumPy;
* where it runs: the platform and its version, the devices, the host CPU's feature flags;
* the settings: ``XLA_FLAGS`` and every JAX configuration value, read at each call;
* the call: the function's module and name, the ``repr`` of each static argument, and the tree
  structure, shape, dtype, weak type and sharding of the dynamic ones.

A hit loads the executable (``jax.experimental.serialize_executable``) and calls it. A miss lowers and
compiles it with JAX's compilation cache off (an executable that JAX loaded from there does not
serialize whole: XLA CPU refused the sort's comparator, and a kept noise program failed when run,
"Function wrapped_gather not found"), then writes it atomically, with an HMAC-SHA256 of its key and bytes
that a load checks (below); a loaded program whose first run fails in XLA is removed and the call goes through
``jax.jit``. A program that XLA cannot serialize leaves an empty ``.unkept`` file, and later runs call it
through ``jax.jit`` (and JAX's cache). A program this process compiled already through ``jax.jit`` is
used as it is and not written. A traced call (inside another ``jit``, ``grad`` or ``vmap``) goes to the
jitted function.

A key is sound only if the program depends on nothing else: so only module-level functions of their
arguments are wrapped (the noise window, the finished height, the normal map and its encoding, the
view geometry and the render, the export's tiled passes, the statistics), and a call is not kept where
a static argument's ``repr`` is no stable value (an object address, a frozenset) or the wrapper's ``cacheable``
refuses it (the statistics: a statistic registered or replaced at run time is code the key does not
cover). A file that cannot be read or loaded is compiled again and rewritten. Entries are never removed
automatically; deleting the folder is always safe.

Integrity: a kept program is a pickle (JAX's ``serialize_executable`` format) of machine code, and loading
one runs what it holds. So a file is loaded only when it carries an HMAC-SHA256, over the format line, the
call's key and the bytes, made with a per-user secret that the cache folder cannot hold: 32 random bytes
in ``$XDG_STATE_HOME/asphaltfit/program-cache.key`` (else ``~/.local/state/asphaltfit/``), made on first
use with mode 0600, and used only while it is a regular file of one name, owned by this user and
readable by no one else. Someone who can write the cache folder (but is not this user) cannot make a
file that passes; a file that fails is not unpickled, is removed where it is ours, and the program is
compiled afresh. A cache file not owned by this user is ignored (and left). Without a usable key,
programs are not kept (a warning says why) and every call goes through ``jax.jit``. This covers the
whole programs only: JAX's own compilation cache, in the folder above, holds compiled code too and has
no such check.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import hmac
import importlib.metadata
import inspect
import os
import pickle
import platform
import secrets
import stat
import sys
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import jax
import numpy as np

from asphaltfit._src.io import files

__all__ = ["enabled", "key_file", "program", "using", "stats"]

_PACKAGE = Path(__file__).resolve().parents[2]  # src/asphaltfit
_FORMAT = b"asphaltfit-program-2\n"  # 1: a SHA-256 of the bytes, which anyone could recompute
_folder: Path | None = None
_secret: bytes | None = None  # the HMAC key while _folder is set
#: Loads, writes and refusals of this process (what the tests read).
stats = {"hits": 0, "misses": 0, "uncached": 0, "bad": 0}
#: XLA compiles of this process (JAX's backend-compile events; with JAX's cache off, each is a real one).
_compiles = [0]


def _count_compiles(event: str, seconds: float, **_) -> None:
    if event == "/jax/core/compile/backend_compile_duration":
        _compiles[0] += 1


jax.monitoring.register_event_duration_secs_listener(_count_compiles)


def enabled() -> Path | None:
    """The folder in use, or ``None`` while programs are not kept."""
    return _folder


@contextlib.contextmanager
def using(folder: str | os.PathLike | None) -> Iterator[Path | None]:
    """Keeps programs in ``folder`` (``None``: not at all) for the duration of the ``with`` block; not at
    all where the secret key cannot be used (module docstring: a warning says why)."""
    global _folder, _secret
    previous = _folder, _secret
    path = secret = None
    if folder is not None:
        path = Path(folder)
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError:
            path = None
    if path is not None:
        secret = _read_secret(key_file())
        if isinstance(secret, str):
            warnings.warn(f"compiled programs are not kept: {secret}", stacklevel=1)
            path = secret = None
    _folder, _secret = path, secret
    try:
        yield path
    finally:
        _folder, _secret = previous


def key_file(environ=None) -> Path:
    """The secret key's file (module docstring), outside every cache folder."""
    env = os.environ if environ is None else environ
    base = Path(env["XDG_STATE_HOME"]).expanduser() if env.get("XDG_STATE_HOME") else Path.home() / ".local" / "state"
    return base / "asphaltfit" / "program-cache.key"


_KEY_BYTES = 32


@functools.cache
def _read_secret(path: Path) -> bytes | str:
    """The secret key in ``path`` (made there if missing), or why it cannot be used."""
    for _ in range(2):
        try:
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        except FileNotFoundError:
            why = _make_secret(path)
            if why:
                return why
            continue
        except OSError as e:
            return f"{path}: {e.strerror or e}"
        try:
            info = os.fstat(fd)
            if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:
                return f"{path} is not a regular file of one name"
            if info.st_uid != os.geteuid() or info.st_mode & 0o077:
                return f"{path} must be this user's and readable by no one else (chmod 600)"
            data = os.read(fd, _KEY_BYTES + 1)
        finally:
            os.close(fd)
        return data if len(data) == _KEY_BYTES else f"{path} does not hold a key of {_KEY_BYTES} bytes"
    return f"{path} could not be made"


def _make_secret(path: Path) -> str:
    """Makes the key file, mode 0600, all at once (a second process racing to make it uses the first's);
    returns why it could not, or ``""``."""
    try:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
        try:
            os.write(fd, secrets.token_bytes(_KEY_BYTES))
            os.fsync(fd)
        finally:
            os.close(fd)
        try:
            os.link(tmp, path)  # the whole key appears at once, or another process's is there already
        except FileExistsError:
            pass
        finally:
            os.unlink(tmp)
    except OSError as e:
        return f"{path}: cannot make the key ({e.strerror or e})"
    return ""


def _mac(secret: bytes, key: bytes, body: bytes) -> bytes:
    return hmac.new(secret, _FORMAT + key + body, hashlib.sha256).digest()


@functools.cache
def _environment() -> bytes:
    """What a compiled program is made from and runs on (module docstring), hashed once a process."""
    h = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*.py")):
        h.update(str(path.relative_to(_PACKAGE)).encode())
        h.update(path.read_bytes())
    devices = jax.devices()
    backend = devices[0].client
    parts = (
        sys.version,
        jax.__version__,
        importlib.metadata.version("jaxlib"),
        np.__version__,
        platform.machine(),
        _cpu_flags(),
        backend.platform,
        backend.platform_version,
        tuple((d.id, d.device_kind) for d in devices),
    )
    h.update(repr(parts).encode())
    return h.digest()


def _settings() -> bytes:
    """``XLA_FLAGS`` and every JAX configuration value, read at each call: a value may change in a
    process, or for a block of it (``with jax.enable_x64(True)``; ``jax.config.values`` reads those)."""
    return repr((os.environ.get("XLA_FLAGS", ""), sorted((k, repr(v)) for k, v in jax.config.values.items()))).encode()


def _cpu_flags() -> str:
    """The host CPU's feature flags (Linux), which XLA CPU compiles for."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    return line.strip()
    except OSError:
        pass
    return platform.processor()


def _key(where: str, fixed: dict, dyn_args: tuple, dyn_kwargs: dict) -> bytes | None:
    """The key of a call of ``where`` (module and name) with static arguments ``fixed`` (by name) and these
    dynamic ones (module docstring); None where a static argument's ``repr`` is no stable value: it holds
    an object address, or a frozenset (whose order follows string hashes, salted per process: every run
    would miss, and compile afresh)."""
    described = repr(sorted(fixed.items()))
    if " at 0x" in described or "frozenset(" in described:
        return None
    leaves, tree = jax.tree_util.tree_flatten((dyn_args, dyn_kwargs))
    h = hashlib.sha256(_environment())
    h.update(_settings())
    h.update(f"{where}\n{described}\n{tree}\n".encode())
    for x in leaves:
        h.update(_aval(x).encode())
    return h.digest()


def _aval(x) -> str:
    aval = jax.typeof(x)  # shape, dtype, weak type
    sharding = getattr(x, "sharding", None) if isinstance(x, jax.Array) else None
    return f"{aval!r}|{sharding!r}"


def program(
    fn: Callable | None = None,
    *,
    static_argnames: tuple[str, ...] = (),
    static_argnums: tuple[int, ...] = (),
    cacheable: Callable[[dict], bool] | None = None,
):
    """``jax.jit(fn, static_argnames=..., static_argnums=...)``, whose concrete calls load and keep their
    compiled program while :func:`enabled` (module docstring); a decorator with or without arguments.

    ``cacheable(static)``: given the static arguments by name, whether this call's program may be kept.
    The jitted function is the result's ``jitted``.
    """
    if fn is None:
        return functools.partial(
            program, static_argnames=static_argnames, static_argnums=static_argnums, cacheable=cacheable
        )
    # None, not (): JAX then infers each from the other through the signature, as jax.jit(fn, one=...) does
    jitted = jax.jit(fn, static_argnames=static_argnames or None, static_argnums=static_argnums or None)
    sig = inspect.signature(fn)
    names = list(sig.parameters)
    static = frozenset(static_argnames) | {names[i] for i in static_argnums}
    where = f"{fn.__module__}.{fn.__qualname__}"
    loaded: dict[bytes, object] = {}

    @functools.wraps(fn)
    def call(*args, **kwargs):
        if _folder is None:
            return jitted(*args, **kwargs)
        bound = sig.bind(*args, **kwargs)
        bound.apply_defaults()
        fixed = {k: v for k, v in bound.arguments.items() if k in static}
        dyn_args = tuple(v for k, v in zip(names, bound.args, strict=False) if k not in static)
        dyn_kwargs = {k: v for k, v in bound.kwargs.items() if k not in static}
        if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves((dyn_args, dyn_kwargs))):
            return jitted(*args, **kwargs)
        key = _key(where, fixed, dyn_args, dyn_kwargs)
        if key is None or (cacheable is not None and not cacheable(fixed)):
            stats["uncached"] += 1
            return jitted(*args, **kwargs)
        compiled = loaded.get(key)
        if compiled is None:
            path = _folder / f"{key.hex()}.program"
            compiled = _load(path, key)
            if compiled is None:
                if path.with_suffix(".unkept").exists():  # it cannot be kept: JAX's cache, as before
                    stats["uncached"] += 1
                    return jitted(*args, **kwargs)
                compiles = _compiles[0]
                with _compiling_afresh():
                    compiled = jitted.lower(*bound.args, **bound.kwargs).compile()
                if _compiles[0] > compiles:
                    _store(path, key, compiled)
                    stats["misses"] += 1
                else:  # JAX handed back a program this process had compiled, maybe loaded from its cache
                    stats["uncached"] += 1
            else:
                try:  # its first run: a kept program that does not run (XLA could not load it whole) ...
                    out = jax.block_until_ready(compiled(*dyn_args, **dyn_kwargs))  # errors surface here
                except jax.errors.JaxRuntimeError:  # ... is removed, and this call goes through jax.jit
                    stats["bad"] += 1
                    with contextlib.suppress(OSError):
                        path.unlink()
                    return jitted(*args, **kwargs)
                stats["hits"] += 1
                loaded[key] = compiled
                return out
            loaded[key] = compiled
        return compiled(*dyn_args, **dyn_kwargs)

    call.jitted = jitted
    for name in ("lower", "trace", "eval_shape", "clear_cache", "_cache_size"):
        setattr(call, name, getattr(jitted, name))
    return call


@contextlib.contextmanager
def _compiling_afresh():
    """JAX's persistent compilation cache off for the compiles inside: an executable that JAX loaded from
    it does not serialize whole (on XLA CPU, kept so, the noise program failed when run: "Function
    wrapped_gather not found"), so a program to keep is compiled from its source. That compile is not
    written to JAX's cache; this one keeps it."""
    from jax.experimental.compilation_cache.compilation_cache import reset_cache

    was = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    reset_cache()  # JAX decides once a process whether its cache is in use: decide again, now and after
    try:
        yield
    finally:
        jax.config.update("jax_enable_compilation_cache", was)
        reset_cache()


def _load(path: Path, key: bytes):
    """The compiled program of ``key`` in ``path``, or ``None`` where there is none or it cannot be used:
    a file not owned by this user is left alone; one of ours whose HMAC fails is removed, unread."""
    from jax.experimental.serialize_executable import deserialize_and_load

    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except FileNotFoundError:
        return None
    except OSError:  # a symlink (ELOOP), unreadable
        stats["bad"] += 1
        return None
    with os.fdopen(fd, "rb") as f:  # checked and read through one descriptor: what is checked is what is read
        info = os.fstat(f.fileno())
        if not stat.S_ISREG(info.st_mode) or info.st_uid != os.geteuid():
            stats["bad"] += 1
            return None
        data = f.read()
    head, mac, body = data[: len(_FORMAT)], data[len(_FORMAT) : len(_FORMAT) + 32], data[len(_FORMAT) + 32 :]
    if _secret is None or head != _FORMAT or not hmac.compare_digest(mac, _mac(_secret, key, body)):
        stats["bad"] += 1
        with contextlib.suppress(OSError):
            path.unlink()
        return None
    try:
        payload, in_tree, out_tree = pickle.loads(body)
        return deserialize_and_load(payload, in_tree, out_tree)
    except Exception:  # a file of another JAX, or damaged in a way its digest did not catch
        stats["bad"] += 1
        return None


def _store(path: Path, key: bytes, compiled) -> None:
    """Writes ``compiled`` to ``path``. A program that XLA cannot serialize (as it refused the sort of an
    executable loaded from JAX's cache: "`LessThan` is not serializable"; compiled afresh, every program
    wrapped today serializes) gets an empty ``.unkept`` file instead, so that later runs call it through
    ``jax.jit`` and JAX's cache rather than compile it afresh each time; a failed write is skipped (the
    next run tries again)."""
    from jax.experimental.serialize_executable import serialize

    try:
        body = pickle.dumps(serialize(compiled), protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # JaxRuntimeError (UNIMPLEMENTED), ValueError, NotImplementedError, PicklingError
        body = None
    with contextlib.suppress(OSError):
        if body is None:
            files.write_bytes(path.with_suffix(".unkept"), b"")
        else:
            files.write_bytes(path, _FORMAT + _mac(_secret, key, body) + body)
