"""png.write_png against decoders that owe it nothing: Pillow, zlib's checksum, a numpy re-derivation of PNG's
row filters (for 16-bit colour, which Pillow reads as 8-bit), and libpng's ``pngfix`` where installed."""

from __future__ import annotations

import io
import shutil
import struct
import subprocess
import zlib

import numpy as np
import pytest
from PIL import Image

from asphaltfit._src.io.png import adler32_combine, write_png

# (shape, dtype, the mode Pillow reads it as); Pillow reads 16-bit colour as 8-bit, so those are decoded below
PILLOW_READS = [
    ((1, 1), np.uint8, "L"),
    ((3, 5), np.uint16, "I;16"),
    ((37, 23), np.uint16, "I;16"),
    ((257, 129, 3), np.uint8, "RGB"),
    ((9, 11, 2), np.uint8, "LA"),
    ((16, 7, 4), np.uint8, "RGBA"),
]
# raw bytes per band: one row per band, a few rows, and the whole image in one band
BANDS = (1, 700, 1 << 30)


def _encoded(pixels, **kw) -> bytes:
    buf = io.BytesIO()
    write_png(buf, pixels, **kw)
    return buf.getvalue()


def _chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    out, at = [], 8
    while at < len(data):
        (length,) = struct.unpack(">I", data[at : at + 4])
        kind, body = data[at + 4 : at + 8], data[at + 8 : at + 8 + length]
        (crc,) = struct.unpack(">I", data[at + 8 + length : at + 12 + length])
        assert crc == zlib.crc32(kind + body), kind
        out.append((kind, body))
        at += 12 + length
    return out


def _decoded(data: bytes) -> np.ndarray:
    """The pixels of a non-interlaced PNG whose rows use the None or Up filter, by the PNG specification."""
    chunks = _chunks(data)
    assert chunks[0][0] == b"IHDR" and chunks[-1] == (b"IEND", b"")
    width, height, bits, colour, *_ = struct.unpack(">IIBBBBB", chunks[0][1])
    channels = {0: 1, 4: 2, 2: 3, 6: 4}[colour]
    bpp = channels * bits // 8
    raw = zlib.decompress(b"".join(body for kind, body in chunks if kind == b"IDAT"))  # checks the Adler-32
    rows = np.frombuffer(raw, np.uint8).reshape(height, 1 + width * bpp).astype(np.int64)
    kinds = rows[:, 0]
    assert np.isin(kinds, (0, 2)).all(), f"filter types {set(kinds)}: this oracle decodes None (0) and Up (2)"
    # Up adds the decoded byte above, modulo 256: a running sum down each column where every row is Up
    out = np.zeros((height, width * bpp), np.int64)
    for r in range(height):
        out[r] = (rows[r, 1:] + (out[r - 1] if r and kinds[r] == 2 else 0)) % 256
    dtype = np.dtype(">u2") if bits == 16 else np.dtype(np.uint8)
    pixels = out.astype(np.uint8).view(dtype).astype(dtype.newbyteorder("="))
    return pixels.reshape(height, width) if channels == 1 else pixels.reshape(height, width, channels)


@pytest.mark.parametrize("band_bytes", BANDS)
@pytest.mark.parametrize(("shape", "dtype", "mode"), PILLOW_READS)
def test_pillow_reads_back_the_pixels(shape, dtype, mode, band_bytes):
    rng = np.random.default_rng(sum(shape))
    for pixels in (rng.integers(0, np.iinfo(dtype).max + 1, shape, dtype=dtype), np.full(shape, 7, dtype)):
        data = _encoded(pixels, band_bytes=band_bytes)
        Image.open(io.BytesIO(data)).verify()  # chunk structure and CRCs
        image = Image.open(io.BytesIO(data))
        assert (image.mode, image.size) == (mode, (shape[1], shape[0]))
        assert np.array_equal(np.asarray(image).astype(dtype), pixels)


@pytest.mark.parametrize("workers", (1, 2, 5))
@pytest.mark.parametrize("shape", [(1, 1, 3), (5, 3, 3), (33, 17, 4), (20, 9, 2), (12, 12)])
def test_sixteen_bit_colour_decodes_by_the_specification(shape, workers):
    pixels = np.random.default_rng(len(shape) + shape[0]).integers(0, 65536, shape, dtype=np.uint16)
    for band_bytes in (1, 300, 1 << 30):
        assert np.array_equal(_decoded(_encoded(pixels, band_bytes=band_bytes, workers=workers)), pixels)


