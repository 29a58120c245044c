"""Configs: the bundled ones load; every problem a config can have is reported, all at once, with its file,
dotted key and what was expected; hints are TOML that fixes the problem; base files merge; the typed
writer reads back as the same config."""

import dataclasses
import math
import os
import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from asphaltfit._src.config import document as config_lib
from asphaltfit._src.config import validate
from asphaltfit._src.core.errors import ConfigErrors, Problem, UserError
from asphaltfit._src.stats.statistics import DEFAULT_STATS
from asphaltfit._src.texture import normals

ROOT = Path(__file__).resolve().parents[1]

OCT = '[[octaves]]\nkind = "2d"\nfrequency = 0.0625\namplitude = 1.0\n'  # one valid octave
TARGET = '[[fit.targets]]\nreference = "a.png"\n'
SCENE_KEYS = (
    "effects, width, height, mip_levels, camera, lights, repeat, ambient, base_color, specular, shininess, background"
)
FIT_KEYS = (
    "steps, size, optimizer, learning_rate, schedule, free, realization, realizations, seed, checkpoint_seconds,"
    " pattern, search, search_seconds, targets"
)
HEIGHT_STATS = (
    "band_power_db, hann_band_power_db, quantiles, level_histogram, slope_quantiles, pyramid_var_db, pyramid_skew,"
    " pyramid_kurt, hann_orientation_db, ps_lowpass_autocorr, ps_magnitude_autocorr, ps_cross_orientation,"
    " ps_cross_scale_magnitude, ps_cross_scale_phase, ps_band_energy_db"
)
EFFECTS = '"normal_map", "diffuse", "specular", "mipmap"'
FREE = ", ".join(f'"{f}"' for f in config_lib.FREE)  # the message lists every parameter name
KINDS_4D = (
    'octaves[0].kind: got "4d"; expected one of "2d", "3d", "ridged", "billow", "cracks", "plates", "spots",'
    ' "patches"'
)
WHOLE_2D = "an even whole number of cells across texture.size for a periodic 2d octave"

