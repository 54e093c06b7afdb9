"""Headline metrics (``uam_pinn.pipeline.headline``): the few numbers per stage declared as DVC
metrics and logged to MLflow."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml

from uam_pinn.pipeline import headline
from uam_pinn.pipeline.tracking.lineage import group_key

REPO = Path(__file__).resolve().parents[2]


def _forecast_detail() -> dict:
    def horizons(err5: float) -> dict:
        return {"0.5": {"pos_err_median_ft": 0.3, "n_diverged": 1},
                "5": {"pos_err_median_ft": err5, "coverage": [0.9, 0.95, 0.97], "n_diverged": 2},
                "15": {"pos_err_median_ft": None, "n_diverged": 4}}
    return {"wall_time_s": 12.5,
            "splits": {"test": {"models": {"forecaster": {"horizons": horizons(11.0)},
                                           "imm": {"horizons": horizons(9.0)}}},
                       "ood": {"models": {"forecaster": {"horizons": horizons(30.0)}}}}}


def test_forecast_headline_picks_values_from_the_detail() -> None:
    flat = headline.headline("forecast", _forecast_detail())
    assert flat["test.forecaster.median_ft_5s"] == 11.0
    assert flat["test.imm.median_ft_5s"] == 9.0
    assert flat["ood.forecaster.median_ft_5s"] == 30.0
    assert flat["test.forecaster.min_axis_coverage_5s"] == 0.9  # the worst axis
    assert flat["test.forecaster.diverged"] == 1 + 2 + 4  # summed over horizons
    assert flat["wall_time_s"] == 12.5


def test_missing_or_non_finite_values_are_left_out_not_invented() -> None:
    flat = headline.headline("forecast", _forecast_detail())
    assert "test.forecaster.median_ft_15s" not in flat  # None in the detail
    assert not any(k.startswith("test.forecaster_plan.") for k in flat)  # model not scored
    detail = {"n_segments": 10, "n_diverged": float("nan"), "wall_time_s": float("inf")}
    assert headline.headline("simulate", detail) == {"n_segments": 10.0}


def test_a_key_holding_a_dot_is_found() -> None:
    """Horizon keys such as ``0.5`` hold a dot; the longest existing key wins."""
    detail = {"test": {"models": {"pinn": {"rollout": {"position_error_ft_median":
                                                       {"0.1": 0.6, "1": 5.7}}}}}}
    flat = headline.headline("evaluate", detail)
    assert flat == {"test.pinn.rollout_median_ft_1s": 5.7}
    assert headline._lookup(detail, "test.models.pinn.rollout.position_error_ft_median.0.1") == 0.6


def test_unknown_stage_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="no headline for stage 'nope'"):
        headline.headline("nope", {})


def test_nest_and_mlflow_keys() -> None:
    flat = {"test.imm.median_ft_5s": 9.0, "wall_time_s": 1.0}
    assert headline.nest(flat) == {"test": {"imm": {"median_ft_5s": 9.0}}, "wall_time_s": 1.0}
    keys = headline.mlflow_keys("forecast", flat)
    assert {group_key(k) for k in keys} == {"forecast/test/imm/median_ft_5s", "forecast/wall_time_s"}


def test_group_key_keeps_a_dot_between_digits() -> None:
    assert group_key("splits.test.models.pinn.horizons.0.5.nll") == \
        "splits/test/models/pinn/horizons/0.5/nll"
    assert group_key("horizons.15.crps_ft") == "horizons/15/crps_ft"
    assert group_key("precision.p") == "precision/p"


@pytest.mark.parametrize("stage", sorted(set(headline.STAGES) - {"report"}))
def test_committed_metrics_give_a_small_nonempty_headline(stage: str) -> None:
    """On the committed detailed metrics, every headline has 1..MAX_KEYS keys (an empty one
    would mean the picks no longer match the files)."""
    path = REPO / "reports" / "metrics" / f"{stage}.json"
    if not path.is_file():
        pytest.skip(f"{path.name} not committed")
    flat = headline.headline(stage, json.loads(path.read_text()))
    assert 1 <= len(flat) <= headline.MAX_KEYS, flat
    assert all(math.isfinite(v) for v in flat.values())


def test_write_headline_writes_the_nested_file_and_logs_grouped_keys(tmp_path: Path) -> None:
    logged = {}

    class Run:  # a stand-in for the run object's one method used here
        def log_headline(self, metrics):
            logged.update(metrics)

    flat = headline.write_headline(tmp_path, "forecast", _forecast_detail(), Run())
    written = json.loads((tmp_path / "headline" / "forecast.json").read_text())
    assert written == headline.nest(flat)
    assert logged == {f"forecast/{k}": v for k, v in flat.items()}


def test_every_stage_with_a_headline_declares_it_as_its_dvc_metrics() -> None:
    """dvc.yaml: each stage's only ``metrics:`` entry is reports/headline/<stage>.json, and its
    detailed reports/metrics/<stage>.json, if any, is a plain (uncached) output."""
    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    declared = {}
    for name, stage in stages.items():
        for entry in stage.get("metrics", []):
            path = entry if isinstance(entry, str) else next(iter(entry))
            declared.setdefault(name, []).append(path)
        outs = [o if isinstance(o, str) else next(iter(o)) for o in stage.get("outs", [])]
        assert not any(o.startswith("reports/headline/") for o in outs), name
    expected = {s: [f"reports/headline/{s}.json"] for s in headline.STAGES}
    assert declared == expected


def test_forecast_headline_fits_with_every_model_scored_at_every_horizon() -> None:
    """Every row the forecast stage can write (forecast_tables.LABELS: the baselines, the
    rolled-out one-step models, our forecasters and their recalibrated rows), finite at every
    horizon: the headline still holds at most MAX_KEYS keys (the function refuses more), and
    it keeps our four forecasters at 5 and 15 s."""
    from uam_pinn.reporting.forecast_tables import LABELS

    def horizons() -> dict:
        return {h: {"pos_err_median_ft": 1.0, "coverage": [0.95, 0.95, 0.95], "n_diverged": 0}
                for h in ("0.5", "1", "2", "5", "10", "15")}
    models = {name: {"horizons": horizons()} for name in LABELS}
    detail = {"wall_time_s": 1.0, "splits": {s: {"models": models} for s in ("test", "ood")}}
    flat = headline.headline("forecast", detail)
    assert len(flat) <= headline.MAX_KEYS
    for name in ("forecaster", "forecaster_plan", "direct", "direct_plan"):
        assert {f"test.{name}.median_ft_5s", f"test.{name}.median_ft_15s"} <= set(flat)
