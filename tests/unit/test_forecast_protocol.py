"""Forecast origins and per-horizon validity (samples at 200 Hz)."""

from __future__ import annotations

import numpy as np
import pytest

from uam_pinn.evaluation.protocol import (
    Forecast,
    ProtocolConfig,
    forecast_from_states,
    horizon_steps,
    origin_indices,
    valid,
    valid_mask,
)


def test_defaults():
    cfg = ProtocolConfig()
    assert (cfg.origin_step_s, cfg.history_s, cfg.dt_s) == (0.5, 2.0, 0.005)
    assert cfg.horizons_s == (0.5, 1.0, 2.0, 5.0, 10.0, 15.0)
    np.testing.assert_array_equal(horizon_steps(cfg), [100, 200, 400, 1000, 2000, 3000])
    with pytest.raises(TypeError):
        ProtocolConfig(0.5)  # keyword-only


def test_origins_start_after_history_every_half_second_and_leave_the_shortest_horizon():
    cfg = ProtocolConfig()
    # 10 s segment: indices 0..1999; origins 400, 500, ... while o + 100 <= 1999
    o = origin_indices(2000, cfg)
    assert o[0] == 400 and np.all(np.diff(o) == 100)
    assert o[-1] == 1800
    assert len(origin_indices(400 + 100, cfg)) == 0   # last index 499 < 400 + 100
    np.testing.assert_array_equal(origin_indices(501, cfg), [400])


def test_each_horizon_has_its_own_origins():
    cfg = ProtocolConfig()
    n = 2000
    o = origin_indices(n, cfg)
    m = valid_mask(o, n, cfg)
    assert m.shape == (len(o), 6)
    assert m[:, 0].all()
    # 5 s = 1000 steps: origins <= 999 valid -> 400..900 (6 origins)
    assert m[:, 3].sum() == 6
    assert not m[:, 5].any()  # 15 s never fits in 10 s
    assert valid(999, 1000, n) and not valid(1000, 1000, n)


def test_reexports_forecast_helpers():
    mean = np.zeros((2, 3, 12))
    fc = forecast_from_states(mean)
    assert isinstance(fc, Forecast) and fc.pos_var is None and fc.vel_mean.shape == (2, 3, 3)
