"""Take-off and landing: hover plans from or onto the ground, and the ground as a floor.

Expected values come from the plan (its waypoints, the ground at z = 0) and hand-worked
kinematics, never from a previous run of the simulator.
"""

from __future__ import annotations

import numpy as np

from uam_pinn.data.schema import REFERENCES
from uam_pinn.sim.config import DatasetConfig, SensorNoiseConfig
from uam_pinn.sim.fly import fly
from uam_pinn.sim.reference import build_reference, plan_run
from uam_pinn.sim.simulate import (
    CRASH_SINK_RATE_FPS,
    RunEnvironment,
    _diverged,
    ground_contact,
    simulate_chunk,
)
from uam_pinn.sim.turbulence import TURBULENCE_W20_KT
from uam_pinn.sim.vehicle import LiftCruiseVehicle

DT = 0.005
KT = 1.0 / 0.592484  # ft/s per kt
EXACT = SensorNoiseConfig(enabled=False)


def test_takeoff_flown_starts_on_the_ground_and_reaches_the_plan_altitude() -> None:
    top = 60.0
    df = fly([(0.0, [0, 0, 0]), (4.0, [0, 0, 0]), (16.0, [0, 0, -top]), (24.0, [0, 0, -top])],
             turbulence="moderate", seed=3, noise=EXACT)
    z = df["z_true"].to_numpy()
    assert not df.attrs["diverged"]
    assert z[0] == 0.0
    assert np.all(z <= 0.0)  # the floor: never below the ground
    assert np.max(-z[df["t"] < 4.0]) < 3.0  # on (or just above) the ground before lift-off
    assert abs(-z[-1] - top) < 3.0  # at the plan altitude at the end (bound: 3 ft)


def test_landing_flown_ends_on_the_ground_slowly() -> None:
    top = 60.0
    df = fly([(0.0, [0, 0, -top]), (4.0, [0, 0, -top]), (20.0, [0, 0, 0]), (26.0, [0, 0, 0])],
             turbulence="moderate", seed=4, noise=EXACT)
    z, zdot = df["z_true"].to_numpy(), df["z_dot"].to_numpy()
    assert not df.attrs["diverged"]
    assert np.all(z <= 0.0)
    assert -z[-1] < 1.0  # within 1 ft of the ground
    assert np.max(np.abs(zdot[df["t"] > 24.0])) < 2.0  # vertical speed small (ft/s)


def test_ground_contact_is_a_floor() -> None:
    """Level attitude: body w is the NED sink rate, so the expected state is by hand."""
    s = np.zeros((3, 12))
    s[0, 2], s[0, 3:6] = 0.02, [5.0, -1.0, 3.0]  # below the ground, sinking at 3 ft/s
    s[1, 2], s[1, 5] = -1.0, 3.0  # above the ground: untouched
    s[2, 2], s[2, 5] = 0.1, CRASH_SINK_RATE_FPS + 5.0  # hits hard: a crash
    before = s.copy()
    crashed = ground_contact(s)
    np.testing.assert_array_equal(s[0, [2, 3, 4, 5]], [0.0, 5.0, -1.0, 0.0])
    np.testing.assert_array_equal(s[1], before[1])
    assert crashed.tolist() == [False, False, True]
    # Pitched 20 deg nose up: only the NED-down part of the velocity goes.
    th = np.deg2rad(20.0)
    p = np.zeros((1, 12))
    p[0, 2], p[0, 10] = 0.01, th
    v_ned = np.array([4.0, 0.0, 2.0])
    p[0, 3:6] = [v_ned[0] * np.cos(th) - v_ned[2] * np.sin(th), 0.0,
                 v_ned[0] * np.sin(th) + v_ned[2] * np.cos(th)]
    ground_contact(p)
    np.testing.assert_allclose(p[0, 3:6], [4.0 * np.cos(th), 0.0, 4.0 * np.sin(th)], atol=1e-12)
    # Standing on the ground is not a divergence; being below it is.
    on, below = np.zeros((2, 12)), np.zeros((1, 12))
    below[0, 2] = 0.5
    assert not _diverged(on).any() and _diverged(below).all()


def test_fraction_picks_ground_plans() -> None:
    t = np.arange(int(40.0 / DT) + 1) * DT
    for i in range(9):
        kind = REFERENCES[i % 3]
        plain = plan_run(np.random.default_rng([7, i]), "hover", kind, t, 20.0)
        never = plan_run(np.random.default_rng([7, i]), "hover", kind, t, 20.0,
                         takeoff_landing_fraction=0.0)
        np.testing.assert_array_equal(plain.vel, never.vel)
        assert plain.ground == ""
        ground = plan_run(np.random.default_rng([7, i]), "hover", kind, t, 20.0,
                          takeoff_landing_fraction=1.0)
        assert ground.ground in ("takeoff", "landing")
        alt = -build_reference(ground, DT)[:, 2]
        k0 = int(round(ground.window_start_s / DT))
        win = alt[k0:k0 + int(20.0 / DT) + 1]
        assert win.min() < 1e-3 and alt.min() > -1e-3  # the window holds ground; never below
        assert 40.0 - 1e-6 <= alt.max() <= 100.0 + 1e-6
        assert (alt[0] < 1e-9) == (ground.ground == "takeoff")
        # No horizontal motion while on the ground.
        assert np.all(np.abs(ground.vel[alt < 1e-6, :2]) < 1e-9)


def _env(level: str, n_steps: int, seed: int) -> RunEnvironment:
    rng = np.random.default_rng(seed)
    return RunEnvironment(TURBULENCE_W20_KT[level] * KT, np.array([6.0, -3.0, 0.0]),
                          np.zeros(0), np.zeros(0), np.zeros((0, 3)),
                          rng.standard_normal((n_steps + 1, 3)), rng.standard_normal(5))


def test_dataset_path_hover_windows_reach_the_ground() -> None:
    """plan_run -> simulate_chunk, the data-set builder's path, with every hover run a
    take-off or landing: each recorded window goes below 10 ft and touches the ground."""
    run_s, seg_s = 40.0, 20.0
    n_steps, window = int(run_s / DT), int(seg_s / DT) + 1
    t = np.arange(n_steps + 1) * DT
    plans = [plan_run(np.random.default_rng([21, i]), "hover", REFERENCES[i], t, seg_s,
                      takeoff_landing_fraction=1.0) for i in range(3)]
    envs = [_env(level, n_steps, 30 + i) for i, level in enumerate(("light", "moderate", "severe"))]
    with np.errstate(all="ignore"):
        res = simulate_chunk(LiftCruiseVehicle(), plans, envs, DT, n_steps, window)
    assert not res.diverged.any()
    alt = -res.samples[:, :, 2]
    assert np.all(alt.min(axis=1) < 10.0)
    assert np.all(alt.min(axis=1) == 0.0)  # on the floor at some sample of every window
    assert np.all(alt >= 0.0)


def test_dataset_builder_fraction_reaches_the_ground() -> None:
    from uam_pinn.sim.dataset import run_specs, simulate_specs

    cfg = DatasetConfig(n_segments=2, n_ood_segments=1, run_duration_s=30.0,
                        segment_duration_s=10.0, regime_fractions={"hover": 1.0},
                        turbulence_fractions={"light": 1.0},
                        reference_fractions={"ramp": 0.5, "sinusoid": 0.5},
                        takeoff_landing_fraction=1.0)
    table, diverged, _ = simulate_specs(run_specs(cfg, 5, 0), cfg, 5, DT)
    df = table.to_pandas()
    assert not diverged
    assert (-df.groupby("segment_id")["z_true"].max()).max() < 10.0
