"""Reference trajectories like GUAM's: ramps, sinusoids and piecewise Bezier curves.

Each generator draws one run's manoeuvre from a ``numpy.random.Generator`` (so a run's
reference depends only on its own seed) and returns a ``RunPlan``: the NED reference velocity
and heading on the simulation time grid, the start position, and where the recorded window
starts. Position (cumulative trapezoid) and acceleration/heading rate (central differences)
are derived from the velocity by ``build_reference`` so the three are always consistent.

Piecewise Bezier curves are scipy's ``BPoly.from_derivatives`` (Bernstein polynomials through
waypoints with position/velocity/acceleration per axis).

Regimes and what they fly (speeds in the reference, ground-relative):
- hover: holds, repositioning and vertical climbs/descents below ~20 kt;
- transition: hover-to-cruise acceleration to 105-130 kt with climb, the window covering the
  40-95 kt blend;
- cruise: 105-130 kt with turns (bank <= ~20 deg in the reference), climbs and descents.

Take-off and landing (``ground_variant``): a fraction of the hover runs
(``plan_run(takeoff_landing_fraction=...)``) start on the ground (z = 0) and climb to 40-100 ft,
or descend from 40-100 ft and end on the ground, with a ground hold of 2 s to half a window
inside the recorded window. Ground contact itself is ``sim.simulate.ground_contact`` (a floor).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
from scipy.interpolate import BPoly

from uam_pinn.physics.constants import G_FTPS2 as G
from uam_pinn.physics.constants import KT_TO_FPS


@dataclass
class RunPlan:
    """One run's reference on the time grid ``t`` (s).

    Attributes:
        regime: 'hover' | 'transition' | 'cruise'.
        reference: 'ramp' | 'sinusoid' | 'bezier'.
        vel: (n_t, 3) reference NED velocity (ft/s).
        psi: (n_t,) reference heading (rad, continuous).
        pos0: (3,) NED start position (ft).
        window_start_s: start of the recorded window (s).
    """

    regime: str
    reference: str
    vel: np.ndarray
    psi: np.ndarray
    pos0: np.ndarray
    window_start_s: float
    ground: str = ""  # '' | 'takeoff' | 'landing' (``ground_variant``)


def build_reference(plan: RunPlan, dt: float) -> np.ndarray:
    """Stack pos, vel, acc, psi, psi_dot into (n_t, 11) for the integrator."""
    pos = plan.pos0 + np.concatenate(
        [np.zeros((1, 3)), np.cumsum(0.5 * (plan.vel[1:] + plan.vel[:-1]) * dt, axis=0)])
    acc = np.gradient(plan.vel, dt, axis=0)
    psi_dot = np.gradient(plan.psi, dt)
    return np.concatenate([pos, plan.vel, acc, plan.psi[:, None], psi_dot[:, None]], axis=1)


# --- primitives ---------------------------------------------------------------------------

def piecewise_linear(t: np.ndarray, knots_t: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Ramp profile through (knots_t, values), held constant outside the knots."""
    return np.interp(t, knots_t, values)


def bezier(t: np.ndarray, knots_t: np.ndarray, derivs: np.ndarray) -> np.ndarray:
    """Piecewise Bezier through waypoints; ``derivs[k]`` = (value, rate, acceleration) at knot k."""
    poly = BPoly.from_derivatives(knots_t, [list(d) for d in derivs])
    return poly(np.clip(t, knots_t[0], knots_t[-1]))


def bezier_rate(t: np.ndarray, knots_t: np.ndarray, derivs: np.ndarray) -> np.ndarray:
    """Time derivative of ``bezier`` (zero outside the knots, where the curve is held)."""
    poly = BPoly.from_derivatives(knots_t, [list(d) for d in derivs]).derivative()
    inside = (t >= knots_t[0]) & (t <= knots_t[-1])
    return np.where(inside, poly(np.clip(t, knots_t[0], knots_t[-1])), 0.0)


def _knots(rng: np.random.Generator, t_end: float, lo: float, hi: float) -> np.ndarray:
    ts = [0.0]
    while ts[-1] < t_end:
        ts.append(ts[-1] + rng.uniform(lo, hi))
    return np.array(ts)


def _heading_vel(speed: np.ndarray, psi: np.ndarray, climb: np.ndarray) -> np.ndarray:
    return np.stack([speed * np.cos(psi), speed * np.sin(psi), -climb], axis=1)


# --- hover ----------------------------------------------------------------------------------

