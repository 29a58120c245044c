"""The ``asphaltfit`` command line: a thin layer over the Python API.

User errors (a bad config key, a missing or corrupt image, NaN in a reference, a bad option value) and
the operating system's refusals (a full disk, a read-only folder, a file where a folder is expected)
print one line ``asphaltfit: error: WHERE: WHAT`` and exit with status 2, without a traceback. Ctrl-C
and SIGTERM are taken at safe points (``interrupts.py``), leave the old outputs and exit with 130 (143),
from the first line of ``main``: this module imports only the standard library and small modules of
ours, and ``main`` imports JAX and the verb's modules inside ``interrupts.starting`` (the package's
public face loads lazily, so nothing heavy runs before). The window left is Python's own start-up
before ``main`` (under 0.1 s; there Python's handler prints ``KeyboardInterrupt``).
Anything else is a bug in asphaltfit: its traceback is printed with how to report it, exit status 1.

Every verb that writes into an output folder (``fit``, ``export``) holds its lock
(``files.output_folder``) while it runs: a second command writing into the same folder is refused; a
batch fit holds the lock of each reference's folder too. Each verb names the files it reads
(``files.reading``), and no output replaces one of them (``files.check_target``): an output that would
is refused before the work starts where its name is known then.

Every line printed that shows a path, a key or other user text shows it through
``safe_text.terminal_text`` (user errors are so already, ``errors.py``): one line, no escape sequence.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import errno
import gc
import importlib
import os
import shlex
import sys
import traceback
import warnings
from pathlib import Path

from asphaltfit import __version__
from asphaltfit._src.core import limits
from asphaltfit._src.core.errors import ConfigErrors, UserError
from asphaltfit._src.core.safe_text import terminal_text
from asphaltfit._src.io import files
from asphaltfit._src.runtime import interrupts
from asphaltfit._src.runtime.memory import keep_freed_memory
from asphaltfit._src.runtime.xla_flags import make_reproducible

# Each verb's examples, run in this order in a fresh clone by tests/test_examples.py (exit 0, no
# warning): every path they read is in the repository or written by an earlier example.
EPILOG = {
    "fit": "example:\n  asphaltfit fit configs/asphalt.toml --out out/fit\n"
    "  asphaltfit fit --reference references/asphalt_04_height.json --steps 20 --out out/default"
    "   # the shipped config for its kind\n"
    "  asphaltfit fit configs/asphalt.toml --reference references/asphalt_04_height.json --steps 100"
    " --out out/asphalt_04\n"
    "  asphaltfit fit configs/asphalt.toml --out out/fit --resume   # continue after a kill\n"
    "  asphaltfit fit configs/asphalt.toml --reference 'references/*_height.json' --steps 100 --out out/library",
    "stats": "example:\n  asphaltfit export configs/seed.toml --out out/seed\n"
    "  asphaltfit stats out/seed/height.png --kind height --sizes 256,512 --out seed_height.json",
    "export": "example:\n  asphaltfit export configs/asphalt.toml --out out/textures --size 2048 --height-bits 16"
    " --gltf --blender --glsl out/textures/asphalt.glsl\n"
    "  asphaltfit export configs/asphalt.toml --out out/directx --normal-convention directx --render-size 1280x720",
    "preview": "example:\n  asphaltfit preview configs/asphalt.toml --compare configs/seed.toml"
    " --reference references/asphalt_02_height.json --out preview.pdf",
    "bench": "example:\n  asphaltfit bench --out out/bench          # Markdown tables + a plot, under 10 minutes",
    "config-reference": "example:\n  asphaltfit config-reference\n"
    "  asphaltfit config-reference --write docs/config.md   # refresh docs/config.md's section",
}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="asphaltfit",
        description="Fit procedural simplex-noise asphalt textures to real scans, with JAX gradients.",
        epilog="run 'asphaltfit VERB --help' for a verb's options and an example",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"asphaltfit {__version__}")
    p.add_argument(
        "--no-cache",
        action="store_true",
        help="do not read or write compiled programs in the cache folder (also ASPHALTFIT_NO_CACHE=1;"
        " the folder is ASPHALTFIT_CACHE_DIR, else ~/.cache/asphaltfit/jax)",
    )
    sub = p.add_subparsers(dest="verb", metavar="VERB")
    sub.required = True

    def verb(name, help):
        return sub.add_parser(
            name, help=help, description=help, epilog=EPILOG[name], formatter_class=argparse.RawDescriptionHelpFormatter
        )

    f = verb("fit", "fit a config's octave coefficients to a reference's statistics")
    f.add_argument(
        "config",
        nargs="?",
        help="the config to fit (default, with --reference: the shipped config for the reference's kind,"
        " configs/native.toml for a height map, configs/photo.toml for a photo)",
    )
    f.add_argument(
        "--reference",
        help="an image or fingerprint JSON (overrides the config's first target); a folder or glob fits each"
        " reference in it as one batch sharded over the devices, writing OUT/<name>/fitted.toml",
    )
    f.add_argument(
        "--kind",
        choices=("height", "normal", "photo"),
        help="what --reference is (default: a fingerprint's own kind; for an image, guessed from its colours)",
    )
    f.add_argument(
        "--steps",
        type=int,
        help="optimizer steps (default: fit.steps; 100 is a quick look, a third of the shipped configs' loop:"
        " docs/fit.md, Fit figures)",
    )
    f.add_argument("--size", type=int, help="fitting resolution in pixels (default: fit.size)")
    f.add_argument("--out", default="out/fit", help="output folder (default: out/fit)")
    f.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    f.add_argument("--force", action="store_true", help="start over even where --out holds another fit's checkpoint")
    f.add_argument("--no-export", action="store_true", help="skip height/normal/render/preview images")
    f.add_argument("--quiet", action="store_true", help="no progress bar")

    s = verb("stats", "measure an image's statistics and write them as a fingerprint JSON")
    s.add_argument("image")
    s.add_argument(
        "--kind",
        choices=("height", "normal", "photo"),
        help="what the image is (default: guessed from its colours, as fit guesses, and said in one line)",
    )
    s.add_argument("--out", required=True, help="the fingerprint JSON to write")
    s.add_argument(
        "--sizes",
        help="pixel sizes to measure at (default: those of 256,512,1024 the image's short side holds, else"
        " its short side rounded down to a multiple of 16)",
    )
    s.add_argument("--licence", default="unknown")
    s.add_argument("--author", default="unknown")
    s.add_argument("--material", default="unknown")
    s.add_argument("--tile-size-m", type=float, help="real-world size of the image, metres")
    s.add_argument("--convention", choices=("opengl", "directx"), default="opengl", help="normal maps only")
    s.add_argument(
        "--no-image",
        action="store_true",
        help="do not record the image's path and SHA-256 (recorded, a fit at an unmeasured size measures the"
        " image there while it is at hand; left out, it derives the statistics)",
    )
    s.add_argument("--quiet", action="store_true", help="no progress output")

    e = verb("export", "write a config's height, normal and rendered textures")
    e.add_argument("config")
    e.add_argument("--out", required=True)
    e.add_argument("--size", type=int)
    e.add_argument("--height-bits", type=int, choices=(8, 16), default=8)
    e.add_argument("--normal-convention", choices=("opengl", "directx"), default="opengl")
    e.add_argument("--glsl", help="also write a GLSL function computing the tuned height and normal")
    e.add_argument("--gltf", action="store_true", help="also write material.gltf: a tiled plane with the material")
    e.add_argument("--blender", action="store_true", help="also write material.py: a Blender script building it")
    e.add_argument("--render-size", metavar="WxH", help="render.png size in pixels (default: the scene's, 320x240)")
    e.add_argument("--quiet", action="store_true", help="no progress output")

    v = verb("preview", "render a comparison sheet (reference / before / after) as one PNG")
    v.add_argument("config")
    v.add_argument("--reference")
    v.add_argument("--compare", help="another config to show as 'before' (e.g. configs/seed.toml)")
    v.add_argument("--history", help="a history.csv to plot the loss curve")
    v.add_argument("--size", type=int, default=256, help="pixels per texture panel and statistics (default 256)")
    v.add_argument("--out", required=True, help="the sheet; its suffix picks the format: .png .jpg .pdf .svg")
    v.add_argument("--quiet", action="store_true", help="no progress output")

    b = verb("bench", "run the benchmarks: accuracy/time and peer throughput tables")
    b.add_argument("--out", default="out/bench")
    b.add_argument("--quick", action="store_true", help="fewer repeats and sizes (a smoke run)")
    b.add_argument("--compare", metavar="OLD.json", help="list rows more than 20%% slower than an earlier bench.json")

    r = verb("config-reference", "print the config reference (every table and key) generated from the validator")
    r.add_argument("--write", metavar="MARKDOWN", help="replace the reference section of this Markdown file instead")
    return p


def _load_config(path: str, verb: str, flag: str = "CONFIG"):
    """``config.load_config(path)``; an image in a config's place says where an image goes instead."""
    from asphaltfit._src.config.document import ImageNotConfig, load_config

    try:
        return load_config(path)
    except ImageNotConfig as e:
        if flag == "--compare":
            hint = f"{flag} takes another config, shown as 'before'; a reference image goes to --reference"
        elif verb == "export":
            hint = "export writes a config's textures: asphaltfit export CONFIG --out FOLDER"
        else:
            hint = f"did you mean: asphaltfit {verb} CONFIG --reference {shlex.quote(path)}"
        raise UserError(e.where, f"{e.what}; {hint}") from None


