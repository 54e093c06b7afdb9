"""Repository conventions: README set-up commands, CI entry point, lock file, .gitignore, and
the stage <-> dvc.yaml contract (params only via load_params, imported code listed in deps).
"""

from __future__ import annotations

import ast
import importlib.metadata
import re
import subprocess
import tomllib
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
STAGES_DIR = REPO / "stages"
SRC = REPO / "src"
PKG = "uam_pinn"


def _dvc_stages() -> dict[str, dict]:
    return yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]


def _stage_script(stage: dict) -> Path:
    m = re.search(r"\bpython3?\s+(stages/\S+\.py)", stage["cmd"])
    assert m, f"cmd does not run a stages/*.py script: {stage['cmd']!r}"
    return REPO / m.group(1)


STAGE_NAMES = sorted(_dvc_stages())


# --------------------------------------------------------------------------- README / CI
def _readme_code_lines() -> list[str]:
    """Lines of indented code blocks and fenced blocks, stripped."""
    lines, fenced = [], False
    for line in (REPO / "README.md").read_text().splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        if fenced or line.startswith(("    ", "\t")):
            lines.append(line.strip())
    return lines


def _setup_commands() -> list[str]:
    return [ln for ln in _readme_code_lines() if ln.startswith("python3 -m venv")]


def test_readme_has_exactly_two_setup_commands() -> None:
    cmds = _setup_commands()
    assert len(cmds) == 2, cmds
    assert sum(c.endswith("&& dvc repro") for c in cmds) == 1, cmds
    assert sum(c.endswith("&& pytest") for c in cmds) == 1, cmds
    pins = _lock()
    for c in cmds:  # a fresh machine: uv and torch by pip, the pinned lock by uv, the package
        m = re.search(r"&& pip install -q uv==(\S+) torch==(\S+) && ", c)
        assert m, c  # pip: uv, and torch from pip's own configuration (the local CPU build)
        assert m.groups() == (pins["uv"], pins["torch"]), (m.groups(), "requirements.lock")
        assert "&& uv pip install -q --compile-bytecode -r requirements.lock && " in c, c
        assert "&& uv pip install -q --no-deps -e . && " in c, c


def test_ci_runs_the_readme_test_command_verbatim() -> None:
    test_cmd = next(c for c in _setup_commands() if c.endswith("pytest"))
    ci = REPO / ".ci" / "run"
    lines = [ln.strip() for ln in ci.read_text().splitlines()]
    assert lines[0].startswith("#!"), "no shebang"
    assert test_cmd in lines, f"{test_cmd!r} not a line of .ci/run"
    mode = subprocess.run(["git", "ls-files", "-s", ".ci/run"], cwd=REPO, capture_output=True,
                          text=True, check=True).stdout.split()
    assert mode and mode[0] == "100755", f".ci/run is not executable in git: {mode}"
    # Its exit status is the test command's (not swallowed by `set +e` or `|| true`).
    before, after = lines[:lines.index(test_cmd)], lines[lines.index(test_cmd) + 1:]
    if "set +e" in before:
        assert after and after[0] == "rc=$?" and "exit $rc" in after, after
    assert not any("|| true" in ln or "|| :" in ln for ln in lines)


# --------------------------------------------------------------------------- lock file
_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([A-Za-z0-9][A-Za-z0-9.+!_-]*)$")


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _lock() -> dict[str, str]:
    pins: dict[str, str] = {}
    for n, line in enumerate((REPO / "requirements.lock").read_text().splitlines(), 1):
        assert _PIN.match(line), f"requirements.lock:{n}: not 'name==version': {line!r}"
        name, version = _PIN.match(line).groups()  # type: ignore[union-attr]
        assert _norm(name) not in pins, f"requirements.lock:{n}: {name} pinned twice"
        pins[_norm(name)] = version
    return pins


def test_lock_every_line_pinned_and_torch_2_13() -> None:
    pins = _lock()
    assert pins.get("torch") == "2.13.0"
    assert len(pins) > 20


def test_lock_covers_pyproject_and_test_tools() -> None:
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    reqs = list(meta["dependencies"]) + [r for extra in meta.get("optional-dependencies", {})
                                         .values() for r in extra]
    pins = _lock()
    for req in reqs:
        name = _norm(re.match(r"[A-Za-z0-9._-]+", req).group(0))  # type: ignore[union-attr]
        assert name in pins, f"{req} (pyproject) is not pinned in requirements.lock"
    # The README's test command installs only the lock, then runs pytest.
    for tool in ("pytest", "hypothesis", "pytest-timeout"):
        assert tool in pins, tool


