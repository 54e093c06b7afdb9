"""Integration tests of the ``simulate`` stage (stages/simulate.py) on tiny params.

The stage runs for real (simulator, Parquet, matplotlib, MLflow on a temporary SQLite DB);
expected values come from the params, the schema and physics, never from a previous output.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import io
import json
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd
import pytest
import warm
import yaml

from uam_pinn.data.schema import (
    OOD_TURBULENCE_LEVEL,
    REFERENCES,
    REGIMES,
    SEGMENT_COLUMNS,
    STATES,
    TURBULENCE_LEVELS,
)

KT_TO_FPS = 1.0 / 0.592484  # 1 kt = 1.68781 ft/s (international knot / foot)
_ENV_VARS = ("MLFLOW_TRACKING_URI", "DVC_ROOT", "DVC_STAGE", "DVC_EXP_NAME",
             "DVC_EXP_BASELINE_REV")
SIGMA = {"x": 0.1, "u": 0.05, "p": 0.002, "phi": 0.001}  # tiny params use the noise defaults


@dataclass
class StageResult:
    root: Path
    rc: int
    stdout: str
    params: dict[str, Any]

    @property
    def out_dir(self) -> Path:
        return self.root / "data"

    @property
    def reports(self) -> Path:
        return self.root / "reports"

    @property
    def uri(self) -> str:
        return f"sqlite:///{self.root / 'mlflow.db'}"

    @property
    def window(self) -> int:
        sim, base = self.params["simulate"], self.params["base"]
        return int(round(sim["segment_duration_s"] / base["dt_s"])) + 1

    def segments(self) -> pd.DataFrame:
        return pd.read_parquet(self.out_dir / "segments.parquet")

    def ood(self) -> pd.DataFrame:
        return pd.read_parquet(self.out_dir / "ood.parquet")

    def metrics(self) -> dict[str, float]:
        return json.loads((self.reports / "metrics" / "simulate.json").read_text())


@pytest.fixture(scope="module")
def migrated_db(tmp_path_factory) -> Path:
    """An empty MLflow DB with the schema migrations applied (they take seconds); each run
    starts from a copy."""
    from mlflow.tracking import MlflowClient

    db = tmp_path_factory.mktemp("mlflow_template") / "mlflow.db"
    MlflowClient(f"sqlite:///{db}").search_experiments()
    return db


@pytest.fixture(scope="module")
def run_stage(tmp_path_factory, simulate_module, write_yaml,
              migrated_db: Path) -> Callable[..., StageResult]:
    """``run_stage(name, params)``: run ``main(argv)`` once per name in its own temp dir, with
    its own MLflow DB, cwd and no DVC/MLflow variables from the caller's environment."""
    cache: dict[str, StageResult] = {}

    def run(name: str, params: dict[str, Any]) -> StageResult:
        if name in cache:
            assert cache[name].params == params
            return cache[name]
        root = tmp_path_factory.mktemp(f"simulate_{name}")
        write_yaml(root / "params.yaml", params)
        shutil.copy(migrated_db, root / "mlflow.db")
        out = io.StringIO()
        with pytest.MonkeyPatch.context() as mp:
            for var in _ENV_VARS:
                mp.delenv(var, raising=False)
            mp.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{root / 'mlflow.db'}")
            mp.chdir(root)
            with contextlib.redirect_stdout(out):
                rc = simulate_module.main(["--params", "params.yaml", "--out-dir",
                                           str(root / "data"), "--reports-dir",
                                           str(root / "reports")])
        cache[name] = StageResult(root, rc, out.getvalue(), params)
        return cache[name]

    return run


@pytest.fixture(scope="module")
def base(run_stage, tiny_params) -> StageResult:
    res = run_stage("base", tiny_params())
    assert res.rc == 0
    return res


