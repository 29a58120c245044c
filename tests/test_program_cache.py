"""Whole compiled programs kept on disk (program_cache.py): a second process loads them without tracing,
gets the jitted function's bits, and recompiles whatever the key says changed or a damaged file."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import inspect
import json
import subprocess
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from asphaltfit._src.runtime import program_cache
from asphaltfit._src.stats import statistics as stats
from asphaltfit._src.texture.normals import normal_map

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "asphalt.toml"


def _pipeline(config, dtype: str, size: int, depth: float) -> str:
    """The digest of the bytes of ``config``'s height at ``size`` pixels (the noise and its finish, one
    program each) and of its normals in ``dtype`` at ``depth``: run by the child through its kept
    programs, and here through the plain jitted functions (the oracle)."""
    from asphaltfit._src.config.document import load_config
    from asphaltfit._src.texture.pipeline import texture_height

    with warnings.catch_warnings():  # asphalt.toml's finest octaves alias at 40-48 px
        warnings.simplefilter("ignore", UserWarning)
        h = texture_height(load_config(config), size)
    n = np.asarray(normal_map(h.astype(dtype), depth=depth, stencil="triangles8", wrap=True))
    return hashlib.sha256(np.asarray(h).tobytes() + n.tobytes()).hexdigest()


# A child process: ``_pipeline`` of argv[6] at argv[3] pixels, dtype argv[2], depth argv[4], through the
# programs kept in argv[1] (JAX's compilation cache in argv[5] too, where given); prints the digest, the
# cache's counters and how many times the wrapped functions were traced (JAX's own trace events).
_CHILD = (
    """
import hashlib, json, sys, warnings
import jax, numpy as np
from asphaltfit._src.runtime import program_cache
from asphaltfit._src.runtime.compile_cache import enable_compilation_cache
from asphaltfit._src.texture.normals import normal_map
folder, dtype, size, depth, jax_cache, config = sys.argv[1:7]
if jax_cache != "-":
    enable_compilation_cache(jax_cache, min_compile_seconds=0.0)
traced = []
jax.monitoring.register_event_duration_secs_listener(
    lambda name, d, **kw: traced.append(kw.get("fun_name")) if name.endswith("jaxpr_trace_duration") else None)
"""
    + inspect.getsource(_pipeline)
    + """
with program_cache.using(None if folder == "-" else folder):
    digest = _pipeline(config, dtype, int(size), float(depth))
wrapped = ("_noise_window", "_finished_height", "_normal_map")
print(json.dumps({"digest": digest, "traced": sum(traced.count(w) for w in wrapped), **program_cache.stats}))
"""
)


def _child(folder, dtype="float32", size=48, depth=3.0, jax_cache=None) -> dict:
    args = [str(folder), dtype, str(size), str(depth), str(jax_cache or "-"), str(CONFIG)]
    r = subprocess.run([sys.executable, "-c", _CHILD, *args], capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


@functools.cache
def _digest(dtype="float32", size=48, depth=3.0) -> str:
    """The child's computation here, through the plain jitted functions (no kept programs): the oracle."""
    return _pipeline(CONFIG, dtype, size, depth)


def test_a_second_process_loads_the_programs_untraced_with_the_traced_values_it_is_given(tmp_path):
    folder = tmp_path / "programs"
    first = _child(folder)
    assert first["misses"] == 3 and first["hits"] == 0 and first["traced"] >= 3, first
    assert len(list(folder.glob("*.program"))) == 3
    second = _child(folder)
    assert second["hits"] == 3 and second["misses"] == 0 and second["traced"] == 0, second
    assert first["digest"] == second["digest"] == _digest()  # the plain jitted functions' bytes
    # depth is traced (a number, not a static argument): the same programs with another value
    deeper = _child(folder, depth=7.0)
    assert deeper["hits"] == 3 and deeper["misses"] == 0 and deeper["traced"] == 0, deeper
    assert deeper["digest"] == _digest(depth=7.0) != _digest()


def _lookup(table, x):
    """A small program with a gather, kept by the cheap child below: as the noise program did, it loses
    its fused kernels' code when JAX's cache loaded it ("Function bitcast_multiply_fusion not found" when
    kept so and run)."""
    i = jnp.clip((x * table.shape[0]).astype(jnp.int32), 0, table.shape[0] - 1)
    return table[i] * x