def test_venv_matches_lock() -> None:
    """The environment the tests run in is the locked one (local build tags like +cpu aside)."""
    wrong = []
    for name, version in _lock().items():
        try:
            installed = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            wrong.append(f"{name}: not installed")
            continue
        if installed.split("+")[0] != version:
            wrong.append(f"{name}: {installed} != {version}")
    assert not wrong, wrong


# --------------------------------------------------------------------------- .gitignore
def _ignored(path: str) -> bool:
    res = subprocess.run(["git", "check-ignore", "-q", "--no-index", path], cwd=REPO)
    assert res.returncode in (0, 1), f"git check-ignore failed for {path}"
    return res.returncode == 0


@pytest.mark.parametrize("path", ["mlflow.db", "mlflow.db.lock", "mlruns/", "mlruns/0/meta.yaml",
                                  "mlartifacts/x/artifacts/f.png", "data/raw/",
                                  "data/raw/segments.parquet", "models/", "models/pinn/shard0.pt",
                                  ".venv/bin/python"])
def test_gitignore_ignores(path: str) -> None:
    assert _ignored(path), path


@pytest.mark.parametrize("path", ["dvc.lock", "params.yaml", "reports/metrics/simulate.json",
                                  "reports/tables/extra_dataset.md",
                                  "reports/figures/fig02_profiles.png",
                                  "src/uam_pinn/pipeline/params.py",
                                  "stages/simulate.py"])
def test_gitignore_keeps_committed_files(path: str) -> None:
    # Small report files are committed so readers see results without running anything.
    assert not _ignored(path), path


# --------------------------------------------------------------------------- stage scripts
def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


def _stage_files() -> list[Path]:
    return sorted(STAGES_DIR.glob("*.py"))


FORBIDDEN_READERS = ("yaml", "ruamel", "omegaconf", "hydra", "dvc.api", "dvc")


@pytest.mark.parametrize("path", _stage_files(), ids=lambda p: p.name)
def test_stage_reads_params_only_via_load_params(path: Path) -> None:
    tree = _tree(path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                assert a.name.split(".")[0] not in FORBIDDEN_READERS, f"{path.name}: import {a.name}"
        elif isinstance(node, ast.ImportFrom) and node.module:
            assert node.module.split(".")[0] not in FORBIDDEN_READERS, (
                f"{path.name}: from {node.module} import ...")
    docstrings = {id(n.body[0].value) for n in ast.walk(tree)
                  if isinstance(n, (ast.Module, ast.FunctionDef, ast.ClassDef))
                  and n.body and isinstance(n.body[0], ast.Expr)}
    help_strings = {id(kw.value) for n in ast.walk(tree) if isinstance(n, ast.Call)
                    for kw in n.keywords if kw.arg in ("help", "description")}
    for node in ast.walk(tree):
        if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                and "params.yaml" in node.value):
            assert id(node) in docstrings | help_strings, (
                f"{path.name}:{node.lineno}: literal 'params.yaml' (paths come from dvc.yaml)")
    uses_params_opt = any(isinstance(n, ast.Constant) and n.value == "--params"
                          for n in ast.walk(tree))
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)]
    loads = [c for c in calls if (isinstance(c.func, ast.Name) and c.func.id == "load_params")
             or (isinstance(c.func, ast.Attribute) and c.func.attr == "load_params")]
    if uses_params_opt:
        assert loads, f"{path.name} takes --params but never calls load_params"
        # The --params value goes nowhere but load_params.
        inside = {id(n) for c in loads for n in ast.walk(c)}
        for n in ast.walk(tree):
            if isinstance(n, ast.Attribute) and n.attr == "params" and isinstance(
                    n.value, ast.Name) and n.value.id == "args":
                assert id(n) in inside, f"{path.name}:{n.lineno}: args.params used directly"
        imported = any(isinstance(n, ast.ImportFrom) and n.module == f"{PKG}.pipeline.params"
                       and any(a.name == "load_params" for a in n.names) for n in ast.walk(tree))
        assert imported, f"{path.name}: load_params not imported from {PKG}.pipeline.params"


def test_library_code_never_reads_params_yaml() -> None:
    """DESIGN: only stages read params.yaml; library code takes objects or arguments."""
    for path in sorted((SRC / PKG).rglob("*.py")):
        if path.name == "params.py" and path.parent == SRC / PKG:
            continue
        tree = _tree(path)
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [
                    node.module or ""]
                for m in mods:
                    assert m != "dvc.api" and not m.startswith("dvc.api"), f"{path}: {m}"
                if isinstance(node, ast.ImportFrom) and node.module == f"{PKG}.pipeline.params":
                    assert not any(a.name == "load_params" for a in node.names), (
                        f"{path}: library code calls load_params")


