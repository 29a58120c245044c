"""TOML configs: parse, validate (every problem reported at once), and write back.

A config describes a texture (octaves, tone curve, normal map), a scene, and optionally a fit::

    base = "seed.toml"            # optional: start from another config (tables merge, lists replace)

    [texture]
    size = 512                    # base size in pixels: frequencies are lattice cells per pixel here
    variant = "glm"               # 3D kernel of non-periodic octaves: "glm" (GLM 0.9.9) | "fixed"
    supersample = 1               # samples per pixel per axis

    [[octaves]]                   # one table per octave
    kind = "3d"                   # "2d" | "3d"
    frequency = 0.015625          # cells per pixel at texture.size (1/64)
    amplitude = 1.0
    z = 0.37                      # 3D slice position
    offset = [0.0, 0.0]           # lattice units
    periodic = true               # tileable: frequency * size must be whole cells (even for 2D)

    [tone]
    curve = [0.0, 0.5, 1.0]       # optional monotone tone curve: outputs at evenly spaced inputs

    [normal]
    depth = 6.0                   # height of 1.0 in pixel spacings
    stencil = "triangles8"        # see asphaltfit.normal_map
    wrap = true

    [scene]                       # see asphaltfit.parse_scene

    [fit]
    steps = 300
    size = 256                    # fitting resolution
    optimizer = "adam"            # "adam" | "adamw" | "sgd" | "lamb"
    learning_rate = 0.05
    schedule = "constant"         # "constant" | "cosine" | "warmup_cosine"
    free = ["amplitudes", "tone"] # also "frequencies", "z", "depth"
    realization = "fixed"         # "fixed" | "random" (new offsets every step)
    seed = 0
    checkpoint_seconds = 5.0

    [[fit.targets]]
    reference = "../references/asphalt_02_height.json"   # an image or a fingerprint JSON
    kind = "height"                                       # "height" | "normal" | "photo"
    weights = { band_power_db = 1.0, quantiles = 20.0 }

Relative paths are relative to the config file. Errors name the file and the key.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import os
import tomllib
from pathlib import Path
from typing import Any

import tomli_w

from asphaltfit._src.errors import ConfigErrors, UserError
from asphaltfit._src.height import Octave, height_spec

__all__ = ["Config", "FitConfig", "Target", "load_config", "parse_config", "dump_config"]

STENCILS = ("triangles8", "4sample", "sobel3", "sobel5", "prewitt3", "prewitt5", "scharr3")
OPTIMIZERS = ("adam", "adamw", "sgd", "lamb")
SCHEDULES = ("constant", "cosine", "warmup_cosine")
FREE = ("amplitudes", "tone", "frequencies", "z", "depth")
KINDS = ("height", "normal", "photo")


@dataclasses.dataclass(frozen=True)
class Target:
    reference: str  # absolute path to an image or fingerprint
    kind: str
    weights: tuple[tuple[str, float], ...]


@dataclasses.dataclass(frozen=True)
class FitConfig:
    steps: int = 300
    size: int = 256
    optimizer: str = "adam"
    learning_rate: float = 0.05
    schedule: str = "constant"
    free: tuple[str, ...] = ("amplitudes", "tone")
    realization: str = "fixed"
    seed: int = 0
    checkpoint_seconds: float = 5.0
    targets: tuple[Target, ...] = ()


@dataclasses.dataclass(frozen=True)
class Config:
    path: str
    size: int
    variant: str
    supersample: int
    octaves: tuple[Octave, ...]
    tone: tuple[float, ...] | None
    depth: float
    stencil: str
    wrap: bool
    scene: Any  # asphaltfit Scene
    fit: FitConfig | None
    raw: dict  # the merged TOML document (base resolved), for writing back

    @property
    def spec(self):
        return height_spec(self.octaves, base_size=self.size, variant=self.variant, supersample=self.supersample)


# --- reading ------------------------------------------------------------------------------------------


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise UserError(str(path), "config file not found") from None
    except IsADirectoryError:
        raise UserError(str(path), "is a folder, not a config file") from None
    except tomllib.TOMLDecodeError as e:
        raise UserError(str(path), f"not valid TOML: {e}") from None
    except OSError as e:
        raise UserError(str(path), f"cannot read: {e.strerror}") from None


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _resolve_base(path: Path, doc: dict, seen: tuple[Path, ...] = ()) -> dict:
    base = doc.get("base")
    if base is None:
        return doc
    if not isinstance(base, str):
        raise UserError(str(path), f"base: expected a path string, got {base!r}")
    bpath = (path.parent / base).resolve()
    if bpath in seen:
        raise UserError(str(path), f"base: {base!r} includes itself")
    parent = _resolve_base(bpath, _read_toml(bpath), seen + (bpath,))
    # relative paths in the base are relative to the base file: make them absolute before merging
    parent = _absolutize(parent, bpath.parent)
    merged = _merge(parent, {k: v for k, v in doc.items() if k != "base"})
    return merged


def _absolutize(doc: dict, folder: Path) -> dict:
    doc = copy.deepcopy(doc)
    for t in doc.get("fit", {}).get("targets", []) or []:
        if isinstance(t, dict) and isinstance(t.get("reference"), str):
            t["reference"] = str((folder / t["reference"]).resolve())
    return doc


def load_config(path: str | os.PathLike) -> Config:
    """Reads and validates a config file; raises :class:`UserError` listing every problem."""
    path = Path(path)
    doc = _read_toml(path)
    doc = _resolve_base(path.resolve(), doc)
    return parse_config(doc, path=path)


class _Checker:
    def __init__(self):
        self.problems: list[str] = []

    def add(self, key: str, what: str):
        self.problems.append(f"{key}: {what}")

    def unknown(self, table: dict, allowed: tuple[str, ...], where: str):
        for k in table:
            if k not in allowed:
                hint = difflib.get_close_matches(k, allowed, n=1)
                more = f" (did you mean {hint[0]!r}?)" if hint else f" (expected one of {', '.join(allowed)})"
                self.add(f"{where}.{k}" if where else k, f"unknown key{more}")

    def tables(self, value, where: str, *, required: bool = False):
        """Yields ``(where[k], table)`` for each table of a TOML array of tables; reports anything else."""
        if required and (not isinstance(value, list) or not value):
            self.add(where, f"expected at least one [[{where}]] table")
            return
        if not isinstance(value, list):
            self.add(where, f"expected a list of [[{where}]] tables")
            return
        for k, t in enumerate(value):
            if isinstance(t, dict):
                yield f"{where}[{k}]", t
            else:
                self.add(f"{where}[{k}]", "expected a table")

    def table(self, doc: dict, key: str, where: str = "") -> dict:
        v = doc.get(key, {})
        if not isinstance(v, dict):
            self.add(f"{where}{key}", f"expected a table, got {type(v).__name__}")
            return {}
        return v

    def number(self, t: dict, key: str, where: str, default, *, lo=None, hi=None, lo_open=False, integer=False):
        v = t.get(key, default)
        name = f"{where}.{key}"
        ok_type = isinstance(v, int) if integer else isinstance(v, (int, float))
        if isinstance(v, bool) or not ok_type:
            self.add(name, f"expected {'an integer' if integer else 'a number'}, got {v!r}")
            return default
        if not math.isfinite(v):
            self.add(name, f"expected a finite number, got {v!r}")
            return default
        if lo is not None and (v <= lo if lo_open else v < lo):
            self.add(name, f"expected a value {'>' if lo_open else '>='} {lo}, got {v!r}")
            return default
        if hi is not None and v > hi:
            self.add(name, f"expected a value <= {hi}, got {v!r}")
            return default
        return v

    def choice(self, t: dict, key: str, where: str, default, choices):
        v = t.get(key, default)
        if v not in choices:
            hint = difflib.get_close_matches(str(v), choices, n=1)
            more = f" (did you mean {hint[0]!r}?)" if hint else ""
            self.add(f"{where}.{key}", f"expected one of {', '.join(map(repr, choices))}, got {v!r}{more}")
            return default
        return v

    def boolean(self, t: dict, key: str, where: str, default):
        v = t.get(key, default)
        if not isinstance(v, bool):
            self.add(f"{where}.{key}", f"expected true or false, got {v!r}")
            return default
        return v


TOP = ("base", "name", "texture", "octaves", "tone", "normal", "scene", "fit")


def parse_config(doc: dict, *, path: str | os.PathLike = "<config>") -> Config:
    """Validates a TOML document (already read) and returns a :class:`Config`."""
    from asphaltfit._src.scene import default_scene, parse_scene

    path = Path(path)
    c = _Checker()
    c.unknown(doc, TOP, "")
    tex = c.table(doc, "texture")
    c.unknown(tex, ("size", "variant", "supersample"), "texture")
    size = c.number(tex, "size", "texture", 512, lo=4, hi=65536, integer=True)
    variant = c.choice(tex, "variant", "texture", "glm", ("glm", "fixed"))
    supersample = c.number(tex, "supersample", "texture", 1, lo=1, hi=8, integer=True)

    octaves = []
    for w, o in c.tables(doc.get("octaves", []), "octaves", required=True):
        c.unknown(o, ("kind", "frequency", "amplitude", "z", "offset", "periodic"), w)
        kind = c.choice(o, "kind", w, "2d", ("2d", "3d"))
        freq = c.number(o, "frequency", w, 0.01, lo=0, lo_open=True, hi=64)
        amp = c.number(o, "amplitude", w, 1.0, lo=0)
        z = c.number(o, "z", w, 0.0)
        off = o.get("offset", [0.0, 0.0])
        if not (
            isinstance(off, list)
            and len(off) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in off)
        ):
            c.add(f"{w}.offset", f"expected two numbers [x, y], got {off!r}")
            off = [0.0, 0.0]
        periodic = c.boolean(o, "periodic", w, False)
        octaves.append(Octave(kind, float(freq), float(amp), float(z), (float(off[0]), float(off[1])), periodic))
    if octaves and not c.problems:
        try:
            height_spec(octaves, base_size=size, variant=variant, supersample=supersample)
        except ValueError as e:
            c.add("octaves", str(e))

    tone_t = c.table(doc, "tone")
    c.unknown(tone_t, ("curve",), "tone")
    tone = None
    if "curve" in tone_t:
        curve = tone_t["curve"]
        if not (
            isinstance(curve, list)
            and len(curve) >= 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in curve)
        ):
            c.add("tone.curve", "expected a list of at least 2 finite numbers")
        elif any(b < a for a, b in zip(curve, curve[1:], strict=False)) or curve[-1] <= curve[0]:
            c.add("tone.curve", "expected a non-decreasing curve with last > first")
        else:
            tone = tuple(float(v) for v in curve)

    nt = c.table(doc, "normal")
    c.unknown(nt, ("depth", "stencil", "wrap"), "normal")
    depth = c.number(nt, "depth", "normal", 4.0, lo=0)
    stencil = c.choice(nt, "stencil", "normal", "triangles8", STENCILS)
    wrap = c.boolean(nt, "wrap", "normal", True)

    scene = default_scene()
    if "scene" in doc:
        st = c.table(doc, "scene")
        scene = parse_scene(st, "scene", c.problems) if isinstance(doc["scene"], dict) else None

    fit = None
    if "fit" in doc:
        fit = _parse_fit(c, c.table(doc, "fit"), path)

    if c.problems:
        raise ConfigErrors(str(path), c.problems)
    return Config(
        path=str(path),
        size=int(size),
        variant=variant,
        supersample=int(supersample),
        octaves=tuple(octaves),
        tone=tone,
        depth=float(depth),
        stencil=stencil,
        wrap=wrap,
        scene=scene,
        fit=fit,
        raw=doc,
    )


def _parse_fit(c: _Checker, ft: dict, path: Path) -> FitConfig:
    from asphaltfit._src.stats import AVAILABLE_STATS, DEFAULT_STATS

    w = "fit"
    c.unknown(
        ft,
        (
            "steps",
            "size",
            "optimizer",
            "learning_rate",
            "schedule",
            "free",
            "realization",
            "seed",
            "checkpoint_seconds",
            "targets",
        ),
        w,
    )
    d = FitConfig()
    steps = c.number(ft, "steps", w, d.steps, lo=1, hi=10_000_000, integer=True)
    size = c.number(ft, "size", w, d.size, lo=16, hi=8192, integer=True)
    opt = c.choice(ft, "optimizer", w, d.optimizer, OPTIMIZERS)
    lr = c.number(ft, "learning_rate", w, d.learning_rate, lo=0, lo_open=True, hi=1e3)
    sched = c.choice(ft, "schedule", w, d.schedule, SCHEDULES)
    free = ft.get("free", list(d.free))
    if not (isinstance(free, list) and all(isinstance(v, str) for v in free)):
        c.add("fit.free", f"expected a list of names, got {free!r}")
        free = list(d.free)
    for v in free:
        if v not in FREE:
            hint = difflib.get_close_matches(v, FREE, n=1)
            c.add(
                "fit.free",
                f"unknown parameter {v!r}"
                + (f" (did you mean {hint[0]!r}?)" if hint else f" (expected some of {', '.join(FREE)})"),
            )
    real = c.choice(ft, "realization", w, d.realization, ("fixed", "random"))
    seed = c.number(ft, "seed", w, d.seed, lo=0, integer=True)
    cks = c.number(ft, "checkpoint_seconds", w, d.checkpoint_seconds, lo=0, lo_open=True)
    targets = []
    for tw, t in c.tables(ft.get("targets", []), "fit.targets"):
        c.unknown(t, ("reference", "kind", "weights"), tw)
        ref = t.get("reference")
        if not isinstance(ref, str) or not ref:
            c.add(f"{tw}.reference", "expected the path of an image or a fingerprint JSON")
            ref = ""
        else:
            ref = str((path.parent / ref).resolve()) if not os.path.isabs(ref) else ref
        kind = c.choice(t, "kind", tw, "height", KINDS)
        weights = t.get("weights", {s: 1.0 for s in DEFAULT_STATS[kind]})
        if not isinstance(weights, dict) or not weights:
            c.add(f"{tw}.weights", "expected a table of statistic = weight")
            weights = {}
        wl = []
        for name, val in weights.items():
            if name not in AVAILABLE_STATS[kind]:
                hint = difflib.get_close_matches(name, AVAILABLE_STATS[kind], n=1)
                c.add(
                    f"{tw}.weights.{name}",
                    f"not a {kind} statistic"
                    + (
                        f" (did you mean {hint[0]!r}?)"
                        if hint
                        else f" (expected some of {', '.join(AVAILABLE_STATS[kind])})"
                    ),
                )
            elif isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val) or val < 0:
                c.add(f"{tw}.weights.{name}", f"expected a weight >= 0, got {val!r}")
            else:
                wl.append((name, float(val)))
        targets.append(Target(ref, kind, tuple(wl)))
    return FitConfig(
        int(steps),
        int(size),
        opt,
        float(lr),
        sched,
        tuple(dict.fromkeys(free)),
        real,
        int(seed),
        float(cks),
        tuple(targets),
    )


# --- writing ------------------------------------------------------------------------------------------


def dump_config(doc: dict) -> str:
    """Serializes a config document to TOML text (``tomli_w``)."""
    return tomli_w.dumps(doc)
