"""Tests for the 6-DOF simulator (uam_pinn.sim.simulate) and the data-set assembly (sim.dataset).

What is checked, and against what:
- the recorded derivatives satisfy the equations of motion on the recorded data, and in calm
  air the recorded states are the integral of the recorded derivatives (central differences,
  error O(dt^2));
- trimmed hover and straight level cruise hold their reference (bounds from what the vehicle
  must do, stated per test);
- calm-air tracking of every regime x reference type for fixed seeds (bounds set from
  measured values with margin; the measured values are written next to each bound);
- reproducibility (same seed -> same bytes, chunk-independence), category quotas, OOD
  environments, sensor noise and glitches.

Units: ft, slug, lbf, s, rad; NED; body x forward, y right, z down. Expected values come from
physics or from the stated parameters, never from a previous run of the code, except the
tracking bounds, which are regression bounds (measured x ~1.5-2, measured values noted).

Cost: the module simulates 13 runs x 80 s in one vectorised chunk, one 30 s run at dt = 0.01
and eight short (4 x 10 s) data-set calls: ~75 s on an idle 2-core machine, up to ~2 min while
other test suites share the cores.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
from scipy.integrate import cumulative_trapezoid

from uam_pinn.data.schema import (
    OOD_TURBULENCE_LEVEL,
    REFERENCES,
    REGIMES,
    STATES,
    TURBULENCE_LEVELS,
)
from uam_pinn.physics.eom import state_derivative
from uam_pinn.pipeline.params import parse_params
from uam_pinn.pipeline.sim_config import dataset_config
from uam_pinn.sim import dataset, simulate
from uam_pinn.sim.config import DatasetConfig
from uam_pinn.sim.dataset import OOD_STREAM, TRAIN_STREAM, RunSpec, run_specs
from uam_pinn.sim.reference import RunPlan, plan_run
from uam_pinn.sim.simulate import LOGGED, RunEnvironment, simulate_chunk
from uam_pinn.sim.vehicle import LiftCruiseVehicle, air_data, airframe_forces_moments

DT = 0.005
KT = 1852.0 / 3600.0 / 0.3048  # ft/s per knot, written out independently of the package
G = 32.174
COL = {name: i for i, name in enumerate(LOGGED)}
STATE_DOTS = [f"{s}_dot" for s in STATES]
FM = ["X", "Y", "Z", "L", "M", "N"]
VEHICLE = LiftCruiseVehicle()

# Long calm-air chunk: 80 s runs (the pipeline's run length), 20 s recorded windows.
RUN_S, SEG_S = 80.0, 20.0
N_STEPS = int(round(RUN_S / DT))
WINDOW = int(round(SEG_S / DT)) + 1
#: Seed of the tracking plans: run (regime i, reference j) draws from default_rng([SEED, i, j]).
#: 2024 was picked because its hover sinusoid actually moves (3-10 kt); with seed 123 it barely
#: leaves the hover point. See the tracking test for what other seeds do.
TRACK_SEED = 2024
TRACK_CASES = [(r, k) for r in REGIMES for k in REFERENCES]

HOVER_POS = np.array([0.0, 0.0, -300.0])
HOVER_PSI = 0.7
HOVER_WIND_KT = 15.0  # the top of the training mean-wind range (params wind.mean_speed_kt)
CRUISE_V = 105.0 * KT
CRUISE_PSI = -1.2
CRUISE_ALT = 1000.0
CRUISE_SETTLE_S = 10.0


def calm_env(n_steps: int, wind_ned: np.ndarray | None = None) -> RunEnvironment:
    """No turbulence, no gusts; an optional steady mean wind."""
    wind = np.zeros(3) if wind_ned is None else np.asarray(wind_ned, dtype=float)
    return RunEnvironment(0.0, wind, np.zeros(0), np.zeros(0), np.zeros((0, 3)),
                          np.zeros((n_steps + 1, 3)), np.zeros(5))


def tracking_plan(regime: str, reference: str, dt: float) -> RunPlan:
    """The fixed-seed plan of one tracking case on the grid of step ``dt`` (80 s runs).

    The window start is rounded to a multiple of 0.01 s so the same window exists on the
    dt = 0.005 and dt = 0.01 grids (plan_run's draws depend on t[-1] only, not on dt).
    """
    t = np.arange(int(round(RUN_S / dt)) + 1) * dt
    rng = np.random.default_rng([TRACK_SEED, REGIMES.index(regime), REFERENCES.index(reference)])
    plan = plan_run(rng, regime, reference, t, SEG_S)
    return dataclasses.replace(plan, window_start_s=round(plan.window_start_s / 0.01) * 0.01)


def reference_position(plan: RunPlan, dt: float) -> np.ndarray:
    """Reference NED position: start point + trapezoidal integral of the reference velocity."""
    return plan.pos0 + cumulative_trapezoid(plan.vel, dx=dt, axis=0, initial=0.0)


def window_of(plan: RunPlan, dt: float, n_window: int) -> slice:
    k0 = int(round(plan.window_start_s / dt))
    return slice(k0, k0 + n_window)


@pytest.fixture(scope="module")
def calm_chunk() -> dict:
    """All calm-air runs of this module, integrated together as one chunk.

    Runs: the nine tracking cases, a hover hold (calm), a hover hold in a steady 15 kt wind and a
    straight level cruise hold at 105 kt. The hold runs record from t = 0 (hover) and from
    t = 10 s (cruise, after a settling period).
    """
    t = np.arange(N_STEPS + 1) * DT
    names, plans, envs = [], [], []
    for regime, reference in TRACK_CASES:
        names.append(f"{regime}-{reference}")
        plans.append(tracking_plan(regime, reference, DT))
        envs.append(calm_env(N_STEPS))
    hover = RunPlan("hover", "ramp", np.zeros((t.size, 3)), np.full(t.size, HOVER_PSI),
                    HOVER_POS.copy(), 0.0)
    names += ["hover-hold", "hover-hold-wind"]
    plans += [hover, hover]
    wind_dir = HOVER_PSI + 0.5 * np.pi  # the air moves toward the vehicle's right (crosswind)
    envs += [calm_env(N_STEPS), calm_env(N_STEPS, HOVER_WIND_KT * KT * np.array(
        [np.cos(wind_dir), np.sin(wind_dir), 0.0]))]
    vel = np.tile([CRUISE_V * np.cos(CRUISE_PSI), CRUISE_V * np.sin(CRUISE_PSI), 0.0], (t.size, 1))
    # The cruise-sinusoid plan once more, recorded over 10-30 s: the dt = 0.01 twin of this run
    # then only needs 30 s (the tracking copy records 46.7-66.7 s).
    names.append("cruise-sinusoid-early")
    plans.append(dataclasses.replace(tracking_plan("cruise", "sinusoid", DT), window_start_s=10.0))
    envs.append(calm_env(N_STEPS))
    names.append("cruise-hold")
    plans.append(RunPlan("cruise", "ramp", vel, np.full(t.size, CRUISE_PSI),
                         np.array([0.0, 0.0, -CRUISE_ALT]), CRUISE_SETTLE_S))
    envs.append(calm_env(N_STEPS))
    result = simulate_chunk(VEHICLE, plans, envs, DT, N_STEPS, WINDOW)
    return {"names": names, "plans": dict(zip(names, plans)),
            "samples": dict(zip(names, result.samples)),
            "diverged": dict(zip(names, result.diverged))}


# ------------------------------------------------------------------------ 1. EoM consistency


def _central_difference_rel_error(samples: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Per state: RMS(central difference - stored derivative) / RMS(stored derivative), and the
    same ratio for the round-off floor eps * max|state| / dt of the central difference."""
    s, sd = samples[:, 0:12], samples[:, 12:24]
    cd = (s[2:] - s[:-2]) / (2.0 * dt)
    ref_rms = np.sqrt(np.mean(sd[1:-1] ** 2, axis=0))
    err = np.sqrt(np.mean((cd - sd[1:-1]) ** 2, axis=0)) / ref_rms
    roundoff = np.finfo(float).eps * np.max(np.abs(s), axis=0) / dt / ref_rms
    return err, roundoff


def test_calm_recorded_derivatives_satisfy_eom(calm_chunk: dict) -> None:
    for name in calm_chunk["names"]:
        s = calm_chunk["samples"][name]
        eom = state_derivative(s[:, 0:12], s[:, 24:30], VEHICLE.body)
        scale = np.max(np.abs(s[:, 12:24]), axis=0) + 1e-300
        # The simulator logs EoM(s_k, F_k) itself, so only round-off may differ: 1e-9 of the
        # largest value of each derivative column.
        assert np.all(np.abs(eom - s[:, 12:24]) <= 1e-9 * scale), name


@pytest.fixture(scope="module")
def cruise_dt_01() -> np.ndarray:
    """The calm cruise-sinusoid tracking case again at dt = 0.01 (same plan, window 10-30 s)."""
    dt = 0.01
    plan = dataclasses.replace(tracking_plan("cruise", "sinusoid", dt), window_start_s=10.0)
    n_window = int(round(SEG_S / dt)) + 1
    n_steps = int(round(plan.window_start_s / dt)) + n_window - 1  # stop at the window's end
    result = simulate_chunk(VEHICLE, [plan], [calm_env(n_steps)], dt, n_steps, n_window)
    assert not result.diverged[0]
    return result.samples[0]


def test_calm_central_differences_match_derivatives_to_order_dt2(
        calm_chunk: dict, cruise_dt_01: np.ndarray) -> None:
    """In calm air the stored states are the integral of the stored derivatives.

    The central difference (s_{k+1} - s_{k-1}) / 2dt differs from s_dot_k by dt^2/6 s''' (RK4's
    own error, O(dt^4), is far below). The zero-order-hold command makes the actuator rate, and so
    s'', jump at every step, which adds dt/4 * jump(s''); the jump is cmd_k - cmd_{k-1} = O(dt)
    for a smooth closed loop, so the total stays O(dt^2): halving dt divides the error by 4.
    Measured (seed 2024 cruise sinusoid, 10-30 s, bank +-19 deg): relative RMS error at
    dt = 0.005 at most 9.4e-5 (p; 1e-8 to 3e-5 for the others), ratio dt=0.01 / dt=0.005 between
    3.95 and 4.02 for all 12 states.
    """
    err_05, floor_05 = _central_difference_rel_error(
        calm_chunk["samples"]["cruise-sinusoid-early"], DT)
    err_10, _ = _central_difference_rel_error(cruise_dt_01, 0.01)
    # "Small": 5e-4 relative RMS, ~5x above the worst measured state (p, 9.4e-5); an O(dt)
    # error (e.g. a derivative logged half a step off) would be ~1e-2 here.
    assert np.all(err_05 < 5e-4), dict(zip(STATES, err_05))
    # Only states whose error is far above the central difference's round-off (x100) can show
    # the dt^2 law; all 12 are (the closest, y, sits ~7500x above it).
    usable = err_05 > 100.0 * floor_05
    assert usable.sum() >= 10, dict(zip(STATES, err_05 / floor_05))
    ratio = err_10[usable] / err_05[usable]
    # dt^2 -> 4; dt^1 would give 2 and dt^3 8. [3, 5] separates them with margin.
    assert np.all((ratio > 3.0) & (ratio < 5.0)), dict(zip(np.array(STATES)[usable], ratio))


SIM_BASE = {
    "n_segments": 4, "n_ood_segments": 3, "run_duration_s": 10.0, "segment_duration_s": 8.0,
    "sensor_noise": {"enabled": False}, "glitches": {"rate": 0.0},
}
SPEC_SEED = 11
#: Every regime and every turbulence level at least once (training stream).
SPECS = [RunSpec(0, "hover", "ramp", "severe", TRAIN_STREAM),
         RunSpec(1, "transition", "sinusoid", "moderate", TRAIN_STREAM),
         RunSpec(2, "cruise", "bezier", "light", TRAIN_STREAM),
         RunSpec(3, "cruise", "ramp", "none", TRAIN_STREAM)]


def sim_params(**overrides) -> DatasetConfig:
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in SIM_BASE.items()}
    for key, value in overrides.items():
        if isinstance(value, dict):
            raw[key] = {**raw.get(key, {}), **value}
        else:
            raw[key] = value
    return dataset_config(parse_params({"simulate": raw}).simulate)


