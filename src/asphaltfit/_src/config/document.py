"""TOML configs: parse, validate (every problem reported at once), and write back from typed values.

A config describes a texture (octaves, tone curve, normal map), a scene, and optionally a fit::

    base = "seed.toml"            # optional: start from another config (tables merge, lists replace)
    name = "asphalt"              # optional

    [texture]
    size = 512                    # base size in pixels: frequencies are lattice cells per pixel here
    variant = "glm"               # 3D kernel of non-periodic octaves: "glm" (GLM 0.9.9) | "fixed"
    supersample = 1               # samples per pixel per axis

    [[octaves]]                   # one table per octave
    name = "coarse"               # optional, unique: how a derived config addresses it
    kind = "3d"                   # "2d" | "3d"
    frequency = 0.015625          # cells per pixel at texture.size (1/64)
    amplitude = 1.0
    z = 0.37                      # 3D slice position
    offset = [0.0, 0.0]           # lattice units
    periodic = true               # tileable: frequency * size must be whole cells (even for 2D)
    stretch = [1.0, 1.0]          # optional: features this many times longer along x, y (streaks)

    [tone]
    curve = [0.0, 0.5, 1.0]       # optional monotone tone curve: outputs at evenly spaced inputs

    [normal]
    depth = 6.0                   # height of 1.0 in pixel spacings
    stencil = "triangles8"        # see asphaltfit.normal_map
    wrap = true

    [scene]                       # see asphaltfit.parse_scene

    [photo]                       # how photo targets render the texture (photo.py): top-down, one light
    effects = ["diffuse", "specular"]
    elevation_deg = 45.0          # light above the road plane, (0, 90]
    azimuth_deg = 135.0           # 0 = toward image right, 90 = toward image top
    diffuse = 1.0                 # the light's intensity
    ambient = 0.25
    specular = 0.04
    shininess = 16.0
    albedo = [[0.03, 0.03, 0.03], [0.22, 0.22, 0.22]]   # optional ramp: linear RGB at evenly spaced heights

    [fit]
    steps = 300
    size = 256                    # fitting resolution
    optimizer = "adam"            # "adam" | "adamw" | "sgd" | "lamb"
    learning_rate = 0.05
    schedule = "constant"         # "constant" | "cosine" | "warmup_cosine"
    free = ["amplitudes", "tone"] # also "frequencies" (non-periodic octaves), "z", "depth" (normal, photo
                                  # targets), "shape" (jitter, width, sharpness, warp of the structure
                                  # layers), and for photos "light_direction", "ambient", "diffuse",
                                  # "specular", "shininess", "albedo" (not with "diffuse": confounded)
    realization = "fixed"         # "fixed" | "several" (a few noise realizations, in turn, shuffled) | "random"
    realizations = 4              # how many, for "several": the fit matches their expected statistics
    seed = 0
    checkpoint_seconds = 5.0
    pattern = "config"            # "config": the octaves' offsets as written | "reference": drawn from
                                  # the reference's content, so fits of different surfaces differ
    search = false                # true: a structure search drops the layers the reference lacks first
    search_seconds = 30.0         # no search round starts after this much time

    [[fit.targets]]
    reference = "../references/asphalt_02_height.json"   # an image or a fingerprint JSON
    kind = "height"                                       # "height" | "normal" | "photo"
    weights = { band_power_db = 1.0, quantiles = 20.0 }   # default: stats.DEFAULT_STATS[kind], each 1.0

A derived config (``base = ...``) changes one entry of an array of tables of its base without
restating the others: ``[octaves.fine]`` (the octave with ``name = "fine"``) or ``[octaves.2]`` (by
index) holds the keys to change; ``[scene.lights.0]`` and ``[fit.targets.0]`` work the same way. A
written config (:func:`config_document`, ``fitted.toml``) is always complete.

Relative paths are relative to the config file (a base's, relative to the base). Every problem is
collected and reported at once (:class:`~asphaltfit._src.core.errors.ConfigErrors`), each as
``<file>: <dotted.key>: <what was wrong>; expected <what>[; try <TOML>]`` (:mod:`asphaltfit._src.config.validate`).

:func:`config_document` writes a :class:`Config` back as a complete document (every table, ``base``
resolved) that :func:`parse_config` reads as the same config.
"""

