"""What a fit starts from: the noise pattern of the reference's own, and the layers it calls for.

**Pattern** (``fit.pattern = "reference"``). A config's octaves sample the noise at their ``offset``s,
so every fit of one config is the same pattern, recoloured: two fits of two different roads have their
cracks in the same places. :func:`reference_pattern` draws each octave's offset from the SHA-256 of the
reference file's bytes: uniform in ``[0, period)`` lattice cells along each axis for a periodic octave
(so the texture still tiles), in ``[0, 256)`` for another (float32 coordinates stay small). The same
reference always gives the same pattern; the fitted config records the offsets and ``pattern =
"config"``, so it reproduces the result.

**Structure search** (``fit.search = true``).

A config lists more layers than one surface has (fine and long cracks, plates, pebbles, streaks along
x and along y): a superset. The amplitude fit can turn a layer down, but its loss (spectra and value
distributions) hardly tells many thin cracks from a few long ones, so it keeps a little of everything.
Which layers a surface has is a discrete choice, made here by backward elimination:

1. Every candidate structure is the config's octaves with some *layers* switched off. The layers are the
   octaves that are not plain, unstretched simplex (``2d`` / ``3d``): the named and structure octaves
   (cracks, plates, spots, ridged, billow, stretched streaks). Plain octaves are the base, always on.
2. A round fits, at the search size and for a few steps, the incumbent structure and each structure
   with one more of its layers off, all at once: one ``jax.vmap`` of the fit step over the candidates,
   each candidate's switched-off octaves at log-amplitude ``OFF`` (``softmax`` weight ``e^-30`` of
   the rest: their gradient and so their Adam updates are of that order). All candidates share one
   compiled step; a round of ``B`` candidates costs about ``B`` single steps.
3. Candidates are scored by criteria that need no gradient, so they may be costly statistics the
   gradient fit cannot afford each step: the fit's own loss (the mean of its last ``TAIL`` steps) and
   the distance, in each Portilla-Simoncelli group (``pyramid.py``: magnitude auto-correlation,
   cross-orientation and cross-scale magnitude correlation, band energies), between the candidate's
   texture and the reference. Each criterion ranks the candidates (0 = best); a candidate's score is
   its mean rank, so no criterion's units weigh more than another's.
4. The best-scoring candidate becomes the incumbent. The search stops when the incumbent itself scores
   best, when one layer is left, after ``rounds`` rounds, or when ``seconds`` have passed.

The result is the config with the switched-off octaves removed (a smaller structure: its fit and every
export are cheaper), which the gradient fit then takes at full size.

Deterministic: the same config, reference and search size give the same choice (the fit's own noise
realizations and seed; FFTs are bit-repeatable, ``xla_flags.py``).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from asphaltfit._src.config import document as config_lib
from asphaltfit._src.fit.step import fit_targets, make_fit
from asphaltfit._src.references.fingerprint import file_sha256
from asphaltfit._src.references.reference import reference_stats
from asphaltfit._src.stats.statistics import image_stats, measurable, stat_distance

__all__ = [
    "SearchResult",
    "search_structure",
    "layer_indices",
    "reference_pattern",
    "prepare_start",
    "SEARCH_SIZE",
    "SEARCH_STEPS",
]

SEARCH_SIZE = 256  # pixels: a quarter of the 512 fit's pixels; the PS statistics need a multiple of 16
SEARCH_STEPS = 40
TAIL = 8  # steps whose mean loss scores a candidate (one step's loss depends on its noise realization)
OFF = -30.0  # log-amplitude of a switched-off octave (softmax weight e^-30 of an octave at 0)
_NONPERIODIC_SPAN = 256.0  # lattice cells: a non-periodic octave's offsets, as fit/step.py's random realizations
#: The joint statistics that score candidates besides the loss (pyramid.py's Portilla-Simoncelli groups).
SCORE_STATS = ("ps_magnitude_autocorr", "ps_cross_orientation", "ps_cross_scale_magnitude", "ps_band_energy_db")


@dataclasses.dataclass(frozen=True)
class SearchResult:
    """What the search chose and what it cost.

    Attributes:
      config: the config with the switched-off octaves removed.
      kept: names (or ``kind@index``) of the layers kept; ``dropped``: of those switched off.
      tried: candidate structures fitted; ``rounds``: rounds run; ``seconds``: wall time.
      history: per round, ``[(label, score, loss), ...]`` of its candidates (label: the layer dropped,
        ``"-"`` for the incumbent), best first.
    """

    config: config_lib.Config
    kept: tuple[str, ...]
    dropped: tuple[str, ...]
    tried: int
    rounds: int
    seconds: float
    history: tuple

    def summary(self) -> str:
        kept = ", ".join(self.kept) or "no layers"
        dropped = f"; dropped {', '.join(self.dropped)}" if self.dropped else ""
        return (
            f"structure search: tried {self.tried} structures in {self.seconds:.1f} s"
            f" ({self.rounds} rounds); kept {kept}{dropped}"
        )


def layer_indices(cfg: config_lib.Config) -> tuple[int, ...]:
    """The octaves the search may switch off: every one but the plain, unstretched simplex octaves."""
    return tuple(
        k
        for k, (o, name) in enumerate(zip(cfg.octaves, cfg.octave_names, strict=True))
        if o.kind not in ("2d", "3d") or name or tuple(o.stretch) != (1.0, 1.0) or o.warp > 0
    )


def _label(cfg: config_lib.Config, k: int) -> str:
    return cfg.octave_names[k] or f"{cfg.octaves[k].kind}@{k}"


def _ranks(values: np.ndarray) -> np.ndarray:
    """0 for the smallest value; ties share the mean rank."""
    order = np.argsort(values, kind="stable")
    ranks = np.empty(len(values), np.float64)
    ranks[order] = np.arange(len(values), dtype=np.float64)
    for v in np.unique(values):
        tie = values == v
        ranks[tie] = ranks[tie].mean()
    return ranks


def search_structure(
    cfg: config_lib.Config,
    *,
    reference: str | None = None,
    kind: str | None = None,
    size: int = SEARCH_SIZE,
    steps: int = SEARCH_STEPS,
    rounds: int = 4,
    seconds: float = 30.0,
    report: Callable[[str], None] | None = None,
) -> SearchResult:
    """Backward elimination of ``cfg``'s layers against the fit's reference (module docstring).

    Args:
      cfg: a config with a [fit] table (its targets, or ``reference`` replacing the first one's).
      reference, kind: as ``make_fit``'s.
      size: the search's texture size (pixels); ``steps``: fit steps per candidate.
      rounds: at most this many rounds; ``seconds``: no round starts after this much wall time.
      report: called with a line per round (progress), if given.

    Returns:
      A :class:`SearchResult`; with no layers to switch off, the config unchanged and ``tried`` 0.
    """
    t0 = time.perf_counter()
    layers = layer_indices(cfg)
    if not layers:
        return SearchResult(cfg, (), (), 0, 0, 0.0, ())
    fit = make_fit(cfg, size=size, steps=steps, reference=reference, kind=kind)
    target = fit.targets[0]
    score_names = tuple(n for n in SCORE_STATS if measurable(n, size))
    ref_scores = reference_stats(target.reference, target.kind, size, score_names) if score_names else {}
    start = fit.init()
    batch = len(layers) + 1  # one program for every round: smaller rounds are padded with the incumbent
    run = _batched_fit(fit, steps, batch)

    def texture_stats(params):
        imgs = jax.vmap(fit.images)(params)
        return jax.vmap(lambda im: image_stats(im, kind=target.kind, which=score_names))(imgs[target.kind])

    texture_stats = jax.jit(texture_stats)
    on = np.ones(len(cfg.octaves), bool)
    tried, history, rounds_run = 0, [], 0
    while rounds_run < rounds and on[list(layers)].sum() > 1 and time.perf_counter() - t0 < seconds:
        active = [k for k in layers if on[k]]
        masks = [on.copy()]
        for k in active:
            m = on.copy()
            m[k] = False
            masks.append(m)
        labels = ["-"] + [_label(cfg, k) for k in active]
        padded = masks + [masks[0]] * (batch - len(masks))
        log_amp = np.where(np.asarray(padded), np.asarray(start.params["log_amp"])[None, :], OFF)
        params = {n: jnp.broadcast_to(v, (batch, *v.shape)) for n, v in start.params.items()}
        params["log_amp"] = jnp.asarray(log_amp, start.params["log_amp"].dtype)
        final, losses = run(params)
        losses = np.asarray(losses)[: len(masks)]
        criteria = [losses]
        if score_names:
            ours = jax.device_get(texture_stats(final))
            for n in score_names:
                ref = jnp.asarray(ref_scores[n], ours[n].dtype)
                criteria.append(np.asarray([float(stat_distance(n, ours[n][i], ref)) for i in range(len(masks))]))
        score = np.mean([_ranks(c) for c in criteria], axis=0)
        best = int(np.argmin(score))  # ties: the incumbent (index 0) first
        order = np.argsort(score, kind="stable")
        history.append(tuple((labels[i], float(score[i]), float(losses[i])) for i in order))
        tried += len(masks)
        rounds_run += 1
        if report is not None:
            report(f"round {rounds_run}: {'kept all' if best == 0 else 'dropped ' + labels[best]}")
        if best == 0:
            break
        on = masks[best]
    kept_cfg = dataclasses.replace(
        cfg,
        octaves=tuple(o for k, o in enumerate(cfg.octaves) if on[k]),
        octave_names=tuple(n for k, n in enumerate(cfg.octave_names) if on[k]),
    )
    return SearchResult(
        config=kept_cfg,
        kept=tuple(_label(cfg, k) for k in layers if on[k]),
        dropped=tuple(_label(cfg, k) for k in layers if not on[k]),
        tried=tried,
        rounds=rounds_run,
        seconds=time.perf_counter() - t0,
        history=tuple(history),
    )


def _batched_fit(fit, steps: int, batch: int):
    """``params (batch, ...) -> (final params, mean loss of the last TAIL steps (batch,))``: ``steps``
    fit steps of every candidate at once, one jitted program (a ``lax.scan`` over the vmapped step)."""
    tail = min(TAIL, steps)

    @jax.jit
    def run(params):
        state0 = fit.init()  # Adam's state at the start is zeros: the same for every candidate's values
        states = jax.tree_util.tree_map(lambda v: jnp.broadcast_to(v, (batch, *jnp.shape(v))), state0)
        states = states._replace(params=params)

        def body(carry, _):
            states = carry
            new, metrics = jax.vmap(lambda s: fit.step_refs(s, fit.refs))(states)
            return new, metrics["loss"]

        states, losses = jax.lax.scan(body, states, None, length=steps)
        return states.params, jnp.mean(losses[-tail:], axis=0)

    return run


def reference_pattern(cfg: config_lib.Config, reference: str) -> config_lib.Config:
    """``cfg`` with every octave's offset drawn from the SHA-256 of the file ``reference`` (module
    docstring) and ``fit.pattern = "config"`` (the offsets are now the config's own).

    Raises:
      UserError: the reference is not a regular file that can be read (``fingerprint.file_sha256``).
    """
    digest = bytes.fromhex(file_sha256(reference))
    rng = np.random.default_rng(int.from_bytes(digest[:8], "little"))
    periods = np.asarray(cfg.spec.periods, np.float64).reshape(-1, 2)
    span = np.where(periods > 0, periods, _NONPERIODIC_SPAN)
    offsets = rng.random(span.shape) * span
    octaves = tuple(
        dataclasses.replace(o, offset=(round(float(x), 6), round(float(y), 6)))
        for o, (x, y) in zip(cfg.octaves, offsets, strict=True)
    )
    return dataclasses.replace(cfg, octaves=octaves, fit=dataclasses.replace(cfg.fit, pattern="config"))


def prepare_start(
    cfg: config_lib.Config,
    *,
    reference: str | None = None,
    kind: str | None = None,
    report: Callable[[str], None] | None = None,
) -> tuple[config_lib.Config, SearchResult | None]:
    """The config a fit of ``cfg`` against ``reference`` starts from: its pattern drawn from the
    reference where ``fit.pattern = "reference"``, then its layers searched where ``fit.search``
    (and ``fit.search = false`` in the result, which the fitted config then records). Deterministic,
    so a resumed fit prepares the same config."""
    fc = cfg.fit
    if fc is None:
        return cfg, None
    if fc.pattern == "reference":
        cfg = reference_pattern(cfg, fit_targets(cfg, reference, kind=kind)[0].reference)
    result = None
    if fc.search:
        with warnings.catch_warnings():  # the search size aliases what the fit size does not: said there
            warnings.filterwarnings("ignore", message=r".*aliases.*")
            result = search_structure(cfg, reference=reference, kind=kind, seconds=fc.search_seconds, report=report)
        cfg = dataclasses.replace(result.config, fit=dataclasses.replace(result.config.fit, search=False))
    return cfg, result
