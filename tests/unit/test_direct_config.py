"""Params -> the direct forecasters' training configs (pipeline.direct_config, stage
train_direct): each setting comes from the params key that names it, and a plan prior that
cannot read the plan at every forecast horizon is refused by params validation, naming the key."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from test_params import error_of, nested

from uam_pinn.pipeline.direct_config import DIRECT_MODELS, direct_config
from uam_pinn.pipeline.params import parse_params

REPO = Path(__file__).resolve().parents[2]

RAW = {
    "forecaster": {"history_s": 1.2, "history_step_s": 0.1, "step_s": 0.1, "history_fit_s": 0.1,
                   "members": 4, "hidden": [32], "epochs": 3, "lr": 0.01, "batch_size": 128,
                   "origins_stride_s": 0.7, "patience": 2, "kinematic_prior": True,
                   "noise": {"enabled": True, "position_ft": 0.3}},
    "forecaster_plan": {"lookahead_s": [0.0, 0.1], "plan_prior": True, "noise_injection": False},
    "forecast": {"horizons_s": [0.5, 2.0, 4.0], "history_s": 2.0},
    "direct": {"members": 6, "hidden": [64, 48], "epochs": 9, "origins_stride_s": 0.25,
               "noise_injection": True, "plan_lookahead_s": [0.0, 0.5, 2.0, 4.0, 6.0],
               "plan_prior": "plan", "plan_from_s": 3.0, "plan_noise_injection": False},
    "base": {"seed": 7},
}


@pytest.mark.parametrize("plan", [False, True])
def test_direct_settings_come_from_direct_and_the_rest_from_forecaster(plan: bool) -> None:
    params = parse_params(RAW)
    spec = direct_config(params, plan=plan)
    c = spec.config
    assert (c.members, c.hidden, c.epochs, c.origins_stride_s) == (6, (64, 48), 9, 0.25)
    # shared with the multi-step forecaster
    assert (c.lr, c.batch_size, c.patience, c.seed) == (0.01, 128, 2, 7)
    assert c.noise.position_ft == 0.3
    f = c.feature
    assert (f.history_s, f.history_step_s, f.history_fit_s) == (1.2, 0.1, 0.1)
    # the direct model has its own prior: never the multi-step kinematic or plan-step prior
    assert not f.kinematic_prior and not f.plan_prior
    assert spec.horizons_s == (0.5, 2.0, 4.0)
    if plan:
        assert f.plan_lookahead_s == (0.0, 0.5, 2.0, 4.0, 6.0)
        assert (spec.prior, spec.plan_from_s, c.noise_injection) == ("plan", 3.0, False)
    else:
        assert f.plan_lookahead_s == ()
        assert spec.prior == "cv" and math.isinf(spec.plan_from_s) and c.noise_injection


def test_the_stage_writes_one_folder_per_direct_model_and_only_one_reads_the_plan() -> None:
    """dvc.yaml's train_direct outputs are exactly models/<name> of DIRECT_MODELS (plus its
    reports), and exactly one of the models reads the flight plan."""
    import yaml

    stage = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]["train_direct"]
    outs = {o if isinstance(o, str) else next(iter(o)) for o in stage["outs"]}
    assert {o for o in outs if o.startswith("models/")} == {f"models/{n}" for n in DIRECT_MODELS}
    assert sorted(DIRECT_MODELS.values()) == [False, True]


@pytest.mark.parametrize("prior", ["plan", "blend"])
def test_a_plan_prior_missing_a_forecast_horizon_is_refused_naming_the_key(prior: str) -> None:
    raw = nested("direct.plan_prior", prior,
                 nested("direct.plan_lookahead_s", [0.0, 0.5, 1.0, 2.0, 5.0, 10.0]))
    msg = error_of(raw)  # default forecast.horizons_s ends at 15 s
    assert "direct.plan_lookahead_s" in msg and "missing [15.0]" in msg, msg
    assert "\n" not in msg


def test_the_cv_prior_needs_no_plan_at_the_horizons() -> None:
    raw = nested("direct.plan_prior", "cv", nested("direct.plan_lookahead_s", [0.0, 1.0]))
    assert parse_params(raw).direct.plan_lookahead_s == [0.0, 1.0]
