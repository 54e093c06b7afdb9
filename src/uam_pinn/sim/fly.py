"""Fly one plan of waypoints through the closed-loop simulator and get a table back.

Public entry point: :func:`fly`. A plan is a sequence of :class:`Waypoint` (time s, NED position
ft, optional NED velocity ft/s, optional heading rad). The reference between waypoints is a
piecewise cubic Hermite curve per axis (position and velocity at each waypoint; a velocity not
given is the finite-difference estimate from the neighbouring waypoints, zero at a first/last
waypoint that has none), sampled on the simulation grid. A missing heading follows the
reference ground track where the horizontal speed exceeds 5 ft/s and is held otherwise.

The run is integrated by ``simulate.simulate_chunk`` (vehicle, cascade controller, actuators,
Dryden turbulence) as one chunk of one run; measured states come from the public sensor model
``sensors.measure`` (white noise per state group, no glitches).

Units: ft, slug, lbf, s, rad; NED inertial frame; body axes x forward, y right, z down.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np
import pandas as pd
from scipy.interpolate import CubicHermiteSpline

from uam_pinn.data.schema import STATES
from uam_pinn.sim.config import GlitchConfig, SensorNoiseConfig
from uam_pinn.sim.reference import RunPlan, build_reference
from uam_pinn.sim.sensors import measure
from uam_pinn.sim.simulate import LOGGED, RunEnvironment, simulate_chunk
from uam_pinn.sim.turbulence import STATE_DIM, TURBULENCE_W20_KT
from uam_pinn.physics.constants import KT_TO_FPS
from uam_pinn.sim.vehicle import LiftCruiseVehicle

#: Horizontal reference speed (ft/s) above which a missing heading follows the ground track.
TRACK_HEADING_MIN_FPS = 5.0


class Waypoint(NamedTuple):
    """One plan point: time (s), NED position (ft), optional NED velocity (ft/s) and heading
    (rad, clockwise from north)."""

    t: float
    pos: Sequence[float]
    vel: Sequence[float] | None = None
    psi: float | None = None


def reference_plan(plan: Sequence[Waypoint], dt: float) -> RunPlan:
    """The simulator's ``RunPlan`` (velocity and heading on the grid 0..t_last, step ``dt``)."""
    wps = [Waypoint(*w) for w in plan]
    if len(wps) < 2:
        raise ValueError("a plan needs at least two waypoints")
    t = np.array([w.t for w in wps], dtype=float)
    if t[0] != 0.0 or np.any(np.diff(t) <= 0.0):
        raise ValueError("waypoint times must start at 0 and increase")
    pos = np.array([w.pos for w in wps], dtype=float)
    vel = np.gradient(pos, t, axis=0) if len(wps) > 2 else np.repeat(
        ((pos[1] - pos[0]) / (t[1] - t[0]))[None], 2, axis=0)
    for i, w in enumerate(wps):
        if w.vel is not None:
            vel[i] = np.asarray(w.vel, dtype=float)
        elif i in (0, len(wps) - 1):
            vel[i] = 0.0
    grid = np.arange(int(round(t[-1] / dt)) + 1) * dt
    spline = CubicHermiteSpline(t, pos, vel, axis=0)
    v_grid = spline.derivative()(np.minimum(grid, t[-1]))
    psi = _heading(wps, t, grid, v_grid)
    return RunPlan("custom", "waypoints", v_grid, psi, pos[0].copy(), 0.0)


def _heading(wps: list[Waypoint], t: np.ndarray, grid: np.ndarray, v_grid: np.ndarray
             ) -> np.ndarray:
    given = [(w.t, w.psi) for w in wps if w.psi is not None]
    if len(given) == len(wps):  # every heading given: interpolate the unwrapped angles
        return np.interp(grid, t, np.unwrap([p for _, p in given]))
    track = np.arctan2(v_grid[:, 1], v_grid[:, 0])
    moving = np.hypot(v_grid[:, 0], v_grid[:, 1]) > TRACK_HEADING_MIN_FPS
    first = given[0][1] if given else (track[np.argmax(moving)] if moving.any() else 0.0)
    psi = np.empty_like(grid)
    last = first
    for k in range(len(grid)):  # hold the last heading while (nearly) stationary
        last = track[k] if moving[k] else last
        psi[k] = last
    return np.unwrap(psi)


