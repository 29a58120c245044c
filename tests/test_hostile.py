"""Hostile inputs and hostile moments (issue 16): every case exits with its status, prints no traceback, names
the problem, and leaves no partial or temporary file.

Most cases call the command line in this process (``cli.main``: JAX is imported once, compiled functions are
reused); the signal cases also run real processes, where an interpreter crash would show. Sizes are 32 to 64
pixels and fits a few steps, so the file runs in well under a minute on 2 cores.
"""

from __future__ import annotations

import concurrent.futures
import errno
import json
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
from helpers import height_u8, smooth_height
from PIL import Image

from asphaltfit._src.cli import main as cli
from asphaltfit._src.config import document as config_lib
from asphaltfit._src.fit.fit_loop import run_fit
from asphaltfit._src.fit.step import make_fit
from asphaltfit._src.io import files

ROOT = Path(__file__).resolve().parents[1]
SIZE = 32
BIG = 4096  # pixels of the export that the real-process test interrupts
TEMP = re.compile(r"^\..+\.tmp$")  # any hidden temporary, ours or not


# ----------------------------------------------------------------------------------------- fixtures
def _doc(*, name="hostile", weights=None, amplitudes=(1.0, 0.5), reference="ref.png", steps=3, seconds=1e-6):
    return {
        "name": name,
        "texture": {"size": SIZE},
        "octaves": [
            {"kind": "2d", "frequency": 4 / SIZE, "amplitude": amplitudes[0], "periodic": True},
            {"kind": "2d", "frequency": 8 / SIZE, "amplitude": amplitudes[1], "periodic": True},
        ],
        "fit": {
            "steps": steps,
            "size": SIZE,
            "checkpoint_seconds": seconds,  # every step: the write faults below meet a checkpoint each step
            "targets": [
                {
                    "reference": reference,
                    "kind": "height",
                    "weights": weights or {"band_power_db": 1.0, "quantiles": 20.0},
                }
            ],
        },
    }


def _write(path: Path, doc: dict) -> Path:
    path.write_text(config_lib.dump_config(doc))
    return path


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """A folder with reference images and configs (``*.toml``) of a 32-pixel texture."""
    d = tmp_path_factory.mktemp("hostile")
    rng = np.random.default_rng(16)
    smooth = smooth_height(rng)
    Image.fromarray(height_u8(smooth)).save(d / "ref.png")
    Image.fromarray(height_u8(smooth[::-1])).save(d / "ref2.png")
    Image.fromarray(np.full((64, 64), 128, np.uint8)).save(d / "const.png")
    Image.fromarray(rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)).save(d / "rgb.png")
    _write(d / "ok.toml", _doc())
    _write(d / "other.toml", _doc(amplitudes=(0.3, 1.0)))
    _write(d / "long.toml", _doc(steps=100000, seconds=0.05))
    # The in-process stress fits' loss is cheap (no sort), so that each fit's step loads from the compilation
    # cache and runs fast; the quantiles' sort is covered by long.toml in the real-process test.
    _write(d / "stress.toml", _doc(steps=100000, seconds=0.05, weights={"band_power_db": 1.0, "level_histogram": 10.0}))
    return d


def _run(args, capsys):
    code = cli.main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def _temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*") if TEMP.match(p.name)) if folder.exists() else []


def _one_error_line(err: str, *needles: str) -> None:
    """One ``asphaltfit: error:`` line, no traceback, naming every needle."""
    assert "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("asphaltfit: error:")]
    assert len(lines) == 1, err
    for n in needles:
        assert n in lines[0], (n, err)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


# ----------------------------------------------------------------------------------------- one line, exit 2
def test_out_that_is_a_file(work, capsys):
    target = work / "notes.md"
    target.write_text("keep me")
    code, _, err = _run(["fit", work / "ok.toml", "--out", target, "--quiet"], capsys)
    assert code == 2
    _one_error_line(err, str(target), "is a file", "--out")
    assert target.read_text() == "keep me"