def _cmd_fit(a, interrupt) -> int:
    if a.config is None:
        a.config, a.kind = _default_config(a)
    cfg = _load_config(a.config, "fit")
    if a.steps is not None and a.steps < 1:
        raise UserError("--steps", f"expected a positive integer, got {a.steps}")
    if a.size is not None:
        limits.check_side(a.size, "--size", lo=16, hi=limits.MAX_FIT_SIDE)
    seed = Path(a.config).resolve().parent / "seed.toml"  # the preview's "before" (_export_after_fit)
    targets = [t.reference for t in cfg.fit.targets] if cfg.fit else []
    with files.reading(a.config, a.reference, seed if seed.exists() else None, *targets):
        if a.reference is not None and _is_batch(a.reference):
            return _batch_fit(cfg, a, interrupt)
        return _single_fit(cfg, a, interrupt)


def _is_batch(reference: str) -> bool:
    """Whether ``--reference`` names many references (a folder or a glob pattern): a batch fit."""
    return Path(reference).is_dir() or any(c in reference for c in "*?[")


def _default_config(a) -> tuple[str, str]:
    """The shipped config (and the reference's kind) for ``fit --reference R`` without a config, said in one
    line."""
    from asphaltfit._src.fit.step import KIND_CONFIGS, default_config
    from asphaltfit._src.io.images import guess_kind
    from asphaltfit._src.references.reference import fingerprint_kind, is_fingerprint

    if a.reference is None:
        raise UserError("fit", "give a CONFIG, or --reference IMAGE to fit the shipped config for its kind")
    batch = _is_batch(a.reference)
    if not batch and not Path(a.reference).exists():
        raise UserError(a.reference, "reference not found")
    kind, why = a.kind, "--kind"
    if kind is None and batch:
        kind, why = "height", "a folder or pattern: --kind says otherwise"
    elif kind is None and is_fingerprint(a.reference):
        kind, why = fingerprint_kind(a.reference, "height"), "its fingerprint says so"
    elif kind is None:
        kind, why = guess_kind(a.reference)
    path = default_config(kind)
    try:
        shown = str(path.relative_to(Path.cwd().resolve()))
    except ValueError:
        shown = str(path)
    print(
        f"asphaltfit: {terminal_text(a.reference)}: a {KIND_CONFIGS[kind][0]} ({why}); no config given, so"
        f" fitting {terminal_text(shown)}",
        file=sys.stderr,
    )
    return shown, kind