def _hover(rng: np.random.Generator, t: np.ndarray, kind: str, seg: float) -> RunPlan:
    t_end = t[-1]
    psi0 = rng.uniform(-np.pi, np.pi)
    pos0 = np.array([0.0, 0.0, -rng.uniform(100.0, 500.0)])
    psi = np.full_like(t, psi0)
    if kind == "ramp":
        # Piecewise-linear position ramps (climbs/descents and slow translations) with holds.
        vel = np.zeros((t.size, 3))
        knots = _knots(rng, t_end, 6.0, 16.0)
        for axis, vmax in ((0, 12.0), (1, 12.0), (2, 10.0)):
            rates = rng.uniform(-vmax, vmax, knots.size) * (rng.random(knots.size) < 0.6)
            idx = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, knots.size - 1)
            vel[:, axis] = rates[idx]
    elif kind == "sinusoid":
        vel = np.zeros((t.size, 3))
        for axis, amax in ((0, 40.0), (1, 40.0), (2, 20.0)):
            amp, period = rng.uniform(0.0, amax), rng.uniform(15.0, 40.0)
            phase = rng.uniform(0, 2 * np.pi)
            w = 2 * np.pi / period
            # Faded in over the first 5 s so the run starts from the hover trim at rest.
            vel[:, axis] = amp * w * np.cos(w * t + phase) * np.clip(t / 5.0, 0.0, 1.0)
    elif kind == "bezier":
        knots = _knots(rng, t_end, 10.0, 20.0)
        vel = np.zeros((t.size, 3))
        for axis, dmax in ((0, 60.0), (1, 60.0), (2, 30.0)):
            wp = np.concatenate([[0.0], np.cumsum(rng.uniform(-dmax, dmax, knots.size - 1))])
            rate = np.where(rng.random(knots.size) < 0.5, 0.0, rng.uniform(-3, 3, knots.size))
            rate[0] = 0.0
            d = np.stack([wp, rate, np.zeros(knots.size)], axis=1)
            vel[:, axis] = bezier_rate(t, knots, d)
        dpsi = np.concatenate([[0.0], np.cumsum(rng.uniform(-0.35, 0.35, knots.size - 1))])
        psi = psi0 + bezier(t, knots, np.stack([dpsi, np.zeros_like(dpsi), np.zeros_like(dpsi)], 1))
    else:
        raise KeyError(kind)
    window = rng.uniform(min(10.0, t_end - seg), t_end - seg)
    return RunPlan("hover", kind, vel, psi, pos0, window)


# --- transition -----------------------------------------------------------------------------

def _transition(rng: np.random.Generator, t: np.ndarray, kind: str, seg: float) -> RunPlan:
    t_end = t[-1]
    psi0 = rng.uniform(-np.pi, np.pi)
    pos0 = np.array([0.0, 0.0, -rng.uniform(100.0, 400.0)])
    v_cruise = rng.uniform(105.0, 130.0) * KT_TO_FPS
    accel = rng.uniform(0.06, 0.10) * G
    climb = rng.uniform(4.0, 15.0)
    t_start = rng.uniform(3.0, 8.0)
    if kind == "ramp":
        t_acc = v_cruise / accel
        speed = piecewise_linear(t, np.array([t_start, t_start + t_acc]), np.array([0.0, v_cruise]))
        vz = piecewise_linear(t, np.array([t_start, t_start + 5.0, t_start + t_acc]),
                              np.array([0.0, climb, climb]))
    elif kind == "sinusoid":
        t_acc = 0.5 * np.pi * v_cruise / accel  # same peak acceleration as the ramp
        tau = np.clip((t - t_start) / t_acc, 0.0, 1.0)
        speed = 0.5 * v_cruise * (1.0 - np.cos(np.pi * tau))
        vz = climb * np.sin(np.pi * tau) ** 2
    elif kind == "bezier":
        t_acc = 1.4 * v_cruise / accel
        mid = rng.uniform(0.35, 0.65)
        knots = np.array([t_start, t_start + mid * t_acc, t_start + t_acc])
        d = np.array([[0.0, 0.0, 0.0], [mid * v_cruise, 1.1 * v_cruise / t_acc, 0.0],
                      [v_cruise, 0.0, 0.0]])
        speed = np.maximum(bezier(t, knots, d), 0.0)
        vz = bezier(t, knots, np.array([[0.0, 0.0, 0.0], [climb, 0.0, 0.0], [0.3 * climb, 0.0, 0.0]]))
    else:
        raise KeyError(kind)
    psi = np.full_like(t, psi0)
    # Window: anywhere between the reference passing 25 kt and the window ending at 100 kt, so
    # windows cover all parts of the 40-95 kt effector blend.
    t_lo = t[min(np.searchsorted(speed, 25.0 * KT_TO_FPS), t.size - 1)]
    t_hi = t[min(np.searchsorted(speed, 100.0 * KT_TO_FPS), t.size - 1)] - seg
    window = float(np.clip(rng.uniform(t_lo, max(t_lo, t_hi)), 1.0, t_end - seg))
    return RunPlan("transition", kind, _heading_vel(speed, psi, vz), psi, pos0, window)


