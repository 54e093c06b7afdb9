"""Tests for uam_pinn.reporting.report: REPORT.md is built from the metrics alone and its claims flip with
the numbers."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any, Callable

import pytest

from uam_pinn.reporting import report

STATES = ("x", "y", "z", "u", "v", "w", "p", "q", "r", "phi", "theta", "psi")
HORIZONS = ("0.1", "1.0", "5.0", "10.0", "20.0")


def _point(mse: float, pos_ft: float) -> dict[str, Any]:
    per = {s: {"mse_n": mse, "rmse_n": math.sqrt(mse), "mae_n": 0.8 * math.sqrt(mse),
               "rmse": 1.0, "mae": 0.8, "unit": "ft"} for s in STATES}
    return {"mse_n": mse, "rmse_n": math.sqrt(mse), "mae_n": 0.8 * math.sqrt(mse),
            "position_error_ft_mean": pos_ft, "position_error_ft_rms": 1.2 * pos_ft,
            "per_state": per}


def _unc(nll: float, epistemic: bool = True) -> dict[str, Any]:
    one = {"nll_n": nll, "crps_n": 0.05, "coverage_95": 0.93, "width_95_n": 0.4,
           "sigma_error_spearman": 0.6, "calibration": {"0.5": 0.48, "0.9": 0.88}}
    kinds = ("combined", "aleatoric", "epistemic") if epistemic else ("combined", "aleatoric")
    return {k: dict(one) for k in kinds}


N_SEG = 40


def _segs(mse: float, seeds: int = 1, mae: float | None = None) -> list[dict[str, Any]]:
    """Per-segment test errors (``onestep.segment_errors``) around a pooled mse_n, one summary
    per training seed; 10 pairs per segment, a +-5 % spread over segments."""
    mae = 0.8 * math.sqrt(mse) if mae is None else mae
    out = []
    for k in range(seeds):
        wobble = [1.0 + 0.05 * math.sin(1.7 * i + k) for i in range(N_SEG)]
        out.append({"segment_id": list(range(N_SEG)), "n": [10] * N_SEG,
                    "se_n": [mse * w for w in wobble], "ae_n": [mae * w for w in wobble]})
    return out


def _model(mse: float, us: float, pos_ft: float, prob: bool, epistemic: bool = True) -> dict:
    rollout = {"position_error_ft_median": {h: 1.5 * (i + 1) for i, h in enumerate(HORIZONS)},
               "position_error_ft_mean": {h: 2.0 * (i + 1) for i, h in enumerate(HORIZONS)},
               "diverged": 0}
    d: dict[str, Any] = {"predict_time_s": us * 0.08, "predict_us_per_sample": us,
                         "point": _point(mse, pos_ft), "rollout": rollout,
                         "physics": {"rms_trans": 0.03, "rms_rot": 0.04},
                         "per_segment": _segs(mse, 3)}
    if prob:
        d["uncertainty"] = _unc(-1.2, epistemic)
        d["sigma_by_regime"] = {"hover": 0.1, "transition": 0.3, "cruise": 0.2}
        d["sigma_accel_ratio"] = 1.5
        d["rollout"]["band_coverage_95"] = {h: 0.9 for h in HORIZONS}
    return d


def _split() -> dict[str, Any]:
    return {"n_pairs": 80000, "n_segments": 200, "truth_physics": {"rms_trans": 0.01, "rms_rot": 0.02},
            "models": {"pinn": _model(0.001234, 20.0, 0.5, True),
                       "physics_free": _model(0.002, 20.0, 0.6, True),
                       "standard_nn": _model(0.02, 5.0, 2.0, False),
                       "gmr": _model(0.1, 8.0, 4.0, True, epistemic=False),
                       "persistence": _model(0.5, 0.1, 9.0, False),
                       "constant_velocity": _model(0.3, 0.1, 7.0, False)}}


def make_metrics() -> dict[str, dict]:
    """Numbers for which every claim holds (3 training seeds of each trained model)."""
    return {
        "evaluate": {"config": {"target": "delta", "horizon_steps": 1, "dt_s": 0.005, "stride": 10,
                                "members": 50, "lambda": 1.0,
                                "rollout_horizons_s": [0.1, 1.0, 5.0, 10.0, 20.0],
                                "rollout_segments": 200},
                     "test": _split(), "ood": _split()},
        "train_pinn": {"ITL": 0.5646, "FTL": 0.2964880, "wall_time_s": 817.4, "n_pairs": 31960},
        "train_gmr": {"fit_time_s": 3.0, "n_samples": 1000},
        "train_standard_nn": {"ITL": 1.1, "FTL": 0.05, "wall_time_s": 60.0, "n_pairs": 31960},
        "train_physics_free": {"ITL": 0.9, "FTL": 0.2, "wall_time_s": 700.0, "n_pairs": 31960},
        "simulate": {"n_segments": 999, "n_diverged": 1, "airspeed_kt_min.hover": 0.2,
                     "airspeed_kt_max.hover": 31.3},
        "preprocess": {"n_train_segments": 799, "n_test_segments": 200, "n_ood_segments": 97},
        "table1": {"rows": [{"name": "initial", "n_segments": 50, "epochs": 20, "lr": 0.001,
                             "members": 10, "lambda": 1.0, "ITL": 0.9, "FTL": 0.7,
                             "test_mse_n": 0.01, "physics_free_test_mse_n": 0.02},
                            {"name": "optimal", "n_segments": 1000, "epochs": 100, "lr": 0.005,
                             "members": 50, "lambda": 1.0, "ITL": 0.56, "FTL": 0.29,
                             "test_mse_n": 0.001}]},
        "physics_seeds": {"rows": [
            {"name": name, "n_segments": 50, "lr": lr, "seed_differences": [-0.01] * 3,
             "per_segment": {"pinn": _segs(0.01, 3), "physics_free": _segs(0.02, 3),
                             "persistence": _segs(0.5), "constant_velocity": _segs(0.3)}}
            for name, lr in (("t1-initial", 0.001), ("t1-paper-2", 0.005))]},
    }


def claim(key: str) -> report.Claim:
    return next(c for c in report.CLAIMS if c.key == key)


def _models(m: dict) -> dict:
    return m["evaluate"]["test"]["models"]


def _swap(m: dict, a: str, b: str, *path: str) -> None:
    """Swap the value at ``path`` between models ``a`` and ``b`` on the test split."""
    da, db = _models(m)[a], _models(m)[b]
    for k in path[:-1]:
        da, db = da[k], db[k]
    da[path[-1]], db[path[-1]] = db[path[-1]], da[path[-1]]


def _swap_regimes(m: dict) -> None:
    s = _models(m)["pinn"]["sigma_by_regime"]
    s["hover"], s["transition"] = s["transition"], s["hover"]


def _swap_seeds(m: dict, row: int = 0) -> None:
    per = m["physics_seeds"]["rows"][row]["per_segment"]
    per["pinn"], per["physics_free"] = per["physics_free"], per["pinn"]


def _set(m: dict, model: str, mse: float, seeds: int = 3, mae: float | None = None) -> None:
    _models(m)[model]["per_segment"] = _segs(mse, seeds, mae)


FLIPS: dict[str, list[Callable[[dict], None]]] = {
    "beats_all": [lambda m: _swap(m, "pinn", "standard_nn", "per_segment"),
                  lambda m: _swap(m, "pinn", "gmr", "per_segment"),
                  lambda m: _set(m, "pinn", 0.001234, mae=1.0),  # worse on mae_n only
                  lambda m: _set(m, "gmr", 0.001),  # PINN beats NN only
                  lambda m: _set(m, "standard_nn", 0.0001)],  # PINN beats GMR only
    "order_nn": [lambda m: _swap(m, "pinn", "standard_nn", "per_segment"),
                 lambda m: _set(m, "standard_nn", 0.009)],
    "two_orders_gmr": [lambda m: _swap(m, "pinn", "gmr", "per_segment"),
                       lambda m: _set(m, "gmr", 0.04)],
    "bands_widen": [_swap_regimes, lambda m: _models(m)["pinn"].update(sigma_accel_ratio=1 / 1.5),
                    lambda m: _models(m)["pinn"]["sigma_by_regime"].update(cruise=0.4)],
    "limited_data": [_swap_seeds, lambda m: _swap_seeds(m, 1)],  # either row against suffices
    "physics_default": [lambda m: _swap(m, "pinn", "physics_free", "per_segment")],
    "compute_time": [lambda m: _models(m)["pinn"].update(predict_us_per_sample=60.0)],
}

MISSING: dict[str, list[Callable[[dict], None]]] = {
    "beats_all": [lambda m: _models(m).pop("gmr"), lambda m: _models(m)["pinn"].pop("per_segment"),
                  lambda m: _models(m)["persistence"].pop("per_segment")],
    "order_nn": [lambda m: _models(m).pop("standard_nn"),
                 lambda m: _models(m)["pinn"]["per_segment"][0].pop("se_n")],
    "two_orders_gmr": [lambda m: _models(m)["gmr"].pop("per_segment")],
    "bands_widen": [lambda m: _models(m)["pinn"].pop("sigma_by_regime"),
                    lambda m: _models(m)["pinn"].pop("sigma_accel_ratio")],
    "limited_data": [lambda m: m.pop("physics_seeds"),
                     lambda m: m["physics_seeds"]["rows"][0]["per_segment"].pop("physics_free"),
                     lambda m: [r.update(n_segments=100) for r in m["physics_seeds"]["rows"]]],
    "physics_default": [lambda m: _models(m).pop("physics_free")],
    "compute_time": [lambda m: _models(m)["standard_nn"].pop("predict_us_per_sample"),
                     lambda m: m.pop("evaluate")],
}


def test_every_claim_has_cases() -> None:
    keys = {c.key for c in report.CLAIMS}
    assert keys == set(FLIPS) == set(MISSING)
    assert all(c.threshold and c.text for c in report.CLAIMS)


@pytest.mark.parametrize("key", sorted(FLIPS))
def test_claim_holds_on_fixture(key: str) -> None:
    measurement, verdict = claim(key).evaluate(make_metrics())
    assert verdict == report.HOLDS, measurement


@pytest.mark.parametrize("key,i", [(k, i) for k, fs in sorted(FLIPS.items()) for i in range(len(fs))])
def test_claim_flips_when_numbers_flip(key: str, i: int) -> None:
    m = make_metrics()
    FLIPS[key][i](m)
    measurement, verdict = claim(key).evaluate(m)
    assert verdict == report.FAILS, measurement


@pytest.mark.parametrize("key,i", [(k, i) for k, fs in sorted(MISSING.items()) for i in range(len(fs))])
def test_claim_not_measured_without_inputs(key: str, i: int) -> None:
    m = make_metrics()
    MISSING[key][i](m)
    assert claim(key).evaluate(m)[1] == report.UNMEASURED


def test_limited_data_not_measured_names_the_seeds_benchmark() -> None:
    m = make_metrics()
    m.pop("physics_seeds")
    assert "benchmarks/physics_seeds.py" in claim("limited_data").evaluate(m)[0]


#: Claims about the trained models that compare models on intervals (the seed rule applies).
SEEDED = ("beats_all", "order_nn", "two_orders_gmr", "physics_default", "bands_widen")


@pytest.mark.parametrize("key", SEEDED)
def test_one_training_seed_is_inconclusive_even_when_the_numbers_favour_the_pinn(key: str) -> None:
    m = make_metrics()
    for name, d in _models(m).items():
        d["per_segment"] = d["per_segment"][:1]
    measurement, verdict = claim(key).evaluate(m)
    assert verdict == report.INCONCLUSIVE, measurement
    assert "1 seed" in measurement or "needs >= 3" in measurement


def test_limited_data_with_two_seeds_is_inconclusive() -> None:
    m = make_metrics()
    for r in m["physics_seeds"]["rows"]:
        r["per_segment"]["pinn"] = r["per_segment"]["pinn"][:2]
    assert claim("limited_data").evaluate(m)[1] == report.INCONCLUSIVE


def test_a_tie_is_inconclusive_not_a_failure() -> None:
    m = make_metrics()
    _models(m)["physics_free"]["per_segment"] = copy.deepcopy(_models(m)["pinn"]["per_segment"])
    assert claim("physics_default").evaluate(m)[1] == report.INCONCLUSIVE


def test_a_model_that_beats_the_other_but_not_the_naive_baselines_is_inconclusive() -> None:
    m = make_metrics()
    _set(m, "persistence", 0.0001, seeds=1)
    measurement, verdict = claim("physics_default").evaluate(m)
    assert verdict == report.INCONCLUSIVE and "naive" in measurement, measurement


def test_one_row_holding_and_one_inconclusive_reads_inconclusive() -> None:
    m = make_metrics()
    per = m["physics_seeds"]["rows"][1]["per_segment"]
    per["physics_free"] = copy.deepcopy(per["pinn"])
    assert claim("limited_data").evaluate(m)[1] == report.INCONCLUSIVE


@pytest.mark.parametrize("nn_mse,verdict", [(0.0101, report.HOLDS), (0.0099, report.FAILS)])
def test_order_nn_threshold_is_ten(nn_mse: float, verdict: str) -> None:
    m = make_metrics()  # the same +-5 % pattern for both: the ratio interval is a point
    _set(m, "pinn", 0.001)
    _set(m, "standard_nn", nn_mse)
    assert claim("order_nn").evaluate(m)[1] == verdict


@pytest.mark.parametrize("gmr_mse,verdict", [(0.0501, report.HOLDS), (0.0499, report.FAILS)])
def test_two_orders_threshold_is_fifty(gmr_mse: float, verdict: str) -> None:
    m = make_metrics()
    _set(m, "pinn", 0.001)
    _set(m, "gmr", gmr_mse)
    assert claim("two_orders_gmr").evaluate(m)[1] == verdict


@pytest.mark.parametrize("pinn_us,verdict", [(50.0, report.HOLDS), (50.5, report.FAILS)])
def test_compute_time_threshold_is_ten_x_fastest(pinn_us: float, verdict: str) -> None:
    m = make_metrics()  # NN 5 us is the faster baseline
    _models(m)["pinn"]["predict_us_per_sample"] = pinn_us
    assert claim("compute_time").evaluate(m)[1] == verdict


def _section(text: str, title: str) -> str:
    start = text.index(f"## {title}")
    end = text.find("\n## ", start + 1)
    return text[start:end if end >= 0 else None]


def _table_rows(section: str) -> list[list[str]]:
    rows = [ln for ln in section.splitlines() if ln.startswith("|")]
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in rows[2:]]  # skip header, rule


def test_render_has_every_section_and_figure() -> None:
    text = report.render(make_metrics(), ["fig02_profiles.png", "fig08_pinn_loss.png"])
    for title in ("Data set", "Configuration", "Training", "Table 1", "Table 2",
                  "Table 3 (test split)", "Table 3 (out-of-distribution split)",
                  "Uncertainty (test split)", "Uncertainty (out-of-distribution split)",
                  "Rollout (test split)", "Rollout (out-of-distribution split)", "Claims", "Figures"):
        assert f"## {title}" in text, title
    assert "![fig02_profiles](figures/fig02_profiles.png)" in text
    assert "![fig08_pinn_loss](figures/fig08_pinn_loss.png)" in text
    assert "| 799 " in _section(text, "Data set")
    assert "0.2 to 31.3" in text


def test_table3_rows_in_model_order_with_formatted_numbers() -> None:
    m = make_metrics()
    _models(m).pop("physics_free")
    _models(m)["standard_nn"]["physics"]["rms_rot"] = float("nan")
    rows = _table_rows(_section(report.render(m), "Table 3 (test split)"))
    assert [r[0] for r in rows] == ["PINN ensemble", "standard NN", "GMR", "persistence",
                                    "constant velocity"]
    assert rows[0][1] == "0.001234" and rows[0][2] == f"{math.sqrt(0.001234):.4g}"
    assert rows[1][7] == "n/a"  # column 4 is the secondary score against the measured states
    assert rows[0][8] == "20"


def test_uncertainty_and_rollout_tables() -> None:
    text = report.render(make_metrics())
    rows = _table_rows(_section(text, "Uncertainty (test split)"))
    kinds = [(r[0], r[1]) for r in rows if r[1] in ("combined", "aleatoric", "epistemic")]
    assert ("GMR", "aleatoric") in kinds and ("GMR", "epistemic") not in kinds
    assert ("PINN ensemble", "epistemic") in kinds
    assert all(r[0] not in ("standard NN", "persistence") for r in rows)
    roll = _section(text, "Rollout (test split)")
    assert "20.0 s" in roll and "diverged" in roll and "95% band coverage" in roll
    cov = roll[roll.index("95% band coverage"):]
    assert "standard NN" not in cov and "PINN ensemble" in cov


def test_claims_table_follows_the_numbers() -> None:
    m = make_metrics()
    rows = {r[0]: r[3] for r in _table_rows(_section(report.render(m), "Claims"))}
    assert rows["PINN MSE an order of magnitude below NN"] == "holds"
    _swap(m, "pinn", "standard_nn", "per_segment")
    rows = {r[0]: r[3] for r in _table_rows(_section(report.render(m), "Claims"))}
    assert rows["PINN MSE an order of magnitude below NN"] == "does not hold"
    assert len(rows) == len(report.CLAIMS)


def test_paper_values_quoted_beside_ours() -> None:
    """Tables 1-3 carry the paper's published numbers (quoted from its text) in their paper
    column, and say why the scales differ."""
    text = report.render(make_metrics())
    assert "1.4851" in _section(text, "Table 2")
    assert "not comparable" in _section(text, "Table 2")
    rows = {r[0]: r for r in _table_rows(_section(text, "Table 3 (test split)"))}
    assert rows["PINN ensemble"][-1] == "0.0005/0.0216/0.0153"
    assert rows["standard NN"][-1] == "0.033/0.1816/0.1536"
    assert rows["GMR"][-1] == "0.1525/0.3905/0.3282"
    assert rows["persistence"][-1] == "not in the paper"
    assert "scales differ" in _section(text, "Table 3 (test split)")
    assert set(report.PAPER) == {"table1", "table2", "table3"}
    assert report.PAPER["table1"]["t1-initial"] == (188.73, 7.29)


def test_missing_optional_inputs_do_not_crash() -> None:
    m = make_metrics()
    m.pop("table1")
    m.pop("physics_seeds")
    m["evaluate"].pop("ood")
    text = report.render(m)
    assert "Table 1 sweep not run" in _section(text, "Table 1")
    assert "has not been evaluated" in _section(text, "Table 3 (out-of-distribution split)")
    bare = report.render({})
    assert "## Claims" in bare and "No figures." in bare
    assert bare.count("not measured") == len(report.CLAIMS)


def _write_reports(root: Path, metrics: dict[str, dict]) -> None:
    (root / "metrics").mkdir(parents=True)
    (root / "figures").mkdir()
    (root / "tables").mkdir()
    for stem, obj in metrics.items():
        stem, folder = {"table1": ("table1", "tables"),
                        "physics_seeds": ("extra_physics_seeds", "tables")}.get(stem, (stem, "metrics"))
        dest = root / folder / f"{stem}.json"
        dest.write_text(json.dumps(obj))
    for name in ("fig08_pinn_loss.png", "fig02_profiles.png"):
        (root / "figures" / name).write_bytes(b"\x89PNG")


def test_write_report_regenerates_from_metrics(tmp_path: Path) -> None:
    m = make_metrics()
    _write_reports(tmp_path, m)
    path = report.write_report(tmp_path)
    assert path == tmp_path / "REPORT.md"
    first = path.read_text()
    assert first == report.render(m, ["fig02_profiles.png", "fig08_pinn_loss.png"])
    assert first.index("fig02_profiles") < first.index("fig08_pinn_loss.png")
    assert "Table 1 sweep not run" not in first  # table1.json was read

    ev = copy.deepcopy(m["evaluate"])
    ev["test"]["models"]["pinn"]["point"]["mse_n"] = 0.0456789
    (tmp_path / "metrics" / "evaluate.json").write_text(json.dumps(ev))
    assert report.main(["--reports-dir", str(tmp_path)]) == 0
    second = path.read_text()
    assert second != first and "0.04568" in second and "0.04568" not in first
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".REPORT")]  # no temp left


def test_write_report_on_empty_dir(tmp_path: Path) -> None:
    text = report.write_report(tmp_path).read_text()
    assert "## Claims" in text and "No simulate/preprocess metrics found." in text


def test_module_cli(tmp_path: Path) -> None:
    _write_reports(tmp_path, make_metrics())
    out = subprocess.run([sys.executable, "-m", "uam_pinn.reporting.report", "--reports-dir", str(tmp_path)],
                         capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str(tmp_path / "REPORT.md")
    assert (tmp_path / "REPORT.md").is_file()


def test_fmt() -> None:
    assert report.fmt(None) == "n/a" and report.fmt(float("nan")) == "n/a"
    assert report.fmt(0.123456) == "0.1235" and report.fmt(12) == "12"
    assert report.fmt("Adam") == "Adam" and report.fmt([0.1, 1.0]) == "0.1, 1"


def test_training_table_reads_one_metrics_file_per_baseline_stage() -> None:
    text = report.render(make_metrics())
    training = text.split("## Training", 1)[1].split("\n## ", 1)[0]
    rows = [r for r in training.splitlines() if r.startswith("|")]
    # header, separator, then PINN, GMR, standard NN, physics-free in that order
    assert len(rows) == 2 + 4, rows
    assert "31960" in rows[-1] and "700" in rows[-1] and "0.9" in rows[-1], rows[-1]


@pytest.mark.parametrize("is_champion, champion, expected", [
    (True, 7, "yes: models:/uam-pinn-ensemble@champion is v7"),
    (False, 3, "no: @champion is v3"),
])
def test_report_names_the_registered_version_and_whether_it_is_the_champion(
        is_champion: bool, champion: int, expected: str) -> None:
    m = make_metrics()
    m["register"] = {"registered_version": 7, "champion_version": champion,
                     "is_champion": is_champion, "metric": "test.models.pinn.nll_n",
                     "score": -5.9, "reason": "r",
                     "forecaster": {"registered_version": None, "champion_version": None,
                                    "is_champion": False, "reason": "unreachable"}}
    section = report.render(m).split("## Registered models", 1)[1].split("\n## ", 1)[0]
    ensemble = next(r for r in section.splitlines() if r.startswith("| uam-pinn-ensemble"))
    assert [c.strip() for c in ensemble.split("|")][2] == "v7" and expected in ensemble, ensemble
    forecaster = next(r for r in section.splitlines() if r.startswith("| uam-pinn-forecaster"))
    assert "not registered" in forecaster


def test_report_without_register_metrics_says_so() -> None:
    assert "No register metrics found" in report.render(make_metrics())


def _seeds_doc() -> dict[str, Any]:
    return {"n_seeds": 3, "horizons_s": [1.0, 5.0], "seed0_from_pipeline": True,
            "provenance": {"when": "2026-12-24", "commit": "abc1234", "test_md5": "7a13bac7bf93"},
            "pooled_median_ft": {"forecaster": [[0.56, 0.52, 0.61], [None, None, None]]},
            "targets": [{"model": "forecaster", "target": "t1", "verdict": "holds",
                         "reason": "r1"},
                        {"model": "forecaster", "target": "t2", "verdict": "does not hold",
                         "reason": "r2"},
                        {"model": "forecaster", "target": "t3", "verdict": "does not hold",
                         "reason": "r3"}]}


def test_forecast_seeds_section_shows_the_pooled_medians_and_the_targets() -> None:
    assert report._forecast_seeds({}) == []
    same = {"forecast_seeds": _seeds_doc(),
            "register": {"test_data_md5": "7a13bac7bf939cd2aac447e505b4e8f3"}}
    text = "\n".join(report._forecast_seeds(same))
    flat = " ".join(text.split())  # the tables pad their columns
    assert "### The forecasters over 3 training seeds" in text
    assert "| forecaster | 0.56 [0.52, 0.61] | diverged |" in flat
    assert "Targets: 1 hold, 2 do not hold, 0 inconclusive." in text
    assert "| forecaster | t2 | does not hold | r2 |" in flat
    assert "is the pipeline's model" in text and "NOT the test data" not in text
    other = dict(same, register={"test_data_md5": "0" * 32})
    assert "NOT the test data of the rest of this report" in "\n".join(
        report._forecast_seeds(other))


def test_load_metrics_reads_the_forecast_seeds_table(tmp_path: Path) -> None:
    (tmp_path / "metrics").mkdir()
    (tmp_path / "tables").mkdir()
    (tmp_path / "tables" / "extra_forecast_seeds.json").write_text(json.dumps(_seeds_doc()))
    assert report.load_metrics(tmp_path)["forecast_seeds"]["n_seeds"] == 3


def _direct_doc() -> dict[str, Any]:
    doc = _seeds_doc()
    doc.pop("seed0_from_pipeline")
    doc["provenance"] = {"when": "2026-12-25", "commit": "def5678",
                         "data_md5": {"test": "7a13bac7bf93", "val": "8002b8f4fb1b"}}
    doc["pooled_median_ft"] = {"direct": [[0.1, 0.09, 0.11], [7.2, 6.3, 8.0]]}
    doc["latency_ms"] = {"direct": {"n": 300, "p50": 1.23, "p99": 1.4},
                         "forecaster": {"n": 100, "p50": 121.0, "p99": 171.0}}
    doc["served_latency_ms"] = {"direct": {"n": 300, "p50": 19.9, "p99": 33.0}}
    doc["served_ours_latency_ms"] = {"direct_plan": {"n": 300, "p50": 18.2, "p99": 23.0}}
    return doc


def test_direct_forecast_section_shows_medians_latency_and_targets(tmp_path: Path) -> None:
    assert report._direct_forecast({}) == []
    same = {"direct_forecast": _direct_doc(),
            "register": {"test_data_md5": "7a13bac7bf939cd2aac447e505b4e8f3"}}
    flat = " ".join("\n".join(report._direct_forecast(same)).split())
    assert "### The direct forecaster at the study's settings, 3 training seeds" in flat
    assert "| direct | 0.1 [0.09, 0.11] | 7.2 [6.3, 8] |" in flat
    assert "| direct | in process | 300 | 1.23 | 1.4 |" in flat
    assert "| direct | served (mlflow models serve) | 300 | 19.9 | 33 |" in flat
    assert "| direct_plan | served (uam-pinn serve) | 300 | 18.2 | 23 |" in flat
    assert "| forecaster | in process | 100 | 121 | 171 |" in flat
    assert "Targets: 1 hold, 2 do not hold, 0 inconclusive." in flat
    assert "NOT the test data" not in flat and "commit def5678" in flat
    other = dict(same, register={"test_data_md5": "0" * 32})
    assert "NOT the test data of the rest of this report" in "\n".join(
        report._direct_forecast(other))
    (tmp_path / "metrics").mkdir()
    (tmp_path / "tables").mkdir()
    (tmp_path / "tables" / "extra_direct_forecast.json").write_text(json.dumps(_direct_doc()))
    assert report.load_metrics(tmp_path)["direct_forecast"]["latency_ms"]["direct"]["n"] == 300


def _fc_summary(by_rule: bool = True) -> dict:
    def h(hs, n_div, rules):
        d = {"horizon_s": hs, "n": 100, "n_diverged": n_div, "pos_err_median_ft": 1.0}
        if by_rule:
            d["n_diverged_by_rule"] = dict(zip(("non_finite", "envelope", "cv_ratio"), rules))
        return d

    models = {"forecaster": {"horizons": {"1": h(1.0, 2, (0, 0, 2)), "5": h(5.0, 1, (0, 0, 1)),
                                          "15": h(15.0, 5, (1, 3, 1))}},
              "constant_velocity": {"horizons": {"1": h(1.0, 0, (0, 0, 0)),
                                                 "5": h(5.0, 0, (0, 0, 0)),
                                                 "15": h(15.0, 0, (0, 0, 0))}}}
    return {"splits": {"test": {"models": models}}, "settings": {"max_members": 10}}


def test_diverged_table_sums_each_rule_over_horizons_and_leaves_out_clean_models() -> None:
    from uam_pinn.reporting import forecast_tables as ft

    text = ft.diverged_table(_fc_summary(), "test")
    lines = text.splitlines()
    assert len(lines) == 3  # header, rule, one model: constant velocity never diverged
    # 8 diverged: 1 non-finite, 3 envelope, 4 ratio; 3 of them at 1 and 5 s
    assert lines[2] == f"| {ft.LABELS['forecaster']} | 8 | 1 | 3 | 4 | 3 |"
    assert ft.diverged_table(_fc_summary(by_rule=False), "test") == ""  # older JSON
    clean = _fc_summary()
    clean["splits"]["test"]["models"].pop("forecaster")
    assert ft.diverged_table(clean, "test") == "No forecast diverged."


def test_forecast_outputs_say_how_many_members_the_ensembles_rolled_out(tmp_path: Path) -> None:
    from uam_pinn.reporting import forecast as fc_report
    from uam_pinn.reporting import forecast_tables as ft

    s = _fc_summary()
    assert "first 10 members" in ft.members_note(s)
    assert ft.members_note({"splits": {}}) == ""
    for name in ("plots", "tables", "figures"):
        (tmp_path / name).mkdir()
    s["horizons_s"] = [1.0, 5.0, 15.0]
    s["splits"]["test"]["claims"] = []
    fc_report.write_outputs(s, tmp_path)
    md = (tmp_path / "tables" / "forecast.md").read_text()
    assert "first 10 members" in md and "## Diverged forecasts by rule" in md