def _check_fit_outputs(out: Path, *, export: bool) -> None:
    """Refuses, before a fit starts, one whose outputs in ``out`` would replace an input of the command or
    a special file (``files.check_target``): the fit's own files, and with ``export`` its textures and
    preview."""
    from asphaltfit._src.fit import fit_loop

    names = list(fit_loop.OUTPUT_NAMES)
    if export:
        from asphaltfit._src.export.textures import OUTPUT_NAMES

        names += [*OUTPUT_NAMES.values(), "preview.png"]
    for name in names:
        files.check_target(out / name)


def _single_fit(cfg, a, interrupt) -> int:
    from asphaltfit._src.fit.fit_loop import run_fit
    from asphaltfit._src.io.images import guess_kind
    from asphaltfit._src.references.reference import is_fingerprint

    if a.reference is not None and not Path(a.reference).exists():
        raise UserError(a.reference, "reference not found")
    kind = a.kind
    if a.reference is not None and kind is None and not is_fingerprint(a.reference):
        kind, why = guess_kind(a.reference)
        print(f"asphaltfit: {terminal_text(a.reference)}: taken as a {kind} ({why}); --kind overrides", file=sys.stderr)
    if a.reference is None and kind is not None:
        raise UserError("--kind", "says what --reference is; give --reference too")
    with files.output_folder(a.out):
        _check_fit_outputs(Path(a.out), export=not a.no_export)
        result = run_fit(
            cfg,
            a.out,
            steps=a.steps,
            size=a.size,
            reference=a.reference,
            kind=kind,
            resume=a.resume,
            force=a.force,
            progress=not a.quiet,
            interrupt=interrupt,
        )
        out = Path(a.out)
        if result.search:
            print(result.search)
        _print_fit_summary(result.history, result.steps, result.fitted)
        if result.stopped:
            print(f"asphaltfit: {terminal_text(result.stopped)}", file=sys.stderr)
        if result.write_error:
            return _report_failed_write(result, out)
        written = [out / "fitted.toml", out / "history.csv", out / "checkpoint.npz"]
        if result.photo is not None:
            written.append(result.photo)
        if not a.no_export and not result.interrupted:
            try:
                written += _export_after_fit(out, a.config, a.reference, a.quiet, interrupt)
            except KeyboardInterrupt:
                print(
                    "asphaltfit: interrupted while writing the textures; the fit is kept in"
                    f" {terminal_text(out / 'fitted.toml')}",
                    file=sys.stderr,
                )
                return 128 + (interrupt.signum or 2)
            except (UserError, OSError) as e:
                print(f"asphaltfit: error: {_one_line(e)}", file=sys.stderr)
                print(
                    terminal_text(
                        f"asphaltfit: the fit is kept in {out / 'fitted.toml'}; write its textures with:"
                        f" asphaltfit export {out / 'fitted.toml'} --out {out}"
                    ),
                    file=sys.stderr,
                )
                return 2
    from asphaltfit._src.export.summary import next_step, program_name

    next_line = "" if result.interrupted else next_step(out / "fitted.toml", program=program_name())
    _print_written(written, next_line=next_line)
    if result.interrupted:
        print("asphaltfit: interrupted; kept what was reached (continue with --resume)", file=sys.stderr)
        return 128 + (interrupt.signum or 2)
    return 1 if result.stopped else 0


