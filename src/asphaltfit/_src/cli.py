"""The ``asphaltfit`` command line: a thin layer over the Python API.

User errors (a bad config key, a missing or corrupt image, NaN in a reference) print one line
``asphaltfit: error: WHERE: WHAT`` and exit with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import warnings
from pathlib import Path

from asphaltfit import __version__
from asphaltfit._src.errors import ConfigErrors, UserError
from asphaltfit._src.summary import describe_outputs, next_step

# Each verb's examples, run in this order in a fresh clone by tests/test_examples.py (exit 0, no
# warning): every path they read is in the repository or written by an earlier example.
EPILOG = {
    "fit": "example:\n  asphaltfit fit configs/asphalt.toml --out out/fit\n"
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
    "  asphaltfit config-reference --write README.md   # refresh the README's section",
}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="asphaltfit",
        description="Fit procedural simplex-noise asphalt textures to real scans, with JAX gradients.",
        epilog="run 'asphaltfit VERB --help' for a verb's options and an example",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"asphaltfit {__version__}")
    sub = p.add_subparsers(dest="verb", metavar="VERB")
    sub.required = True

    def verb(name, help):
        return sub.add_parser(
            name, help=help, description=help, epilog=EPILOG[name], formatter_class=argparse.RawDescriptionHelpFormatter
        )

    f = verb("fit", "fit a config's octave coefficients to a reference's statistics")
    f.add_argument("config")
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
    f.add_argument("--steps", type=int, help="optimizer steps (default: fit.steps)")
    f.add_argument("--size", type=int, help="fitting resolution in pixels (default: fit.size)")
    f.add_argument("--out", default="out/fit", help="output folder (default: out/fit)")
    f.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    f.add_argument("--no-export", action="store_true", help="skip height/normal/render/preview images")
    f.add_argument("--quiet", action="store_true", help="no progress bar")

    s = verb("stats", "measure an image's statistics and write them as a fingerprint JSON")
    s.add_argument("image")
    s.add_argument("--kind", choices=("height", "normal", "photo"), required=True)
    s.add_argument("--out", required=True, help="the fingerprint JSON to write")
    s.add_argument("--sizes", default="256,512,1024", help="pixel sizes to measure at (default 256,512,1024)")
    s.add_argument("--licence", default="unknown")
    s.add_argument("--author", default="unknown")
    s.add_argument("--material", default="unknown")
    s.add_argument("--tile-size-m", type=float, help="real-world size of the image, metres")
    s.add_argument("--convention", choices=("opengl", "directx"), default="opengl", help="normal maps only")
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

    r = verb("config-reference", "print the config reference (every table and key) generated from the validator")
    r.add_argument("--write", metavar="README", help="replace the reference section of this Markdown file instead")
    return p


def _cmd_fit(a) -> int:
    from asphaltfit._src.config import load_config
    from asphaltfit._src.fit_loop import run_fit
    from asphaltfit._src.images import guess_kind
    from asphaltfit._src.references import is_fingerprint

    cfg = load_config(a.config)
    if a.steps is not None and a.steps < 1:
        raise UserError("--steps", f"expected a positive integer, got {a.steps}")
    if a.size is not None and not 16 <= a.size <= 8192:
        raise UserError("--size", f"expected 16..8192 pixels, got {a.size}")
    if a.reference is not None and (Path(a.reference).is_dir() or any(c in a.reference for c in "*?[")):
        return _batch_fit(cfg, a)
    if a.reference is not None and not Path(a.reference).exists():
        raise UserError(a.reference, "reference not found")
    kind = a.kind
    if a.reference is not None and kind is None and not is_fingerprint(a.reference):
        kind, why = guess_kind(a.reference)
        print(f"asphaltfit: {a.reference}: taken as a {kind} ({why}); --kind overrides", file=sys.stderr)
    if a.reference is None and kind is not None:
        raise UserError("--kind", "says what --reference is; give --reference too")
    result = run_fit(
        cfg,
        a.out,
        steps=a.steps,
        size=a.size,
        reference=a.reference,
        kind=kind,
        resume=a.resume,
        progress=not a.quiet,
    )
    out = Path(a.out)
    h = result.history
    if h:
        first, last = h[0], h[-1]
        names = [k for k in last if k not in ("step", "loss", "seconds")]
        print(f"fit: {result.steps} steps in {result.seconds:.1f} s; loss {first['loss']:.4g} -> {last['loss']:.4g}")
        for n in names:
            print(f"  {n:32s} {first[n]:10.4g} -> {last[n]:10.4g}")
    if result.stopped:
        print(f"asphaltfit: {result.stopped}", file=sys.stderr)
    written = [out / "fitted.toml", out / "history.csv", out / "checkpoint.npz"]
    if result.photo is not None:
        written.append(result.photo)
    if not a.no_export and not result.interrupted:
        written += _export_after_fit(out, a)
    _print_written(written, next_line=next_step(out / "fitted.toml") if not result.interrupted else "")
    if result.interrupted:
        print("asphaltfit: interrupted; kept what was reached (continue with --resume)", file=sys.stderr)
        return 130
    return 1 if result.stopped else 0


def _batch_fit(cfg, a) -> int:
    import jax

    from asphaltfit._src.batch import expand_references, run_batch_fit

    if os.environ.get("ASPHALTFIT_DISTRIBUTED") == "1":
        jax.distributed.initialize()  # coordinator, process count and id from the environment
    refs = expand_references(a.reference)
    res = run_batch_fit(cfg, refs, a.out, steps=a.steps, size=a.size, progress=not a.quiet)
    for name in res["names"]:
        h = res["history"][name]
        if h:
            print(f"{name}: loss {h[0]['loss']:.4g} -> {h[-1]['loss']:.4g} ({len(h)} steps)")
        print(f"wrote {Path(a.out) / name / 'fitted.toml'}")
    return 0


def _print_written(paths, *, next_line: str = "") -> None:
    """The files a verb wrote (path, pixels, what), then the next step if there is one."""
    lines = describe_outputs(paths)
    print(f"wrote {len(lines)} file{'s' if len(lines) != 1 else ''}:")
    print("\n".join(lines))
    if next_line:
        print(next_line)


def _export_after_fit(out: Path, a) -> list[Path]:
    """Textures and a preview beside fitted.toml: before = seed.toml beside the config, else the config."""
    from asphaltfit._src.config import load_config
    from asphaltfit._src.export import export_textures
    from asphaltfit._src.preview import write_preview

    fitted = load_config(out / "fitted.toml")
    paths = export_textures(fitted, out, progress=not a.quiet)
    seed_path = Path(a.config).resolve().parent / "seed.toml"
    before = load_config(seed_path if seed_path.exists() else a.config)
    ref = a.reference
    if ref is None and fitted.fit and fitted.fit.targets:
        ref = fitted.fit.targets[0].reference
    preview = write_preview(
        out / "preview.png", fitted, reference=ref, compare=before, history=out / "history.csv", progress=not a.quiet
    )
    return [*paths.values(), preview]


def _cmd_stats(a) -> int:
    from asphaltfit._src.fingerprint import fingerprint_from_image, write_fingerprint

    try:
        sizes = tuple(int(s) for s in a.sizes.split(",") if s.strip())
    except ValueError:
        raise UserError("--sizes", f"expected comma-separated integers, got {a.sizes!r}") from None
    prov = {
        "source": os.path.basename(a.image),
        "licence": a.licence,
        "author": a.author,
        "material": a.material,
        "tile_size_m": a.tile_size_m,
    }
    fp = fingerprint_from_image(
        a.image, kind=a.kind, sizes=sizes, provenance=prov, convention=a.convention, progress=not a.quiet
    )
    write_fingerprint(a.out, fp)
    print(f"wrote {a.out} ({a.kind}, sizes {', '.join(map(str, sizes))})")
    return 0


def _cmd_export(a) -> int:
    from asphaltfit._src.config import load_config
    from asphaltfit._src.export import export_textures

    cfg = load_config(a.config)
    if a.size is not None and not 4 <= a.size <= 65536:
        raise UserError("--size", f"expected 4..65536 pixels, got {a.size}")
    paths = export_textures(
        cfg,
        a.out,
        size=a.size,
        height_bits=a.height_bits,
        normal_convention=a.normal_convention,
        glsl=a.glsl,
        gltf=a.gltf,
        blender=a.blender,
        render_size=None if a.render_size is None else _width_by_height(a.render_size, "--render-size"),
        progress=not a.quiet,
    )
    _print_written(paths.values())
    return 0


def _width_by_height(text: str, flag: str) -> tuple[int, int]:
    """``"640x480"`` -> ``(640, 480)``."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise UserError(flag, f"expected WIDTHxHEIGHT in pixels, e.g. 640x480, got {text!r}")
    return int(parts[0]), int(parts[1])


