"""Simulated encounters: outcomes by hand, and a tiny simulated set round-tripping frames."""

from __future__ import annotations

import numpy as np
import pytest

from uam_pinn.sim.encounters import (
    EncounterConfig,
    EncounterSet,
    outcomes,
    simulate_encounters,
)


def test_outcomes_by_hand() -> None:
    t = np.arange(0, 10.001, 0.5)
    own = np.stack([200 * t, 0 * t, -1000 + 0 * t], axis=1)[None]
    intr = np.stack([2000 - 200 * t, 300 + 0 * t, -1050 + 0 * t], axis=1)[None]
    out = outcomes(own, intr, 0.5, [(500.0, 100.0), (200.0, 100.0)])
    assert out["min_h_sep_ft"][0] == pytest.approx(300.0)
    assert out["t_cpa_s"][0] == pytest.approx(5.0)
    assert out["min_v_sep_ft"][0] == pytest.approx(50.0)
    assert bool(out["los_h500_v100"][0])
    # h < 500 (strictly) needs |dx| < 400: dx = 400 t - 2000, so t in (4, 6): first 4.5 s
    assert out["t_los_h500_v100_s"][0] == pytest.approx(4.5)
    assert not out["los_h200_v100"][0] and np.isnan(out["t_los_h200_v100_s"][0])


def test_tiny_set_simulates_and_round_trips() -> None:
    cfg = EncounterConfig(n_pairs=2, seed=3, horizon_s=3.0, history_s=1.0, lead_in_s=1.0,
                          cpa_time_s=(1.0, 2.0), chunk_pairs=1)
    es = simulate_encounters(cfg)
    assert es.history.shape == (2, 2, 201, 12) and es.future.shape == (2, 2, 60, 12)
    assert np.all(np.isfinite(es.history)) and not es.pairs["diverged"].any()
    # planned geometry is flown: realised min separation near the planned one (no manoeuvre
    # check; within 150 ft over 3 s of a settling controller)
    assert np.all(np.abs(es.pairs["min_h_sep_ft"] - es.pairs["planned_min_h_sep_ft"]) < 150)
    # the same pair whatever the chunking
    again = simulate_encounters(EncounterConfig(**{**cfg.__dict__, "chunk_pairs": 2}))
    np.testing.assert_array_equal(again.history_true[1], es.history_true[1])
    back = EncounterSet.from_frames(*es.to_frames())
    np.testing.assert_array_equal(back.future_true, es.future_true)
    assert back.separation == es.separation and back.dt_s == pytest.approx(cfg.dt_s)


def test_the_flight_plan_is_recorded_and_is_the_one_flown() -> None:
    cfg = EncounterConfig(n_pairs=2, seed=5, horizon_s=3.0, history_s=1.0, lead_in_s=2.0,
                          cpa_time_s=(1.0, 2.0), chunk_pairs=2)
    es = simulate_encounters(cfg)
    assert es.history_plan.shape == (2, 2, 201, 7) and es.future_plan.shape == (2, 2, 60, 7)
    # the controller tracks the plan: true position within 60 ft of the planned one, heading
    # within 0.3 rad, through the history and the horizon
    for plan, true in ((es.history_plan, es.history_true), (es.future_plan, es.future_true)):
        assert np.abs(plan[..., 0:3] - true[..., 0:3]).max() < 60.0
        dpsi = np.angle(np.exp(1j * (plan[..., 6] - true[..., 11])))
        assert np.abs(dpsi).max() < 0.3
    # the plan from the forecast time at 200 Hz: sample 0 at t = 0, held between the stored
    # 0.05 s samples, so every 10th sample is a stored one
    p200 = es.plan_from_origin()
    assert p200.shape == (2, 2, 1 + 60 * 10, 7)
    np.testing.assert_array_equal(p200[:, :, 0], es.history_plan[:, :, -1])
    np.testing.assert_array_equal(p200[:, :, 10::10], es.future_plan)
    back = EncounterSet.from_frames(*es.to_frames())
    np.testing.assert_array_equal(back.future_plan, es.future_plan)
    np.testing.assert_array_equal(back.history_plan, es.history_plan)
    # a file written before the plan columns loads without them
    states, pairs = es.to_frames()
    old = EncounterSet.from_frames(states.drop(columns=[c for c in states if c.startswith("ref_")]),
                                   pairs)
    assert old.history_plan is None
    with pytest.raises(ValueError, match="rerun the encounters stage"):
        old.plan_from_origin()
