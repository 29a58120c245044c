"""What a verb wrote, as a short table for the terminal: path, size in pixels, what the file is.

``describe_outputs(paths)`` reads image sizes from the files' headers (Pillow opens lazily: no pixel
is decoded) and names each file by :data:`OUTPUT_KINDS`; a file not listed there is described by its
suffix. ``next_step(fitted)`` is the one-line command to run after a fit, spelt with
``program_name()``: the command as it can be typed in this shell (``asphaltfit`` where that is the one
on the PATH, else the path it was run by, such as ``.venv/bin/asphaltfit``).

``fit_report(history, weights=...)`` is the verdict that ends a fit: the loss, then each statistic group
(:data:`STAT_GROUPS`: spectrum, orientation, values, colour, slopes, structure) with its terms'
distances to the reference at the first and last step, the ratio last / first (the distance relative to
the start: 0.2 = a fifth of the start's), and a word for it (``better`` below :data:`BETTER`, ``worse``
above :data:`WORSE`, else ``unchanged``); a group's ratio is the geometric mean of its terms' (the terms
have different units; their ratios have none). When a group got worse, or the loss kept most of its
start, a ``suggestion:`` line says what to change.
"""

from __future__ import annotations

import math
import os
import shlex
import shutil
import struct
import sys
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

from PIL import Image

__all__ = [
    "BETTER",
    "OUTPUT_KINDS",
    "STAT_GROUPS",
    "WORSE",
    "describe_outputs",
    "fit_report",
    "next_step",
    "program_name",
    "stat_group",
]

#: File name -> what it is (one line).
OUTPUT_KINDS: dict[str, str] = {
    "fitted.toml": "the fitted config: complete, every verb reads it",
    "history.csv": "loss and each statistic's distance per step",
    "checkpoint.npz": "the fit's state (continue with --resume)",
    "height.png": "height map (grey, brighter = higher)",
    "normal.png": "tangent-space normal map",
    "render.png": "the config's road scene (sRGB)",
    "asphaltfit.toml": "the config of this export (reproduces it)",
    "preview.png": "comparison sheet: reference, before, after, statistics",
    "material.gltf": "glTF 2.0 material on a tiled plane (engines, viewers)",
    "material.py": "Blender script building the material (blender --python)",
    "photo.png": "the fit's photo render, as compared with the photo (sRGB)",
    "albedo.png": "base colour (sRGB)",
    "roughness.png": "roughness (linear grey)",
}
_BY_SUFFIX = {".glsl": "GLSL height and normal functions", ".json": "fingerprint", ".png": "image"}


def _pixels(path: Path) -> str:
    """``W x H`` from the file's header ("" when it is not an image). A PNG's is read directly: Pillow
    refuses to open images over 179M pixels (a 16384² export) as possible decompression bombs."""
    try:
        with open(path, "rb") as f:
            head = f.read(24)
        if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
            width, height = struct.unpack(">II", head[16:24])
            return f"{width} x {height}"
        with Image.open(path) as im:
            return f"{im.size[0]} x {im.size[1]}"
    except (OSError, ValueError, Image.DecompressionBombError):  # not an image, or one Pillow will not open
        return ""


def describe_outputs(paths: Iterable[str | os.PathLike]) -> list[str]:
    """One line per existing file: ``path  W x H  what it is`` (columns aligned)."""
    rows = []
    for p in map(Path, paths):
        if not p.is_file():
            continue
        what = OUTPUT_KINDS.get(p.name) or _BY_SUFFIX.get(p.suffix.lower(), "")
        rows.append((str(p), _pixels(p) if p.suffix.lower() in (".png", ".jpg", ".jpeg") else "", what))
    if not rows:
        return []
    wide = max(len(r[0]) for r in rows)
    return [f"  {path:<{wide}}  {px:>11}  {what}".rstrip() for path, px, what in rows]


