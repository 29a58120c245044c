"""images.py: every format and mode round-trips; each bad file is one UserError line naming it."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import finite
from PIL import Image

from asphaltfit._src.core.color import LUMA_WEIGHTS
from asphaltfit._src.core.errors import UserError
from asphaltfit._src.io.images import MIN_SIDE, read_image, resample
from asphaltfit._src.stats.statistics import AVAILABLE_STATS, image_stats

RNG = np.random.default_rng(0)
GREY8 = RNG.integers(0, 256, (24, 20), dtype=np.uint8)
GREY16 = RNG.integers(0, 65536, (24, 20), dtype=np.uint16)
RGB8 = RNG.integers(0, 256, (24, 20, 3), dtype=np.uint8)


def srgb_to_linear(c):
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def luminance(rgb):
    return rgb @ np.asarray(LUMA_WEIGHTS)


def save(tmp_path, name, image, **kw):
    path = tmp_path / name
    image.save(path, **kw)
    return path


# -------------------------------------------------------------------------------------- round trips
def test_grey_8_and_16_bit_png(tmp_path):
    h8 = read_image(save(tmp_path, "g8.png", Image.fromarray(GREY8)), kind="height")
    assert h8.dtype == np.float32 and h8.shape == (24, 20)
    np.testing.assert_allclose(h8, GREY8 / 255, atol=1e-7)
    path16 = save(tmp_path, "g16.png", Image.fromarray(GREY16))
    assert Image.open(path16).mode.startswith("I")
    np.testing.assert_allclose(read_image(path16, kind="height"), GREY16 / 65535, atol=1e-7)


def test_integer_mode_I_tiff(tmp_path):
    data = GREY16.astype(np.int32)
    path = save(tmp_path, "i.tif", Image.fromarray(data))
    assert Image.open(path).mode == "I"
    np.testing.assert_allclose(read_image(path, kind="height"), data / 65535, atol=1e-7)
    bad = save(tmp_path, "neg.tif", Image.fromarray(data - 100))
    with pytest.raises(UserError, match="outside 0..65535"):
        read_image(bad, kind="height")


def test_rgb_and_rgba_heights_take_luminance_of_the_coded_values(tmp_path):
    want = luminance(RGB8 / 255)
    np.testing.assert_allclose(
        read_image(save(tmp_path, "c.png", Image.fromarray(RGB8)), kind="height"), want, atol=1e-6
    )
    rgba = np.concatenate([RGB8, RNG.integers(0, 256, (24, 20, 1), dtype=np.uint8)], -1)
    np.testing.assert_allclose(
        read_image(save(tmp_path, "a.png", Image.fromarray(rgba)), kind="height"), want, atol=1e-6
    )


def test_jpeg_matches_pillows_decode(tmp_path):
    path = save(tmp_path, "g.jpg", Image.fromarray(GREY8), quality=95)
    with Image.open(path) as im:
        decoded = np.asarray(im) / 255
    np.testing.assert_allclose(read_image(path, kind="height"), decoded, atol=1e-7)
    path = save(tmp_path, "c.jpg", Image.fromarray(RGB8), quality=95)
    with Image.open(path) as im:
        decoded = np.asarray(im) / 255
    np.testing.assert_allclose(read_image(path, kind="photo"), luminance(srgb_to_linear(decoded)), atol=1e-6)


def test_float_tiff_and_npy(tmp_path):
    data = RNG.random((24, 20)).astype(np.float32)
    path = save(tmp_path, "f.tif", Image.fromarray(data))
    assert Image.open(path).mode == "F"
    np.testing.assert_array_equal(read_image(path, kind="height"), data)
    for dtype in (np.float32, np.float64, np.float16):
        np.save(tmp_path / "f.npy", data.astype(dtype))
        np.testing.assert_allclose(read_image(tmp_path / "f.npy", kind="height"), data.astype(dtype), atol=1e-7)
    np.save(tmp_path / "u8.npy", GREY8)
    np.testing.assert_allclose(read_image(tmp_path / "u8.npy", kind="height"), GREY8 / 255, atol=1e-7)
    np.save(tmp_path / "u16.npy", GREY16)
    np.testing.assert_allclose(read_image(tmp_path / "u16.npy", kind="height"), GREY16 / 65535, atol=1e-7)
    np.save(tmp_path / "c1.npy", data[..., None])  # [H, W, 1]
    np.testing.assert_array_equal(read_image(tmp_path / "c1.npy", kind="height"), data)


def test_format_comes_from_the_content_not_the_suffix(tmp_path):
    path = save(tmp_path, "really_a_png.jpg", Image.fromarray(GREY8), format="PNG")
    np.testing.assert_allclose(read_image(path, kind="height"), GREY8 / 255, atol=1e-7)
    np.save(tmp_path / "x.npy", GREY8)
    (tmp_path / "x.npy").rename(tmp_path / "x.dat")
    np.testing.assert_allclose(read_image(tmp_path / "x.dat", kind="height"), GREY8 / 255, atol=1e-7)


def test_other_pillow_modes(tmp_path):
    bits = Image.fromarray(GREY8 > 127)
    np.testing.assert_array_equal(read_image(save(tmp_path, "b.png", bits), kind="height"), (GREY8 > 127) * 1.0)
    la = Image.fromarray(np.stack([GREY8, GREY8[::-1]], -1))
    np.testing.assert_allclose(read_image(save(tmp_path, "la.png", la), kind="height"), GREY8 / 255, atol=1e-7)
    palette = Image.fromarray(RGB8).quantize(16)
    want = luminance(np.asarray(palette.convert("RGB")) / 255)
    np.testing.assert_allclose(read_image(save(tmp_path, "p.png", palette), kind="height"), want, atol=1e-6)


def test_photo_decodes_srgb_to_linear_luminance(tmp_path):
    rgb = read_image(save(tmp_path, "c.png", Image.fromarray(RGB8)), kind="photo")
    np.testing.assert_allclose(rgb, luminance(srgb_to_linear(RGB8 / 255)), atol=1e-6)
    grey = read_image(save(tmp_path, "g.png", Image.fromarray(GREY8)), kind="photo")
    np.testing.assert_allclose(grey, srgb_to_linear(GREY8 / 255), atol=1e-6)
    assert float(read_image(save(tmp_path, "w.png", Image.new("L", (16, 16), 255)), kind="photo").min()) == 1.0
    data = RNG.random((16, 16)).astype(np.float32) * 3  # float data is linear, taken as is (HDR allowed)
    np.save(tmp_path / "p.npy", data)
    np.testing.assert_array_equal(read_image(tmp_path / "p.npy", kind="photo"), data)


def test_normal_maps_decode_to_unit_opengl_vectors(tmp_path):
    v = RNG.standard_normal((24, 20, 3)) * [0.4, 0.4, 1] + [0, 0, 2]
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    rgb = np.round((v + 1) / 2 * 255).astype(np.uint8)
    path = save(tmp_path, "n.png", Image.fromarray(rgb))
    n = read_image(path, kind="normal")
    assert n.shape == (24, 20, 3) and n.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1, atol=1e-6)
    expected = 2 * (rgb / 255) - 1
    expected /= np.linalg.norm(expected, axis=-1, keepdims=True)
    np.testing.assert_allclose(n, expected, atol=1e-6)
    np.testing.assert_allclose(n, v, atol=2 / 255)
    dx = read_image(path, kind="normal", convention="directx")
    np.testing.assert_allclose(dx, n * [1, -1, 1], atol=1e-7)
    np.save(tmp_path / "n.npy", (v * 2).astype(np.float32))  # float normals: vectors, normalized
    np.testing.assert_allclose(read_image(tmp_path / "n.npy", kind="normal"), v, atol=1e-6)
    rgb16 = np.round((v + 1) / 2 * 65535).astype(np.uint16)
    np.save(tmp_path / "n16.npy", rgb16)
    np.testing.assert_allclose(read_image(tmp_path / "n16.npy", kind="normal"), v, atol=1e-4)


def test_bad_arguments_are_value_errors(tmp_path):
    path = save(tmp_path, "g.png", Image.fromarray(GREY8))
    with pytest.raises(ValueError, match="kind"):
        read_image(path, kind="depth")
    with pytest.raises(ValueError, match="convention"):
        read_image(path, kind="normal", convention="vulkan")
    with pytest.raises(TypeError):
        read_image(path, "height")


# --------------------------------------------------------------------------------------- bad inputs
def _assert_user_error(path, match, kind="height"):
    with pytest.raises(UserError, match=match) as info:
        read_image(path, kind=kind)
    message = str(info.value)
    assert message.startswith(str(path) + ": ")
    assert "\n" not in message
    assert info.value.__cause__ is None
    return message


def test_missing_folder_and_empty(tmp_path):
    _assert_user_error(tmp_path / "nope.png", "not found")
    _assert_user_error(tmp_path, "folder")
    (tmp_path / "empty.png").write_bytes(b"")
    _assert_user_error(tmp_path / "empty.png", r"empty \(0 bytes\)")


def test_truncated_jpeg_and_png(tmp_path):
    image = Image.fromarray(RNG.integers(0, 256, (128, 128, 3), dtype=np.uint8))
    for name in ("t.jpg", "t.png"):
        whole = save(tmp_path, "whole_" + name, image).read_bytes()
        (tmp_path / name).write_bytes(whole[: len(whole) // 2])
        _assert_user_error(tmp_path / name, "not a readable image")


def test_garbage_and_foreign_files(tmp_path):
    (tmp_path / "junk.png").write_bytes(b"this is not an image at all")
    _assert_user_error(tmp_path / "junk.png", "not a readable image")
    (tmp_path / "junk.npy").write_bytes(b"\x93NUMPY\x01\x00garbage")
    _assert_user_error(tmp_path / "junk.npy", "not a readable .npy")
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    _assert_user_error(tmp_path / "obj.npy", "not a readable .npy")
    np.save(tmp_path / "i64.npy", np.zeros((16, 16), np.int64))
    _assert_user_error(tmp_path / "i64.npy", "dtype int64")
    np.save(tmp_path / "cube.npy", np.zeros((16, 16, 16, 2)))
    _assert_user_error(tmp_path / "cube.npy", "not an image")


def test_too_small(tmp_path):
    message = _assert_user_error(save(tmp_path, "s.png", Image.new("L", (40, MIN_SIDE - 1))), "at least 16x16")
    assert "40x15" in message
    assert read_image(save(tmp_path, "ok.png", Image.new("L", (MIN_SIDE, MIN_SIDE))), kind="height").shape == (16, 16)


def test_non_finite_float_images(tmp_path):
    data = RNG.random((16, 16)).astype(np.float32)
    data[3, 4] = np.nan
    np.save(tmp_path / "nan.npy", data)
    _assert_user_error(tmp_path / "nan.npy", "1 of 256 values are NaN or infinite")
    data[3, 4] = np.inf
    save(tmp_path, "inf.tif", Image.fromarray(data))
    _assert_user_error(tmp_path / "inf.tif", "NaN or infinite")
    np.save(tmp_path / "allnan.npy", np.full((16, 16), np.nan))
    _assert_user_error(tmp_path / "allnan.npy", "all values are NaN")
    np.save(tmp_path / "huge.npy", np.full((16, 16), 1e300))
    _assert_user_error(tmp_path / "huge.npy", "too large for float32", kind="photo")


def test_wrong_content_for_the_kind(tmp_path):
    _assert_user_error(save(tmp_path, "g.png", Image.fromarray(GREY8)), "3 colour channels", kind="normal")
    np.save(tmp_path / "big.npy", np.full((16, 16), 2.0))
    _assert_user_error(tmp_path / "big.npy", r"outside \[0, 1\]")
    np.save(tmp_path / "zero.npy", np.zeros((16, 16, 3)))
    _assert_user_error(tmp_path / "zero.npy", "zero-length normal", kind="normal")


# ----------------------------------------------------------------------------------------- resample
def test_integer_factors_are_exact_box_means():
    image = RNG.random((64, 48, 3))
    out = resample(image, (16, 12))
    np.testing.assert_allclose(out, image.reshape(16, 4, 12, 4, 3).mean(axis=(1, 3)), atol=1e-7)
    assert out.dtype == np.float32
    # (32, 16) from 64 x 48: the centred 64 x 32 crop first (columns 8..39), then 2 x 2 blocks
    crop = image[:, 8:40, 0]
    np.testing.assert_allclose(resample(image[..., 0], (32, 16)), crop.reshape(32, 2, 16, 2).mean((1, 3)), atol=1e-7)


def test_non_square_is_centre_cropped_first():
    image = RNG.random((40, 64))
    np.testing.assert_allclose(resample(image, 20), resample(image[:, 12:52], 20), atol=0)
    np.testing.assert_allclose(resample(image, 20), image[:, 12:52].reshape(20, 2, 20, 2).mean((1, 3)), atol=1e-7)


def test_fractional_factors_use_pillow_box_and_lanczos():
    image = np.random.default_rng(267).random((30, 30)).astype(np.float32)  # own seed: order-independent
    shrunk = resample(image, 20)
    want = np.asarray(Image.fromarray(image).resize((20, 20), Image.BOX))
    np.testing.assert_array_equal(shrunk, want)
    # Pillow's BOX is close to, not exactly, area averaging (each output normalizes its own clipped
    # weights): the mean of 30x30 white noise moves by up to ~4e-3 over seeds, against 0.29 / 30 = 1e-2
    # for the noise's own sampling error of a mean.
    assert abs(float(shrunk.mean()) - float(image.mean())) < 1e-2
    grown = resample(image, 45)
    np.testing.assert_array_equal(grown, np.asarray(Image.fromarray(image).resize((45, 45), Image.LANCZOS)))
    with pytest.raises(ValueError):
        resample(image, 0)


# ------------------------------------------------------ degenerate references (from the hard-case catalogue)
def test_read_reference_degenerate_images_give_finite_stats(tmp_path):
    """Constant, binary and three-level 16-bit PNGs and a constant .npy: exact levels, finite statistics."""
    r, c = np.indices((32, 32))
    np.save(tmp_path / "c.npy", np.full((32, 32), 0.25, np.float64))
    cases = {
        "constant_png": (save(tmp_path, "c.png", Image.fromarray(np.full((32, 32), 128, np.uint8))), {128 / 255.0}),
        "binary_png": (save(tmp_path, "b.png", Image.fromarray(((r + c) % 2 * 255).astype(np.uint8))), {0.0, 1.0}),
        "levels16_png": (
            save(tmp_path, "l.png", Image.fromarray(np.choose((r + 2 * c) % 3, [0, 30000, 65535]).astype(np.uint16))),
            {0.0, 30000 / 65535.0, 1.0},
        ),
        "constant_npy": (tmp_path / "c.npy", {0.25}),
    }
    for case, (path, want) in cases.items():
        h = read_image(path, kind="height")
        assert h.dtype == np.float32 and h.shape == (32, 32), case
        np.testing.assert_allclose(np.unique(h), sorted(want), atol=1e-6, err_msg=case)
        assert finite(
            image_stats(
                jnp.asarray(h),
                kind="height",
                which=tuple(n for n in AVAILABLE_STATS["height"] if not n.startswith("ps_")),
            )
        ), case


def test_read_npy_with_nan_or_inf_raises_clear_user_error(tmp_path):
    for bad in ("nan", "inf", "-inf", "all_nan"):
        a = np.full((32, 32), 0.5, np.float32)
        if bad == "all_nan":
            a[:] = np.nan
        else:
            a[3, 4] = float(bad)
        path = tmp_path / f"bad_{bad}.npy"
        np.save(path, a)
        with pytest.raises(UserError, match="NaN or infinite") as info:
            read_image(path, kind="height")
        assert str(path) in str(info.value), bad


def test_read_reference_smaller_than_statistics_need_raises_user_error(tmp_path):
    for shape in ((8, 8), (1, 64), (15, 40)):
        for fmt in ("png", "npy"):
            path = tmp_path / f"s_{shape[0]}x{shape[1]}.{fmt}"
            if fmt == "png":
                Image.fromarray(np.zeros(shape, np.uint8)).save(path)
            else:
                np.save(path, np.zeros(shape, np.float32))
            with pytest.raises(UserError, match="at least 16x16"):
                read_image(path, kind="height")


def test_read_normal_map_with_zero_vectors_raises_user_error(tmp_path):
    path = tmp_path / "n.npy"
    np.save(path, np.zeros((16, 16, 3), np.float32))
    with pytest.raises(UserError, match="zero-length"):
        read_image(path, kind="normal")