def md5(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


# --------------------------------------------------------------------------- outputs
def test_writes_every_output_declared_in_dvc_yaml(base: StageResult, repo_root: Path) -> None:
    stage = yaml.safe_load((repo_root / "dvc.yaml").read_text())["stages"]["simulate"]
    cmd = stage["cmd"].split()
    out_dir = cmd[cmd.index("--out-dir") + 1]
    reports_dir = cmd[cmd.index("--reports-dir") + 1]
    declared = [next(iter(e)) if isinstance(e, dict) else e
                for e in stage["outs"] + stage.get("metrics", []) + stage.get("plots", [])]
    assert declared
    produced = set()
    for path in declared:
        if path.startswith(out_dir + "/"):
            local = base.out_dir / path[len(out_dir) + 1:]
        else:
            assert path.startswith(reports_dir + "/"), path
            local = base.reports / path[len(reports_dir) + 1:]
        assert local.is_file() and local.stat().st_size > 0, path
        produced.add(local)
    # Nothing else is left behind (no temp parts, no half-written files).
    left = {p for d in (base.out_dir, base.reports) for p in d.rglob("*") if p.is_file()}
    assert left == produced


def test_figure_and_tables_are_real(base: StageResult) -> None:
    png = (base.reports / "figures" / "fig02_profiles.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    seg = base.segments()
    for name, df, levels in (("dataset", seg, TURBULENCE_LEVELS),
                             ("dataset_ood", base.ood(), (OOD_TURBULENCE_LEVEL,))):
        md = (base.reports / "tables" / f"extra_{name}.md").read_text()
        assert md.startswith("# ") and "|" in md
        table = pd.read_csv(base.reports / "tables" / f"extra_{name}.csv", index_col=0)
        present = set(df.regime.unique())
        assert present <= set(table.index) <= set(REGIMES)
        for level in levels:  # segment counts per regime x level match the file's
            assert f"n_{level}" in table.columns, (name, level, list(table.columns))
        counts = df.groupby(["regime", "turbulence"]).segment_id.nunique()
        for (regime, level), n in counts.items():
            assert table.loc[regime, f"n_{level}"] == n, (name, regime, level)
        per_regime = df.groupby("regime").segment_id.nunique()
        for regime, n in per_regime.items():
            assert table.loc[regime, "n_total"] == n, (name, regime)
        for regime, g in df.groupby("regime"):  # ranges in kt and ft (altitude = -z)
            assert table.loc[regime, "airspeed_kt_max"] == pytest.approx(
                g.airspeed.max() / KT_TO_FPS, abs=0.051)
            clean = g[~g.injected_glitch]  # glitch rows are left out of the ranges (documented)
            assert table.loc[regime, "altitude_ft_min"] == pytest.approx((-clean.z).min(), abs=0.051)


def test_stdout_prints_the_runs_table_link(base: StageResult) -> None:
    assert "MLflow run " in base.stdout
    assert "#/experiments/" in base.stdout and "workflowType=machine_learning" in base.stdout


# --------------------------------------------------------------------------- parquet
def test_parquet_columns_and_rows(base: StageResult) -> None:
    seg = base.segments()
    assert tuple(seg.columns) == SEGMENT_COLUMNS
    n = base.params["simulate"]["n_segments"]
    assert base.metrics()["n_diverged"] == 0
    assert len(seg) == n * base.window
    sizes = seg.groupby("segment_id").size()
    assert len(sizes) == n and (sizes == base.window).all()
    assert sorted(sizes.index) == list(range(n))
    num = seg.drop(columns=["regime", "turbulence", "reference"])
    assert np.isfinite(num.to_numpy(dtype=float)).all()
    assert seg.injected_glitch.dtype == bool
    assert pd.api.types.is_integer_dtype(seg.glitch_state)


def test_ood_parquet(base: StageResult) -> None:
    ood, seg = base.ood(), base.segments()
    assert tuple(ood.columns) == SEGMENT_COLUMNS
    n_ok = base.params["simulate"]["n_ood_segments"] - base.metrics()["n_diverged_ood"]
    assert n_ok >= 1
    assert len(ood) == n_ok * base.window
    assert set(ood.segment_id).isdisjoint(seg.segment_id)  # ids unique across both files
    assert set(ood.turbulence) == {OOD_TURBULENCE_LEVEL}
    assert np.isfinite(ood.drop(columns=["regime", "turbulence", "reference"])
                       .to_numpy(dtype=float)).all()


def test_time_axis_of_every_segment(base: StageResult) -> None:
    dt = base.params["base"]["dt_s"]
    dur = base.params["simulate"]["segment_duration_s"]
    for df in (base.segments(), base.ood()):
        for _, g in df.groupby("segment_id"):
            t = g.t.to_numpy()
            assert t[0] == 0.0
            assert t[-1] == pytest.approx(dur, abs=1e-9)
            np.testing.assert_allclose(np.diff(t), dt, rtol=0, atol=1e-9)


def test_psi_is_unwrapped(base: StageResult) -> None:
    for df in (base.segments(), base.ood()):
        for _, g in df.groupby("segment_id"):
            # A 2*pi wrap would be a ~6.3 rad jump; 0.1 rad per 5 ms is 20 rad/s of yaw.
            assert np.abs(np.diff(g.psi.to_numpy())).max() < 0.1


def test_labels_and_category_quotas(base: StageResult) -> None:
    seg = base.segments()
    per_seg = seg.groupby("segment_id")[["regime", "turbulence", "reference"]].nunique()
    assert (per_seg == 1).all().all()  # one label per segment
    first = seg.groupby("segment_id").first()
    n = len(first)
    for col, names in (("regime", REGIMES), ("turbulence", TURBULENCE_LEVELS),
                       ("reference", REFERENCES)):
        assert set(first[col]) <= set(names)
        # Default fractions are ~equal, so each category gets n/k segments up to rounding.
        counts = first[col].value_counts()
        for name in names:
            assert abs(counts.get(name, 0) - n / len(names)) < 1.0, (col, counts.to_dict())
    g = seg.glitch_state.to_numpy()
    flagged = seg.injected_glitch.to_numpy()
    assert (g[~flagged] == -1).all()
    assert ((g[flagged] >= 0) & (g[flagged] < len(STATES))).all()


def _touches_ground(g: pd.DataFrame) -> bool:
    """A take-off or landing segment: it stands on the ground (z = 0) at some sample."""
    return bool((g.z_true > -1e-6).any())


def test_ground_segments_exist_and_stand_on_the_floor(base: StageResult) -> None:
    """The tiny data hold take-off / landing hover segments (fraction 0.3): they reach z = 0
    and never go below it, and only hover segments do."""
    df = base.segments()
    ground = [sid for sid, g in df.groupby("segment_id") if _touches_ground(g)]
    assert ground, "no take-off or landing segment in the tiny data"
    assert set(df[df.segment_id.isin(ground)].regime) == {"hover"}
    assert df.z_true.max() <= 0.0


def test_recorded_states_integrate_their_derivatives(base: StageResult) -> None:
    """Noise goes on the states only ("derivatives stay exact"), so the trapezoid integral
    of each stored derivative follows the stored state to within the sensor noise."""
    dt = base.params["base"]["dt_s"]
    sigma = {s: SIGMA[g] for g, group in (("x", "xyz"), ("u", "uvw"), ("p", "pqr"),
                                           ("phi", ("phi", "theta", "psi"))) for s in group}
    for df in (base.segments(), base.ood()):
        for _, g in df.groupby("segment_id"):
            if _touches_ground(g):
                continue  # the ground floor acts after a step, outside the derivative
            clean = ~g.injected_glitch.to_numpy()
            for s in STATES:
                f, y = g[f"{s}_dot"].to_numpy(), g[s].to_numpy()
                integral = np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * dt)])
                d = y - integral
                d -= np.median(d[clean])
                assert np.abs(d[clean]).max() < 6.5 * sigma[s], s