def _lookup_run(fn, size: int) -> str:
    """The digest of the bytes of ``fn`` (``_lookup``, kept by the cache or jitted) on a 256-entry table and
    (size, size) values: run by the cheap child and here (the oracle)."""
    table = jnp.asarray(np.random.default_rng(0).random(256), jnp.float32)
    x = jnp.asarray(np.random.default_rng(1).random((size, size)), jnp.float32)
    return hashlib.sha256(np.asarray(fn(table, x)).tobytes()).hexdigest()


# A cheap child (no config, one small program): ``_lookup_run`` of ``_lookup`` through the programs kept
# in argv[1], JAX's compilation cache in argv[2] where not "-"; argv[4] "broken" keeps programs as they
# come from JAX's cache (``_compiling_afresh`` a no-op: the failure it guards against, on purpose).
_LOOKUP_CHILD = (
    """
import contextlib, hashlib, json, sys
import jax, jax.numpy as jnp, numpy as np
from asphaltfit._src.runtime import program_cache
from asphaltfit._src.runtime.compile_cache import enable_compilation_cache
folder, jax_cache, size, mode = sys.argv[1:5]
if jax_cache != "-":
    enable_compilation_cache(jax_cache, min_compile_seconds=0.0)
if mode == "broken":
    program_cache._compiling_afresh = contextlib.nullcontext
"""
    + inspect.getsource(_lookup)
    + inspect.getsource(_lookup_run)
    + """
with program_cache.using(None if folder == "-" else folder):
    digest = _lookup_run(program_cache.program(_lookup), int(size))
print(json.dumps({"digest": digest, **program_cache.stats}))
"""
)


