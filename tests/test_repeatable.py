"""repeatable.repeatable_reductions: XLA's YNNPACK reduce fusions off, only where jaxlib knows the flag."""

import os
import subprocess
import sys
import textwrap

import pytest

from asphaltfit._src import repeatable
from asphaltfit._src.repeatable import repeatable_reductions

FLAG = "--xla_cpu_experimental_ynn_fusion_type=-LIBRARY_FUSION_TYPE_REDUCE"

# The compiled program of a large sum: with YNN's reduce fusions on, XLA CPU makes it a "ynn_fusion".
_CHILD = textwrap.dedent(
    """
    import sys
    from asphaltfit._src.repeatable import repeatable_reductions
    added = repeatable_reductions() if sys.argv[1] == "off" else None
    import jax, jax.numpy as jnp
    text = jax.jit(lambda x: jnp.sum(x * x)).lower(jnp.ones((512, 512))).compile().as_text()
    print(added, "ynn_fusion" in text, float(jax.jit(jnp.sum)(jnp.ones((512, 512)))))
    """
)


def _child(mode: str) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", _CHILD, mode], capture_output=True, text=True, check=True, env=env)
    return out.stdout.split()


def test_the_flag_turns_the_reduce_fusions_off_and_xla_accepts_it():
    """A process that calls it first compiles a sum without a YNN fusion (and runs: XLA aborts on a flag it
    does not know); a process that does not, with one."""
    if not repeatable._jaxlib_knows(b"xla_cpu_experimental_ynn_fusion_type", b"LIBRARY_FUSION_TYPE_REDUCE"):
        pytest.skip("this jaxlib has no YNN fusion flag")
    default_added, default_ynn, total = _child("default")
    if default_ynn != "True":
        pytest.skip("this jaxlib does not make the sum a YNN fusion")
    added, ynn, total_off = _child("off")
    assert added == "True" and ynn == "False"
    assert float(total_off) == float(total) == 512.0 * 512.0


def test_keeps_flags_and_a_users_own_choice(monkeypatch):
    monkeypatch.setattr(repeatable, "_jaxlib_knows", lambda *names: True)
    env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    assert repeatable_reductions(env)
    assert env["XLA_FLAGS"] == f"--xla_force_host_platform_device_count=2 {FLAG}"
    assert not repeatable_reductions(env)  # already there: not added twice
    assert env["XLA_FLAGS"].count("ynn_fusion_type") == 1
    own = {"XLA_FLAGS": "--xla_cpu_experimental_ynn_fusion_type=-LIBRARY_FUSION_TYPE_DOT"}
    assert not repeatable_reductions(own) and own["XLA_FLAGS"].endswith("TYPE_DOT")
    empty = {}
    assert repeatable_reductions(empty) and empty["XLA_FLAGS"] == FLAG


def test_nothing_is_added_where_jaxlib_does_not_know_the_flag(monkeypatch):
    monkeypatch.setattr(repeatable, "_jaxlib_knows", lambda *names: False)
    env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    assert not repeatable_reductions(env) and env == {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}


def test_jaxlib_knows_finds_only_strings_its_binary_holds():
    assert not repeatable._jaxlib_knows(b"asphaltfit: no such XLA flag \x00\x01")