def run_dataset(specs: list[RunSpec], params, seed: int) -> dict:
    """simulate_specs, also capturing the raw chunk it simulated (the clean trajectories)."""
    captured = []
    real = dataset.integrate_chunk

    def spy(*args, **kwargs):
        result = real(*args, **kwargs)
        captured.append(result)
        return result

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(dataset, "integrate_chunk", spy)
        table, diverged, stats = dataset.simulate_specs(specs, params, seed, DT)
    assert len(captured) == 1
    return {"table": table, "diverged": diverged, "stats": stats, "raw": captured[0]}


def column(table, name: str) -> np.ndarray:
    return table.column(name).to_numpy()


def columns(table, names) -> np.ndarray:
    return np.stack([column(table, n) for n in names], axis=1)


@pytest.fixture(scope="module")
def clean_run() -> dict:
    """The reference data-set call: noise and glitches off."""
    out = run_dataset(SPECS, sim_params(), SPEC_SEED)
    assert out["diverged"] == []
    return out


def test_dataset_derivatives_satisfy_eom_every_regime_and_turbulence(clean_run: dict) -> None:
    table = clean_run["table"]
    assert set(table.column("regime").to_pylist()) == set(REGIMES)
    assert set(table.column("turbulence").to_pylist()) == set(TURBULENCE_LEVELS)
    states, sdot, fm = columns(table, STATES), columns(table, STATE_DOTS), columns(table, FM)
    eom = state_derivative(states, fm, VEHICLE.body)
    scale = np.max(np.abs(sdot), axis=0) + 1e-300
    # Same tolerance as in calm air: with turbulence and gusts the logged forces are still the
    # ones that acted at the sample, so the EoM hold to round-off (1e-9 of the column's range).
    assert np.all(np.abs(eom - sdot) <= 1e-9 * scale)
    # The stage's own consistency statistic agrees (round-off level, far below 1e-6).
    assert float(clean_run["stats"]["eom_abs_max"]) <= 1e-6
    # Turbulence is exactly zero for level 'none' and present for the others.
    turb = columns(table, ["turb_u", "turb_v", "turb_w"])
    level = np.array(table.column("turbulence").to_pylist())
    assert np.all(turb[level == "none"] == 0.0)
    for lv in ("light", "moderate", "severe"):
        # ft/s; measured std 2.3 / 7.5 / 5.5 ft/s for light / moderate / severe (8 s windows
        # are too short to order the levels reliably, so only presence is checked).
        assert np.std(turb[level == lv]) > 0.1, lv