def _module_constant(path: Path, name: str):
    """The literal value of module-level ``name = ...`` in ``path``."""
    for node in _tree(path).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == name for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError(f"{path}: no module constant {name}")


#: train_forecaster.py reads ``forecaster_plan`` only with ``--plan`` (stage train_forecaster_plan).
FLAG_SECTIONS = {"--plan": {"forecaster_plan"}}


@pytest.mark.parametrize("stage_name", STAGE_NAMES)
def test_stage_param_sections_listed_in_dvc_yaml(stage_name: str) -> None:
    """Every params section a stage reads (``params.<section>``) is in its dvc.yaml ``params``,
    so changing it re-runs the stage. ``tracking`` (only whether MLflow must be reachable) is
    exempt: it changes no output, and toggling it must not re-run the pipeline."""
    from uam_pinn.pipeline.params import Params

    stage = _dvc_stages()[stage_name]
    tree = _tree(_stage_script(stage))
    names = {t.id for n in ast.walk(tree) if isinstance(n, ast.Assign)
             and isinstance(n.value, ast.Call) and getattr(n.value.func, "id", None) == "load_params"
             for t in n.targets if isinstance(t, ast.Name)}
    used = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)
            and isinstance(n.value, ast.Name) and n.value.id in names
            and n.attr in Params.model_fields}
    listed = {(e if isinstance(e, str) else next(iter(e))).split(".")[0]
              for e in stage.get("params", [])}
    # sections a script reads only when its command carries a flag (one script, two stages)
    for flag, sections in FLAG_SECTIONS.items():
        if flag not in stage["cmd"].split():
            used -= sections
    argv = stage["cmd"].split()
    if "--model" in argv:  # train_baselines.py: one stage per baseline, sections per model
        used -= {"tracking"}
        declared = _module_constant(_stage_script(stage), "SECTIONS")
        assert used <= set().union(*map(set, declared.values())), (
            f"{stage_name}: the script reads {sorted(used)}, more than its SECTIONS declare")
        used = set(declared[argv[argv.index("--model") + 1]])
        assert listed == used, f"{stage_name}: dvc.yaml params {sorted(listed)} != SECTIONS {sorted(used)}"
    if not names:  # a stage without params (report): it must not claim any in dvc.yaml
        assert not listed, f"{stage_name}: lists params {sorted(listed)} but never loads them"
        return
    assert used, f"{stage_name}: no params section read?"
    used -= {"tracking"}
    assert used <= listed, f"{stage_name}: reads {sorted(used - listed)} not in dvc.yaml params"


#: Settings that decide where and how fast a stage runs, never its bytes: no stage lists them,
#: so switching them re-runs nothing (tests/e2e/test_smoke.py shows it with dvc status).
EXECUTION_ONLY = {"encounters.chunk_pairs", "encounters.workers", "simulate.workers", "simulate.executor", "simulate.ray_address",
                  "simulate.ray_cpus_per_chunk", "simulate.chunk_size",
                  "preprocess.chunk_segments", "ensemble.workers", "ensemble.executor",
                  "ensemble.ray_address", "ensemble.ray_cpus_per_shard",
                  "ensemble.ray_gpus_per_shard"}


def test_every_param_is_a_stage_dep_unless_execution_only(repo_root: Path) -> None:
    """Each key of params.yaml (a section, or a key of a listed section) is covered by some
    stage's ``params``, except the execution-only keys, which no stage may list: a new key that
    changes outputs must be added to dvc.yaml, or changing it would re-run nothing."""
    raw = yaml.safe_load((repo_root / "params.yaml").read_text())
    listed = {(e if isinstance(e, str) else next(iter(e)))
              for st in _dvc_stages().values() for e in st.get("params", [])}
    assert not listed & EXECUTION_ONLY, sorted(listed & EXECUTION_ONLY)
    for section, body in raw.items():
        if section == "tracking" or section in listed:
            continue
        for key in body:
            full = f"{section}.{key}"
            assert full in listed or full in EXECUTION_ONLY, f"{full}: no stage depends on it"