def test_bands_and_threads_change_the_bytes_not_the_pixels():
    pixels = np.random.default_rng(3).integers(0, 256, (64, 48, 3), dtype=np.uint8)
    files = {(b, w): _encoded(pixels, band_bytes=b, workers=w) for b in BANDS for w in (1, 3)}
    for data in files.values():
        assert np.array_equal(_decoded(data), pixels)
    assert files[(700, 1)] == files[(700, 3)]  # the threads only run the bands: the file is theirs in order
    assert files[(1, 1)] != files[(1 << 30, 1)]


def test_non_native_and_non_contiguous_input():
    pixels = np.random.default_rng(4).integers(0, 65536, (30, 40), dtype=np.uint16)
    for view in (pixels.astype(">u2"), pixels[:, ::2], pixels.T):
        assert np.array_equal(_decoded(_encoded(view, band_bytes=100)), np.asarray(view, np.uint16))


@pytest.mark.parametrize("level", (0, 1, 6, 9))
def test_every_zlib_level_decodes(level):
    pixels = np.random.default_rng(level).integers(0, 256, (25, 31), dtype=np.uint8)
    data = _encoded(pixels, level=level, band_bytes=200)
    header = _chunks(data)[1][1]
    assert (header[0] * 256 + header[1]) % 31 == 0
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(data))), pixels)


def test_adler32_combine_is_the_adler32_of_the_concatenation():
    rng = np.random.default_rng(5)
    # lengths past 65521 and 5552 (zlib's own block), bytes all 255 (the largest sums), and empty parts
    parts = [b"", b"\xff" * 70000, rng.bytes(1), rng.bytes(5553), rng.bytes(131071), b"\x00" * 9]
    for a in parts:
        for b in parts:
            assert adler32_combine(zlib.adler32(a), zlib.adler32(b), len(b)) == zlib.adler32(a + b)


def test_bad_input_is_a_value_error():
    for pixels, match in (
        (np.zeros((4, 4), np.float32), "uint8 or uint16"),
        (np.zeros((4, 4), np.int16), "uint8 or uint16"),
        (np.zeros((4, 4, 5), np.uint8), r"\[H, W\]"),
        (np.zeros((4,), np.uint8), r"\[H, W\]"),
        (np.zeros((0, 4), np.uint8), "non-empty"),
        (np.zeros((4, 0, 3), np.uint8), "non-empty"),
    ):
        with pytest.raises(ValueError, match=match):
            _encoded(pixels)
    with pytest.raises(ValueError, match="level"):
        _encoded(np.zeros((2, 2), np.uint8), level=10)


@pytest.mark.skipif(shutil.which("pngfix") is None, reason="libpng's pngfix is not installed (Debian: libpng-tools)")
@pytest.mark.parametrize(
    ("shape", "dtype"), [((40, 30, 3), np.uint16), ((300, 200, 3), np.uint8), ((64, 64), np.uint16)]
)
def test_libpng_reads_the_file_without_a_fix(tmp_path, shape, dtype):
    pixels = np.random.default_rng(6).integers(0, np.iinfo(dtype).max + 1, shape, dtype=dtype)
    path = tmp_path / "t.png"
    path.write_bytes(_encoded(pixels, band_bytes=1000))
    done = subprocess.run(["pngfix", str(path)], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr  # 0: read, no error to fix (CRC, zlib, lengths)
    assert " OK " in done.stdout


def test_a_failed_write_stops_the_deflating(monkeypatch):
    """A full disk mid-file raises its OSError, and the bands not yet started are dropped, not deflated."""
    import time

    from asphaltfit._src.io import png

    started = []
    real = png._deflated_band

    def slow_band(*args):
        started.append(1)
        time.sleep(0.005)
        return real(*args)

    class FullDisk(io.BytesIO):
        def write(self, data):
            if self.tell() > 100:
                raise OSError(28, "No space left on device")
            return super().write(data)

    monkeypatch.setattr(png, "_deflated_band", slow_band)
    with pytest.raises(OSError, match="No space"):
        write_png(FullDisk(), np.zeros((400, 100), np.uint8), band_bytes=100, workers=2)  # 400 bands
    assert len(started) < 100, len(started)