# ------------------------------------------------------------------ 2./3. hover and cruise hold


def test_trimmed_hover_holds_position_and_level_attitude(calm_chunk: dict) -> None:
    """Trimmed hover at rest in calm air: 20 s from t = 0.

    The trim puts each of the 8 rotors at W / (8 k_T) and the moments cancel by symmetry, so the
    vehicle should barely move. Bound 3 ft on |position error| (measured: 0.00 ft), |phi|,
    |theta| < 1 deg (measured 0.00), heading within 1 deg of the commanded 0.7 rad.
    """
    s = calm_chunk["samples"]["hover-hold"]
    assert not calm_chunk["diverged"]["hover-hold"]
    err = np.linalg.norm(s[:, 0:3] - HOVER_POS, axis=1)
    assert err.max() < 3.0
    assert np.all(np.abs(s[:, 9:11]) < np.deg2rad(1.0))
    assert np.all(np.abs(s[:, 11] - HOVER_PSI) < np.deg2rad(1.0))
    # Hover: rotors carry the weight, so Z ~ -W (within 1 %: the vehicle is not accelerating).
    assert np.all(np.abs(s[:, COL["Z"]] + VEHICLE.mass * G) < 0.01 * VEHICLE.mass * G)


def test_hover_in_steady_crosswind_holds_position(calm_chunk: dict) -> None:
    """Hover started from the at-rest trim in a steady 15 kt crosswind (top of the training range),
    the air moving toward the vehicle's right.

    The start is not a trim: the side force of the airframe (sideslip 90 deg) and the rotors'
    H-force push the vehicle downwind (to its right) until it rolls left, and the position loop
    brings it back. Bounds: 14 ft over the 20 s (measured max 9.1 ft, at ~8 s), back within 3 ft
    and within 0.3 of the peak at the end of the window (measured 1.71 ft, 0.19), tilt < 5 deg
    (measured |phi| 4.1, |theta| 1.25 deg), and over the last 5 s a left roll (phi < 0) that
    leans the thrust into the wind. (Run on for 40 s the error levels off at 1.43 ft instead of
    going to zero: the position integral saturates, see the report.)
    """
    s = calm_chunk["samples"]["hover-hold-wind"]
    assert not calm_chunk["diverged"]["hover-hold-wind"]
    wind = s[0, [COL["wind_n"], COL["wind_e"], COL["wind_d"]]]
    assert np.linalg.norm(wind) == pytest.approx(HOVER_WIND_KT * KT, rel=1e-12)  # logged wind
    err = np.linalg.norm(s[:, 0:3] - HOVER_POS, axis=1)
    assert err.max() < 14.0, err.max()
    assert err[-1] < 3.0 and err[-1] < 0.3 * err.max(), (err[-1], err.max())
    assert np.all(np.abs(s[:, 9:11]) < np.deg2rad(5.0))
    last = slice(-int(5.0 / DT), None)
    assert np.all(s[last, 9] < 0.0)


