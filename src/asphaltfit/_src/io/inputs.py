"""Opening the files a user names: the one place where asphaltfit's inputs (configs, fingerprints, images,
checkpoints, fit histories, a README to update) are opened for reading.

* Only regular files are read. A FIFO, a device (``/dev/zero``), a socket or a folder is refused with one
  line naming it, before anything waits on it: the path is checked with ``stat``, then opened with
  ``O_NONBLOCK`` (a FIFO swapped in between does not block the open) and checked again on the open file.
* Reads are bounded: :func:`read_bytes` and :func:`read_text` refuse a file over their ``limit`` from its size,
  without reading it.
* Every failure is a ``UserError(path, what)``: not found, a folder, a symlink loop, no permission, not UTF-8
  (UTF-16 is named as such). :func:`resolve` makes a path absolute the way ``Path.resolve`` does, except that a
  symlink loop is left in the path, for the open to report (Python 3.13's behaviour), rather than raised as
  ``RuntimeError``.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path
from typing import BinaryIO

from asphaltfit._src.core.errors import UserError

__all__ = ["IMAGE_SIGNATURES", "decode_text", "looks_like_image", "open_input", "read_bytes", "read_text", "resolve"]

#: The first bytes of the image files asphaltfit reads (and of ``.npy`` arrays), for saying "an image".
IMAGE_SIGNATURES = (
    b"\x89PNG\r\n\x1a\n",
    b"\xff\xd8\xff",  # JPEG
    b"II*\x00",  # TIFF, little-endian
    b"MM\x00*",  # TIFF, big-endian
    b"GIF87a",
    b"GIF89a",
    b"\x93NUMPY",
)
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".gif", ".bmp", ".webp", ".npy")

_KINDS = (
    (stat.S_ISDIR, "is a folder"),
    (stat.S_ISFIFO, "is a FIFO (named pipe)"),
    (stat.S_ISCHR, "is a character device"),
    (stat.S_ISBLK, "is a block device"),
    (stat.S_ISSOCK, "is a socket"),
)


def resolve(path: str | os.PathLike) -> Path:
    """``Path(path).resolve()``, or, where a symlink loop stops that, the absolute path with the loop left in
    it (opening it then raises ``ELOOP``, which :func:`open_input` reports)."""
    try:
        return Path(path).resolve()
    except (RuntimeError, ValueError):  # Python < 3.13: "Symlink loop from ..."; a NUL in the name
        return Path(os.path.abspath(path))


def _a(what: str) -> str:
    return ("an " if what[:1] in "aeiou" else "a ") + what


def _not_regular(mode: int, what: str) -> str | None:
    if stat.S_ISREG(mode):
        return None
    for test, text in _KINDS:
        if test(mode):
            return f"{text}, not {_a(what)}" + ("" if test is stat.S_ISDIR else " (only regular files are read)")
    return f"is not a regular file; expected {_a(what)}"


def _refuse(path: str | os.PathLike, e: OSError, what: str) -> UserError:
    where = str(path)
    if isinstance(e, FileNotFoundError):
        return UserError(where, f"{what} not found")
    if isinstance(e, IsADirectoryError):
        return UserError(where, f"is a folder, not {_a(what)}")
    if e.errno == errno.ELOOP:
        return UserError(where, f"cannot open the {what}: a loop of symbolic links")
    return UserError(where, f"cannot open the {what} ({e.strerror or type(e).__name__})")


def open_input(path: str | os.PathLike, *, what: str = "file") -> BinaryIO:
    """Opens a regular file for reading in binary (module docstring); ``what`` names it in messages
    ("config file", "image file").

    Raises:
      UserError: ``path: what`` for a missing file, a folder, a FIFO or device, a symlink loop, no permission.
    """
    try:
        problem = _not_regular(os.stat(path).st_mode, what)
        if problem:
            raise UserError(str(path), problem)
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise _refuse(path, e, what) from None
    except ValueError:  # "embedded null byte"
        raise UserError(repr(str(path)), f"not a file name: it holds a NUL character; expected {_a(what)}") from None
    try:
        problem = _not_regular(os.fstat(fd).st_mode, what)  # swapped for a FIFO since the stat
        if problem:
            raise UserError(str(path), problem)
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_bytes(path: str | os.PathLike, *, what: str = "file", limit: int) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes (:func:`open_input`).

    Raises:
      UserError: as :func:`open_input`, or the file is larger than ``limit`` (it is not read then), or reading
        it fails.
    """
    with open_input(path, what=what) as f:
        size = os.fstat(f.fileno()).st_size
        if size > limit:
            raise UserError(str(path), f"is {size} bytes, more than {_a(what)} has (at most {limit})")
        try:
            data = f.read(limit + 1)
        except OSError as e:
            raise UserError(str(path), f"cannot read the {what} ({e.strerror or type(e).__name__})") from None
    if len(data) > limit:  # grew since the fstat
        raise UserError(str(path), f"is more than {limit} bytes, more than {_a(what)} has")
    return data


def looks_like_image(path: str | os.PathLike, data: bytes) -> bool:
    """Whether ``data`` (a file's first bytes) or ``path``'s suffix says an image (:data:`IMAGE_SIGNATURES`)."""
    bmp = data[:2] == b"BM" and data[6:10] == b"\0\0\0\0"  # "BM", the file size, 4 reserved zero bytes
    return bmp or data.startswith(IMAGE_SIGNATURES) or str(path).lower().endswith(_IMAGE_SUFFIXES)


def read_text(path: str | os.PathLike, *, what: str = "file", limit: int) -> str:
    """The UTF-8 text of a regular file of at most ``limit`` bytes (a leading byte-order mark is dropped).

    Raises:
      UserError: as :func:`read_bytes`, or the bytes are not UTF-8 (UTF-16 and UTF-32, recognized by their
        byte-order mark, are named with how to convert them).
    """
    return decode_text(path, read_bytes(path, what=what, limit=limit), what=what)


def decode_text(path: str | os.PathLike, data: bytes, *, what: str = "file") -> str:
    """``data`` (the bytes of ``path``) as UTF-8 text, as :func:`read_text` decodes it."""
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        wide = "UTF-32" if data.startswith((b"\xff\xfe\x00\x00", b"\x00\x00\xfe\xff")) else "UTF-16"
        raise UserError(str(path), f"is {wide} text; {_a(what)} is UTF-8: save it as UTF-8")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise UserError(
            str(path), f"is not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start}); {_a(what)} is UTF-8"
        ) from None
