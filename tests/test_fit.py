"""The fit: compiles once, recovers known coefficients, survives degenerate starts, resumes after a kill."""

import contextlib
import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import finite
from jaxpr_tools import equations

from asphaltfit._src.config import document as config_lib
from asphaltfit._src.fit.fit_loop import run_fit
from asphaltfit._src.fit.step import make_fit
from asphaltfit._src.stats.statistics import image_stats
from asphaltfit._src.texture.pipeline import texture_height

ROOT = Path(__file__).resolve().parents[1]
SIZE = 128

DOC = {
    "texture": {"size": SIZE},
    "octaves": [
        {"kind": "3d", "frequency": 1 / 32, "amplitude": 1.0, "z": 0.37, "periodic": True},
        {"kind": "2d", "frequency": 1 / 64, "amplitude": 0.5, "periodic": True},
        {"kind": "2d", "frequency": 1 / 16, "amplitude": 0.3, "periodic": True},
        {"kind": "2d", "frequency": 1 / 8, "amplitude": 0.15, "periodic": True},
    ],
    "fit": {"steps": 150, "size": SIZE, "learning_rate": 0.1, "free": ["amplitudes"], "checkpoint_seconds": 0.2},
}
NAMES = ("band_power_db", "quantiles", "slope_quantiles")


def _cfg(doc=None, **fit):
    d = dataclasses.replace  # noqa: F841
    doc = {k: (dict(v) if isinstance(v, dict) else list(v)) for k, v in (doc or DOC).items()}
    doc["fit"] = {**doc["fit"], **fit}
    return config_lib.parse_config(doc, path=ROOT / "tests" / "inline.toml")


def _stats_of(cfg):
    h = texture_height(cfg, SIZE)
    return {k: np.asarray(v) for k, v in image_stats(h, kind="height", which=NAMES).items()}


def _target():
    return config_lib.Target("<known>", "height", tuple((n, 1.0 if n == "band_power_db" else 20.0) for n in NAMES))


def _with_target(cfg):
    return dataclasses.replace(cfg, fit=dataclasses.replace(cfg.fit, targets=(_target(),)))


@pytest.fixture(scope="module")
def known_fit():
    """The fit of DOC's structure from amplitudes (0.4, 1.0, 0.1, 0.5) toward DOC's own statistics. Fits are
    pure (``init`` / ``step`` over an explicit state), so tests share one and its compiled step."""
    start_doc = dict(DOC)
    start_doc["octaves"] = [dict(o, amplitude=a) for o, a in zip(DOC["octaves"], (0.4, 1.0, 0.1, 0.5), strict=True)]
    return make_fit(_with_target(_cfg(start_doc)), ref_stats=[_stats_of(_cfg())])


def test_step_compiles_once(known_fit):
    fit = known_fit
    state = fit.init()
    for _ in range(5):
        state, m = fit.step(state)
    assert fit.step._cache_size() == 1
    assert int(state.step) == 5 and bool(m["finite"])
    # no host callback (the quantiles sort inside XLA): JAX's persistent cache refuses programs with one,
    # and the fit step is the program a repeated command most needs to load rather than compile
    hlo = fit.step.lower(fit.init()).as_text()
    assert "callback" not in hlo


