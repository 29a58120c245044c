"""The command line through argv: user errors are one line and exit 2, never a traceback."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from asphaltfit._src.cli.main import main
from asphaltfit._src.core.errors import UserError

ROOT = Path(__file__).resolve().parents[1]


def _run(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_version_and_help_examples(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and "asphaltfit 0." in capsys.readouterr().out
    for verb in ("fit", "stats", "export", "preview", "bench"):
        with pytest.raises(SystemExit):
            main([verb, "--help"])
        assert f"asphaltfit {verb}" in capsys.readouterr().out.split("example:")[1]


@pytest.mark.parametrize(
    "doc, expect",
    [
        (
            "[texture]\nsize = 512\nvarient = 'glm'\n[[octaves]]\nkind='2d'\nfrequency=0.1\namplitude=1\n",
            'texture.varient: unknown key; expected one of size, variant, supersample; try variant = "glm"',
        ),
        (
            "[[octaves]]\nkind='4d'\nfrequency=0.1\namplitude=1\n",
            'octaves[0].kind: got "4d"; expected one of "2d", "3d"',
        ),
        (
            "[[octaves]]\nkind='2d'\nfrequency=-1\namplitude=1\n",
            "octaves[0].frequency: got -1; expected a number in (0, 64]",
        ),
        ("[[octaves]]\nkind='2d'\nfrequency=0.013\namplitude=1\nperiodic=true\n", "whole number of cells"),
        ("this is = not toml [", "not valid TOML"),
        (
            "[[octaves]]\nkind='2d'\nfrequency=0.1\namplitude=1\n[fit]\nfree=['amplitudez']\n",
            'fit.free: got ["amplitudez"]; expected a list of distinct parameter names',
        ),
    ],
)
def test_config_errors_are_one_line_exit_2(tmp_path, capsys, doc, expect):
    p = tmp_path / "bad.toml"
    p.write_text(doc)
    code, out, err = _run(["fit", str(p), "--out", str(tmp_path / "o")], capsys)
    assert code == 2
    assert expect in err and str(p) in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_several_config_errors_reported_together(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text(
        "[texture]\nsize='big'\n[[octaves]]\nkind='2d'\nfrequency=0.1\namplitude=-3\n[normal]\nstencil='sobel4'\n"
    )
    code, _, err = _run(["fit", str(p)], capsys)
    assert code == 2
    assert "3 problems" in err and "texture.size" in err and "amplitude" in err and "normal.stencil" in err


def test_missing_config_and_reference(tmp_path, capsys):
    code, _, err = _run(["fit", str(tmp_path / "nope.toml")], capsys)
    assert code == 2 and "config file not found" in err
    code, _, err = _run(["fit", str(ROOT / "configs" / "asphalt.toml"), "--reference", str(tmp_path / "x.png")], capsys)
    assert code == 2 and "reference not found" in err


def test_corrupt_reference_image(tmp_path, capsys):
    bad = tmp_path / "scan.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 20)
    code, _, err = _run(
        ["fit", str(ROOT / "configs" / "asphalt.toml"), "--reference", str(bad), "--out", str(tmp_path / "o")], capsys
    )
    assert code == 2 and str(bad) in err and "Traceback" not in err


def test_fingerprint_with_nan_is_refused(tmp_path, capsys):
    import json

    fp = json.loads((ROOT / "references" / "asphalt_02_height.json").read_text())
    fp["stats"]["512"]["quantiles"][3] = float("nan")
    bad = tmp_path / "nan.json"
    bad.write_text(json.dumps(fp).replace("NaN", "NaN"))
    code, _, err = _run(
        ["fit", str(ROOT / "configs" / "asphalt.toml"), "--reference", str(bad), "--out", str(tmp_path / "o")], capsys
    )
    assert code == 2 and str(bad) in err and "Traceback" not in err


def test_console_script_is_installed():
    exe = Path(sys.executable).with_name("asphaltfit")
    r = subprocess.run([str(exe), "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("asphaltfit ")


_RUN = """
import atexit, sys
class Teardown:
    def __del__(self):
        print("interpreter teardown", file=sys.stderr)
