"""Reading and resampling images on the host (NumPy + Pillow).

Conventions, stated once for the module:

* Arrays are ``[H, W]`` (one channel) or ``[H, W, C]``, rows = image y going down, as stored in the
  file.
* **Integer files are coded values**: 8-bit divides by 255, 16-bit (``I;16``, or mode ``I`` holding
  0..65535) by 65535, giving [0, 1]. **Float files** (TIFF mode ``F``, ``.npy`` float arrays) are
  data, used as is.
* ``kind="height"`` -> float32 ``[H, W]`` in [0, 1], brighter = higher. Colour files: the Rec.709
  luminance ``0.2126 R + 0.7152 G + 0.0722 B`` of the coded values (a height map is data, not
  colour: no sRGB decoding). Float data must already lie in [0, 1] (asphaltfit does not guess height
  units and does not rescale).
* ``kind="normal"`` -> float32 ``[H, W, 3]`` unit vectors, ``n = normalize(2 c - 1)`` from the coded
  RGB ``c``; ``convention="opengl"`` (+Y green = up, the default) or ``"directx"`` (green flipped:
  ``n_y = -n_y``), so the result is always OpenGL. A float ``.npy`` normal map holds the vector
  components themselves (in [-1, 1]), not colours; they are normalized too. z is not clipped (a JPEG
  may give slightly negative z).
* ``kind="photo"`` -> float32 ``[H, W]`` linear luminance: coded values are decoded from sRGB (``c /
  12.92`` for ``c <= 0.04045``, else ``((c + 0.055) / 1.055)^2.4``) and weighted with the Rec.709 /
  sRGB weights ``0.2126, 0.7152, 0.0722`` (grey files: the decoded grey). Float data is taken as
  already linear. With ``rgb=True``: float32 ``[H, W, 3]`` linear RGB instead (a grey file's grey in
  all three channels), what photo targets compare colour with.
* Alpha is ignored everywhere; palette, CMYK and other colour modes are converted to RGB;
  multi-frame files give their first frame.
* Images smaller than ``MIN_SIDE`` x ``MIN_SIDE`` = 16 x 16 are refused: the multi-scale statistics
  (``stats.MIN_SIZE``, the pyramid) need 16 pixels on the short side.

Every problem with a file (missing, empty, unreadable, truncated, too small, non-finite, wrong
channel count or range) raises ``UserError(path, one line)``; nothing from Pillow or NumPy escapes.
Pillow's global ``ImageFile.LOAD_TRUNCATED_IMAGES`` must stay False (its default) for truncated
files to be caught.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
from PIL import Image

from asphaltfit._src.core.color import luminance, srgb_decode
from asphaltfit._src.core.errors import UserError
from asphaltfit._src.io import inputs

MIN_SIDE = 16
KINDS = ("height", "normal", "photo")
CONVENTIONS = ("opengl", "directx")

_NPY_MAGIC = b"\x93NUMPY"


# ----------------------------------------------------------------------------------------- decoding
def _decode_npy(f, path: Path) -> tuple[np.ndarray, bool]:
    """(array float64, coded) from a ``.npy`` file open as ``f``; coded is True for uint8/uint16 arrays."""
    try:
        array = np.load(f, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any decoder failure is the file's fault
        raise UserError(str(path), f"not a readable .npy array ({_reason(e)})") from None
    if not isinstance(array, np.ndarray):
        raise UserError(str(path), "not a single .npy array")
    if array.dtype == np.uint8:
        return array.astype(np.float64) / 255, True
    if array.dtype == np.uint16:
        return array.astype(np.float64) / 65535, True
    if array.dtype.kind == "f":
        return array.astype(np.float64), False
    raise UserError(str(path), f".npy dtype {array.dtype} is not supported; use float, uint8 or uint16")


def _decode_pillow(f, path: Path) -> tuple[np.ndarray, bool]:
    """(array float64, coded) from any file Pillow reads (open as ``f``), fully decoded (catches truncation)."""
    try:
        with Image.open(f) as im:
            im.load()
            return _pillow_to_array(path, im)
    except UserError:
        raise
    except Image.DecompressionBombError as e:
        raise UserError(str(path), f"image too large to decode safely ({_reason(e)})") from None
    except Exception as e:  # noqa: BLE001 - Pillow raises OSError, SyntaxError, ValueError, EOFError ...
        raise UserError(str(path), f"not a readable image ({_reason(e)})") from None


def _pillow_to_array(path: Path, im: Image.Image) -> tuple[np.ndarray, bool]:
    mode = im.mode
    if mode == "F":
        return np.asarray(im, dtype=np.float64), False
    if mode.startswith("I;16"):
        return np.asarray(im).astype(np.float64) / 65535, True
    if mode == "I":
        a = np.asarray(im)
        if a.size and (a.min() < 0 or a.max() > 65535):
            raise UserError(
                str(path),
                "32-bit integer image with values outside 0..65535; save it as 16-bit or float",
            )
        return a.astype(np.float64) / 65535, True
    if mode == "1":
        im = im.convert("L")
        mode = "L"
    if mode in ("L", "LA"):
        a = np.asarray(im)
        return (a if a.ndim == 2 else a[..., 0]).astype(np.float64) / 255, True
    if mode in ("RGB", "RGBA", "RGBX"):
        return np.asarray(im)[..., :3].astype(np.float64) / 255, True
    try:
        rgb = im.convert("RGB")
    except Exception:  # noqa: BLE001
        raise UserError(str(path), f"unsupported image mode {mode}") from None
    return np.asarray(rgb).astype(np.float64) / 255, True


def _reason(e: BaseException) -> str:
    """The first line of an exception's message, or its class name."""
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def _read_array(path: Path) -> tuple[np.ndarray, bool]:
    """(float64 [H, W] or [H, W, 3] as stored, coded) of an image file; UserError for any problem."""
    where = str(path)
    with inputs.open_input(path, what="image file") as f:  # a regular file (a FIFO or /dev/zero is refused)
        if os.fstat(f.fileno()).st_size == 0:
            raise UserError(where, "file is empty (0 bytes)")
        try:
            head = f.read(len(_NPY_MAGIC))
            f.seek(0)
        except OSError as e:
            raise UserError(where, f"cannot read ({_reason(e)})") from None
        array, coded = _decode_npy(f, path) if head == _NPY_MAGIC else _decode_pillow(f, path)

    if array.ndim == 3 and array.shape[-1] == 1:
        array = array[..., 0]
    if array.ndim == 3 and array.shape[-1] == 4:
        array = array[..., :3]  # alpha ignored
    if not (array.ndim == 2 or (array.ndim == 3 and array.shape[-1] == 3)):
        raise UserError(where, f"array of shape {array.shape} is not an image ([H, W] or [H, W, 1|3|4])")
    return array, coded


