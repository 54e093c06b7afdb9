"""Shared fixtures for the stage, smoke and repo tests (no autouse fixtures: other test files
keep their own environment handling)."""

from __future__ import annotations

import copy
import importlib.util
import os
from pathlib import Path
from types import ModuleType
from typing import Any, Callable

import pytest
import yaml

REPO_ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(__import__("sys").executable).parent

#: Simulator settings small enough for a few seconds per run on 2 cores (~2 ms per step per
#: chunk): 12 s runs with 5 s windows, 6 + 3 segments.
TINY_SIMULATE: dict[str, Any] = {
    "n_segments": 6,
    "n_ood_segments": 3,
    "run_duration_s": 12.0,
    "segment_duration_s": 5.0,
    "chunk_size": 3,
    "workers": 2,  # the two training chunks run in parallel on the 2 cores
}
TINY_BASE: dict[str, Any] = {"seed": 3, "dt_s": 0.005}

#: Environment variables set by DVC or by a user's shell that would redirect where a stage
#: logs (into the repo's own mlflow.db) or what it tags; tests start without them.
TRACKING_ENV = ("MLFLOW_TRACKING_URI", "DVC_ROOT", "DVC_STAGE", "DVC_EXP_NAME",
                "DVC_EXP_BASELINE_REV")
GIT_ENV = {"GIT_AUTHOR_NAME": "uam-test", "GIT_AUTHOR_EMAIL": "uam-test@example.com",
           "GIT_COMMITTER_NAME": "uam-test", "GIT_COMMITTER_EMAIL": "uam-test@example.com",
           "DVC_NO_ANALYTICS": "1"}


def _deep_update(base: dict[str, Any], new: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in new.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_update(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def tiny_params() -> Callable[..., dict[str, Any]]:
    """Factory: tiny ``{"base": ..., "simulate": ...}`` params, with nested overrides."""

    def make(**overrides: Any) -> dict[str, Any]:
        params = {"base": dict(TINY_BASE), "simulate": copy.deepcopy(TINY_SIMULATE)}
        return _deep_update(params, overrides)

    return make


def _write_yaml(path: Path, data: Any) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.fixture(scope="session")
def write_yaml() -> Callable[[Path, Any], Path]:
    """``write_yaml(path, data)``: dump ``data`` as YAML to ``path`` (parents created)."""
    return _write_yaml


@pytest.fixture(scope="session")
def simulate_module() -> ModuleType:
    """``stages/simulate.py`` imported from its file (stages are scripts, not a package)."""
    path = REPO_ROOT / "stages" / "simulate.py"
    spec = importlib.util.spec_from_file_location("stage_simulate_under_test", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _subprocess_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in TRACKING_ENV}
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    env.update(GIT_ENV)
    env.update(extra)
    return env


@pytest.fixture(scope="session")
def subprocess_env() -> Callable[..., dict[str, str]]:
    """``subprocess_env(**extra)``: the current environment without tracking/DVC variables,
    with a git identity, DVC analytics off and the venv's bin first on PATH."""
    return _subprocess_env


# The end-to-end pipeline copies (``smoke``, ``make_pipeline_copy``), shared by the smoke and
# reliability tests: session-scoped, so the smoke pipeline runs once per session.
from pipeline import _pipeline_source, make_pipeline_copy, smoke  # noqa: E402,F401


def pytest_collection_modifyitems(config, items) -> None:
    """Each test carries the marker of its tier folder (``-m "not e2e"`` and the like).

    Under pytest-xdist (``-n 2``, the default in pyproject.toml) the work units of
    ``WORK_ORDER`` come first: the smoke group (``SMOKE_MODULES``) on one worker, the units
    that need the smoke pipeline after it; then the other e2e files, the integration tier and
    the unit tier fill whichever worker frees first.
    The scheduler keeps this order (``--no-loadscope-reorder`` in pyproject.toml: xdist would
    otherwise sort the units by their number of tests, and the 1234 parametrised params checks
    would go first). Without xdist the order stays unit, integration, e2e.
    """
    keyed = []
    for i, item in enumerate(items):
        parts = Path(str(item.fspath)).relative_to(REPO_ROOT / "tests").parts
        if parts and parts[0] in ("integration", "e2e"):
            item.add_marker(getattr(pytest.mark, parts[0]))
        keyed.append((_rank(_group_of(item.nodeid), parts), i, item))
    if os.environ.get("PYTEST_XDIST_WORKER"):  # only workers collect under xdist
        items[:] = [item for *_, item in sorted(keyed, key=lambda k: k[:2])]


#: e2e modules that change the ``smoke`` pipeline's workspace: one xdist work unit. The other
#: e2e modules read only its snapshot and its frozen copy, so each is a unit of its own.
SMOKE_MODULES = frozenset({"test_smoke.py"})
SMOKE_GROUP = "e2e-smoke"
#: Work units scheduled first, in this order: the smoke group on one worker (it builds the smoke
#: pipeline, which the units that need it wait for), and meanwhile on the other worker the
#: longest units that need no smoke pipeline (together about as long as the smoke build: 109 +
#: 96 s against 208 s in the CI run of 2026-12-25, where the second worker had waited 99 s for
#: the smoke pipeline); then the units that read the smoke pipeline.
WORK_ORDER = (SMOKE_GROUP, "tests/e2e/test_benchmarks.py", "tests/e2e/test_serving_env.py",
              "tests/e2e/test_reliability.py",
              "tests/e2e/test_fresh_clone.py", "tests/e2e/test_ray.py",
              "tests/e2e/test_benchmarks_on_smoke.py")
#: Then by tier: the other e2e files, integration, unit.
TIER_ORDER = ("e2e", "integration", "unit")


def _rank(group: str, parts: tuple[str, ...]) -> int:
    if group in WORK_ORDER:
        return WORK_ORDER.index(group)
    tier = parts[0] if parts and parts[0] in TIER_ORDER else "unit"
    return len(WORK_ORDER) + TIER_ORDER.index(tier)


def _group_of(nodeid: str) -> str:
    """The xdist work unit of a test: the smoke group, else its file."""
    path = nodeid.split("::", 1)[0]
    parts = Path(path).parts
    if len(parts) >= 2 and parts[-2] == "e2e" and parts[-1] in SMOKE_MODULES:
        return SMOKE_GROUP
    return path


@pytest.hookimpl(tryfirst=True)
def pytest_xdist_make_scheduler(config, log):
    """Work units for the two workers: the e2e modules that change the smoke workspace as one
    unit, every other test file as one (its module fixtures built once). xdist's own ``--dist loadgroup`` does not group on pytest 9.2 (it rewrites
    node ids, which pytest no longer reads: pytest-xdist issue #1386), so the grouping is
    done here, on the node ids as they are."""
    from xdist.scheduler import LoadScopeScheduling

    class ByWorkUnit(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return _group_of(nodeid)

    return ByWorkUnit(config, log)