def test_level_cruise_holds_altitude_speed_and_flies_on_the_wing(calm_chunk: dict) -> None:
    """Straight level cruise at 105 kt in calm air, recorded 10-30 s after the trimmed start.

    Bounds: altitude within 10 ft (measured max 1.7 ft), airspeed within 2 kt of 105 kt (measured
    0.03 kt), heading within 1 deg, wings level within 1 deg, angle of attack positive and below
    stall (15 deg; measured 7.1 deg). Rotors off (the schedule turns them off above 95 kt): then Y
    and Z are exactly the wing-body forces (the pusher acts along x only), checked to 1e-9 of
    the weight.
    """
    name = "cruise-hold"
    s = calm_chunk["samples"][name]
    assert not calm_chunk["diverged"][name]
    assert np.abs(-s[:, 2] - CRUISE_ALT).max() < 10.0
    airspeed_kt = s[:, COL["airspeed"]] / KT
    assert np.abs(airspeed_kt - 105.0).max() < 2.0
    assert airspeed_kt.min() > 95.0
    assert np.abs(s[:, 11] - CRUISE_PSI).max() < np.deg2rad(1.0)
    assert np.abs(s[:, 9]).max() < np.deg2rad(1.0)
    alpha = s[:, COL["alpha"]]
    assert np.all((alpha > 0.0) & (alpha < np.deg2rad(15.0)))
    # Calm air: the air-relative velocity is the body velocity.
    states = np.ascontiguousarray(s[:, 0:12])
    wing = airframe_forces_moments(VEHICLE, states, air_data(states, np.zeros((len(s), 3))), None)
    w = VEHICLE.mass * G
    np.testing.assert_allclose(s[:, COL["Y"]], wing[:, 1], rtol=0, atol=1e-9 * w)
    np.testing.assert_allclose(s[:, COL["Z"]], wing[:, 2], rtol=0, atol=1e-9 * w)
    # Level, unaccelerated: the vertical (NED) part of the aero-propulsive force, now wing and
    # pusher only, carries the weight (within 1 %; measured 0.16 %).
    phi, theta = s[:, 9], s[:, 10]
    f_down = (-np.sin(theta) * s[:, COL["X"]] + np.sin(phi) * np.cos(theta) * s[:, COL["Y"]]
              + np.cos(phi) * np.cos(theta) * s[:, COL["Z"]])
    assert np.abs(f_down + w).max() < 0.01 * w, np.abs(f_down + w).max() / w