def _print_fit_summary(history: list[dict], steps: int, fitted: dict) -> None:
    """The fit's verdict per statistic group, with suggestions (``summary.fit_report``)."""
    from asphaltfit._src.export.summary import fit_report

    targets = (fitted.get("fit") or {}).get("targets") or []
    weights = {f"{t['kind']}.{n}": w for t in targets for n, w in (t.get("weights") or {}).items()}
    for line in fit_report(history, weights=weights, steps=steps):
        print(line)


def _report_failed_write(result, out: Path) -> int:
    """A write failed mid-fit: say what, where the last good checkpoint is, and print the parameters."""
    from asphaltfit._src.config.document import dump_config

    print(f"asphaltfit: error: {terminal_text(result.write_error)}", file=sys.stderr)
    kept = (
        f"the last good checkpoint on disk is step {result.checkpoint_step} (continue with --resume once it can be"
        " written)"
        if result.checkpoint_step
        else "no checkpoint could be written"
    )
    print(
        f"asphaltfit: the fit stopped at step {result.steps}; {kept}; the parameters reached follow on stdout"
        " (a complete config: save it as fitted.toml)",
        file=sys.stderr,
    )
    print(
        f"# asphaltfit fit: parameters at step {result.steps} (could not be written to"
        f" {terminal_text(out / 'fitted.toml')})"
    )
    print(dump_config(result.fitted), end="")
    return 2


def _batch_fit(cfg, a, interrupt) -> int:
    import jax

    from asphaltfit._src.fit.batch import expand_references, run_batch_fit

    if os.environ.get("ASPHALTFIT_DISTRIBUTED") == "1":
        jax.distributed.initialize()  # coordinator, process count and id from the environment
    refs = expand_references(a.reference)
    out = Path(a.out)
    with files.reading(*refs), contextlib.ExitStack() as locks:
        locks.enter_context(files.output_folder(a.out))
        for ref in refs:  # each result folder is locked as a single fit into it locks it
            locks.enter_context(files.output_folder(out / ref.stem))
            _check_fit_outputs(out / ref.stem, export=not a.no_export)
        res = run_batch_fit(
            cfg,
            refs,
            a.out,
            steps=a.steps,
            size=a.size,
            resume=a.resume,
            force=a.force,
            progress=not a.quiet,
            interrupt=interrupt,
        )
        for name in res["names"]:
            h = res["history"][name]
            if h:
                print(f"{terminal_text(name)}: loss {h[0]['loss']:.4g} -> {h[-1]['loss']:.4g} ({len(h)} steps)")
        if res["write_error"]:
            print(f"asphaltfit: error: {terminal_text(res['write_error'])}", file=sys.stderr)
            print(
                "asphaltfit: the batch stopped; each reference's last good checkpoint is in its folder"
                " (continue with --resume once it can be written)",
                file=sys.stderr,
            )
            return 2
        written = []
        for name, ref in zip(res["names"], refs, strict=True):
            folder = Path(a.out) / name
            written += [folder / "fitted.toml", folder / "history.csv", folder / "checkpoint.npz"]
            if not a.no_export and not res["interrupted"]:
                try:
                    written += _export_after_fit(folder, a.config, str(ref), a.quiet, interrupt)
                except (UserError, OSError) as e:
                    print(f"asphaltfit: error: {_one_line(e)}", file=sys.stderr)
                    print(f"asphaltfit: the fits are kept in {terminal_text(a.out)}/*/fitted.toml", file=sys.stderr)
                    return 2
    _print_written(written)
    if res["interrupted"]:
        print("asphaltfit: interrupted; kept what was reached (continue with --resume)", file=sys.stderr)
        return 128 + (interrupt.signum or 2)
    return 0


