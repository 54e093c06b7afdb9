"""Cascade tracking controller with airspeed-scheduled effector blending (vectorised over runs).

Loop structure (docs/design.md, "Frames and equations of motion"):

1. Position/velocity PD (+ small integral) on the NED reference, plus the reference
   acceleration as feed-forward -> desired inertial acceleration -> desired specific force
   f = a - g (NED).
2. Attitude: roll tilts the lift vector (rotor thrust at low speed, wing lift in cruise) toward
   the lateral part of f; pitch blends a rotor-borne law (nose-up only to brake, plus GUAM's
   ~6 deg transition attitude) with a wing-borne law (flight-path angle + the angle of attack
   that gives the required lift coefficient); heading tracks the reference at low speed and
   nulls sideslip with coordinated-turn feed-forward when wing-borne.
3. Rates: attitude error -> desired body rates -> desired angular acceleration -> moment
   command M = I w_dot + w x I w - (moments the airframe makes by itself).
4. Allocation by airspeed: the pusher gives the body-x force, lift rotors give the body-z force
   not carried by the wing (their authority fades from 40 to 95 kt and is zero above), moments
   go to surfaces in proportion to an airspeed schedule and within their authority, the rest to
   differential rotor thrust/torque (pseudo-inverse allocation). Every command is saturated;
   the actuators add lag downstream, so forces are never the commanded ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from uam_pinn.physics.backend import rowwise_matmul
from uam_pinn.physics.constants import KT_TO_FPS
from uam_pinn.physics.frames import (
    body_rates_from_euler_rates,
    dcm_body_to_ned,
    rotate_body_to_ned,
    rotate_ned_to_body,
)
from uam_pinn.sim.rotor import omega_for_thrust
from uam_pinn.sim.vehicle import (
    AirData,
    Effectors,
    LiftCruiseVehicle,
    airframe_forces_moments,
    pusher_forces_moments,
    pusher_omega_for_thrust,
    rotor_inflow,
)


class ReferenceSample(NamedTuple):
    """Reference at one time for n runs: NED pos (ft), vel (ft/s), acc (ft/s^2), heading (rad)."""

    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    psi: np.ndarray
    psi_dot: np.ndarray


@dataclass(frozen=True)
class ControllerGains:
    """Gains and limits. Frequencies in rad/s; the loops are separated by ~3x in bandwidth."""

    kp_horizontal: float = 0.16
    kd_horizontal: float = 0.6
    kp_vertical: float = 0.25
    kd_vertical: float = 0.9
    ki: float = 0.02
    integral_limit_ft_s: float = 150.0
    accel_horizontal_max_g: float = 0.5  # above the 0.36 g of a 20 deg reference turn
    accel_vertical_max_g: float = 0.3
    k_attitude: float = 1.5
    k_heading: float = 0.8
    k_sideslip: float = 1.0
    k_rate: float = 5.0
    bank_max_deg: float = 30.0
    pitch_min_deg: float = -12.0
    pitch_max_deg: float = 16.0
    alpha_min_deg: float = -4.0
    alpha_max_deg: float = 11.0
    transition_pitch_deg: float = 4.0  # GUAM flies ~6 deg at 50 kt; less pitch keeps rotor thrust from braking
    rotor_fade_kt: tuple[float, float] = (40.0, 95.0)  # wing-borne share of the attitude laws
    rotor_authority_kt: tuple[float, float] = (70.0, 95.0)  # rotor thrust limit fades to 0
    pitch_blend_kt: tuple[float, float] = (20.0, 50.0)
    alpha_blend_kt: tuple[float, float] = (60.0, 100.0)
    surface_blend_kt: tuple[float, float] = (30.0, 80.0)


def clip(x: np.ndarray, lo, hi) -> np.ndarray:
    """np.clip for non-NaN input as two ufunc calls: np.clip's Python wrapper costs more than
    the clipping itself on arrays of a few hundred runs, and a step clips ~20 times."""
    return np.minimum(np.maximum(x, lo), hi)


def smoothstep(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """C1 blend: 0 below ``lo``, 1 above ``hi``, 3s^2 - 2s^3 in between."""
    s = clip((x - lo) / (hi - lo), 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap to (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


class CascadeController:
    """Tracking controller for n vehicles at once; holds only the position-integral state."""

    def __init__(self, vehicle: LiftCruiseVehicle, n_runs: int, dt: float,
                 gains: ControllerGains | None = None) -> None:
        self.vehicle = vehicle
        self.gains = gains or ControllerGains()
        self.dt = dt
        self.integral = np.zeros((n_runs, 3))
        g = self.gains
        self._kp = np.array([g.kp_horizontal, g.kp_horizontal, g.kp_vertical])
        self._kd = np.array([g.kd_horizontal, g.kd_horizontal, g.kd_vertical])
        xyz = vehicle.rotor_xyz
        # Allocation matrix: rotor thrusts -> [total thrust, L, M, N] (H-forces neglected).
        alloc = np.stack([np.ones(len(xyz)), -xyz[:, 1], xyz[:, 0],
                          np.asarray(vehicle.rotor_spin) * vehicle.rotor_torque_ratio_ft])
        self._alloc_pinv = np.linalg.pinv(alloc)  # (8, 4)
        self._rotor_thrust_max = vehicle.rotor_thrust_max  # static, sea level (lbf)
        inertia = np.asarray(vehicle.body.inertia)
        self._inertia = inertia

    def keep(self, mask: np.ndarray) -> None:
        """Keep only the runs where the boolean ``mask`` (n,) is True (their integrals unchanged)."""
        self.integral = self.integral[mask]

    def __call__(self, state: np.ndarray, air: AirData, effectors: Effectors,
                 ref: ReferenceSample, dcm: list | None = None) -> Effectors:
        """Effector commands (saturated, before actuator lag) for the current state.

        Args:
            state: (n, 12) states.
            air: air data of the current state (the controller's airspeed/alpha/beta sensors).
            effectors: current actual effector states (pusher speed enters the moment model).
            ref: reference sample at the current time.
            dcm: the state's body-to-NED DCM (``dcm_body_to_ned``) if the caller has it.
        """
        veh, g = self.vehicle, self.gains
        grav = veh.g
        phi, theta, psi = state[:, 9], state[:, 10], state[:, 11]
        omega = state[:, 6:9]
        c = dcm_body_to_ned(phi, theta, psi) if dcm is None else dcm
        vel_n = rotate_body_to_ned(c, state[:, 3:6])

        # 1. Outer loop: desired specific force (NED).
        err_p = ref.pos - state[:, 0:3]
        self.integral = clip(self.integral + err_p * self.dt, -g.integral_limit_ft_s,
                             g.integral_limit_ft_s)
        acc = ref.acc + self._kp * err_p + self._kd * (ref.vel - vel_n) + g.ki * self.integral
        a_h_max = g.accel_horizontal_max_g * grav
        a_h = np.hypot(acc[:, 0], acc[:, 1])
        acc[:, 0:2] *= (np.minimum(1.0, a_h_max / np.maximum(a_h, 1e-9)))[:, None]
        acc[:, 2] = clip(acc[:, 2], -g.accel_vertical_max_g * grav, g.accel_vertical_max_g * grav)
        f_ned = acc - np.array([0.0, 0.0, grav])
        airspeed_kt = air.airspeed / KT_TO_FPS
        wing = smoothstep(airspeed_kt, *g.rotor_fade_kt)  # 0 rotor-borne, 1 wing-borne
        # What the airframe does by itself, plus the pusher's reaction torque (its thrust is
        # what the allocation below sets, so only its moment is "known").
        known = airframe_forces_moments(veh, state, air, None)
        known[:, 3:6] += pusher_forces_moments(veh, air, effectors.pusher_omega)[:, 3:6]
        # The tilt of the lift vector must also cancel the airframe's side force (crosswind in
        # hover) and, while rotor-borne, its drag; wing lift (body Z) is the lift vector itself.
        drag_side = np.stack([(1.0 - wing) * known[:, 0], known[:, 1], np.zeros_like(wing)], 1)
        f_tilt = f_ned - rotate_body_to_ned(c, drag_side) / veh.mass
        cp, sp = np.cos(ref.psi), np.sin(ref.psi)
        f_fwd = cp * f_tilt[:, 0] + sp * f_tilt[:, 1]
        f_side = -sp * f_tilt[:, 0] + cp * f_tilt[:, 1]
        f_up = -f_ned[:, 2]

        # 2. Attitude commands.
        bank_max = np.deg2rad(g.bank_max_deg)
        phi_d = clip(np.arctan2(f_side, f_up), -bank_max, bank_max)
        # Rotor-borne pitch: nose-up only to brake (the pusher cannot reverse), plus a small
        # speed-scheduled nose-up attitude on the way into transition.
        theta_low = np.arctan2(-np.minimum(f_fwd, 0.0), f_up) + np.deg2rad(
            g.transition_pitch_deg) * clip(airspeed_kt / 50.0, 0.0, 1.0)
        # Wing-borne pitch: flight-path angle + angle of attack. The angle of attack moves from
        # a modest transition value to the one that gives the lift the wing must carry alone
        # as the rotors fade, so rotor thrust is not tilted back (braking) mid-transition.
        lift_needed = veh.mass * np.hypot(f_side, f_up)
        cl_req = lift_needed / np.maximum(air.qbar * veh.wing_area, 1e-6)
        alpha_lift = clip((cl_req - veh.cl0) / veh.cl_alpha, np.deg2rad(g.alpha_min_deg),
                             np.deg2rad(g.alpha_max_deg))
        w_alpha = smoothstep(airspeed_kt, *g.alpha_blend_kt)
        alpha_d = (1.0 - w_alpha) * np.deg2rad(g.transition_pitch_deg) + w_alpha * alpha_lift
        gamma = np.arctan2(-vel_n[:, 2], np.maximum(np.hypot(vel_n[:, 0], vel_n[:, 1]), 1e-6))
        theta_wing = gamma + alpha_d * np.cos(phi)
        w_pitch = smoothstep(airspeed_kt, *g.pitch_blend_kt)
        theta_d = clip((1.0 - w_pitch) * theta_low + w_pitch * theta_wing,
                          np.deg2rad(g.pitch_min_deg), np.deg2rad(g.pitch_max_deg))
        psi_dot_low = g.k_heading * wrap_angle(ref.psi - psi) + ref.psi_dot
        psi_dot_wing = grav * np.tan(phi) / np.maximum(air.airspeed, 30.0) + g.k_sideslip * air.beta
        psi_dot_d = (1.0 - wing) * psi_dot_low + wing * psi_dot_wing

        # 3. Rates and moment command.
        rates_d = np.stack(body_rates_from_euler_rates(
            g.k_attitude * (phi_d - phi), g.k_attitude * (theta_d - theta), psi_dot_d, phi, theta),
            axis=1)
        omega_dot_d = g.k_rate * (rates_d - omega)
        i_omega = rowwise_matmul(omega, self._inertia.T)
        m_des = rowwise_matmul(omega_dot_d, self._inertia.T) + _cross(omega, i_omega)
        damping = veh.rotor_damping * effectors.rotor_omega.mean(axis=1)
        known[:, 3] -= damping * omega[:, 0]
        known[:, 4] -= damping * omega[:, 1]
        m_des = m_des - known[:, 3:6]

        # 4. Allocation.
        f_body_des = veh.mass * rotate_ned_to_body(c, f_ned)
        f_eff = f_body_des - known[:, 0:3]
        # The wing takes the lift over through the pitch law as speed grows; the rotors stay
        # available (for a gust or a slow, heavy moment) until their authority fades to zero
        # at 95 kt, so a vehicle below wing-borne speed is never left without lift.
        rotor_avail = 1.0 - smoothstep(airspeed_kt, *g.rotor_authority_kt)
        thrust_total = clip(-f_eff[:, 2], 0.0,
                               rotor_avail * self._rotor_thrust_max * len(veh.rotor_positions))
        pusher_omega = clip(pusher_omega_for_thrust(veh, f_eff[:, 0], air.v_air[:, 0], air.rho),
                               0.0, veh.pusher_omega_max)

        qs = air.qbar * veh.wing_area
        effect = np.stack([qs * veh.span * veh.cl_da, qs * veh.mac * veh.cm_de,
                           qs * veh.span * veh.cn_dr], axis=1)  # moment per rad of deflection
        authority = np.abs(effect) * veh.surface_max
        share = smoothstep(airspeed_kt, *g.surface_blend_kt)[:, None]
        m_surf = clip(share * m_des, -authority, authority)
        surfaces = clip(m_surf / np.where(np.abs(effect) > 1e-9, effect, np.inf),
                           -veh.surface_max, veh.surface_max)
        m_rot = m_des - m_surf
        demand = np.concatenate([thrust_total[:, None], m_rot], axis=1)
        thrusts = clip(rowwise_matmul(demand, self._alloc_pinv.T), 0.0,
                          (rotor_avail * self._rotor_thrust_max)[:, None])
        # Each rotor's speed for its thrust at its own axial inflow (exact BEMT inverse), so
        # the allocation feeds the measured inflow (climb, gusts) forward.
        rotor_omega = np.minimum(omega_for_thrust(veh.rotor_blades, air.rho[:, None], thrusts,
                                                  rotor_inflow(veh, state, air)),
                                 veh.rotor_omega_max)
        return Effectors(rotor_omega, pusher_omega, surfaces)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (np.cross's set-up dominates at this size)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)