# (config text, the one problem it has: "<dotted.key>: <what was wrong>; expected <what>[; try <TOML>]")
CASES = [
    # the document
    (
        'nme = "x"\n' + OCT,
        "nme: unknown key; expected one of base, name, texture, octaves, tone, normal, scene, photo, fit;"
        ' try name = "x"',
    ),
    ("name = 3\n" + OCT, "name: got 3; expected a string on one line, without control characters"),
    ('name = "a\\nb"\n' + OCT, 'name: got "a\\nb"; expected a string on one line, without control characters'),
    # [texture]
    ("texture = 5\n" + OCT, "texture: got 5; expected a table [texture]"),
    (
        '[texture]\nvarient = "glm"\n' + OCT,
        'texture.varient: unknown key; expected one of size, variant, supersample; try variant = "glm"',
    ),
    ('[texture]\nsize = "big"\n' + OCT, 'texture.size: got "big"; expected an integer in [4, 16384]'),
    ("[texture]\nsize = 512.0\n" + OCT, "texture.size: got 512.0; expected an integer in [4, 16384]"),
    ("[texture]\nsize = 2\n" + OCT, "texture.size: got 2; expected an integer in [4, 16384]"),
    (
        '[texture]\nvariant = "GLM"\n' + OCT,
        'texture.variant: got "GLM"; expected one of "glm", "fixed"; try variant = "glm"',
    ),
    ('[texture]\nvariant = "perlin"\n' + OCT, 'texture.variant: got "perlin"; expected one of "glm", "fixed"'),
    ("[texture]\nsupersample = 0\n" + OCT, "texture.supersample: got 0; expected an integer in [1, 8]"),
    # [[octaves]]
    ("[texture]\nsize = 64\n", "octaves: missing; expected at least one [[octaves]] table"),
    ("octaves = []\n", "octaves: got []; expected at least one [[octaves]] table"),
    ("octaves = 3\n", "octaves: got 3; expected an array of tables [[octaves]]"),
    ("octaves = [3]\n", "octaves[0]: got 3; expected a table"),
    (
        OCT + "amplitdue = 1.0\n",
        "octaves[0].amplitdue: unknown key; expected one of name, kind, frequency, amplitude, z, offset, periodic,"
        " jitter, width, sharpness, warp, blend, stretch;"
        " try amplitude = 1.0",
    ),
    (
        OCT + "name = 3\n",
        "octaves[0].name: got 3; expected a string (its name in derived configs) on one line,"
        " without control characters",
    ),
    (
        OCT + 'name = "a"\n' + OCT + 'name = "a"\n',
        'octaves[1].name: got "a"; expected a name no other octave has',
    ),
    (OCT.replace('"2d"', '"4d"'), KINDS_4D),
    (OCT.replace('"2d"', '"3D"'), KINDS_4D.replace('"4d"', '"3D"') + '; try kind = "3d"'),
    (
        OCT.replace("amplitude = 1.0", "amplitude = 1.0\njitter = 1.5"),
        "octaves[0].jitter: got 1.5; expected a number in [0, 1]",
    ),
    (
        OCT.replace("amplitude = 1.0", "amplitude = 1.0\nwidth = 0"),
        "octaves[0].width: got 0; expected a number in (0, 1]",
    ),
    (
        OCT.replace("amplitude = 1.0", "amplitude = 1.0\nsharpness = -1"),
        "octaves[0].sharpness: got -1; expected a number in (0, 64]",
    ),
    (
        OCT.replace("amplitude = 1.0", "amplitude = 1.0\nwarp = 9"),
        "octaves[0].warp: got 9; expected a number in [0, 4]",
    ),
    (
        OCT.replace("amplitude = 1.0", "amplitude = 1.0\nstretch = [0, 1]"),
        "octaves[0].stretch: got [0, 1]; expected a list of 2 numbers in [1/64, 64]",
    ),
    (
        OCT + "periodic = true\nstretch = [1.0, 3.0]\n",
        f"octaves[0].frequency: got 0.0625 (10.6667 cells across texture.size = 512 along y (frequency / stretch"
        f" 3)); expected {WHOLE_2D}; try frequency = 0.05859375",
    ),
    (
        OCT.replace("amplitude = 1.0", 'amplitude = 1.0\nblend = "sum"'),
        'octaves[0].blend: got "sum"; expected one of "add", "max", "min"',
    ),
    (
        "[texture]\nsupersample = 2\n" + OCT + OCT.replace("amplitude = 1.0", 'amplitude = 1.0\nblend = "max"'),
        'texture.supersample: got 2 (octave 1 has blend = "max": the box average of a max is not the max of box'
        " averages); expected 1 when an octave blends by max or min; try supersample = 1",
    ),
    (OCT.replace("0.0625", "-1"), "octaves[0].frequency: got -1; expected a number in (0, 64]"),
    (OCT.replace("0.0625", '"high"'), 'octaves[0].frequency: got "high"; expected a number in (0, 64]'),
    (OCT.replace("1.0", "-3"), "octaves[0].amplitude: got -3; expected a number >= 0"),
    (OCT + "z = nan\n", "octaves[0].z: got nan; expected a finite number"),
    (OCT + "offset = [1]\n", "octaves[0].offset: got [1]; expected a list of 2 numbers"),
    (OCT + 'periodic = "yes"\n', 'octaves[0].periodic: got "yes"; expected true or false'),
    (
        OCT.replace("0.0625", "0.013") + "periodic = true\n",
        f"octaves[0].frequency: got 0.013 (6.656 cells across texture.size = 512); expected {WHOLE_2D};"
        " try frequency = 0.01171875",
    ),
    (
        OCT.replace("0.0625", "0.005859375") + "periodic = true\n",
        f"octaves[0].frequency: got 0.005859375 (3 cells across texture.size = 512); expected {WHOLE_2D};"
        " try frequency = 0.0078125",
    ),
    (
        OCT.replace('"2d"', '"3d"').replace("0.0625", "0.013") + "periodic = true\n",
        "octaves[0].frequency: got 0.013 (6.656 cells across texture.size = 512); expected a whole number of"
        " cells across texture.size for a periodic octave; try frequency = 0.013671875",
    ),
    (
        "[texture]\nsize = 500\n" + OCT.replace('"2d"', '"3d"').replace("0.0625", "0.0001") + "periodic = true\n",
        "octaves[0].frequency: got 0.0001 (0.05 cells across texture.size = 500); expected a whole number of"
        " cells across texture.size for a periodic octave; try frequency = 0.002",
    ),
    # [tone]
    ("tone = 3\n" + OCT, "tone: got 3; expected a table [tone]"),
    ("[tone]\ncurv = [0, 1]\n" + OCT, "tone.curv: unknown key; expected one of curve; try curve = [0, 1]"),
    *[
        (
            f"[tone]\ncurve = {curve}\n" + OCT,
            f"tone.curve: got {curve}; expected a non-decreasing list of at least 2 finite numbers, last > first",
        )
        for curve in ("[1, 0]", "[0.5]", '["a", 1]', "[0, 0]", "0.5")
    ],
    # [normal]
    ("[normal]\ndepth = -1\n" + OCT, "normal.depth: got -1; expected a number >= 0"),
    (
        '[normal]\nstencil = "sobel4"\n' + OCT,
        'normal.stencil: got "sobel4"; expected one of "triangles8", "4sample", "sobel3", "sobel5", "prewitt3",'
        ' "prewitt5", "scharr3"; try stencil = "sobel5"',
    ),
    ("[normal]\nwrap = 1\n" + OCT, "normal.wrap: got 1; expected true or false"),
    (
        '[normal]\nstencl = "sobel3"\n' + OCT,
        'normal.stencl: unknown key; expected one of depth, stencil, wrap; try stencil = "sobel3"',
    ),
    # [scene]
    ("scene = 1\n" + OCT, "scene: got 1; expected a table [scene]"),
    (
        '[scene]\nefects = ["diffuse"]\n' + OCT,
        f'scene.efects: unknown key; expected one of {SCENE_KEYS}; try effects = ["diffuse"]',
    ),
    (
        '[scene]\neffects = ["difuse", "mipmap"]\n' + OCT,
        f'scene.effects: got ["difuse", "mipmap"]; expected a list of distinct effect names from {EFFECTS};'
        ' try effects = ["diffuse", "mipmap"]',
    ),
    (
        '[scene]\neffects = ["diffuse", "diffuse"]\n' + OCT,
        f'scene.effects: got ["diffuse", "diffuse"]; expected a list of distinct effect names from {EFFECTS};'
        ' try effects = ["diffuse"]',
    ),
    (
        '[scene]\neffects = "diffuse"\n' + OCT,
        f'scene.effects: got "diffuse"; expected a list of distinct effect names from {EFFECTS}',
    ),
    ("[scene]\nwidth = 320.5\n" + OCT, "scene.width: got 320.5; expected an integer in [1, 16384]"),
    ("[scene]\nheight = true\n" + OCT, "scene.height: got true; expected an integer in [1, 16384]"),
    ("[scene]\nmip_levels = 0\n" + OCT, "scene.mip_levels: got 0; expected an integer in [1, 32]"),
    ("[scene]\nrepeat = -1\n" + OCT, "scene.repeat: got -1; expected a number > 0"),
    ("[scene]\nambient = nan\n" + OCT, "scene.ambient: got nan; expected a number >= 0"),
    ("[scene]\nbase_color = [1, 2]\n" + OCT, "scene.base_color: got [1, 2]; expected a list of 3 numbers >= 0"),
    ("[scene]\nspecular = -0.5\n" + OCT, "scene.specular: got -0.5; expected a number >= 0"),
    ("[scene]\nshininess = 0\n" + OCT, "scene.shininess: got 0; expected a number in (0, 10000]"),
    (
        "[scene]\nbackground = [1, 1, -1]\n" + OCT,
        "scene.background: got [1, 1, -1]; expected a list of 3 numbers >= 0",
    ),
    ("[scene]\ncamera = 3\n" + OCT, "scene.camera: got 3; expected a table [scene.camera]"),
    (
        "[scene.camera]\npostion = [0, 1, 0]\n" + OCT,
        "scene.camera.postion: unknown key; expected one of kind, position, look_at, fov_deg; try position = [0, 1, 0]",
    ),
    (
        '[scene.camera]\nkind = "fisheye"\n' + OCT,
        'scene.camera.kind: got "fisheye"; expected one of "pinhole", "topdown"',
    ),
    ("[scene.camera]\nposition = [0, 1]\n" + OCT, "scene.camera.position: got [0, 1]; expected a list of 3 numbers"),
    ('[scene.camera]\nlook_at = "x"\n' + OCT, 'scene.camera.look_at: got "x"; expected a list of 3 numbers'),
    ("[scene.camera]\nfov_deg = 180\n" + OCT, "scene.camera.fov_deg: got 180; expected a number in (0, 180)"),
    (
        "[scene.lights]\ndirection = [0, 1, 0]\n" + OCT,
        "scene.lights: got { direction = [0, 1, 0] }; expected an array of tables [[scene.lights]]",
    ),
    ("[scene]\nlights = [3]\n" + OCT, "scene.lights[0]: got 3; expected a table"),
    (
        "[[scene.lights]]\ncolour = [1, 1, 1]\n" + OCT,
        "scene.lights[0].colour: unknown key; expected one of direction, color; try color = [1, 1, 1]",
    ),
    (
        "[[scene.lights]]\ndirection = [0, 0, 0]\n" + OCT,
        "scene.lights[0].direction: got [0, 0, 0]; expected a list of 3 numbers, not all 0",
    ),
    (
        "[[scene.lights]]\ncolor = [-1, 0, 0]\n" + OCT,
        "scene.lights[0].color: got [-1, 0, 0]; expected a list of 3 numbers >= 0",
    ),
    # [fit]
    ("fit = 1\n" + OCT, "fit: got 1; expected a table [fit]"),
    (
        '[fit]\noptimiser = "adam"\n' + OCT,
        f'fit.optimiser: unknown key; expected one of {FIT_KEYS}; try optimizer = "adam"',
    ),
    ("[fit]\nsteps = 0\n" + OCT, "fit.steps: got 0; expected an integer in [1, 10000000]"),
    ("[fit]\nsize = 8\n" + OCT, "fit.size: got 8; expected an integer in [16, 8192]"),
    (
        '[fit]\noptimizer = "adma"\n' + OCT,
        'fit.optimizer: got "adma"; expected one of "adam", "adamw", "sgd", "lamb"; try optimizer = "adam"',
    ),
    ("[fit]\nlearning_rate = 0\n" + OCT, "fit.learning_rate: got 0; expected a number in (0, 1000]"),
    (
        '[fit]\nschedule = "cosin"\n' + OCT,
        'fit.schedule: got "cosin"; expected one of "constant", "cosine", "warmup_cosine"; try schedule = "cosine"',
    ),
    ('[fit]\nfree = "tone"\n' + OCT, f'fit.free: got "tone"; expected a list of distinct parameter names from {FREE}'),
    (
        '[fit]\nfree = ["amplitudez", "tone"]\n' + OCT,
        f'fit.free: got ["amplitudez", "tone"]; expected a list of distinct parameter names from {FREE};'
        ' try free = ["amplitudes", "tone"]',
    ),
    (
        '[fit]\nrealization = "randm"\n' + OCT,
        'fit.realization: got "randm"; expected one of "fixed", "several", "random"; try realization = "random"',
    ),
    (
        "[fit]\nrealizations = 0\n" + OCT,
        "fit.realizations: got 0; expected an integer in [1, 64]",
    ),
    ("[fit]\nseed = -1\n" + OCT, "fit.seed: got -1; expected an integer in [0, 4294967295]"),
    ("[fit]\ncheckpoint_seconds = 0\n" + OCT, "fit.checkpoint_seconds: got 0; expected a number > 0"),
    ('[fit]\npattern = "photo"\n' + OCT, 'fit.pattern: got "photo"; expected one of "config", "reference"'),
    ("[fit]\nsearch = 1\n" + OCT, "fit.search: got 1; expected true or false"),
    ("[fit]\nsearch_seconds = -1\n" + OCT, "fit.search_seconds: got -1; expected a number in [0, 86400]"),
    ("[fit]\ntargets = 3\n" + OCT, "fit.targets: got 3; expected an array of tables [[fit.targets]]"),
    ("[fit]\ntargets = [3]\n" + OCT, "fit.targets[0]: got 3; expected a table"),
    (
        TARGET + "wieghts = { quantiles = 1.0 }\n" + OCT,
        "fit.targets[0].wieghts: unknown key; expected one of reference, kind, weights;"
        " try weights = { quantiles = 1.0 }",
    ),
    (
        '[[fit.targets]]\nkind = "height"\n' + OCT,
        "fit.targets[0].reference: missing; expected the path of an image or a fingerprint JSON",
    ),
    (
        '[[fit.targets]]\nreference = ""\n' + OCT,
        'fit.targets[0].reference: got ""; expected the path of an image or a fingerprint JSON',
    ),
    (
        "[[fit.targets]]\nreference = 3\n" + OCT,
        "fit.targets[0].reference: got 3; expected the path of an image or a fingerprint JSON",
    ),
    (
        TARGET + 'kind = "hieght"\n' + OCT,
        'fit.targets[0].kind: got "hieght"; expected one of "height", "normal", "photo"; try kind = "height"',
    ),
    (
        "[photo]\nelevation_deg = 0\n" + OCT,
        "photo.elevation_deg: got 0; expected a number in (0, 90]",
    ),
    (
        "[photo]\nalbedo = [[0.2, 0.2, 0.2], [0.1, 0.3, 0.3]]\n" + OCT,
        "photo.albedo: got [[0.2, 0.2, 0.2], [0.1, 0.3, 0.3]]; expected a list of at least 2 [r, g, b] knots in"
        " [0, 1], each channel non-decreasing (linear RGB at evenly spaced heights)",
    ),
    (
        '[fit]\nfree = ["amplitudes", "albedo", "diffuse"]\n' + TARGET + 'kind = "photo"\n' + OCT,
        'fit.free: got ["amplitudes", "albedo", "diffuse"] (both: a brighter albedo under a dimmer light is the'
        ' same photo (confounded)); expected either "albedo" or "diffuse" free; try free = ["amplitudes", "albedo"]',
    ),
    (
        '[fit]\nfree = ["amplitudes", "ambient"]\n' + TARGET + OCT,
        'fit.free: got ["amplitudes", "ambient"] (["ambient"], but no target is a photo: they only change the photo'
        ' render); expected a [[fit.targets]] table with kind = "photo" when light or material parameters are'
        ' free; try free = ["amplitudes"]',
    ),
    (
        TARGET + "weights = 3\n" + OCT,
        "fit.targets[0].weights: got 3; expected a table [fit.targets[0].weights]",
    ),
    (
        TARGET + "weights = {}\n" + OCT,
        "fit.targets[0].weights: got {}; expected a table of height statistic = weight,"
        " e.g. { hann_band_power_db = 1.0 }",
    ),
    (
        TARGET + "weights = { quantile = 20 }\n" + OCT,
        f"fit.targets[0].weights.quantile: unknown key; expected one of {HEIGHT_STATS}; try quantiles = 20",
    ),
    (
        TARGET + 'kind = "normal"\nweights = { quantiles = 20 }\n' + OCT,
        "fit.targets[0].weights.quantiles: unknown key; expected one of normal_band_power_db, tilt_quantiles,"
        " nx_quantiles, ny_quantiles; try ny_quantiles = 20",
    ),
    (
        TARGET + "weights = { quantiles = -1 }\n" + OCT,
        "fit.targets[0].weights.quantiles: got -1; expected a number >= 0",
    ),
    (
        '[fit]\nfree = ["amplitudes", "frequencies"]\n' + OCT + "periodic = true\n",
        'fit.free: got ["amplitudes", "frequencies"] ("frequencies", but every octave is periodic: its frequency'
        ' is fixed to whole cells); expected free parameters that can move; try free = ["amplitudes"]',
    ),
    (
        '[fit]\nfree = ["amplitudes", "depth"]\n' + TARGET + OCT,
        'fit.free: got ["amplitudes", "depth"] ("depth", but no target is a normal map or photo: the depth only'
        ' changes normals); expected a [[fit.targets]] table with kind = "normal" or "photo" when "depth" is free;'
        ' try free = ["amplitudes"]',
    ),
    # base (the files it names: test_base_*)
    ("base = 3\n" + OCT, "base: got 3; expected the path of a config file, relative to this one"),
]