# ------------------------------------------------------------------------------------------- public
def read_image(path: str | os.PathLike, *, kind: str, convention: str = "opengl", rgb: bool = False) -> np.ndarray:
    """Reads a height map, normal map or photo as float32 (module docstring for every convention).

    Args:
      path: PNG (8/16-bit grey, RGB, RGBA), JPEG, TIFF (8/16-bit or float mode F), or ``.npy``; the
        format is found from the content, not the suffix.
      kind: "height" -> [H, W] in [0, 1]; "normal" -> [H, W, 3] unit vectors (OpenGL); "photo" ->
        [H, W] linear luminance.
      convention: normal maps only: "opengl" (+Y green, default) or "directx" (green flipped on
        reading).
      rgb: photos only: return [H, W, 3] linear RGB rather than its luminance.

    Returns:
      A C-contiguous float32 array.

    Raises:
      UserError: ``path: what`` for any problem with the file.
      ValueError: for a ``kind`` or ``convention`` that is not one of the choices (a programming
        error).

    Example::

        h = read_image("asphalt_02_disp_1k.jpg", kind="height")  # (1024, 1024) float32
    """
    if kind not in KINDS:
        raise ValueError(f"read_image: kind must be one of {KINDS}, got {kind!r}")
    if convention not in CONVENTIONS:
        raise ValueError(f"read_image: convention must be one of {CONVENTIONS}, got {convention!r}")
    path = Path(path)
    where = str(path)
    array, coded = _read_array(path)
    height, width = array.shape[:2]
    if min(height, width) < MIN_SIDE:
        raise UserError(
            where,
            f"image is {width}x{height} pixels; asphaltfit needs at least {MIN_SIDE}x{MIN_SIDE} "
            f"(its multi-scale statistics need {MIN_SIDE} pixels on the short side)",
        )
    bad = int(np.size(array) - np.count_nonzero(np.isfinite(array)))
    if bad:
        what = (
            "all values are NaN or infinite"
            if bad == array.size
            else (f"{bad} of {array.size} values are NaN or infinite")
        )
        raise UserError(where, what)

    if kind == "height":
        out = luminance(array) if array.ndim == 3 else array
        if not coded:
            lo, hi = float(out.min()), float(out.max())
            if lo < 0 or hi > 1:
                raise UserError(
                    where,
                    f"float heights span [{lo:.6g}, {hi:.6g}], outside [0, 1]; "
                    "rescale them to [0, 1] "
                    "(asphaltfit does not guess height units)",
                )
    elif kind == "photo":
        if coded:
            array = srgb_decode(array)
        if rgb:
            out = array if array.ndim == 3 else np.repeat(array[..., None], 3, axis=-1)
        else:
            out = luminance(array) if array.ndim == 3 else array
    else:
        if array.ndim != 3:
            raise UserError(where, "a normal map needs 3 colour channels (RGB); this image has one")
        vectors = 2 * array - 1 if coded else array
        if convention == "directx":
            vectors = vectors * np.asarray([1.0, -1.0, 1.0])
        length = np.sqrt(np.sum(vectors**2, axis=-1, keepdims=True))
        zero = int(np.count_nonzero(length == 0))
        if zero:
            raise UserError(where, f"{zero} pixels have a zero-length normal vector")
        out = vectors / length
        _check_normal_map(where, length[..., 0], out)
    if np.max(np.abs(out)) > np.finfo(np.float32).max:  # float64 data beyond float32's range
        raise UserError(where, "values too large for float32 (above 3.4e38)")
    if out.size > 1 and np.all(out == out.flat[0] if out.ndim == 2 else out == out[0, 0]):
        warnings.warn(
            f"{where}: every pixel has the same value: a flat {kind}; its statistics have no structure to fit"
            " and the texture fitted to it comes out flat",
            stacklevel=2,
        )
    return np.ascontiguousarray(out, dtype=np.float32)


