"""The written-files summary reads image sizes from headers, for any size an export can write."""

from __future__ import annotations

import struct
import zlib

from PIL import Image

from asphaltfit._src.export.summary import describe_outputs


def _png_header(width: int, height: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)  # 8-bit RGB
    chunk = b"IHDR" + ihdr
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", len(ihdr)) + chunk + struct.pack(">I", zlib.crc32(chunk))


def test_a_16k_png_is_listed_with_its_size(tmp_path):
    """A 16384² normal.png (268M pixels) is over Pillow's decompression-bomb limit (179M), which made
    Image.open raise after a 16K export had written its files; the PNG header gives the size."""
    big = tmp_path / "normal.png"
    big.write_bytes(_png_header(16384, 16384))
    assert 16384 * 16384 > Image.MAX_IMAGE_PIXELS
    Image.new("RGB", (40, 30)).save(tmp_path / "photo.jpg")
    (tmp_path / "broken.png").write_bytes(b"\x89PNG\r\n")
    rows = describe_outputs([big, tmp_path / "photo.jpg", tmp_path / "broken.png"])
    assert "16384 x 16384" in rows[0] and "normal map" in rows[0]
    assert "40 x 30" in rows[1]
    assert " x " not in rows[2]  # not an image: no size, no error
