"""A newcomer's first hour: the Makefile's steps and stamps, the progress display (with a fake clock, never
timings), the command a fit prints next, the verdict that ends a fit, and a config that does not suit its
reference."""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import sys
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from asphaltfit._src.cli import main as cli
from asphaltfit._src.export.summary import fit_report, next_step, program_name, stat_group
from asphaltfit._src.runtime.progress import Progress, format_seconds, remaining_seconds

ROOT = Path(__file__).resolve().parents[1]


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


class _Clock:
    """A clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _segments(text: str) -> list[str]:
    """What a terminal shows line by line: each carriage return starts the line again."""
    return [part for line in text.split("\n") for part in line.split("\r") if part.strip()]


# ------------------------------------------------------------------------------------------ progress
def test_time_left_excludes_the_first_slow_step():
    """150 steps; the first (compiling) takes 8 s, the next 0.1 s each: after step 1 the time left is
    unknown, not 149 x 8 s = 19:52; after step 2 it is 148 x 0.1 s = 14.8 s."""
    clock, stream = _Clock(), _Terminal()
    bar = Progress(150, "fit", stream=stream, clock=clock, tick_seconds=None)
    bar.phase("compiling the fit step", usually="5-40 s")
    clock.now += 8.0
    bar.update(1)
    assert _segments(stream.getvalue())[-1].split("[")[1].startswith("00:08<?]")
    clock.now += 0.1
    bar.update(2)
    assert "2/150 [00:08<00:15]" in _segments(stream.getvalue())[-1]
    clock.now += 0.1 * 98
    bar.update(100)
    assert "100/150 [00:18<00:05]" in _segments(stream.getvalue())[-1]
    bar.close()
    # the estimate itself, against the arithmetic
    assert remaining_seconds(2, 150, (1, 8.0), 8.1) == pytest.approx(148 * 0.1)
    assert remaining_seconds(1, 150, (1, 8.0), 8.0) is None
    assert remaining_seconds(5, 150, None, 9.0) is None
    assert format_seconds(14.8) == "00:15" and format_seconds(3725) == "1:02:05" and format_seconds(None) == "?"


def test_a_phase_that_cannot_count_says_what_and_how_long_and_its_clock_moves():
    clock, stream = _Clock(), _Terminal()
    bar = Progress(15, "export 2048x2048", stream=stream, clock=clock, tick_seconds=None)
    bar.phase("noise (the first tile compiles it)", usually="2-15 s before the first tile")
    first = _segments(stream.getvalue())[-1]
    assert "0/15 [00:00<?]" in first and "usually 2-15 s" in first and "noise" in first
    clock.now += 12.0
    bar.tick()  # what the ticker thread does every second
    shown = _segments(stream.getvalue())[-1]
    assert "0/15 [00:12<?]" in shown and "usually 2-15 s" in shown
    bar.close()


def test_the_ticker_thread_redraws_while_nothing_counts():
    stream = _Terminal()
    clock = _Clock()
    bar = Progress(10, "fit", stream=stream, clock=clock, tick_seconds=0.01)
    bar.phase("compiling")
    clock.now += 30.0
    deadline = 200
    while "[00:30<?]" not in stream.getvalue() and deadline:  # no timing asserted: waits for the redraw
        deadline -= 1
        threading.Event().wait(0.01)
    bar.close()
    assert "[00:30<?]" in stream.getvalue()


def test_warnings_and_notices_print_above_the_bar_not_into_it():
    stream = _Terminal()
    bar = Progress(10, "fit", stream=stream, tick_seconds=None)
    bar.update(3, loss="1.5")
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        message = "octave 3 " + "aliases"  # not spelt whole on the source line that the warning shows
        warnings.warn(message, UserWarning, stacklevel=1)
    bar.write("asphaltfit: no checkpoint in out; starting a new fit")
    bar.update(4)
    bar.close()
    segments = _segments(stream.getvalue())
    for notice in ("octave 3 aliases", "no checkpoint in out"):
        (where,) = [s for s in segments if notice in s]
        assert "3/10" not in where and "fit |" not in where and "4/10" not in where, segments
    assert "4/10" in segments[-1]  # the bar was drawn again below them
    assert warnings.showwarning.__module__ == "warnings"  # restored on close


def test_a_bar_outliving_catch_warnings_leaves_showwarning_as_the_context_restored_it(monkeypatch):
    """A bar opened inside ``catch_warnings`` and closed after it leaves ``showwarning`` as the context
    restored it, not as it was inside the context."""

    def outer(*args, **kwargs):  # the caller's own showwarning
        pass

    monkeypatch.setattr(warnings, "showwarning", outer)
    with warnings.catch_warnings(record=True):  # inside, showwarning is the module's original
        bar = Progress(3, "fit", stream=_Terminal(), tick_seconds=None)
    bar.close()
    assert warnings.showwarning is outer


def test_lines_when_not_a_terminal():
    """Piped (a log, CI): one plain line per phase, the position at most every line_every seconds, a last
    line; no carriage returns. Without lines=True (export, stats, preview) it stays silent."""
    clock, stream = _Clock(), io.StringIO()
    bar = Progress(150, "fit", stream=stream, clock=clock, lines=True, line_every=10.0)
    assert bar.mode == "lines"
    bar.phase("measuring the reference", usually="2-20 s")
    bar.phase("measuring the reference", usually="2-20 s")  # the same phase again: no second line
    clock.now += 3.0
    bar.phase("compiling the fit step")
    for step in range(1, 151):
        clock.now += 8.0 if step == 1 else 0.125  # binary fractions: the sums are exact
        bar.update(step, loss="1.0")
    bar.close()
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue()
    assert lines[0] == "fit: measuring the reference (usually 2-20 s)"
    assert lines[1] == "fit: compiling the fit step"
    # the first position line once 10 s have passed since the last line (at 3 s): step 17 at 8 + 16 x 0.125 =
    # 10 s later; 133 steps left at 8 a second: 16.6 s
    assert lines[2] == "fit: 17/150 [00:13<00:17], loss=1.0"
    assert lines[-1] == "fit: 150/150 in 00:30"  # 3 + 8 + 149 x 0.125 = 29.6 s
    quiet = io.StringIO()
    with Progress(5, "export", stream=quiet, clock=clock) as other:
        other.phase("noise")
        other.update(5)
    assert quiet.getvalue() == "" and other.mode == "off"


# ------------------------------------------------------------------------------------------ next step
def test_program_name_is_what_runs_as_typed(tmp_path):
    script = tmp_path / ".venv" / "bin" / "asphaltfit"
    script.parent.mkdir(parents=True)
    script.write_text("#!/bin/sh\n")
    # not on the PATH (after make demo, before activating): the path it was run by
    assert program_name(".venv/bin/asphaltfit", which=lambda name: None, cwd=tmp_path) == ".venv/bin/asphaltfit"
    # on the PATH, the same file: its name
    assert program_name(".venv/bin/asphaltfit", which=lambda name: str(script), cwd=tmp_path) == "asphaltfit"
    # another asphaltfit first on the PATH: the path, so that the same one runs
    other = tmp_path / "other" / "asphaltfit"
    assert program_name(str(script), which=lambda name: str(other), cwd=tmp_path) == ".venv/bin/asphaltfit"
    outside = tmp_path.parent / "elsewhere"
    assert program_name(str(script), which=lambda name: None, cwd=outside) == str(script.resolve())
    # python -m asphaltfit
    python = tmp_path / ".venv" / "bin" / "python"
    got = program_name("/x/asphaltfit/__main__.py", which=lambda name: None, executable=str(python), cwd=tmp_path)
    assert got == ".venv/bin/python -m asphaltfit"
    line = next_step(Path("out/demo/fitted.toml"), program=".venv/bin/asphaltfit")
    assert (
        line == "next: .venv/bin/asphaltfit export out/demo/fitted.toml --size 2048 --gltf --out out/demo/textures_2048"
    )


def test_the_printed_next_line_runs_as_printed(tmp_path):
    """The command a fit prints after ``next:``, run by a shell in the same folder, reaches asphaltfit (its
    --help), with asphaltfit not on the PATH."""
    venv_bin = Path(sys.executable).parent
    console = venv_bin / "asphaltfit"
    if not console.is_file():
        pytest.skip(f"no console script beside {sys.executable} (pip install -e .)")
    link = tmp_path / "bin" / "asphaltfit"
    link.parent.mkdir()
    link.symlink_to(console)
    program = program_name(str(link.relative_to(tmp_path)), which=lambda name: None, cwd=tmp_path)
    assert program == "bin/asphaltfit"
    command = next_step(Path("out/demo/fitted.toml"), program=program).removeprefix("next: ")
    env = {**os.environ, "PATH": "/usr/bin:/bin"}
    done = subprocess.run(
        command.replace(" export ", " export --help ", 1), shell=True, cwd=tmp_path, env=env, capture_output=True
    )
    assert done.returncode == 0 and b"usage: asphaltfit export" in done.stdout, done.stderr


# ------------------------------------------------------------------------------------------ verdict
def _history(start: dict, end: dict) -> list[dict]:
    return [
        {"step": 1, "loss": start.pop("loss"), **start, "seconds": 0.5},
        {"step": 150, "loss": end.pop("loss"), **end, "seconds": 12.0},
    ]


def test_verdict_per_group_says_better_worse_and_how_far():
    history = _history(
        {"loss": 54.34, "height.hann_band_power_db": 20.0, "height.quantiles": 0.02, "height.level_histogram": 0.5},
        {"loss": 6.715, "height.hann_band_power_db": 2.0, "height.quantiles": 0.05, "height.level_histogram": 0.5},
    )
    lines = fit_report(history, weights={"height.quantiles": 50.0})
    text = "\n".join(lines)
    assert lines[0] == "fit: 150 steps in 12.0 s; loss 54.34 -> 6.715 (0.12 of the start)"
    assert "  spectrum: better, distance to the reference 0.1 of the start" in lines
    # values: quantiles 2.5x, level_histogram 1x: the geometric mean sqrt(2.5) = 1.58x
    assert "  values: worse, distance to the reference 1.6x the start" in lines
    assert any("height.quantiles" in x and "worse (2.5x the start)" in x for x in lines)
    assert any("height.level_histogram" in x and "unchanged (1 of the start)" in x for x in lines)
    suggestion = [x for x in lines if x.startswith("suggestion:")]
    assert len(suggestion) == 1 and "values" in suggestion[0] and "height.quantiles" in suggestion[0]
    assert "quantiles = 100 in the target's weights, now 50" in suggestion[0]
    assert "may not suit" not in text
    assert stat_group("normal.tilt_quantiles") == "slopes" and stat_group("height.pyramid_skew") == "structure"


def test_verdict_says_when_the_config_may_not_suit_the_reference():
    lines = fit_report(_history({"loss": 10.0, "height.quantiles": 1.0}, {"loss": 8.0, "height.quantiles": 0.8}))
    assert "  values: better, distance to the reference 0.8 of the start" in lines
    assert any(x.startswith("suggestion: the loss kept 0.8 of the start") and "may not suit" in x for x in lines)
    assert fit_report([]) == []


def _grey_scan(path: Path) -> Path:
    rng = np.random.default_rng(0)
    Image.fromarray((rng.uniform(0, 255, (64, 64))).astype(np.uint8), mode="L").save(path)
    return path


def test_a_photo_config_with_a_height_scan_says_what_is_wrong_and_what_to_run(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    scan = _grey_scan(tmp_path / "height_scan.png")
    code = cli.main(["fit", "configs/photo.toml", "--reference", str(scan), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2, err
    (line,) = [x for x in err.splitlines() if "error" in x]
    assert line.startswith("asphaltfit: error: configs/photo.toml: fit.free frees")
    assert "height_scan.png is a height map" in line and "this config fits photos" in line
    assert "try configs/native.toml" in line and "--kind photo" in line
    assert (ROOT / "configs" / "native.toml").is_file()  # the config it names exists where it says


@pytest.mark.filterwarnings("ignore:octave .* aliases")
def test_a_piped_fit_prints_its_phases_and_ends_with_a_verdict(tmp_path, capsys):
    """stderr captured (not a terminal): a line per phase, not silence; stdout: the verdict per group."""
    scan = _grey_scan(tmp_path / "scan.png")
    out = tmp_path / "fit"
    argv = ["fit", str(ROOT / "configs" / "asphalt.toml"), "--reference", str(scan), "--kind", "height"]
    code = cli.main([*argv, "--steps", "3", "--size", "64", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    err = captured.err.splitlines()
    assert any(x.startswith("fit: measuring the reference") and "(usually" in x for x in err), err
    assert any(x.startswith("fit: compiling the fit step (usually") for x in err), err
    assert "fit: 3/3 in " in captured.err
    # the textures and the preview after it: a line each before they start
    assert f"fit: writing the textures into {out} (usually" in captured.err
    assert f"fit: drawing the preview {out / 'preview.png'} (usually" in captured.err
    stdout = captured.out.splitlines()
    assert stdout[0].startswith("fit: 3 steps in ") and ("of the start" in stdout[0] or "x the start" in stdout[0])
    verdict = stdout[: next(i for i, x in enumerate(stdout) if x.startswith("wrote "))]
    groups = [x for x in verdict if x.startswith("  ") and not x.startswith("    ")]
    assert any(x.startswith("  spectrum: ") for x in groups) and any(x.startswith("  values: ") for x in groups)
    assert all(any(w in x for w in ("better", "worse", "unchanged")) for x in groups)


# ------------------------------------------------------------------------------------------ Makefile
_FAKE_PYTHON = """#!/bin/sh
echo "python $*" >> "$LOG"
"""


@pytest.mark.skipif(shutil.which("make") is None, reason="no make on this machine")
def test_make_demo_installs_only_what_it_needs_and_make_test_adds_the_extras(tmp_path):
    """The Makefile in a folder with a stand-in .venv (a python and asphaltfit that log their arguments):
    `make demo` says what it does before each step, installs `-e .` without -q and without the test extras,
    and runs the fit; `make test` afterwards installs `.[test]` once, then runs pytest."""
    for name in ("Makefile", "pyproject.toml"):
        shutil.copy(ROOT / name, tmp_path / name)
    bin_dir = tmp_path / ".venv" / "bin"
    bin_dir.mkdir(parents=True)
    for name in ("python", "asphaltfit"):
        (bin_dir / name).write_text(_FAKE_PYTHON.replace("python $*", f"{name} $*"))
        (bin_dir / name).chmod(0o755)
    log = tmp_path / "log"
    # as a user's top-level make: under `make test` the outer make's variables would make this one a
    # sub-make, which prints "make[1]: Entering directory ..." first
    outer = ("MAKELEVEL", "MAKEFLAGS", "MFLAGS", "MAKEOVERRIDES")
    env = {**{k: v for k, v in os.environ.items() if k not in outer}, "LOG": str(log)}

    def make(target: str) -> str:
        done = subprocess.run(["make", target], cwd=tmp_path, env=env, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        return done.stdout

    shown = make("demo").splitlines()
    calls = log.read_text().splitlines()
    assert calls[0] == "python -m pip install -e ."  # not -q, not .[test]
    assert calls[1] == "asphaltfit fit configs/native.toml --out out/demo"
    assert shown[0].startswith("make: installing asphaltfit")  # said before pip starts
    assert any(". .venv/bin/activate" in x for x in shown) and any(".venv/bin/asphaltfit" in x for x in shown)
    log.write_text("")
    make("test")
    calls = log.read_text().splitlines()
    assert calls[0] == "python -m pip install -e .[test]" and calls[1].startswith("python -m pytest")
    log.write_text("")
    make("test")
    assert log.read_text().splitlines()[0].startswith("python -m pytest")  # the extras' stamp holds


def test_a_fit_without_a_config_fits_the_shipped_one_for_the_references_kind(tmp_path, capsys, monkeypatch):
    """``asphaltfit fit --reference R``: the shipped config for R's kind (KIND_CONFIGS), said in one line,
    and a fitted.toml that is that config's; with neither a config nor a reference, one line and exit 2."""
    monkeypatch.chdir(ROOT)
    out = tmp_path / "default"
    reference = "references/asphalt_04_height.json"
    argv = ["fit", "--reference", reference, "--steps", "1", "--size", "256", "--no-export", "--quiet"]
    assert cli.main([*argv, "--out", str(out)]) == 0
    said = [line for line in capsys.readouterr().err.splitlines() if "no config given" in line]
    assert said == [f"asphaltfit: {reference}: a height map (its fingerprint says so); no config given, so fitting"
                    " configs/native.toml"]
    fitted = (out / "fitted.toml").read_text()
    assert 'name = "native"' in fitted and "asphalt_04_height.json" in fitted

    assert cli.main(["fit", "--out", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["asphaltfit: error: fit: give a CONFIG, or --reference IMAGE to fit the shipped config for its kind"]