def _problems(tmp_path: Path, text: str) -> tuple[Path, ConfigErrors]:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigErrors) as info:
        config_lib.load_config(path)
    return path, info.value


def _case_id(case) -> str:
    return re.sub(r"[^A-Za-z0-9_.\[\]]+", "_", case[1].split(";")[0])[:60]


@pytest.mark.parametrize(("text", "message"), CASES, ids=[_case_id(c) for c in CASES])
def test_every_problem_names_file_key_and_expectation(tmp_path, text, message):
    path, err = _problems(tmp_path, text)
    assert err.lines == [f"{path}: {message}"]
    assert str(err) == f"{path}: {message}" and err.where == str(path)


def test_every_message_kind_has_a_case():
    """Each dotted key the readers check has at least one case above (a coarse guard for new keys)."""
    keys = {re.sub(r"\[\d+\]", "", m.split(":")[0]) for _, m in CASES}
    for table, names in (
        ("texture", config_lib.TEXTURE_KEYS),
        ("octaves", config_lib.OCTAVE_KEYS),
        ("normal", config_lib.NORMAL_KEYS),
        ("fit", config_lib.FIT_KEYS),
        ("fit.targets", config_lib.TARGET_KEYS),
    ):
        missing = {n for n in names if f"{table}.{n}" not in keys}
        assert not missing, (table, missing)


