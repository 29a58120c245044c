"""Hostile outputs (issue 41): nothing a command does not name as an output is replaced or truncated, a
signalled fit leaves its old textures or the new complete set, the program cache runs no planted code, and
no file name sends a line break or an escape sequence to the terminal.

Each case calls the command line in this process (``cli.main``) at 32 pixels and a few fit steps, or the
layer it tests (``files``, ``program_cache``) directly.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import pickle
import re
import shutil
import stat
import warnings
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import height_u8, smooth_height
from PIL import Image

from asphaltfit._src.cli import main as cli
from asphaltfit._src.config import document as config_lib
from asphaltfit._src.core.errors import UserError
from asphaltfit._src.io import files
from asphaltfit._src.runtime import interrupts, program_cache

SIZE = 32
TEMP = re.compile(r"^\..+\.tmp$")  # any hidden temporary, ours or not
EVIL = "no\nsuch\x1b]0;pwned\x07"  # a line break, an OSC title sequence and a bell
EVIL_SHOWN = "no\\nsuch\\x1b]0;pwned\\x07"


# ----------------------------------------------------------------------------------------- fixtures
def _doc(*, reference="ref.png", steps=3):
    return {
        "name": "hostile",
        "texture": {"size": SIZE},
        "octaves": [
            {"kind": "2d", "frequency": 4 / SIZE, "amplitude": 1.0, "periodic": True},
            {"kind": "2d", "frequency": 8 / SIZE, "amplitude": 0.5, "periodic": True},
        ],
        "fit": {
            "steps": steps,
            "size": SIZE,
            "targets": [
                {"reference": reference, "kind": "height", "weights": {"band_power_db": 1.0, "quantiles": 20.0}}
            ],
        },
    }


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """A folder with a 64-pixel height image ``ref.png`` and a config ``ok.toml`` of a 32-pixel texture."""
    d = tmp_path_factory.mktemp("hostile_outputs")
    rng = np.random.default_rng(41)
    smooth = smooth_height(rng)
    Image.fromarray(height_u8(smooth)).save(d / "ref.png")
    (d / "ok.toml").write_text(config_lib.dump_config(_doc(reference=str(d / "ref.png"))))
    return d


def _run(args, capsys):
    code = cli.main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def _one_error_line(err: str, *needles: str) -> None:
    """One ``asphaltfit: error:`` line, no traceback, naming every needle."""
    assert "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("asphaltfit: error:")]
    assert len(lines) == 1, err
    for n in needles:
        assert n in lines[0], (n, err)


def _temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*") if TEMP.match(p.name)) if folder.exists() else []


# ----------------------------------------------------------------------------------------- special files
def test_files_never_replaces_a_special_file_or_a_folder(tmp_path):
    """The layer every output goes through refuses, before it writes and before it renames."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(UserError, match="device, FIFO or socket"):
        files.write_bytes(fifo, b"{}")
    with pytest.raises(IsADirectoryError):
        files.write_bytes(tmp_path, b"{}")
    with pytest.raises(UserError, match="FIFO"):  # a FIFO put in the place of a file before the rename
        with files.transaction() as t:
            files.write_bytes(tmp_path / "late", b"new", transaction=t)
            os.mkfifo(tmp_path / "late")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and stat.S_ISFIFO(os.lstat(tmp_path / "late").st_mode)
    assert not _temporaries(tmp_path)


@pytest.mark.parametrize("verb", ["stats", "export --glsl", "preview"])
def test_a_fifo_as_an_output_is_refused_and_stays(work, capsys, tmp_path, verb):
    fifo = tmp_path / "out.fifo"
    os.mkfifo(fifo)
    args = {
        "stats": ["stats", work / "ref.png", "--kind", "height", "--out", fifo],
        "export --glsl": ["export", work / "ok.toml", "--out", tmp_path / "tex", "--glsl", fifo],
        "preview": ["preview", work / "ok.toml", "--size", SIZE, "--out", fifo],
    }[verb]
    code, _, err = _run([*args, "--quiet"], capsys)
    assert code == 2
    _one_error_line(err, str(fifo), "FIFO")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert not _temporaries(tmp_path)