# --- cruise ---------------------------------------------------------------------------------

def _cruise(rng: np.random.Generator, t: np.ndarray, kind: str, seg: float) -> RunPlan:
    t_end = t[-1]
    psi0 = rng.uniform(-np.pi, np.pi)
    pos0 = np.array([0.0, 0.0, -rng.uniform(500.0, 1500.0)])
    v0 = rng.uniform(105.0, 130.0) * KT_TO_FPS
    rate_max = G * np.tan(np.deg2rad(20.0)) / v0  # reference turn rate for 20 deg bank
    knots = _knots(rng, t_end, 10.0, 20.0)
    if kind == "ramp":
        # Piecewise-constant turn rate, climb rate and acceleration: ramps in heading, altitude
        # and speed.
        idx = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, knots.size - 1)
        turn = rng.uniform(-rate_max, rate_max, knots.size) * (rng.random(knots.size) < 0.6)
        climb = rng.uniform(-15.0, 15.0, knots.size) * (rng.random(knots.size) < 0.5)
        turn[0] = climb[0] = 0.0
        psi = psi0 + np.concatenate([[0.0], np.cumsum(0.5 * (turn[idx][1:] + turn[idx][:-1])
                                                      * np.diff(t))])
        speed_knots = np.clip(v0 + np.cumsum(rng.uniform(-15, 15, knots.size)) * 0.5,
                              105 * KT_TO_FPS, 130 * KT_TO_FPS)
        speed_knots[0] = v0
        speed = piecewise_linear(t, knots, speed_knots)
        vz = climb[idx]
    elif kind == "sinusoid":
        period = rng.uniform(20.0, 40.0)
        amp = rng.uniform(0.2, 0.8) * rate_max * period / (2 * np.pi)
        rng.uniform(0, 2 * np.pi)  # an unused phase draw, kept: later draws (the data) stay put
        w = 2 * np.pi / period
        # 1 - cos forms start with zero rate, i.e. from the level, straight trim.
        psi = psi0 + amp * (1.0 - np.cos(w * t)) * rng.choice([-1.0, 1.0])
        h_amp, h_period = rng.uniform(0.0, 80.0), rng.uniform(20.0, 40.0)
        wh = 2 * np.pi / h_period
        vz = h_amp * wh * np.sin(wh * t)
        speed = v0 + rng.uniform(0.0, 8.0) * np.sin(2 * np.pi * t / rng.uniform(20.0, 40.0))
    elif kind == "bezier":
        n = knots.size
        dk = np.diff(knots)
        # Zero-rate knots: the Bezier's peak rate is ~1.9x its mean, so the mean stays <= 0.5.
        headings = np.concatenate([[0.0], np.cumsum(rng.uniform(-0.5, 0.5, n - 1) * rate_max * dk)])
        heading_rates = np.zeros(n)
        psi = psi0 + bezier(t, knots, np.stack([headings, heading_rates, np.zeros(n)], 1))
        alt = np.concatenate([[0.0], np.cumsum(rng.uniform(-8.0, 8.0, n - 1) * dk)])
        vz = bezier_rate(t, knots, np.stack([alt, np.zeros(n), np.zeros(n)], 1))
        spd = np.clip(v0 + np.concatenate([[0.0], np.cumsum(rng.uniform(-12, 12, n - 1))]),
                      105 * KT_TO_FPS, 130 * KT_TO_FPS)
        speed = bezier(t, knots, np.stack([spd, np.zeros(n), np.zeros(n)], 1))
    else:
        raise KeyError(kind)
    window = rng.uniform(min(10.0, t_end - seg), t_end - seg)
    return RunPlan("cruise", kind, _heading_vel(speed, psi, vz), psi, pos0, window)


GENERATORS: dict[str, Callable[[np.random.Generator, np.ndarray, str, float], RunPlan]] = {
    "hover": _hover,
    "transition": _transition,
    "cruise": _cruise,
}