def _print_written(paths, *, next_line: str = "") -> None:
    """The files a verb wrote (path, pixels, what), then the next step if there is one."""
    from asphaltfit._src.export.summary import describe_outputs

    lines = [terminal_text(line) for line in describe_outputs(paths)]
    print(f"wrote {len(lines)} file{'s' if len(lines) != 1 else ''}:")
    print("\n".join(lines))
    if next_line:
        print(terminal_text(next_line))


def _export_after_fit(out: Path, config: str, reference: str | None, quiet: bool, interrupt) -> list[Path]:
    """Textures and a preview beside fitted.toml: before = seed.toml beside the config, else the config.

    The textures and ``preview.png`` are renamed into place together (one ``files.transaction``): an
    error or a signal before the end leaves the previous set, preview included."""
    from asphaltfit._src.config.document import load_config
    from asphaltfit._src.export.preview import write_preview
    from asphaltfit._src.export.textures import export_textures

    fitted = load_config(out / "fitted.toml")
    piped = not quiet and not sys.stderr.isatty()  # the export's and preview's bars are off: a line each
    seed_path = Path(config).resolve().parent / "seed.toml"
    before = load_config(seed_path if seed_path.exists() else config)
    ref = reference
    if ref is None and fitted.fit and fitted.fit.targets:
        ref = fitted.fit.targets[0].reference
    with files.transaction() as commit:
        if piped:
            where = terminal_text(out)
            print(f"fit: writing the textures into {where} (usually 3-30 s)", file=sys.stderr, flush=True)
        paths = export_textures(fitted, out, progress=not quiet, interrupt=interrupt, transaction=commit)
        if piped:
            where = terminal_text(out / "preview.png")
            print(f"fit: drawing the preview {where} (usually 3-30 s)", file=sys.stderr, flush=True)
        preview = write_preview(
            out / "preview.png",
            fitted,
            reference=ref,
            compare=before,
            history=out / "history.csv",
            progress=not quiet,
            interrupt=interrupt,
            transaction=commit,
        )
    return [*paths.values(), preview]