from __future__ import annotations

import copy
import dataclasses
import errno
import os
import tomllib
from pathlib import Path

import tomli_w

from asphaltfit._src.config import validate
from asphaltfit._src.config.tables import photo_table, read_photo, read_scene, scene_table
from asphaltfit._src.core import limits
from asphaltfit._src.core.errors import ConfigErrors, Problem, UserError
from asphaltfit._src.io import inputs
from asphaltfit._src.noise.registry import BASES
from asphaltfit._src.stats.statistics import AVAILABLE_STATS, DEFAULT_STATS
from asphaltfit._src.texture.height import BLENDS, HeightSpec, Octave, height_spec, whole_cells
from asphaltfit._src.texture.normals import STENCILS
from asphaltfit._src.texture.photo import Photo
from asphaltfit._src.texture.scene import Scene, default_scene

__all__ = [
    "Config",
    "FitConfig",
    "ImageNotConfig",
    "Target",
    "config_document",
    "dump_config",
    "load_config",
    "parse_config",
]

VARIANTS = ("glm", "fixed")
OCTAVE_KINDS = tuple(BASES)
_DEFAULT_OCTAVE = Octave(kind="2d", frequency=1.0, amplitude=1.0)  # the shape parameters' defaults
OPTIMIZERS = ("adam", "adamw", "sgd", "lamb")
SCHEDULES = ("constant", "cosine", "warmup_cosine")
PHOTO_FREE = ("light_direction", "ambient", "diffuse", "specular", "shininess", "albedo")
FREE = ("amplitudes", "tone", "frequencies", "z", "depth", "shape", *PHOTO_FREE)
KINDS = ("height", "normal", "photo")
REALIZATIONS = ("fixed", "several", "random")
#: fit.pattern: the octaves' offsets as the config writes them, or drawn from the reference (``fit_loop``).
PATTERNS = ("config", "reference")
#: ``jax.random.PRNGKey`` keeps 32 bits of a seed: a larger one would silently be another seed.
SEED_MAX = 2**32 - 1

TOP_KEYS = ("base", "name", "texture", "octaves", "tone", "normal", "scene", "photo", "fit")
TEXTURE_KEYS = ("size", "variant", "supersample")
OCTAVE_KEYS = (
    "name",
    "kind",
    "frequency",
    "amplitude",
    "z",
    "offset",
    "periodic",
    "jitter",
    "width",
    "sharpness",
    "warp",
    "blend",
    "stretch",
)
TONE_KEYS = ("curve",)
NORMAL_KEYS = ("depth", "stencil", "wrap")
FIT_KEYS = (
    "steps",
    "size",
    "optimizer",
    "learning_rate",
    "schedule",
    "free",
    "realization",
    "realizations",
    "seed",
    "checkpoint_seconds",
    "pattern",
    "search",
    "search_seconds",
    "targets",
)
TARGET_KEYS = ("reference", "kind", "weights")


@dataclasses.dataclass(frozen=True)
class Target:
    """One ``[[fit.targets]]`` table.

    Attributes:
      reference: path of an image or a fingerprint JSON (absolute once parsed from a file).
      kind: one of :data:`KINDS`.
      weights: ``((statistic, weight), ...)``; never empty after parsing (default:
        ``stats.DEFAULT_STATS[kind]``, each 1.0).
    """

    reference: str
    kind: str
    weights: tuple[tuple[str, float], ...]


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """The ``[fit]`` table (module docstring); the defaults are a missing key's."""

    steps: int = 300
    size: int = 256
    optimizer: str = "adam"
    learning_rate: float = 0.05
    schedule: str = "constant"
    free: tuple[str, ...] = ("amplitudes", "tone")
    realization: str = "fixed"
    realizations: int = 4
    seed: int = 0
    checkpoint_seconds: float = 5.0
    pattern: str = "config"
    search: bool = False
    search_seconds: float = 30.0
    targets: tuple[Target, ...] = ()