def with_wind_drift(plan: RunPlan, wind_ned: np.ndarray) -> RunPlan:
    """Make a wing-borne reference air-relative: add the mean wind to its ground velocity.

    Aircraft fly airspeed, so the transition and cruise generators' speeds are airspeeds along
    the heading; the ground reference drifts with the air mass. The drift fades in with the
    reference airspeed (40 to 95 kt) so a transition still starts from a ground-fixed hover.
    Without it a 25 kt tailwind turns a 105 kt cruise reference into 80 kt of airspeed, below
    what the wing can carry.
    """
    air_speed = np.hypot(plan.vel[:, 0], plan.vel[:, 1]) / KT_TO_FPS
    s = np.clip((air_speed - 40.0) / 55.0, 0.0, 1.0)
    fade = s * s * (3.0 - 2.0 * s)
    wind_h = np.array([wind_ned[0], wind_ned[1], 0.0])
    vel = plan.vel + fade[:, None] * wind_h[None, :]
    return replace(plan, vel=vel)


#: Lowest reference altitude (ft) per regime: random climbs and descents are mirrored or
#: scaled so the reference never flies into the ground.
MIN_ALTITUDE_FT = {"hover": 50.0, "transition": 100.0, "cruise": 300.0}


def keep_above(plan: RunPlan, floor_ft: float, dt: float) -> RunPlan:
    """Mirror (then, if needed, scale) the vertical reference so altitude stays >= floor."""
    vz = plan.vel[:, 2]  # NED: positive down
    h0 = -plan.pos0[2]

    def lowest(v: np.ndarray) -> float:
        return float(h0 - np.max(np.concatenate([[0.0], np.cumsum(v) * dt])))

    if lowest(vz) >= floor_ft:
        return plan
    if lowest(-vz) >= floor_ft:
        vz = -vz
    else:
        drop = h0 - lowest(vz)
        vz = vz * max(h0 - floor_ft, 0.0) / drop
    vel = plan.vel.copy()
    vel[:, 2] = vz
    return replace(plan, vel=vel)


# --- take-off and landing ------------------------------------------------------------------

#: Top of a take-off climb / start of a landing descent (ft above ground).
GROUND_TOP_FT = (40.0, 100.0)
#: Peak vertical speed of the climb or descent (ft/s).
GROUND_VERTICAL_SPEED_FPS = (3.0, 8.0)
#: Altitude (ft) over which the hover plan's horizontal motion fades in: none on the ground.
GROUND_FADE_FT = 30.0


def _climb_duration(kind: str, h_top: float, v: float, shape: float, t_max: float) -> float:
    """Duration (s) of a climb by ``h_top`` ft at peak vertical speed ``v`` (at most ``t_max``)."""
    if kind == "ramp":
        ta = 1.5 + 1.5 * shape
        return float(np.clip(h_top / v + ta, 2.0 * ta + 0.5, t_max))
    if kind == "sinusoid":
        return float(min(0.5 * np.pi * h_top / v, t_max))
    if kind == "bezier":
        return float(min(1.875 * h_top / v, t_max))  # a quintic smoothstep peaks at 1.875 x mean
    raise KeyError(kind)