teardown = Teardown()  # destroyed when the interpreter tears __main__ down, which os._exit skips
atexit.register(lambda: print("exit functions ran"))  # to stdout, a pipe: only a flush after them sends it
sys.argv = ["asphaltfit", *sys.argv[1:]]
from asphaltfit._src.cli.main import run
run()
"""


def test_run_keeps_the_status_the_output_and_the_exit_functions_but_skips_teardown(tmp_path, capsys):
    """``run`` (the console script) ends the process with ``os._exit`` once ``main`` returns: the status is
    main's, the output piped to the parent (block-buffered) arrives whole, exit functions run, and the
    interpreter's teardown does not."""
    assert main(["config-reference"]) == 0
    reference = capsys.readouterr().out
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # stdout block-buffered, as in a pipe
    ok = subprocess.run([sys.executable, "-c", _RUN, "config-reference"], capture_output=True, text=True, env=env)
    assert ok.returncode == 0 and ok.stdout == reference + "exit functions ran\n" and len(reference) > 5_000
    assert "interpreter teardown" not in ok.stderr
    missing = tmp_path / "missing.toml"
    bad = subprocess.run(
        [sys.executable, "-c", _RUN, "export", str(missing), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        env=env,
    )
    assert bad.returncode == 2 and f"{missing}: config file not found" in bad.stderr
    assert bad.stdout == "exit functions ran\n" and "Traceback" not in bad.stderr
    # under a profiler the usual exit: cProfile writes its report once the program has returned
    report = tmp_path / "profile.out"
    prof = subprocess.run(
        [sys.executable, "-m", "cProfile", "-o", str(report), "-m", "asphaltfit", "config-reference"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert prof.returncode == 0 and prof.stdout == reference and report.stat().st_size > 0


def test_our_warnings_are_ours_and_theirs_keep_their_name():
    import warnings

    from asphaltfit._src.cli import main as cli_lib

    ours = Path(cli_lib.__file__).with_name("height.py")
    theirs = Path(sys.executable).parent / "site" / "jax_like.py"
    before = warnings.formatwarning
    with cli_lib._own_warnings():
        assert warnings.formatwarning("octave 3 aliases", UserWarning, str(ours), 1) == (
            "asphaltfit: warning: octave 3 aliases\n"
        )
        text = warnings.formatwarning("a deprecation", DeprecationWarning, str(theirs), 7)
    assert warnings.formatwarning is before  # restored
    assert "asphaltfit" not in text and f"{theirs}:7: DeprecationWarning: a deprecation" in text


def test_files_written_are_listed_with_pixels_and_meaning(tmp_path, capsys):
    from PIL import Image

    from asphaltfit._src.cli.main import _print_written

    Image.new("L", (32, 16)).save(tmp_path / "height.png")
    Image.new("RGB", (40, 30)).save(tmp_path / "render.png")
    (tmp_path / "fitted.toml").write_text("")
    (tmp_path / "material.gltf").write_text("{}")
    _print_written(
        [tmp_path / n for n in ("fitted.toml", "height.png", "render.png", "material.gltf", "absent.png")],
        next_line="next: asphaltfit export x",
    )
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "wrote 4 files:"  # the absent file is not listed
    rows = {Path(line.split()[0]).name: line for line in lines[1:5]}
    assert "32 x 16" in rows["height.png"] and "height map" in rows["height.png"]
    assert "40 x 30" in rows["render.png"] and "road scene" in rows["render.png"]
    assert "x" not in rows["fitted.toml"].split("fitted.toml")[1].split("the")[0]  # no pixel size for TOML
    assert "glTF 2.0" in rows["material.gltf"]
    assert lines[5] == "next: asphaltfit export x"


def test_next_step_names_an_export_that_parses():
    from asphaltfit._src.cli.main import _parser
    from asphaltfit._src.export.summary import next_step

    line = next_step(Path("out/demo/fitted.toml"))
    assert line.startswith("next: asphaltfit export out/demo/fitted.toml --size 2048")
    args = _parser().parse_args(line.split()[2:])
    assert args.verb == "export" and args.size == 2048 and args.out == "out/demo/textures_2048"


def test_bad_render_size_is_one_line(tmp_path, capsys):
    code, _, err = _run(
        ["export", str(ROOT / "configs" / "asphalt.toml"), "--out", str(tmp_path), "--render-size", "640"], capsys
    )
    assert (
        code == 2
        and err.strip() == "asphaltfit: error: --render-size: expected WIDTHxHEIGHT in pixels, e.g. 640x480, got '640'"
    )


def test_stats_guesses_the_kind_and_measures_at_the_default_sizes_the_image_holds(tmp_path, capsys):
    """Without --kind and --sizes, stats says the kind it guessed and measures at those of 256, 512, 1024
    the image's short side holds (a smaller image: its short side in whole 16s), saying which it left out
    and what a fit there does; sizes given explicitly are still refused above the image, in one line."""
    import json

    import numpy as np
    from PIL import Image

    rng = np.random.default_rng(0)
    for shape, want in (((300, 280), [256]), ((40, 70), [32])):
        path = tmp_path / f"grey_{shape[0]}.png"
        Image.fromarray((rng.random(shape) * 255).astype(np.uint8)).save(path)
        out = tmp_path / f"grey_{shape[0]}.json"
        for extra, advice in (((), "measures the image upsampled"), (("--no-image",), f"--size {want[0]} or less")):
            code, stdout, err = _run(["stats", str(path), "--out", str(out), "--quiet", *extra], capsys)
            assert code == 0, err
            assert sorted(int(s) for s in json.loads(out.read_text())["stats"]) == want
            assert f"sizes {want[0]}" in stdout
            lines = err.strip().splitlines()
            assert len(lines) == 2 and "measured as a height (one channel)" in lines[0], err
            left = [s for s in (256, 512, 1024) if s not in want]
            assert lines[1].startswith(f"asphaltfit: {', '.join(map(str, left))} left out"), err
            assert f"short side {min(shape)}" in lines[1] and advice in lines[1], err
    code, _, err = _run(["stats", str(path), "--kind", "height", "--sizes", "64", "--out", str(out)], capsys)
    assert code == 2 and "exceed the image's short side 40" in err and len(err.strip().splitlines()) == 1
    for kind in ((), ("--kind", "height")):  # guessed or given: the reader's one line either way
        code, _, err = _run(["stats", str(tmp_path / "none.png"), "--out", str(out), *kind], capsys)
        assert code == 2 and "none.png: image file not found" in err and len(err.strip().splitlines()) == 1, err


def test_a_command_runs_with_fewer_collections_and_restores_the_collector(monkeypatch):
    """main() raises the young generation's threshold and freezes the imports' objects (cli._fewer_collections)
    for the command, then puts the collector back as it found it: in-process callers keep their own."""
    import gc

    from asphaltfit._src.cli import main as cli

    seen = {}

    def probe(args, interrupt):
        seen["threshold"], seen["frozen"] = gc.get_threshold(), gc.get_freeze_count()
        return 0

    monkeypatch.setitem(cli.COMMANDS, "config-reference", probe)
    before = gc.get_threshold()
    assert main(["config-reference"]) == 0
    assert seen["threshold"] == (10_000, *before[1:])
    assert seen["frozen"] > 10_000  # the objects of the modules imported so far
    assert gc.get_threshold() == before and gc.get_freeze_count() == 0


def test_bench_needs_a_checkout_and_says_so_in_one_line(tmp_path):
    from asphaltfit._src.cli import main as cli_lib

    assert cli_lib._bench_script([tmp_path, ROOT]) == ROOT / "benchmarks" / "run.py"
    with pytest.raises(UserError) as e:
        cli_lib._bench_script([tmp_path])
    assert "needs a checkout" in str(e.value) and "\n" not in str(e.value)