@dataclasses.dataclass(frozen=True)
class Config:
    """A validated config (module docstring). Build with keywords; ``spec`` is derived.

    Attributes:
      path: the config file, as given (relative references were resolved against its folder).
      name: the ``name`` key, ``""`` when absent.
      size, variant, supersample: the ``[texture]`` table.
      octaves: the ``[[octaves]]`` tables.
      octave_names: each octave's ``name`` (``""`` when it has none), by which a derived config
        addresses it (``[octaves.fine]``).
      tone: ``[tone].curve``, or ``None``.
      depth, stencil, wrap: the ``[normal]`` table.
      scene: the ``[scene]`` table (:func:`asphaltfit.default_scene` when absent).
      fit: the ``[fit]`` table, or ``None``.
      photo: the ``[photo]`` table (``photo.Photo()`` when absent): how photo targets render.
      doc: the TOML document it was parsed from, ``base`` merged in (not compared; stale after
        ``dataclasses.replace``: write a config with :func:`config_document`).
      spec: ``height_spec`` of the octaves, built once here (and again by ``dataclasses.replace``).
    """

    path: str
    name: str
    size: int
    variant: str
    supersample: int
    octaves: tuple[Octave, ...]
    tone: tuple[float, ...] | None
    depth: float
    stencil: str
    wrap: bool
    scene: Scene
    fit: FitConfig | None
    photo: Photo = Photo()
    octave_names: tuple[str, ...] = ()
    doc: dict | None = dataclasses.field(default=None, compare=False, repr=False)
    spec: HeightSpec = dataclasses.field(init=False, compare=False, repr=False)

    def __post_init__(self):
        spec = height_spec(self.octaves, base_size=self.size, variant=self.variant, supersample=self.supersample)
        object.__setattr__(self, "spec", spec)


# --- reading --------------------------------------------------------------------------------------------


#: The largest config file read (the shipped ones are under 4 KiB).
CONFIG_LIMIT = 4 << 20
#: How deeply tables and arrays may nest in a config (a config's deepest is 4: ``fit.targets[0].weights``).
MAX_DEPTH = 32


class ImageNotConfig(UserError):
    """An image was given where a config was expected (the CLI adds which option takes it)."""


def _depth(doc) -> int:
    """How deeply ``doc``'s tables and arrays nest (counted without recursion)."""
    deepest, stack = 0, [(doc, 1)]
    while stack:
        value, depth = stack.pop()
        deepest = max(deepest, depth)
        if depth <= MAX_DEPTH:
            children = value.values() if isinstance(value, dict) else value if isinstance(value, list) else ()
            stack.extend((v, depth + 1) for v in children if isinstance(v, dict | list))
    return deepest


def _read_toml(path: Path) -> dict:
    data = inputs.read_bytes(path, what="config file", limit=CONFIG_LIMIT)
    if inputs.looks_like_image(path, data):
        raise ImageNotConfig(str(path), "is an image, not a config (a TOML file)")
    text = inputs.decode_text(path, data, what="config file")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise UserError(str(path), f"not valid TOML: {e}") from None
    except RecursionError:
        raise UserError(str(path), f"not a config: tables or arrays nested more than {MAX_DEPTH} deep") from None
    if _depth(doc) > MAX_DEPTH:
        raise UserError(str(path), f"not a config: tables or arrays nested more than {MAX_DEPTH} deep")
    return doc


