"""Vectorised fixed-step simulation of many Lift+Cruise runs at once.

One RK4 step advances every run of a chunk together: the integrated state is the 12 rigid-body
states plus the actuator states (8 rotor speeds, pusher speed, 3 surfaces), whose first-order
lags see the controller command held over the step (zero-order hold, like a sampled flight
computer). Wind (mean + gusts in NED, Dryden turbulence in body axes) is also held over a step, in body
axes; the Dryden filter advances every step, its coefficients are refreshed every
``TURBULENCE_COEFFICIENT_HOLD`` steps.

What is logged at each sample t_k is the state s_k, the forces and moments F_k that act at t_k
(computed from s_k and the actual, lagged and saturated effector states) and s_dot_k =
EoM(s_k, F_k). This is the first RK4 stage evaluation itself, so the recorded derivatives satisfy
the equations of motion exactly on the recorded data.

A run is integrated only until its recorded window ends (a mean 58 of the 80 s in the default
data set): what comes after is neither recorded nor checked, so the run is dropped from the
chunk's arrays there, which leaves the recorded bytes unchanged.

Every random number of a run comes from generators seeded by (seed, stream, run index), so a
run's data do not depend on how runs are chunked or which process simulates them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from uam_pinn.data.schema import PLAN, STATES
from uam_pinn.physics.constants import KT_TO_FPS
from uam_pinn.physics.constants import RHO_SEA_LEVEL
from uam_pinn.physics.eom import state_derivative
from uam_pinn.physics.frames import (
    dcm_from_trig,
    euler_trig,
    ned_to_body,
    rotate_ned_to_body,
)
from uam_pinn.sim.controller import CascadeController, ReferenceSample
from uam_pinn.sim.reference import RunPlan, build_reference
from uam_pinn.sim.turbulence import (
    STATE_DIM,
    DrydenCoefficients,
    DrydenFilter,
    one_minus_cosine_gusts,
)
from uam_pinn.sim.vehicle import (
    Effectors,
    LiftCruiseVehicle,
    air_data,
    airframe_forces_moments,
    forces_moments,
    pusher_omega_for_thrust,
)

#: Steps over which the Dryden filter coefficients (intensity, scale length, L / V time
#: constants) are held. They follow altitude and airspeed, which change on time scales of
#: seconds, while the shortest time constant is L / V >= 10 ft / 250 ft/s = 40 ms. A 50 ms hold
#: keeps the filter exactly stationary (its unit-variance form is stationary for any held T),
#: moved the data-set statistics in the 4th digit and saves ~5% of a step (measured).
TURBULENCE_COEFFICIENT_HOLD = 10

#: Steps per block of the per-step inputs (references, turbulence noise); the integrator
#: frees each block once past it, so a chunk's memory falls as its recorded windows grow.
BLOCK_STEPS = 1000

#: Names of the logged per-sample quantities, in column order of ``ChunkResult.samples``.
LOGGED: tuple[str, ...] = (
    STATES + tuple(f"{s}_dot" for s in STATES) + ("X", "Y", "Z", "L", "M", "N")
    + ("airspeed", "alpha", "beta", "wind_n", "wind_e", "wind_d", "turb_u", "turb_v", "turb_w")
    + PLAN
)


@dataclass
class RunEnvironment:
    """Disturbances of one run.

    Attributes:
        w20_fps: Dryden wind speed at 20 ft (ft/s) setting the turbulence level (0 = none).
        wind_ned: (3,) mean wind velocity in NED (ft/s).
        gust_start: (k,) start times of 1-cosine gusts (s).
        gust_duration: (k,) durations (s).
        gust_amplitude: (k, 3) peak gust velocity in NED (ft/s).
        turbulence_noise: (n_steps + 1, 3) standard normals driving the Dryden filters.
        turbulence_init: (5,) standard normals for the stationary filter start.
    """

    w20_fps: float
    wind_ned: np.ndarray
    gust_start: np.ndarray
    gust_duration: np.ndarray
    gust_amplitude: np.ndarray
    turbulence_noise: np.ndarray
    turbulence_init: np.ndarray = field(default_factory=lambda: np.zeros(STATE_DIM))


@dataclass
class ChunkResult:
    """Recorded windows of a chunk of runs.

    Attributes:
        samples: (n_runs, n_window, len(LOGGED)) float64 values, columns ``LOGGED``.
        diverged: (n_runs,) True where a run left the flight envelope (non-finite state, bank or
            pitch beyond 80 deg, below ground, or a crash: meeting the ground faster than
            ``CRASH_SINK_RATE_FPS``) before its window ended.
    """

    samples: np.ndarray
    diverged: np.ndarray


def trim_state(vehicle: LiftCruiseVehicle, plan: RunPlan, wind_ned: np.ndarray
               ) -> tuple[np.ndarray, Effectors]:
    """Approximate trim at t = 0 for the plan's start: hover at rest, or level wing-borne flight.

    The controller absorbs the remaining error during the first seconds, which lie before any
    recorded window.
    """
    from uam_pinn.physics.atmosphere import density  # local: only this function is edited
    from uam_pinn.sim.rotor import omega_for_thrust
    state = np.zeros(12)
    state[0:3] = plan.pos0
    psi = plan.psi[0]
    state[11] = psi
    speed = float(np.hypot(plan.vel[0, 0], plan.vel[0, 1]))
    n_rot = len(vehicle.rotor_positions)
    if speed < 60.0 * KT_TO_FPS:
        state[3:6] = ned_to_body(plan.vel[0], 0.0, 0.0, psi)
        # Rotor speed for the weight share at the start altitude's density and climb rate
        # (BEMT inverse; the axial inflow of a level vehicle is its climb rate less the wind's).
        omega = float(omega_for_thrust(vehicle.rotor_blades, density(-plan.pos0[2]),
                                       vehicle.weight / n_rot, -(plan.vel[0, 2] - wind_ned[2])))
        return state, Effectors(np.full((1, n_rot), omega), np.zeros(1), np.zeros((1, 3)))
    # Wing-borne: angle of attack from CL = W / (q S) at the air-relative speed.
    v_air = float(np.hypot(plan.vel[0, 0] - wind_ned[0], plan.vel[0, 1] - wind_ned[1]))
    rho = RHO_SEA_LEVEL
    cl = vehicle.weight / (0.5 * rho * v_air ** 2 * vehicle.wing_area)
    # Capped at 11 deg (the controller's limit, 4 deg below stall); any lift still missing at
    # a slow start is the rotors' job within the first seconds.
    alpha = float(np.clip((cl - vehicle.cl0) / vehicle.cl_alpha, -0.07, np.deg2rad(11.0)))
    state[10] = alpha
    state[3:6] = ned_to_body(plan.vel[0], 0.0, alpha, psi)  # the reference ground velocity
    air = air_data(state[None], ned_to_body(wind_ned, 0.0, alpha, psi)[None])
    fm = airframe_forces_moments(vehicle, state[None], air, None)
    thrust = -fm[0, 0] + vehicle.weight * np.sin(alpha)
    pusher = pusher_omega_for_thrust(vehicle, np.array([thrust]), air.v_air[:, 0], air.rho)
    elevator = -fm[0, 4] / (air.qbar * vehicle.wing_area * vehicle.mac * vehicle.cm_de)
    surfaces = np.array([[0.0, float(elevator[0]), 0.0]])
    return state, Effectors(np.zeros((1, n_rot)), pusher, surfaces)


#: Tolerance (ft) of the below-ground check: ``ground_contact`` keeps z <= 0 exactly, so only
#: a start state below the ground (or a floor that failed) counts.
GROUND_TOLERANCE_FT = 0.01
#: A run that meets the ground sinking faster than this (ft/s, NED down) has crashed and counts
#: as diverged; a take-off or landing touches down at well under 2 ft/s.
CRASH_SINK_RATE_FPS = 10.0


def ground_contact(state: np.ndarray) -> np.ndarray:
    """The ground as a floor at z = 0 (NED, flat earth), applied to ``state`` in place.

    Model: after each integration step, a run below the ground (z > 0) is put back on it
    (z = 0) and the downward component of its NED velocity is removed (a perfectly inelastic,
    frictionless contact: no bounce, horizontal velocity, attitude and rates kept). There is
    no landing gear, no ground reaction force in the recorded forces and no ground effect on
    the rotors, so at a sample after a contact the recorded state differs from the free RK4 step
    that the recorded derivative describes (by < dt x the sink rate, e.g. < 5 mm at 1 ft/s).
    Runs above the ground are not touched, bit for bit.

    Returns:
        (n,) True where a run met the ground sinking faster than ``CRASH_SINK_RATE_FPS``.
    """
    below = np.flatnonzero(state[:, 2] > 0.0)
    crashed = np.zeros(len(state), dtype=bool)
    if below.size == 0:
        return crashed
    s = state[below]
    c = dcm_from_trig(euler_trig(s[:, 9], s[:, 10], s[:, 11]))
    v_ned = np.stack([c[i][0] * s[:, 3] + c[i][1] * s[:, 4] + c[i][2] * s[:, 5]
                      for i in range(3)], axis=1)
    crashed[below] = v_ned[:, 2] > CRASH_SINK_RATE_FPS
    v_ned[:, 2] = np.minimum(v_ned[:, 2], 0.0)
    state[below, 2] = 0.0
    state[below, 3:6] = rotate_ned_to_body(c, v_ned)
    return crashed


def _diverged(state: np.ndarray) -> np.ndarray:
    """Non-finite state, bank or pitch beyond 80 deg, or below the ground (beyond
    ``GROUND_TOLERANCE_FT``; standing on it, z = 0, is allowed)."""
    lim = np.deg2rad(80.0)
    return (~np.all(np.isfinite(state), axis=1) | (np.abs(state[:, 9]) > lim)
            | (np.abs(state[:, 10]) > lim) | (state[:, 2] > GROUND_TOLERANCE_FT))


@dataclass
class ChunkInputs:
    """Everything the integrator needs about a chunk of n runs, as arrays (no per-run objects).

    The per-step arrays are lists of blocks of ``BLOCK_STEPS`` steps, so the integrator can
    release the blocks it has passed (``integrate_chunk`` empties these lists).

    Attributes:
        ref: blocks of (steps, n, 11) float32 reference pos, vel, acc, psi, psi_dot.
        state0: (n, 12) initial (trim) states.
        act0: (n, 12) initial actuator states: 8 rotor speeds, pusher speed, 3 surfaces.
        w20: (n,) Dryden W20 (ft/s).
        wind_mean: (n, 3) mean wind NED (ft/s).
        gust_start, gust_duration: (n, k) 1-cosine gust slots (s); unused slots start at inf.
        gust_amplitude: (n, k, 3) peak gust velocities NED (ft/s).
        noise: blocks of (steps, n, 3) standard normals driving the Dryden filters.
        turbulence_init: (n, 5) standard normals of the stationary filter start.
        k0: (n,) step index where each run's recorded window starts.
    """

    ref: list[np.ndarray | None]
    state0: np.ndarray
    act0: np.ndarray
    w20: np.ndarray
    wind_mean: np.ndarray
    gust_start: np.ndarray
    gust_duration: np.ndarray
    gust_amplitude: np.ndarray
    noise: list[np.ndarray | None]
    turbulence_init: np.ndarray
    k0: np.ndarray


def prepare_chunk(vehicle: LiftCruiseVehicle, plans: list[RunPlan],
                  environments: list[RunEnvironment], dt: float) -> ChunkInputs:
    """Collect the runs' references, trims and disturbances into the chunk's arrays.

    The per-run objects can be dropped afterwards (they hold a second copy of the references
    and noise, ~0.7 MB per 80 s run).
    """
    n = len(plans)
    # Steps to prepare: the turbulence noise covers the run (n_steps + 1 samples); a plan's
    # reference may extend further.
    n_t = len(environments[0].turbulence_noise)
    if any(len(p.psi) < n_t for p in plans) or any(len(e.turbulence_noise) != n_t
                                                   for e in environments):
        raise ValueError("every run needs a reference and turbulence noise for all its steps")
    starts = range(0, n_t, BLOCK_STEPS)
    # float32 halves the largest input of a chunk (0.39 GB for 550 runs x 80 s); its 2e-3 ft
    # resolution at 20,000 ft is far below any tracking error.
    ref = [np.empty((min(BLOCK_STEPS, n_t - a), n, 11), dtype=np.float32) for a in starts]
    noise = [np.empty((len(r), n, 3), dtype=environments[0].turbulence_noise.dtype) for r in ref]
    for i, (plan, env) in enumerate(zip(plans, environments)):
        full = build_reference(plan, dt)
        for block, block_noise, a in zip(ref, noise, starts):
            block[:, i] = full[a:a + len(block)]
            block_noise[:, i] = env.turbulence_noise[a:a + len(block)]
    state = np.zeros((n, 12))
    act = np.zeros((n, 12))
    for i, (plan, env) in enumerate(zip(plans, environments)):
        s0, e0 = trim_state(vehicle, plan, env.wind_ned)
        state[i] = s0
        act[i] = np.concatenate([e0.rotor_omega[0], e0.pusher_omega, e0.surfaces[0]])
    k_max = max(len(e.gust_start) for e in environments)
    g_start = np.full((n, k_max), np.inf)
    g_dur = np.ones((n, k_max))
    g_amp = np.zeros((n, k_max, 3))
    for i, e in enumerate(environments):
        k = len(e.gust_start)
        g_start[i, :k], g_dur[i, :k], g_amp[i, :k] = e.gust_start, e.gust_duration, e.gust_amplitude
    return ChunkInputs(
        ref=ref, state0=state, act0=act, w20=np.array([e.w20_fps for e in environments]),
        wind_mean=np.stack([e.wind_ned for e in environments]), gust_start=g_start,
        gust_duration=g_dur, gust_amplitude=g_amp,
        noise=noise,
        turbulence_init=np.stack([e.turbulence_init for e in environments]),
        k0=np.array([int(round(p.window_start_s / dt)) for p in plans]))


def simulate_chunk(vehicle: LiftCruiseVehicle, plans: list[RunPlan],
                   environments: list[RunEnvironment], dt: float, n_steps: int,
                   window_samples: int, progress=None) -> ChunkResult:
    """Simulate a chunk of runs for ``n_steps`` steps and record each run's window.

    Args:
        vehicle: vehicle constants.
        plans: one reference plan per run (``window_start_s`` picks the recorded window).
        environments: one disturbance set per run.
        dt: step (s).
        n_steps: steps per run (run duration / dt).
        window_samples: samples per recorded window (segment duration / dt + 1).
        progress: optional callable(n_steps_done) for a progress bar.

    Returns:
        The recorded windows and a divergence flag per run.
    """
    return integrate_chunk(vehicle, prepare_chunk(vehicle, plans, environments, dt), dt,
                           n_steps, window_samples, progress)


def integrate_chunk(vehicle: LiftCruiseVehicle, inputs: ChunkInputs, dt: float, n_steps: int,
                    window_samples: int, progress=None) -> ChunkResult:
    """Integrate a prepared chunk (see ``simulate_chunk`` for the arguments).

    A run is integrated only up to the end of its recorded window: nothing after it is
    recorded or checked, so the runs whose windows have ended are dropped from the arrays
    (``_Live.keep``) and the loop stops when none is left. Every operation on a run's row is
    elementwise, a row of ``physics.backend.rowwise_matmul`` (a fixed-order sum, not BLAS) or
    a reduction over that row in an array whose memory layout ``keep`` preserves, so a run's
    numbers do not depend on which other runs share its arrays (tests:
    ``test_single_run_chunk_same_bytes``, ``test_dropping_runs_...``).
    """
    n = len(inputs.k0)
    if sum(len(b) for b in inputs.ref if b is not None) < n_steps + 1:
        raise ValueError(f"the chunk's inputs cover fewer than the {n_steps + 1} steps asked for")
    k0 = inputs.k0
    if np.any(k0 + window_samples - 1 > n_steps) or np.any(k0 < 0):
        raise ValueError("a recorded window extends past the end of its run")
    ref_blocks, noise_blocks = inputs.ref, inputs.noise
    dryden = DrydenFilter(n, dt)
    dryden.reset(inputs.turbulence_init)
    controller = CascadeController(vehicle, n, dt)
    # Column-contiguous (Fortran-order) state arrays: every model function reads columns.
    live = _Live(np.arange(n), np.asfortranarray(inputs.state0), np.asfortranarray(inputs.act0),
                 inputs.w20, inputs.wind_mean, inputs.gust_start, inputs.gust_duration,
                 inputs.gust_amplitude, k0, k0 + window_samples)
    # Every run records every sample of its window (checked above), so ``out`` needs no
    # filling; its pages become resident only as the windows are written.
    out = np.empty((n, window_samples, len(LOGGED)))
    diverged = np.zeros(n, dtype=bool)
    tau = np.concatenate([np.full(8, vehicle.tau_rotor), [vehicle.tau_pusher],
                          np.full(3, vehicle.tau_surface)])
    body = vehicle.body
    airspeed = np.hypot(np.hypot(live.state[:, 3], live.state[:, 4]), live.state[:, 5])
    turb_coeff = None

    def split(act: np.ndarray) -> Effectors:
        return Effectors(act[:, 0:8], act[:, 8], act[:, 9:12])

    for k in range(n_steps + 1):
        t = k * dt
        ended = live.end <= k
        if np.any(ended):  # these runs' windows are complete: stop integrating them
            keep = ~ended
            live = live.keep(keep)
            dryden.keep(keep)
            controller.keep(keep)
            airspeed = airspeed[keep]
            if turb_coeff is not None:
                turb_coeff = DrydenCoefficients(*(c[keep] for c in turb_coeff))
            if len(live.rows) == 0:
                if progress is not None:
                    progress(n_steps - k)
                break
        state, act = live.state, live.act
        if k % TURBULENCE_COEFFICIENT_HOLD == 0:
            turb_coeff = dryden.coefficients(airspeed, -state[:, 2], live.w20)
        block, offset = divmod(k, BLOCK_STEPS)
        if offset == 0 and block > 0:  # release the blocks already integrated
            ref_blocks[block - 1] = noise_blocks[block - 1] = None
        full = len(live.rows) == n  # no run dropped yet: no row selection needed
        noise = noise_blocks[block][offset]
        turb = dryden.advance(noise if full else noise[live.rows], turb_coeff)
        wind_ned = live.wind_mean + one_minus_cosine_gusts(t, live.gust_start, live.gust_duration,
                                                           live.gust_amplitude)

        # The air-mass velocity in body axes is held over the step like the turbulence (the
        # attitude changes by < 0.01 rad in 5 ms), which saves a rotation per RK4 stage.
        # One set of attitude sines/cosines serves the wind rotation, the recorded derivative
        # and the controller.
        trig = euler_trig(state[:, 9], state[:, 10], state[:, 11])
        dcm = dcm_from_trig(trig)
        wind_b = rotate_ned_to_body(dcm, wind_ned) + turb
        eff = split(act)
        fm, air = forces_moments(vehicle, state, wind_b, eff)
        sdot = state_derivative(state, fm, body, trig)
        airspeed = air.airspeed
        refk = ref_blocks[block][offset]
        refk = (refk if full else refk[live.rows]).astype(np.float64)
        rec = k >= live.k0  # runs past their window's end were dropped above
        if np.any(rec):
            r = np.flatnonzero(rec)
            # The plan as recorded: reference position, velocity and heading (not acceleration).
            out[live.rows[r], k - live.k0[r]] = np.concatenate(
                [state[r], sdot[r], fm[r], air.airspeed[r, None], air.alpha[r, None],
                 air.beta[r, None], wind_ned[r], turb[r], refk[r, 0:6], refk[r, 9:10]], axis=1)
        diverged[live.rows] |= _diverged(state)
        if k == n_steps:
            break
        cmd = controller(state, air, eff, ReferenceSample(refk[:, 0:3], refk[:, 3:6], refk[:, 6:9],
                                                          refk[:, 9], refk[:, 10]), dcm)
        cmd_act = np.concatenate([cmd.rotor_omega, cmd.pusher_omega[:, None], cmd.surfaces], axis=1)

        def deriv(s: np.ndarray, a: np.ndarray, fm_sd: tuple | None = None):
            if fm_sd is None:
                f, _ = forces_moments(vehicle, s, wind_b, split(a))
                sd = state_derivative(s, f, body)
            else:
                sd = fm_sd
            return sd, (cmd_act - a) / tau

        k1s, k1a = deriv(state, act, sdot)
        k2s, k2a = deriv(state + 0.5 * dt * k1s, act + 0.5 * dt * k1a)
        k3s, k3a = deriv(state + 0.5 * dt * k2s, act + 0.5 * dt * k2a)
        k4s, k4a = deriv(state + dt * k3s, act + dt * k3a)
        live.state = state + dt / 6.0 * (k1s + 2 * k2s + 2 * k3s + k4s)
        live.act = act + dt / 6.0 * (k1a + 2 * k2a + 2 * k3a + k4a)
        diverged[live.rows] |= ground_contact(live.state)  # the floor at z = 0 (in place)
        if progress is not None:
            progress(1)
    return ChunkResult(out, diverged)


@dataclass
class _Live:
    """Per-run arrays of the runs still being integrated; ``rows`` are their rows in the chunk."""

    rows: np.ndarray
    state: np.ndarray
    act: np.ndarray
    w20: np.ndarray
    wind_mean: np.ndarray
    gust_start: np.ndarray
    gust_duration: np.ndarray
    gust_amplitude: np.ndarray
    k0: np.ndarray
    end: np.ndarray

    def keep(self, mask: np.ndarray) -> "_Live":
        """The runs where ``mask`` is True, each array in its memory layout (C or Fortran):
        numpy's reductions (e.g. the controller's mean rotor speed) sum in a different order,
        and so round differently, on the two layouts."""
        return _Live(*(_rows(getattr(self, f.name), mask) for f in fields(self)))


def _rows(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``x[mask]`` in the memory layout of ``x``."""
    picked = x[mask]
    fortran = x.ndim > 1 and x.flags.f_contiguous and not x.flags.c_contiguous
    return np.asfortranarray(picked) if fortran else np.ascontiguousarray(picked)