def _sizes(text: str) -> tuple[int, ...]:
    """``"256,512"`` -> ``(256, 512)``: one or more pixel sizes, each at least 16."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts or not all(p.isdigit() for p in parts):
        raise UserError("--sizes", f"expected comma-separated pixel sizes such as 256,512, got {text!r}")
    sizes = tuple(int(p) for p in parts)
    small = [s for s in sizes if s < 16]
    if small:
        raise UserError("--sizes", f"each size must be at least 16 pixels, got {', '.join(map(str, small))}")
    return sizes


def _output_file(path: str, flag: str, what: str) -> None:
    """Refuses, before the work starts, an output file that may not be written: the empty path, a folder,
    a loop of symbolic links, a device node, FIFO or socket, or an input of the command
    (``files.check_target``)."""
    if path == "":
        raise UserError(flag, f"is empty; name the {what} to write")
    if Path(path).is_dir():
        raise UserError(path, f"is a folder; {flag} names the {what} to write")
    try:
        os.stat(path)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise UserError(path, f"is a loop of symbolic links; {flag} names the {what} to write") from None
    files.check_target(path)


def _cmd_stats(a, interrupt) -> int:
    with files.reading(a.image):
        return _stats(a, interrupt)


def _stats(a, interrupt) -> int:
    from asphaltfit._src.io.images import guess_kind
    from asphaltfit._src.references.fingerprint import DEFAULT_SIZES, fingerprint_from_image, write_fingerprint

    sizes = None if a.sizes is None else _sizes(a.sizes)
    _output_file(a.out, "--out", "fingerprint JSON")
    kind = a.kind
    if kind is None:
        kind, why = guess_kind(a.image)
        print(f"asphaltfit: {terminal_text(a.image)}: measured as a {kind} ({why}); --kind overrides", file=sys.stderr)
    prov = {
        "source": os.path.basename(a.image),
        "licence": a.licence,
        "author": a.author,
        "material": a.material,
        "tile_size_m": a.tile_size_m,
    }
    fp = fingerprint_from_image(
        a.image,
        kind=kind,
        sizes=sizes,
        provenance=prov,
        convention=a.convention,
        image=not a.no_image,
        progress=not a.quiet,
        interrupt=interrupt,
    )
    interrupt.check()
    write_fingerprint(a.out, fp)
    measured = sorted(int(k) for k in fp["stats"])
    print(f"wrote {terminal_text(a.out)} ({kind}, sizes {', '.join(map(str, measured))})")
    left = [s for s in DEFAULT_SIZES if s not in measured] if sizes is None else []
    if left:
        print(
            f"asphaltfit: {', '.join(map(str, left))} left out: larger than the image's short side"
            f" {min(fp['image_size'])} (no upsampling); "
            + (
                f"fit with --size {max(measured)} or less (--no-image: no scan to measure)"
                if a.no_image
                else "a fit at such a size measures the image upsampled, which adds no detail"
            ),
            file=sys.stderr,
        )
    return 0


def _cmd_export(a, interrupt) -> int:
    cfg = _load_config(a.config, "export")
    if a.size is not None:
        limits.check_side(a.size, "--size", lo=4)
    render_size = None if a.render_size is None else _width_by_height(a.render_size, "--render-size")
    with files.reading(a.config):
        if a.glsl is not None:
            _output_file(a.glsl, "--glsl", "GLSL file")
            parent = Path(a.glsl).parent
            if not parent.exists():
                print(f"asphaltfit: --glsl: creating the folder {terminal_text(parent)}", file=sys.stderr)
        return _export(cfg, a, render_size, interrupt)


def _export(cfg, a, render_size, interrupt) -> int:
    from asphaltfit._src.export.textures import export_textures

    with files.output_folder(a.out):
        paths = export_textures(
            cfg,
            a.out,
            size=a.size,
            height_bits=a.height_bits,
            normal_convention=a.normal_convention,
            glsl=a.glsl,
            gltf=a.gltf,
            blender=a.blender,
            render_size=render_size,
            progress=not a.quiet,
            interrupt=interrupt,
        )
    _print_written(paths.values())
    return 0


def _width_by_height(text: str, flag: str) -> tuple[int, int]:
    """``"640x480"`` -> ``(640, 480)``."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise UserError(flag, f"expected WIDTHxHEIGHT in pixels, e.g. 640x480, got {text!r}")
    return int(parts[0]), int(parts[1])


def _cmd_preview(a, interrupt) -> int:
    from asphaltfit._src.export.preview import write_preview

    limits.check_side(a.size, "--size", lo=16)  # before reading anything
    cfg = _load_config(a.config, "preview")
    compare = _load_config(a.compare, "preview", "--compare") if a.compare else None
    if a.reference is not None and not Path(a.reference).exists():
        raise UserError(a.reference, "reference not found")
    if a.history is not None and not Path(a.history).exists():
        raise UserError(a.history, "history not found")
    with files.reading(a.config, a.compare, a.reference, a.history):
        _output_file(a.out, "--out", "preview sheet")
        write_preview(
            a.out,
            cfg,
            reference=a.reference,
            compare=compare,
            history=a.history,
            size=a.size,
            progress=not a.quiet,
            interrupt=interrupt,
        )
    _print_written([a.out])
    return 0


def _bench_script(roots) -> Path:
    """``benchmarks/run.py`` in the first of ``roots`` that has one. The benchmarks are part of the
    repository, not of the package (a wheel has no ``benchmarks/``): ``asphaltfit bench`` needs a checkout."""
    for root in roots:
        script = Path(root) / "benchmarks" / "run.py"
        if script.is_file():
            return script
    looked = ", ".join(str(r) for r in roots)
    raise UserError("bench", f"needs a checkout of the repository (benchmarks/ is not installed; looked in {looked})")


def _cmd_bench(a, interrupt) -> int:
    # the checkout this package runs from (src/asphaltfit/_src/cli/main.py), then the current folder
    script = _bench_script([Path(__file__).resolve().parents[4], Path.cwd()])
    if a.compare is not None and not Path(a.compare).is_file():
        raise UserError(a.compare, "no such bench.json to compare with")
    root = str(script.parents[1])  # benchmarks/ is a package of the checkout (run.py imports its siblings)
    if root not in sys.path:
        sys.path.insert(0, root)
    bench = importlib.import_module("benchmarks.run")
    extra = (["--quick"] if a.quick else []) + (["--compare", a.compare] if a.compare else [])
    return bench.main(["--out", a.out, *extra])