def next_step(fitted: str | os.PathLike, *, size: int = 2048, program: str = "asphaltfit") -> str:
    """The command that exports a fit's textures at ``size`` for use in a renderer, run as ``program``
    (:func:`program_name`)."""
    folder = Path(fitted).parent / f"textures_{size}"
    return f"next: {program} export {shlex.quote(str(fitted))} --size {size} --gltf --out {shlex.quote(str(folder))}"


def program_name(
    argv0: str | None = None,
    *,
    which: Callable[[str], str | None] = shutil.which,
    executable: str | None = None,
    cwd: str | os.PathLike | None = None,
) -> str:
    """How to type the command that is running, so that a printed ``next:`` line runs as printed.

    ``argv0`` (``sys.argv[0]``) is the console script (``.../bin/asphaltfit``): ``asphaltfit`` when the
    PATH finds that same file, else its path (relative to ``cwd`` when it lies inside it, else
    absolute). ``python -m asphaltfit`` (``argv0`` ending in ``__main__.py``): ``PYTHON -m asphaltfit``
    with ``executable`` (``sys.executable``) spelt the same way. Anything else (a Python caller of
    ``cli.main``): ``asphaltfit``.
    """
    argv0 = sys.argv[0] if argv0 is None else argv0
    cwd = Path.cwd() if cwd is None else Path(cwd)

    def typed(path: str) -> str:  # spelt as given (links kept), relative to cwd where it lies inside
        full = Path(os.path.abspath(os.path.join(cwd, path)))
        try:
            relative = full.relative_to(os.path.abspath(cwd))
        except ValueError:
            return shlex.quote(str(full))
        return shlex.quote(str(relative) if relative.parent != Path(".") else f"./{relative}")

    name = Path(argv0).name
    if name == "asphaltfit":
        found = which("asphaltfit")
        if found is not None and Path(found).resolve() == Path(cwd, argv0).resolve():
            return "asphaltfit"
        return typed(argv0)
    if name == "__main__.py":
        python = sys.executable if executable is None else executable
        found = which(Path(python).name)
        spelt = Path(python).name if found and Path(found).resolve() == Path(python).resolve() else typed(python)
        return f"{spelt} -m asphaltfit"
    return "asphaltfit"


# ------------------------------------------------------------------------------------- fit verdict
#: Statistic group -> the statistics it holds (``stats.STATISTICS`` names); a statistic not listed is
#: a group of its own.
STAT_GROUPS: dict[str, tuple[str, ...]] = {
    "spectrum": ("band_power_db", "hann_band_power_db", "normal_band_power_db", "pyramid_var_db", "ps_band_energy_db"),
    "orientation": ("hann_orientation_db", "ps_cross_orientation"),
    "values": ("quantiles", "level_histogram"),
    "colour": ("channel_quantiles", "chroma_quantiles"),
    "slopes": ("slope_quantiles", "tilt_quantiles", "nx_quantiles", "ny_quantiles"),
    "structure": (
        "pyramid_skew",
        "pyramid_kurt",
        "ps_lowpass_autocorr",
        "ps_magnitude_autocorr",
        "ps_cross_scale_magnitude",
        "ps_cross_scale_phase",
    ),
}
#: A ratio last / first below BETTER is "better", above WORSE "worse" (a 5% band either side of 1).
BETTER, WORSE = 0.95, 1.05
# what each group is, for the suggestion
_GROUP_WHAT = {
    "spectrum": "how much relief there is at each scale",
    "orientation": "the direction of streaks and cracks",
    "values": "the height (or brightness) distribution",
    "colour": "the colours",
    "slopes": "how steep the relief is",
    "structure": "the shape of the features (skew, edges, cracks)",
}
_STAT_GROUP = {stat: group for group, stats in STAT_GROUPS.items() for stat in stats}


def stat_group(term: str) -> str:
    """The group of a loss term ``kind.statistic`` (or a bare statistic name)."""
    stat = term.split(".", 1)[-1]
    return _STAT_GROUP.get(stat, stat)