@pytest.mark.parametrize(
    "extra, needles",
    [
        (["--out", "{work}"], ["is a folder", "--out"]),
        (["--sizes", "0", "--out", "{work}/a.json"], ["--sizes", "at least 16"]),
        (["--sizes", ",", "--out", "{work}/a.json"], ["--sizes", "','"]),
        (["--sizes", "256,big", "--out", "{work}/a.json"], ["--sizes", "256,big"]),
        (["--sizes", "-32", "--out", "{work}/a.json"], ["--sizes"]),
    ],
    ids=["out_is_a_folder", "sizes_0", "sizes_comma", "sizes_word", "sizes_negative"],
)
def test_stats_bad_options(work, capsys, extra, needles):
    before = _snapshot(work)
    args = ["stats", work / "ref.png", "--kind", "height", "--quiet", *(e.format(work=work) for e in extra)]
    code, _, err = _run(args, capsys)
    assert code == 2
    _one_error_line(err, *needles)
    assert _snapshot(work) == before and not _temporaries(work)


def test_preview_history_that_is_an_image(work, capsys, tmp_path):
    code, _, err = _run(
        ["preview", work / "ok.toml", "--history", work / "ref.png", "--out", tmp_path / "p.png"], capsys
    )
    assert code == 2
    _one_error_line(err, "ref.png", "not a fit history")
    assert list(tmp_path.iterdir()) == []


def test_preview_out_that_is_a_folder(work, capsys, tmp_path):
    code, _, err = _run(["preview", work / "ok.toml", "--out", tmp_path], capsys)
    assert code == 2
    _one_error_line(err, str(tmp_path), "is a folder", "--out")


def test_os_error_is_one_line_with_path_and_reason(work, capsys, tmp_path, monkeypatch):
    """A full disk at the rename: the path and the OS's reason, exit 2, nothing left behind."""
    out = tmp_path / "e"
    real_replace = os.replace

    def full(src, dst):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(dst))

    monkeypatch.setattr(os, "replace", full)
    code, _, err = _run(["export", work / "ok.toml", "--out", out, "--size", SIZE, "--quiet"], capsys)
    monkeypatch.setattr(os, "replace", real_replace)
    assert code == 2
    _one_error_line(err, str(out), os.strerror(errno.ENOSPC))
    assert not out.exists() or (list(out.iterdir()) == [] and not _temporaries(out))


def test_a_bug_keeps_its_traceback_and_says_how_to_report_it(work, capsys, monkeypatch):
    def broken(a, interrupt):
        raise ZeroDivisionError("planted")

    monkeypatch.setitem(cli.COMMANDS, "export", broken)
    code, _, err = _run(["export", work / "ok.toml", "--out", work / "never"], capsys)
    assert code == 1
    assert "Traceback" in err and "ZeroDivisionError: planted" in err
    assert "bug in asphaltfit" in err and "report" in err


# -------------------------------------------------------------------------------- outputs: lock, overwrite, sweep
def test_a_second_writer_is_refused_while_the_first_holds_the_folder(work, capsys, tmp_path):
    out = tmp_path / "locked"
    with files.output_folder(out):  # the first writer (this process, another open file: flock conflicts)
        code, _, err = _run(["export", work / "ok.toml", "--out", out, "--size", SIZE, "--quiet"], capsys)
        assert code == 2
        _one_error_line(err, str(out), f"pid {os.getpid()}", "--out")
        assert sorted(p.name for p in out.iterdir()) == [files.LOCK_NAME]
    # released: the same command now runs, and leaves no lock behind
    code, _, err = _run(["export", work / "ok.toml", "--out", out, "--size", SIZE, "--quiet"], capsys)
    assert code == 0, err
    assert files.LOCK_NAME not in {p.name for p in out.iterdir()}


@pytest.mark.slow
def test_the_lock_is_released_when_its_holder_is_killed(work, capsys, tmp_path):
    out = tmp_path / "killed"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from asphaltfit._src.io import files\n"
            "with files.output_folder(sys.argv[1]):\n    print('held', flush=True); time.sleep(60)",
            str(out),
        ],
        stdout=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT / "src")),
    )
    assert holder.stdout.readline().strip() == "held"
    code, _, err = _run(["export", work / "ok.toml", "--out", out, "--size", SIZE, "--quiet"], capsys)
    assert code == 2 and f"pid {holder.pid}" in err
    holder.kill()
    holder.wait()
    holder.stdout.close()
    code, _, err = _run(["export", work / "ok.toml", "--out", out, "--size", SIZE, "--quiet"], capsys)
    assert code == 0, err