def _merge(base: dict, over: dict, problems: list[Problem], at: str = "") -> dict:
    """``over`` on top of ``base``: tables merge key by key; a table over an array of tables patches
    entries of it (:func:`_patch`); anything else (lists included) replaces."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        where = f"{at}.{k}" if at else str(k)
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v, problems, where)
        elif isinstance(v, dict) and _is_table_array(out.get(k)):
            out[k] = _patch(out[k], v, problems, where)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _is_table_array(value) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(e, dict) for e in value)


def _patch(entries: list[dict], over: dict, problems: list[Problem], at: str) -> list[dict]:
    """``[octaves.fine]`` / ``[octaves.2]`` in a derived config: each key of ``over`` names an entry
    of the base's array of tables, by its ``name`` key or by its index; that entry's keys merge."""
    out = copy.deepcopy(entries)
    names = {e["name"]: i for i, e in enumerate(out) if isinstance(e.get("name"), str) and e["name"]}
    for key, table in over.items():
        index = names.get(key)
        if index is None and str(key).isdigit() and int(key) < len(out):
            index = int(key)
        where = f"{at}.{validate.toml_key(key)}"
        if index is None:
            known = ", ".join([*(validate.toml_value(n) for n in names), f"an index 0..{len(out) - 1}"])
            problems.append(Problem(key=where, what="no such entry in the base", expected=f"one of {known}"))
        elif not isinstance(table, dict):
            problems.append(Problem(key=where, what=f"got {validate.show(table)}", expected=f"a table [{where}]"))
        else:
            out[index] = _merge(out[index], table, problems, f"{at}[{index}]")
    return out


def _absolutize(doc: dict, folder: Path) -> dict:
    """``doc`` with its target references made absolute (relative to ``folder``)."""
    doc = copy.deepcopy(doc)
    fit = doc.get("fit")
    targets = fit.get("targets") if isinstance(fit, dict) else None
    for t in targets if isinstance(targets, list) else []:
        if isinstance(t, dict) and isinstance(t.get("reference"), str) and t["reference"]:
            t["reference"] = str(inputs.resolve(folder / t["reference"]))
    return doc


def _base_problem(path: Path, base, why: str, expected: str) -> ConfigErrors:
    what = f"got {validate.show(base)}" + (f" ({why})" if why else "")
    return ConfigErrors(str(path), [Problem(key="base", what=what, expected=expected)])


def _loops(path: Path) -> bool:
    try:
        os.stat(path)
    except OSError as e:
        return e.errno == errno.ELOOP
    except ValueError:  # a NUL in the name
        return False
    return False


def _resolve_base(doc: dict, path: Path, chain: tuple[Path, ...] = ()) -> dict:
    """``doc`` merged over its ``base`` (recursively); ``base`` is relative to ``path``'s folder."""
    if "base" not in doc:
        return doc
    base = doc["base"]
    here = inputs.resolve(path)
    if not isinstance(base, str) or not base:
        raise _base_problem(path, base, "", "the path of a config file, relative to this one")
    base_path = inputs.resolve(here.parent / base)
    if base_path == here or base_path in chain:
        cycle = " -> ".join(p.name for p in (*chain, here, base_path))
        raise _base_problem(path, base, f"a cycle: {cycle}", "a base that does not include this file again")
    if not base_path.is_file():
        why = f"{base_path} is a loop of symbolic links" if _loops(base_path) else f"{base_path} is not a file"
        raise _base_problem(path, base, why, "the path of a config file, relative to this one")
    parent = _resolve_base(_read_toml(base_path), base_path, chain + (here,))
    # relative paths in the base are relative to the base file: make them absolute before merging
    parent = _absolutize(parent, base_path.parent)
    problems: list[Problem] = []
    merged = _merge(parent, {k: v for k, v in doc.items() if k != "base"}, problems)
    if problems:
        raise ConfigErrors(str(path), problems)
    return merged


def load_config(path: str | os.PathLike) -> Config:
    """Reads and validates a config file.

    Raises:
      UserError: the file (or its base) cannot be read or is not TOML.
      ConfigErrors: every problem in the config, at once.
    """
    path = Path(path)
    return parse_config(_read_toml(path), path=path)