def _cmd_config_reference(a, interrupt) -> int:
    from asphaltfit._src.config.reference import reference_markdown, write_reference

    if a.write is None:
        print(reference_markdown(), end="")
    else:
        changed = write_reference(a.write)
        print(f"{'updated' if changed else 'unchanged'}: {terminal_text(a.write)}")
    return 0


COMMANDS = {
    "config-reference": _cmd_config_reference,
    "fit": _cmd_fit,
    "stats": _cmd_stats,
    "export": _cmd_export,
    "preview": _cmd_preview,
    "bench": _cmd_bench,
}


# The modules each verb runs on, imported during start-up (``interrupts.starting``).
_START_MODULES = {
    "fit": ("asphaltfit._src.fit.fit_loop", "asphaltfit._src.fit.batch"),
    "stats": ("asphaltfit._src.references.fingerprint",),
    "export": ("asphaltfit._src.export.textures",),
    "preview": ("asphaltfit._src.export.preview",),
    "bench": (),
    "config-reference": ("asphaltfit._src.config.reference",),
}
_EXPORT_MODULES = ("asphaltfit._src.export.textures", "asphaltfit._src.export.preview")  # a fit's textures and preview
_STARTING = "asphaltfit: interrupted while starting; nothing was written"
# Verbs whose steps allocate the same temporaries again and again (runtime/memory.py); bench times the fit step and
# the kernels as the fit command runs them (its exports and commands run in their own processes).
_LOOPS = ("fit", "batch", "bench")


def main(argv: list[str] | None = None) -> int:
    # Signals are taken at safe points from the first line (``interrupts.py``), start-up's imports included;
    # argparse's own exits pass through.
    with interrupts.deferred() as stop, _fewer_collections():
        try:
            with interrupts.starting(stop, _STARTING):
                args = _parser().parse_args(argv)
                programs = _start(args)
        except KeyboardInterrupt:
            print(_STARTING, file=sys.stderr)
            return 128 + (stop.signum or 2)
        with _own_warnings(), _keeping_programs(programs):
            code = _run(args, stop)
        if stop.requested and code == 0:  # the signal came after the last safe point: the outputs are complete
            print("asphaltfit: interrupted after the outputs were complete; they are written", file=sys.stderr)
            return 128 + stop.signum
        return code


def _start(args) -> Path | None:
    """Reproducible FFTs, the compilation cache and the imports of the verb's modules (JAX among them);
    returns the folder of the whole programs kept beside the compilation cache (``program_cache.py``),
    or None where the cache is off."""
    make_reproducible()  # before JAX creates its CPU client (xla_flags.py)
    warnings.simplefilter("default")
    if args.verb in _LOOPS:
        keep_freed_memory()  # before JAX creates its CPU client (runtime/memory.py)
    programs = None
    if not args.no_cache and args.verb != "config-reference":
        from asphaltfit._src.runtime.compile_cache import enable_compilation_cache

        folder = enable_compilation_cache()  # a second run of the same command loads what the first compiled
        programs = None if folder is None else folder / _PROGRAMS
    modules = _START_MODULES[args.verb]
    if args.verb == "fit" and not args.no_export:
        modules += _EXPORT_MODULES
    for module in modules:
        importlib.import_module(module)
    gc.freeze()  # the imported modules' objects: see _fewer_collections
    return programs


#: The whole programs' folder, inside the compilation cache's (``program_cache.py``).
_PROGRAMS = "programs"


def _keeping_programs(folder: Path | None):
    """``program_cache.using(folder)``, imported only where there is a folder (the module imports JAX)."""
    if folder is None:
        return contextlib.nullcontext()
    from asphaltfit._src.runtime import program_cache

    return program_cache.using(folder)


@contextlib.contextmanager
def _fewer_collections():
    """Python's cyclic garbage collector tuned for one command, and restored after it.

    Tracing JAX programs allocates objects by the hundred thousand, and at the default threshold (a young
    collection every 700 net allocations, a full one every 100 young) a warm ``fit`` ran some 700
    collections, 0.4-0.7 s of them. So: a young collection every 10,000, and the objects of the imports
    (some 150,000: JAX, NumPy, matplotlib) frozen once they are loaded (``_start``), so that full
    collections no longer walk them. Measured with ``gc.callbacks`` on a warm ``fit configs/asphalt.toml``:
    645 / 58 / 4 collections (young / middle / full) in 0.43-0.67 s -> 62 / 5 / 0 in 0.17 s; ``export``
    0.13-0.22 -> 0.05 s (the commands' wall times moved within this machine's noise).
    """
    threshold = gc.get_threshold()
    gc.set_threshold(10_000, *threshold[1:])
    try:
        yield
    finally:
        gc.set_threshold(*threshold)
        gc.unfreeze()