@pytest.mark.slow
def test_a_fit_refuses_another_fits_checkpoint_without_force(work, capsys, tmp_path):
    out = tmp_path / "f"
    assert _run(["fit", work / "ok.toml", "--out", out, "--quiet", "--no-export"], capsys)[0] == 0
    before = _snapshot(out)
    code, _, err = _run(["fit", work / "other.toml", "--out", out, "--quiet", "--no-export"], capsys)
    assert code == 2
    _one_error_line(err, "checkpoint.npz", "another config", "--force")
    assert _snapshot(out) == before
    # another reference is another fit too
    code, _, err = _run(
        ["fit", work / "ok.toml", "--reference", work / "ref2.png", "--out", out, "--quiet", "--no-export"], capsys
    )
    assert code == 2 and "--force" in err
    code, _, err = _run(["fit", work / "other.toml", "--out", out, "--quiet", "--no-export", "--force"], capsys)
    assert code == 0, err
    fitted = config_lib.load_config(out / "fitted.toml")
    assert [o.amplitude for o in fitted.octaves] != [
        o.amplitude for o in config_lib.load_config(work / "ok.toml").octaves
    ]


def test_stale_temporaries_of_ours_are_swept_and_others_left(work, capsys, tmp_path):
    out = tmp_path / "s"
    out.mkdir()
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()  # a pid that no longer runs (the kernel does not reuse it this soon)
    stale = out / f".height.png.{gone.pid}-0badf00d.tmp"
    live = out / f".height.png.{os.getpid()}-0123abcd.tmp"  # a live writer's (this process)
    foreign = out / ".height.png.tmp"  # not our naming
    for p in (stale, live, foreign):
        p.write_bytes(b"x" * 1000)
    code, _, err = _run(["export", work / "ok.toml", "--out", out, "--size", SIZE, "--quiet"], capsys)
    assert code == 0, err
    assert not stale.exists() and live.exists() and foreign.exists()


# ----------------------------------------------------------------------------------------- fits survive failed writes
class _FailingReplace:
    """``os.replace`` that fails with ENOSPC for targets named ``name`` from the ``after``-th such call on."""

    def __init__(self, name: str, after: int):
        self.name, self.after, self.calls = name, after, 0
        self.real = os.replace

    def __call__(self, src, dst):
        if Path(dst).name == self.name:
            self.calls += 1
            if self.calls > self.after:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(dst))
        return self.real(src, dst)


def test_a_full_disk_during_a_fit_keeps_the_state_and_prints_the_parameters(work, capsys, tmp_path, monkeypatch):
    cfg = _write(tmp_path / "cfg.toml", _doc(steps=12, reference=str(work / "ref.png")))
    out = tmp_path / "full"
    fail = _FailingReplace("checkpoint.npz", after=4)  # checkpoints of steps 1..4 land, step 5's fails
    monkeypatch.setattr(os, "replace", fail)
    code, stdout, err = _run(["fit", cfg, "--out", out, "--quiet"], capsys)
    monkeypatch.setattr(os, "replace", fail.real)
    assert code == 2
    _one_error_line(err, str(out / "checkpoint.npz"), os.strerror(errno.ENOSPC))
    assert "stopped at step 5" in err and "checkpoint on disk is step 4" in err and "Traceback" not in err
    assert not _temporaries(out)
    # the parameters reached are on stdout, as a complete config ...
    printed = tomllib.loads(stdout[stdout.index("# asphaltfit fit: parameters") :])
    # ... equal to an uninterrupted fit of the same 5 steps (the fit is deterministic)
    alone = run_fit(config_lib.load_config(cfg), tmp_path / "alone", steps=5, progress=False)
    np.testing.assert_allclose(
        [o["amplitude"] for o in printed["octaves"]], [o["amplitude"] for o in alone.fitted["octaves"]], rtol=1e-6
    )
    # the last good checkpoint, of step 4, is on disk (tests/test_fit.py shows a checkpoint resumes exactly)
    with np.load(out / "checkpoint.npz", allow_pickle=False) as z:
        assert [row["step"] for row in json.loads(str(z["history"]))] == [1, 2, 3, 4]


