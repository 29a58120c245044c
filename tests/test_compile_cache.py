"""The persistent compilation cache: where it lives, how it is turned off, and that a repeated program is
loaded from it instead of compiled."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from asphaltfit._src.cli import main as cli
from asphaltfit._src.runtime import compile_cache
from asphaltfit._src.runtime.compile_cache import default_cache_dir


def test_default_folder_and_switches():
    home = Path.home()
    assert default_cache_dir({}) == home / ".cache" / "asphaltfit" / "jax"
    assert default_cache_dir({"XDG_CACHE_HOME": "/x/cache"}) == Path("/x/cache/asphaltfit/jax")
    assert default_cache_dir({"XDG_CACHE_HOME": "/x", "ASPHALTFIT_CACHE_DIR": "/y/jax"}) == Path("/y/jax")
    assert default_cache_dir({"ASPHALTFIT_NO_CACHE": "1", "ASPHALTFIT_CACHE_DIR": "/y"}) is None
    assert default_cache_dir({"ASPHALTFIT_NO_CACHE": "0"}) == home / ".cache" / "asphaltfit" / "jax"


def test_cli_turns_the_cache_on_unless_no_cache(tmp_path, monkeypatch, capsys):
    calls = []
    monkeypatch.setattr(compile_cache, "enable_compilation_cache", lambda *a, **k: calls.append(a))
    missing = str(tmp_path / "missing.toml")
    assert cli.main(["export", missing, "--out", str(tmp_path / "o")]) == 2
    assert len(calls) == 1
    assert cli.main(["--no-cache", "export", missing, "--out", str(tmp_path / "o")]) == 2
    assert len(calls) == 1  # --no-cache: not even pointed at a folder
    assert "missing.toml" in capsys.readouterr().err


_REPEAT = """
import json, sys
import jax, jax.numpy as jnp
from asphaltfit._src.runtime.compile_cache import enable_compilation_cache
hits = []
jax.monitoring.register_event_listener(lambda name, **kw: hits.append(name) if name.endswith("cache_hits") else None)
folder = enable_compilation_cache(sys.argv[1], min_compile_seconds=0.0)
f = lambda x: jnp.sin(x) * 3.0 + jnp.cos(x)
a = jax.jit(f)(jnp.arange(8.0))
first = len(hits)
jax.clear_caches()  # as a new process would: nothing compiled in memory
b = jax.jit(f)(jnp.arange(8.0))
print(json.dumps({"folder": str(folder), "first": first, "second": len(hits) - first, "same": bool((a == b).all())}))
"""


def test_a_repeated_program_is_loaded_not_compiled(tmp_path):
    folder = tmp_path / "cache"
    r = subprocess.run([sys.executable, "-c", _REPEAT, str(folder)], capture_output=True, text=True, check=True)
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["folder"] == str(folder) and any(folder.iterdir())
    assert out["first"] == 0 and out["second"] >= 1 and out["same"], out