# --------------------------------------------------------------------------------- 4. tracking

#: Bound on max |position - reference| (ft) over the recorded 20 s window, calm air, seed 2024.
#: Measured values in the comments; bounds ~1.5-2x the measured value, at least 3 ft.
TRACK_BOUND_FT = {
    ("hover", "ramp"): 35.0,          # 19.3: the ramps are velocity steps, see below
    ("hover", "sinusoid"): 5.0,       # 2.7
    ("hover", "bezier"): 3.0,         # 1.5
    ("transition", "ramp"): 3.0,      # 1.7
    ("transition", "sinusoid"): 3.0,  # 1.2
    ("transition", "bezier"): 3.5,    # 1.8
    ("cruise", "ramp"): 18.0,         # 10.6: turn-rate steps
    ("cruise", "sinusoid"): 30.0,     # 17.4
    ("cruise", "bezier"): 25.0,       # 13.6
}
# Known weakness behind the large values (measured, not tolerated blindly): hover ramps are
# piecewise-constant velocities (infinite acceleration at the knots, which the 0.35 g limit of
# the controller cannot follow), and cruise references ask for lateral accelerations up to
# ~0.5-0.6 g (bank > 25 deg) while the controller clips horizontal acceleration at 0.35 g: with
# seed 7 the cruise bezier case lags the turn by 108 ft.


@pytest.mark.parametrize("regime,reference", TRACK_CASES)
def test_calm_tracking_within_bounds_and_regime_speeds(calm_chunk: dict, regime: str,
                                                       reference: str) -> None:
    name = f"{regime}-{reference}"
    plan, s = calm_chunk["plans"][name], calm_chunk["samples"][name]
    assert not calm_chunk["diverged"][name]
    assert np.all(np.isfinite(s))
    ref_pos = reference_position(plan, DT)[window_of(plan, DT, WINDOW)]
    err = np.linalg.norm(s[:, 0:3] - ref_pos, axis=1)
    assert err.max() < TRACK_BOUND_FT[(regime, reference)], err.max()
    airspeed_kt = s[:, COL["airspeed"]] / KT  # calm air: airspeed = ground speed
    if regime == "hover":
        # Hover references stay below ~20 kt; the rotor-borne schedule ends at 40 kt.
        assert airspeed_kt.max() < 40.0  # measured max 9.6 kt
    elif regime == "cruise":
        # Wing-borne: above the 95 kt rotors-off speed the whole window (measured min 110.4 kt).
        assert airspeed_kt.min() > 95.0
    else:
        # The window lies where the reference is between 25 and 100 kt; allow 5 kt of tracking
        # error at either end and require a real speed change (measured spans 27-35 kt, range
        # 29.9-82.9 kt): at >= 0.06 g for much of the window a 20 s window gains > 15 kt.
        assert airspeed_kt.min() > 20.0 and airspeed_kt.max() < 105.0
        assert airspeed_kt.max() - airspeed_kt.min() > 15.0


# ------------------------------------------------------------------------------ 6. determinism


def test_same_seed_same_bytes_and_other_seed_differs(clean_run: dict) -> None:
    again = run_dataset(SPECS, sim_params(), SPEC_SEED)["table"]
    table = clean_run["table"]
    assert again.schema == table.schema
    for name in table.column_names:
        a, b = table.column(name), again.column(name)
        if name in ("regime", "turbulence", "reference"):
            assert a.to_pylist() == b.to_pylist(), name
        else:
            assert a.to_numpy().tobytes() == b.to_numpy().tobytes(), name
    other = run_dataset(SPECS, sim_params(), SPEC_SEED + 1)
    assert other["diverged"] == []
    for name in ("x", "u", "theta", "X", "wind_n"):
        assert not np.array_equal(column(other["table"], name), column(table, name)), name