def test_a_full_disk_at_the_preview_keeps_the_fit(work, capsys, tmp_path, monkeypatch):
    cfg = _write(tmp_path / "cfg.toml", _doc(steps=3, reference=str(work / "ref.png")))
    out = tmp_path / "p"
    fail = _FailingReplace("preview.png", after=0)
    monkeypatch.setattr(os, "replace", fail)
    code, _, err = _run(["fit", cfg, "--out", out, "--quiet"], capsys)
    monkeypatch.setattr(os, "replace", fail.real)
    assert code == 2 and fail.calls == 1
    _one_error_line(err, "preview.png", os.strerror(errno.ENOSPC))
    assert f"asphaltfit export {out / 'fitted.toml'}" in err
    assert config_lib.load_config(out / "fitted.toml").fit is not None
    assert not (out / "preview.png").exists() and not _temporaries(out)


# ----------------------------------------------------------------------------------------- batch fits
@pytest.mark.slow
def test_batch_fit_checkpoints_resumes_and_honours_no_export(work, capsys, tmp_path):
    refs = tmp_path / "refs"
    refs.mkdir()
    for name in ("ref.png", "ref2.png"):
        (refs / name).write_bytes((work / name).read_bytes())
    out = tmp_path / "lib"
    # stress.toml: its batch step is stored in the compilation cache (no host sort), so the --resume run loads it
    args = ["fit", work / "stress.toml", "--reference", refs, "--out", out, "--quiet", "--no-export"]
    code, _, err = _run([*args, "--steps", 2], capsys)
    assert code == 0, err
    first = {n: (out / n / "history.csv").read_text().splitlines() for n in ("ref", "ref2")}
    assert all(len(rows) == 3 for rows in first.values())  # header + 2 steps
    for n in ("ref", "ref2"):
        assert {p.name for p in (out / n).iterdir()} == {"fitted.toml", "history.csv", "checkpoint.npz"}
    # --resume continues each reference from its own checkpoint
    code, _, err = _run([*args, "--steps", 4, "--resume"], capsys)
    assert code == 0, err
    for n in ("ref", "ref2"):
        rows = (out / n / "history.csv").read_text().splitlines()
        assert len(rows) == 5 and rows[:3] == first[n]  # steps 1-2 kept, 3-4 added
        assert [int(r.split(",")[0]) for r in rows[1:]] == [1, 2, 3, 4]
    # another config's batch into the same folder is refused without --force
    code, _, err = _run(
        ["fit", work / "other.toml", "--reference", refs, "--out", out, "--quiet", "--no-export"], capsys
    )
    assert code == 2 and "--force" in err


# ----------------------------------------------------------------------------------------- user text in generated files
def test_a_name_with_a_newline_is_refused(work, capsys, tmp_path):
    cfg = _write(tmp_path / "n.toml", _doc(name="road\nvoid main() {}"))
    code, _, err = _run(["export", cfg, "--out", tmp_path / "o", "--size", SIZE], capsys)
    assert code == 2
    _one_error_line(err, "name", "on one line")
    assert not (tmp_path / "o").exists()


def test_a_path_with_a_newline_stays_in_its_comments(work, capsys, tmp_path):
    folder = tmp_path / "odd\nfolder \u2028 \\"
    folder.mkdir()
    cfg = _write(folder / "c\nfg.toml", _doc(reference=str(work / "ref.png")))
    out = tmp_path / "o"
    glsl = out / "a.glsl"
    code, _, err = _run(["export", cfg, "--out", out, "--size", SIZE, "--glsl", glsl, "--blender"], capsys)
    assert code == 0, err
    # asphaltfit.toml parses, and is the same config
    doc = tomllib.loads((out / "asphaltfit.toml").read_text())
    assert doc["name"] == "hostile"
    # the GLSL header: every line up to the first declaration is a comment, and ASCII only
    text = glsl.read_text()
    head = text.split("\n\n")[0].splitlines()
    assert head and all(line.startswith("//") for line in head), head
    assert text.isascii()
    assert not any(line.startswith("fg.toml") for line in text.splitlines())
    # the Blender script compiles
    compile((out / "material.py").read_text(), "material.py", "exec")


