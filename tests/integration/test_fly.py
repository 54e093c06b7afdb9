"""uam_pinn.sim.fly: GUAM's example manoeuvres flown from waypoints.

- Hover2Cruise: hover at 300 ft, then accelerate to 180 ft/s (~107 kt) with a gentle climb.
- Climbing 90 deg turn of radius R = 3,600 ft at V = 188 ft/s, climbing 10 ft/s: the bank
  angle of a coordinated level turn is atan(V^2 / (g R)) = 17.0 deg (g = 32.174 ft/s^2).
Bounds are stated per check (tracking bounds: measured x ~2, measured values noted).
Units: ft, s, rad. dt = 0.02 s (RK4, 0.4 of the fastest 0.05 s actuator lag) keeps the file under 10 s.
"""

from __future__ import annotations

import numpy as np
import pytest

from uam_pinn.sim.fly import Waypoint, fly
from uam_pinn.sim.config import SensorNoiseConfig

G = 32.174
DT = 0.02


@pytest.fixture(scope="module")
def hover2cruise():
    plan = [Waypoint(0.0, (0.0, 0.0, -300.0), (0.0, 0.0, 0.0), 0.0),
            Waypoint(10.0, (0.0, 0.0, -300.0), (0.0, 0.0, 0.0), 0.0),
            Waypoint(70.0, (5400.0, 0.0, -450.0), (180.0, 0.0, -5.0), 0.0),
            Waypoint(90.0, (9000.0, 0.0, -550.0), (180.0, 0.0, -5.0), 0.0)]
    return fly(plan, noise=SensorNoiseConfig(enabled=False), dt=DT)


def test_hover2cruise_tracks(hover2cruise) -> None:
    df = hover2cruise
    assert not df.attrs["diverged"]
    err = np.hypot(np.hypot(df.x_true - df.ref_x, df.y_true - df.ref_y), df.z_true - df.ref_z)
    assert err.max() < 15.0, err.max()  # measured 6.3 ft
    end = df.t > 80.0
    speed = np.hypot(df.u_true[end], df.w_true[end])
    assert np.all(np.abs(speed - 180.0) < 9.0)  # within 5 % of the cruise speed (measured 0.1)
    for col in ("ref_vn", "ref_ve", "ref_vd", "ref_psi", "X", "Z", "M", "x", "x_true"):
        assert col in df


def test_measured_states_carry_the_sensor_noise() -> None:
    plan = [Waypoint(0.0, (0.0, 0.0, -300.0)), Waypoint(5.0, (0.0, 0.0, -300.0))]
    df = fly(plan, noise=SensorNoiseConfig(position_ft=0.5), dt=DT, seed=3)
    std = np.std(df.x - df.x_true)
    assert 0.45 < std < 0.55  # 501 samples of sigma 0.5 ft: +-10 % is > 3 sigma of the estimate


@pytest.fixture(scope="module")
def climbing_turn():
    v, r, climb = 188.0, 3600.0, 10.0
    w = v / r
    wps = [Waypoint(0.0, (0.0, 0.0, -1000.0), (v, 0.0, 0.0), 0.0)]
    t0 = 10.0
    x0 = v * t0
    t_turn = (np.pi / 2) / w
    for s in np.linspace(0.0, t_turn, 16):
        a = w * s
        wps.append(Waypoint(t0 + s, (x0 + r * np.sin(a), r * (1 - np.cos(a)), -1000.0 - climb * s),
                            (v * np.cos(a), v * np.sin(a), -climb), a))
    te = t0 + t_turn
    wps.append(Waypoint(te + 10.0, (x0 + r, r + 10.0 * v, -1000.0 - climb * t_turn),
                        (0.0, v, 0.0), np.pi / 2))
    return fly(wps, noise=SensorNoiseConfig(enabled=False), dt=DT), t0, te, v, r


def test_climbing_turn_bank_and_tracking(climbing_turn) -> None:
    df, t0, te, v, r = climbing_turn
    assert not df.attrs["diverged"]
    err = np.hypot(np.hypot(df.x_true - df.ref_x, df.y_true - df.ref_y), df.z_true - df.ref_z)
    assert err.max() < 25.0, err.max()  # measured 11.3 ft
    mid = (df.t > t0 + 8.0) & (df.t < te - 5.0)
    bank = np.rad2deg(np.mean(df.phi_true[mid]))
    assert bank == pytest.approx(np.rad2deg(np.arctan(v ** 2 / (G * r))), abs=3.0)  # measured 17.00 vs 16.97 deg
    assert df.psi_true.iloc[-1] == pytest.approx(np.pi / 2, abs=np.deg2rad(5.0))