def test_fit_loss_sorts_nothing_its_quantiles_come_from_bins():
    """The loss estimates its quantile statistics from a histogram of every pixel
    (stats.image_stats(quantile_bins=...)), at any size: the step's jaxpr has no sort, and one bin count
    per quantile statistic, a scatter-add into QUANTILE_BINS segments, or one for every
    QUANTILE_VALUES_PER_BIN pixels where that is fewer. Read off the jaxpr, not timed."""
    from asphaltfit._src.fit.step import QUANTILE_BINS, QUANTILE_VALUES_PER_BIN, quantile_bins

    assert quantile_bins(1024 * 1024) == QUANTILE_BINS and quantile_bins(7) == 1
    for size in (64, 256):
        bins = size * size // QUANTILE_VALUES_PER_BIN
        cfg = _with_target(_cfg())
        shapes = {"band_power_db": int(np.log2(size)), "quantiles": 64, "slope_quantiles": 64}
        zeros = {n: np.zeros(k) for n, k in shapes.items()}
        fit = make_fit(cfg, size=size, ref_stats=[zeros])
        eqs = list(equations(fit.step_refs, fit.init(), fit.refs))
        assert not [e for e in eqs if e.primitive.name == "sort"], size
        counts = [
            e
            for e in eqs
            if e.primitive.name == "scatter-add"
            and e.outvars[0].aval.shape == (bins,)
            and e.outvars[0].aval.dtype == jnp.int32
        ]
        assert len(counts) == 2, (size, len(counts))  # quantiles and slope_quantiles


def test_decode_of_the_start_gives_back_the_configs_values():
    """``decode`` (one jitted program, read back on the host) of the start's free parameters returns the
    config's own amplitudes, frequencies, z and tone curve, read from the config in float64."""
    x = np.linspace(0.0, 1.0, 17)
    curve = 0.1 + 0.8 * (0.5 * x + 0.5 * x**2)  # every secant at least half the mean: the fit's floor keeps it
    doc = {**DOC, "tone": {"curve": [float(v) for v in curve]}}
    doc["octaves"] = [dict(o, z=0.37 + 0.1 * k) for k, o in enumerate(DOC["octaves"])]
    cfg = _with_target(_cfg(doc, free=["amplitudes", "tone", "z"]))
    fit = make_fit(cfg, ref_stats=[_stats_of(_cfg())])
    values = fit.decode(fit.init().params)
    np.testing.assert_allclose(values["amplitude"], [o["amplitude"] for o in DOC["octaves"]], rtol=1e-6)
    np.testing.assert_allclose(values["frequency"], [o["frequency"] for o in DOC["octaves"]], rtol=1e-7)
    np.testing.assert_allclose(values["z"], [o["z"] for o in doc["octaves"]], rtol=1e-7)
    np.testing.assert_allclose(values["tone"], curve, atol=2e-6)
    assert all(isinstance(v, float) for k in ("amplitude", "frequency", "z", "tone") for v in values[k])


def test_recovers_known_coefficients(known_fit):
    fit = known_fit
    state = fit.init()
    state, m0 = fit.step(state)
    for _ in range(250):
        state, m = fit.step(state)
    assert float(m["loss"]) < 0.1 * float(m0["loss"])
    assert float(m["height.band_power_db"]) < 0.5
    amps = np.asarray(fit.decode(state.params)["amplitude"])
    true = np.asarray([o["amplitude"] for o in DOC["octaves"]])
    # amplitudes are identifiable up to the common factor the min/max normalization removes
    np.testing.assert_allclose(amps / amps.sum(), true / true.sum(), atol=0.05)


@pytest.mark.parametrize("amps", [(0.0, 0.0, 0.0, 0.0), (1e8, 1.0, 1.0, 1.0), (1e-30, 1e-30, 1e-30, 1e-30)])
def test_degenerate_starts_stay_finite(amps):
    doc = dict(DOC)
    doc["octaves"] = [dict(o, amplitude=a) for o, a in zip(DOC["octaves"], amps, strict=True)]
    cfg = _with_target(_cfg(doc, free=["amplitudes", "tone"]))
    with pytest.warns(UserWarning, match="zero") if max(amps) == 0 else contextlib.nullcontext():
        fit = make_fit(cfg, ref_stats=[_stats_of(_cfg())])
    state = fit.init()
    for _ in range(20):
        state, m = fit.step(state)
        assert bool(m["finite"])
    assert all(np.isfinite(v).all() for v in jax.tree_util.tree_leaves(state.params))