def _climb_profile(t: np.ndarray, kind: str, t0: float, h_top: float, dur: float, shape: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Height above the start (ft) and its rate (ft/s) of a climb by ``h_top`` from rest at
    ``t0`` to rest at ``t0 + dur``; the shape follows the reference kind (``shape`` in [0, 1)).

    ramp: trapezoidal vertical speed (linear ramps of 1.5-3 s); sinusoid: 1 - cos height;
    bezier: a quintic Bezier through a mid-climb waypoint (zero rate and acceleration at both
    ends). Every profile rises monotonically from 0 to ``h_top``.
    """
    if kind == "ramp":
        ta = 1.5 + 1.5 * shape
        v = h_top / (dur - ta)
        rate = piecewise_linear(t, t0 + np.array([0.0, ta, dur - ta, dur]),
                                np.array([0.0, v, v, 0.0]))
        tau = np.clip(t - t0, 0.0, dur)
        # Closed-form integral of the trapezoid (accelerate, hold, decelerate).
        up = 0.5 * v / ta * np.minimum(tau, ta) ** 2
        hold = v * np.clip(tau - ta, 0.0, dur - 2.0 * ta)
        s = np.clip(tau - (dur - ta), 0.0, ta)
        down = v * s - 0.5 * v / ta * s ** 2
        return up + hold + down, rate
    if kind == "sinusoid":
        tau = np.clip((t - t0) / dur, 0.0, 1.0)
        return (0.5 * h_top * (1.0 - np.cos(np.pi * tau)),
                0.5 * np.pi * h_top / dur * np.sin(np.pi * tau))
    if kind == "bezier":
        mid = 0.4 + 0.2 * shape
        knots = t0 + np.array([0.0, mid * dur, dur])
        d = np.array([[0.0, 0.0, 0.0], [mid * h_top, 1.2 * h_top / dur, 0.0], [h_top, 0.0, 0.0]])
        return bezier(t, knots, d), bezier_rate(t, knots, d)
    raise KeyError(kind)


def ground_variant(rng: np.random.Generator, plan: RunPlan, t: np.ndarray, seg: float,
                   takeoff: bool) -> RunPlan:
    """Turn a hover plan into a take-off (from z = 0) or a landing (ending at z = 0).

    The vertical channel is replaced by a climb from the ground to 40-100 ft (take-off) or a
    descent from 40-100 ft to the ground (landing), at a peak vertical speed of 3-8 ft/s, with
    zero vertical speed at lift-off and at touchdown. The recorded window holds 2 s to half a
    window on the ground: before lift-off, or after touchdown. The hover plan's horizontal
    motion and heading are kept, the horizontal velocity scaled by a smoothstep of the
    reference altitude over the lowest 30 ft (no translation on the ground). Ground effect on
    the rotors is not modelled.
    """
    t_end = float(t[-1])
    window = float(rng.uniform(min(10.0, t_end - seg), t_end - seg))
    h_top = rng.uniform(*GROUND_TOP_FT)
    v = rng.uniform(*GROUND_VERTICAL_SPEED_FPS)
    on_ground = rng.uniform(2.0, 0.5 * seg)
    shape = rng.random()
    if takeoff:
        t_lift = window + on_ground
        dur = _climb_duration(plan.reference, h_top, v, shape, t_end - t_lift)
        height, rate = _climb_profile(t, plan.reference, t_lift, h_top, dur, shape)
        alt, vz = height, -rate
    else:
        t_touch = window + seg - on_ground
        dur = _climb_duration(plan.reference, h_top, v, shape, t_touch - 1.0)
        height, rate = _climb_profile(t, plan.reference, t_touch - dur, h_top, dur, shape)
        alt, vz = h_top - height, rate
    fade = np.clip(alt / GROUND_FADE_FT, 0.0, 1.0)
    fade = fade * fade * (3.0 - 2.0 * fade)
    vel = plan.vel.copy()
    vel[:, 0:2] *= fade[:, None]
    vel[:, 2] = vz
    pos0 = np.array([plan.pos0[0], plan.pos0[1], -float(alt[0])])
    return replace(plan, vel=vel, pos0=pos0, window_start_s=window,
                   ground="takeoff" if takeoff else "landing")


def plan_run(rng: np.random.Generator, regime: str, reference: str, t: np.ndarray,
             segment_duration_s: float, wind_ned: np.ndarray | None = None, *,
             takeoff_landing_fraction: float = 0.0) -> RunPlan:
    """Draw one run's reference.

    Args:
        rng: the run's own generator.
        regime: key of ``GENERATORS``.
        reference: 'ramp' | 'sinusoid' | 'bezier'.
        t: simulation time grid (s), starting at 0.
        segment_duration_s: length of the recorded window (s).
        wind_ned: the run's mean wind (ft/s, NED); wing-borne references then hold airspeed
            (``with_wind_drift``). None keeps the references ground-relative.
        takeoff_landing_fraction: probability that a hover run becomes a take-off or (equally
            likely) a landing (``ground_variant``). The draws come after the hover generator's,
            so the other hover plans are those drawn without it.

    Raises:
        KeyError: unknown regime or reference name (params validation catches these first).
    """
    plan = GENERATORS[regime](rng, t, reference, segment_duration_s)
    if regime == "hover" and takeoff_landing_fraction > 0.0:
        u = rng.random()
        if u < takeoff_landing_fraction:
            return ground_variant(rng, plan, t, segment_duration_s,
                                  takeoff=u < 0.5 * takeoff_landing_fraction)
    plan = keep_above(plan, MIN_ALTITUDE_FT[regime], float(t[1] - t[0]))
    if wind_ned is not None and regime != "hover":
        plan = with_wind_drift(plan, wind_ned)
    return plan