def _ratio(first: float, last: float) -> float:
    """last / first of a distance (>= 0); 1 where both are 0, inf where only the start is 0."""
    if first > 0:
        return last / first
    return 1.0 if last <= 0 else math.inf


def _word(ratio: float) -> str:
    return "better" if ratio < BETTER else "worse" if ratio > WORSE else "unchanged"


def fit_report(
    history: list[dict], *, weights: Mapping[str, float] | None = None, steps: int | None = None
) -> list[str]:
    """The lines that end a fit (module docstring): loss, a verdict per statistic group, suggestions.

    Args:
      history: the fit's rows, each ``{"step", "loss", "seconds", "kind.statistic": distance, ...}``.
      weights: ``"kind.statistic"`` -> its weight in the loss, for the suggestion (optional).
      steps: the steps the fit ran (default: the last row's step).

    Returns:
      Lines to print (none for an empty history).
    """
    if not history:
        return []
    first, last = history[0], history[-1]
    steps = int(last["step"] if steps is None else steps)
    terms = [k for k in last if k not in ("step", "loss", "seconds")]
    loss_ratio = _ratio(first["loss"], last["loss"])
    lines = [
        f"fit: {steps} steps in {last['seconds']:.1f} s; loss {first['loss']:.4g} -> {last['loss']:.4g}"
        f" ({_relative(loss_ratio)})"
    ]
    groups: dict[str, list[str]] = {}
    for term in terms:
        groups.setdefault(stat_group(term), []).append(term)
    wide = max(len(t) for t in terms) if terms else 0
    worse_groups = []
    for group, members in groups.items():
        ratios = [_ratio(first[t], last[t]) for t in members]
        finite = [r for r in ratios if math.isfinite(r)]
        if len(finite) == len(ratios) and all(r > 0 for r in finite):
            ratio = math.exp(sum(math.log(r) for r in finite) / len(finite))
        else:  # a term that was 0 at the start, or reached 0: its own ratio decides
            ratio = max(ratios) if any(r > 1 for r in ratios) else min(ratios)
        word = _word(ratio)
        if word == "worse" or any(_word(r) == "worse" for r in ratios):
            worse_groups.append((group, [t for t, r in zip(members, ratios, strict=True) if r > WORSE]))
        lines.append(f"  {group}: {word}, distance to the reference {_relative(ratio)}")
        for t, r in zip(members, ratios, strict=True):
            lines.append(f"    {t:<{wide}}  {first[t]:10.4g} -> {last[t]:10.4g}  {_word(r)} ({_relative(r)})")
    for group, members in worse_groups:
        what = _GROUP_WHAT.get(group, group)
        terms_text = ", ".join(members) or group
        raise_text = ""
        if weights and members:
            term = members[0]
            w = weights.get(term)
            if w is not None:
                stat = term.split(".", 1)[-1]
                raise_text = f" (e.g. {stat} = {_number(2 * w)} in the target's weights, now {_number(w)})"
        lines.append(
            f"suggestion: {group} ({what}) got worse: {terms_text}. The other statistics outweigh it; raise its"
            f" weight{raise_text}, or run more --steps"
        )
    if loss_ratio > 0.5 and steps > 1:
        lines.append(
            f"suggestion: the loss kept {_relative(loss_ratio)}: this config may not suit the reference;"
            " try more --steps, a config with more structure layers (configs/structured.toml), or add 'shape'"
            " to fit.free"
        )
    return lines


def _relative(ratio: float) -> str:
    """A ratio last / first as said: ``0.31 of the start``, ``2.4x the start``, ``up from 0``."""
    if not math.isfinite(ratio):
        return "up from 0 at the start"
    return f"{ratio:.2g}x the start" if ratio > 1 else f"{ratio:.2g} of the start"


def _number(x: float) -> str:
    return f"{x:g}"