def test_constant_reference_and_huge_learning_rate_give_no_nan():
    cfg = _with_target(_cfg(learning_rate=10.0, free=["amplitudes", "tone"]))
    const = {k: np.zeros_like(v) for k, v in _stats_of(cfg).items()}
    const["band_power_db"] = np.full_like(const["band_power_db"], -120.0)
    const["quantiles"] = np.full_like(const["quantiles"], 0.5)
    fit = make_fit(cfg, ref_stats=[const])
    state = fit.init()
    for _ in range(30):
        state, m = fit.step(state)
        assert np.isfinite(float(m["loss"]))


def test_random_realizations_differ_per_step_but_compile_once():
    cfg = _with_target(_cfg(realization="random"))
    fit = make_fit(cfg, ref_stats=[_stats_of(cfg)])
    state = fit.init()
    k0, k1 = jax.random.split(state.key)
    a = np.asarray(fit.texture(state.params, k0))
    b = np.asarray(fit.texture(state.params, k1))
    assert np.abs(a - b).mean() > 0.01
    for _ in range(3):
        state, _ = fit.step(state)
    assert fit.step._cache_size() == 1


def test_several_realizations_are_each_compared_once_per_cycle():
    """With R fixed realizations every R consecutive steps compare each once: the loss of one unchanged
    state then takes R distinct values, the same R in every cycle. The step picks the realization from
    the step count alone (a resumed fit draws what the uninterrupted one did), with one compiled step;
    ``fit.loss``, which draws inside the program, sees the same realizations."""
    count = 3
    cfg = _with_target(_cfg(realization="several", realizations=count))
    fit = make_fit(cfg, ref_stats=[_stats_of(cfg)])
    state = fit.init()
    losses = [float(fit.step(state._replace(step=jnp.int32(s)))[1]["loss"]) for s in range(2 * count)]
    first, second = np.sort(losses[:count]), np.sort(losses[count:])
    assert np.diff(first).min() > 1e-3 * first.max(), first  # three realizations, three losses
    np.testing.assert_array_equal(first, second)
    assert fit.step._cache_size() == 1
    for seed in range(3):  # another program (no gradient), so float32 sums round differently: ~3e-5
        value, _ = fit.loss(state.params, jax.random.PRNGKey(seed))
        assert np.abs(first - float(value)).min() <= 1e-4 * first.max(), (float(value), first)


@pytest.mark.slow
def test_steps_follow_optax_schedule_and_share_one_program_across_rates_and_lengths():
    """The step takes the scheduled learning rate as an argument: its steps are optax's own
    (clip, Adam, cosine schedule in one optax chain, on the loss's gradient), and fits that differ only
    in the rate or the number of steps lower to the same program, so one compile (or cache entry)
    serves them all."""
    import optax

    start = dict(DOC, octaves=[dict(o, amplitude=a) for o, a in zip(DOC["octaves"], (0.4, 1.0, 0.1, 0.5), strict=True)])
    ref = [_stats_of(_cfg())]  # away from the optimum: Adam's steps there do not amplify float32 rounding
    fit = make_fit(_with_target(_cfg(start, steps=7, learning_rate=0.05, schedule="cosine")), ref_stats=ref)
    state = fit.init()
    tx = optax.chain(optax.clip_by_global_norm(10.0), optax.adam(optax.cosine_decay_schedule(0.05, 7, alpha=0.05)))
    params, opt = state.params, tx.init(state.params)
    key = state.key
    for _ in range(9):  # past the schedule's end: the last rate holds
        state, _ = fit.step(state)
        key, sub = jax.random.split(key)
        grads = jax.grad(lambda p, k=sub: fit.loss(p, k)[0])(params)
        updates, opt = tx.update(grads, opt, params)
        params = optax.apply_updates(params, updates)
    for name in params:
        np.testing.assert_allclose(np.asarray(state.params[name]), np.asarray(params[name]), rtol=2e-5, atol=1e-6)
    other = make_fit(_with_target(_cfg(start, steps=300, learning_rate=0.3, schedule="cosine")), ref_stats=ref)
    assert other.step.lower(other.init()).as_text() == fit.step.lower(fit.init()).as_text()


