"""The research benchmarks (benchmarks/forecast_ablation.py, physics_seeds.py,
forecast_seeds.py and direct_forecast.py) on tiny or smoke settings, on the smoke pipeline's data and models (its
frozen copy: the workspace as the smoke ``dvc repro`` left it, which no test changes, so this
module runs on either worker)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from pipeline import _ok

pytestmark = [pytest.mark.slow, pytest.mark.timeout(580)]


def test_forecast_ablation_tiny_on_the_smoke_data(smoke: dict[str, Any], tmp_path: Path) -> None:
    """benchmarks/forecast_ablation.py trains its variants on the smoke pipeline's processed
    data and takes the paper PINN's row from that pipeline's forecast.json."""
    _ok(smoke["repro"])
    root = smoke["frozen"]
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "forecast_ablation.py"
    forecast_json = root / "reports" / "metrics" / "forecast.json"
    proc = subprocess.run(
        [sys.executable, str(script), "--tiny", "--seeds", "2", "--params", str(root / "params.yaml"),
         "--data-dir", str(root / "data" / "processed"), "--forecast-json", str(forecast_json),
         "--out-dir", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((tmp_path / "extra_forecast_ablation.json").read_text())
    rows = {r["name"]: r for r in summary["rows"]}
    assert list(rows)[0] == "paper PINN"
    assert {"forecaster", "- multi-step", "- history", "- line fit", "+ flight plan"} <= set(rows)
    # the noise-injection row toggles the forecaster's own setting
    injected = yaml.safe_load((root / "params.yaml").read_text())["forecaster"]["noise"]["enabled"]
    assert ("- noise injection" in rows) == injected and ("+ noise injection" in rows) != injected
    assert len(rows["forecaster"]["per_seed"]) == 2 and len(rows["+ flight plan"]["per_seed"]) == 2
    assert len(rows["- multi-step"]["per_seed"]) == 1
    # the physics rows are trained: the grey-box with its force R2 on the test split
    grey = rows["+ grey-box forces"]["per_seed"]
    assert len(grey) == 1 and set(grey[0]["force_r2_test"]) == {"X", "Y", "Z", "L", "M", "N", "mean"}
    assert len(rows["+ lambda x EoM"]["per_seed"]) == 1
    # the limited-data block (2 segments when tiny): 2 seeds each, both physics variants
    # put against the forecaster on the same segments
    # (at the longest horizon when the smoke protocol has no 5 s one)
    assert len(rows["forecaster (2 segments)"]["errors_5s"]) == 2
    assert {d["model"] for d in summary["limited_data"]} == {
        "+ grey-box forces (2 segments)", "+ lambda x EoM (2 segments)"}
    assert all(d["verdict"] != "holds" for d in summary["limited_data"])  # 2 seeds cannot hold
    pinn = json.loads(forecast_json.read_text())["splits"]["test"]["models"]["pinn"]["horizons"]
    assert rows["paper PINN"]["per_seed"][0]["median_ft"]["1"] == pinn["1"]["pos_err_median_ft"]
    md = (tmp_path / "extra_forecast_ablation.md").read_text()
    table = [line for line in md.split("Does physics")[0].splitlines() if line.startswith("| ")]
    assert len(table) == 1 + len(rows)  # header + one line per variant
    assert "Does physics help under limited data?" in md and "commit" in md


def test_physics_seeds_tiny_on_the_smoke_data(smoke: dict[str, Any], tmp_path: Path) -> None:
    """benchmarks/physics_seeds.py trains the paper's two 50-segment Table 1 rows with two
    training seeds on the smoke data; the seeds give different models, the file carries the
    per-segment errors the report's claim pools, and two seeds can never read 'holds'."""
    from uam_pinn.reporting import report

    _ok(smoke["repro"])
    root = smoke["frozen"]
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "physics_seeds.py"
    proc = subprocess.run(
        [sys.executable, str(script), "--tiny", "--seeds", "2", "--params", str(root / "params.yaml"),
         "--data-dir", str(root / "data" / "processed"), "--models-dir", str(root / "models"),
         "--out-dir", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads((tmp_path / "extra_physics_seeds.json").read_text())
    assert [r["name"] for r in doc["rows"]] == ["t1-initial", "t1-paper-2"]
    for row in doc["rows"]:
        assert row["n_segments"] == 50 and row["nodes"] == [64, 64]
        assert row["seeds"][1] - row["seeds"][0] == 1000
        assert len(row["per_segment"]["pinn"]) == len(row["per_segment"]["physics_free"]) == 2
        assert row["mse_n"]["pinn"][0] != row["mse_n"]["pinn"][1]  # the seed changes the model
    found = report.limited_data_verdicts(doc)
    assert len(found) == 2 and all(v.label != report.HOLDS for _, _, v in found)
    md = (tmp_path / "extra_physics_seeds.md").read_text()
    assert md.count("| t1-") == 2 and "Commit " in md
    bad = subprocess.run([sys.executable, str(script), "--seeds", "0", "--out-dir", str(tmp_path / "x")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "--seeds 0: must be at least 1" in bad.stderr
    assert not (tmp_path / "x").exists()


def test_forecast_seeds_on_the_smoke_data(smoke: dict[str, Any], tmp_path: Path) -> None:
    """benchmarks/forecast_seeds.py on the smoke pipeline: seed 0 is the pipeline's own model
    (trained with these params), scored exactly as the forecast stage scores it, so its
    medians are the stage's; seed 1 is trained here and differs; the pooled claims and the
    targets cover both forecasters, and two seeds can never read 'holds'."""
    _ok(smoke["repro"])
    root = smoke["frozen"]
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "forecast_seeds.py"
    proc = subprocess.run(
        [sys.executable, str(script), "--seeds", "2", "--params", str(root / "params.yaml"),
         "--data-dir", str(root / "data" / "processed"), "--models-dir", str(root / "models"),
         "--out-dir", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads((tmp_path / "extra_forecast_seeds.json").read_text())
    assert doc["seed0_from_pipeline"] is True and doc["n_seeds"] == 2
    assert doc["train_seeds"][1] - doc["train_seeds"][0] == 1000
    stage = json.loads((root / "reports" / "metrics" / "forecast.json").read_text())
    hs = [f"{h:g}" for h in doc["horizons_s"]]
    for name in ("forecaster", "forecaster_plan"):
        seed0, seed1 = doc["per_seed"][name]
        per_h = stage["splits"]["test"]["models"][name]["horizons"]
        assert seed0["median_ft"] == [per_h[h]["pos_err_median_ft"] for h in hs]
        assert seed0["diverged"] == sum(per_h[h]["n_diverged"] for h in hs)
        assert seed0["train_s"] is None and seed1["train_s"] > 0
        # seed 1 is a network of its own: initialised from base.seed + 1000
        assert [seed0["net_seed"], seed1["net_seed"]] == doc["train_seeds"]
        assert {c["other"] for c in doc["claims"] if c["model"] == name} >= {
            "constant_velocity", "imm"}
        assert any(t["model"] == name for t in doc["targets"])
    assert all(c["verdict"] != "holds" for c in doc["claims"])
    assert all(t["verdict"] != "holds" for t in doc["targets"])
    md = (tmp_path / "extra_forecast_seeds.md").read_text()
    assert md.count("| pooled [95 %] |") == 2 and "commit" in md
    bad = subprocess.run([sys.executable, str(script), "--seeds", "0", "--out-dir", str(tmp_path / "x")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "--seeds 0: must be at least 1" in bad.stderr
    assert not (tmp_path / "x").exists()


def test_direct_forecast_tiny_on_the_smoke_data(smoke: dict[str, Any], tmp_path: Path) -> None:
    """benchmarks/direct_forecast.py trains both direct models on the smoke pipeline's data,
    scores them by the protocol beside the pipeline's multi-step forecasters (whose medians on
    the same origins are the forecast stage's), and measures one forecast's latency of each, in
    process and behind both servers."""
    _ok(smoke["repro"])
    root = smoke["frozen"]
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "direct_forecast.py"
    proc = subprocess.run(
        [sys.executable, str(script), "--tiny", "--split", "test", "--params",
         str(root / "params.yaml"), "--data-dir", str(root / "data" / "processed"),
         "--models-dir", str(root / "models"), "--out-dir", str(tmp_path)],
        capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads((tmp_path / "extra_direct_forecast.json").read_text())
    stage = json.loads((root / "reports" / "metrics" / "forecast.json").read_text())
    hs = [f"{h:g}" for h in doc["horizons_s"]]
    for direct, multi in (("direct", "forecaster"), ("direct_plan", "forecaster_plan")):
        seed0, pipeline = doc["per_seed"][direct]
        assert seed0["train_s"] > 0 and pipeline["seed"] == "pipeline"
        per_h = stage["splits"]["test"]["models"][multi]["horizons"]
        assert pipeline["median_ft"] == [per_h[h]["pos_err_median_ft"] for h in hs]
        assert len(doc["vs_multistep"][direct]) == len(hs)
        assert doc["latency_ms"][direct]["p99"] > 0 and doc["latency_ms"][multi]["p99"] > 0
        assert any(t["model"] == direct for t in doc["targets"])
    # the plan model is held to plan following too, as the forecast stage holds its plan model
    assert {c["other"] for c in doc["claims"] if c["model"] == "direct_plan"} == {
        "constant_velocity", "imm", "plan_following"}
    assert all(t["verdict"] != "holds" for t in doc["targets"])  # one seed never holds
    # served: both servers for the models without the plan, only ours for the plan model
    assert set(doc["served_latency_ms"]) == {"direct", "forecaster"}
    assert set(doc["served_ours_latency_ms"]) == {"direct", "direct_plan", "forecaster"}
    assert all(st["p99"] > 0 for st in doc["served_ours_latency_ms"].values())
    md = (tmp_path / "extra_direct_forecast.md").read_text()
    assert "## Latency of one forecast, in process" in md and "| direct_plan |" in md
    assert "| direct_plan | `uam-pinn serve` |" in md
    bad = subprocess.run([sys.executable, str(script), "--models", "x", "--out-dir",
                          str(tmp_path / "x")], capture_output=True, text=True)
    assert bad.returncode == 2 and "--models x: allowed direct, direct_plan" in bad.stderr
    assert not (tmp_path / "x").exists()
