"""Atomic output: every file asphaltfit writes goes to a temporary file in the same folder, then is renamed.

A crash or Ctrl-C mid-write leaves either the old file or the new one, never a partial file.
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "sync", "write_bytes", "write_text", "save_image"]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yields a temporary path beside ``path``; on success renames it onto ``path``, else removes it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; outputs get ordinary permissions
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def sync(f) -> None:
    """Flushes an open file and fsyncs it: call before its ``atomic_path`` is renamed."""
    f.flush()
    os.fsync(f.fileno())


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Writes ``data`` to ``path`` atomically (fsync before the rename)."""
    with atomic_path(path) as tmp:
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