def test_export_keeps_references_valid_from_its_own_folder(work, capsys, tmp_path):
    """A fitted config names its reference relative to the fit folder; the export's copy must still find it."""
    cfg = config_lib.load_config(_write(tmp_path / "cfg.toml", _doc(reference=str(work / "ref.png"))))
    fit_dir, export_dir = tmp_path / "fit", tmp_path / "elsewhere" / "deep"
    fit_dir.mkdir()
    fitted = fit_dir / "fitted.toml"  # as run_fit writes it: references relative to its folder
    fitted.write_text(config_lib.dump_config(config_lib.config_document(cfg, relative_to=fit_dir)))
    assert not Path(tomllib.loads(fitted.read_text())["fit"]["targets"][0]["reference"]).is_absolute()
    code, _, err = _run(["export", fitted, "--out", export_dir, "--size", SIZE, "--quiet"], capsys)
    assert code == 0, err
    written = config_lib.load_config(export_dir / "asphaltfit.toml")
    assert Path(written.fit.targets[0].reference) == (work / "ref.png").resolve()


# ----------------------------------------------------------------------------------------- silent surprises
@pytest.mark.parametrize(
    "case, needles",
    [
        ("constant", ["const.png", "same value"]),
        ("amplitudes", ["amplitudes are zero"]),
    ],
)
def test_degenerate_fits_warn(work, tmp_path, case, needles):
    """The warnings come while the fit is built (``make_fit``), before any step: no step is needed to see them."""
    doc = (
        _doc(reference=str(work / "const.png"))
        if case == "constant"
        else _doc(amplitudes=(0.0, 0.0), reference=str(work / "ref.png"))
    )
    cfg = config_lib.load_config(_write(tmp_path / "c.toml", doc))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        make_fit(cfg)
    text = " ".join(str(w.message) for w in caught)
    assert all(n in text for n in needles), text


def test_a_fingerprint_at_a_size_it_lacks_is_measured_on_its_scan_or_derived_or_refused(work, capsys, tmp_path):
    """``fit --size`` between a fingerprint's sizes: with its scan at hand, the scan is measured (nothing said);
    without, the statistics are derived and one warning line says so; outside its sizes, one error line names
    them, exit 2 (before anything compiles). The fits are stress.toml's at its own size, 32: the signal test
    below loads what they compile."""
    from asphaltfit._src.references import fingerprint as fp_lib

    fingerprints = {}
    for image in (True, False):
        fingerprints[image] = tmp_path / f"fp-{image}.json"
        fp = fp_lib.fingerprint_from_image(work / "ref.png", kind="height", sizes=(16, 64), image=image)
        fp_lib.write_fingerprint(fingerprints[image], fp)
    fit = ["fit", work / "stress.toml", "--steps", 1, "--quiet", "--no-export", "--size"]
    for image in (True, False):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            code, _, err = _run(
                [*fit, SIZE, "--reference", fingerprints[image], "--out", tmp_path / f"o{image}"], capsys
            )
        assert code == 0 and "Traceback" not in err, err
        said = [str(w.message) for w in caught if "derived" in str(w.message)]
        if image:
            assert not said, said
        else:
            assert len(said) == 1 and "\n" not in said[0], said
            assert f"size {SIZE} derived from the measured sizes 16 and 64" in said[0] and "records no scan" in said[0]
    code, _, err = _run([*fit, 100, "--reference", fingerprints[False], "--out", tmp_path / "o100"], capsys)
    assert code == 2
    _one_error_line(err, str(fingerprints[False]), "no statistics at size 100", "sizes 16, 64", "above the largest")


def test_all_weights_zero_is_refused(work, capsys, tmp_path):
    cfg = _write(
        tmp_path / "w.toml", _doc(weights={"band_power_db": 0.0, "quantiles": 0.0}, reference=str(work / "ref.png"))
    )
    code, _, err = _run(["fit", cfg, "--out", tmp_path / "o", "--quiet"], capsys)
    assert code == 2
    _one_error_line(err, "weight is 0", "nothing can be fitted")
    assert not (tmp_path / "o").exists()