def test_measured_is_truth_plus_noise_plus_glitches(base: StageResult) -> None:
    """measured = truth + sensor noise + injected glitches: away from glitches the difference
    has zero mean and the configured sigma per state; at a glitch it is the glitch on the one
    flagged state (at least magnitude_sigma x the floor); the truth integrates its derivatives
    to round-off (no noise on it)."""
    dt = base.params["base"]["dt_s"]
    sigma = {s: SIGMA[g] for g, group in (("x", "xyz"), ("u", "uvw"), ("p", "pqr"),
                                           ("phi", ("phi", "theta", "psi"))) for s in group}
    floor = {s: f for f, group in ((1.0, "xyz"), (0.5, "uvw"), (0.01, "pqr"),
                                   (0.01, ("phi", "theta", "psi"))) for s in group}
    for df in (base.segments(), base.ood()):
        glitch = df.injected_glitch.to_numpy()
        which = df.glitch_state.to_numpy()
        for j, s in enumerate(STATES):
            diff = df[s].to_numpy() - df[f"{s}_true"].to_numpy()
            clean = diff[~glitch]
            assert abs(clean.mean()) < 5 * sigma[s] / np.sqrt(len(clean)), s
            assert clean.std() == pytest.approx(sigma[s], rel=0.05), s
            hit = glitch & (which == j)
            assert np.all(np.abs(diff[hit]) >= 8.0 * floor[s] - 6 * sigma[s]), s
            other = glitch & (which != j)  # a glitch on another state leaves this one noisy only
            assert np.all(np.abs(diff[other]) < 6 * sigma[s]), s
        for _, g in df.groupby("segment_id"):
            if _touches_ground(g):
                continue  # the ground floor acts after a step, outside the derivative
            for s in ("x", "u", "q", "psi"):
                f, y = g[f"{s}_dot"].to_numpy(), g[f"{s}_true"].to_numpy()
                # Trapezoid error per step (turbulence and lags are held per step, so it is
                # not round-off); noise would make its RMS sqrt(2) sigma, 28x this bound.
                step = y[1:] - y[:-1] - 0.5 * (f[1:] + f[:-1]) * dt
                assert np.sqrt(np.mean(step ** 2)) < 0.05 * sigma[s], s