_PACKAGE = Path(__file__).resolve().parents[2]  # src/asphaltfit


@contextlib.contextmanager
def _own_warnings():
    """Our warnings print as ``asphaltfit: warning: ...``; another library's keep their own format
    (its file, line and category), so neither is mistaken for the other."""
    original = warnings.formatwarning

    def format_warning(message, category, filename, lineno, line=None):
        if Path(filename).resolve().is_relative_to(_PACKAGE):  # one line: a path in it is escaped
            return f"asphaltfit: warning: {terminal_text(message)}\n"
        return original(message, category, filename, lineno, line)

    warnings.formatwarning = format_warning
    try:
        yield
    finally:
        warnings.formatwarning = original


# Verbs with no safe points to check keep Python's handler (bench runs for minutes between any two
# points where it could stop).
_IMMEDIATE = ("bench",)


def _one_line(e: BaseException) -> str:
    """``WHERE: WHAT`` of a user error or an operating-system error (``PATH: the OS's reason``)."""
    if isinstance(e, OSError) and not isinstance(e, UserError):
        reason = e.strerror or errno.errorcode.get(e.errno or 0, "") or str(e) or type(e).__name__
        if e.filename is not None and e.filename2 is not None:
            return terminal_text(f"{e.filename} -> {e.filename2}: {reason}")
        return terminal_text(f"{e.filename}: {reason}" if e.filename is not None else reason)
    return terminal_text(e)


def _run(args, stop: interrupts.Interrupt) -> int:
    with interrupts.immediate() if args.verb in _IMMEDIATE else contextlib.nullcontext():
        try:
            return COMMANDS[args.verb](args, stop)
        except ConfigErrors as e:
            if len(e.problems) == 1:
                print(f"asphaltfit: error: {e.where}: {e.problems[0]}", file=sys.stderr)
                return 2
            print(f"asphaltfit: error: {e.where}: {len(e.problems)} problems", file=sys.stderr)
            for p in e.problems:
                print(f"  {p}", file=sys.stderr)
            return 2
        except (UserError, OSError) as e:  # OSError: a full disk, a read-only folder, a missing file
            print(f"asphaltfit: error: {_one_line(e)}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print("asphaltfit: interrupted; the old outputs are as they were", file=sys.stderr)
            return 128 + (stop.signum or 2)
        except MemoryError:
            print("asphaltfit: error: out of memory; try a smaller --size", file=sys.stderr)
            return 2
        except Exception:  # a bug in asphaltfit, not in the input: keep the traceback, say how to report it
            traceback.print_exc()
            print(
                f"asphaltfit: internal error: this is a bug in asphaltfit {__version__}, not a problem with your"
                " input; please report it with the command line, the config and the traceback above",
                file=sys.stderr,
            )
            return 1


def run() -> None:
    """The console script and ``python -m asphaltfit``: :func:`main`, then a quick exit.

    When ``main`` returns, every output is in place (written to a temporary file and renamed) and every
    thread of ours has ended. What is left is the interpreter's teardown: each module's objects and the
    C++ objects under JAX (the CPU client, its thread pools, the loaded programs) destroyed one by one,
    for memory the process is about to give back anyway. That took 0.15-0.25 s of every command: a warm
    ``export configs/asphalt.toml`` 1.67-1.83 s command to exit -> 1.52-1.59 s, ``preview`` 2.77-2.87 ->
    2.50-2.63 s (alternating runs, 2026-12-24). So the exit functions run (``atexit``: JAX's wait for its
    pending effects and its backends' shutdown, or a coverage tool's report), stdout and stderr are
    flushed, and the process ends with ``os._exit``. ``main`` itself returns normally, for callers in
    Python. Under a profiler, a tracer or a debugger (``cProfile``, ``coverage``, ``pdb``: a hook in
    ``sys.getprofile()`` or ``sys.gettrace()``) the process exits the usual way, so that the tool can
    write its report after the program."""
    code = main()
    if sys.gettrace() is not None or sys.getprofile() is not None:
        sys.exit(code)
    try:
        atexit._run_exitfuncs()  # CPython's runner of the registered functions, the one its shutdown calls
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # a closed pipe (``| head``) or a closed stream: nothing more to say
                pass
        os._exit(code or 0)  # as sys.exit takes a verb's None


if __name__ == "__main__":
    run()
