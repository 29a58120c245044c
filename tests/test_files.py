"""files.py: atomic writes leave the old file or the new one, never a partial file or a stray temporary."""

from __future__ import annotations

import contextlib
import os
import stat

import numpy as np
import pytest
from PIL import Image

from asphaltfit._src.io import files


def _listing(folder):
    return sorted(p.name for p in folder.iterdir())


@contextlib.contextmanager
def _umask(mask):
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


def test_write_bytes_creates_the_file_and_leaves_no_temporary(tmp_path):
    files.write_bytes(tmp_path / "out.bin", b"\x00\x01payload")
    assert (tmp_path / "out.bin").read_bytes() == b"\x00\x01payload"
    assert _listing(tmp_path) == ["out.bin"]


def test_write_replaces_an_existing_file(tmp_path):
    path = tmp_path / "out.txt"
    path.write_text("old and much longer than the new content")
    files.write_text(path, "new")
    assert path.read_text() == "new"  # replaced, not overwritten in place: no tail of the old content
    assert _listing(tmp_path) == ["out.txt"]


def test_write_text_is_utf8(tmp_path):
    text = "höhe ≥ 0.5 mm, 路面\n"
    files.write_text(tmp_path / "t.txt", text)
    assert (tmp_path / "t.txt").read_bytes() == text.encode("utf-8")


def test_missing_parent_folders_are_created(tmp_path):
    path = tmp_path / "a" / "b" / "out.txt"
    files.write_text(path, "x")
    assert path.read_text() == "x"
    assert _listing(path.parent) == ["out.txt"]


def test_temporary_is_hidden_beside_the_target_and_the_target_appears_only_on_success(tmp_path):
    path = tmp_path / "out.txt"
    path.write_text("old")
    with files.atomic_path(path) as tmp:
        assert tmp.parent == path.parent  # same folder: the rename is atomic (same file system)
        assert tmp.name.startswith(".out.txt.") and tmp.name.endswith(".tmp")
        tmp.write_text("new")
        assert path.read_text() == "old"  # readers see the old file until the rename
    assert path.read_text() == "new"
    assert _listing(tmp_path) == ["out.txt"]


@pytest.mark.parametrize("error", [RuntimeError("disk full"), KeyboardInterrupt()], ids=["exception", "ctrl_c"])
def test_an_interrupted_write_keeps_the_old_file_and_removes_the_temporary(tmp_path, error):
    path = tmp_path / "out.txt"
    path.write_text("old")
    with pytest.raises(type(error)):
        with files.atomic_path(path) as tmp:
            tmp.write_text("half of the new con")
            raise error
    assert path.read_text() == "old"
    assert _listing(tmp_path) == ["out.txt"]


def test_an_interrupted_first_write_creates_nothing(tmp_path):
    with pytest.raises(RuntimeError):
        with files.atomic_path(tmp_path / "out.txt") as tmp:
            tmp.write_text("partial")
            raise RuntimeError("crash")
    assert _listing(tmp_path) == []


def test_write_bytes_failing_in_fsync_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "out.bin"
    path.write_bytes(b"old")

    def failing_fsync(fd):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(os, "fsync", failing_fsync)
    with pytest.raises(OSError, match="Input/output"):
        files.write_bytes(path, b"new")
    assert path.read_bytes() == b"old"
    assert _listing(tmp_path) == ["out.bin"]


def test_write_bytes_syncs_the_temporary_before_the_rename(tmp_path, monkeypatch):
    path = tmp_path / "out.bin"
    path.write_bytes(b"old")
    seen = []
    real_fsync = os.fsync

    def recording_fsync(fd):
        # at fsync time the new bytes are in the temporary and the target is still the old file
        seen.append((os.fstat(fd).st_size, path.read_bytes()))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", recording_fsync)
    files.write_bytes(path, b"new bytes")
    assert seen == [(len(b"new bytes"), b"old")]
    assert path.read_bytes() == b"new bytes"


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002])
def test_permissions_are_ordinary_and_respect_the_umask(tmp_path, mask):
    """mkstemp makes 0600 files; outputs get what ``open`` would give: 0666 less the umask."""
    with _umask(mask):
        files.write_text(tmp_path / "new.txt", "x")
        old = tmp_path / "old.txt"
        old.write_text("old")
        files.write_text(old, "replaced")
    want = 0o666 & ~mask
    assert stat.S_IMODE((tmp_path / "new.txt").stat().st_mode) == want
    assert stat.S_IMODE(old.stat().st_mode) == want


@pytest.mark.parametrize(
    ("suffix", "pil_format"), [(".png", "PNG"), (".PNG", "PNG"), (".tif", "TIFF"), (".tiff", "TIFF")]
)
def test_save_image_lossless_formats_from_the_suffix(tmp_path, suffix, pil_format):
    pixels = np.random.default_rng(0).integers(0, 256, (9, 7, 3), dtype=np.uint8)
    path = tmp_path / f"img{suffix}"
    files.save_image(path, Image.fromarray(pixels))
    with Image.open(path) as back:
        assert back.format == pil_format
        np.testing.assert_array_equal(np.asarray(back), pixels)
    assert _listing(tmp_path) == [path.name]


def test_save_image_jpg_suffix_is_jpeg_and_passes_options(tmp_path):
    pixels = np.random.default_rng(1).integers(0, 256, (32, 32, 3), dtype=np.uint8)
    files.save_image(tmp_path / "lo.jpg", Image.fromarray(pixels), quality=5)
    files.save_image(tmp_path / "hi.jpg", Image.fromarray(pixels), quality=95)
    with Image.open(tmp_path / "lo.jpg") as lo, Image.open(tmp_path / "hi.jpg") as hi:
        assert lo.format == hi.format == "JPEG"
        err_lo = np.abs(np.asarray(lo, np.float64) - pixels).mean()
        err_hi = np.abs(np.asarray(hi, np.float64) - pixels).mean()
    assert err_hi < err_lo  # the quality option reached the encoder
    assert (tmp_path / "lo.jpg").stat().st_size < (tmp_path / "hi.jpg").stat().st_size


def test_save_image_that_cannot_encode_keeps_the_old_file(tmp_path):
    path = tmp_path / "out.nosuchformat"
    path.write_bytes(b"old")
    with pytest.raises((KeyError, ValueError, OSError)):
        files.save_image(path, Image.new("L", (4, 4)))
    assert path.read_bytes() == b"old"
    assert _listing(tmp_path) == ["out.nosuchformat"]
