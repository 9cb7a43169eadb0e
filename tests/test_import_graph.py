"""The shape of the imports: no circle of modules that import each other (at module level or
inside a function, where a circle used to hide), environments that never import JAX, and no
module too long to read.

The graph is read from the source with ``ast``, so it sees every import statement, also those
that a run never reaches; an import by a computed name (``importlib.import_module``) is not seen.
"""
from __future__ import annotations

import ast
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("envs", "ltdt_jax", "experiments")
JAX_FREE = ("jax", "jaxlib", "flax", "optax", "orbax")  # envs/ imports none of them
MAX_LINES = 450
LINE_CHECKED = ("ltdt_jax", "experiments")  # no module of these over MAX_LINES


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def project_modules(root: Path) -> dict[str, Path]:
    """{dotted module name: file} of every module of ``PACKAGES`` under ``root``."""
    return {module_name(p, root): p for package in PACKAGES for p in sorted((root / package).rglob("*.py"))}


def imported_names(path: Path, name: str) -> list[str]:
    """The dotted names that the module ``name`` at ``path`` imports anywhere in its body, at
    module level or inside a function (``from X import Y`` gives ``X.Y``, Y a module or a name)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the module's package, one level up per extra dot
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            out += [f"{base}.{alias.name}" for alias in node.names]
    return out


def import_graph(root: Path) -> dict[str, set[str]]:
    """{module: the project modules it imports}, each import resolved to the longest dotted
    prefix that is a project module (``from ltdt_jax import train`` -> ``ltdt_jax.train``,
    ``from ltdt_jax.data import Dataset`` -> ``ltdt_jax.data``). The packages' ``__init__``
    modules that Python runs on the way are not edges unless imported by name."""
    modules = project_modules(root)
    graph = {}
    for name, path in modules.items():
        edges = set()
        for imported in imported_names(path, name):
            parts = imported.split(".")
            for n in range(len(parts), 0, -1):
                candidate = ".".join(parts[:n])
                if candidate in modules:
                    edges.add(candidate)
                    break
        graph[name] = edges - {name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected parts of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                part.add(w)
                if w == v:
                    break
            if len(part) > 1:
                found.append(frozenset(part))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def cycle_problems(graph: dict[str, set[str]]) -> list[str]:
    """Every cycle of ``graph``, as a message."""
    return [f"import cycle among {sorted(c)}: cut it at its seam (no import inside a function to dodge it)"
            for c in cycles(graph)]


def test_no_import_cycles():
    problems = cycle_problems(import_graph(ROOT))
    assert not problems, "\n".join(problems)


def _all_but_python(folder: str, names: list[str]) -> list[str]:
    return [n for n in names if n == "__pycache__" or not (n.endswith(".py") or (Path(folder) / n).is_dir())]


def test_a_planted_cycle_is_found(tmp_path):
    """The check can fail: a copy of the packages in which errors.py imports train (which
    imports errors), inside a function as a circle used to hide, has that cycle reported."""
    for package in PACKAGES:
        shutil.copytree(ROOT / package, tmp_path / package, ignore=_all_but_python)
    assert cycle_problems(import_graph(tmp_path)) == cycle_problems(import_graph(ROOT))
    errors = tmp_path / "ltdt_jax" / "errors.py"
    errors.write_text(errors.read_text() + "\n\ndef _planted():\n    from ltdt_jax import train  # noqa: F401\n")
    planted = [c for c in cycles(import_graph(tmp_path)) if {"ltdt_jax.errors", "ltdt_jax.train"} <= c]
    assert planted, "the planted cycle ltdt_jax.errors -> ltdt_jax.train -> ltdt_jax.errors was not found"
    assert any("ltdt_jax.errors" in p and "ltdt_jax.train" in p for p in cycle_problems(import_graph(tmp_path)))


def test_the_graph_resolves_every_kind_of_import(tmp_path):
    """``import a.b``, ``from a import b`` (b a module), ``from a.b import name``, a relative
    import and one inside a function all become edges to the module meant."""
    for package in PACKAGES:
        (tmp_path / package).mkdir()
        (tmp_path / package / "__init__.py").write_text("")
    (tmp_path / "envs" / "sub").mkdir()
    (tmp_path / "envs" / "sub" / "__init__.py").write_text("from .rules import X\n")
    (tmp_path / "envs" / "sub" / "rules.py").write_text("X = 1\n")
    (tmp_path / "ltdt_jax" / "a.py").write_text("import ltdt_jax.b\nfrom ltdt_jax import c\n"
                                                "def f():\n    from envs.sub.rules import X\n")
    (tmp_path / "ltdt_jax" / "b.py").write_text("import numpy\n")
    (tmp_path / "ltdt_jax" / "c.py").write_text("from envs import sub\n")
    graph = import_graph(tmp_path)
    assert graph["ltdt_jax.a"] == {"ltdt_jax.b", "ltdt_jax.c", "envs.sub.rules"}
    assert graph["ltdt_jax.c"] == {"envs.sub"}
    assert graph["envs.sub"] == {"envs.sub.rules"}
    assert graph["ltdt_jax.b"] == set()


def test_environments_never_import_jax():
    bad = []
    for name, path in project_modules(ROOT).items():
        if name.split(".")[0] == "envs":
            bad += [f"{path.relative_to(ROOT)} imports {m}" for m in imported_names(path, name)
                    if m.split(".")[0] in JAX_FREE]
    assert not bad, "environments in envs/ never import JAX: " + "; ".join(sorted(set(bad)))


def test_no_module_is_too_long_to_read():
    long = []
    for package in LINE_CHECKED:
        for path in sorted((ROOT / package).rglob("*.py")):
            lines = len(path.read_text().splitlines())
            if lines > MAX_LINES:
                long.append(f"{path.relative_to(ROOT)} ({lines} lines)")
    assert not long, f"modules over {MAX_LINES} lines: split them by what they do: {', '.join(long)}"