# A coded tangent-space normal decodes to a unit vector up to 8-bit rounding and JPEG error (a few %);
# the colours of a photo or random RGB decode to lengths anywhere in [0, sqrt(3)].
NORMAL_LENGTH_TOLERANCE = 0.1


def _check_normal_map(where: str, length: np.ndarray, unit: np.ndarray) -> None:
    """Warns when an image does not look like a tangent-space normal map: its decoded vectors are not
    near unit length (median of ``|length - 1|`` above ``NORMAL_LENGTH_TOLERANCE``), or they point into
    the surface on average (mean z <= 0)."""
    off = float(np.median(np.abs(length - 1.0)))
    mean_z = float(np.mean(unit[..., 2]))
    if off > NORMAL_LENGTH_TOLERANCE or mean_z <= 0:
        warnings.warn(
            f"{where}: does not look like a tangent-space normal map: its colours decode to vectors"
            f" {off:.0%} from unit length (median; a normal map: under {NORMAL_LENGTH_TOLERANCE:.0%})"
            f" and mean z {mean_z:.2f} (a normal map: > 0, pointing out of the surface); is it a photo"
            " or a height map?",
            stacklevel=3,
        )


def resample(image: np.ndarray, size: int | tuple[int, int]) -> np.ndarray:
    """Resizes an [H, W] or [H, W, C] float image to ``(size, size)`` or ``(h, w)``; float32 out.

    * If the aspect ratios differ, the largest centred crop of the target's aspect ratio is taken
      first (a non-square scan becomes its centred square; note that such a crop no longer tiles).
    * When both sides divide exactly (``H = a h``, ``W = b w``), each output pixel is the exact mean
      of its ``a x b`` block (box / area averaging, float64 accumulation): the 1024 -> 512 -> 256
      path.
    * Otherwise each channel goes through Pillow on float data (mode F): ``Image.BOX``
      (area-weighted) when shrinking, ``Image.LANCZOS`` when enlarging. Pillow clamps at the edges
      (not periodic).

    Values are neither clipped nor renormalized (for normal maps, renormalize afterwards if needed).
    """
    image = np.asarray(image)
    if image.ndim not in (2, 3):
        raise ValueError(f"resample: expected [H, W] or [H, W, C], got shape {image.shape}")
    h, w = (size, size) if np.isscalar(size) else tuple(size)
    if int(h) != h or int(w) != w or h < 1 or w < 1:
        raise ValueError(f"resample: size must be positive integers, got {size!r}")
    h, w = int(h), int(w)
    src_h, src_w = image.shape[:2]
    scale = min(src_h / h, src_w / w)
    crop_h, crop_w = min(src_h, round(h * scale)), min(src_w, round(w * scale))
    top, left = (src_h - crop_h) // 2, (src_w - crop_w) // 2
    image = image[top : top + crop_h, left : left + crop_w]
    if crop_h % h == 0 and crop_w % w == 0:
        a, b = crop_h // h, crop_w // w
        blocks = image.astype(np.float64).reshape(h, a, w, b, *image.shape[2:])
        return blocks.mean(axis=(1, 3)).astype(np.float32)
    method = Image.BOX if (h <= crop_h and w <= crop_w) else Image.LANCZOS
    planes = image[..., None] if image.ndim == 2 else image
    out = [
        np.asarray(Image.fromarray(np.ascontiguousarray(planes[..., c], dtype=np.float32)).resize((w, h), method))
        for c in range(planes.shape[-1])
    ]
    stacked = np.stack(out, axis=-1)
    return (stacked[..., 0] if image.ndim == 2 else stacked).astype(np.float32)