# --------------------------------------------------------------------------- imports vs deps
def _module_file(name: str) -> Path | None:
    parts = name.split(".")
    base = SRC.joinpath(*parts)
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    if base.with_suffix(".py").is_file():
        return base.with_suffix(".py")
    return None


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(path: Path, module: str | None) -> set[str]:
    """Dotted names imported by a file (runtime only: ``if TYPE_CHECKING`` blocks skipped);
    ``from a import b`` yields ``a.b`` when that is a module, else ``a``."""
    out: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level and module:  # relative import inside the package
                pkg = module.split(".")
                is_pkg = path.name == "__init__.py"
                base = pkg[: len(pkg) - node.level + (1 if is_pkg else 0)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:
                sub = f"{mod}.{a.name}"
                out.add(sub if _module_file(sub) else mod)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(_tree(path))
    return out


def _closure(script: Path) -> set[Path]:
    """Files the stage script runs: itself, stage-local helpers and every uam_pinn module
    reached through imports (package __init__ files included unless empty)."""
    seen: set[Path] = set()
    todo: list[tuple[Path, str | None]] = [(script, None)]
    while todo:
        path, module = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        for name in _imports(path, module):
            if (STAGES_DIR / f"{name}.py").is_file() and path.parent == STAGES_DIR:
                todo.append((STAGES_DIR / f"{name}.py", None))
                continue
            if name.split(".")[0] != PKG:
                continue
            parts = name.split(".")
            for i in range(1, len(parts) + 1):  # importing a.b.c runs a and a.b first
                f = _module_file(".".join(parts[:i]))
                if f is not None:
                    todo.append((f, ".".join(parts[:i])))
    return {p for p in seen if not (p.name == "__init__.py" and _is_empty(p))}


def _is_empty(path: Path) -> bool:
    body = _tree(path).body
    return all(isinstance(n, ast.Expr) and isinstance(getattr(n, "value", None), ast.Constant)
               or (isinstance(n, ast.ImportFrom) and n.module == "__future__") for n in body)


def _missing_deps(stage_name: str) -> set[str]:
    stage = _dvc_stages()[stage_name]
    deps = [Path(d) for d in _entries(stage.get("deps", []))]
    missing = set()
    for f in _closure(_stage_script(stage)):
        rel = f.relative_to(REPO)
        if not any(rel == d or d in rel.parents for d in deps):
            missing.add(rel.as_posix())
    return missing


def _entries(items: list) -> list[str]:
    return [next(iter(e)) if isinstance(e, dict) else e for e in items]


def test_closure_follows_imports() -> None:
    # Guards the check below: the simulate stage must be seen importing the simulator.
    files = {p.relative_to(REPO).as_posix() for p in _closure(STAGES_DIR / "simulate.py")}
    assert {"stages/simulate.py", "src/uam_pinn/pipeline/stage.py", "src/uam_pinn/sim/dataset.py",
            "src/uam_pinn/physics/eom.py", "src/uam_pinn/sim/vehicle.py",
            "src/uam_pinn/pipeline/params.py"} <= files, files


TRACKING = {f"src/{PKG}/pipeline/tracking/{m}.py" for m in ("__init__", "db", "lineage", "run")} | {
    f"src/{PKG}/serving/tracking_uri.py"}  # where runs go, not what a stage writes
PKG_INIT = f"src/{PKG}/__init__.py"


def test_package_init_runs_no_package_code() -> None:
    """The package __init__ (exempt below) only resolves ``load_ensemble`` lazily: it imports
    nothing of the package when a stage imports any module."""
    tree = _tree(REPO / PKG_INIT)
    imports = [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert all(isinstance(n, ast.Import) and [a.name for a in n.names] == ["importlib"]
               for n in imports), ast.dump(tree)[:300]
    import uam_pinn

    assert callable(uam_pinn.load_ensemble)


@pytest.mark.parametrize("stage_name", STAGE_NAMES)
def test_imported_code_is_listed_in_deps(stage_name: str) -> None:
    """DESIGN: each stage's deps list the script and the src/ subpackages it imports
    (transitively: code that runs can change the outputs). tracking.py is checked apart;
    the package __init__ runs no package code (checked above)."""
    missing = _missing_deps(stage_name) - TRACKING - {PKG_INIT}
    assert not missing, f"dvc.yaml stage {stage_name}: imported but not in deps: {sorted(missing)}"


# tracking.py is deliberately not a dependency of any stage: it only logs metadata to MLflow
# and never changes an output, so editing it must not invalidate data and models.


@pytest.mark.parametrize("stage_name", STAGE_NAMES)
def test_deps_exist_or_are_outputs(stage_name: str) -> None:
    stages = _dvc_stages()
    outs = {o for s in stages.values() for kind in ("outs", "metrics", "plots")
            for o in _entries(s.get(kind, []))}
    for dep in _entries(stages[stage_name].get("deps", [])):
        assert (REPO / dep).exists() or dep in outs, f"{stage_name}: dep {dep} does not exist"