def _key_path(key: str) -> list:
    """``"fit.targets[0].weights.quantile"`` -> ``["fit", "targets", 0, "weights", "quantile"]``."""
    parts = []
    for part in key.split("."):
        name, indices = re.fullmatch(r"([^\[]+)((?:\[\d+\])*)", part).groups()
        parts += [name, *(int(i) for i in re.findall(r"\d+", indices))]
    return parts


HINTED = [c for c in CASES if "; try " in c[1]]


@pytest.mark.parametrize(("text", "message"), HINTED, ids=[_case_id(c) for c in HINTED])
def test_each_hint_is_toml_that_fixes_the_problem(tmp_path, text, message):
    path, err = _problems(tmp_path, text)
    (problem,) = err.details
    assert problem.hint and message.endswith(f"; try {problem.hint}")
    fix = tomllib.loads(problem.hint)  # valid TOML: a key = value line for the key's table
    assert len(fix) == 1
    doc = tomllib.loads(text)
    *table_path, leaf = _key_path(problem.key)
    table = doc
    for part in table_path:
        table = table[part]
    del table[leaf]
    table.update(fix)
    config_lib.parse_config(doc, path=path)  # no problem left


def test_several_problems_reported_together_in_document_order(tmp_path):
    text = (
        'nme = "x"\n[texture]\nsize = "big"\n[normal]\nstencil = "sobel4"\n[scene.camera]\nfov_deg = 0\n'
        '[fit]\noptimizer = "adma"\nfree = ["amplitudes", "frequencies"]\n[[fit.targets]]\nkind = "foto"\n'
        '[[octaves]]\nkind = "2d"\nfrequency = 0.013\namplitude = -1\nperiodic = true\n'
        "[[octaves]]\nkind = 3\n"
    )
    path, err = _problems(tmp_path, text)
    keys = [p.key for p in err.details]
    assert keys == [
        "nme",
        "texture.size",
        "octaves[0].amplitude",
        "octaves[1].kind",
        "normal.stencil",
        "scene.camera.fov_deg",
        "fit.optimizer",
        "fit.targets[0].reference",
        "fit.targets[0].kind",
    ]
    assert str(err).splitlines()[0] == f"{path}: 9 problems:"
    assert str(err).splitlines()[1:] == err.lines and all(line.startswith(f"{path}: ") for line in err.lines)
    # with a valid texture.size, octaves[0]'s period is checked too (after its keys are read)
    _, err = _problems(tmp_path, text.replace('size = "big"', "size = 512"))
    assert [p.key for p in err.details][1:3] == ["octaves[0].amplitude", "octaves[0].frequency"]