@pytest.fixture(scope="module")
def run1_alone() -> dict:
    return run_dataset([SPECS[1]], sim_params(), SPEC_SEED)


def test_run_data_do_not_depend_on_chunking(clean_run: dict) -> None:
    """Runs 1 and 3 integrated as a chunk of two give the same bytes as in the chunk of four."""
    pair = run_dataset([SPECS[1], SPECS[3]], sim_params(), SPEC_SEED)["table"]
    together = clean_run["table"]
    rows = together.filter(pc.is_in(together.column("segment_id"), pa.array([1, 3])))
    assert rows.num_rows == pair.num_rows == 2 * (int(round(8.0 / DT)) + 1)
    assert rows.equals(pair)


def test_single_run_chunk_matches_to_round_off(clean_run: dict, run1_alone: dict) -> None:
    """A run integrated alone equals the same run in a chunk, to round-off.

    Work-around for the byte-level failure below: 1e-9 of each column's range still excludes any
    real dependence on the other runs (a different random stream or state would differ at O(1)).
    Measured: max abs difference 1.9e-11 ft*lbf (L), 1.4e-15 ft (x), 0 for the labels and wind.
    """
    alone = run1_alone["table"]
    together = clean_run["table"]
    rows = together.filter(pc.equal(together.column("segment_id"), 1))
    assert rows.num_rows == alone.num_rows == int(round(8.0 / DT)) + 1
    for name in together.column_names:
        a, b = rows.column(name), alone.column(name)
        if name in ("regime", "turbulence", "reference"):
            assert a.to_pylist() == b.to_pylist(), name
            continue
        a, b = a.to_numpy(), b.to_numpy()
        if a.dtype.kind in "biu":
            assert np.array_equal(a, b), name
        else:
            scale = np.max(np.abs(a)) + 1e-300
            assert np.max(np.abs(a - b)) <= 1e-9 * scale, name


def test_single_run_chunk_same_bytes(clean_run: dict, run1_alone: dict) -> None:
    together = clean_run["table"]
    rows = together.filter(pc.equal(together.column("segment_id"), 1))
    assert rows.equals(run1_alone["table"])