def parse_config(doc: dict, *, path: str | os.PathLike = "<config>", checker: validate.Checker | None = None) -> Config:
    """Validates a TOML document (already read) and returns a :class:`Config`.

    ``base`` and relative references are resolved against ``path``'s folder. ``checker`` (a
    :class:`~asphaltfit._src.config.validate.Checker`, new by default) sees every table and key read; the
    config reference (``config/reference.py``) passes one that records them.

    Raises:
      ConfigErrors: every problem in the document, at once.

    Example:
      >>> cfg = parse_config({"octaves": [{"kind": "2d", "frequency": 0.0625, "amplitude": 1.0}]})
    """
    if not isinstance(doc, dict):
        raise ValueError(f"parse_config: doc must be a dict (a parsed TOML document), got {type(doc).__name__}")
    path = Path(path)
    doc = _resolve_base(doc, path)
    c = validate.Checker() if checker is None else checker
    c.keys(doc, TOP_KEYS, "")
    name = c.value(doc, "name", "", validate.text(one_line=True), default="")

    texture = c.table(doc, "texture", "") or {}
    c.keys(texture, TEXTURE_KEYS, "texture")
    problems_before = len(c.problems)
    size = c.value(texture, "size", "texture", validate.integer(lo=4, hi=limits.MAX_SIDE), default=512)
    size_ok = len(c.problems) == problems_before
    variant = c.value(texture, "variant", "texture", validate.one_of(VARIANTS), default="glm")
    supersample = c.value(texture, "supersample", "texture", validate.integer(lo=1, hi=8), default=1)

    octaves, octave_names = _read_octaves(c, doc, size if size_ok else None)
    blended = [k for k, o in enumerate(octaves) if o.blend != "add"]
    if supersample > 1 and blended:
        c.got(
            "texture.supersample",
            supersample,
            "1 when an octave blends by max or min",
            why=f"octave {blended[0]} has blend = {validate.toml_value(octaves[blended[0]].blend)}: the box average"
            " of a max is not the max of box averages",
            hint="supersample = 1",
        )
    tone = _read_tone(c, doc)

    normal = c.table(doc, "normal", "") or {}
    c.keys(normal, NORMAL_KEYS, "normal")
    depth = c.value(normal, "depth", "normal", validate.number(lo=0), default=4.0)
    stencil = c.value(normal, "stencil", "normal", validate.one_of(STENCILS), default="triangles8")
    wrap = c.value(normal, "wrap", "normal", validate.boolean, default=True)

    scene = default_scene()
    if "scene" in doc:
        scene = read_scene(c, doc["scene"], at="scene")

    photo = Photo()
    if "photo" in doc:
        photo = read_photo(c, doc["photo"], at="photo") or photo

    fit = None
    if "fit" in doc:
        fit_table = c.table(doc, "fit", "")
        if fit_table is not None:
            fit = _read_fit(c, fit_table, path, octaves)

    c.raise_if_any(str(path))
    return Config(
        path=str(path),
        name=name,
        size=size,
        variant=variant,
        supersample=supersample,
        octaves=tuple(octaves),
        octave_names=tuple(octave_names),
        tone=tone,
        depth=depth,
        stencil=stencil,
        wrap=wrap,
        scene=scene,
        fit=fit,
        photo=photo,
        doc=doc,
    )


def _stretch(x):
    values = validate.vector(2)(x)  # raises Invalid for anything but two numbers
    if not all(1 / 64 <= v <= 64 for v in values):
        raise validate.Invalid()
    return values


_STRETCH = validate.Check("a list of 2 numbers in [1/64, 64]", _stretch)


def _check_period(
    c: validate.Checker, where: str, kind: str, frequency: float, size: int, stretch: float = 1.0, axis: str = "x"
) -> None:
    """Checks a periodic octave's frequency as ``height_spec`` does (along one axis, ``frequency / stretch``),
    hinting the closest period that works."""
    cells, period, whole = whole_cells(frequency, size, stretch)
    if whole and (not BASES[kind].even_period or period % 2 == 0):
        return
    if BASES[kind].even_period:
        # the hexagonal lattice of 2D simplex noise repeats every two rows: an even period
        fix = max(2, 2 * int(round(cells / 2))) if not whole else period + 1
        expected = f"an even whole number of cells across texture.size for a periodic {kind} octave"
    else:
        fix = max(1, period)
        expected = "a whole number of cells across texture.size for a periodic octave"
    along = "" if stretch == 1.0 else f" along {axis} (frequency / stretch {stretch:g})"
    c.got(
        f"{where}.frequency",
        frequency,
        expected,
        why=f"{cells:.6g} cells across texture.size = {size}{along}",
        hint=f"frequency = {validate.toml_value(fix * stretch / size)}",
    )