def test_plan_columns_are_what_the_controller_tracks(base: StageResult) -> None:
    """The recorded plan (ref_*) is followed: position within tens of ft, heading within a few
    degrees, and the plan's NED velocity is the time derivative of its position."""
    dt = base.params["base"]["dt_s"]
    for df in (base.segments(), base.ood()):
        for _, g in df.groupby("segment_id"):
            ref = g[["ref_x", "ref_y", "ref_z"]].to_numpy()
            pos = g[["x_true", "y_true", "z_true"]].to_numpy()
            assert np.linalg.norm(ref - pos, axis=1).max() < 150.0
            assert np.abs(g.ref_psi.to_numpy() - g.psi_true.to_numpy()).max() < np.radians(20)
            vel = g[["ref_vn", "ref_ve", "ref_vd"]].to_numpy()
            deriv = np.gradient(ref, dt, axis=0)
            # float32 storage of the plan: 2e-3 ft at 20,000 ft -> derivative noise ~0.5 ft/s
            assert np.median(np.abs(deriv - vel)) < 0.5


def _dcm_body_to_ned(phi: np.ndarray, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """3-2-1 Euler DCM (Stevens & Lewis), shape (n, 3, 3)."""
    cf, sf, ct, st_, cp, sp = (np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta),
                               np.cos(psi), np.sin(psi))
    return np.stack([
        np.stack([ct * cp, sf * st_ * cp - cf * sp, cf * st_ * cp + sf * sp], -1),
        np.stack([ct * sp, sf * st_ * sp + cf * cp, cf * st_ * sp - sf * cp], -1),
        np.stack([-st_, sf * ct, cf * ct], -1)], -2)


def test_units_and_frames_are_consistent(base: StageResult) -> None:
    for df in (base.segments(), base.ood()):
        df = df[~df.injected_glitch]
        c = _dcm_body_to_ned(df.phi.to_numpy(), df.theta.to_numpy(), df.psi.to_numpy())
        v_body = df[["u", "v", "w"]].to_numpy()
        speed = np.linalg.norm(v_body, axis=1)
        noise_v = 6 * (SIGMA["u"] * np.sqrt(3) + speed * SIGMA["phi"] * np.sqrt(3))
        # Position derivative (exact, NED) = C_b->NED (u, v, w) (noisy): same units, frames.
        v_ned = np.einsum("nij,nj->ni", c, v_body)
        err = np.linalg.norm(v_ned - df[["x_dot", "y_dot", "z_dot"]].to_numpy(), axis=1)
        assert (err < noise_v + 1e-6).all(), err.max()
        # Airspeed (ft/s) = |v_body - wind in body axes - turbulence (body)|.
        wind_ned = df[["wind_n", "wind_e", "wind_d"]].to_numpy()
        air = v_body - np.einsum("nji,nj->ni", c, wind_ned) - df[["turb_u", "turb_v",
                                                                  "turb_w"]].to_numpy()
        wind_noise = 6 * np.linalg.norm(wind_ned, axis=1) * SIGMA["phi"] * np.sqrt(3)
        err = np.abs(np.linalg.norm(air, axis=1) - df.airspeed.to_numpy())
        assert (err < 6 * SIGMA["u"] * np.sqrt(3) + wind_noise + 1e-6).all(), err.max()
        # NED: airborne means z < 0; a take-off or landing stands on the ground (z_true = 0,
        # the floor) and its measured z carries sensor noise there
        assert (df.z_true <= 0).all()
        on_ground = df.z_true > -1e-9
        assert (df.z[~on_ground & (df.z_true < -1.0)] < 0).all()
        assert (np.abs(df.phi) < np.deg2rad(80)).all() and (np.abs(df.theta) < np.deg2rad(80)).all()
        assert (np.abs(df.alpha) <= np.pi).all() and (np.abs(df.beta) <= np.pi / 2).all()


