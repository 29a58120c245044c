"""Reproducible FFTs (xla_flags.py): the flag is added to XLA_FLAGS without overriding a user's setting, and
with it the same FFT program gives the same bits in every run, also beside a busy process."""

import os
import subprocess
import sys

from asphaltfit._src.runtime.xla_flags import REPRODUCIBLE_FLAG, make_reproducible, reproducible_xla_flags


def test_the_flag_is_appended_once_and_a_users_setting_kept():
    assert reproducible_xla_flags("") == REPRODUCIBLE_FLAG
    assert reproducible_xla_flags("--xla_dump_to=/tmp/d") == f"--xla_dump_to=/tmp/d {REPRODUCIBLE_FLAG}"
    assert reproducible_xla_flags(REPRODUCIBLE_FLAG) == REPRODUCIBLE_FLAG
    theirs = "--xla_cpu_multi_thread_eigen=true --xla_dump_to=/tmp/d"
    assert reproducible_xla_flags(theirs) == theirs
    env = {"XLA_FLAGS": "--xla_dump_to=/tmp/d"}
    make_reproducible(env)
    make_reproducible(env)
    assert env["XLA_FLAGS"] == f"--xla_dump_to=/tmp/d {REPRODUCIBLE_FLAG}"


_REPEAT = """
import jax, jax.numpy as jnp, numpy as np
x = jnp.asarray(np.random.default_rng(0).random((512, 512)), jnp.float32)
grad = jax.jit(jax.grad(lambda x: jnp.sum(jnp.abs(jnp.fft.rfft2(x - jnp.mean(x))) ** 2)))
first = np.asarray(grad(x))
print(sum(not np.array_equal(np.asarray(grad(x)), first) for _ in range(200)))
"""


def test_an_fft_gradient_gives_the_same_bits_every_run_beside_a_busy_process():
    """Without the flag, 296 of 300 such runs differed from the first in their last bits (2026-12-24): the
    FFT's result depends on how many of XLA's threads are free when it starts."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    make_reproducible(env)
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        r = subprocess.run([sys.executable, "-c", _REPEAT], capture_output=True, text=True, env=env, timeout=120)
    finally:
        busy.kill()
        busy.wait()
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "0", f"{r.stdout.strip()} of 200 runs differed"