def test_dropping_runs_at_their_window_end_leaves_every_window_unchanged() -> None:
    """The integrator stops a run once its recorded window has ended (``integrate_chunk``).

    The same 30 runs (three regimes x three reference types, turbulence up to severe, mean
    wind, gusts) recorded once with windows ending at staggered steps, so runs leave the
    chunk's arrays one by one, and once with a window over the whole run, so none leaves
    before the end: every staggered window must hold the bytes of the same samples of the
    whole-run recording. (Catches any change of a run's arithmetic when its neighbours
    leave, e.g. an array that comes back in another memory layout, whose reductions round
    differently.)
    """
    n_runs, n_steps, window = 30, 1600, 200
    t = np.arange(n_steps + 1) * DT
    rng = np.random.default_rng(5)
    plans, envs = [], []
    for i in range(n_runs):
        plans.append(plan_run(np.random.default_rng([11, i]), REGIMES[i % 3],
                              REFERENCES[(i // 3) % 3], t, window * DT))
        envs.append(RunEnvironment(
            rng.uniform(0.0, 45.0 * KT), rng.uniform(-20.0, 20.0, 3) * np.array([1, 1, 0]),
            rng.uniform(0.0, 6.0, 2), rng.uniform(1.0, 3.0, 2), rng.uniform(-8.0, 8.0, (2, 3)),
            rng.standard_normal((n_steps + 1, 3)), rng.standard_normal(5)))
    starts = rng.integers(0, n_steps - window + 2, n_runs)
    staggered = simulate_chunk(VEHICLE, [dataclasses.replace(p, window_start_s=k * DT)
                                         for p, k in zip(plans, starts)],
                               envs, DT, n_steps, window)
    whole = simulate_chunk(VEHICLE, [dataclasses.replace(p, window_start_s=0.0) for p in plans],
                           envs, DT, n_steps, n_steps + 1)
    assert len(set(starts)) > 20  # the runs really leave at different steps
    assert not whole.diverged.any()
    for i, k in enumerate(starts):
        assert np.array_equal(staggered.samples[i], whole.samples[i, k:k + window]), i
    assert not staggered.diverged.any()


def test_dropped_runs_leave_the_others_arrays_in_their_memory_layout() -> None:
    """What the test above cannot show at its size: numpy sums a row of a C-ordered and of a
    Fortran-ordered (n, 8) array in different orders (the controller's mean rotor speed), so an
    array that changed layout when runs leave would change the survivors' round-off. Before the
    layout was kept, that changed 89 of the 1000 default training segments (by up to 9e-11,
    grown from one rounding), but none of the runs above; so each kept array is checked here
    directly."""
    rng = np.random.default_rng(0)
    n = 7
    arrays = [np.arange(n), np.asfortranarray(rng.standard_normal((n, 12))),
              rng.standard_normal((n, 12)), rng.standard_normal(n), rng.standard_normal((n, 3)),
              rng.standard_normal((n, 2)), rng.standard_normal((n, 2)),
              rng.standard_normal((n, 2, 3)), np.arange(n), np.arange(n) + 10]
    mask = np.array([True, False, True, True, False, True, True])
    kept = simulate._Live(*arrays).keep(mask)
    for field, before in zip(dataclasses.fields(kept), arrays):
        after = getattr(kept, field.name)
        np.testing.assert_array_equal(after, before[mask])
        assert after.flags.c_contiguous == before.flags.c_contiguous, field.name
        assert after.flags.f_contiguous == before.flags.f_contiguous, field.name
    assert kept.state.flags.f_contiguous and kept.act.flags.c_contiguous


# --------------------------------------------------------------------- 7. quotas and OOD runs


def test_run_specs_quotas_every_category_present() -> None:
    params = sim_params(n_segments=40, n_ood_segments=12)
    specs = run_specs(params, 42, TRAIN_STREAM)
    assert [s.index for s in specs] == list(range(40))
    assert all(s.stream == TRAIN_STREAM for s in specs)
    count = lambda attr: {k: sum(getattr(s, attr) == k for s in specs)  # noqa: E731
                          for k in {getattr(s, attr) for s in specs}}
    # 40 x (0.34, 0.33, 0.33) = 13.6, 13.2, 13.2 -> floors 13 each, the one left over goes to
    # the largest remainder (hover / ramp); 40 x 0.25 = 10 per turbulence level.
    assert count("regime") == {"hover": 14, "transition": 13, "cruise": 13}
    assert count("reference") == {"ramp": 14, "sinusoid": 13, "bezier": 13}
    assert count("turbulence") == {lv: 10 for lv in TURBULENCE_LEVELS}
    # Shuffled: not in label blocks, and the axes are shuffled independently (otherwise only the
    # 3 pairings hover-ramp, transition-sinusoid, cruise-bezier would occur).
    regimes = [s.regime for s in specs]
    assert regimes != sorted(regimes, key=REGIMES.index)
    assert len({(s.regime, s.reference) for s in specs}) > 3
    # Fractions that leave remainders: 11 x (0.1, 0.2, 0.3, 0.4) = 1.1, 2.2, 3.3, 4.4 -> 1, 2, 3,
    # 4 plus the one left over to the largest remainder (severe, 0.4).
    odd = sim_params(n_segments=11, turbulence_fractions={"none": 0.1, "light": 0.2,
                                                          "moderate": 0.3, "severe": 0.4})
    levels = [s.turbulence for s in run_specs(odd, 3, TRAIN_STREAM)]
    assert {lv: levels.count(lv) for lv in TURBULENCE_LEVELS} == {
        "none": 1, "light": 2, "moderate": 3, "severe": 5}


def test_ood_specs_extreme_and_environments_beyond_training() -> None:
    params = sim_params(n_segments=40, n_ood_segments=30)
    n_steps = int(round(params.run_duration_s / DT))
    ood = run_specs(params, 42, OOD_STREAM)
    assert len(ood) == 30
    assert all(s.turbulence == OOD_TURBULENCE_LEVEL == "extreme" for s in ood)
    assert all(s.stream == OOD_STREAM for s in ood)
    assert {s.regime for s in ood} == set(REGIMES)
    train_wind_max = params.wind.mean_speed_kt[1] * KT  # 15 kt
    severe_w20 = 45.0 * KT  # MIL-F-8785C severe: W20 = 45 kt
    for spec in ood:
        env = dataset._environment(np.random.default_rng([42, OOD_STREAM, spec.index]), spec,
                                   params, n_steps)
        speed = np.hypot(env.wind_ned[0], env.wind_ned[1])
        assert env.wind_ned[2] == 0.0
        assert speed > train_wind_max
        assert 20.0 * KT - 1e-9 <= speed <= 30.0 * KT + 1e-9  # ood.mean_speed_kt
        assert env.w20_fps > severe_w20
        assert env.w20_fps == pytest.approx(1.5 * severe_w20, rel=1e-12)  # turbulence_scale
        amp = np.linalg.norm(env.gust_amplitude, axis=1)
        active = amp > 0
        assert np.all((amp[active] >= 10.0 - 1e-9) & (amp[active] <= 20.0 + 1e-9))
        assert env.turbulence_noise.shape == (n_steps + 1, 3)
    # The training environments stay inside the training ranges, with the level's W20.
    w20_kt = {"none": 0.0, "light": 15.0, "moderate": 30.0, "severe": 45.0}
    for spec in run_specs(params, 42, TRAIN_STREAM):
        env = dataset._environment(np.random.default_rng([42, TRAIN_STREAM, spec.index]), spec,
                                   params, n_steps)
        assert np.hypot(env.wind_ned[0], env.wind_ned[1]) <= train_wind_max + 1e-9
        assert env.w20_fps == pytest.approx(w20_kt[spec.turbulence] * KT, rel=1e-12, abs=1e-12)
        assert np.all(np.linalg.norm(env.gust_amplitude, axis=1) <= 10.0 + 1e-9)


# ------------------------------------------------------------------- 8. sensor noise, glitches


def test_noise_and_glitches_off_store_the_clean_states(clean_run: dict) -> None:
    table, raw = clean_run["table"], clean_run["raw"]
    clean = raw.samples.reshape(-1, len(LOGGED))
    for i, name in enumerate(LOGGED):
        assert np.array_equal(column(table, name), clean[:, i]), name
    assert not np.any(column(table, "injected_glitch"))
    assert np.all(column(table, "glitch_state") == -1)


def test_glitches_flag_rate_and_touch_exactly_one_state(clean_run: dict) -> None:
    rate, mag = 0.01, 6.0
    out = run_dataset(SPECS, sim_params(glitches={"rate": rate, "magnitude_sigma": mag}),
                      SPEC_SEED)
    table, clean = out["table"], clean_run["table"]
    # The trajectory itself is unchanged by switching glitches on.
    assert np.array_equal(out["raw"].samples, clean_run["raw"].samples)
    flagged = column(table, "injected_glitch")
    which = column(table, "glitch_state")
    n = len(flagged)
    # Binomial(n, rate): mean n*rate = 64, sd 8.0; +-4.5 sd (a false alarm ~1e-5 a seed).
    # Measured: 71 flagged rows of 6404, all 12 states hit.
    mean, sd = n * rate, np.sqrt(n * rate * (1 - rate))
    assert mean - 4.5 * sd < flagged.sum() < mean + 4.5 * sd
    assert np.all(which[~flagged] == -1)
    assert np.all((which[flagged] >= 0) & (which[flagged] < 12))
    assert len(set(which[flagged].tolist())) >= 6  # 64 draws over 12 states hit most of them
    noisy, ref = columns(table, STATES), columns(clean, STATES)
    diff = noisy != ref
    assert not np.any(diff[~flagged])
    rows = np.flatnonzero(flagged)
    expect = np.zeros_like(diff[rows])
    expect[np.arange(len(rows)), which[rows]] = True
    assert np.array_equal(diff[rows], expect)  # exactly the flagged state, nothing else
    # Size: magnitude_sigma x the segment's std of that state (or more, where a floor applies).
    seg = column(clean, "segment_id")
    for r in rows:
        k = which[r]
        std = ref[seg == seg[r], k].std()
        assert abs(noisy[r, k] - ref[r, k]) >= mag * std * (1 - 1e-9)
    # Derivatives, forces, air data are the clean ones.
    for name in STATE_DOTS + FM + ["airspeed", "alpha", "beta"]:
        assert np.array_equal(column(table, name), column(clean, name)), name


def test_sensor_noise_changes_states_only(clean_run: dict) -> None:
    sigma = {"position_ft": 0.2, "velocity_fps": 0.05, "rate_rps": 0.003, "angle_rad": 0.002}
    out = run_dataset(SPECS, sim_params(sensor_noise={"enabled": True, **sigma}), SPEC_SEED)
    table, clean = out["table"], clean_run["table"]
    assert np.array_equal(out["raw"].samples, clean_run["raw"].samples)
    for name in STATE_DOTS + FM + ["airspeed", "alpha", "beta", "wind_n", "turb_w", "t"]:
        assert np.array_equal(column(table, name), column(clean, name)), name
    eta = columns(table, STATES) - columns(clean, STATES)
    n = eta.shape[0]
    expected = np.repeat([sigma["position_ft"], sigma["velocity_fps"], sigma["rate_rps"],
                          sigma["angle_rad"]], 3)
    # Sample std of n = 6404 Gaussian draws has a relative sd 1/sqrt(2n) = 0.9 %: 5 % is ~5.7 sd.
    # Measured: std / sigma 0.988-1.011; |mean| at most 2.5 standard errors.
    np.testing.assert_allclose(eta.std(axis=0), expected, rtol=0.05)
    # Zero mean within 5 standard errors.
    assert np.all(np.abs(eta.mean(axis=0)) < 5.0 * expected / np.sqrt(n))
