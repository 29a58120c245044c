"""Atomic output: every file asphaltfit writes goes to a temporary file in the same folder, then is renamed.

A crash or Ctrl-C mid-write leaves either the old file or the new one, never a partial file.

Temporaries are named ``.<name>.<pid>-<random>.tmp`` (``TEMP_PATTERN``): hidden, beside their target,
and carrying the id of the process writing them; a target name longer than ``TEMP_NAME_KEEP`` bytes is
replaced there by 16 hex digits of its SHA-256, so that the temporary of any name the file system allows
(255 bytes) is a legal name too. A process killed with SIGKILL cannot remove its
temporaries; the next write to that folder does (``sweep_stale``: ours, whose process is gone).

``output_folder(path)`` holds an exclusive lock on an output folder (``fcntl.flock`` on
``.asphaltfit.lock`` inside it, released by the kernel when the process dies, however it dies), so two
commands writing into one folder cannot interleave: the second gets a ``UserError`` naming the first.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import os
import re
import secrets
from collections.abc import Iterator
from pathlib import Path

from asphaltfit._src.errors import UserError

try:
    import fcntl
except ImportError:  # not POSIX: no folder lock
    fcntl = None

__all__ = ["atomic_path", "naming", "output_folder", "save_image", "sweep_stale", "sync", "write_bytes", "write_text"]

#: Our temporaries: ``.<target name>.<pid>-<8 hex digits>.tmp``.
TEMP_PATTERN = re.compile(r"^\..+\.(?P<pid>[0-9]+)-[0-9a-f]{8}\.tmp$")
LOCK_NAME = ".asphaltfit.lock"
#: Target names up to this many bytes appear whole in their temporary's name; longer ones by their hash.
TEMP_NAME_KEEP = 64


def _temp_name(name: str) -> str:
    """``.<name>.<pid>-<8 random hex digits>.tmp``, ``name`` hashed when longer than ``TEMP_NAME_KEEP`` bytes."""
    encoded = os.fsencode(name)
    if len(encoded) > TEMP_NAME_KEEP:
        name = hashlib.sha256(encoded).hexdigest()[:16]
    return f".{name}.{os.getpid()}-{secrets.token_hex(4)}.tmp"


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def sweep_stale(folder: str | os.PathLike) -> list[Path]:
    """Removes the temporaries of ours (``TEMP_PATTERN``) in ``folder`` whose writing process is gone.

    Returns:
      The paths removed. Files of other names, and temporaries of live processes, are left alone.
    """
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        m = TEMP_PATTERN.match(entry.name)
        if m is None or _alive(int(m["pid"])):
            continue
        with contextlib.suppress(FileNotFoundError, IsADirectoryError, PermissionError):
            os.unlink(entry.path)
            removed.append(Path(entry.path))
    return removed


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yields a temporary path beside ``path``; on success renames it onto ``path``, else removes it."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a folder, not a file", str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale(path.parent)
    while True:
        tmp = path.parent / _temp_name(path.name)
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))  # the umask applies
            break
        except FileExistsError:  # 1 in 4e9: draw again
            continue
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


@contextlib.contextmanager
def naming(path: str | os.PathLike) -> Iterator[None]:
    """Gives ``path`` as the file name of an ``OSError`` raised in the block that names none (a write's
    ``ENOSPC``, an ``fsync``'s ``EINVAL``), so that its one-line message says which file failed."""
    try:
        yield
    except OSError as e:
        if e.filename is None:
            e.filename = str(path)
        raise


def sync(f) -> None:
    """Flushes an open file and fsyncs it: call before its ``atomic_path`` is renamed."""
    f.flush()
    os.fsync(f.fileno())


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Writes ``data`` to ``path`` atomically (fsync before the rename)."""
    with atomic_path(path) as tmp, naming(path):
        with open(tmp, "wb") as f:
            f.write(data)
            sync(f)


def write_text(path: str | os.PathLike, text: str) -> None:
    """Writes UTF-8 ``text`` to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))


def save_image(path: str | os.PathLike, image, **pil_kwargs) -> None:
    """Saves a PIL image atomically; the format comes from ``path``'s suffix."""
    buf = io.BytesIO()
    fmt = Path(path).suffix.lstrip(".").upper()
    fmt = {"JPG": "JPEG", "TIF": "TIFF"}.get(fmt, fmt)
    image.save(buf, format=fmt, **pil_kwargs)
    write_bytes(path, buf.getvalue())


@contextlib.contextmanager
def output_folder(path: str | os.PathLike, *, flag: str = "--out") -> Iterator[Path]:
    """Creates the folder ``path`` if needed and holds an exclusive lock on it while the block runs.

    Stale temporaries in it are swept first (``sweep_stale``). The lock file ``.asphaltfit.lock`` is
    removed on the way out, and so is the folder if this call created it and nothing was written in it
    (a command refused before its first output leaves no empty folder behind).

    Raises:
      UserError: ``path`` is a file, cannot be created, or another process holds its lock (the message
        names ``flag`` and that process).
    """
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise UserError(str(folder), f"is a file; {flag} names the output folder")
    created = not folder.exists()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(str(folder), f"cannot create the output folder ({e.strerror or e})") from None
    sweep_stale(folder)
    if fcntl is None:
        yield folder
        return
    lock = folder / LOCK_NAME
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise UserError(str(folder), f"cannot write in the output folder ({e.strerror or e})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "?"
            os.close(fd)
            raise UserError(
                str(folder), f"another asphaltfit (pid {holder}) is writing here; wait for it or choose another {flag}"
            ) from None
        # the holder before us may have removed the file between our open and our lock: lock the file
        # that is there now
        try:
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield folder
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(lock)
        os.close(fd)
        if created:
            with contextlib.suppress(OSError):  # not empty: keep it
                folder.rmdir()