def test_config_errors_text():
    one = ConfigErrors("a.toml", [Problem(key="texture.size", what='got "big"', expected="an integer")])
    assert str(one) == 'a.toml: texture.size: got "big"; expected an integer'
    assert one.problems == ['texture.size: got "big"; expected an integer']
    two = ConfigErrors("a.toml", [Problem("k", "unknown key", "one of j", "j = 1"), Problem("m", "missing", "x")])
    assert (
        str(two)
        == "a.toml: 2 problems:\na.toml: k: unknown key; expected one of j; try j = 1\na.toml: m: missing; expected x"
    )
    assert isinstance(two, UserError)
    with pytest.raises(ValueError):
        ConfigErrors("a.toml", [])


TOML_SCALARS = (
    st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**63 - 1)
    | st.floats(allow_nan=False)
    | st.text(max_size=12)
)
TOML_VALUES = st.recursive(
    TOML_SCALARS,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8,
)


@given(TOML_VALUES)
def test_toml_value_reads_back_with_tomllib(value):
    assert tomllib.loads(f"v = {validate.toml_value(value)}")["v"] == value


def test_toml_value_special_floats_and_keys():
    assert validate.toml_value(float("inf")) == "inf" and validate.toml_value(-float("inf")) == "-inf"
    assert math.isnan(tomllib.loads(f"v = {validate.toml_value(float('nan'))}")["v"])
    assert validate.toml_value(5 / 512) == "0.009765625"
    assert validate.toml_key("a.b") == '"a.b"' and validate.toml_key("band_power_db") == "band_power_db"


