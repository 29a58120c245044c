"""How large an image asphaltfit makes: one bound on a side in pixels, checked before anything is allocated.

Every size a user gives (each verb's ``--size``, ``--render-size``, ``texture.size``, ``[scene] width`` and
``height``) is at most :data:`MAX_SIDE` pixels a side; a fit's (``fit --size``, ``fit.size``) at most
:data:`MAX_FIT_SIDE`, since its gradients hold many images of that size at once. A size over the bound is
refused with the memory it would have needed (:func:`image_bytes`), so that a typo (``--size 100000``) costs
one line, not an abort inside XLA or a machine swapping for minutes.
"""

from __future__ import annotations

from asphaltfit._src.core.errors import UserError

__all__ = ["MAX_FIT_SIDE", "MAX_SIDE", "check_side", "check_width_by_height", "describe_bytes", "image_bytes"]

#: The largest side, in pixels, of an image asphaltfit computes: a 16384 x 16384 float32 channel is 1 GiB.
MAX_SIDE = 16384
#: The largest side of a fit (its steps hold the texture, its statistics and their gradients).
MAX_FIT_SIDE = 8192
_FLOAT32 = 4  # bytes


def image_bytes(width: int, height: int, *, channels: int = 1) -> int:
    """The bytes of one float32 image of ``width`` x ``height`` pixels and ``channels`` channels."""
    return int(width) * int(height) * int(channels) * _FLOAT32


def describe_bytes(n: int) -> str:
    """``n`` bytes for a message: ``"37 GiB"``, ``"512 MiB"``, ``"4.0 KiB"``."""
    for unit, scale in (("TiB", 1 << 40), ("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            value = n / scale
            return f"{value:.0f} {unit}" if value >= 10 else f"{value:.1f} {unit}"
    return f"{n} bytes"


def check_side(value: int, flag: str, *, lo: int, hi: int = MAX_SIDE, what: str = "pixels a side") -> int:
    """``value`` when ``lo <= value <= hi``; else a ``UserError`` naming ``flag`` (a command-line option or a
    config key) and, above ``hi``, the memory one float32 RGB image of that size would need.

    Example:
      >>> check_side(100000, "--size", lo=16)   # UserError: --size: expected 16..16384 pixels a side, ...
    """
    value = int(value)
    if lo <= value <= hi:
        return value
    why = f"expected {lo}..{hi} {what}, got {value}"
    if value > hi:
        need = describe_bytes(image_bytes(value, value, channels=3))
        why += f" (a {value} x {value} RGB image alone needs {need} of memory)"
    raise UserError(flag, why)


def check_width_by_height(width: int, height: int, flag: str, *, hi: int = MAX_SIDE) -> tuple[int, int]:
    """``(width, height)`` when each side is in ``1..hi``; else a ``UserError`` as :func:`check_side`'s."""
    width, height = int(width), int(height)
    if 1 <= width <= hi and 1 <= height <= hi:
        return width, height
    why = f"expected WxH with each side 1..{hi} pixels, got {width}x{height}"
    if max(width, height) > hi:
        why += f" (that RGB image alone needs {describe_bytes(image_bytes(width, height, channels=3))} of memory)"
    raise UserError(flag, why)
