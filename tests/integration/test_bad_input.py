"""Bad input refused by the real stage scripts and the ``uam-pinn`` CLI (issue 8, "Bad input").

Each test is one row of ``docs/bad_inputs.md``: a tiny, otherwise valid set of inputs (splits,
scaler, the PINN and all five baselines, trained for one epoch) with one thing broken, given to
the real command as dvc.yaml runs it (``python stages/<stage>.py ...`` or ``uam-pinn predict``).
Every test checks what the user sees: a non-zero exit, exactly one ``error: ...`` line on
stderr and no traceback, the line naming the broken thing (key, file or column) and what is
allowed, and no change at all under the output folders (a listing with sizes and mtimes,
compared before and after, so a stray temporary file fails the test too).

A cold start costs ~7 s of imports (torch, MLflow), so the commands run warm (tests/warm.py:
each the real script as ``__main__`` in its own process, forked from one server that has the
imports done; test_warm.py shows a stage refusing the same way cold and warm), and one module
fixture prepares the selected rows and runs their commands a few at a time; each test then
checks its own.

Rows already covered elsewhere (preprocess's raw-file cases, simulate's params cases, the
library-level model-file cases) are not repeated here; the doc points to those tests.
"""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import sqlite3
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
import warm
import yaml
from test_pinn import (  # tests/ is on sys.path (pytest rootdir)
    scaler_of,
    segments_frame,
)

from uam_pinn.data.schema import STATES
from uam_pinn.models import naive, store
from uam_pinn.pipeline import train_config
from uam_pinn.pipeline.params import parse_params
from uam_pinn.training import ensemble as fit
from uam_pinn.training import gmr as gmr_training

REPO_ROOT = Path(__file__).resolve().parents[2]
STAGES = REPO_ROOT / "stages"
UAM_PINN = Path(sys.executable).parent / "uam-pinn"
DT = 0.005
SEG_LEN = 41  # samples per tiny segment (0.2 s at 5 ms)
PARALLEL = 2  # commands at once (one per core; each starts warm, so it is all work)

#: Tiny but complete params for the train/evaluate stages on the fixture's data.
GOOD: dict[str, Any] = {
    "base": {"seed": 5, "dt_s": DT},
    "simulate": {"run_duration_s": 12.0, "segment_duration_s": 5.0},
    "model": {"hidden": [8, 8]},
    "ensemble": {"members": 2, "shards": 1},
    "train": {"epochs": 1, "batch_size": 32, "stride": 4, "n_segments": 6, "device": "cpu",
              "threads": 1},
    "baselines": {"gmr": {"n_components": 1, "max_samples": 100, "max_iter": 20}},
    "evaluate": {"stride": 10, "rollout_horizons_s": [0.05, 0.1]},
}