def test_regimes_fly_at_their_speeds(base: StageResult) -> None:
    first = base.segments().groupby("segment_id")
    mean_kt = first.airspeed.mean() / KT_TO_FPS
    regime = first.regime.first()
    # DESIGN: rotors below ~40 kt, wing above ~95 kt.
    assert (mean_kt[regime == "hover"] < 40).all(), mean_kt[regime == "hover"]
    assert (mean_kt[regime == "cruise"] > 95).all(), mean_kt[regime == "cruise"]


def test_training_wind_within_params(base: StageResult) -> None:
    sim = base.params["simulate"]
    wind = sim.get("wind", {})
    speed_max = wind.get("mean_speed_kt", [0.0, 15.0])[1] * KT_TO_FPS
    gusts = wind.get("gusts_max", 2) * wind.get("gust_amplitude_fps", [0.0, 10.0])[1]
    seg = base.segments()
    w = np.linalg.norm(seg[["wind_n", "wind_e", "wind_d"]].to_numpy(), axis=1)
    assert w.max() <= speed_max + gusts + 1e-6


# --------------------------------------------------------------------------- metrics
def test_metrics_json(base: StageResult) -> None:
    m = base.metrics()
    assert all(isinstance(v, (int, float)) and np.isfinite(v) for v in m.values())
    assert abs(m["eom_residual_abs_max"]) < 1e-9
    assert m["n_diverged"] == 0
    assert m["n_segments"] == base.params["simulate"]["n_segments"]
    seg = base.segments()
    for regime, g in seg.groupby("regime"):  # the table is in knots
        assert m[f"airspeed_kt_max.{regime}"] == pytest.approx(g.airspeed.max() / KT_TO_FPS,
                                                               abs=0.051)


def test_mlflow_run_logged(base: StageResult) -> None:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(base.uri)
    exps = [e for e in client.search_experiments() if e.name != "Default"]
    assert len(exps) == 1
    runs = [r for r in client.search_runs([exps[0].experiment_id])
            if r.data.tags.get("pipeline_parent") != "true"]  # each pipeline also has a parent
    assert len(runs) == 1
    run = runs[0]
    assert run.info.run_name == "simulate"
    assert run.info.status == "FINISHED"
    assert run.info.run_id in base.stdout
    params = run.data.params
    assert params["simulate.n_segments"] == str(base.params["simulate"]["n_segments"])
    assert params["simulate.run_duration_s"] == str(base.params["simulate"]["run_duration_s"])
    assert params["base.seed"] == str(base.params["base"]["seed"])
    assert json.loads(params["simulate.wind.mean_speed_kt"]) == [0.0, 15.0]
    # The run's metrics are the stage's headline (grouped with "/"), the same numbers as
    # reports/headline/simulate.json and the detailed file; the detailed file is an artifact.
    metrics = base.metrics()
    headline = json.loads((base.reports / "headline" / "simulate.json").read_text())
    assert set(run.data.metrics) == {f"simulate/{k}" for k in headline}
    for k, v in headline.items():
        assert run.data.metrics[f"simulate/{k}"] == pytest.approx(metrics[k]) == pytest.approx(v)
    assert run.data.tags.get("dvc_stage") == "simulate"
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert "fig02_profiles.png" in artifacts
    assert "metrics/simulate.json" in {a.path for a in client.list_artifacts(run.info.run_id,
                                                                           "metrics")}


# --------------------------------------------------------------------------- CLI errors
BAD_PARAMS = [
    pytest.param({"simulate": {"n_segmnts": 5}}, "simulate.n_segmnts", id="unknown-key"),
    pytest.param({"simulate": {"workers": "2"}}, "simulate.workers", id="wrong-type"),
    pytest.param({"simulate": {"wind": {"gusts_max": -1}}}, "simulate.wind.gusts_max",
                 id="negative-count"),
    pytest.param({"simulate": {"run_duration_s": 10.0, "segment_duration_s": 20.0}},
                 "segment_duration_s", id="segment-longer-than-run"),
]