def _read_octaves(c: validate.Checker, doc: dict, size: int | None) -> tuple[list[Octave], list[str]]:
    octaves, names = [], []
    for where, o in c.tables(doc, "octaves", "", required=True):
        c.keys(o, OCTAVE_KEYS, where)
        name_check = validate.text(expected="a string (its name in derived configs)", one_line=True)
        name = c.value(o, "name", where, name_check, default="")
        if name and name in names:
            c.got(f"{where}.name", name, "a name no other octave has")
        names.append(name)
        start = len(c.problems)
        kind = c.value(o, "kind", where, validate.one_of(OCTAVE_KINDS), default="2d")
        frequency = c.value(o, "frequency", where, validate.number(lo=0, hi=64, lo_open=True), default=0.01)
        frequency_ok = len(c.problems) == start
        amplitude = c.value(o, "amplitude", where, validate.number(lo=0, scale=validate.RELATIVE), default=1.0)
        z = c.value(o, "z", where, validate.number(scale=validate.LATTICE), default=0.0)
        offset = c.value(o, "offset", where, validate.vector(2, scale=validate.LATTICE), default=(0.0, 0.0))
        periodic = c.value(o, "periodic", where, validate.boolean, default=False)
        d = _DEFAULT_OCTAVE
        shape = {
            "jitter": c.value(o, "jitter", where, validate.number(lo=0, hi=1), default=d.jitter),
            "width": c.value(o, "width", where, validate.number(lo=0, hi=1, lo_open=True), default=d.width),
            "sharpness": c.value(
                o, "sharpness", where, validate.number(lo=0, hi=64, lo_open=True), default=d.sharpness
            ),
            "warp": c.value(o, "warp", where, validate.number(lo=0, hi=4), default=d.warp),
            "blend": c.value(o, "blend", where, validate.one_of(BLENDS), default=d.blend),
        }
        start = len(c.problems)
        shape["stretch"] = c.value(o, "stretch", where, _STRETCH, default=d.stretch)
        stretch_ok = len(c.problems) == start
        if periodic and frequency_ok and stretch_ok and size is not None and kind in BASES:
            stretches = dict(zip("xy", shape["stretch"], strict=True))
            for axis in ("x", "y") if shape["stretch"][0] != shape["stretch"][1] else ("x",):
                _check_period(c, where, kind, frequency, size, stretches[axis], axis)
        octaves.append(
            Octave(kind=kind, frequency=frequency, amplitude=amplitude, z=z, offset=offset, periodic=periodic, **shape)
        )
    return octaves, names


def _curve(x):
    if not isinstance(x, list | tuple) or len(x) < 2:
        raise validate.Invalid()
    values = [validate.number()(v) for v in x]  # raises Invalid for a non-number
    if any(b < a for a, b in zip(values, values[1:], strict=False)) or values[-1] <= values[0]:
        raise validate.Invalid()
    return tuple(values)


_CURVE = validate.Check("a non-decreasing list of at least 2 finite numbers, last > first", _curve)


def _read_tone(c: validate.Checker, doc: dict) -> tuple[float, ...] | None:
    tone = c.table(doc, "tone", "") or {}
    c.keys(tone, TONE_KEYS, "tone")
    return c.value(tone, "curve", "tone", _CURVE, default=None)