def _deep(base: dict[str, Any], new: dict[str, Any]) -> dict[str, Any]:
    out = json.loads(json.dumps(base))
    for k, v in new.items():
        out[k] = _deep(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _split(n: int, seed: int) -> pd.DataFrame:
    """A processed-split-like frame: every column the train and evaluate stages read."""
    df = segments_frame(n, SEG_LEN, seed=seed)
    df.insert(1, "t", np.tile(np.arange(SEG_LEN) * DT, n))
    df.insert(2, "regime", np.array(["hover", "transition", "cruise"])[df["segment_id"] % 3])
    for state in STATES:  # the noise-free truth that evaluation scores against
        df[f"{state}_true"] = df[state]
    return df


def _load_stage(name: str):
    spec = importlib.util.spec_from_file_location(f"bad_input_stage_{name}", STAGES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _train(spec: fit.EnsembleSpec, data: Path, out: Path, ckpt: Path) -> None:
    n_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        fit.train_ensemble(spec, data, out, ckpt)
    finally:
        torch.set_num_threads(n_threads)


def build_world(root: Path) -> Path:
    """Valid inputs under ``root``: ``data`` (train/test/ood splits + scaler.json), ``models``
    (pinn and the five baselines, as the train stages save them), ``other`` (models of another
    configuration) and ``mlflow.db``."""
    data = root / "data"
    data.mkdir()
    train = _split(6, seed=31)
    train.to_parquet(data / "train.parquet")
    _split(3, seed=32).to_parquet(data / "test.parquet")
    _split(3, seed=33).to_parquet(data / "ood.parquet")
    (data / "scaler.json").write_text(json.dumps(scaler_of(train)))
    params = parse_params(GOOD)
    models, other = root / "models", root / "other"
    _train(train_config.pinn_spec(params), data, models / "pinn", root / "ckpt")
    for spec in (train_config.physics_free_spec(params), train_config.standard_nn_spec(params)):
        _train(spec, data, models / "baselines" / spec.name, root / "ckpt")
    gmr_config = _load_stage("train_baselines").gmr_config  # as the train_gmr stage builds it

    def train_gmr(p, data_dir: Path, out: Path) -> None:
        gmr_training.train_gmr(data_dir, config=gmr_config(p)).save(out)

    train_gmr(params, data, models / "baselines" / "gmr")
    for model in (naive.Persistence(1), naive.ConstantVelocity(DT, 1)):
        naive.save(models / "baselines" / model.name, model)
    # Other configurations: wider PINN, PINN of horizon 2, GMR fitted with another scaler,
    # GMR of 2 components.
    wide = parse_params(_deep(GOOD, {"model": {"hidden": [16, 16]}}))
    _train(train_config.pinn_spec(wide), data, other / "pinn_h16", root / "ckpt")
    two_steps = parse_params(_deep(GOOD, {"model": {"horizon_steps": 2}}))
    _train(train_config.pinn_spec(two_steps), data, other / "pinn_horizon_2", root / "ckpt")
    shutil.copytree(data, other / "data")  # another training split with its own scaler
    other_train = _split(6, seed=99)
    other_train.to_parquet(other / "data" / "train.parquet")
    (other / "data" / "scaler.json").write_text(json.dumps(scaler_of(other_train)))
    train_gmr(params, other / "data", other / "gmr_other_scaler")
    two = parse_params(_deep(GOOD, {"baselines": {"gmr": {"n_components": 2}}}))
    train_gmr(two, data, other / "gmr_2")
    from uam_pinn.pipeline import (
        tracking,  # a fresh DB runs migrations: once here, not per command
    )

    tracking.ensure_experiment(uri=f"sqlite:///{root / 'mlflow.db'}")
    return root


# ------------------------------------------------------------------------------ plumbing
def _listing(*dirs: Path) -> dict[str, tuple[int, int]]:
    """Every path under ``dirs`` (and the dirs themselves) -> (size, mtime_ns)."""
    out = {}
    for d in dirs:
        if d.exists():
            for p in [d, *d.rglob("*")]:
                st = p.stat()
                out[str(p)] = (st.st_size if p.is_file() else -1, st.st_mtime_ns)
    return out


class Case:
    """A working copy of the valid inputs in ``tmp``, and the commands that read them."""

    def __init__(self, world: Path, tmp: Path) -> None:
        self.world, self.root = world, tmp
        self.data = tmp / "data"
        self.models = tmp / "models"
        shutil.copytree(world / "data", self.data)
        shutil.copytree(world / "models", self.models)
        self.reports = tmp / "reports"
        self.params = tmp / "params.yaml"
        self.write_params({})
        # The whole copy is watched: inputs, every output folder below, and the working
        # directory (MLflow puts artifacts there) must stay exactly as they are.
        self.watched = [tmp]
        # Each case logs to its own tracking DB (a copy of the world's migrated, empty one,
        # outside the watched folder), so the run status a refusal leaves can be read.
        self.db = tmp.parent / f"{tmp.name}-mlflow" / "mlflow.db"
        self.db.parent.mkdir()
        shutil.copy2(world / "mlflow.db", self.db)

    def run_statuses(self) -> list[str]:
        """``<name>: <status>`` of the runs in this case's tracking DB, the parent
        ``pipeline <id>`` run as ``pipeline`` (none: the DB not written)."""
        con = sqlite3.connect(self.db)
        try:
            rows = con.execute("SELECT name, status FROM runs").fetchall()
        finally:
            con.close()
        return sorted(f"{name.split(' ')[0]}: {status}" for name, status in rows)

    def write_params(self, overrides: dict[str, Any]) -> None:
        self.params.write_text(yaml.safe_dump(_deep(GOOD, overrides), sort_keys=False))

    def stage(self, name: str, shard: int | None = None) -> list[str]:
        """The dvc.yaml command of a stage on this copy (``shard``: train_pinn ``--shard``,
        which trains one shard and skips the figures and metrics)."""
        args = {
            "train_pinn": ["--data-dir", self.data, "--out-dir", self.root / "out_pinn",
                           "--reports-dir", self.reports, "--checkpoint-dir", self.root / "ck"],
            # the physics-free ensemble's stage (train_physics_free): it reads ensemble.*
            "train_baselines": ["--model", "physics_free", "--data-dir", self.data,
                                "--out-dir", self.root / "out_base",
                                "--reports-dir", self.reports,
                                "--checkpoint-dir", self.root / "ck"],
            "evaluate": ["--data-dir", self.data, "--models-dir", self.models,
                         "--out-dir", self.reports],
            "train_forecaster": ["--data-dir", self.data, "--out-dir", self.root / "out_fc",
                                 "--reports-dir", self.reports],
            "train_direct": ["--data-dir", self.data, "--models-dir", self.root / "out_direct",
                             "--reports-dir", self.reports],
        }[name] + ([] if shard is None else ["--shard", shard])
        return [sys.executable, str(STAGES / f"{name}.py"), "--params", str(self.params),
                *map(str, args)]

    def predict(self, model: Path | str) -> list[str]:
        """``uam-pinn predict`` of three test states with ``model``."""
        states = self.root / "states.parquet"
        pd.read_parquet(self.data / "test.parquet", columns=list(STATES)).head(3).to_parquet(
            states)
        return [str(UAM_PINN), "predict", "--model", str(model), "--input", str(states),
                "--output", str(self.root / "pred" / "out.parquet")]


@dataclass
class Outcome:
    """A finished command and the listing of its whole case folder before and after it."""

    case: Case
    res: subprocess.CompletedProcess[str]
    before: dict[str, tuple[int, int]]
    after: dict[str, tuple[int, int]]

    def error_line(self) -> str:
        """Assert the contract of a refused input; return the one ``error:`` line."""
        res = self.res
        assert res.returncode == 2, (res.returncode, res.stdout[-2000:], res.stderr[-2000:])
        assert "Traceback" not in res.stderr, res.stderr
        errors = [ln for ln in res.stderr.splitlines() if ln.startswith("error:")]
        assert len(errors) == 1, res.stderr
        changed = sorted(set(self.before.items()) ^ set(self.after.items()))
        assert not changed, f"output folders changed: {changed}"
        return errors[0]


#: name -> prepare(case) -> command; filled by @row below, in the order of docs/bad_inputs.md.
ROWS: dict[str, Callable[[Case], list[str]]] = {}


def row(prepare: Callable[[Case], list[str]]) -> Callable[[Case], list[str]]:
    ROWS[prepare.__name__.removeprefix("_")] = prepare
    return prepare


def _execute(case: Case, cmd: list[str], env: dict[str, str]) -> Outcome:
    """Runs ``cmd`` (``python stages/<stage>.py ...`` or the ``uam-pinn`` script) warm
    (tests/warm.py: the real script as ``__main__`` in its own process, forked from a server
    that has the imports done); ``res.args`` is ``cmd``."""
    before = _listing(*case.watched)
    argv = cmd[1:] if cmd[0] == sys.executable else cmd
    res = warm.run(argv, cwd=case.root, timeout=300,
                   env={**env, "MLFLOW_TRACKING_URI": f"sqlite:///{case.db}"})
    res.args = cmd
    return Outcome(case, res, before, _listing(*case.watched))


@pytest.fixture(scope="module")
def outcomes(request, tmp_path_factory, subprocess_env) -> dict[str, Outcome]:
    """Prepare the rows whose tests were selected and run their commands, PARALLEL at once."""
    selected = {item.name.removeprefix("test_") for item in request.session.items
                if item.module is request.module}
    world = build_world(tmp_path_factory.mktemp("bad_input_world"))
    env = subprocess_env(MLFLOW_TRACKING_URI=f"sqlite:///{world / 'mlflow.db'}",
                         OMP_NUM_THREADS="1")
    jobs = {}
    for name, prepare in ROWS.items():
        if name in selected:
            case = Case(world, tmp_path_factory.mktemp(name))
            jobs[name] = (case, prepare(case))
    with ThreadPoolExecutor(PARALLEL) as pool:
        futures = {name: pool.submit(_execute, case, cmd, env)
                   for name, (case, cmd) in jobs.items()}
        return {name: f.result() for name, f in futures.items()}


DOC = REPO_ROOT / "docs" / "bad_inputs.md"


def test_each_row_leaves_the_run_status_the_doc_states(outcomes) -> None:
    """docs/bad_inputs.md marks the rows whose check runs inside the stage's MLflow run with
    "(MLflow: failed run)"; every other refusal leaves the tracking DB without a run. Each row
    ran against its own DB: a marked row leaves the stage's run and its parent pipeline run,
    both FAILED, and nothing else; an unmarked one no run at all."""
    doc = DOC.read_text(encoding="utf-8").splitlines()
    wrong = []
    for name, outcome in outcomes.items():
        lines = [ln for ln in doc if ln.startswith("|") and re.search(rf"`test_{name}`", ln)]
        assert lines, f"row {name} is not in {DOC.name} (no `test_{name}` in a table row)"
        stage = Path(outcome.res.args[1]).stem if outcome.res.args[0] == sys.executable \
            else None
        want = (sorted(["pipeline: FAILED", f"{stage}: FAILED"])
                if "MLflow: failed run" in lines[0] else [])
        got = outcome.case.run_statuses()
        if got != want:
            wrong.append(f"{name}: doc says {want or 'no run'}, the DB holds {got or 'no run'}")
    assert not wrong, "\n".join(wrong)


def _assert_names(line: str, *words: str) -> None:
    for w in words:
        assert w in line, (w, line)


def _poke(path: Path, column: str, value: float) -> None:
    """Set one value of ``column`` (a third of the way down) to ``value``, as a float, not null."""
    table = pq.read_table(path)
    arr = table[column].to_numpy().copy()
    arr[len(arr) // 3] = value
    i = table.schema.get_field_index(column)
    pq.write_table(table.set_column(i, table.schema.field(i), pa.array(arr)), path)


def _swap_in(case: Case, name: str, dest: Path) -> None:
    shutil.rmtree(dest)
    shutil.copytree(case.world / "other" / name, dest)


#: Rows of docs/bad_inputs.md that the code does not refuse yet: the train stages read
#: train.parquet and scaler.json in src/uam_pinn/models/fit.py and stages/train_baselines.py,
#: which check neither the values nor the scaler (the doc's "Known gaps"). Strict, so a fix
#: turns them into failures until the marker is removed.

# ========================================================================== params
@row
def _nan_in_params(case: Case) -> list[str]:
    case.write_params({"train": {"lr": float("nan")}})  # written as `.nan`
    return case.stage("train_pinn")


def test_nan_in_params(outcomes) -> None:
    o = outcomes["nan_in_params"]
    _assert_names(o.error_line(), str(o.case.params), "train.lr", "nan", "finite number")


@row
def _horizon_not_shorter_than_segment(case: Case) -> list[str]:
    case.write_params({"model": {"horizon_steps": 1001}})  # 5 s segments = 1001 samples
    return case.stage("train_pinn")


def test_horizon_not_shorter_than_segment(outcomes) -> None:
    _assert_names(outcomes["horizon_not_shorter_than_segment"].error_line(),
                  "model.horizon_steps = 1001", "must be shorter than a segment (1001 samples",
                  "simulate.segment_duration_s")


@row
def _segment_not_a_whole_number_of_steps(case: Case) -> list[str]:
    case.write_params({"simulate": {"segment_duration_s": 5.0025}})  # 1000.5 steps of 5 ms
    return case.stage("evaluate")


def test_segment_not_a_whole_number_of_steps(outcomes) -> None:
    _assert_names(outcomes["segment_not_a_whole_number_of_steps"].error_line(),
                  "simulate.segment_duration_s = 5.0025", "must be a whole number of steps of "
                  "base.dt_s (0.005 s)")


@row
def _members_not_divisible_by_shards(case: Case) -> list[str]:
    case.write_params({"ensemble": {"members": 3, "shards": 2}})
    return case.stage("train_baselines")


def test_members_not_divisible_by_shards(outcomes) -> None:
    _assert_names(outcomes["members_not_divisible_by_shards"].error_line(),
                  "ensemble.members = 3", "must be divisible by shards (2)")


@row
def _no_rollout_horizon_fits_in_a_segment(case: Case) -> list[str]:
    case.write_params({"evaluate": {"rollout_horizons_s": [6.0, 10.0]}})  # segments are 5 s
    return case.stage("evaluate")


def test_no_rollout_horizon_fits_in_a_segment(outcomes) -> None:
    _assert_names(outcomes["no_rollout_horizon_fits_in_a_segment"].error_line(),
                  "evaluate.rollout_horizons_s = [6.0, 10.0]", "at least one",
                  "one model step (0.005 s", "a segment (5 s = simulate.segment_duration_s)")


@row
def _dt_other_than_the_models(case: Case) -> list[str]:
    case.write_params({"base": {"dt_s": 0.01}})  # the models were trained at 5 ms
    return case.stage("evaluate")


def test_dt_other_than_the_models(outcomes) -> None:
    _assert_names(outcomes["dt_other_than_the_models"].error_line(), "base.dt_s = 0.01",
                  "trained with base.dt_s = 0.005")


@row
def _plan_lookahead_missing_a_forecast_horizon(case: Case) -> list[str]:
    # the plan model's blend prior reads the plan at every forecast horizon (0.5 ... 15 s)
    case.write_params({"direct": {"plan_lookahead_s": [0.0, 0.5, 1.0]}})
    return case.stage("train_direct")


def test_plan_lookahead_missing_a_forecast_horizon(outcomes) -> None:
    o = outcomes["plan_lookahead_missing_a_forecast_horizon"]
    _assert_names(o.error_line(), str(o.case.params), "direct.plan_lookahead_s = [0.0, 0.5, 1.0]",
                  "must hold every forecast.horizons_s with plan_prior 'blend'",
                  "missing [2.0, 5.0, 10.0, 15.0]")


@row
def _unknown_direct_plan_prior(case: Case) -> list[str]:
    case.write_params({"direct": {"plan_prior": "kalman"}})
    return case.stage("train_direct")


def test_unknown_direct_plan_prior(outcomes) -> None:
    o = outcomes["unknown_direct_plan_prior"]
    _assert_names(o.error_line(), "direct.plan_prior", "kalman", "'cv'", "'plan'", "'blend'")


@row
def _forecast_history_shorter_than_the_forecasters(case: Case) -> list[str]:
    # the forecasters read forecaster.history_s + history_fit_s of history at every origin
    case.write_params({"forecaster": {"history_s": 3.0}})
    return case.stage("train_forecaster")


def test_forecast_history_shorter_than_the_forecasters(outcomes) -> None:
    o = outcomes["forecast_history_shorter_than_the_forecasters"]
    _assert_names(o.error_line(), str(o.case.params), "forecast.history_s",
                  "must be at least forecaster.history_s + forecaster.history_fit_s")


# ============================================================================ data
@row
def _missing_train_split(case: Case) -> list[str]:
    (case.data / "train.parquet").unlink()
    return case.stage("train_pinn")


def test_missing_train_split(outcomes) -> None:
    o = outcomes["missing_train_split"]
    _assert_names(o.error_line(), str(o.case.data / "train.parquet"), "file not found")


@row
def _missing_train_split_for_direct(case: Case) -> list[str]:
    (case.data / "train.parquet").unlink()
    return case.stage("train_direct")


def test_missing_train_split_for_direct(outcomes) -> None:
    o = outcomes["missing_train_split_for_direct"]
    _assert_names(o.error_line(), str(o.case.data / "train.parquet"), "not found",
                  "run the preprocess stage first")


@row
def _truncated_test_split(case: Case) -> list[str]:
    path = case.data / "test.parquet"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return case.stage("evaluate")


def test_truncated_test_split(outcomes) -> None:
    o = outcomes["truncated_test_split"]
    _assert_names(o.error_line(), str(o.case.data / "test.parquet"), "not a readable Parquet file")


@row
def _missing_column_in_ood_split(case: Case) -> list[str]:
    path = case.data / "ood.parquet"
    pq.write_table(pq.read_table(path).drop(["regime"]), path)
    return case.stage("evaluate")


def test_missing_column_in_ood_split(outcomes) -> None:
    o = outcomes["missing_column_in_ood_split"]
    _assert_names(o.error_line(), str(o.case.data / "ood.parquet"), "missing column(s) regime")


@row
def _nan_force_in_test_split(case: Case) -> list[str]:
    _poke(case.data / "test.parquet", "X", float("nan"))  # forces enter the physics residual
    return case.stage("evaluate")


def test_nan_force_in_test_split(outcomes) -> None:
    o = outcomes["nan_force_in_test_split"]
    _assert_names(o.error_line(), str(o.case.data / "test.parquet"),
                  "column X has 1 NaN/inf value(s)", "must be finite")


@row
def _inf_state_in_train_split(case: Case) -> list[str]:
    _poke(case.data / "train.parquet", "theta", float("inf"))
    return case.stage("train_pinn", shard=0)


def test_inf_state_in_train_split(outcomes) -> None:
    o = outcomes["inf_state_in_train_split"]
    _assert_names(o.error_line(), str(o.case.data / "train.parquet"), "column theta", "NaN/inf",
                  "must be finite")


# ========================================================================== scaler
@row
def _scaler_of_other_data_for_evaluate(case: Case) -> list[str]:
    shutil.copy(case.world / "other" / "data" / "scaler.json", case.data / "scaler.json")
    return case.stage("evaluate")


def test_scaler_of_other_data_for_evaluate(outcomes) -> None:
    o = outcomes["scaler_of_other_data_for_evaluate"]
    _assert_names(o.error_line(), str(o.case.models / "pinn"), "trained with another scaler.json",
                  "retrain or evaluate on the data it was trained on")


@row
def _scaler_of_other_data_for_training(case: Case) -> list[str]:
    shutil.copy(case.world / "other" / "data" / "scaler.json", case.data / "scaler.json")
    return case.stage("train_pinn", shard=0)


def test_scaler_of_other_data_for_training(outcomes) -> None:
    o = outcomes["scaler_of_other_data_for_training"]
    _assert_names(o.error_line(), str(o.case.data / "scaler.json"),
                  str(o.case.data / "train.parquet"))


@row
def _garbage_scaler(case: Case) -> list[str]:
    (case.data / "scaler.json").write_text("{not json")
    return case.stage("train_pinn", shard=0)


def test_garbage_scaler(outcomes) -> None:
    o = outcomes["garbage_scaler"]
    _assert_names(o.error_line(), str(o.case.data / "scaler.json"), "not a valid scaler file")


@row
def _scaler_missing_a_column(case: Case) -> list[str]:
    obj = json.loads((case.data / "scaler.json").read_text())
    del obj["columns"]["psi"]
    (case.data / "scaler.json").write_text(json.dumps(obj))
    return case.stage("train_pinn", shard=0)


def test_scaler_missing_a_column(outcomes) -> None:
    o = outcomes["scaler_missing_a_column"]
    _assert_names(o.error_line(), str(o.case.data / "scaler.json"), "psi")


# ========================================================================== models
@row
def _pinn_with_other_hidden_sizes(case: Case) -> list[str]:
    _swap_in(case, "pinn_h16", case.models / "pinn")
    return case.stage("evaluate")


def test_pinn_with_other_hidden_sizes(outcomes) -> None:
    o = outcomes["pinn_with_other_hidden_sizes"]
    _assert_names(o.error_line(), str(o.case.models / "baselines" / "physics_free"),
                  "model.hidden = [8, 8]", f"{o.case.models / 'pinn'} with [16, 16]",
                  "same params")


@row
def _pinn_with_other_horizon(case: Case) -> list[str]:
    _swap_in(case, "pinn_horizon_2", case.models / "pinn")
    return case.stage("evaluate")


def test_pinn_with_other_horizon(outcomes) -> None:
    o = outcomes["pinn_with_other_horizon"]
    _assert_names(o.error_line(), "different horizons (model.horizon_steps: ",
                  f"{o.case.models / 'pinn'} 2", f"{o.case.models / 'baselines' / 'gmr'} 1")


@row
def _gmr_trained_with_other_scaler(case: Case) -> list[str]:
    _swap_in(case, "gmr_other_scaler", case.models / "baselines" / "gmr")
    return case.stage("evaluate")


def test_gmr_trained_with_other_scaler(outcomes) -> None:
    o = outcomes["gmr_trained_with_other_scaler"]
    _assert_names(o.error_line(), str(o.case.models / "baselines" / "gmr"),
                  "another scaler.json", str(o.case.data / "scaler.json"))


@row
def _gmr_arrays_of_another_fit(case: Case) -> list[str]:
    shutil.copy(case.world / "other" / "gmr_2" / "gmr.npz",  # 2 components, config says 1
                case.models / "baselines" / "gmr" / "gmr.npz")
    return case.stage("evaluate")


def test_gmr_arrays_of_another_fit(outcomes) -> None:
    o = outcomes["gmr_arrays_of_another_fit"]
    _assert_names(o.error_line(), str(o.case.models / "baselines" / "gmr" / "gmr.npz"),
                  "holds 2 components", "n_components = 1")


@row
def _shard_of_other_architecture(case: Case) -> list[str]:
    shutil.copy(store.shard_file(case.world / "other" / "pinn_h16", 0),
                store.shard_file(case.models / "baselines" / "physics_free", 0))
    return case.stage("evaluate")


def test_shard_of_other_architecture(outcomes) -> None:
    o = outcomes["shard_of_other_architecture"]
    line = o.error_line()
    _assert_names(line, str(store.shard_file(o.case.models / "baselines" / "physics_free", 0)),
                  "16) does not match the config's architecture (2, ", "8) (model.hidden [8, 8]")


@row
def _truncated_safetensors(case: Case) -> list[str]:
    path = store.shard_file(case.models / "pinn", 0)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return case.stage("evaluate")


def test_truncated_safetensors(outcomes) -> None:
    o = outcomes["truncated_safetensors"]
    _assert_names(o.error_line(), str(store.shard_file(o.case.models / "pinn", 0)),
                  "cannot read shard")


@row
def _damaged_gmr_npz(case: Case) -> list[str]:
    path = case.models / "baselines" / "gmr" / "gmr.npz"
    path.write_bytes(path.read_bytes()[:100])
    return case.stage("evaluate")


def test_damaged_gmr_npz(outcomes) -> None:
    o = outcomes["damaged_gmr_npz"]
    _assert_names(o.error_line(), str(o.case.models / "baselines" / "gmr" / "gmr.npz"),
                  "cannot read GMR arrays")


@row
def _gmr_config_missing_a_key(case: Case) -> list[str]:
    path = case.models / "baselines" / "gmr" / "config.json"
    cfg = json.loads(path.read_text())
    del cfg["target"]
    path.write_text(json.dumps(cfg))
    return case.stage("evaluate")


def test_gmr_config_missing_a_key(outcomes) -> None:
    o = outcomes["gmr_config_missing_a_key"]
    _assert_names(o.error_line(), str(o.case.models / "baselines" / "gmr" / "config.json"),
                  "missing key 'target'", "'uam-pinn gmr v1'")


@row
def _garbage_config_json(case: Case) -> list[str]:
    (case.models / "pinn" / "config.json").write_bytes(b"\x00\xffgarbage")
    return case.predict(case.models / "pinn")


def test_garbage_config_json(outcomes) -> None:
    o = outcomes["garbage_config_json"]
    _assert_names(o.error_line(), str(o.case.models / "pinn" / "config.json"), "not valid JSON")


@row
def _ensemble_config_missing_a_key(case: Case) -> list[str]:
    path = case.models / "pinn" / "config.json"
    cfg = json.loads(path.read_text())
    del cfg["normalisation"]
    path.write_text(json.dumps(cfg))
    return case.predict(case.models / "pinn")


def test_ensemble_config_missing_a_key(outcomes) -> None:
    o = outcomes["ensemble_config_missing_a_key"]
    _assert_names(o.error_line(), str(o.case.models / "pinn" / "config.json"),
                  "missing key 'normalisation'", "'uam-pinn ensemble v1'")


@row
def _unknown_registered_model(case: Case) -> list[str]:
    return case.predict("models:/no-such-model@champion")


def test_unknown_registered_model(outcomes) -> None:
    _assert_names(outcomes["unknown_registered_model"].error_line(),
                  "models:/no-such-model@champion", "no-such-model not found",
                  "give a model folder or an existing models:/NAME@ALIAS")


def test_every_row_has_a_test() -> None:
    tests = {name.removeprefix("test_") for name in globals() if name.startswith("test_")}
    assert set(ROWS) <= tests, set(ROWS) - tests


# ----------------------------------------------- the scaler check the train stages should call
@pytest.mark.parametrize("damage", ["other_data", "missing_state", "missing_derivative_std",
                                    "min_above_max", "not_json", "missing_file"])
def test_load_scaler_json_refuses(damage: str, tmp_path: Path) -> None:
    """``validate.load_scaler_json`` (for fit.py / train_baselines.py, see the doc's known
    gaps): a scaler that cannot normalise the training split is refused in one line naming
    the file and the key or column."""
    from uam_pinn.data.validate import DataError, load_scaler_json

    train = _split(4, seed=41)
    good = scaler_of(train)
    path, words = tmp_path / "scaler.json", [str(tmp_path / "scaler.json")]
    if damage == "other_data":
        path.write_text(json.dumps(scaler_of(_split(4, seed=42))))
        words += ["does not match train.parquet", "outside the scaler's"]
    elif damage == "missing_state":
        del good["columns"]["theta"]
        path.write_text(json.dumps(good))
        words += ["columns.theta", "min <= max"]
    elif damage == "missing_derivative_std":
        del good["derivative_std"]["q_dot"]
        path.write_text(json.dumps(good))
        words += ["derivative_std.q_dot", ">= 0"]
    elif damage == "min_above_max":
        good["columns"]["u"] = {"min": 2.0, "max": 1.0}
        path.write_text(json.dumps(good))
        words += ["columns.u", "min <= max"]
    elif damage == "not_json":
        path.write_bytes(b"\xff{")
        words += ["not a valid scaler file"]
    else:
        words += ["file not found"]
    with pytest.raises(DataError) as info:
        load_scaler_json(path, train, "train.parquet")
    msg = str(info.value)
    assert "\n" not in msg
    _assert_names(msg, *words)
    # The undamaged file is accepted with the same data.
    path.write_text(json.dumps(scaler_of(train)))
    assert load_scaler_json(path, train, "train.parquet")["columns"]["x"]["min"] == train["x"].min()