def _run_cli(tmp_path: Path, params_arg: str, subprocess_env, repo_root: Path
             ) -> subprocess.CompletedProcess[str]:
    env = subprocess_env(MLFLOW_TRACKING_URI=f"sqlite:///{tmp_path / 'mlflow.db'}")
    return warm.run(  # the real script, started warm (tests/warm.py)
        [repo_root / "stages" / "simulate.py", "--params", params_arg,
         "--out-dir", tmp_path / "D", "--reports-dir", tmp_path / "R"],
        cwd=tmp_path, env=env, timeout=120)


def _assert_nothing_written(tmp_path: Path, keep: set[str]) -> None:
    for d in ("D", "R"):
        p = tmp_path / d
        assert not p.exists() or not any(p.rglob("*")), f"{d} written: {list(p.rglob('*'))}"
    assert {p.name for p in tmp_path.iterdir()} - {"D", "R"} == keep


@pytest.mark.parametrize(("raw", "key"), BAD_PARAMS)
def test_bad_params_cli_exit_2_one_line_nothing_written(tmp_path: Path, raw, key,
                                                        subprocess_env, write_yaml,
                                                        repo_root: Path) -> None:
    write_yaml(tmp_path / "bad.yaml", raw)
    res = _run_cli(tmp_path, "bad.yaml", subprocess_env, repo_root)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error:") and key in lines[0], lines[0]
    _assert_nothing_written(tmp_path, {"bad.yaml"})  # not even the MLflow DB


def test_missing_params_file_cli(tmp_path: Path, subprocess_env, repo_root: Path) -> None:
    res = _run_cli(tmp_path, "nope.yaml", subprocess_env, repo_root)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "nope.yaml" in lines[0]
    _assert_nothing_written(tmp_path, set())


# --------------------------------------------------------------------------- determinism
OUTPUT_FILES = ["data/segments.parquet", "data/ood.parquet", "reports/figures/fig02_profiles.png",
                "reports/tables/extra_dataset.csv", "reports/tables/extra_dataset.md"]


def test_same_seed_same_bytes(base: StageResult, run_stage, tiny_params) -> None:
    again = run_stage("again", tiny_params())
    assert again.rc == 0
    for rel in OUTPUT_FILES:
        assert md5(base.root / rel) == md5(again.root / rel), rel


def test_different_seed_different_data(base: StageResult, run_stage, tiny_params) -> None:
    other = run_stage("seed", tiny_params(base={"seed": base.params["base"]["seed"] + 1}))
    assert other.rc == 0
    for rel in ("data/segments.parquet", "data/ood.parquet"):
        assert md5(base.root / rel) != md5(other.root / rel), rel
    a, b = base.segments(), other.segments()
    assert len(a) == len(b)  # same sizes, different draws
    assert not np.allclose(a.x.to_numpy(), b.x.to_numpy())


def test_data_independent_of_chunking_and_workers(base: StageResult, tmp_path: Path) -> None:
    """dataset.py: 'the bytes of a run do not depend on chunking or worker count'. The stage ran
    2 chunks on 2 workers; here the same runs go through one chunk in-process.

    Checked up to float round-off: the vectorised integrator's results differ in the last
    bits with the number of runs in a chunk (seen: seed 3, OOD run 2 alone in a chunk vs. with
    two others, |diff| <= 2e-11 ft*lbf on L), so the literal claim does not hold."""
    from uam_pinn.pipeline.params import parse_params
    from uam_pinn.pipeline.sim_config import dataset_config
    from uam_pinn.sim.dataset import TRAIN_STREAM, run_specs, write_dataset

    raw = copy.deepcopy(base.params)
    assert raw["simulate"]["chunk_size"] < raw["simulate"]["n_segments"]
    assert raw["simulate"]["workers"] > 1
    raw["simulate"].update(chunk_size=raw["simulate"]["n_segments"], workers=1)
    p = parse_params(raw)
    dest = tmp_path / "segments.parquet"
    cfg = dataset_config(p.simulate)
    diverged, _ = write_dataset(run_specs(cfg, p.base.seed, TRAIN_STREAM), cfg, p.base.seed,
                                p.base.dt_s, dest, 1)
    assert diverged == []
    a, b = base.segments(), pd.read_parquet(dest)
    assert a.shape == b.shape
    for col in a.columns:
        if a[col].dtype.kind == "f":
            np.testing.assert_allclose(a[col], b[col], rtol=1e-9, atol=1e-9, err_msg=col)
        else:
            assert (a[col].to_numpy() == b[col].to_numpy()).all(), col