def _read_weights(c: validate.Checker, target: dict, where: str, kind: str) -> tuple[tuple[str, float], ...]:
    defaults = tuple((n, 1.0) for n in DEFAULT_STATS[kind])
    if "weights" not in target:
        return defaults
    weights = c.table(target, "weights", where)
    at = f"{where}.weights"
    if weights is None:
        return defaults
    if not weights:
        c.got(at, weights, f"a table of {kind} statistic = weight, e.g. {{ {DEFAULT_STATS[kind][0]} = 1.0 }}")
        return defaults
    c.keys(weights, AVAILABLE_STATS[kind], at)
    out = []
    for name in weights:
        if name in AVAILABLE_STATS[kind]:
            out.append((name, c.value(weights, name, at, validate.number(lo=0), default=0.0)))
    return tuple(out)


def _read_fit(c: validate.Checker, fit: dict, path: Path, octaves: list[Octave]) -> FitConfig:
    w = "fit"
    c.keys(fit, FIT_KEYS, w)
    d = FitConfig()
    values = dict(
        steps=c.value(fit, "steps", w, validate.integer(lo=1, hi=10_000_000), default=d.steps),
        size=c.value(fit, "size", w, validate.integer(lo=16, hi=limits.MAX_FIT_SIDE), default=d.size),
        optimizer=c.value(fit, "optimizer", w, validate.one_of(OPTIMIZERS), default=d.optimizer),
        learning_rate=c.value(
            fit, "learning_rate", w, validate.number(lo=0, hi=1e3, lo_open=True), default=d.learning_rate
        ),
        schedule=c.value(fit, "schedule", w, validate.one_of(SCHEDULES), default=d.schedule),
        free=c.value(fit, "free", w, validate.names(FREE, noun="parameter"), default=d.free),
        realization=c.value(fit, "realization", w, validate.one_of(REALIZATIONS), default=d.realization),
        realizations=c.value(fit, "realizations", w, validate.integer(lo=1, hi=64), default=d.realizations),
        seed=c.value(fit, "seed", w, validate.integer(lo=0, hi=SEED_MAX), default=d.seed),
        checkpoint_seconds=c.value(
            fit, "checkpoint_seconds", w, validate.number(lo=0, lo_open=True), default=d.checkpoint_seconds
        ),
        pattern=c.value(fit, "pattern", w, validate.one_of(PATTERNS), default=d.pattern),
        search=c.value(fit, "search", w, validate.boolean, default=d.search),
        search_seconds=c.value(
            fit, "search_seconds", w, validate.number(lo=0, hi=86400), default=d.search_seconds
        ),
    )
    targets = []
    for where, t in c.tables(fit, "targets", w):
        c.keys(t, TARGET_KEYS, where)
        reference = c.value(
            t,
            "reference",
            where,
            validate.text(expected="the path of an image or a fingerprint JSON", nonempty=True),
            default=validate.REQUIRED,
        )
        if reference is not None and not os.path.isabs(reference):
            reference = str(inputs.resolve(path.parent / reference))
        kind = c.value(t, "kind", where, validate.one_of(KINDS), default="height")
        targets.append(Target(reference=reference or "", kind=kind, weights=_read_weights(c, t, where, kind)))

    # The fit as a whole; what runtime overrides (--reference) change is checked again by make_fit.
    free = values["free"]
    if "frequencies" in free and octaves and all(o.periodic for o in octaves):
        c.got(
            "fit.free",
            list(free),
            "free parameters that can move",
            why='"frequencies", but every octave is periodic: its frequency is fixed to whole cells',
            hint=f"free = {validate.toml_value([f for f in free if f != 'frequencies'])}",
        )
    if "depth" in free and targets and not any(t.kind in ("normal", "photo") for t in targets):
        c.got(
            "fit.free",
            list(free),
            'a [[fit.targets]] table with kind = "normal" or "photo" when "depth" is free',
            why='"depth", but no target is a normal map or photo: the depth only changes normals',
            hint=f"free = {validate.toml_value([f for f in free if f != 'depth'])}",
        )
    photo_free = [f for f in free if f in PHOTO_FREE]
    if photo_free and targets and not any(t.kind == "photo" for t in targets):
        c.got(
            "fit.free",
            list(free),
            'a [[fit.targets]] table with kind = "photo" when light or material parameters are free',
            why=f"{validate.toml_value(photo_free)}, but no target is a photo: they only change the photo render",
            hint=f"free = {validate.toml_value([f for f in free if f not in PHOTO_FREE])}",
        )
    if "albedo" in free and "diffuse" in free:
        c.got(
            "fit.free",
            list(free),
            'either "albedo" or "diffuse" free',
            why="both: a brighter albedo under a dimmer light is the same photo (confounded)",
            hint=f"free = {validate.toml_value([f for f in free if f != 'diffuse'])}",
        )
    return FitConfig(**values, targets=tuple(targets))