def _sine_normal_map(n: int = 64) -> np.ndarray:
    """RGB8 normal map of h = 0.5 sin(x) cos(y) (OpenGL), from its analytic gradient in float64."""
    y, x = np.mgrid[0:n, 0:n] * (2 * np.pi / n)
    gx, gy = 0.5 * np.cos(x) * np.cos(y), -0.5 * np.sin(x) * np.sin(y)
    v = np.stack([-gx, gy, np.ones_like(gx)], -1)  # +Y up: image rows go down
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    return np.round((v + 1) / 2 * 255).astype(np.uint8)


def test_a_random_image_is_not_a_normal_map(work, capsys, tmp_path):
    Image.fromarray(_sine_normal_map()).save(tmp_path / "nor.png")
    for image, expect in ((work / "rgb.png", True), (tmp_path / "nor.png", False)):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            code, _, err = _run(
                [
                    "stats",
                    image,
                    "--kind",
                    "normal",
                    "--sizes",
                    32,
                    "--out",
                    tmp_path / f"{image.stem}.json",
                    "--quiet",
                ],
                capsys,
            )
        assert code == 0, err
        said = any("does not look like a tangent-space normal map" in str(w.message) for w in caught)
        assert said == expect, (image, [str(w.message) for w in caught])


def test_glsl_into_a_new_folder_says_so_and_a_folder_names_glsl(work, capsys, tmp_path):
    glsl = tmp_path / "new" / "dir" / "a.glsl"
    code, _, err = _run(
        ["export", work / "ok.toml", "--out", tmp_path / "o", "--size", SIZE, "--glsl", glsl, "--quiet"], capsys
    )
    assert code == 0 and glsl.exists()
    assert f"creating the folder {glsl.parent}" in err
    code, _, err = _run(
        ["export", work / "ok.toml", "--out", tmp_path / "o2", "--size", SIZE, "--glsl", tmp_path, "--quiet"], capsys
    )
    assert code == 2
    _one_error_line(err, "--glsl", "is a folder")
    assert "--out" not in err


# ----------------------------------------------------------------------------------------- signals
class _CallCounter:
    """A profile hook (``sys.setprofile``, this thread) counting Python and C function calls; with ``at``, it
    sends this process SIGINT at that call: a random moment anywhere in the command, JAX's own Python code
    included, and always inside the command (``sent`` says it was sent)."""

    def __init__(self, at: int | None = None):
        self.calls, self.at, self.sent = 0, at, False

    def __call__(self, frame, event, arg):
        if event in ("call", "c_call"):
            self.calls += 1
            if self.calls == self.at:
                self.sent = True
                os.kill(os.getpid(), signal.SIGINT)

    def run(self, fn):
        sys.setprofile(self)
        try:
            return fn()
        finally:
            sys.setprofile(None)