def unit_normals(normals: np.ndarray) -> np.ndarray:
    """Renormalizes [H, W, 3] normals (area averaging shortens them); an exactly cancelled one becomes +z."""
    length = np.linalg.norm(normals, axis=-1, keepdims=True)
    return np.where(length > 0, normals / np.where(length > 0, length, 1), np.asarray([0.0, 0.0, 1.0]))


#: ``guess_kind``'s thresholds on coded values: a normal map is bluish with mean near (0.5, 0.5, 1).
_NORMAL_MEAN_RG = 0.1  # |mean R - 0.5|, |mean G - 0.5| at most this
_NORMAL_MIN_B = 0.75  # mean B at least this
_GREY_SPREAD = 2.5 / 255  # a grey file: 99% of pixels have max - min channel below this (JPEG noise)


def guess_kind(path: str | os.PathLike) -> tuple[str, str]:
    """Guesses what an image is: ``(kind, why)``, ``why`` a short phrase for a message.

    On the stored (coded) values: one channel, or three equal ones (99% of pixels within 2.5/255) ->
    "height"; three channels with mean R and G within 0.1 of 0.5 and mean B at least 0.75 (a tangent-space
    normal map's (0.5, 0.5, 1)) -> "normal"; any other colour image -> "photo". A grey photo guesses
    "height": say ``kind`` when it is one.

    Raises:
      UserError: the file cannot be read as an image.
    """
    path = Path(path)
    array, _ = _read_array(path)
    if array.ndim == 2:
        return "height", "one channel"
    spread = np.quantile(np.ptp(array[::4, ::4], axis=-1), 0.99)
    if spread <= _GREY_SPREAD:
        return "height", "grey (R = G = B)"
    mean = array.reshape(-1, 3).mean(axis=0)
    shown = "(" + ", ".join(f"{v:.2f}" for v in mean) + ")"
    if abs(mean[0] - 0.5) <= _NORMAL_MEAN_RG and abs(mean[1] - 0.5) <= _NORMAL_MEAN_RG and mean[2] >= _NORMAL_MIN_B:
        return "normal", f"bluish, mean RGB {shown} near a normal map's (0.5, 0.5, 1)"
    return "photo", f"colour, mean RGB {shown}, not a normal map's (0.5, 0.5, 1)"