def _lookup_child(folder, jax_cache=None, size=64, mode="-") -> dict:
    args = [str(folder), str(jax_cache or "-"), str(size), mode]
    r = subprocess.run([sys.executable, "-c", _LOOKUP_CHILD, *args], capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


@functools.cache
def _lookup_digest(size=64) -> str:
    """The cheap child's computation here, through ``jax.jit``: its oracle."""
    return _lookup_run(jax.jit(_lookup), size)


def test_programs_that_jax_loaded_from_its_own_cache_are_kept_whole(tmp_path):
    """Kept from an executable that JAX's compilation cache had loaded, a program fails when run (the
    noise program: "Function wrapped_gather not found"): a program to keep is compiled afresh."""
    folder, jax_cache = tmp_path / "programs", tmp_path / "jax"
    plain = _lookup_child("-", jax_cache)  # fills JAX's cache only
    assert any(jax_cache.iterdir()) and plain["misses"] == 0 and plain["digest"] == _lookup_digest()
    kept = _lookup_child(folder, jax_cache)
    assert kept["misses"] == 1 and kept["digest"] == plain["digest"], kept
    loaded = _lookup_child(folder, jax_cache)
    assert loaded["hits"] == 1 and loaded["bad"] == 0 and loaded["digest"] == plain["digest"], loaded


def test_a_kept_program_that_fails_to_run_is_removed_and_the_call_still_answers(tmp_path):
    """The failure the fresh compile avoids, made on purpose: kept as JAX's cache loaded it, the program
    loads but fails when run. The next command's call must still give the right bytes, through jax.jit,
    and remove the file."""
    folder, jax_cache = tmp_path / "programs", tmp_path / "jax"
    _lookup_child("-", jax_cache)
    assert _lookup_child(folder, jax_cache, mode="broken")["misses"] == 1
    assert len(list(folder.glob("*.program"))) == 1
    after = _lookup_child(folder, jax_cache)
    if after["bad"] == 0:
        pytest.skip("XLA now serializes an executable loaded from JAX's cache whole: no kept program fails")
    assert after["bad"] == 1 and after["digest"] == _lookup_digest(), after
    assert not any(folder.glob("*.program"))  # the failing one removed
    again = _lookup_child(folder, jax_cache)  # compiled afresh and kept whole
    assert again["misses"] == 1 and again["bad"] == 0 and again["digest"] == _lookup_digest(), again
    assert _lookup_child(folder, jax_cache)["hits"] == 1


def test_a_damaged_file_is_compiled_again_and_another_shape_is_another_program(tmp_path):
    folder = tmp_path / "programs"
    _lookup_child(folder)
    (path,) = folder.glob("*.program")
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x40
    path.write_bytes(bytes(data))
    again = _lookup_child(folder)
    assert again["bad"] == 1 and again["misses"] == 1 and again["digest"] == _lookup_digest(), again
    path.write_bytes(path.read_bytes()[:100])  # truncated
    assert _lookup_child(folder)["bad"] == 1
    assert _lookup_child(folder)["hits"] == 1  # rewritten whole
    other = _lookup_child(folder, size=48)
    assert other["misses"] == 1 and other["hits"] == 0 and other["digest"] == _lookup_digest(48), other
    assert len(list(folder.glob("*.program"))) == 2


def test_off_by_default_and_traced_calls_pass_through(tmp_path):
    h = jnp.asarray(np.random.default_rng(1).random((16, 16)), jnp.float32)
    assert program_cache.enabled() is None
    before = dict(program_cache.stats)
    normal_map(h, depth=2.0)
    with program_cache.using(tmp_path / "p") as folder:
        assert program_cache.enabled() == folder
        # inside a jit and under grad the wrapped function is traced as a part of the outer program
        grad = jax.grad(lambda h: jnp.sum(normal_map(h, depth=2.0)[..., 0] ** 2))(h)
        assert np.isfinite(np.asarray(grad)).all() and np.abs(np.asarray(grad)).max() > 0
    assert program_cache.enabled() is None
    assert program_cache.stats == before
    assert not any((tmp_path / "p").iterdir())


def test_a_key_covers_the_call_and_refuses_unstable_or_user_code(tmp_path, monkeypatch):
    def key(fixed, *args):
        return program_cache._key("m.f", fixed, args, {})

    x = np.zeros((3, 2), np.float32)
    base = key({"n": 2}, x)
    assert base == key({"n": 2}, np.ones((3, 2), np.float32))  # values are not in the key
    assert len({base, key({"n": 3}, x), key({"n": 2}, x.T), key({"n": 2}, x.astype(np.int32))}) == 4
    assert key({"n": 2}, 1.0) != key({"n": 2}, np.float32(1.0))  # a weak-typed Python number
    assert key({"n": 2}, (x, x)) != key({"n": 2}, [x, x])  # the tree structure
    assert key({"f": lambda: 0}, x) is None  # a repr with an address is no stable value
    assert key({"names": frozenset({"a", "b"})}, x) is None  # nor one whose order is the hash seed's
    # a statistic replaced at run time is code the key cannot see: its programs are not kept
    assert stats._builtin(("quantiles", "level_histogram"))
    monkeypatch.setitem(stats.STATISTICS, "quantiles", dataclasses.replace(stats.STATISTICS["quantiles"]))
    assert not stats._builtin(("quantiles", "level_histogram"))


def test_the_key_covers_the_package_source(tmp_path, monkeypatch):
    x = np.zeros(3, np.float32)
    base = program_cache._key("m.f", {}, (x,), {})
    package = tmp_path / "asphaltfit"
    package.mkdir()
    (package / "a.py").write_text("x = 1\n")
    monkeypatch.setattr(program_cache, "_PACKAGE", package)
    program_cache._environment.cache_clear()
    try:
        one = program_cache._key("m.f", {}, (x,), {})
        (package / "a.py").write_text("x = 2\n")
        program_cache._environment.cache_clear()
        two = program_cache._key("m.f", {}, (x,), {})
    finally:
        monkeypatch.undo()
        program_cache._environment.cache_clear()
    assert len({base, one, two}) == 3


@pytest.mark.parametrize("verb", ["export", "preview"])
def test_a_repeated_command_writes_the_same_files(tmp_path, verb):
    """The command line keeps programs beside the compilation cache; a warm run's outputs are the cold
    run's, byte for byte."""
    from pathlib import Path

    config = Path(__file__).resolve().parents[1] / "configs" / "asphalt.toml"
    env = {**__import__("os").environ, "ASPHALTFIT_CACHE_DIR": str(tmp_path / "cache")}
    outs = []
    for run in range(2):
        out = tmp_path / f"out{run}"
        target = out / "p.png" if verb == "preview" else out
        out.mkdir()
        args = [verb, str(config), "--out", str(target), "--quiet"]
        if verb == "export":
            args += ["--size", "64"]
        else:
            args += ["--size", "32"]
        subprocess.run([sys.executable, "-m", "asphaltfit", *args], check=True, env=env, capture_output=True)
        outs.append({p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()})
    assert any((tmp_path / "cache" / "programs").glob("*.program"))
    assert outs[0].keys() == outs[1].keys() and len(outs[0]) >= 1
    for name in outs[0]:
        assert outs[0][name] == outs[1][name], name


def test_the_key_follows_jax_settings_made_for_a_block():
    x = np.zeros(3, np.float32)
    plain = program_cache._key("m.f", {}, (x,), {})
    with jax.numpy_rank_promotion("warn"):  # conftest sets "raise" for the whole run
        assert program_cache._key("m.f", {}, (x,), {}) != plain
    assert program_cache._key("m.f", {}, (x,), {}) == plain


# A child: exact quantiles (a sort, which XLA CPU cannot serialize) of a fixed image, programs in argv[1].
_SORTING_CHILD = """
import json, sys
import numpy as np
from asphaltfit._src.runtime import program_cache
from asphaltfit._src.stats.statistics import image_stats
image = np.random.default_rng(2).random((32, 32)).astype(np.float32)
with program_cache.using(sys.argv[1]):
    q = np.asarray(image_stats(image, kind="height", which=("quantiles",))["quantiles"])
print(json.dumps({"q": q.tolist(), **program_cache.stats}))
"""


def test_a_sorting_program_is_kept_and_loaded(tmp_path):
    """XLA CPU refuses to serialize a sort of an executable it loaded from JAX's cache ("`LessThan` is
    not serializable"); compiled afresh, the quantiles' sort is kept and loads."""
    folder = tmp_path / "programs"

    def child():
        r = subprocess.run([sys.executable, "-c", _SORTING_CHILD, str(folder)], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout.strip().splitlines()[-1])

    first = child()
    assert first["misses"] == 1 and [p.suffix for p in folder.iterdir()] == [".program"], first
    second = child()
    assert second["hits"] == 1 and second["misses"] == 0, second
    image = np.random.default_rng(2).random((32, 32)).astype(np.float32)
    probs = (np.arange(stats.QUANTILE_COUNT) + 0.5) / stats.QUANTILE_COUNT
    exact = np.quantile(image.astype(np.float64), probs, method="hazen")
    np.testing.assert_allclose(first["q"], exact, rtol=0, atol=1e-6)
    assert first["q"] == second["q"]


# A child: a program that XLA refuses to serialize (``serialize`` replaced by one that raises), in argv[1].
_REFUSED_CHILD = """
import json, sys
import jax, jax.numpy as jnp, numpy as np
from jax.experimental import serialize_executable
from asphaltfit._src.runtime import program_cache
refused = []
def refuse(compiled):
    refused.append(1)
    raise jax.errors.JaxRuntimeError("UNIMPLEMENTED: `LessThan` is not serializable.")
serialize_executable.serialize = refuse
def doubled(x, *, times):
    return x * times
f = program_cache.program(doubled, static_argnames=("times",))
with program_cache.using(sys.argv[1]):
    y = np.asarray(f(jnp.arange(5.0), times=3))
print(json.dumps({"y": y.tolist(), "refused": len(refused), **program_cache.stats}))
"""


def test_a_program_that_cannot_be_serialized_is_marked_and_left_to_jit(tmp_path):
    def child():
        r = subprocess.run([sys.executable, "-c", _REFUSED_CHILD, str(tmp_path)], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout.strip().splitlines()[-1])

    first = child()
    assert first["refused"] == 1 and first["misses"] == 1 and first["y"] == [0.0, 3.0, 6.0, 9.0, 12.0], first
    assert [p.suffix for p in tmp_path.iterdir()] == [".unkept"]
    second = child()  # through jax.jit: not compiled afresh and refused again
    assert second["refused"] == 0 and second["uncached"] == 1 and second["misses"] == 0, second
    assert second["y"] == first["y"]


def _doubled(x, *, times: int):
    return x * times


def test_a_program_this_process_compiled_already_is_not_kept(tmp_path):
    """``lower().compile()`` of a program jax.jit compiled already in this process returns that
    executable, which may be one loaded from JAX's cache: it is used, and not written."""
    x = jnp.arange(4.0)
    wrapped = program_cache.program(_doubled, static_argnames=("times",))
    wrapped(x, times=5)  # not kept: compiled by jax.jit
    before = dict(program_cache.stats)
    with program_cache.using(tmp_path) as folder:
        np.testing.assert_array_equal(wrapped(x, times=5), np.arange(4.0) * 5)
        assert not any(folder.iterdir())
        assert program_cache.stats["uncached"] == before["uncached"] + 1
        np.testing.assert_array_equal(wrapped(x, times=7), np.arange(4.0) * 7)  # new: compiled and kept
        assert [p.suffix for p in folder.iterdir()] == [".program"]
