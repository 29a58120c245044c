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
The lock file is opened without following a symlink; a symlink, hard link or special file in its place
is removed (the name only: what it points to is never opened) and a lock file of ours made instead.

What an output may replace (``check_target``, before a temporary is made and again before each rename):
a regular file or a symlink, never a folder, a device node, a FIFO or a socket (``os.replace`` onto
``/dev/null`` as root replaces the device), never the empty path, and never a file that the command
reads: the paths given to ``reading(...)`` for the block, compared by resolved path and by
``os.path.samefile`` (a hard link is the same file).

``transaction()`` commits several files together: the temporaries of the ``atomic_path`` s given it are
renamed onto their names only when the ``with`` block ends without an error, and an error during
those renames puts back the files already replaced (each old file is kept under a second name, a hard
link named as a temporary of ours, until the last rename), so the set is all old or all new.
"""

from __future__ import annotations

import contextlib
import contextvars
import errno
import hashlib
import io
import os
import re
import secrets
import stat
from collections.abc import Iterator
from pathlib import Path

from asphaltfit._src.core.errors import UserError

try:
    import fcntl
except ImportError:  # not POSIX: no folder lock
    fcntl = None

__all__ = [
    "Transaction",
    "atomic_path",
    "check_target",
    "naming",
    "output_folder",
    "reading",
    "save_image",
    "sweep_stale",
    "sync",
    "transaction",
    "write_bytes",
    "write_text",
]

#: Our temporaries: ``.<target name>.<pid>-<8 hex digits>.tmp``.
TEMP_PATTERN = re.compile(r"^\..+\.(?P<pid>[0-9]+)-[0-9a-f]{8}\.tmp$")
LOCK_NAME = ".asphaltfit.lock"
#: The paths the running block reads (``reading``): no output replaces them.
_INPUTS: contextvars.ContextVar[tuple[Path, ...]] = contextvars.ContextVar("asphaltfit_inputs", default=())


@contextlib.contextmanager
def reading(*paths: str | os.PathLike | None) -> Iterator[None]:
    """Marks ``paths`` (``None`` s skipped) as inputs of the block: ``check_target`` refuses to write over
    any of them, in this thread and context, until the block ends.

    Example::

        with files.reading(image_path):
            files.write_text(out_path, text)   # UserError where out_path is image_path
    """
    token = _INPUTS.set(_INPUTS.get() + tuple(Path(p) for p in paths if p is not None and os.fspath(p) != ""))
    try:
        yield
    finally:
        _INPUTS.reset(token)


def _same_file(a: Path, b: Path) -> bool:
    with contextlib.suppress(OSError, RuntimeError):  # RuntimeError: a symlink loop (Python before 3.13)
        if a.resolve() == b.resolve():
            return True
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):
        return False


def check_target(path: str | os.PathLike) -> Path:
    """``path`` as a ``Path``, if an output may replace what is there (module docstring).

    Raises:
      UserError: the empty path, a device node, FIFO or socket, or an input of the block (``reading``).
      IsADirectoryError: a folder.
    """
    if os.fspath(path) == "":
        raise UserError("''", "the empty path names no file; name the file to write")
    path = Path(path)
    try:
        mode = os.lstat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):
        mode = None
    except OSError:  # unreadable here: the write reports it
        mode = None
    if mode is not None and (stat.S_ISDIR(mode) or (stat.S_ISLNK(mode) and path.is_dir())):
        raise IsADirectoryError(errno.EISDIR, "is a folder, not a file", str(path))
    if mode is not None and not (stat.S_ISREG(mode) or stat.S_ISLNK(mode)):
        raise UserError(str(path), "is a device, FIFO or socket, not a regular file; an output replaces only files")
    for source in _INPUTS.get():
        if _same_file(path, source):
            same = "" if str(source) == str(path) else f" ({source})"
            raise UserError(str(path), f"is an input of this command{same}; an output may not replace it")
    return path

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


def _temporary(path: Path) -> Path:
    """A new empty temporary of ours beside ``path`` (``TEMP_PATTERN``)."""
    while True:
        tmp = path.parent / _temp_name(path.name)
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))  # the umask applies
            return tmp
        except FileExistsError:  # 1 in 4e9: draw again
            continue


class Transaction:
    """Files renamed into place together, all or none (``transaction()``; module docstring)."""

    def __init__(self) -> None:
        self._pending: list[tuple[Path, Path]] = []  # (temporary, target), in the order they were written

    def _add(self, tmp: Path, target: Path) -> None:
        self._pending.append((tmp, target))

    def _commit(self) -> None:
        done: list[tuple[Path, Path | None]] = []  # (target, the old file's backup; None: there was none)
        backups: list[Path] = []
        try:
            for tmp, target in self._pending:
                check_target(target)
                backup = None
                if os.path.lexists(target):
                    # a second name for the old file, to put it back if a later rename fails
                    backup = target.parent / _temp_name(target.name)
                    try:
                        os.link(target, backup, follow_symlinks=False)
                        backups.append(backup)
                    except (OSError, NotImplementedError):  # no hard links here: this one cannot be put back
                        backup = target
                os.replace(tmp, target)
                done.append((target, backup))
        except BaseException:
            for target, backup in reversed(done):
                with contextlib.suppress(OSError):
                    if backup is None:
                        os.unlink(target)
                    elif backup != target:
                        os.replace(backup, target)
            raise
        finally:
            for backup in backups:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(backup)
            self._pending = [(tmp, t) for tmp, t in self._pending if os.path.lexists(tmp)]


@contextlib.contextmanager
def transaction() -> Iterator[Transaction]:
    """A ``Transaction``: give it to ``atomic_path`` (or ``write_bytes``) for each file of a set; when the
    block ends without an error, every temporary is renamed onto its name; on an error, none is, and
    they are removed. An error during the renames puts back the old files already replaced.
    """
    t = Transaction()
    try:
        yield t
        t._commit()
    finally:
        for tmp, _ in t._pending:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        t._pending = []


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, transaction: Transaction | None = None) -> Iterator[Path]:
    """Yields a temporary path beside ``path``; on success renames it onto ``path`` (or, given a
    ``transaction``, leaves the rename to it), else removes it.

    Raises:
      UserError, IsADirectoryError: ``path`` may not be replaced (``check_target``), checked before the
        temporary is made and again before the rename.
    """
    path = check_target(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale(path.parent)
    tmp = _temporary(path)
    try:
        yield tmp
        if transaction is None:
            check_target(path)
            os.replace(tmp, path)
        else:
            transaction._add(tmp, path)
            tmp = None
    finally:
        if tmp is not None:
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


def write_bytes(path: str | os.PathLike, data: bytes, *, transaction: Transaction | None = None) -> None:
    """Writes ``data`` to ``path`` atomically (fsync before the rename; the rename left to ``transaction``
    where one is given)."""
    with atomic_path(path, transaction=transaction) as tmp, naming(path):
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


_LOCK_ATTEMPTS = 8  # opens of the lock file before giving up (each retry: the holder left, or a link removed)


def _open_lock(lock: Path, folder: Path) -> int | None:
    """An open descriptor of the lock file ``lock``, a regular file with one name; ``None`` where a
    symlink, hard link or special file stood at its name (that name is removed, unopened: the file it
    points to or shares its data with is never written, and a device is never opened)."""
    try:
        info = os.lstat(lock)
    except FileNotFoundError:
        info = None
    fd = None
    if info is None or (stat.S_ISREG(info.st_mode) and info.st_nlink == 1):
        flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
        try:
            fd = os.open(lock, flags, 0o644)
        except OSError as e:
            if e.errno != errno.ELOOP:  # ELOOP: a symlink made since the lstat (O_NOFOLLOW)
                raise UserError(str(folder), f"cannot write in the output folder ({e.strerror or e})") from None
        if fd is not None:
            info = os.fstat(fd)
            if stat.S_ISREG(info.st_mode) and info.st_nlink == 1:
                return fd
            os.close(fd)
    try:
        os.unlink(lock)
    except FileNotFoundError:
        pass
    except OSError as e:
        raise UserError(str(lock), f"is not a lock file and cannot be removed ({e.strerror or e})") from None
    return None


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
    if os.fspath(path) == "":
        raise UserError(flag, "is empty; name the output folder (. for the current one)")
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
    for _ in range(_LOCK_ATTEMPTS):
        fd = _open_lock(lock, folder)
        if fd is None:  # not a lock file of ours: its name removed, try again
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = re.sub(r"[^0-9]", "", os.pread(fd, 32, 0).decode("ascii", "replace")) or "?"  # digits only
            os.close(fd)
            raise UserError(
                str(folder), f"is in use by another asphaltfit (pid {holder}); wait for it or choose another {flag}"
            ) from None
        # the holder before us may have removed the file between our open and our lock: lock the file
        # that is there now
        try:
            same = os.fstat(fd).st_ino == os.lstat(lock).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    else:
        raise UserError(str(lock), "keeps being replaced by something other than a lock file; cannot lock the folder")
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