def _w20(turbulence) -> float:
    if turbulence is None:
        return 0.0
    if isinstance(turbulence, str):
        return TURBULENCE_W20_KT[turbulence] * KT_TO_FPS
    return float(turbulence)


def fly(plan: Sequence[Waypoint], wind=None, turbulence=None, noise: SensorNoiseConfig | None = None,
        seed: int = 0, dt: float = 0.005, vehicle: LiftCruiseVehicle | None = None) -> pd.DataFrame:
    """Fly ``plan`` and return one row per time step.

    Args:
        plan: waypoints (see :class:`Waypoint`; plain tuples work), first at t = 0.
        wind: mean wind, NED (3,) ft/s (the velocity of the air, not where it comes from), or
            None for still air.
        turbulence: Dryden level name ('none', 'light', 'moderate', 'severe'), W20 in ft/s, or
            None.
        noise: sensor noise config for the measured states, or None for the default
            ``SensorNoiseConfig()``; pass ``SensorNoiseConfig(enabled=False)`` for exact ones.
        seed: seeds the turbulence and the sensor noise.
        dt: integration and output step (s).
        vehicle: vehicle constants (default GUAM-like Lift+Cruise).

    Returns:
        DataFrame with ``t``; true states ``<state>_true`` and measured states ``<state>``
        (x y z ft NED, u v w ft/s body, p q r rad/s, phi theta psi rad); derivatives
        ``<state>_dot``; forces/moments X Y Z (lbf) L M N (ft lbf), body axes; air data and
        wind (``airspeed``, ``alpha``, ``beta``, ``wind_n/e/d``, ``turb_u/v/w``); and the plan
        ``ref_x, ref_y, ref_z, ref_vn, ref_ve, ref_vd, ref_psi``. ``df.attrs['diverged']`` is
        True where the run left the flight envelope.
    """
    vehicle = vehicle or LiftCruiseVehicle()
    run = reference_plan(plan, dt)
    n_steps = len(run.psi) - 1
    rng = np.random.default_rng([seed, 23])
    env = RunEnvironment(
        _w20(turbulence), np.zeros(3) if wind is None else np.asarray(wind, dtype=float),
        np.zeros(0), np.zeros(0), np.zeros((0, 3)), rng.standard_normal((n_steps + 1, 3)),
        rng.standard_normal(STATE_DIM))
    with np.errstate(all="ignore"):
        result = simulate_chunk(vehicle, [run], [env], dt, n_steps, n_steps + 1)
    samples = result.samples[0]
    cols = {name: samples[:, i] for i, name in enumerate(LOGGED)}
    truth = samples[:, :12]
    measured, _, _ = measure(np.random.default_rng([seed, 24]), truth,
                             noise if noise is not None else SensorNoiseConfig(),
                             GlitchConfig(rate=0.0))
    ref = build_reference(run, dt)
    data = {"t": np.arange(n_steps + 1) * dt}
    data.update({f"{s}_true": truth[:, i] for i, s in enumerate(STATES)})
    data.update({s: measured[:, i] for i, s in enumerate(STATES)})
    data.update({k: v for k, v in cols.items() if k not in STATES})
    for i, name in enumerate(("ref_x", "ref_y", "ref_z", "ref_vn", "ref_ve", "ref_vd")):
        data[name] = ref[:, i]
    data["ref_psi"] = ref[:, 9]
    df = pd.DataFrame(data)
    df.attrs["diverged"] = bool(result.diverged[0])
    return df
