"""The package's layout rules, checked on the source with ``ast``: every module lives in a layer folder,
each layer imports only the layers :data:`MAY_IMPORT` allows (and its ``__init__`` says so), no import
cycles between modules or layers, nothing in ``src`` imports ``benchmarks``, and no module imports another
module's underscore names (a private helper another module needs belongs in that module's public surface
or in a shared lower module)."""

from __future__ import annotations

import ast
import importlib
import os
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "asphaltfit"

#: layer (a folder of ``src/asphaltfit/_src``) -> the layers its modules may import, besides its own.
#: The pipeline reads bottom to top; ``fit`` and ``export`` are peers, neither imports the other.
MAY_IMPORT: dict[str, set[str]] = {
    "core": set(),
    "io": {"core"},
    "runtime": {"core", "io"},
    "noise": {"core"},
    "texture": {"core", "runtime", "noise"},
    "stats": {"core", "runtime"},
    "references": {"core", "io", "runtime", "stats", "texture"},
    "config": {"core", "io", "noise", "texture", "stats"},
    "fit": {"core", "io", "runtime", "noise", "texture", "stats", "references", "config"},
    "export": {"core", "io", "runtime", "noise", "texture", "stats", "references", "config"},
    "cli": {"core", "io", "runtime", "noise", "texture", "stats", "references", "config", "fit", "export"},
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> list[tuple[str, tuple[str, ...], int]]:
    """(imported module, imported names, line) of every asphaltfit import in ``path``, nested ones included."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("asphaltfit"):
            out.append((node.module, tuple(a.name for a in node.names), node.lineno))
        elif isinstance(node, ast.Import):
            out.extend((a.name, (), node.lineno) for a in node.names if a.name.startswith("asphaltfit"))
    return out


def _graph() -> dict[str, set[str]]:
    modules = {_module_name(p): p for p in SRC.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        for module, names, _ in _imports(path):
            for target in [module] + [f"{module}.{n}" for n in names]:
                if target in modules and target != name:
                    graph[name].add(target)
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules, or None (depth-first search with colours)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return stack[stack.index(n) :] + [n]
            if n not in state and (found := visit(n)):
                return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_no_import_cycles():
    graph = _graph()
    # the package's public face imports everything; only cycles among the private modules matter
    private = {m: {n for n in deps if n != "asphaltfit"} for m, deps in graph.items() if m != "asphaltfit"}
    assert _cycle(private) is None, f"import cycle: {' -> '.join(_cycle(private))}"


def test_cycle_finder_finds_a_planted_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_no_cross_module_underscore_imports():
    bad = []
    for path in SRC.rglob("*.py"):
        for module, names, line in _imports(path):
            private = [n for n in names if n.startswith("_") and n != "__version__"]
            if private:
                bad.append(f"{path.relative_to(SRC.parent)}:{line} imports {private} from {module}")
        # attribute reach-ins: module_alias._name, where module_alias is an imported asphaltfit module
        tree = ast.parse(path.read_text())
        aliases = {
            (a.asname or a.name)
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("asphaltfit")
            for a in node.names
            if (SRC.parent / node.module.replace(".", "/") / f"{a.name}.py").exists()
        }
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in aliases
                and node.attr.startswith("_")
            ):
                bad.append(f"{path.relative_to(SRC.parent)}:{node.lineno} reaches into {node.value.id}.{node.attr}")
    assert not bad, "\n".join(bad)


def test_every_private_module_is_reached_from_the_public_face():
    graph = _graph()
    seen, todo = set(), ["asphaltfit", "asphaltfit._src.cli.main", "asphaltfit.__main__"]  # the entry points
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo.extend(graph.get(m, ()))
    packages = {m for m in graph if (SRC.parent / m.replace(".", "/") / "__init__.py").is_file()}
    orphans = sorted(m for m in graph if m not in seen and m not in packages)
    assert not orphans, f"modules nothing imports: {orphans}"


def test_the_lazy_public_face_lists_what_it_imports_for_type_checkers():
    """``asphaltfit/__init__.py`` loads its names on first use from ``_PUBLIC``; its ``TYPE_CHECKING`` imports
    (what type checkers and the import graph above see) must name the same modules and names, and every
    public name must resolve to the private module's object."""
    import asphaltfit

    imported: dict[str, tuple[str, ...]] = {}
    for module, names, _ in _imports(SRC / "__init__.py"):
        imported[module.removeprefix("asphaltfit._src.")] = names
    assert imported == asphaltfit._PUBLIC
    assert sorted(asphaltfit.__all__) == sorted([*asphaltfit._MODULE_OF, "__version__"])
    for name, module in asphaltfit._MODULE_OF.items():
        assert getattr(asphaltfit, name) is getattr(importlib.import_module(f"asphaltfit._src.{module}"), name)


def test_the_command_line_imports_nothing_heavy_before_main():
    """``python -m asphaltfit`` must reach ``cli.main`` (which takes Ctrl-C) before JAX, NumPy or Pillow load."""
    code = "import sys, asphaltfit._src.cli.main; print(sorted(m for m in ('jax', 'numpy', 'PIL') if m in sys.modules))"
    env = {**os.environ, "PYTHONPATH": str(SRC.parent)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    assert out.stdout.strip() == "[]", out.stdout


def _layer(module: str) -> str | None:
    """``asphaltfit._src.LAYER[.module]`` -> LAYER; None for the public face and ``asphaltfit._src``."""
    parts = module.split(".")
    return parts[2] if len(parts) > 2 and parts[:2] == ["asphaltfit", "_src"] else None


def test_every_module_lives_in_a_layer_folder():
    private = SRC / "_src"
    loose = sorted(p.name for p in private.glob("*.py") if p.name != "__init__.py")
    assert not loose, f"modules outside a layer folder (move them into one of {sorted(MAY_IMPORT)}): {loose}"
    folders = {p.name for p in private.iterdir() if p.is_dir() and p.name != "__pycache__"}
    assert folders == set(MAY_IMPORT), f"folders without a rule, or rules without a folder: {folders ^ set(MAY_IMPORT)}"
    nested = sorted(str(p.relative_to(private)) for p in private.glob("*/*/*.py"))
    assert not nested, f"one level of layer folders only: {nested}"


def _layer_violations(path: Path, layer: str) -> list[str]:
    """Each import in ``path`` (a module of ``layer``) of a layer that :data:`MAY_IMPORT` does not allow."""
    bad = []
    for module, names, line in _imports(path):
        if module == "asphaltfit" and layer == "cli":
            continue  # the command line reads __version__ from the public face
        # ``from asphaltfit._src import LAYER`` names the layers it imports
        targets = set(names) if module == "asphaltfit._src" else {_layer(module)}
        for target in targets:
            if target is None or (target != layer and target not in MAY_IMPORT[layer]):
                allowed = sorted(MAY_IMPORT[layer])
                bad.append(f"{path.name}:{line}: layer {layer} imports {module} ({target}); it may import {allowed}")
    return bad


def test_each_layer_imports_only_the_layers_below_it():
    bad = []
    for path in sorted((SRC / "_src").rglob("*.py")):
        layer = _layer(_module_name(path))
        if layer is not None:
            bad += [f"{path.parent.name}/{v}" for v in _layer_violations(path, layer)]
    assert not bad, "\n".join(bad)


def test_the_layer_rules_have_no_cycle_and_say_what_the_folders_say():
    assert _cycle({layer: set(deps) for layer, deps in MAY_IMPORT.items()}) is None
    for layer, deps in MAY_IMPORT.items():
        doc = ast.get_docstring(ast.parse((SRC / "_src" / layer / "__init__.py").read_text()))
        assert doc and len(doc.splitlines()) == 3, f"{layer}/__init__.py: a three-line docstring"
        said = doc.splitlines()[-1]
        assert said.startswith("May import: "), f"{layer}/__init__.py's last line says what it may import"
        named = {w.strip(" .,") for w in said.removeprefix("May import: ").split(".")[0].split(",")}
        if named == {"nothing in asphaltfit"}:
            named = set()
        elif named == {"every layer"}:
            named = set(MAY_IMPORT) - {layer}
        assert named == deps, f"{layer}/__init__.py says {sorted(named)}, tests/test_layout.py says {sorted(deps)}"


def test_the_layer_check_finds_a_planted_violation(tmp_path):
    planted = tmp_path / "m.py"
    planted.write_text("from asphaltfit._src.config import validate\nfrom asphaltfit._src.core import errors\n")
    assert len(_layer_violations(planted, "texture")) == 1 and "layer texture imports" in _layer_violations(
        planted, "texture"
    )[0]
    assert _layer_violations(planted, "fit") == []
    planted.write_text("import os\nimport benchmarks.run\nfrom benchmarks import commands\n")
    assert _benchmark_imports(planted) == [2, 3]


def _benchmark_imports(path: Path) -> list[int]:
    lines = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "benchmarks":
            lines.append(node.lineno)
        elif isinstance(node, ast.Import) and any(a.name.split(".")[0] == "benchmarks" for a in node.names):
            lines.append(node.lineno)
    return lines


def test_nothing_in_src_imports_benchmarks():
    """``benchmarks/`` is the repository's, not the package's (a wheel has none): no import statement of it in
    ``src`` (``asphaltfit bench`` loads it from a checkout at run time, or says it needs one)."""
    bad = [f"{p.relative_to(SRC.parent)}:{n}" for p in sorted(SRC.rglob("*.py")) for n in _benchmark_imports(p)]
    assert not bad, bad
