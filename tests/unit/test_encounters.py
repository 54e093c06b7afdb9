"""Simulated encounters: outcomes by hand, and a tiny simulated set round-tripping frames."""

from __future__ import annotations

import numpy as np
import pytest

from uam_pinn.sim.encounters import EncounterConfig, EncounterSet, outcomes, simulate_encounters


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
