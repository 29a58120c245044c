"""Every example in the verbs' ``--help`` runs in a fresh copy of the repository: exit 0, no warning,
and every path it reads is in the repository or written by an earlier example of the same verb.

Fits, the benchmarks and large exports take minutes on 2 cores: they run with
``ASPHALTFIT_SLOW_EXAMPLES=1``; without it their paths and arguments are still checked.
"""

from __future__ import annotations

import glob
import os
import shlex
import shutil
import subprocess
import warnings
from pathlib import Path

import pytest

from asphaltfit._src.cli import main as cli

ROOT = Path(__file__).resolve().parents[1]
SLOW = os.environ.get("ASPHALTFIT_SLOW_EXAMPLES") == "1"
SLOW_VERBS = {"fit", "bench", "export", "stats"}  # "stats" exports a 512 texture first
INPUT_FLAGS = {"--reference", "--compare", "--history", "--write"}


def _examples(verb: str) -> list[list[str]]:
    text = cli.EPILOG[verb].split("example:\n", 1)[1]
    runs = []
    for line in text.splitlines():
        words = shlex.split(line, comments=True)
        assert words[0] == "asphaltfit", line
        runs.append(words[1:])
    return runs


def _inputs(argv: list[str]) -> list[str]:
    """The paths an example reads: the verb's positional argument and the input flags' values."""
    parser = cli._parser()
    args = parser.parse_args(argv)  # the example parses (exits on a bad flag)
    paths = [getattr(args, name) for name in ("config", "image") if getattr(args, name, None)]
    paths += [getattr(args, flag[2:]) for flag in INPUT_FLAGS if getattr(args, flag[2:], None)]
    return paths


def _fresh_clone(tmp_path: Path) -> Path:
    try:
        tracked = subprocess.run(
            ["git", "-C", str(ROOT), "ls-files"], capture_output=True, text=True, check=True
        ).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: cannot make a fresh copy of the repository")
    clone = tmp_path / "clone"
    for name in tracked:
        if name.startswith(("configs/", "references/", "docs/")) or name == "README.md":
            (clone / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, clone / name)
    return clone


@pytest.mark.parametrize("verb", sorted(cli.EPILOG))
def test_help_examples_run_in_a_fresh_clone(verb, tmp_path, monkeypatch, capsys):
    clone = _fresh_clone(tmp_path)
    monkeypatch.chdir(clone)
    runs = _examples(verb)
    written: set[str] = set()
    for argv in runs:
        for path in _inputs(argv):
            exists = glob.glob(path) if any(c in path for c in "*?[") else Path(path).exists()
            assert exists or any(path.startswith(w) for w in written), (argv, path)
        if "--out" in argv:
            written.add(argv[argv.index("--out") + 1])
    if verb in SLOW_VERBS and not SLOW:
        pytest.skip(f"{verb} examples take minutes; run with ASPHALTFIT_SLOW_EXAMPLES=1 (paths checked)")
    for argv in runs:
        with warnings.catch_warnings(record=True) as caught:
            code = cli.main(list(argv))
        out = capsys.readouterr()
        assert code == 0, (argv, out.err)
        assert not caught, (argv, [str(w.message) for w in caught])
        assert "warning" not in out.err.lower(), (argv, out.err)
