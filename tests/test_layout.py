"""The package's layout rules, checked on the source with ``ast``: no import cycles between modules, and
no module importing another module's underscore names (a private helper another module needs belongs in
that module's public surface or in a shared lower module)."""

from __future__ import annotations

import ast
import importlib
import os
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "asphaltfit"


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