def _interrupt_at(delay: float) -> threading.Timer:
    timer = threading.Timer(delay, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    return timer


def test_sigint_at_random_moments_of_an_export_and_a_fit(work, capsys, tmp_path):
    """20 SIGINTs (15 during an export, 5 during a fit), each at a random call of the command (uniform over the
    calls of an uninterrupted run: every phase in proportion to the Python it runs): exit 130 every time, every
    output either the old file or a complete new one, no temporary left; an interrupted fit keeps a consistent
    checkpoint, fitted.toml and history."""
    rng = random.Random(16)
    export = ["export", work / "ok.toml", "--size", SIZE, "--quiet", "--out"]  # the earlier tests' export
    # the new outputs an uninterrupted export writes (the same config: the same bytes), and its call count
    assert _run([*export, tmp_path / "warm"], capsys)[0] == 0
    counter = _CallCounter()
    assert counter.run(lambda: _run([*export, tmp_path / "new"], capsys))[0] == 0
    new = _snapshot(tmp_path / "new")
    for i in range(15):
        out = tmp_path / f"e{i}"
        out.mkdir()
        for name, data in new.items():
            (out / name).write_bytes(data[:-1] + b"\0")  # "old": differs from the new bytes
        before = _snapshot(out)
        at = rng.randrange(1, counter.calls)
        code, _, err = _CallCounter(at).run(lambda out=out: _run([*export, out], capsys))
        assert code == 130, (at, counter.calls, err)
        assert "Traceback" not in err and "interrupted" in err
        after = _snapshot(out)
        assert set(after) == set(before), after.keys()
        assert all(after[k] in (before[k], new[k]) for k in after)
        assert not _temporaries(out)
    # A fit runs until stopped (100000 steps); the moments are calls of a 3-step fit (start-up, reference,
    # tracing, steps, checkpoints), so each lands in the first steps at the latest. The first run compiles the
    # step, the others load it from the compilation cache (the counts are of a loading run).
    fit = ["fit", work / "stress.toml", "--quiet", "--no-export", "--out"]
    assert _run([*fit, tmp_path / "fit-warm", "--steps", 3], capsys)[0] == 0
    counter = _CallCounter()
    assert counter.run(lambda: _run([*fit, tmp_path / "fit-counted", "--steps", 3], capsys))[0] == 0
    for i in range(5):
        out = tmp_path / f"f{i}"
        at = rng.randrange(1, counter.calls)
        hook, timer = _CallCounter(at), _interrupt_at(60.0)  # the timer: a safety net, should the hook not fire
        code, _, err = hook.run(lambda out=out: _run([*fit, out], capsys))
        timer.cancel()
        assert hook.sent, (at, counter.calls)
        assert code == 130, (at, counter.calls, err)
        assert "Traceback" not in err and "interrupted" in err
        assert not _temporaries(out)
        if (out / "checkpoint.npz").exists():  # stopped after a step: what was reached is kept
            assert config_lib.load_config(out / "fitted.toml").fit is not None
            with np.load(out / "checkpoint.npz", allow_pickle=False) as z:
                rows = json.loads(str(z["history"]))
            assert len((out / "history.csv").read_text().splitlines()) == len(rows) + 1


# A finished import of a third-party module: ``python -X importtime`` prints one such line per import as it ends.
_HEAVY_IMPORT = re.compile(r"^import time:.*\|\s*(numpy|jax|jaxlib|ml_dtypes|scipy|opt_einsum|PIL)(\.\S+)?\s*$")


class _Child:
    """A real ``python -m asphaltfit`` process (faulthandler on: a crash prints its stack). Its stderr is read as
    it comes, one thread per child; with ``at_import=k`` the reader sends SIGINT (``signals`` of them) right
    after the k-th third-party import finished (``-X importtime``). ``imports`` counts those lines."""

    def __init__(self, *args: str, at_import: int | None = None, signals: int = 1):
        self.proc = subprocess.Popen(
            [sys.executable, "-X", "importtime", "-m", "asphaltfit", *args],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env=dict(os.environ, PYTHONPATH=str(ROOT / "src"), PYTHONFAULTHANDLER="1"),
        )
        self.lines: list[str] = []
        self.imports, self.sent = 0, 0
        self._at, self._signals = at_import, signals
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)
            if _HEAVY_IMPORT.match(line):
                self.imports += 1
                if self.imports == self._at:
                    for _ in range(self._signals):
                        self.send()

    def send(self) -> None:
        self.sent += 1
        self.proc.send_signal(signal.SIGINT)

    def finish(self, timeout: float = 120) -> tuple[int, str]:
        """Exit status and stderr without the import-time lines."""
        self.proc.wait(timeout=timeout)
        self._reader.join(timeout=timeout)
        return self.proc.returncode, "".join(ln for ln in self.lines if not ln.startswith("import time:"))


def _interrupt_once_writing(out: Path, delay: float, *args: str) -> tuple[_Child, int, str]:
    """An export into ``out``, sent SIGINT ``delay`` seconds after its first temporary appeared."""
    child = _Child("export", *args, "--out", str(out))
    deadline = time.time() + 120
    while time.time() < deadline and not _temporaries(out) and child.proc.poll() is None:
        time.sleep(0.02)
    time.sleep(delay)
    child.send()
    return (child, *child.finish())


def _interrupt_starting(at_import: int, signals: int, *args: str) -> tuple[_Child, int, str]:
    child = _Child(*args, at_import=at_import, signals=signals)
    return (child, *child.finish())


def _interrupt_batch(out: Path, *args: str) -> tuple[_Child, int, str]:
    """A batch fit, sent SIGINT once its second reference has a checkpoint."""
    child = _Child("fit", *args, "--out", str(out))
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "ref2" / "checkpoint.npz").exists() and child.proc.poll() is None:
        time.sleep(0.05)
    child.send()
    return (child, *child.finish())