@pytest.mark.parametrize("schedule", ["constant", "cosine", "warmup_cosine"])
def test_learning_rates_are_optaxs_schedule_at_every_step(schedule):
    """The rate table (numpy) equals optax's schedule, evaluated by optax in float64, at every step of
    fits of several lengths (and a step past the end takes the last)."""
    import optax

    from asphaltfit._src.fit.step import _learning_rates

    for steps, lr in ((1, 0.1), (2, 0.3), (7, 0.05), (19, 1.0), (300, 0.1)):
        fc = dataclasses.replace(_cfg().fit, schedule=schedule, learning_rate=lr)
        if schedule == "cosine":
            want = optax.cosine_decay_schedule(lr, max(steps, 1), alpha=0.05)
        elif schedule == "warmup_cosine":
            want = optax.warmup_cosine_decay_schedule(0.0, lr, max(1, steps // 10), max(steps, 2), end_value=lr * 0.05)
        else:
            want = optax.constant_schedule(lr)
        got = _learning_rates(fc, steps)
        assert got.shape == (steps + 1,) and got.dtype == np.float64
        with jax.enable_x64(True):
            expected = np.asarray([float(want(s)) for s in range(steps + 1)])
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-15, err_msg=f"{schedule} {steps} {lr}")


def test_realization_order_is_a_shuffle_per_cycle():
    from asphaltfit._src.fit.step import realization_order

    orders = {seed: realization_order(seed, 5, 28) for seed in range(4)}
    for seed, order in orders.items():
        assert order.shape == (30,) and order.dtype == np.int32  # whole cycles, at least the fit's steps
        cycles = order.reshape(6, 5)
        assert all(sorted(c) == list(range(5)) for c in cycles.tolist()), cycles  # each once a cycle
        assert len({tuple(c) for c in cycles.tolist()}) > 1  # in an order drawn per cycle
        np.testing.assert_array_equal(realization_order(seed, 5, 28), order)  # a function of its inputs
        np.testing.assert_array_equal(realization_order(seed, 5, 300)[:30], order)  # and not of the length
    assert len({tuple(o) for o in orders.values()}) == 4  # and per seed


def test_a_traced_step_takes_the_same_realization_and_rate():
    """``jax.jit(fit.step)`` (the step count unknown to the host) steps as ``fit.step`` does."""
    cfg = _with_target(_cfg(realization="several", realizations=3, steps=5))
    fit = make_fit(cfg, ref_stats=[_stats_of(cfg)])
    a = b = fit.init()
    traced = jax.jit(fit.step)
    for _ in range(4):
        (a, ma), (b, mb) = fit.step(a), traced(b)
        assert abs(float(ma["loss"]) - float(mb["loss"])) <= 1e-5 * abs(float(ma["loss"])), (ma["loss"], mb["loss"])
    for name in a.params:
        np.testing.assert_allclose(np.asarray(a.params[name]), np.asarray(b.params[name]), rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_float32_and_float64_fits_agree():
    # Short, gentle runs follow the same trajectory to float32 rounding. Long runs with a decaying
    # learning rate settle at the same optimum (with a constant rate Adam keeps oscillating around it by
    # ~0.1 dB step to step in either precision, which says nothing about precision).
    ref = _stats_of(_cfg())
    start_doc = dict(DOC)
    start_doc["octaves"] = [dict(o, amplitude=a) for o, a in zip(DOC["octaves"], (0.4, 1.0, 0.1, 0.5), strict=True)]
    out = {}
    for name, dtype in (("f32", np.float32), ("f64", np.float64)):
        for lr, steps in ((0.01, 10), (0.1, 150)):
            with jax.enable_x64(name == "f64"):
                sched = "constant" if steps < 50 else "cosine"
                cfg = _with_target(_cfg(start_doc, learning_rate=lr, schedule=sched))
                fit = make_fit(cfg, ref_stats=[ref], dtype=dtype, steps=steps)
                state = fit.init()
                for _ in range(steps):
                    state, m = fit.step(state)
                out[name, lr] = (np.asarray(fit.decode(state.params)["amplitude"]), {k: float(v) for k, v in m.items()})
    np.testing.assert_allclose(out["f32", 0.01][0], out["f64", 0.01][0], rtol=1e-3)
    np.testing.assert_allclose(out["f32", 0.1][0], out["f64", 0.1][0], atol=5e-3)
    m32, m64 = out["f32", 0.1][1], out["f64", 0.1][1]
    assert m32["height.band_power_db"] < 0.05 and m64["height.band_power_db"] < 0.05  # dB
    assert abs(m32["height.quantiles"] - m64["height.quantiles"]) < 1e-3


def _write_cfg(tmp_path, steps):
    ref = tmp_path / "ref.json"
    from asphaltfit._src.references.fingerprint import write_fingerprint

    stats = {k: [float(x) for x in v] for k, v in _stats_of(_cfg()).items()}
    fp = {
        "format": "asphaltfit-fingerprint",
        "version": 1,
        "kind": "height",
        "source": "synthetic",
        "licence": "CC0 1.0",
        "author": "test",
        "material": "synthetic",
        "image_size": [SIZE, SIZE],
        "window": False,
        "stats": {str(SIZE): stats},
    }
    write_fingerprint(ref, fp)
    doc = dict(DOC)
    doc["octaves"] = [dict(o, amplitude=a) for o, a in zip(DOC["octaves"], (0.4, 1.0, 0.1, 0.5), strict=True)]
    doc["fit"] = dict(
        DOC["fit"],
        steps=steps,
        targets=[{"reference": "ref.json", "kind": "height", "weights": {"band_power_db": 1.0, "quantiles": 20.0}}],
    )
    path = tmp_path / "cfg.toml"
    path.write_text(config_lib.dump_config(doc))
    return path


def test_run_fit_writes_outputs_and_resume_continues(tmp_path):
    path = _write_cfg(tmp_path, 40)
    cfg = config_lib.load_config(path)
    straight = run_fit(cfg, tmp_path / "a", progress=False)
    assert straight.steps == 40
    for f in ("fitted.toml", "history.csv", "checkpoint.npz"):
        assert (tmp_path / "a" / f).exists()
    lines = (tmp_path / "a" / "history.csv").read_text().splitlines()
    assert lines[0].startswith("step,loss,height.band_power_db,height.quantiles,seconds") and len(lines) == 41
    # fitted.toml is a complete config that loads and reproduces the result
    fitted = config_lib.load_config(tmp_path / "a" / "fitted.toml")
    assert [o.amplitude for o in fitted.octaves] == pytest.approx(
        straight.fitted and [o["amplitude"] for o in straight.fitted["octaves"]]
    )
    assert fitted.fit.targets[0].reference == str((tmp_path / "ref.json").resolve())
    # 20 steps, then resume to 40: the same parameters as 40 straight steps
    half = run_fit(cfg, tmp_path / "b", steps=20, progress=False)
    assert half.steps == 20
    resumed = run_fit(cfg, tmp_path / "b", steps=40, resume=True, progress=False)
    assert resumed.steps == 40 and len(resumed.history) == 40
    a = [o["amplitude"] for o in straight.fitted["octaves"]]
    b = [o["amplitude"] for o in resumed.fitted["octaves"]]
    np.testing.assert_allclose(a, b, rtol=1e-5)


def test_sigint_stops_cleanly_and_resume_finishes(tmp_path):
    path = _write_cfg(tmp_path, 100000)
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "asphaltfit._src.cli.main", "fit", str(path), "--out", str(out), "--no-export"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "checkpoint.npz").exists():
        time.sleep(0.2)
    assert (out / "checkpoint.npz").exists(), proc.stderr.read() if proc.poll() is not None else "no checkpoint"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "--resume" in err
    done = len((out / "history.csv").read_text().splitlines()) - 1
    assert done >= 1 and (out / "fitted.toml").exists()
    cfg = config_lib.load_config(path)
    res = run_fit(cfg, out, steps=done + 5, resume=True, progress=False)
    assert res.steps == done + 5 and len(res.history) == done + 5


# ------------------------------------------------------ degenerate starts (from the hard-case catalogue)
FIT_SIZE = 32
FIT_DOC = {
    "texture": {"size": FIT_SIZE},
    "octaves": [
        {"kind": "3d", "frequency": 4 / FIT_SIZE, "amplitude": 1.0, "z": 0.37, "periodic": True},
        {"kind": "2d", "frequency": 2 / FIT_SIZE, "amplitude": 0.5, "periodic": True},
        {"kind": "2d", "frequency": 8 / FIT_SIZE, "amplitude": 0.3, "periodic": True},
    ],
    "fit": {"steps": 20, "size": FIT_SIZE, "learning_rate": 0.1, "free": ["amplitudes"]},
}
FIT_NAMES = ("band_power_db", "quantiles", "slope_quantiles", "pyramid_skew", "pyramid_kurt")


def _fit_cfg(amps, **fit):
    doc = {k: (dict(v) if isinstance(v, dict) else [dict(o) for o in v]) for k, v in FIT_DOC.items()}
    doc["octaves"] = [dict(o, amplitude=a) for o, a in zip(doc["octaves"], amps, strict=True)]
    doc["fit"] = {**doc["fit"], **fit}
    cfg = config_lib.parse_config(doc, path=ROOT / "tests" / "hard_cases.toml")
    target = config_lib.Target("<synthetic>", "height", tuple((n, 1.0) for n in FIT_NAMES))
    return dataclasses.replace(cfg, fit=dataclasses.replace(cfg.fit, targets=(target,)))


def _synthetic_ref():
    rng = np.random.default_rng(3)
    img = jnp.asarray(rng.random((FIT_SIZE, FIT_SIZE)), jnp.float32)
    return {k: np.asarray(v) for k, v in image_stats(img, kind="height", which=FIT_NAMES).items()}


@pytest.mark.slow
@pytest.mark.parametrize(
    ("amps", "free", "lr"),
    [
        pytest.param((0.0, 0.0, 0.0), ("amplitudes",), 10.0, id="zero_amplitudes-lr10"),
        pytest.param((0.0, 0.0, 0.0), ("amplitudes", "tone", "z"), 0.1, id="zero_amplitudes-all_free"),
        pytest.param((1e30, 1e30, 1e30), ("amplitudes", "tone", "z"), 10.0, id="huge_amplitudes-lr10"),
        pytest.param((1e30, 1.0, 1e-30), ("amplitudes", "tone", "z"), 10.0, id="amplitudes_1e30_to_1e-30-lr10"),
        pytest.param((1e30, 1.0, 1e-30), ("amplitudes",), 0.1, id="amplitudes_1e30_to_1e-30"),
    ],
)
def test_fit_degenerate_starts_no_nan_in_any_step(amps, free, lr):
    cfg = _fit_cfg(amps, free=list(free), learning_rate=lr)
    ctx = pytest.warns(UserWarning, match="zero") if max(amps) == 0 else contextlib.nullcontext()
    with ctx:
        fit = make_fit(cfg, ref_stats=[_synthetic_ref()])
    state = fit.init()
    for _ in range(8):
        state, m = fit.step(state)
        assert finite(state.params) and finite(state.opt_state)
        # a non-finite step is not taken; when it is taken, every metric is finite
        if bool(m["finite"]):
            assert all(np.isfinite(np.asarray(m[n])) for n in fit.names) and np.isfinite(float(m["loss"]))
    assert int(state.step) >= 1  # at least one step was taken
    assert finite(fit.texture(state.params, state.key))
    assert all(np.isfinite(v).all() for v in fit.decode(state.params).values() if isinstance(v, list))


def test_fit_non_finite_step_is_not_taken():
    """A NaN reference makes every loss NaN: no step is taken and the parameters stay where they were."""
    cfg = _fit_cfg((1.0, 0.5, 0.3), learning_rate=10.0)
    ref = {k: np.full_like(v, np.nan) for k, v in _synthetic_ref().items()}
    fit = make_fit(cfg, ref_stats=[ref])
    state0 = fit.init()
    state, m = fit.step(state0)
    assert not bool(m["finite"]) and int(state.step) == 0
    for a, b in zip(jax.tree_util.tree_leaves(state.params), jax.tree_util.tree_leaves(state0.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.slow
def test_fit_float64_degenerate_start_finite():
    with jax.enable_x64():
        cfg = _fit_cfg((1e30, 1.0, 1e-30), learning_rate=10.0, free=["amplitudes", "tone"])
        fit = make_fit(cfg, ref_stats=[_synthetic_ref()], dtype=jnp.float64)
        state = fit.init()
        for _ in range(5):
            state, m = fit.step(state)
            assert bool(m["finite"]) and finite(state.params)
        assert all(np.asarray(v).dtype == np.float64 for v in jax.tree_util.tree_leaves(state.params))


SHAPE_DOC = {
    "texture": {"size": 64},
    "octaves": [
        {"kind": "2d", "frequency": 1 / 16, "amplitude": 0.3, "periodic": True},
        {"kind": "cracks", "frequency": 1 / 16, "amplitude": 1.0, "width": 0.15, "periodic": True},
    ],
    "fit": {"steps": 60, "size": 64, "learning_rate": 0.15, "free": ["shape"]},
}


def test_freed_shape_parameters_move_toward_the_truth_and_decode_into_a_valid_config():
    truth = _cfg(SHAPE_DOC)
    names = ("band_power_db", "quantiles")
    ref = {k: np.asarray(v) for k, v in image_stats(texture_height(truth, 64), kind="height", which=names).items()}
    start_doc = dict(SHAPE_DOC, octaves=[SHAPE_DOC["octaves"][0], dict(SHAPE_DOC["octaves"][1], width=0.05)])
    target = config_lib.Target("<known>", "height", (("band_power_db", 1.0), ("quantiles", 20.0)))
    start = _cfg(start_doc)
    start = dataclasses.replace(start, fit=dataclasses.replace(start.fit, targets=(target,)))
    fit = make_fit(start, ref_stats=[ref])
    state = fit.init()
    state, m0 = fit.step(state)
    for _ in range(59):
        state, m = fit.step(state)
    assert bool(m["finite"]) and float(m["loss"]) < 0.3 * float(m0["loss"])
    values = fit.decode(state.params)
    assert abs(values["width"][1] - 0.15) < 0.4 * abs(0.05 - 0.15), values["width"]  # most of the gap closed
    assert values["warp"] == [0.0, 0.0]  # unwarped octaves stay unwarped
    from asphaltfit._src.fit.fit_loop import fitted_document

    doc = fitted_document(start, values, ROOT / "tests")
    again = config_lib.parse_config(doc, path=ROOT / "tests" / "inline.toml")  # the fitted shape is in range
    assert again.octaves[1].width == pytest.approx(values["width"][1], abs=1e-7)


def test_shape_free_without_shape_parameters_is_refused():
    from asphaltfit._src.core.errors import UserError

    cfg = _with_target(_cfg(free=["amplitudes", "shape"]))
    with pytest.raises(UserError, match="no octave has shape parameters"):
        make_fit(cfg, ref_stats=[{}])  # refused before any statistic is needed
