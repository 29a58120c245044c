"""Hostile inputs (issue 41): values, files and sizes that once gave a traceback, an abort, a hang or a silently
wrong result. Each gives exit status 2 and one line naming the file or the key, or the right result.

One test per class of bug, parametrized over its reproductions. The cases run the command line in this process
(``cli.main``); the hangs and the abort run real processes under a timeout, where a blocked read or an abort in
XLA would show. Textures are 32 pixels and fits two steps.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import height_u8, smooth_height
from PIL import Image

from asphaltfit._src.cli import main as cli
from asphaltfit._src.config import document as config_lib

ROOT = Path(__file__).resolve().parents[1]
SIZE = 32
TIMEOUT = 120  # seconds a real process may take: a start-up, a config refused; a hang never ends


# ----------------------------------------------------------------------------------------- fixtures
def _doc(**patch) -> dict:
    """A 32-pixel texture with two periodic octaves and a two-step fit to ``ref.png``; ``patch`` maps a table
    (``"octave"``, ``"scene"``, ``"light"``, ``"normal"``, ``"fit"``, ``"weights"``, ``"texture"``,
    ``"photo"``, ``"top"``) to the keys to set there."""
    octave = {"kind": "2d", "frequency": 4 / SIZE, "amplitude": 1.0, "periodic": True, **patch.get("octave", {})}
    doc = {
        "name": "hostile",
        "texture": {"size": SIZE, **patch.get("texture", {})},
        "octaves": [octave, {"kind": "2d", "frequency": 8 / SIZE, "amplitude": 0.5, "periodic": True}],
        "normal": {"depth": 4.0, **patch.get("normal", {})},
        "fit": {
            "steps": 2,
            "size": SIZE,
            "targets": [
                {
                    "reference": "ref.png",
                    "kind": "height",
                    "weights": {"band_power_db": 1.0, "quantiles": 20.0, **patch.get("weights", {})},
                }
            ],
            **patch.get("fit", {}),
        },
        **patch.get("top", {}),
    }
    if "scene" in patch or "light" in patch:
        doc["scene"] = dict(patch.get("scene", {}))
        if "light" in patch:
            doc["scene"]["lights"] = [patch["light"]]
    if "photo" in patch:
        doc["photo"] = dict(patch["photo"])
    return doc


def _write(path: Path, doc: dict) -> Path:
    path.write_text(config_lib.dump_config(doc))
    return path


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """A folder with a reference image (``ref.png``, also as ``scan.jpg``) and a valid config (``ok.toml``)."""
    d = tmp_path_factory.mktemp("hostile_inputs")
    rng = np.random.default_rng(41)
    smooth = smooth_height(rng)
    Image.fromarray(height_u8(smooth)).save(d / "ref.png")
    Image.fromarray(height_u8(smooth)).save(d / "scan.jpg")
    _write(d / "ok.toml", _doc())
    return d


def _run(args, capsys):
    code = cli.main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def _refused(code: int, err: str, *needles: str) -> None:
    """Exit 2, exactly one line on stderr (an ``asphaltfit: error:`` line), no traceback, naming every needle."""
    assert "Traceback" not in err, err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("asphaltfit: error: "), err
    for needle in needles:
        assert needle in lines[0], (needle, err)


def _process(args, *, timeout: int = TIMEOUT) -> tuple[int, str]:
    """(exit status, stderr) of ``python -m asphaltfit ARGS`` in a real process; a hang fails the test."""
    try:
        done = subprocess.run(
            [sys.executable, "-m", "asphaltfit", *map(str, args)],
            capture_output=True,
            text=True,
            timeout=timeout,
            env=dict(os.environ, PYTHONPATH=str(ROOT / "src")),
            stdin=subprocess.DEVNULL,
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"asphaltfit {' '.join(map(str, args))} still ran after {timeout} s")
    return done.returncode, done.stderr


# ----------------------------------------------------------------------------------------- silently wrong
FLOAT32 = {
    "amplitude": ({"octave": {"amplitude": 1e308}}, "octaves[0].amplitude"),
    "z": ({"octave": {"kind": "3d", "z": 1e308}}, "octaves[0].z"),
    "z_lattice": ({"octave": {"kind": "3d", "z": 1e7}}, "octaves[0].z"),
    "offset": ({"octave": {"offset": [1e308, 0.0]}}, "octaves[0].offset"),
    "depth": ({"normal": {"depth": 1e308}}, "normal.depth"),
    "base_color": ({"scene": {"base_color": [1e308, 0.5, 0.5]}}, "scene.base_color"),
    "background": ({"scene": {"background": [0.0, 1e308, 0.0]}}, "scene.background"),
    "repeat": ({"scene": {"repeat": 1e308}}, "scene.repeat"),
    "repeat_tiny": ({"scene": {"repeat": 1e-320}}, "scene.repeat"),
    "light_direction": ({"light": {"direction": [1e308, 1.0, 1.0]}}, "scene.lights[0].direction"),
    "light_subnormal": ({"light": {"direction": [1e-320, 0.0, 0.0]}}, "scene.lights[0].direction"),
    "light_color": ({"light": {"color": [1e308, 1.0, 1.0]}}, "scene.lights[0].color"),
    "weights": ({"weights": {"quantiles": 1e308}}, "fit.targets[0].weights.quantiles"),
    "photo_diffuse": ({"photo": {"diffuse": 1e308}}, "photo.diffuse"),
}


@pytest.mark.parametrize("patch, key", FLOAT32.values(), ids=FLOAT32.keys())
def test_numbers_float32_cannot_hold_are_refused(work, capsys, tmp_path, patch, key):
    """A number the texture's float32 arithmetic cannot hold for what it means (validate.float32_number) is a
    config problem naming its key: once, it gave a flat or black output with exit 0, or a fit stopped at step 0
    blaming the learning rate."""
    path = _write(tmp_path / "bad.toml", _doc(**patch))
    code, _, err = _run(["export", path, "--out", tmp_path / "out", "--size", SIZE, "--quiet"], capsys)
    _refused(code, err, str(path), f"{key}: got")
    assert "float32" in err, err
    assert not (tmp_path / "out").exists()


UNBOUNDED = {
    "scene_width": ({"scene": {"width": 10**23}}, "scene.width", "16384"),
    "scene_height": ({"scene": {"height": 60000}}, "scene.height", "16384"),
    "mip_levels": ({"scene": {"mip_levels": 2**70}}, "scene.mip_levels", "32"),
    "seed": ({"fit": {"seed": 2**64}}, "fit.seed", "4294967295"),
    "texture_size": ({"texture": {"size": 60000}}, "texture.size", "16384"),
}


@pytest.mark.parametrize("patch, key, bound", UNBOUNDED.values(), ids=UNBOUNDED.keys())
def test_integers_beyond_their_bound_are_refused(work, capsys, tmp_path, patch, key, bound):
    """Every integer key has an upper bound (a size at most limits.MAX_SIDE, a seed of 32 bits): once, a huge
    one overflowed inside JAX (a traceback) or was silently another seed."""
    path = _write(tmp_path / "bad.toml", _doc(**patch))
    code, _, err = _run(["fit", path, "--out", tmp_path / "out", "--quiet", "--no-export"], capsys)
    _refused(code, err, str(path), f"{key}: got", bound)
    assert not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------------------- files not what they claim
def _not_a_config(work: Path, tmp: Path, case: str) -> tuple[list, list[str]]:
    """(arguments, needles of the one error line) of each case of test_files_that_are_not_what_they_should_be."""
    out = ["--out", tmp / "out"]
    if case == "random_bytes":
        (tmp / "c.toml").write_bytes(bytes(np.random.default_rng(1).integers(0, 256, 4000, dtype=np.uint8)))
        return ["export", tmp / "c.toml", *out], [str(tmp / "c.toml"), "not UTF-8"]
    if case == "utf16":
        (tmp / "c.toml").write_bytes((work / "ok.toml").read_text().encode("utf-16"))
        return ["export", tmp / "c.toml", *out], [str(tmp / "c.toml"), "UTF-16", "UTF-8"]
    if case == "nested_config":
        (tmp / "c.toml").write_text("a = " + "[" * 100_000)
        return ["export", tmp / "c.toml", *out], [str(tmp / "c.toml"), "nested"]
    if case == "nested_closed_config":
        (tmp / "c.toml").write_text("a = " + "[" * 300 + "]" * 300 + "\n")
        return ["export", tmp / "c.toml", *out], [str(tmp / "c.toml"), "nested"]
    if case == "nested_fingerprint":
        (tmp / "fp.json").write_text("[" * 100_000)
        args = ["fit", work / "ok.toml", "--reference", tmp / "fp.json", "--quiet", "--no-export", *out]
        return args, [str(tmp / "fp.json"), "nested"]
    if case == "image_as_fit_config":
        return ["fit", work / "scan.jpg", *out], [str(work / "scan.jpg"), "is an image, not a config", "--reference"]
    if case == "image_as_export_config":
        return ["export", work / "ref.png", *out], [str(work / "ref.png"), "is an image, not a config"]
    if case == "image_as_compare":
        args = ["preview", work / "ok.toml", "--compare", work / "ref.png", "--out", tmp / "p.png", "--quiet"]
        return args, [str(work / "ref.png"), "is an image, not a config", "--compare"]
    if case == "random_markdown":
        (tmp / "r.md").write_bytes(bytes(np.random.default_rng(2).integers(128, 256, 4000, dtype=np.uint8)))
        return ["config-reference", "--write", tmp / "r.md"], [str(tmp / "r.md"), "not UTF-8"]
    raise AssertionError(case)


NOT_WHAT_THEY_SHOULD_BE = (
    "random_bytes",
    "utf16",
    "nested_config",
    "nested_closed_config",
    "nested_fingerprint",
    "image_as_fit_config",
    "image_as_export_config",
    "image_as_compare",
    "random_markdown",
)


@pytest.mark.parametrize("case", NOT_WHAT_THEY_SHOULD_BE)
def test_files_that_are_not_what_they_should_be(work, capsys, tmp_path, case):
    """Binary or UTF-16 text, nesting that overflows the parser's recursion, an image where a config goes: one
    line saying what the file is (once: UnicodeDecodeError, RecursionError, a TOML parser's traceback)."""
    args, needles = _not_a_config(work, tmp_path, case)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    code, _, err = _run(args, capsys)
    _refused(code, err, *needles)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # nothing written


@pytest.mark.parametrize("case", ["base", "reference", "stats_out"])
def test_symlink_loops_are_named(work, capsys, tmp_path, case):
    """A loop of symbolic links as a config's ``base``, a target's ``reference`` or ``stats --out``: one line
    naming it (once: RuntimeError "Symlink loop" from Path.resolve)."""
    loop = tmp_path / "loop"
    os.symlink(tmp_path / "loop2", loop)
    os.symlink(loop, tmp_path / "loop2")
    if case == "base":
        path = _write(tmp_path / "c.toml", _doc(top={"base": "loop"}))
        args, needles = ["export", path, "--out", tmp_path / "out"], [str(path), "base", "loop of symbolic links"]
    elif case == "reference":
        doc = _doc()
        doc["fit"]["targets"][0]["reference"] = "loop"  # relative: resolved against the config's folder
        path = _write(tmp_path / "c.toml", doc)
        args = ["fit", path, "--out", tmp_path / "out", "--quiet", "--no-export"]
        needles = [str(loop), "loop of symbolic links"]
    else:
        args = ["stats", work / "ref.png", "--kind", "height", "--sizes", "32", "--out", loop, "--quiet"]
        needles = [str(loop), "loop of symbolic links", "--out"]
    code, _, err = _run(args, capsys)
    _refused(code, err, *needles)
    assert loop.is_symlink() and not (tmp_path / "out").exists()


def test_a_checkpoint_with_nan_is_refused_on_resume(work, capsys, tmp_path):
    """A checkpoint whose parameters are NaN (a fit never writes one): ``--resume`` names it (once: a
    ValueError from the octave's amplitude, with a traceback)."""
    out = tmp_path / "fit"
    code, _, err = _run(["fit", work / "ok.toml", "--out", out, "--quiet", "--no-export"], capsys)
    assert code == 0, err
    ckpt = out / "checkpoint.npz"
    with np.load(ckpt) as z:
        arrays = {
            k: np.full_like(v, np.nan) if k.startswith("leaf") and v.dtype.kind == "f" else v
            for k, v in z.items()
        }
    np.savez(ckpt, **arrays)
    before = ckpt.read_bytes()
    code, _, err = _run(["fit", work / "ok.toml", "--out", out, "--quiet", "--no-export", "--resume"], capsys)
    _refused(code, err, str(ckpt), "NaN")
    assert ckpt.read_bytes() == before


# ----------------------------------------------------------------------------------------- sizes
SIZES = {
    "preview_size": (["preview", "{ok}", "--size", 100000, "--out", "{tmp}/p.png", "--quiet"], "--size"),
    "export_size": (["export", "{ok}", "--size", 60000, "--out", "{tmp}/out", "--quiet"], "--size"),
    "fit_size": (["fit", "{ok}", "--size", 100000, "--out", "{tmp}/out", "--quiet", "--no-export"], "--size"),
    "render_size": (
        ["export", "{ok}", "--render-size", "60000x60000", "--out", "{tmp}/out", "--quiet"],
        "--render-size",
    ),
}


@pytest.mark.parametrize("args, flag", SIZES.values(), ids=SIZES.keys())
def test_sizes_over_the_bound_are_refused_with_the_memory_they_need(work, capsys, tmp_path, args, flag):
    """Every verb's ``--size`` (and ``--render-size``) is checked against one bound (limits.py) before anything is
    read or allocated; the line says how much memory such an image would need."""
    args = [str(a).format(ok=work / "ok.toml", tmp=tmp_path) for a in args]
    code, _, err = _run(args, capsys)
    _refused(code, err, flag, "GiB")
    assert list(tmp_path.iterdir()) == []


def test_preview_of_a_huge_size_does_not_abort(work, tmp_path):
    """``preview --size 100000`` in a real process: one line and exit 2 (once: SIGABRT in an XLA check, 134)."""
    code, err = _process(["preview", work / "ok.toml", "--size", 100000, "--out", tmp_path / "p.png", "--quiet"])
    _refused(code, err, "--size", "16384", "GiB")


# ----------------------------------------------------------------------------------------- hangs
def _hang_case(work: Path, tmp: Path, case: str) -> tuple[list, list[str]]:
    """(arguments, needles) of each case of test_inputs_that_never_end_are_refused."""
    if case == "fifo_config":
        os.mkfifo(tmp / "c.toml")
        return ["export", tmp / "c.toml", "--out", tmp / "out"], [str(tmp / "c.toml"), "FIFO"]
    if case == "dev_zero_config":
        return ["export", "/dev/zero", "--out", tmp / "out"], ["/dev/zero", "character device"]
    if case == "dev_zero_reference":
        args = ["fit", work / "ok.toml", "--reference", "/dev/zero", "--kind", "height", "--out", tmp / "out"]
        return [*args, "--quiet", "--no-export"], ["/dev/zero", "character device"]
    if case == "fingerprint_of_dev_zero":
        fp = tmp / "fp.json"
        stats = ["stats", work / "ref.png", "--kind", "height", "--sizes", "32", "--out", fp, "--quiet"]
        assert cli.main([str(a) for a in stats]) == 0
        doc = json.loads(fp.read_text())
        doc["image"]["path"] = "/dev/zero"  # a fit at a size it lacks would measure (hash) its scan
        fp.write_text(json.dumps(doc))
        args = ["fit", work / "ok.toml", "--reference", fp, "--size", 48, "--out", tmp / "out"]
        return [*args, "--quiet", "--no-export"], [str(fp), "/dev/zero", "character device"]
    if case == "render_60000":  # a config's scene of that size: test_integers_beyond_their_bound_are_refused
        args = ["export", work / "ok.toml", "--size", 60000, "--out", tmp / "out", "--quiet"]
        return args, ["--size", "16384", "GiB"]
    raise AssertionError(case)


@pytest.mark.parametrize(
    "case", ["fifo_config", "dev_zero_config", "dev_zero_reference", "fingerprint_of_dev_zero", "render_60000"]
)
def test_inputs_that_never_end_are_refused(work, tmp_path, case):
    """A FIFO or a device where a file is read (inputs.open_input: regular files only, checked before a read
    can block) and a render too large to allocate (the size bound), in real processes under a timeout: one line
    and exit 2 (once: blocked forever on the FIFO, read /dev/zero until memory ran out, hashed it forever, or
    deadlocked allocating 60000 x 60000)."""
    args, needles = _hang_case(work, tmp_path, case)
    code, err = _process(args)
    _refused(code, err, *needles)
    assert not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------------------- outputs
def test_a_long_legal_output_name_is_written(work, capsys, tmp_path):
    """A 250-byte file name is legal (the limit is 255): its temporary's name must be legal too."""
    out = tmp_path / ("f" * 245 + ".json")
    args = ["stats", work / "ref.png", "--kind", "height", "--sizes", "32", "--out", out, "--quiet"]
    code, _, err = _run(args, capsys)
    assert code == 0, err
    assert json.loads(out.read_text())["kind"] == "height"
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]


@pytest.mark.parametrize("verb", ["stats", "export"])
@pytest.mark.parametrize("code_", [errno.EINVAL, errno.ENOSPC], ids=["EINVAL", "ENOSPC"])
def test_an_os_error_without_a_file_name_names_the_file(work, capsys, tmp_path, monkeypatch, verb, code_):
    """``Invalid argument`` or ``No space left on device`` from a write names no file; the message names the
    output being written (files.naming), not only the reason."""

    def failing(fd):
        raise OSError(code_, os.strerror(code_))

    monkeypatch.setattr(os, "fsync", failing)
    if verb == "stats":
        targets = [tmp_path / "fp.json"]
        args = ["stats", work / "ref.png", "--kind", "height", "--sizes", "32", "--out", targets[0], "--quiet"]
    else:  # whichever of its files fails first
        targets = [tmp_path / "out" / name for name in ("height.png", "normal.png", "render.png", "asphaltfit.toml")]
        args = ["export", work / "ok.toml", "--size", SIZE, "--out", tmp_path / "out", "--quiet"]
    code, _, err = _run(args, capsys)
    monkeypatch.undo()
    _refused(code, err, os.strerror(code_))
    assert any(f"{target}: " in err for target in targets), err