# --- reading the bundled configs, base files ------------------------------------------------------------


def test_bundled_configs_load():
    seed = config_lib.load_config(ROOT / "configs" / "seed.toml")
    assert seed.fit is None and not any(o.periodic for o in seed.octaves) and seed.name == "seed"
    strongest = max(seed.octaves, key=lambda o: o.amplitude)
    assert strongest.kind == "3d" and sum(o.kind == "2d" for o in seed.octaves) >= 3  # as the write-up says
    asphalt = config_lib.load_config(ROOT / "configs" / "asphalt.toml")
    assert all(o.periodic for o in asphalt.octaves) and asphalt.name == "asphalt"
    assert asphalt.fit.targets[0].reference == str((ROOT / "references" / "asphalt_02_height.json").resolve())
    assert asphalt.depth == seed.depth  # inherited from the base


def test_weights_default_to_the_kinds_default_statistics(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(OCT + '[[fit.targets]]\nreference = "n.png"\nkind = "normal"\n' + TARGET)
    normal, height = config_lib.load_config(path).fit.targets
    assert normal.weights == tuple((n, 1.0) for n in DEFAULT_STATS["normal"])
    assert height.weights == tuple((n, 1.0) for n in DEFAULT_STATS["height"]) and height.kind == "height"
    assert normal.reference == str(tmp_path / "n.png")


def test_spec_is_built_once_and_rebuilt_by_replace():
    cfg = config_lib.load_config(ROOT / "configs" / "asphalt.toml")
    assert cfg.spec is cfg.spec and cfg.spec.periods == tuple((p, p) for p in (8, 2, 4, 16, 32, 64, 128))
    double = dataclasses.replace(cfg, size=1024)
    assert double.spec.base_size == 1024 and double.spec.periods == tuple((p, p) for p in (16, 4, 8, 32, 64, 128, 256))
    with pytest.raises(ValueError, match="amplitude"):  # height_spec still validates API-built configs
        dataclasses.replace(cfg, octaves=(dataclasses.replace(cfg.octaves[0], amplitude=-1.0),))


def test_stencils_are_the_normal_maps():
    assert config_lib.STENCILS is normals.STENCILS


def test_base_merges_tables_and_replaces_lists(tmp_path):
    (tmp_path / "a.toml").write_text(
        "name = 'a'\n[texture]\nsize = 256\nvariant = 'fixed'\n"
        "[[octaves]]\nkind='2d'\nfrequency=0.1\namplitude=1\n[normal]\ndepth = 3.0\n"
    )
    (tmp_path / "b.toml").write_text(
        "base = 'a.toml'\n[texture]\nsize = 128\n[[octaves]]\nkind='3d'\nfrequency=0.05\namplitude=2\n"
    )
    cfg = config_lib.load_config(tmp_path / "b.toml")
    assert cfg.size == 128 and cfg.variant == "fixed" and cfg.depth == 3.0 and cfg.name == "a"
    assert [o.kind for o in cfg.octaves] == ["3d"]
    assert "base" not in cfg.doc and cfg.doc["texture"] == {"size": 128, "variant": "fixed"}
    # parse_config resolves base against its path's folder, as load_config does
    doc = {"base": "a.toml", "name": "b"}
    assert config_lib.parse_config(doc, path=tmp_path / "x.toml").size == 256


def test_base_references_are_relative_to_the_base(tmp_path):
    (tmp_path / "shared").mkdir()
    (tmp_path / "shared" / "a.toml").write_text(OCT + TARGET)
    (tmp_path / "b.toml").write_text("base = 'shared/a.toml'\n[fit]\nsteps = 3\n")
    cfg = config_lib.load_config(tmp_path / "b.toml")
    assert cfg.fit.targets[0].reference == str(tmp_path / "shared" / "a.png") and cfg.fit.steps == 3


def test_base_problems(tmp_path):
    (tmp_path / "self.toml").write_text("base = 'self.toml'\n" + OCT)
    (tmp_path / "a.toml").write_text("base = 'b.toml'\n" + OCT)
    (tmp_path / "b.toml").write_text("base = 'a.toml'\n" + OCT)
    (tmp_path / "lost.toml").write_text("base = 'nope.toml'\n" + OCT)
    (tmp_path / "broken.toml").write_text("this is = not toml [")
    (tmp_path / "c.toml").write_text("base = 'broken.toml'\n" + OCT)
    expected = "the path of a config file, relative to this one"
    no_cycle = "a base that does not include this file again"
    for name, line in [
        ("self", f'self.toml: base: got "self.toml" (a cycle: self.toml -> self.toml); expected {no_cycle}'),
        ("a", f'b.toml: base: got "a.toml" (a cycle: a.toml -> b.toml -> a.toml); expected {no_cycle}'),
        ("lost", f'lost.toml: base: got "nope.toml" ({tmp_path / "nope.toml"} is not a file); expected {expected}'),
    ]:
        with pytest.raises(ConfigErrors) as info:
            config_lib.load_config(tmp_path / f"{name}.toml")
        assert info.value.lines == [f"{tmp_path}/{line}"]
    with pytest.raises(UserError, match="broken.toml: not valid TOML"):
        config_lib.load_config(tmp_path / "c.toml")


# --- writing: the typed document ------------------------------------------------------------------------

FULL = f"""name = "full"
[texture]
size = 256
variant = "fixed"
supersample = 2
[[octaves]]
kind = "3d"
frequency = 0.03125
amplitude = 1.0
z = 0.37
offset = [1.5, -2.0]
periodic = true
stretch = [2.0, 1.0]
[[octaves]]
kind = "2d"
frequency = 0.013
amplitude = 0.25
[tone]
curve = [0.0, 0.2, 1.0]
[normal]
depth = 6.5
stencil = "sobel5"
wrap = false
[scene]
effects = ["diffuse", "normal_map"]
width = 64
height = 48
mip_levels = 3
repeat = 0.5
ambient = 0.1
base_color = [0.2, 0.3, 0.4]
specular = 0.5
shininess = 12
background = [0, 0, 0]
[scene.camera]
kind = "topdown"
position = [0, 2, 1]
look_at = [0, 0, -3]
fov_deg = 45
[[scene.lights]]
direction = [0, 1, 0]
[[scene.lights]]
direction = [1, 1, 0]
color = [0.5, 0.5, 0.5]
[fit]
steps = 7
size = 64
optimizer = "lamb"
learning_rate = 0.01
schedule = "warmup_cosine"
free = ["tone", "z", "frequencies", "depth"]
realization = "random"
seed = 3
checkpoint_seconds = 1.5
[[fit.targets]]
reference = "refs/n.json"
kind = "normal"
[[fit.targets]]
reference = "{ROOT / "references" / "asphalt_02_height.json"}"
weights = {{ quantiles = 2.0, band_power_db = 1 }}
"""


@pytest.fixture
def full_config(tmp_path):
    path = tmp_path / "cfgs" / "full.toml"
    path.parent.mkdir()
    path.write_text(FULL)
    return config_lib.load_config(path)


@pytest.mark.parametrize("name", ["seed.toml", "asphalt.toml", "full"])
def test_config_document_reads_back_as_the_same_config(name, full_config):
    cfg = full_config if name == "full" else config_lib.load_config(ROOT / "configs" / name)
    doc = config_lib.config_document(cfg)
    assert config_lib.parse_config(doc, path=cfg.path) == cfg
    assert config_lib.parse_config(tomllib.loads(config_lib.dump_config(doc)), path=cfg.path) == cfg
    assert "base" not in doc and doc.get("name", "") == cfg.name
    assert {"texture", "octaves", "normal", "scene"} <= set(doc)
    # every key of every table is written
    assert set(doc["texture"]) == set(config_lib.TEXTURE_KEYS)
    assert all(set(o) == set(config_lib.OCTAVE_KEYS) for o in doc["octaves"])
    assert set(doc["normal"]) == set(config_lib.NORMAL_KEYS)
    if cfg.fit is not None:
        assert set(doc["fit"]) == set(config_lib.FIT_KEYS)
        assert all(set(t) == set(config_lib.TARGET_KEYS) for t in doc["fit"]["targets"])


def test_full_config_values(full_config):
    cfg = full_config
    assert cfg.scene.mip_levels == 3 and cfg.scene.camera.kind == "topdown" and len(cfg.scene.lights) == 2
    assert cfg.scene.effects == ("normal_map", "diffuse") and cfg.tone == (0.0, 0.2, 1.0)
    assert cfg.fit.targets[1].weights == (("quantiles", 2.0), ("band_power_db", 1.0))


def test_config_document_writes_references_relative_to_a_folder(full_config, tmp_path):
    out = tmp_path / "out" / "fit"
    out.mkdir(parents=True)
    doc = config_lib.config_document(full_config, relative_to=out)
    refs = [t["reference"] for t in doc["fit"]["targets"]]
    assert refs[0] == "../../cfgs/refs/n.json"
    assert refs[1] == os.path.relpath(ROOT / "references" / "asphalt_02_height.json", out)
    (out / "fitted.toml").write_text(config_lib.dump_config(doc))
    again = config_lib.load_config(out / "fitted.toml")
    assert again == dataclasses.replace(full_config, path=str(out / "fitted.toml"))
    # without a folder the (absolute) references stay as they are
    assert config_lib.config_document(full_config)["fit"]["targets"][0]["reference"] == str(
        tmp_path / "cfgs" / "refs" / "n.json"
    )