@pytest.mark.slow
def test_sigint_in_real_processes_exits_130_without_crashing(work, tmp_path):
    """Real processes, two at a time: Ctrl-C once a 4096-pixel export has begun (its temporaries exist), at a
    random moment up to 1 s later; during start-up, right after a random one of the third-party imports (JAX's,
    jaxlib's nanobind modules among them), once and twice; and a batch fit once both references have a
    checkpoint. Every one exits 130 with one line and no traceback or crash (139), no temporary left; an export
    leaves its old outputs intact, or, where the signal came after its last safe point, the complete new ones
    and says so; the batch keeps every reference's fit. The second export starts after the first, so that it
    loads the programs the first compiled.

    The export is 4096 pixels so that the signal lands inside it: at 1024 a run that loads its programs wrote
    everything 0.28 s after its first temporary appeared (2026-12-24), and a signal at 0.52 s found the new
    outputs written, which this test once took for lost old ones."""
    rng = random.Random(130)
    ok = str(work / "ok.toml")
    outs = []
    for i in range(2):
        out = tmp_path / f"p{i}"
        out.mkdir()
        (out / "height.png").write_bytes(b"old")
        outs.append(out)
    refs = tmp_path / "refs"
    refs.mkdir()
    for name in ("ref.png", "ref2.png"):
        (refs / name).write_bytes((work / name).read_bytes())
    batch_out = tmp_path / "batch"
    # long.toml's loss sorts (quantiles, as in the default loss), so a fit with a sort in its step is
    # interrupted here too
    batch_args = (str(work / "long.toml"), "--reference", str(refs), "--no-export")
    big = (ok, "--size", str(BIG))
    with concurrent.futures.ThreadPoolExecutor(2) as pool:  # the machine's two cores
        writing = [pool.submit(_interrupt_once_writing, outs[0], rng.uniform(0.0, 1.0), *big)]
        batch = pool.submit(_interrupt_batch, batch_out, *batch_args)
        first = writing[0].result()
        imports = first[0].imports  # third-party imports until the export's first write
        assert imports > 100, imports  # JAX's alone are several hundred
        writing.append(pool.submit(_interrupt_once_writing, outs[1], rng.uniform(0.0, 1.0), *big))
        quick = ("export", ok, "--size", str(SIZE), "--quiet", "--out")
        # once at any of the imports (the last few come after start-up, in the export: exit 130 there too); twice
        # within the first half, surely start-up (JAX's imports), where the second must end the process at once
        moments = [(rng.randrange(1, imports), 1) for _ in range(3)] + [(rng.randrange(1, imports // 2), 2)]
        starting = [
            pool.submit(_interrupt_starting, at, signals, *quick, str(tmp_path / f"s{i}"))
            for i, (at, signals) in enumerate(moments)
        ]
        kept_old = 0
        for out, future in zip(outs, writing, strict=True):
            _, code, err = future.result()
            assert code == 130, err
            assert "Traceback" not in err and "Fatal Python error" not in err and len(err.strip().splitlines()) == 1
            assert not _temporaries(out)
            if "they are written" in err:  # the signal came after the last safe point: the whole new export
                assert {"height.png", "normal.png", "render.png", "asphaltfit.toml"} <= {p.name for p in out.iterdir()}
                with Image.open(out / "height.png") as png:
                    assert png.size == (BIG, BIG)
                    png.load()  # the whole file decodes
            else:
                assert "old outputs are as they were" in err, err
                assert _snapshot(out) == {"height.png": b"old"}
                kept_old += 1
        assert kept_old >= 1, "no export was interrupted before its outputs were written: make BIG larger"
        for future in starting:
            child, code, err = future.result()
            assert child.sent, child.imports  # the moment was reached
            assert code == 130, err
            lines = err.strip().splitlines()
            assert "Traceback" not in err and len(lines) == 1 and "interrupted" in lines[0], err
        _, code, err = batch.result()
    assert code == 130, err
    assert "Traceback" not in err and "--resume" in err
    for n in ("ref", "ref2"):
        assert {"fitted.toml", "history.csv", "checkpoint.npz"} <= {p.name for p in (batch_out / n).iterdir()}
    assert not _temporaries(batch_out)
    for i in range(4):
        assert not _temporaries(tmp_path / f"s{i}")