def test_dev_null_as_an_output_is_refused_and_untouched(work, capsys, monkeypatch):
    """As root, ``os.replace`` onto /dev/null replaces the device: a guard fails the test instead."""
    before = os.stat("/dev/null")
    real_replace = os.replace

    def guarded_replace(src, dst, *args, **kwargs):
        if os.path.abspath(os.fspath(dst)) == "/dev/null":
            raise AssertionError("an output was renamed onto /dev/null")
        return real_replace(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", guarded_replace)
    code, _, err = _run(["stats", work / "ref.png", "--kind", "height", "--out", "/dev/null", "--quiet"], capsys)
    assert code == 2
    _one_error_line(err, "/dev/null", "FIFO")
    after = os.stat("/dev/null")
    assert (after.st_ino, after.st_mode, after.st_rdev) == (before.st_ino, before.st_mode, before.st_rdev)
    assert not [p for p in os.listdir("/dev") if p.startswith(".null.")]


# ----------------------------------------------------------------------------------------- the lock file
def test_a_symlinked_lock_file_is_never_followed(work, capsys, tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    out = tmp_path / "out"
    out.mkdir()
    (out / files.LOCK_NAME).symlink_to(victim)
    code, _, err = _run(["export", work / "ok.toml", "--out", out, "--size", SIZE, "--quiet"], capsys)
    assert code == 0, err
    assert victim.read_text() == "precious"
    assert (out / "height.png").is_file() and not (out / files.LOCK_NAME).exists()
    # a dangling symlink creates nothing where it points; a hard link's other name keeps its bytes
    dangling = tmp_path / "made_by_the_lock"
    (out / files.LOCK_NAME).symlink_to(dangling)
    with files.output_folder(out):
        assert not dangling.exists() and not (out / files.LOCK_NAME).is_symlink()
    assert not dangling.exists()
    os.link(victim, out / files.LOCK_NAME)
    with files.output_folder(out):
        assert os.stat(out / files.LOCK_NAME).st_nlink == 1
    assert victim.read_text() == "precious" and os.stat(victim).st_nlink == 1


# ----------------------------------------------------------------------------------------- batch locks
def test_a_batch_fit_takes_the_lock_of_each_result_folder(work, capsys, tmp_path):
    refs = tmp_path / "refs"
    refs.mkdir()
    for name in ("a", "b"):
        shutil.copy(work / "ref.png", refs / f"{name}.png")
    library = tmp_path / "library"
    args = ["fit", work / "ok.toml", "--reference", refs, "--out", library, "--steps", 2, "--no-export", "--quiet"]
    with files.output_folder(library / "a"):  # a single fit into library/a (this process, another open file)
        code, _, err = _run(args, capsys)
        assert code == 2
        _one_error_line(err, str(library / "a"), f"pid {os.getpid()}")
        assert sorted(p.name for p in (library / "a").iterdir()) == [files.LOCK_NAME]
        assert not (library / "b").exists()
    code, _, err = _run(args, capsys)  # released: the batch runs
    assert code == 0, err
    for name in ("a", "b"):
        assert (library / name / "fitted.toml").is_file()
        assert files.LOCK_NAME not in {p.name for p in (library / name).iterdir()}


# ----------------------------------------------------------------------------------------- inputs
def _inputs_case(case: str, work: Path, tmp: Path) -> tuple[list, Path, str]:
    """(arguments, the input that must stay, what the error line names)."""
    image = tmp / "img.png"
    shutil.copy(work / "ref.png", image)
    if case == "stats_same_path":
        return ["stats", image, "--kind", "height", "--out", f"{tmp}/./img.png"], image, "img.png"
    if case == "stats_hard_link":
        os.link(image, tmp / "img.json")
        return ["stats", image, "--kind", "height", "--out", tmp / "img.json"], image, "img.json"
    if case == "fit_reference_in_out":
        reference = tmp / "height.png"
        shutil.move(image, reference)
        return ["fit", work / "ok.toml", "--reference", reference, "--out", tmp], reference, "height.png"
    if case == "preview_reference":
        return ["preview", work / "ok.toml", "--reference", image, "--size", SIZE, "--out", image], image, "img.png"
    if case == "export_config_in_out":
        config = tmp / "asphaltfit.toml"
        shutil.copy(work / "ok.toml", config)
        return ["export", config, "--out", tmp, "--size", SIZE], config, "asphaltfit.toml"
    if case == "export_empty_out":
        shutil.move(image, tmp / "height.png")
        return ["export", work / "ok.toml", "--out", "", "--size", SIZE], tmp / "height.png", "--out"
    raise AssertionError(case)


@pytest.mark.parametrize(
    "case",
    [
        "stats_same_path",
        "stats_hard_link",
        "fit_reference_in_out",
        "preview_reference",
        "export_config_in_out",
        "export_empty_out",
    ],
)
def test_an_output_never_replaces_an_input(work, capsys, tmp_path, monkeypatch, case):
    monkeypatch.chdir(tmp_path)  # the empty --out would be the current folder
    args, kept, named = _inputs_case(case, work, tmp_path)
    data = kept.read_bytes()
    listing = sorted(p.name for p in tmp_path.iterdir())
    code, _, err = _run([*args, "--quiet"], capsys)
    assert code == 2
    _one_error_line(err, named)
    assert kept.read_bytes() == data
    assert sorted(p.name for p in tmp_path.iterdir()) == listing  # nothing written: refused before the work


# ----------------------------------------------------------------------------------------- a fit's textures
_SET = ("height.png", "normal.png", "render.png", "asphaltfit.toml", "preview.png")


def test_an_interrupted_write_of_a_fits_textures_leaves_the_old_set_or_the_new(work, capsys, tmp_path, monkeypatch):
    """KeyboardInterrupt raised at each write point of the textures and the preview in turn: at the safe
    points (``Interrupt.check``), as each file is synced, at each backup link and each rename. The sheet's
    figure is a small one (its drawing takes seconds); drawing, encoding and writing it are the real ones."""
    from matplotlib.figure import Figure

    from asphaltfit._src.export import preview

    out = tmp_path / "fit"
    code, _, err = _run(["fit", work / "ok.toml", "--out", out, "--no-export", "--quiet"], capsys)
    assert code == 0, err

    def small_figure(cfg, **kwargs):
        fig = Figure(figsize=(1, 1))
        fig.add_subplot().plot([0, 1], [1, 0])
        return fig

    monkeypatch.setattr(preview, "preview_figure", small_figure)

    points = {"at": 0, "seen": 0}

    def point():
        points["seen"] += 1
        if points["seen"] == points["at"]:
            raise KeyboardInterrupt

    def counted(real, in_out):
        def call(*args, **kwargs):
            if in_out(args):
                point()
            return real(*args, **kwargs)

        return call

    inside = str(out) + os.sep
    monkeypatch.setattr(files, "sync", counted(files.sync, lambda a: True))
    monkeypatch.setattr(os, "replace", counted(os.replace, lambda a: os.fspath(a[1]).startswith(inside)))
    monkeypatch.setattr(os, "link", counted(os.link, lambda a: os.fspath(a[1]).startswith(inside)))
    interrupt = interrupts.Interrupt()
    real_check = interrupt.check
    interrupt.check = lambda: (point(), real_check())

    def export_after_fit() -> dict[str, bytes]:
        cli._export_after_fit(out, str(work / "ok.toml"), None, True, interrupt)
        return {name: (out / name).read_bytes() for name in _SET}

    old = export_after_fit()  # a first set, then the new one over it: every point met, counted
    points["seen"] = 0
    new = export_after_fit()
    count = points["seen"]
    assert count > 20, count
    for name, data in old.items():  # the old set told apart from the new
        (out / name).write_bytes(data + b"old")
    old = {name: data + b"old" for name, data in old.items()}
    for at in range(1, count + 1):
        points.update(at=at, seen=0)
        with pytest.raises(KeyboardInterrupt):
            export_after_fit()
        now = {name: (out / name).read_bytes() for name in _SET}
        assert now == old, (at, [n for n in _SET if now[n] != old[n]], [n for n in _SET if now[n] == new[n]])
        assert not _temporaries(out), at
    points.update(at=0)
    assert export_after_fit() == new


# ----------------------------------------------------------------------------------------- program cache
def _tripled(x):
    return 3.0 * x + 1.0


class _Planted:
    """Unpickled, it makes a folder: the stand-in for an attacker's command."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


def test_a_program_planted_in_the_cache_runs_no_code(tmp_path):
    folder = tmp_path / "programs"
    x = jnp.arange(8.0, dtype=jnp.float32)
    with program_cache.using(folder):
        program_cache.program(_tripled)(x)
    (path,) = folder.glob("*.program")
    marker = tmp_path / "pwned"
    body = pickle.dumps(_Planted(marker))
    plants = {
        "a SHA-256 of the bytes (the old scheme)": b"asphaltfit-program-1\n" + hashlib.sha256(body).digest() + body,
        "today's format line and a SHA-256": program_cache._FORMAT + hashlib.sha256(body).digest() + body,
        "an HMAC with the attacker's key": program_cache._FORMAT
        + hmac.new(os.urandom(32), program_cache._FORMAT + bytes.fromhex(path.stem) + body, "sha256").digest()
        + body,
    }
    for why, data in plants.items():
        path.write_bytes(data)
        bad = program_cache.stats["bad"]
        with program_cache.using(folder):
            y = program_cache.program(_tripled)(x)  # a new wrapper: nothing of the file in memory
        assert not marker.exists(), why
        np.testing.assert_array_equal(np.asarray(y), 3.0 * np.arange(8.0) + 1.0)
        assert program_cache.stats["bad"] == bad + 1, why
        assert not path.exists() or path.read_bytes() != data, why  # ours and bad: removed (or rewritten)
    assert program_cache.key_file().parent != folder and folder not in program_cache.key_file().parents


def test_a_key_file_others_can_read_keeps_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    key = program_cache.key_file()
    key.parent.mkdir(parents=True)
    key.write_bytes(os.urandom(32))
    key.chmod(0o644)
    with pytest.warns(UserWarning, match="readable by no one else"):
        with program_cache.using(tmp_path / "programs") as folder:
            assert folder is None and program_cache.enabled() is None
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "fresh"))
    with program_cache.using(tmp_path / "programs") as folder:  # made on first use, mode 0600
        assert folder == tmp_path / "programs"
    made = os.stat(program_cache.key_file())
    assert stat.S_IMODE(made.st_mode) == 0o600 and made.st_size == 32


# ----------------------------------------------------------------------------------------- terminal escapes
def _no_raw_controls(text: str) -> None:
    assert not re.search(r"[\x00-\x08\x0b-\x1f\x7f]", text), repr(text)


@pytest.mark.parametrize("verb", ["stats", "fit", "export", "preview"])
def test_a_file_name_with_control_characters_is_one_escaped_line(work, capsys, tmp_path, verb):
    missing = tmp_path / f"{EVIL}.png"
    config = tmp_path / f"{EVIL}.toml"
    args = {
        "stats": ["stats", missing, "--out", tmp_path / "x.json"],
        "fit": ["fit", config, "--out", tmp_path / "fit"],
        "export": ["export", config, "--out", tmp_path / "tex"],
        "preview": ["preview", work / "ok.toml", "--reference", missing, "--out", tmp_path / "p.png"],
    }[verb]
    code, out, err = _run([*args, "--quiet"], capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    _one_error_line(err, EVIL_SHOWN)
    _no_raw_controls(err + out)


def test_control_characters_in_notes_warnings_written_lines_and_config_keys_are_escaped(
    work, capsys, tmp_path, monkeypatch
):
    image = tmp_path / f"{EVIL}.png"
    shutil.copy(work / "ref.png", image)
    code, out, err = _run(["stats", image, "--out", tmp_path / f"{EVIL}.json", "--quiet"], capsys)
    assert code == 0, err
    assert f"{EVIL_SHOWN}.png: measured as a height" in err and f"wrote {tmp_path}/{EVIL_SHOWN}.json" in out
    _no_raw_controls(err + out)
    bad = tmp_path / f"{EVIL}.toml"
    bad.write_text(config_lib.dump_config(_doc()) + '\n"key\\u001b[2J\\u0007" = 1\n')
    code, out, err = _run(["export", bad, "--out", tmp_path / "tex", "--quiet"], capsys)
    assert code == 2
    _one_error_line(err, EVIL_SHOWN, "key\\x1b[2J\\x07")
    _no_raw_controls(err + out)
    # a warning naming a path: the program cache's, for a key others can read, as the command line prints it
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / EVIL))
    program_cache.key_file().parent.mkdir(parents=True)
    program_cache.key_file().write_bytes(os.urandom(32))
    program_cache.key_file().chmod(0o644)
    with pytest.warns(UserWarning) as caught, program_cache.using(tmp_path / "programs"):
        pass
    (w,) = caught
    with cli._own_warnings():
        line = warnings.formatwarning(w.message, w.category, w.filename, w.lineno)
    assert line.startswith("asphaltfit: warning: compiled programs are not kept") and line.count("\n") == 1, line
    assert EVIL_SHOWN in line
    _no_raw_controls(line.rstrip("\n"))
