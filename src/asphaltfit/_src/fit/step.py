"""The differentiable fit: tune octave coefficients until the texture's statistics match a reference.

The fit is a pure ``init`` / ``step`` pair over an explicit :class:`FitState`::

    fit = make_fit(config)
    state = fit.init()
    for _ in range(100):
        state, metrics = fit.step(state)      # jitted once; never recompiles
    fitted = fit.decode(state.params)         # plain Python values for a config

(``fit_loop.run_fit`` is that loop with checkpoints, history, signals and the fitted config.)

Parametrization (all unconstrained, so any optimizer step is valid):

* amplitudes ``a = A0 * softmax(theta)``: positive, and the fixed total ``A0`` (the start's sum) removes
  the one direction the min/max-normalized texture cannot see (a common scale), so amplitudes stay
  identifiable and bounded. For that same reason the compiled step uses ``softmax(theta)`` (total 1)
  and only ``decode`` multiplies by ``A0``: the texture is the same, a start of 1e30 or 1e-30 never
  reaches float32 arithmetic, and fits whose starts differ only in amplitudes share one program;
* frequencies ``f = exp(phi)`` (non-periodic octaves only: a periodic octave's period is static);
* z slices as they are; normal-map depth ``exp(psi)``; the tone curve by softmax logits (``tone.py``);
* shape parameters (``free = [.., "shape"]``), each a scaled sigmoid inside its config range
  (:data:`SHAPE_BOUNDS`): ``jitter = sigmoid(u)``, ``width = sigmoid(u)`` cells,
  ``sharpness = 64 sigmoid(u)``, ``warp = 4 sigmoid(u)`` cells (octaves with ``warp = 0`` stay unwarped:
  whether an octave is warped is static). They move the noise, so it is evaluated every step. The
  cellular fields are differentiated exactly as they are exported (no relaxation): F1 and F2 are minima
  of smooth distances, so they are piecewise smooth and their gradient exists away from the cell
  boundaries (measure zero; finite on them, ``tests/test_cellular.py``). Through the crack width, the
  ridge sharpness and the warp the gradient is smooth; a plate's value is piecewise constant in its
  jitter (no gradient there: only the crack edges move it).
* photo targets (``photo.py``): light elevation ``(pi / 2) sigmoid(epsilon)`` (inside (0, 90) degrees),
  azimuth as it is (radians; decoded modulo 360 degrees); ambient, diffuse, specular strength and
  shininess each ``exp`` of a free number (shininess clipped to [1, 1e4]); the albedo ramp per channel
  as ``K + 1`` softmax logits whose cumulative sums are ``K`` non-decreasing knots in (0, 1)
  (``tone.curve_from_logits`` without a slope floor). "albedo" and "diffuse" are not freed together
  (a brighter albedo under a dimmer light is the same photo). When the config has no ramp, the fit
  starts from the histogram match of each channel: knot ``i`` is the photo's channel quantile at the
  start height's CDF at ``i / (K - 1)``, less a flat road's highlight, divided by its shading.

Only what the loss needs is computed: the images come from ``texture.target_images`` for the target
kinds present (a fit with height targets never builds the normal map or the render); a fit whose free
parameters do not move the noise (amplitudes, tone, depth) with a fixed noise realization evaluates the
noise once (the basis), and with new offsets every step evaluates it forward only, without
differentiating it.

The reference is resampled to the fitting resolution by area averaging (``images.resample``) or, for a
fingerprint, taken at that size (``references.reference_stats``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from asphaltfit._src.config import document as config_lib
from asphaltfit._src.core.errors import UserError
from asphaltfit._src.core.numerics import host_array
from asphaltfit._src.io import inputs
from asphaltfit._src.noise.registry import BASES, basis
from asphaltfit._src.references.reference import fingerprint_kind, reference_stats
from asphaltfit._src.stats.statistics import DEFAULT_STATS, image_stats, stat_distance
from asphaltfit._src.texture import tone
from asphaltfit._src.texture.height import HeightParams, check_aliasing, combine_jit, height_params, noise_basis
from asphaltfit._src.texture.photo import PhotoParams, photo_params
from asphaltfit._src.texture.pipeline import TextureParams, target_images, texture_spec

__all__ = ["FitState", "Fit", "make_fit", "fit_targets", "TONE_KNOTS", "QUANTILE_BINS", "quantile_bins"]

TONE_KNOTS = 17
#: Weight of the tone curve's roughness (``tone.roughness``) in every loss that frees the tone.
TONE_SMOOTHNESS = 1.0
#: Freed shape parameters: name -> upper end of its range (the config's), the lower end 0 (open).
SHAPE_BOUNDS = {"jitter": 1.0, "width": 1.0, "sharpness": 64.0, "warp": 4.0}
#: The loss estimates its quantile statistics from a histogram of every pixel, not a sort
#: (``stats.image_stats(quantile_bins=...)``; its error is in the stats module docstring): in
#: QUANTILE_BINS bins, or fewer on images of under QUANTILE_VALUES_PER_BIN x QUANTILE_BINS pixels, so that
#: a bin holds that many pixels on average (``quantile_bins``).
QUANTILE_BINS = 16384
QUANTILE_VALUES_PER_BIN = 16
_NONPERIODIC_OFFSET_RANGE = 256.0  # random offsets for GLM octaves: keeps float32 coordinates < 300


def quantile_bins(pixels: int) -> int:
    """The bins of the loss's quantile estimate for an image of ``pixels`` pixels: QUANTILE_BINS, or one
    for every QUANTILE_VALUES_PER_BIN pixels where that is fewer.

    With bins finer than the pixels (most holding none or one), the estimate of a quantile moves by a
    bin's whole width as a pixel crosses a bin edge, and its gradient moves to another pixel: rounding
    (a vmapped program's, another thread split's) then sends a fit down another path. The same 15-step
    fit of a 64 px texture, batched over devices and alone (tests/test_batch.py), ended 1.7e-3 apart in
    its log-amplitudes with 16384 bins, 4e-6 apart with 256 (16 pixels a bin), and 6e-7 apart with the
    exact sort."""
    return int(min(QUANTILE_BINS, max(pixels // QUANTILE_VALUES_PER_BIN, 1)))


class FitState(NamedTuple):
    """Everything the loop carries; a pytree."""

    params: dict  # {name: float array}: unconstrained free parameters (module docstring)
    opt_state: Any  # optax state of ``params``
    step: jax.Array  # () int32, steps taken
    key: jax.Array  # (2,) uint32 PRNG key for random noise realizations


@dataclasses.dataclass(frozen=True)
class Fit:
    """A built fit: pure functions closed over the static problem."""

    init: Callable[[], FitState]
    step: Callable[[FitState], tuple[FitState, dict]]
    decode: Callable[[dict], dict]
    loss: Callable[[dict, jax.Array], tuple[jax.Array, dict]]
    texture: Callable[[dict, jax.Array], jax.Array]  # the [0, 1] height the targets see
    names: tuple[str, ...]  # metric names, "kind.statistic"
    size: int
    step_refs: Callable[[FitState, Any], tuple[FitState, dict]]  # step with the references as an argument
    refs: tuple  # per target, {statistic: array}: the references ``step`` closes over
    targets: tuple  # the config_lib.Target of each reference, after defaults and --reference
    images: Callable[[dict], dict] | None = None  # {kind: image} the targets compare, config's noise realization


def fit_targets(
    cfg: config_lib.Config, reference: str | None = None, *, kind: str | None = None
) -> list[config_lib.Target]:
    """The config's targets with ``reference`` (if given) replacing the first one's and default weights filled.

    The reference's kind: ``kind`` when given, else a fingerprint's own, else the first target's; with no
    [[fit.targets]] a reference becomes a target of that kind (height by default).
    """
    fc = cfg.fit
    targets = list(fc.targets)
    if reference is not None:
        if not targets:
            targets = [config_lib.Target(str(inputs.resolve(reference)), kind or "height", ())]
        kind = kind or fingerprint_kind(reference, targets[0].kind)
        weights = targets[0].weights if kind == targets[0].kind else ()  # another kind: its default weights
        targets[0] = config_lib.Target(str(inputs.resolve(reference)), kind, weights)
    if not targets:
        raise UserError(cfg.path, "fit: no [[fit.targets]] and no --reference: nothing to compare with")
    return [
        t if t.weights else dataclasses.replace(t, weights=tuple((n, 1.0) for n in DEFAULT_STATS[t.kind]))
        for t in targets
    ]


#: Target kind -> what it is called and the shipped config that fits it (``configs/`` of the repository);
#: ``asphaltfit fit --reference R`` without a config fits this one.
KIND_CONFIGS: dict[str, tuple[str, str]] = {
    "height": ("height map", "native.toml"),
    "normal": ("normal map", "asphalt.toml"),
    "photo": ("photo", "photo.toml"),
}
_CONFIGS = Path(__file__).resolve().parents[4] / "configs"  # beside src/ in a checkout


def default_config(kind: str) -> Path:
    """The shipped config that fits a reference of ``kind`` (:data:`KIND_CONFIGS`), in the checkout's
    ``configs/``.

    Raises:
      UserError: no such file (an installed wheel has no ``configs/``): give a config.
    """
    what, name = KIND_CONFIGS[kind]
    path = _CONFIGS / name
    if not path.is_file():
        raise UserError(
            "fit", f"no CONFIG given, and the shipped {name} (for a {what}) is not at {_CONFIGS}: give a config"
        )
    return path


def _shipped_config(name: str) -> str:
    """A shipped config's path as typed from the current folder (``configs/NAME`` where there is none)."""
    path = _CONFIGS / name
    if not path.is_file():
        return f"configs/{name}"
    try:
        return str(path.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _check_kind(cfg: config_lib.Config, targets: list[config_lib.Target]) -> None:
    """A config that frees photo parameters (or the normal depth) for a reference that has none: say what
    the reference is, what the config fits, and which config fits it instead (one line, exit 2)."""
    free = set(cfg.fit.free)
    kinds = {t.kind for t in targets}
    photo_free = [n for n in cfg.fit.free if n in config_lib.PHOTO_FREE] if "photo" not in kinds else []
    depth = ["depth"] if "depth" in free and not kinds & {"normal", "photo"} else []
    if not photo_free and not depth:
        return
    first = targets[0]
    what, config = KIND_CONFIGS[first.kind]
    fits = "photos" if photo_free else "normal maps or photos"
    raise UserError(
        cfg.path,
        f"fit.free frees {', '.join(photo_free + depth)}, which a {what} cannot move, and the reference"
        f" {Path(first.reference).name} is a {what}: this config fits {fits}; for a {what} try"
        f" {_shipped_config(config)}"
        + (" (or --kind photo, if the reference is a photo)" if first.kind != "photo" else ""),
    )


def _check_free(cfg: config_lib.Config, targets: list[config_lib.Target]) -> None:
    """Free parameters that this fit cannot move (some depend on the targets, known only with --reference)."""
    _check_kind(cfg, targets)
    free = set(cfg.fit.free)
    if "frequencies" in free and all(cfg.spec.periodic):
        raise UserError(
            cfg.path, "fit.free: 'frequencies' but every octave is periodic (periods are whole cells, fixed)"
        )
    shaped = [o for o in cfg.octaves if basis(o.kind).shaped or o.warp > 0]
    if "shape" in free and not shaped:
        kinds = ", ".join(k for k, b in BASES.items() if b.shaped)
        raise UserError(
            cfg.path, f"fit.free: 'shape', but no octave has shape parameters (an octave of kind {kinds}, or a warp)"
        )
    if "depth" in free and not any(t.kind in ("normal", "photo") for t in targets):
        raise UserError(cfg.path, "fit.free: 'depth' only matters for normal or photo targets")
    photo_free = sorted(free & set(config_lib.PHOTO_FREE))
    if photo_free and not any(t.kind == "photo" for t in targets):
        raise UserError(cfg.path, f"fit.free: {photo_free} only matter for photo targets")
    if {"albedo", "diffuse"} <= free:
        raise UserError(
            cfg.path, "fit.free: 'albedo' and 'diffuse' are confounded (light strength vs albedo scale): fix one"
        )
    if any(t.kind == "photo" for t in targets) and not free & {"albedo", "diffuse", "ambient"}:
        warnings.warn(
            f"{cfg.path}: a photo target, but fit.free has none of albedo, diffuse or ambient, so the"
            " render's colour and brightness cannot move toward the photo's; configs/photo.toml frees them",
            stacklevel=3,
        )


def _optimizer(fc: config_lib.FitConfig) -> optax.GradientTransformation:
    """The config's optimizer at a learning rate of 1: each of these updates is linear in the rate, so
    the step multiplies by the scheduled rate (``_learning_rates``), which it takes as an argument. The
    rate and the step count are then data, not constants of the program: fits that differ only in them
    share one compiled step (and its cache entry)."""
    make = {"adam": optax.adam, "adamw": optax.adamw, "sgd": optax.sgd, "lamb": optax.lamb}[fc.optimizer]
    return optax.chain(optax.clip_by_global_norm(10.0), make(1.0))


def _learning_rates(fc: config_lib.FitConfig, steps: int) -> np.ndarray:
    """The scheduled learning rate at steps 0 .. ``steps`` (float64; later steps take the last).

    optax's ``cosine_decay_schedule(lr, max(steps, 1), alpha=0.05)`` and ``warmup_cosine_decay_schedule(0,
    lr, max(1, steps // 10), max(steps, 2), end_value=0.05 lr)``, written out in numpy: evaluated
    through optax, each of their jnp operations compiled a small program of its own (7 a fit, about 0.2
    s of every command, again for every step count). ``tests/test_fit.py`` compares them with optax's
    at every step.
    """
    lr, t = fc.learning_rate, np.arange(steps + 1, dtype=np.float64)

    def cosine(peak, count, decay_steps, alpha):  # optax.cosine_decay_schedule
        count = np.minimum(count, decay_steps)
        return peak * ((1 - alpha) * 0.5 * (1 + np.cos(np.pi * count / decay_steps)) + alpha)

    if fc.schedule == "cosine":
        return cosine(lr, t, max(steps, 1), 0.05)
    if fc.schedule == "warmup_cosine":  # optax.join_schedules of a linear warm-up from 0 and a cosine
        warmup, decay = max(1, steps // 10), max(steps, 2)
        ramp = lr * np.clip(t, 0, warmup) / warmup
        return np.where(t < warmup, ramp, cosine(lr, t - warmup, decay - warmup, 0.05))
    return np.full(steps + 1, lr)


def _resample_curve(curve, knots: int) -> np.ndarray:
    c = np.asarray(curve, np.float64)
    return np.interp(np.linspace(0, 1, knots), np.linspace(0, 1, len(c)), c)


@dataclasses.dataclass(frozen=True)
class _Parametrization:
    """Free parameters <-> the pipeline's ``TextureParams`` (module docstring)."""

    cfg: config_lib.Config
    free: frozenset
    dtype: Any
    random_realization: bool

    def start(self, tone_start=None, albedo_start=None) -> dict[str, jax.Array]:
        """The free parameters at the config's values (``tone_start``, ``albedo_start``: knots for a config
        without a curve or ramp)."""
        cfg, free = self.cfg, self.free
        amps0 = self.amplitudes0
        params: dict[str, np.ndarray] = {"log_amp": np.log(np.maximum(amps0, amps0.max() * 1e-12) / amps0.sum())}
        if "tone" in free:
            if cfg.tone:
                curve = _resample_curve(cfg.tone, TONE_KNOTS)
            else:
                curve = np.linspace(0, 1, TONE_KNOTS) if tone_start is None else tone_start
            params["tone"] = tone.logits_from_curve(curve)
        if "frequencies" in free:
            params["log_freq"] = np.log([o.frequency for o in cfg.octaves])
        if "z" in free:
            params["z"] = np.asarray([o.z for o in cfg.octaves], np.float64)
        if "depth" in free:
            params["log_depth"] = np.asarray(math.log(max(cfg.depth, 1e-6)))
        if "shape" in free:
            for name, top in SHAPE_BOUNDS.items():
                v = np.clip([getattr(o, name) / top for o in cfg.octaves], 1e-3, 1 - 1e-3)
                params[f"shape_{name}"] = np.log(v / (1 - v))
        ph = cfg.photo
        if "light_direction" in free:
            e = min(max(ph.elevation_deg / 90.0, 1e-4), 1 - 1e-4)
            params["elevation"] = np.asarray(math.log(e / (1 - e)))
            params["azimuth"] = np.asarray(math.radians(ph.azimuth_deg))
        for name in ("ambient", "diffuse", "specular", "shininess"):
            if name in free:
                params[f"log_{name}"] = np.asarray(math.log(max(getattr(ph, name), 1e-4)))
        if "albedo" in free:
            ramp = np.asarray(ph.ramp if albedo_start is None else albedo_start, np.float64).reshape(-1, 3)
            params["albedo"] = np.stack([tone.logits_from_curve(ramp[:, c], floor=0.0) for c in range(3)], axis=1)
        return {k: host_array(v, self.dtype) for k, v in params.items()}

    @property
    def amplitudes0(self) -> np.ndarray:
        amps0 = np.asarray([o.amplitude for o in self.cfg.octaves], np.float64)
        return amps0 if np.any(amps0 > 0) else np.ones_like(amps0)

    @property
    def tone_knots(self) -> int:
        return TONE_KNOTS if "tone" in self.free else len(self.cfg.tone or ())

    def octaves(self, p: dict, key: jax.Array, offsets=None, *, total: float = 1.0) -> HeightParams:
        """Octave parameters; ``offsets`` (K, 2) replace the config's (another noise realization); the
        amplitudes sum to ``total`` (1 for the texture, which min/max normalization makes the same at
        any total; ``decode`` passes the start's)."""
        cfg, dtype = self.cfg, self.dtype
        periods = np.asarray(cfg.spec.periods, np.float64)  # (K, 2)
        freq = jnp.asarray([o.frequency for o in cfg.octaves], dtype)
        if "log_freq" in p:
            freq = jnp.where(jnp.asarray(cfg.spec.periodic), freq, jnp.exp(p["log_freq"]))
        z = p["z"] if "z" in p else jnp.asarray([o.z for o in cfg.octaves], dtype)
        off = jnp.asarray(np.asarray([o.offset for o in cfg.octaves], np.float64).reshape(-1, 2), dtype)
        if offsets is not None:
            off = jnp.asarray(offsets, dtype)
        elif self.random_realization:
            span = jnp.asarray(np.where(periods > 0, periods, _NONPERIODIC_OFFSET_RANGE), dtype)
            off = jax.random.uniform(key, off.shape, dtype) * span
        amp = total * jax.nn.softmax(p["log_amp"])
        shape = height_params(cfg.octaves, dtype=dtype)  # jitter, width, sharpness, warp: the config's
        if "shape_jitter" in p:  # freed: scaled sigmoids inside the config's ranges (module docstring)
            warped = jnp.asarray(cfg.spec.warped)
            shape = shape._replace(
                **{n: top * jax.nn.sigmoid(p[f"shape_{n}"]) for n, top in SHAPE_BOUNDS.items() if n != "warp"},
                warp=jnp.where(warped, SHAPE_BOUNDS["warp"] * jax.nn.sigmoid(p["shape_warp"]), 0.0).astype(dtype),
            )
        return shape._replace(amplitude=amp.astype(dtype), frequency=freq, z=z, offset=off)

    def realization_offsets(self, count: int, seed: int) -> list[np.ndarray | None]:
        """``count`` noise realizations: the config's offsets, then offsets drawn within each octave's period."""
        periods = np.asarray(self.cfg.spec.periods, np.float64)  # (K, 2)
        span = np.where(periods > 0, periods, _NONPERIODIC_OFFSET_RANGE)
        rng = np.random.default_rng(seed)
        return [None] + [rng.random((len(periods), 2)) * span for _ in range(count - 1)]

    def texture(self, p: dict, key: jax.Array) -> TextureParams:
        cfg, dtype = self.cfg, self.dtype
        if "tone" in p:
            curve = tone.curve_from_logits(p["tone"])
        else:
            curve = jnp.asarray(cfg.tone if cfg.tone else np.zeros(0), dtype)
        depth = jnp.exp(p["log_depth"]) if "log_depth" in p else jnp.asarray(max(cfg.depth, 1e-6), dtype)
        return TextureParams(height=self.octaves(p, key), tone=curve, depth=depth, photo=self.photo(p))

    def photo(self, p: dict) -> PhotoParams:
        """The photo render's parameters: the free ones decoded (module docstring), the rest the config's."""
        fixed = photo_params(self.cfg.photo, dtype=self.dtype)
        values = fixed._asdict()
        if "elevation" in p:
            values["elevation"] = (0.5 * math.pi) * jax.nn.sigmoid(p["elevation"])
            values["azimuth"] = p["azimuth"]
        for name in ("ambient", "diffuse", "specular"):
            if f"log_{name}" in p:
                values[name] = jnp.exp(p[f"log_{name}"])
        if "log_shininess" in p:
            values["shininess"] = jnp.clip(jnp.exp(p["log_shininess"]), 1.0, 1e4)
        if "albedo" in p:
            values["albedo"] = jnp.stack(
                [tone.curve_from_logits(p["albedo"][:, c], floor=0.0) for c in range(3)], axis=1
            )
        return PhotoParams(**values)

    def decode(self, p: dict) -> dict:
        """The config values of free parameters ``p``, as plain Python numbers."""
        hp, curve, ph = jax.device_get(self._decoded(p))
        out = {
            "amplitude": [float(v) for v in hp.amplitude],
            "frequency": [float(v) for v in hp.frequency],
            "z": [float(v) for v in hp.z],
        }
        if "tone" in p:
            out["tone"] = [round(float(v), 6) for v in curve]
        if "log_depth" in p:
            out["depth"] = float(np.exp(np.asarray(p["log_depth"])))
        if "shape_jitter" in p:
            for name in SHAPE_BOUNDS:
                out[name] = [float(v) for v in getattr(hp, name)]
        if ph is not None:
            out["photo"] = {
                "elevation_deg": float(np.degrees(ph.elevation)),
                "azimuth_deg": float(np.mod(np.degrees(ph.azimuth), 360.0)),
                **{k: float(getattr(ph, k)) for k in ("ambient", "diffuse", "specular", "shininess")},
                "albedo": [[round(float(v), 6) for v in knot] for knot in np.asarray(ph.albedo)],
            }
        return out

    @functools.cached_property
    def _decoded(self):
        """``decode``'s arrays as one program: run eagerly, its dozen small operations (softmax, exp,
        the tone curve) were each a program of its own, compiled on every run of a command (too quick to
        compile for the persistent cache to keep them)."""

        def arrays(p):
            hp = self.octaves(p, jax.random.PRNGKey(0), total=float(self.amplitudes0.sum()))
            curve = tone.curve_from_logits(p["tone"]) if "tone" in p else None
            ph = self.photo(p) if self.free & set(config_lib.PHOTO_FREE) else None
            return hp, curve, ph

        return jax.jit(arrays)


def make_fit(
    cfg: config_lib.Config,
    *,
    size: int | None = None,
    steps: int | None = None,
    reference: str | None = None,
    kind: str | None = None,
    dtype=jnp.float32,
    ref_stats: list[dict[str, np.ndarray]] | None = None,
) -> Fit:
    """Builds the fit described by ``cfg.fit`` (``size``/``steps``/``reference``/``kind`` override it;
    ``kind`` is the reference's).

    Raises:
      UserError: the config has no [fit] or no targets, a free parameter that cannot be fitted, or a bad
        reference.
    """
    fc = cfg.fit
    if fc is None:
        raise UserError(cfg.path, "no [fit] table: nothing to fit")
    targets = fit_targets(cfg, reference, kind=kind)
    if not any(w > 0 for t in targets for _, w in t.weights):
        raise UserError(
            cfg.path,
            "fit.targets: every statistic's weight is 0, so the loss is 0 and nothing can be fitted;"
            " give at least one a weight > 0",
        )
    _check_free(cfg, targets)
    size = int(size or fc.size)
    steps = int(steps or fc.steps)
    check_aliasing(cfg.spec, [o.frequency for o in cfg.octaves], size)
    if not any(o.amplitude > 0 for o in cfg.octaves):
        warnings.warn(f"{cfg.path}: all octave amplitudes are zero; the fit starts from equal amplitudes", stacklevel=2)

    if ref_stats is None:
        ref_stats = [reference_stats(t.reference, t.kind, size, tuple(n for n, _ in t.weights)) for t in targets]
    refs = tuple({n: host_array(v, dtype) for n, v in r.items()} for r in ref_stats)

    free = frozenset(fc.free)
    par = _Parametrization(cfg, free, dtype, fc.realization == "random")
    spec = texture_spec(cfg, tone_knots=par.tone_knots)
    kinds = tuple(dict.fromkeys(t.kind for t in targets))
    moves_noise = bool(free & {"frequencies", "z", "shape"})
    count = fc.realizations if fc.realization == "several" else 1
    offsets = par.realization_offsets(count, fc.seed)
    key0 = jax.random.PRNGKey(0)
    each = None  # R arrays (K, size, size): the noise of each fixed realization, computed once
    octaves = jax.jit(par.octaves)  # eager, its few dozen small ops cost about 0.25 s a call (dispatch)
    if not moves_noise and not par.random_realization:
        start = par.start()
        each = tuple(noise_basis(octaves(start, key0, o), spec.height, size) for o in offsets)
    # (R, K, size, size), stacked only where a caller steps without choosing the realization itself
    # (``loss``, a vmapped ``step_refs``): ``step`` passes one of ``each``
    stacked = functools.cache(lambda: None if each is None else _stack_now(each))
    start_bases = each  # the start's noise, for the matched tone and albedo starts only
    if start_bases is None and (("tone" in free and not cfg.tone) or "albedo" in free):
        start_bases = noise_basis(octaves(par.start(), key0), spec.height, size)[None]
    tone0 = albedo0 = None
    if start_bases is not None:  # both starts map the same start height: computed once, when one needs it
        start_height = functools.cache(lambda: _start_height(cfg, par, start_bases))
        tone0 = _matched_tone(cfg, par, targets, ref_stats, start_height)
        albedo0 = _matched_albedo(cfg, par, targets, ref_stats, start_height, tone0)
    params0 = par.start(tone0, albedo0)
    tx = _optimizer(fc)
    rates = _learning_rates(fc, steps)
    order = realization_order(fc.seed, count, steps)

    def images(p, key, fixed_bases, which=kinds):
        tp = par.texture(p, key)
        if fixed_bases is not None and fixed_bases.ndim == 3:  # the realization, chosen by the caller
            basis = fixed_bases
        elif fixed_bases is not None:  # (R, K, ...): one drawn by the key (copied: XLA's reductions
            r = jax.random.randint(key, (), 0, count) if count > 1 else 0  # cannot fuse the slice)
            basis = jax.lax.dynamic_index_in_dim(fixed_bases, r, keepdims=False)
        elif moves_noise:
            r = jax.random.randint(key, (), 0, count)
            off = jnp.stack([jnp.asarray(par.octaves(p, key, o).offset) for o in offsets])[r]
            basis = noise_basis(tp.height._replace(offset=off), spec.height, size)
        else:  # new offsets every step, nothing free inside the noise: forward only
            basis = jax.lax.stop_gradient(noise_basis(tp.height, spec.height, size))
        return target_images(spec, tp, which, size, basis=basis)

    def loss_refs(p, key, refs, fixed_bases=None):
        imgs = images(p, key, stacked() if fixed_bases is None else fixed_bases)
        dists, total = {}, jnp.zeros((), dtype)
        if "tone" in p:  # a smooth curve: no staircase of steep and flat segments (plateaus, speckled edges)
            total = total + TONE_SMOOTHNESS * tone.roughness(tone.curve_from_logits(p["tone"]))
        for t, ref in zip(targets, refs, strict=True):
            ours = image_stats(
                imgs[t.kind],
                kind=t.kind,
                which=tuple(n for n, _ in t.weights),
                quantile_bins=quantile_bins(size * size),
            )
            for n, w in t.weights:
                d = stat_distance(n, ours[n], ref[n])
                dists[f"{t.kind}.{n}"] = d
                total = total + w * d
        return total, dists

    def step_refs(state: FitState, refs, fixed_bases=None, rate=None):
        """One step; ``rate``: the learning rate (``step`` passes the scheduled one; None looks it up
        inside the program, from the schedule as constants)."""
        key, sub = jax.random.split(state.key)
        if fixed_bases is None and each is not None:  # the realization ``step`` would pass (copied out)
            index = jnp.asarray(order)[state.step % len(order)] if count > 1 else 0
            fixed_bases = jax.lax.dynamic_index_in_dim(stacked(), index, keepdims=False)
        (value, dists), grads = jax.value_and_grad(loss_refs, has_aux=True)(state.params, sub, refs, fixed_bases)
        if rate is None:
            rate = jnp.asarray(rates, dtype)[jnp.minimum(state.step, steps)]
        unit, opt_state = tx.update(grads, state.opt_state, state.params)
        updates = jax.tree_util.tree_map(lambda u: u * jnp.asarray(rate, u.dtype), unit)
        new_params = optax.apply_updates(state.params, updates)
        leaves = [value] + jax.tree_util.tree_leaves(grads) + jax.tree_util.tree_leaves(new_params)
        ok = jnp.all(jnp.asarray([jnp.all(jnp.isfinite(v)) for v in leaves]))
        # a non-finite step is not taken: the state stays at the last good point and the loop stops
        params = jax.tree_util.tree_map(lambda n, o: jnp.where(ok, n, o), new_params, state.params)
        opt_state = jax.tree_util.tree_map(lambda n, o: jnp.where(ok, n, o), opt_state, state.opt_state)
        metrics = {"loss": value, "finite": ok, **dists}
        return FitState(params, opt_state, state.step + ok.astype(jnp.int32), key), metrics

    def own_images(p):
        """The images of the config's own realization: ``each[0]`` (what a fixed fit compares) when the
        noise is fixed, else computed (no second noise program for the common case)."""
        if each is not None:
            return target_images(spec, par.texture(p, key0), kinds, size, basis=each[0])
        return target_images(spec, _own_realization(par, p), kinds, size)

    @jax.jit  # one program: eager, the optimizer's zeros, the counters and the key were one each
    def init() -> FitState:
        return FitState(params0, tx.init(params0), jnp.zeros((), jnp.int32), jax.random.PRNGKey(fc.seed))

    return Fit(
        init=init,
        step=_BoundStep(jax.jit(step_refs), refs, each, order, rates.astype(np.dtype(dtype))),
        decode=par.decode,
        loss=lambda p, key: loss_refs(p, key, refs),
        texture=lambda p, key: target_images(spec, par.texture(p, key), ("height",), size)["height"],
        names=tuple(f"{t.kind}.{n}" for t in targets for n, _ in t.weights),
        size=size,
        step_refs=step_refs,
        refs=refs,
        targets=tuple(targets),
        images=jax.jit(own_images),
    )


class _BoundStep:
    """``step(state)``: the jitted ``step_refs(state, refs, basis, rate)`` with this fit's references,
    noise and scheduled learning rate passed as arguments rather than closed over. Closed over, they
    were baked into the program as constants (the (R, K, 512, 512) bases made a 66 MB HLO module, now
    7.5 MB; the compile itself is only a little faster: asphalt.toml at 512, 7.5-8.0 s CPU before,
    6.9-7.6 s after), and every learning rate or number of steps was a program of its own.

    With several fixed realizations the step's realization is chosen here, from the step count
    (:func:`realization_order`), and only its basis is passed: chosen inside the program, the
    (K, 512, 512) slice of the stack was copied every step (1.0-1.4 ms of the structured config's).
    The choice is a function of ``state.step``, so a resumed fit draws what the uninterrupted one did.
    Traced (a caller's own ``jit`` or ``make_jaxpr`` of ``step``), the step count is not known here,
    and the program looks up the same realization and rate itself.
    """

    def __init__(self, jitted, refs, each, order, rates):
        self._jitted, self._refs, self._each, self._order, self._rates = jitted, refs, each, order, rates

    def _args(self, state: FitState) -> tuple:
        if isinstance(state.step, jax.core.Tracer):
            return state, self._refs, None, None
        step = int(state.step)
        basis = None if self._each is None else self._each[int(self._order[step % len(self._order)])]
        return state, self._refs, basis, self._rates[min(step, len(self._rates) - 1)]

    def __call__(self, state: FitState) -> tuple[FitState, dict]:
        return self._jitted(*self._args(state))

    def lower(self, state: FitState):
        return self._jitted.lower(*self._args(state))

    def _cache_size(self) -> int:
        return self._jitted._cache_size()


def realization_order(seed: int, count: int, steps: int) -> np.ndarray:
    """The noise realization (of ``count``) that each step of a ``steps``-step fit with ``seed``
    compares, int32, a whole number of cycles: each run of ``count`` steps visits every realization
    once, in an order drawn from (seed, cycle), so every stretch of steps weighs the realizations
    alike (a draw per step leaves some out for a while). Step ``s`` takes entry ``s % len``: a fit run
    past its length repeats the order."""
    if count == 1:  # one realization: the table would be `steps` zeros (6 ms to draw at 300 steps)
        return np.zeros(1, np.int32)
    cycles = max(1, -(-steps // count))
    return np.concatenate([np.random.default_rng((seed, c)).permutation(count) for c in range(cycles)]).astype(np.int32)


def _stack_now(arrays) -> jax.Array:
    """``jnp.stack(arrays)`` as a value, also when first asked for inside a trace (it is cached)."""
    with jax.ensure_compile_time_eval():
        return jnp.stack(arrays)


def _own_realization(par: _Parametrization, p: dict) -> TextureParams:
    """The texture of free parameters ``p`` in the config's own noise realization (its offsets)."""
    tp = par.texture(p, jax.random.PRNGKey(0))
    offsets = np.asarray([o.offset for o in par.cfg.octaves], np.float64).reshape(-1, 2)
    return tp._replace(height=par.octaves(p, jax.random.PRNGKey(0), offsets))


def _start_height(cfg, par: _Parametrization, bases) -> np.ndarray:
    """The start texture's min/max-normalized raw height (float64, host) from the first noise realization:
    what the histogram-matched tone and albedo starts map."""
    amps = np.asarray(par.amplitudes0)
    raw = np.asarray(combine_jit(jnp.asarray(amps / amps.sum()), bases[0], cfg.spec.blends), np.float64)
    return (raw - raw.min()) / max(raw.max() - raw.min(), 1e-30)


def _matched_albedo(cfg, par: _Parametrization, targets, ref_stats, start_height, tone0) -> np.ndarray | None:
    """Albedo knots whose render roughly histogram-matches the first photo reference's channels (module
    docstring); None when the albedo is not free, the config has a ramp, or no photo reference has
    channel quantiles. On the host, from the start height (the noise basis) and the shading of a flat
    road (``ambient + diffuse sin e + specular diffuse H_z^n``): a start, not a fit, and no second
    compiled program."""
    if cfg.photo.albedo is not None or "albedo" not in par.free:
        return None
    for t, ref in zip(targets, ref_stats, strict=True):
        if t.kind == "photo" and "channel_quantiles" in ref:
            h = start_height()
            curve = tone0 if tone0 is not None else cfg.tone
            if curve is not None and len(curve) > 1:
                h = np.interp(h, np.linspace(0, 1, len(curve)), np.asarray(curve, np.float64))  # ~ the cubic
            h = np.sort(h.ravel())
            ph = cfg.photo
            e = math.radians(ph.elevation_deg)
            shade = ph.ambient
            if "diffuse" in ph.effects:
                shade += ph.diffuse * math.sin(e)
            k = np.asarray(ph.ramp).shape[0]
            cdf = np.searchsorted(h, np.linspace(0, 1, k), side="right") / h.size  # start CDF at the knots
            q = np.asarray(ref["channel_quantiles"], np.float64).reshape(3, -1)
            if "specular" in ph.effects:  # a white highlight adds to every channel
                half_z = math.cos((0.5 * math.pi - e) / 2)
                q = q - ph.specular * ph.diffuse * half_z**ph.shininess
            probs = (np.arange(q.shape[1]) + 0.5) / q.shape[1]
            knots = np.stack([np.interp(cdf, probs, q[c]) for c in range(3)], axis=1) / max(shade, 1e-6)
            return np.clip(np.maximum.accumulate(knots, axis=0), 1e-3, 1.0)
    return None


def _matched_tone(cfg, par: _Parametrization, targets, ref_stats, start_height) -> np.ndarray | None:
    """Tone knots that histogram-match the start texture to the first height reference's quantiles:
    ``c_i = Q_ref(F_start(x_i))`` (Heeger and Bergen's histogram step, as a start); None without one."""
    if cfg.tone or "tone" not in par.free:
        return None
    for t, ref in zip(targets, ref_stats, strict=True):
        if t.kind == "height" and "quantiles" in ref:
            h = np.sort(start_height().ravel())
            knots = np.linspace(0, 1, TONE_KNOTS)
            cdf = np.searchsorted(h, knots, side="right") / h.size
            q = np.asarray(ref["quantiles"], np.float64)
            p = (np.arange(q.size) + 0.5) / q.size
            return np.interp(cdf, p, q)
    return None
