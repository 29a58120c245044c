"""asphaltfit benchmarks: accuracy/time trade-offs and peer noise throughput.

Run ``python -m benchmarks.run --out out/bench`` (or ``asphaltfit bench``); ``--quick`` is a smoke run.
Every time is the median of >= 5 runs after one warm-up (``block_until_ready``); every ratio is against a
baseline named in the same table and measured in the same process. Targets are reported, never asserted.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "asphalt.toml"
REPS = 5


# ----------------------------------------------------------------------------------------------- timing
def _block(x):
    return jax.block_until_ready(x)


def timeit(fn, *, reps: int = REPS) -> tuple[float, object]:
    """Median wall seconds of ``reps`` calls of ``fn()`` after one warm-up call; returns (seconds, last output)."""
    out = _block(fn())
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        out = _block(fn())
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


@contextlib.contextmanager
def x64():
    with jax.enable_x64(True):
        yield


def load() -> str:
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} / {b:.2f} / {c:.2f} on {os.cpu_count()} CPUs"


def fmt(v, digits=3):
    if v is None:
        return "—"
    if isinstance(v, str):
        return v
    if v == 0:
        return "0"
    if abs(v) >= 1000 or abs(v) < 1e-3:
        return f"{v:.{digits - 1}e}"
    return f"{v:.{digits}g}"


def table(title: str, header: list[str], rows: list[list]) -> str:
    lines = [
        f"### {title}",
        "",
        f"_{load()}_",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "|".join("---" for _ in header) + "|",
    ]
    lines += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


@dataclasses.dataclass
class Row:
    group: str
    setting: str
    seconds: float
    baseline: str  # the row, in this group, the ratio is against
    error: float | None
    metric: str
    ratio: float | None = None


def _ratios(rows: list[Row]) -> None:
    for r in rows:
        base = next(b for b in rows if b.group == r.group and b.setting == r.baseline)
        r.ratio = r.seconds / base.seconds


# ------------------------------------------------------------------------------------------ accuracy
def _angle_deg(a, b):
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    c = np.sum(a * b, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def bench_height(cfg, quick) -> list[Row]:
    from asphaltfit._src.texture.height import Octave, height_field, height_params, height_spec, normalize_minmax

    rows = []
    spec = cfg.spec

    def field(octs, spec_, n, dtype):
        p = height_params(octs, dtype=dtype)
        f = jax.jit(lambda p: normalize_minmax(height_field(p, spec_, n)))
        return lambda: f(p)

    def f64_ref(octs, spec_, n):
        with x64():
            return np.asarray(field(octs, spec_, n, jnp.float64)())

    # float32 vs float64 at the config size
    n = cfg.size
    ref = f64_ref(cfg.octaves, spec, n)
    t32, h32 = timeit(field(cfg.octaves, spec, n, jnp.float32))
    with x64():
        t64, h64 = timeit(field(cfg.octaves, spec, n, jnp.float64))
    rows.append(
        Row("dtype", "float32 (default)", t32, "float32 (default)", float(np.max(np.abs(h32 - ref))), "max |h-h64|")
    )
    rows.append(
        Row("dtype", "float64", t64, "float32 (default)", float(np.max(np.abs(np.asarray(h64) - ref))), "max |h-h64|")
    )

    # resolution
    for n in (256, 512, 1024) if quick else (256, 512, 1024, 2048):
        t, h = timeit(field(cfg.octaves, spec, n, jnp.float32))
        err = float(np.max(np.abs(np.asarray(h) - f64_ref(cfg.octaves, spec, n))))
        rows.append(
            Row(
                "resolution",
                f"{n}px" + (" (default)" if n == cfg.size else ""),
                t,
                f"{cfg.size}px (default)",
                err,
                "max |h-h64|",
            )
        )

    # number of octaves (2D, non-periodic, frequencies doubling from 1/64) at 512
    for k in (1, 2, 4, 8):
        octs = [Octave("2d", 2.0**j / 64, 0.5**j, offset=(17.0 * j, 3.0 * j)) for j in range(k)]
        sp = height_spec(octs, base_size=512)
        t, h = timeit(field(octs, sp, 512, jnp.float32))
        err = float(np.max(np.abs(np.asarray(h) - f64_ref(octs, sp, 512))))
        rows.append(
            Row(
                "octaves",
                f"{k} octaves" + (" (baseline)" if k == 1 else ""),
                t,
                "1 octaves (baseline)",
                err,
                "max |h-h64|",
            )
        )

    # supersampling an aliasing octave (0.45 cells/px) vs supersample 16
    octs = [Octave("2d", 0.45, 1.0, offset=(3.1, 7.7))]
    n = 256

    def raw(ss, dtype=jnp.float32):
        sp = height_spec(octs, base_size=n, supersample=ss)
        p = height_params(octs, dtype=dtype)
        f = jax.jit(lambda p: height_field(p, sp, n))
        return lambda: f(p)

    with warnings_off():
        ref16 = np.asarray(raw(16)())
        for ss in (1, 2, 4):
            t, h = timeit(raw(ss))
            err = float(np.sqrt(np.mean((np.asarray(h) - ref16) ** 2)))
            rows.append(
                Row(
                    "supersample",
                    f"x{ss}" + (" (default)" if ss == 1 else ""),
                    t,
                    "x1 (default)",
                    err,
                    "rms vs x16 (256px)",
                )
            )

    # noise variant: a 3D z-slice at 1024 (glm / fixed) and periodic (psrd), each vs its float64 self
    from asphaltfit import simplex3

    n = 512 if quick else 1024
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float64) / 32.0
    zz = np.full_like(xx, 0.37)
    for name, kw in (
        ("glm (default)", dict(variant="glm")),
        ("fixed", dict(variant="fixed")),
        ("periodic", dict(period=n // 32)),
    ):
        args32 = [jnp.asarray(a, jnp.float32) for a in (xx, yy, zz)]
        f = jax.jit(lambda x, y, z, kw=kw: simplex3(x, y, z, **kw))
        t, v = timeit(lambda: f(*args32))
        with x64():
            v64 = np.asarray(
                jax.jit(lambda x, y, z, kw=kw: simplex3(x, y, z, **kw))(*(jnp.asarray(a) for a in (xx, yy, zz)))
            )
        rows.append(
            Row(
                "noise variant",
                f"3D {name}",
                t,
                "3D glm (default)",
                float(np.max(np.abs(np.asarray(v) - v64))),
                f"max |n-n64| ({n}px)",
            )
        )
    return rows


def bench_bases(cfg, quick) -> list[Row]:
    """One 512² field of every octave kind (periodic, 16 cells, a warp of 0.3 on the cellular kinds), jitted:
    its value, and value plus gradient with respect to the shape parameters (what ``free = ["shape"]`` pays
    a step), against the 2D simplex value."""
    from asphaltfit._src.noise.registry import BASES
    from asphaltfit._src.texture.height import Octave, height_params, height_spec, noise_basis

    n = 256 if quick else 512
    rows = []
    for kind in BASES:
        o = Octave(
            kind, 16 / n, 1.0, periodic=True, width=0.05, warp=0.3 if kind in ("cracks", "plates", "spots") else 0.0
        )
        spec = height_spec([o], base_size=n)
        p0 = height_params([o])
        value = jax.jit(lambda p, spec=spec: noise_basis(p, spec, n))

        def loss(shape, spec=spec, p0=p0):
            p = p0._replace(jitter=shape[0:1], width=shape[1:2], sharpness=shape[2:3], warp=shape[3:4])
            return jnp.sum(noise_basis(p, spec, n) ** 2)

        grad = jax.jit(jax.value_and_grad(loss))
        shape0 = jnp.concatenate([p0.jitter, p0.width, p0.sharpness, p0.warp])
        t_value, _ = timeit(lambda value=value, p0=p0: value(p0))
        t_grad, _ = timeit(lambda grad=grad, shape0=shape0: grad(shape0))
        rows.append(Row(f"basis @{n}²", f"{kind} value", t_value, "2d value", None, ""))
        rows.append(Row(f"basis @{n}²", f"{kind} value+grad (shape)", t_grad, "2d value", None, ""))
    return rows


def bench_quantiles(cfg, quick) -> list[Row]:
    """The quantile estimators on the config's 512² texture: value and gradient of the W1 distance (what a
    fit step pays per quantile statistic) for the exact sort of every pixel, the sort of every second row
    and column (the fit's estimator until 2026-12-24) and the binned estimate at three bin counts (the
    fit's: ``fit.QUANTILE_BINS``); error: W1 from the exact quantiles of every pixel."""
    from asphaltfit._src.fit.step import QUANTILE_BINS
    from asphaltfit._src.stats import statistics as S
    from asphaltfit._src.texture.pipeline import texture_height

    with warnings_off():
        h = texture_height(cfg, 512)
    rows = []
    for name, values in (("quantiles", lambda x: x), ("slope quantiles", S.slope_magnitude)):
        exact = S.quantiles(values(h))
        target = exact * 0.9 + 0.01  # any other quantiles: the distance a fit differentiates
        estimators = [
            ("exact sort, every pixel", lambda x: S.quantiles(x)),
            ("sort of every 2nd row and column", lambda x: S.quantiles(x[::2, ::2])),
            *(
                (f"{b} bins" + (" (fit)" if b == QUANTILE_BINS else ""), lambda x, b=b: S.quantiles(x, bins=b))
                for b in (4096, QUANTILE_BINS, 65536)
            ),
        ]
        for label, estimate in estimators:
            loss = jax.jit(jax.value_and_grad(lambda x, e=estimate: S.wasserstein1(e(values(x)), target)))
            t, _ = timeit(lambda loss=loss: loss(h))
            error = float(S.wasserstein1(estimate(values(h)), exact))
            group = f"{name} @512²"
            rows.append(Row(group, label, t, "exact sort, every pixel", error, "W1 vs exact (value + grad time)"))
    return rows


@contextlib.contextmanager
def warnings_off():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def bench_normals(cfg, quick) -> list[Row]:
    from asphaltfit._src.config.document import STENCILS
    from asphaltfit._src.texture.height import quantize
    from asphaltfit._src.texture.normals import normal_map
    from asphaltfit._src.texture.pipeline import texture_height

    rows = []
    n = 512
    depth = 20.0
    # smooth analytic surface: a sum of periodic sines; pixel (r, c) is at (x, y) = (c, -r)
    r, c = np.mgrid[0:n, 0:n].astype(np.float64)
    w = 2 * np.pi / n
    terms = [(0.3, 3, 0), (0.2, 2, 5), (0.1, 7, -4)]  # (amplitude, kx, kr)
    h = sum(a * np.sin(w * (kx * c + kr * r)) for a, kx, kr in terms) + 0.5
    dh_dc = sum(a * w * kx * np.cos(w * (kx * c + kr * r)) for a, kx, kr in terms)
    dh_dr = sum(a * w * kr * np.cos(w * (kx * c + kr * r)) for a, kx, kr in terms)
    exact = np.stack([-depth * dh_dc, depth * dh_dr, np.ones_like(h)], -1)  # dh/dy = -dh/dr
    h32 = jnp.asarray(h, jnp.float32)
    for st in STENCILS:
        f = jax.jit(lambda h, st=st: normal_map(h, depth=depth, stencil=st, wrap=True))
        t, nm = timeit(lambda: f(h32))
        rows.append(
            Row(
                "stencil",
                f"{st} f32" + (" (default)" if st == "triangles8" else ""),
                t,
                "triangles8 f32 (default)",
                float(np.mean(_angle_deg(nm, exact))),
                "mean angle° vs analytic",
            )
        )
    with x64():
        h64 = jnp.asarray(h)
        f = jax.jit(lambda h: normal_map(h, depth=depth, stencil="triangles8", wrap=True))
        t, nm = timeit(lambda: f(h64))
        err = float(np.mean(_angle_deg(nm, exact)))
    rows.append(Row("stencil", "triangles8 f64", t, "triangles8 f32 (default)", err, "mean angle° vs analytic"))

    # height bit depth: terracing of 8/16-bit heights in the config's normal map
    with warnings_off():
        hc = texture_height(cfg, n)
    ref = np.asarray(normal_map(hc, depth=cfg.depth, stencil=cfg.stencil, wrap=cfg.wrap))
    for bits in (None, 16, 8):
        if bits is None:
            f = jax.jit(lambda h: normal_map(h, depth=cfg.depth, stencil=cfg.stencil, wrap=cfg.wrap))
        else:
            f = jax.jit(
                lambda h, b=bits: normal_map(quantize(h, bits=b), depth=cfg.depth, stencil=cfg.stencil, wrap=cfg.wrap)
            )
        t, nm = timeit(lambda: f(hc))
        label = "float (default)" if bits is None else f"{bits}-bit"
        rows.append(
            Row(
                "height bits",
                label,
                t,
                "float (default)",
                float(np.mean(_angle_deg(nm, ref))),
                f"mean angle° vs float (depth {cfg.depth:g})",
            )
        )
    return rows


def bench_scene(cfg, quick) -> list[Row]:
    from asphaltfit._src.texture.normals import normal_map
    from asphaltfit._src.texture.pipeline import texture_height
    from asphaltfit._src.texture.scene import default_scene, render

    with warnings_off():
        h = texture_height(cfg, 512)
    nm = normal_map(h, depth=cfg.depth, stencil=cfg.stencil, wrap=cfg.wrap)
    base = default_scene()
    sets = [
        (),
        ("normal_map",),
        ("normal_map", "diffuse"),
        ("normal_map", "diffuse", "specular"),
        ("normal_map", "diffuse", "specular", "mipmap"),
    ]
    names = ["none", "+normal_map", "+diffuse", "+specular", "+mipmap (default, all)"]
    outs, rows = [], []
    for eff, name in zip(sets, names, strict=True):
        sc = dataclasses.replace(base, effects=eff)
        # One call as a user makes it: render() runs its own two programs (the view geometry, then the
        # shading; scene._view_geometry). Wrapped in one more jit they would be inlined into one again.
        t, img = timeit(lambda sc=sc: render(sc, {"normal": nm}))
        outs.append(np.asarray(img))
        rows.append(Row("scene effects", name, t, names[-1], None, f"mean |img-full| ({base.width}x{base.height})"))
    for r, img in zip(rows, outs, strict=True):
        r.error = float(np.mean(np.abs(img - outs[-1])))
    return rows


def _fit_run(cfg, size, steps, ref_stats=None):
    """Runs a fit for ``steps`` steps; returns (compile s, run s, per-step median s, final metrics, fit, state)."""
    from asphaltfit._src.fit.step import make_fit

    with warnings_off():
        fit = make_fit(cfg, size=size, steps=steps, ref_stats=ref_stats)
        t0 = time.perf_counter()
        state = fit.init()
        state, m = fit.step(state)
        _block(m["loss"])
        t1 = time.perf_counter()
        per = []
        for _ in range(steps - 1):
            t = time.perf_counter()
            state, m = fit.step(state)
            if len(per) < 20:
                _block(m["loss"])
                per.append(time.perf_counter() - t)
        _block(m["loss"])
        t2 = time.perf_counter()
    return t1 - t0, t2 - t1, statistics.median(per), {k: float(v) for k, v in m.items()}, fit, state


def _eval_at(cfg, fit, state, size):
    """The fitted config's texture at ``size`` against the reference fingerprint's stats there (weighted sum)."""
    from asphaltfit._src.references.fingerprint import read_fingerprint, stats_at
    from asphaltfit._src.stats.statistics import image_stats, stat_distance
    from asphaltfit._src.texture.pipeline import texture_height

    values = fit.decode(state.params) if state is not None else None
    c = cfg
    if values is not None:
        octs = tuple(dataclasses.replace(o, amplitude=a) for o, a in zip(cfg.octaves, values["amplitude"], strict=True))
        c = dataclasses.replace(cfg, octaves=octs, tone=tuple(values["tone"]) if "tone" in values else cfg.tone)
    total = 0.0
    with warnings_off():
        h = texture_height(c, size)
    for t in cfg.fit.targets:
        ref = stats_at(read_fingerprint(t.reference), size)
        names = tuple(n for n, _ in t.weights)
        ours = image_stats(h, kind=t.kind, which=names)
        for n, w in t.weights:
            total += w * float(stat_distance(n, ours[n], jnp.asarray(ref[n], ours[n].dtype)))
    return total


def bench_fit(cfg, quick):
    rows, notes = [], {}
    default_steps, default_size = cfg.fit.steps, cfg.fit.size
    plan = [(256, s) for s in ((50, 100) if quick else (50, 100, 200, 400))]
    plan += [(512, s) for s in ((default_steps,) if quick else (50, 100, 200, default_steps, 400))]
    runs = {}
    for size, steps in plan:
        comp, run, per, m, fit, state = _fit_run(cfg, size, steps)
        runs[(size, steps)] = (fit, state)
        label = f"{size}px, {steps} steps" + (" (default)" if (size, steps) == (default_size, default_steps) else "")
        rows.append(
            Row(
                "fit steps",
                label,
                run,
                f"{default_size}px, {default_steps} steps (default)",
                m["loss"],
                f"loss at its size (compile {comp:.1f}s)",
            )
        )
        if (size, steps) == (default_size, default_steps):
            notes["step_s"] = per
            forward = jax.jit(fit.loss)  # the loss value alone: the baseline of the step's value and gradient
            notes["forward_s"], _ = timeit(lambda: forward(state.params, state.key))
            notes["fit_run_s"] = run
            notes["fit_total_s"] = comp + run
    # fit at 256 evaluated at 1024 (vs the 512 default fit and the unfitted config, same yardstick)
    t = time.perf_counter()
    base = _eval_at(cfg, None, None, 1024)
    t_base = time.perf_counter() - t
    evals = [("unfitted config @1024", t_base, base)]
    for key in ((256, 100 if quick else 400), (default_size, default_steps)):
        fit, state = runs[key]
        t = time.perf_counter()
        d = _eval_at(cfg, fit, state, 1024)
        evals.append((f"fit {key[0]}px/{key[1]} steps @1024", time.perf_counter() - t, d))
    for name, tt, d in evals:
        rows.append(
            Row(
                "fit → 1024",
                name,
                tt,
                "unfitted config @1024",
                d,
                "weighted stat distance @1024 (one eager eval, incl. compile)",
            )
        )
    return rows, notes


# ----------------------------------------------------------------------------------------------- peers
def _glm_binary(tmp: Path) -> tuple[Path | None, str]:
    src = Path(__file__).with_name("glm_harness.cpp")
    gxx = shutil.which("g++")
    if gxx is None:
        return None, "GLM C++ skipped: no g++"
    if not Path("/usr/include/glm/gtc/noise.hpp").exists():
        return None, "GLM C++ skipped: no GLM headers (/usr/include/glm; Debian libglm-dev)"
    exe = tmp / "glm_harness"
    r = subprocess.run([gxx, "-O3", "-march=native", "-o", str(exe), str(src)], capture_output=True, text=True)
    if r.returncode:
        return None, f"GLM C++ skipped: compile failed: {r.stderr[:200]}"
    return exe, "GLM C++: g++ -O3 -march=native, one thread"


def bench_peers(quick, tmp: Path):
    from asphaltfit import simplex2, simplex3

    freq = 1.0 / 16.0
    sizes = (512, 1024) if quick else (512, 1024, 2048)
    notes = []
    exe, msg = _glm_binary(tmp)
    notes.append(msg)
    try:
        import opensimplex
    except ImportError:
        opensimplex = None
        notes.append("opensimplex skipped: not installed")
    try:
        from pyfastnoiselite.pyfastnoiselite import FastNoiseLite, NoiseType
    except ImportError:
        FastNoiseLite = None
        notes.append("pyfastnoiselite skipped: not installed (pip install pyfastnoiselite)")
    try:
        import glm
    except ImportError:
        glm = None
        notes.append("PyGLM skipped: not installed")
    notes.append(
        "opensimplex (no numba here: pure-Python path) and PyGLM are timed on a sample and extrapolated "
        "linearly in samples (marked *)"
    )

    results = []  # (size, dims, name, seconds_per_field, extrapolated)
    f2 = jax.jit(lambda x, y: simplex2(x, y))
    f3 = jax.jit(lambda x, y, z: simplex3(x, y, z))
    period3 = 64  # lattice units: 1024 px at 1/16 cells per px tile once
    f3p = jax.jit(lambda x, y, z: simplex3(x, y, z, period=(period3, period3, 0)))
    f2p = jax.jit(lambda x, y: simplex2(x, y, period=(period3, period3)))  # the exports' 2D octaves
    for n in sizes:
        xs = np.arange(n, dtype=np.float64) * freq
        yy, xx = np.meshgrid(xs, xs, indexing="ij")
        jx, jy = jnp.asarray(xx, jnp.float32), jnp.asarray(yy, jnp.float32)
        jz = jnp.full_like(jx, 0.37)
        coords2 = np.ascontiguousarray(np.stack([xx.ravel(), yy.ravel()]).astype(np.float32))
        coords3 = np.ascontiguousarray(np.stack([xx.ravel(), yy.ravel(), np.full(n * n, 0.37)]).astype(np.float32))
        samp = 64  # opensimplex sample grid (samp x samp)
        pts = 20000  # PyGLM sample points
        rng = np.random.default_rng(0)
        px = rng.uniform(0, n * freq, pts)
        py = rng.uniform(0, n * freq, pts)
        zs = np.full(1, 0.37)
        contenders = {}
        contenders[(2, "asphaltfit (jit)")] = (lambda: _block(f2(jx, jy)), 1.0)
        contenders[(3, "asphaltfit (jit)")] = (lambda: _block(f3(jx, jy, jz)), 1.0)
        contenders[(2, "asphaltfit periodic (jit)")] = (lambda: _block(f2p(jx, jy)), 1.0)
        contenders[(3, "asphaltfit periodic (jit)")] = (lambda: _block(f3p(jx, jy, jz)), 1.0)
        if FastNoiseLite is not None:
            fnl = FastNoiseLite(seed=1)
            fnl.noise_type = NoiseType.NoiseType_OpenSimplex2
            fnl.frequency = 1.0
            contenders[(2, "pyfastnoiselite gen_from_coords")] = (lambda: fnl.gen_from_coords(coords2), 1.0)
            contenders[(3, "pyfastnoiselite gen_from_coords")] = (lambda: fnl.gen_from_coords(coords3), 1.0)
        if opensimplex is not None:
            opensimplex.seed(1)
            contenders[(2, "opensimplex noise2array*")] = (
                lambda: opensimplex.noise2array(xs[:samp], xs[:samp]),
                n * n / samp**2,
            )
            contenders[(3, "opensimplex noise3array*")] = (
                lambda: opensimplex.noise3array(xs[:samp], xs[:samp], zs),
                n * n / samp**2,
            )
        if glm is not None:
            v2 = [glm.vec2(a, b) for a, b in zip(px, py, strict=True)]
            v3 = [glm.vec3(a, b, 0.37) for a, b in zip(px, py, strict=True)]
            contenders[(2, "PyGLM glm.simplex per call*")] = (lambda: [glm.simplex(v) for v in v2], n * n / pts)
            contenders[(3, "PyGLM glm.simplex per call*")] = (lambda: [glm.simplex(v) for v in v3], n * n / pts)
        if exe is not None:
            for d in (2, 3):

                def cxx(d=d):
                    out = subprocess.run(
                        [str(exe), str(d), str(n), repr(freq), "1"], capture_output=True, text=True, check=True
                    )
                    return float(out.stdout.split()[0])

                contenders[(d, "GLM C++ glm::simplex")] = (cxx, 1.0)
        times = {k: [] for k in contenders}
        for fn, _ in contenders.values():  # warm-up (compiles the jitted ones)
            fn()
        for _ in range(REPS):  # interleaved: each rep runs every contender once
            for k, (fn, _) in contenders.items():
                t = time.perf_counter()
                out = fn()
                dt = time.perf_counter() - t
                times[k].append(out if k[1].startswith("GLM C++") else dt)  # the harness times itself
        for k, (_, scale) in contenders.items():
            results.append((n, k[0], k[1], statistics.median(times[k]) * scale, scale != 1.0))
    return results, notes


# ------------------------------------------------------------------------------------------------- main
def pareto_plot(rows: list[Row], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = []  # the groups with an accuracy to plot (timing-only groups have error None throughout)
    for r in rows:
        if r.group not in groups and r.error is not None:
            groups.append(r.group)
    if not groups:
        return
    fig, axes = plt.subplots(2, (len(groups) + 1) // 2, figsize=(4 * ((len(groups) + 1) // 2), 7.5))
    for ax, g in zip(axes.ravel(), groups, strict=False):
        pts = [r for r in rows if r.group == g and r.error is not None]
        xs = [r.seconds * 1e3 for r in pts]
        ys = [max(r.error, 1e-12) for r in pts]
        ax.scatter(xs, ys)
        order = sorted(range(len(pts)), key=lambda i: (xs[i], ys[i]))
        front, best = [], float("inf")
        for i in order:
            if ys[i] < best:
                front.append(i)
                best = ys[i]
        ax.plot([xs[i] for i in front], [ys[i] for i in front], "r--", lw=1, label="Pareto front")
        for r, x, y in zip(pts, xs, ys, strict=True):
            ax.annotate(r.setting.replace(" (default)", "*"), (x, y), fontsize=6)
        ax.set_xscale("log")
        if all(y > 0 for y in ys) and max(ys) / min(ys) > 10:
            ax.set_yscale("log")
        ax.set_title(g, fontsize=9)
        ax.set_xlabel("time (ms)", fontsize=8)
        ax.set_ylabel(pts[0].metric if pts else "", fontsize=6)
    for ax in axes.ravel()[len(groups) :]:
        ax.axis("off")
    fig.suptitle("asphaltfit accuracy vs time (* = default)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------------ bench.json, compare
SLOWER = 1.2  # --compare flags a row whose time grew by more than this factor


def _row_record(r: Row) -> dict:
    return {
        "group": r.group,
        "setting": r.setting,
        "seconds": r.seconds,
        "baseline": r.baseline,
        "ratio": r.ratio,
        "error": r.error,
        "metric": r.metric,
    }


def _peer_record(p) -> dict:
    n, d, name, sec, extrapolated = p
    return {"group": f"peers {d}D {n}²", "setting": name, "seconds": sec, "extrapolated": bool(extrapolated)}


def _command_record(c) -> dict:
    return {"group": "commands", "setting": f"{c.command} | {c.state}", "seconds": c.wall, "cpu_seconds": c.cpu}


def compare_markdown(old: dict, new: dict, name: str) -> str:
    """Rows present in both runs whose time grew by more than ``SLOWER`` (and the count compared)."""
    before = {(r["group"], r["setting"]): r for r in old.get("rows", [])}
    flagged, compared = [], 0
    for r in new["rows"]:
        o = before.get((r["group"], r["setting"]))
        if o is None or not o.get("seconds") or r.get("seconds") is None:
            continue
        compared += 1
        if r["seconds"] > SLOWER * o["seconds"]:
            flagged.append(
                [r["group"], r["setting"], o["seconds"] * 1e3, r["seconds"] * 1e3, r["seconds"] / o["seconds"]]
            )
    loads = f"load at the end: {fmt(old.get('load_end', [None])[0])} then, {fmt(new['load_end'][0])} now"
    head = f"{len(flagged)} of {compared} rows more than {SLOWER - 1:.0%} slower than {name} ({loads})"
    if not flagged:
        return f"### Compared with {name}\n\n{head}.\n"
    return table(f"Compared with {name}: {head}", ["group", "setting", "then (ms)", "now (ms)", "× then"], flagged)


def issue_table(rows, peers, fit_notes, command_times, export_sizes) -> list[dict]:
    """Every row of issue 15's table, each against a baseline measured in this run."""
    out = []

    def add(what, measured, baseline, ratio, target):
        out.append({"what": what, "measured": measured, "baseline": baseline, "ratio": ratio, "target": target})

    def cmd(prefix, state):
        return next((c for c in command_times if c.command.startswith(prefix) and c.state == state), None)

    targets = {"fit": "≤ 6 s first, ≤ 3 s again", "export": "≤ 1.5 s again", "preview": "≤ 2 s again"}
    for verb, target in targets.items():
        base = cmd(verb, "--no-cache")
        for state in ("first run (empty cache)", "second run (cache warm)"):
            c = cmd(verb, state)
            if c is not None and base is not None:
                add(
                    f"`{c.command}` {state}",
                    f"{c.wall:.1f} s (CPU {c.cpu:.1f} s)",
                    f"--no-cache {base.wall:.1f} s (CPU {base.cpu:.1f} s)",
                    c.wall / base.wall,
                    target,
                )
    if "step_s" in fit_notes:
        add(
            "fit step at 512², value and gradient",
            f"{fit_notes['step_s'] * 1e3:.1f} ms",
            "its forward (value only)" if "forward_s" in fit_notes else "—",
            fit_notes["step_s"] / fit_notes["forward_s"] if "forward_s" in fit_notes else None,
            "≤ 6 ms",
        )

    def peer(d, name, n=1024):
        return next((s for m, dd, nm, s, _ in peers if m == n and dd == d and nm.startswith(name)), None)

    glm2, glm3 = peer(2, "GLM C++"), peer(3, "GLM C++")
    ours2, per3 = peer(2, "asphaltfit (jit)"), peer(3, "asphaltfit periodic")
    if ours2 and glm2:
        add(
            "2D simplex 1024², one call",
            f"{ours2 * 1e3:.2f} ms",
            f"GLM C++ {glm2 * 1e3:.2f} ms",
            glm2 / ours2,
            "≥ 12× (× = GLM time / ours)",
        )
    if per3 and glm3:
        add(
            "periodic 3D noise 1024²",
            f"{per3 * 1e3:.2f} ms",
            f"GLM C++ 3D {glm3 * 1e3:.2f} ms",
            per3 / glm3,
            "≤ 1.5× the time",
        )
    scene = {r.setting: r for r in rows if r.group == "scene effects"}
    if "+diffuse" in scene and "+normal_map" in scene:
        d, n = scene["+diffuse"].seconds, scene["+normal_map"].seconds
        add("road scene 320×240 +diffuse", f"{d * 1e3:.2f} ms", f"+normal_map {n * 1e3:.2f} ms", d / n, "≤ 2 ms")
    big = next((e for e in export_sizes if e["size"] == 16384), None)
    small = next((e for e in export_sizes if e["size"] == 2048), None)
    if big is not None and small is not None:
        add(
            "export 16384²",
            f"{big['seconds']:.0f} s, {big['peak_gib']:.1f} GiB peak",
            f"2048² {small['seconds']:.1f} s",
            big["seconds"] / small["seconds"],
            "≤ 40 s, ≤ 3 GiB (64× the pixels)",
        )
    else:
        add("export 16384²", "not run (--quick)", "—", None, "≤ 40 s, ≤ 3 GiB")
    add("`make test` on 2 cores", "not run by the benchmark (pytest --durations)", "—", None, "≤ 2.5 min")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/bench")
    p.add_argument("--quick", action="store_true", help="fewer sizes and fit steps (under 2 minutes)")
    p.add_argument("--compare", metavar="OLD.json", help="flag every row more than 20%% slower than in OLD.json")
    a = p.parse_args(argv)
    old = None
    if a.compare:
        try:
            old = json.loads(Path(a.compare).read_text())
        except (OSError, ValueError) as e:
            print(f"asphaltfit: error: {a.compare}: cannot read a previous bench.json ({e})", file=sys.stderr)
            return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    from asphaltfit._src.config.document import load_config

    t_start = time.perf_counter()
    cfg = load_config(CONFIG)
    md = [
        f"# asphaltfit benchmarks{' (--quick)' if a.quick else ''}",
        "",
        f"jax {jax.__version__} on {jax.devices()[0].platform}; {load()} at start;"
        f" median of {REPS} runs after a warm-up.",
        "",
    ]

    rows: list[Row] = []
    for part in (bench_height, bench_normals, bench_scene, bench_bases, bench_quantiles):
        rows += part(cfg, a.quick)
        print(f"[bench] {part.__name__} done at {time.perf_counter() - t_start:.0f}s", file=sys.stderr)
    fit_rows, fit_notes = bench_fit(cfg, a.quick)
    rows += fit_rows
    print(f"[bench] bench_fit done at {time.perf_counter() - t_start:.0f}s", file=sys.stderr)
    _ratios(rows)
    md.append(
        table(
            "1. Accuracy / time (ratio = time / the group's named baseline)",
            ["group", "setting", "time (ms)", "× baseline", "baseline", "error", "error metric"],
            [[r.group, r.setting, r.seconds * 1e3, r.ratio, r.baseline, r.error, r.metric] for r in rows],
        )
    )
    md.append(
        "fit-steps rows: time = the loop after the first (compiling) step; compile time in the metric column. "
        "fit → 1024 rows: one eager texture+stats evaluation each.\n"
    )

    with tempfile.TemporaryDirectory() as tmp:
        peers, notes = bench_peers(a.quick, Path(tmp))
    print(f"[bench] bench_peers done at {time.perf_counter() - t_start:.0f}s", file=sys.stderr)
    prow = []
    for n, d, name, sec, _ in peers:
        base = next((s for m, dd, nm, s, _ in peers if m == n and dd == d and nm.startswith("GLM C++")), None)
        prow.append(
            [
                f"{n}²",
                "2D" if d == 2 else "3D z-slice",
                name,
                sec * 1e3,
                n * n / sec / 1e6,
                None if base is None else base / sec,
            ]
        )
    prow.sort(key=lambda r: (r[1], int(r[0][:-1]), -r[4]))
    md.append(
        table(
            "2. Peer throughput (one process, interleaved; × GLM C++ = speed relative to GLM C++)",
            ["size", "field", "implementation", "time (ms)", "Msamples/s", "× GLM C++"],
            prow,
        )
    )
    md += [f"- {x}" for x in notes] + [""]

    from benchmarks import commands as commands_bench

    command_times = commands_bench.measure(steps=20 if a.quick else None)
    print(f"[bench] commands done at {time.perf_counter() - t_start:.0f}s", file=sys.stderr)
    md += [
        "### 3. Commands, first and second run (each in a fresh process)",
        "",
        f"_{load()}_",
        "",
        commands_bench.markdown(command_times),
        "",
    ]

    export_sizes = []
    if not a.quick:  # batch fits over 1, 2 and 4 forced CPU devices, each in its own process
        from benchmarks import batch as batch_bench

        md += ["### 3b. Batch fits over devices", "", batch_bench.run(), ""]
        md.append(
            "Forced CPU devices share the same 2 cores, so they test"
            " the sharded layout, not a speed-up; on several GPUs each device steps its own references."
        )
        md.append("")
        from benchmarks import export as export_bench

        export_sizes = export_bench.measure((2048, 4096, 8192, 16384))
        md += ["### 4. Large exports (tiled)", "", export_bench.markdown(export_sizes), ""]
        from benchmarks import fidelity  # also writes fidelity.md/.json/_02.png/_04.png beside bench.md

        md += [fidelity.run(out, number="5. "), ""]

    def speedup(d, n=1024):
        mine = next((s for m, dd, nm, s, _ in peers if m == n and dd == d and nm.startswith("asphaltfit (jit)")), None)
        base = next((s for m, dd, nm, s, _ in peers if m == n and dd == d and nm.startswith("GLM C++")), None)
        return None if mine is None or base is None else base / mine

    s2, s3 = speedup(2), speedup(3)
    tg = [
        [
            "2D simplex ≥ 8× GLM C++ at 1024²",
            fmt(s2) + "×",
            "met" if s2 and s2 >= 8 else ("n/a" if s2 is None else "NOT met"),
        ],
        [
            "3D slice ≥ 6× GLM C++ at 1024²",
            fmt(s3) + "×",
            "met" if s3 and s3 >= 6 else ("n/a" if s3 is None else "NOT met"),
        ],
    ]
    if "step_s" in fit_notes:
        st = fit_notes["step_s"]
        tg.append(
            [
                "fit step (value+grad, asphalt.toml @512) ≤ 40 ms",
                f"{st * 1e3:.1f} ms",
                "met" if st <= 0.040 else "NOT met",
            ]
        )
        tr, tt = fit_notes["fit_run_s"], fit_notes["fit_total_s"]
        tg.append(
            [
                "default fit (300 steps @512) ≤ 15 s",
                f"{tr:.1f} s loop, {tt:.1f} s with compile",
                ("met" if tt <= 15 else "met without compile only" if tr <= 15 else "NOT met"),
            ]
        )
    md.append(table("Targets (reported, not asserted)", ["target", "measured", "status"], tg))
    summary = issue_table(rows, peers, fit_notes, command_times, export_sizes)
    md.append(
        table(
            "Issue 15: the totals a user feels (× = time / the named baseline, same run)",
            ["what", "measured", "baseline", "×", "target"],
            [[r["what"], r["measured"], r["baseline"], r["ratio"], r["target"]] for r in summary],
        )
    )
    md.append(f"total benchmark time {time.perf_counter() - t_start:.0f} s; {load()} at end.\n")
    record = {
        "format": "asphaltfit-bench",
        "version": 1,
        "quick": a.quick,
        "jax": jax.__version__,
        "platform": jax.devices()[0].platform,
        "load_end": os.getloadavg(),
        "rows": [_row_record(r) for r in rows]
        + [_peer_record(p) for p in peers]
        + [_command_record(c) for c in command_times]
        + [
            {"group": "export", "setting": f"{e['size']}²", "seconds": e["seconds"], "peak_gib": e["peak_gib"]}
            for e in export_sizes
        ],
        "issue15": summary,
    }
    if old is not None:
        md.append(compare_markdown(old, record, a.compare))
    (out / "bench.json").write_text(json.dumps(record, indent=1) + "\n")

    text = "\n".join(md)
    print(text)
    (out / "bench.md").write_text(text)
    pareto_plot([r for r in rows], out / "pareto.png")
    print(f"wrote {out / 'bench.md'}, {out / 'bench.json'} and {out / 'pareto.png'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