# --- writing --------------------------------------------------------------------------------------------


def _reference(reference: str, relative_to: Path | None) -> str:
    if relative_to is None or not os.path.isabs(reference):
        return reference
    try:
        return Path(os.path.relpath(reference, relative_to)).as_posix()
    except ValueError:  # another drive (Windows): no relative path
        return reference


def config_document(cfg: Config, *, relative_to: str | os.PathLike | None = None) -> dict:
    """A complete TOML document of ``cfg``, written from its typed values.

    Every table is written with every key (``base`` resolved; ``[tone]`` and ``[fit]`` only when set,
    ``name`` when not empty), so that ``parse_config(config_document(cfg), path=cfg.path) == cfg``.

    Args:
      cfg: the config.
      relative_to: write absolute target references relative to this folder (where the document will
        be saved); ``None`` keeps them as they are (absolute once parsed from a file).

    Returns:
      A dict of plain TOML values, for :func:`dump_config`.

    Example:
      >>> text = dump_config(config_document(cfg, relative_to="out/fit"))   # out/fit/fitted.toml
    """
    folder = None if relative_to is None else inputs.resolve(relative_to)
    doc: dict = {}
    if cfg.name:
        doc["name"] = cfg.name
    doc["texture"] = {"size": cfg.size, "variant": cfg.variant, "supersample": cfg.supersample}
    names = cfg.octave_names or ("",) * len(cfg.octaves)
    doc["octaves"] = [
        {
            "name": name,
            "kind": o.kind,
            "frequency": float(o.frequency),
            "amplitude": float(o.amplitude),
            "z": float(o.z),
            "offset": [float(v) for v in o.offset],
            "periodic": bool(o.periodic),
            **{k: float(getattr(o, k)) for k in ("jitter", "width", "sharpness", "warp")},
            "blend": o.blend,
            "stretch": [float(v) for v in o.stretch],
        }
        for o, name in zip(cfg.octaves, names, strict=True)
    ]
    if cfg.tone is not None:
        doc["tone"] = {"curve": [float(v) for v in cfg.tone]}
    doc["normal"] = {"depth": float(cfg.depth), "stencil": cfg.stencil, "wrap": bool(cfg.wrap)}
    doc["scene"] = scene_table(cfg.scene)
    doc["photo"] = photo_table(cfg.photo)
    if cfg.fit is not None:
        fc = cfg.fit
        doc["fit"] = {
            "steps": fc.steps,
            "size": fc.size,
            "optimizer": fc.optimizer,
            "learning_rate": float(fc.learning_rate),
            "schedule": fc.schedule,
            "free": list(fc.free),
            "realization": fc.realization,
            "realizations": fc.realizations,
            "seed": fc.seed,
            "checkpoint_seconds": float(fc.checkpoint_seconds),
            "pattern": fc.pattern,
            "search": bool(fc.search),
            "search_seconds": float(fc.search_seconds),
            "targets": [
                {
                    "reference": _reference(t.reference, folder),
                    "kind": t.kind,
                    "weights": {name: float(weight) for name, weight in t.weights},
                }
                for t in fc.targets
            ],
        }
    return doc


def dump_config(doc: dict) -> str:
    """Serializes a config document to TOML text (``tomli_w``)."""
    return tomli_w.dumps(doc)