def _cmd_preview(a) -> int:
    from asphaltfit._src.config import load_config
    from asphaltfit._src.preview import write_preview

    cfg = load_config(a.config)
    compare = load_config(a.compare) if a.compare else None
    if a.reference is not None and not Path(a.reference).exists():
        raise UserError(a.reference, "reference not found")
    if a.history is not None and not Path(a.history).exists():
        raise UserError(a.history, "history not found")
    write_preview(
        a.out, cfg, reference=a.reference, compare=compare, history=a.history, size=a.size, progress=not a.quiet
    )
    _print_written([a.out])
    return 0


def _cmd_bench(a) -> int:
    try:
        from benchmarks.run import main as bench_main  # the repo's benchmarks/ folder
    except ImportError:
        root = Path(__file__).resolve().parents[3]
        sys.path.insert(0, str(root))
        try:
            from benchmarks.run import main as bench_main
        except ImportError:
            raise UserError("bench", f"benchmarks/ not found beside the package (looked in {root})") from None
    return bench_main(["--out", a.out] + (["--quick"] if a.quick else []))


def _cmd_config_reference(a) -> int:
    from asphaltfit._src.config_reference import reference_markdown, write_reference

    if a.write is None:
        print(reference_markdown(), end="")
    else:
        changed = write_reference(a.write)
        print(f"{'updated' if changed else 'unchanged'}: {a.write}")
    return 0


