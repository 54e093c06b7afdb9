"""The house plan: one folder per concern, imports pointing down only, no circle.

Every import of the package counts, also those inside functions (a local import is how a
circle hides), except ``if TYPE_CHECKING:`` blocks (never run).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SRC = ROOT / "src" / "uam_pinn"

#: Package (or leaf module) -> what it may import of uam_pinn besides itself.
LEAVES = {"errors", "io"}
ALLOWED: dict[str, set[str]] = {
    "errors": set(),
    "io": {"errors"},
    "physics": set(LEAVES),
    "data": {"physics"} | LEAVES,
    "sim": {"physics", "data"} | LEAVES,
    "models": {"physics", "data"} | LEAVES,
    "training": {"models", "data", "physics", "sim"} | LEAVES,
    "evaluation": {"models", "data", "physics", "sim"} | LEAVES,
    "conflict": {"evaluation", "models", "data", "physics", "sim"} | LEAVES,
    "reporting": {"conflict", "evaluation", "models", "data", "physics", "sim"} | LEAVES,
    "serving": {"conflict", "evaluation", "models", "data", "physics"} | LEAVES,
    "pipeline": {"serving", "reporting", "conflict", "evaluation", "training", "models", "data",
                 "sim", "physics"} | LEAVES,
}


def _runtime_nodes(tree: ast.AST):
    """Every node outside ``if TYPE_CHECKING:`` blocks."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            stack.extend(node.orelse)
            continue
        yield node
        stack.extend(ast.iter_child_nodes(node))


def module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path, known: set[str]) -> set[str]:
    """Modules of uam_pinn that ``path`` imports (``from a import b`` -> ``a.b`` when that is a
    module)."""
    me = module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out: set[str] = set()
    for node in _runtime_nodes(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("uam_pinn"))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if not mod.startswith("uam_pinn"):
                continue
            for a in node.names:
                out.add(f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod)
    return {m for m in out if m != "uam_pinn"}


def graph() -> dict[str, set[str]]:
    files = sorted(SRC.rglob("*.py"))
    known = {module_name(f) for f in files}
    return {module_name(f): imports_of(f, known) for f in files}


def concern(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def upward_imports(g: dict[str, set[str]]) -> list[str]:
    bad = []
    for mod, deps in g.items():
        mine = concern(mod)
        if mine is None:  # the package __init__: lazy public names only (tests/test_repo.py)
            continue
        for dep in deps:
            theirs = concern(dep)
            if theirs is not None and theirs != mine and theirs not in ALLOWED[mine]:
                bad.append(f"{mod} imports {dep}")
    return sorted(bad)


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Import circles between modules (Tarjan's strongly connected components)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g.get(v, ()):
            if w not in g:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in g.get(v, ()):
                found.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return found


def test_every_module_belongs_to_a_known_concern() -> None:
    g = graph()
    strays = sorted(m for m in g if concern(m) is not None and concern(m) not in ALLOWED)
    assert not strays, f"modules outside the house plan: {strays}"


def test_imports_point_down_only() -> None:
    bad = upward_imports(graph())
    assert not bad, "imports against the house plan:\n" + "\n".join(bad)


def test_no_import_circle() -> None:
    assert cycles(graph()) == []


def test_no_package_imports_the_params_model_or_tracking() -> None:
    g = graph()
    bad = sorted(f"{m} imports {d}" for m, deps in g.items() for d in deps
                 if concern(m) not in (None, "pipeline") and concern(d) == "pipeline")
    assert not bad, bad


# ---- the checks themselves can fail

def test_an_upward_import_is_caught(tmp_path: Path) -> None:
    g = graph()
    g["uam_pinn.physics.eom"] = g["uam_pinn.physics.eom"] | {"uam_pinn.models.pinn"}
    assert upward_imports(g) == ["uam_pinn.physics.eom imports uam_pinn.models.pinn"]


def test_a_circle_hidden_in_a_function_is_caught(tmp_path: Path) -> None:
    pkg = tmp_path / "uam_pinn" / "models"
    pkg.mkdir(parents=True)
    (pkg / "a.py").write_text("from uam_pinn.models.b import x\n")
    (pkg / "b.py").write_text("def f():\n    from uam_pinn.models import a\n")
    known = {"uam_pinn.models.a", "uam_pinn.models.b"}
    g = {}
    for name in ("a", "b"):
        path = pkg / f"{name}.py"
        rel_mod = f"uam_pinn.models.{name}"
        tree_imports = set()
        for node in _runtime_nodes(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                for a in node.names:
                    full = f"{node.module}.{a.name}"
                    tree_imports.add(full if full in known else node.module)
        g[rel_mod] = tree_imports
    assert cycles(g) == [["uam_pinn.models.a", "uam_pinn.models.b"]]


@pytest.mark.parametrize("package", sorted(p.name for p in SRC.iterdir()
                                           if p.is_dir() and (p / "__init__.py").exists()))
def test_each_package_says_what_it_owns_and_may_import(package: str) -> None:
    doc = ast.get_docstring(ast.parse((SRC / package / "__init__.py").read_text()))
    assert doc and "import" in doc, f"{package}/__init__.py: docstring must say what it may import"