def test_chunk_whose_runs_all_diverge(tmp_path: Path, tiny_params, monkeypatch) -> None:
    """A chunk whose runs all diverge must give a file with the schema and no rows (and the
    diverged runs reported), not a pyarrow crash. The real simulator runs; only its divergence
    flags are forced, since no parameter set reliably makes every run of a chunk diverge."""
    import uam_pinn.sim.dataset as dataset
    from uam_pinn.pipeline.params import parse_params
    from uam_pinn.pipeline.sim_config import dataset_config
    from uam_pinn.sim.dataset import TRAIN_STREAM, run_specs, write_dataset
    from uam_pinn.sim.simulate import ChunkResult

    real = dataset.integrate_chunk

    def all_diverge(*args, **kwargs):
        result = real(*args, **kwargs)
        return ChunkResult(result.samples, np.ones_like(result.diverged))

    monkeypatch.setattr(dataset, "integrate_chunk", all_diverge)
    p = parse_params(tiny_params(simulate={"chunk_size": 3}))
    cfg = dataset_config(p.simulate)
    specs = run_specs(cfg, p.base.seed, TRAIN_STREAM)[:3]
    dest = tmp_path / "segments.parquet"
    diverged, _ = write_dataset(specs, cfg, p.base.seed, p.base.dt_s, dest, 1)
    assert diverged == [0, 1, 2]
    df = pd.read_parquet(dest)
    assert tuple(df.columns) == SEGMENT_COLUMNS and len(df) == 0


# --------------------------------------------------------------------------- turbulence response
def test_turbulence_response_table_one_row_per_regime_and_level(base: StageResult) -> None:
    seg = base.segments()
    table = pd.read_csv(base.reports / "tables" / "extra_turbulence_response.csv")
    expected = set(map(tuple, seg[["regime", "turbulence"]].drop_duplicates().to_numpy()))
    got = list(map(tuple, table[["regime", "turbulence"]].to_numpy()))
    assert len(got) == len(set(got)) and set(got) == expected
    counts = seg.groupby(["regime", "turbulence"])["segment_id"].nunique()
    for _, row in table.iterrows():
        assert row["n_segments"] == counts[(row["regime"], row["turbulence"])]
        # The 95th percentile of |true - plan| from the data's own columns.
        g = seg[(seg.regime == row["regime"]) & (seg.turbulence == row["turbulence"])]
        d = np.sqrt((g.x_true - g.ref_x) ** 2 + (g.y_true - g.ref_y) ** 2 + (g.z_true - g.ref_z) ** 2)
        assert row["pos_dev_p95_ft"] == pytest.approx(np.percentile(d, 95), rel=1e-9)
    md = (base.reports / "tables" / "extra_turbulence_response.md").read_text()
    assert md.startswith("# ") and "lbf" in md
    png = (base.reports / "figures" / "extra_turbulence_response.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_hover_force_std_grows_with_turbulence() -> None:
    """One hover plan flown in each turbulence level with the same seed: the std of the
    vertical force Z rises with the level (the inflow-dependent rotors and the wind-profile
    Dryden floor make hover turbulence felt; with thrust = k Omega^2 and a 10 ft/s floor it
    was 0.4-4 lbf). Same plan and seed, so only the turbulence differs."""
    from uam_pinn.sim.fly import Waypoint, fly

    plan = [Waypoint(0.0, (0.0, 0.0, -300.0), (0.0, 0.0, 0.0)),
            Waypoint(20.0, (0.0, 0.0, -300.0), (0.0, 0.0, 0.0))]
    std_z = [float(fly(plan, turbulence=level, seed=4, dt=0.01)["Z"].iloc[200:].std())
             for level in TURBULENCE_LEVELS]
    assert all(a < b for a, b in zip(std_z, std_z[1:])), std_z
    assert std_z[-1] > 20.0, std_z  # tens of lbf at severe, not the old few lbf