COMMANDS = {
    "config-reference": _cmd_config_reference,
    "fit": _cmd_fit,
    "stats": _cmd_stats,
    "export": _cmd_export,
    "preview": _cmd_preview,
    "bench": _cmd_bench,
}


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    warnings.simplefilter("default")
    with _own_warnings():
        return _run(args)


_PACKAGE = Path(__file__).resolve().parents[1]  # src/asphaltfit


@contextlib.contextmanager
def _own_warnings():
    """Our warnings print as ``asphaltfit: warning: ...``; another library's keep their own format
    (its file, line and category), so neither is mistaken for the other."""
    original = warnings.formatwarning

    def format_warning(message, category, filename, lineno, line=None):
        if Path(filename).resolve().is_relative_to(_PACKAGE):
            return f"asphaltfit: warning: {message}\n"
        return original(message, category, filename, lineno, line)

    warnings.formatwarning = format_warning
    try:
        yield
    finally:
        warnings.formatwarning = original


def _run(args) -> int:
    try:
        return COMMANDS[args.verb](args)
    except ConfigErrors as e:
        if len(e.problems) == 1:
            print(f"asphaltfit: error: {e.where}: {e.problems[0]}", file=sys.stderr)
            return 2
        print(f"asphaltfit: error: {e.where}: {len(e.problems)} problems", file=sys.stderr)
        for p in e.problems:
            print(f"  {p}", file=sys.stderr)
        return 2
    except UserError as e:
        print(f"asphaltfit: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("asphaltfit: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
