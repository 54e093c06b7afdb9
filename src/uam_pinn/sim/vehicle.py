"""GUAM-like Lift+Cruise vehicle: constants and the aero-propulsive force/moment model.

Mass properties and geometry follow GUAM's ``LpC_model_parameters.m`` (docs/design.md). The aero
and propulsion model is a lumped component model, not GUAM's polynomial tables: eight vertical
lift rotors (thrust k_T Omega^2, reaction torque k_Q Omega^2, in-plane H-force from edgewise
flow), a pusher propeller whose thrust falls with advance ratio, and a wing-body with
CL = CL0 + CL_alpha alpha blended into flat-plate behaviour past stall, CD = CD0 + K CL^2, side
force, static stability and rate damping, and three moment surfaces (aileron, elevator, rudder)
whose effectiveness scales with dynamic pressure. That keeps forces coherent across hover,
transition and wing-borne cruise, which is what the data set needs.

Units: ft, slug, lbf, s, rad; body axes x forward, y right, z down. All model functions are
vectorised over leading run dimensions (numpy).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from uam_pinn.physics.atmosphere import density
from uam_pinn.physics.backend import rowwise_matmul, stack
from uam_pinn.physics.constants import G_FTPS2
from uam_pinn.physics.eom import RigidBody

RPM_TO_RADPS = 2.0 * np.pi / 60.0


@dataclass(frozen=True)
class LiftCruiseVehicle:
    """Lift+Cruise constants. Defaults: GUAM L+C mass properties; aero values from the issue.

    Rotor positions are (x, y, z) ft from the CG in body axes; ``rotor_spin`` is +1 where the
    reaction torque on the airframe is about +z body (nose-right yaw), -1 otherwise.
    """

    mass: float = 181.789
    ixx: float = 13051.7
    iyy: float = 16660.8
    izz: float = 24735.1
    ixz: float = 0.0
    g: float = G_FTPS2
    wing_area: float = 186.0
    mac: float = 3.18
    span: float = 47.5
    # Lift rotors: 8 x 10 ft, 4 per side on two booms (fore/aft of the wing).
    rotor_diameter: float = 10.0
    rotor_positions: tuple[tuple[float, float, float], ...] = (
        (6.5, -17.0, -3.0), (6.5, -6.0, -3.0), (6.5, 6.0, -3.0), (6.5, 17.0, -3.0),
        (-6.5, -17.0, -3.0), (-6.5, -6.0, -3.0), (-6.5, 6.0, -3.0), (-6.5, 17.0, -3.0),
    )
    rotor_spin: tuple[float, ...] = (1.0, -1.0, 1.0, -1.0, -1.0, 1.0, -1.0, 1.0)
    hover_trim_rpm: float = 905.0  # GUAM's hover trim: sets k_T so 8 rotors carry the weight
    rotor_max_rpm: float = 1600.0
    rotor_torque_ratio_ft: float = 0.5  # k_Q / k_T (ft)
    rotor_h_coeff: float = 2.5e-3  # in-plane H-force per rotor, lbf per (rad/s * ft/s)
    rotor_damping: float = 25.0  # roll/pitch rate damping of spinning rotors, ft*lbf*s per rad/s
    # Pusher: 9 ft propeller at the tail, thrust along +x body.
    pusher_diameter: float = 9.0
    pusher_max_rpm: float = 2000.0
    pusher_static_thrust_max: float = 3000.0  # lbf at max rpm and zero airspeed
    pusher_zero_thrust_ratio: float = 0.8  # V / (Omega R) at which thrust is zero
    pusher_torque_ratio_ft: float = 0.35
    # Wing-body aerodynamics (coefficients per rad).
    cl0: float = 0.25
    cl_alpha: float = 4.9
    cd0: float = 0.07
    cd_k: float = 0.055
    alpha_stall: float = np.deg2rad(15.0)
    stall_sharpness: float = 50.0
    cy_beta: float = -0.5
    cl_beta: float = -0.05
    cl_p: float = -0.5
    cl_r: float = 0.1
    cl_da: float = 0.15
    cm0: float = 0.03
    cm_alpha: float = -0.5
    cm_q: float = -12.0
    cm_de: float = -1.0
    cn_beta: float = 0.08
    cn_r: float = -0.15
    cn_dr: float = -0.08
    surface_max: float = np.deg2rad(30.0)
    # First-order actuator time constants (s).
    tau_rotor: float = 0.10
    tau_pusher: float = 0.15
    tau_surface: float = 0.05
    body: RigidBody = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "body", RigidBody.from_principal(
            self.mass, self.ixx, self.iyy, self.izz, self.ixz, self.g))

    # Derived constants -------------------------------------------------------------------
    @property
    def weight(self) -> float:
        """Weight (lbf)."""
        return self.mass * self.g

    @property
    def rotor_kt(self) -> float:
        """Lift-rotor thrust coefficient k_T (lbf per (rad/s)^2) from the hover trim rpm."""
        return self.weight / (len(self.rotor_positions) * (self.hover_trim_rpm * RPM_TO_RADPS) ** 2)

    @property
    def rotor_omega_max(self) -> float:
        return self.rotor_max_rpm * RPM_TO_RADPS

    @property
    def pusher_omega_max(self) -> float:
        return self.pusher_max_rpm * RPM_TO_RADPS

    @property
    def pusher_kt(self) -> float:
        """Pusher static thrust coefficient (lbf per (rad/s)^2)."""
        return self.pusher_static_thrust_max / self.pusher_omega_max ** 2

    @property
    def rotor_xyz(self) -> np.ndarray:
        return np.asarray(self.rotor_positions, dtype=float)


class Effectors(NamedTuple):
    """Actual effector states (after actuators): arrays with leading run dimension n.

    Attributes:
        rotor_omega: (n, 8) lift-rotor speeds (rad/s).
        pusher_omega: (n,) pusher speed (rad/s).
        surfaces: (n, 3) aileron, elevator, rudder deflections (rad).
    """

    rotor_omega: np.ndarray
    pusher_omega: np.ndarray
    surfaces: np.ndarray


class AirData(NamedTuple):
    """Air-relative quantities in body axes.

    Attributes:
        v_air: (n, 3) velocity relative to the air mass, body axes (ft/s).
        airspeed: (n,) |v_air| (ft/s).
        alpha: (n,) angle of attack atan2(w_a, u_a) (rad).
        beta: (n,) sideslip asin(v_a / V) (rad), 0 where V = 0.
        qbar: (n,) dynamic pressure (lbf/ft^2).
        rho: (n,) air density (slug/ft^3).
        sin_alpha, cos_alpha: (n,) sin and cos of alpha, from the velocity components (the
            aero model needs them several times; sqrt and divisions are cheaper than trig).
    """

    v_air: np.ndarray
    airspeed: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    qbar: np.ndarray
    rho: np.ndarray
    sin_alpha: np.ndarray
    cos_alpha: np.ndarray


def air_data(state: np.ndarray, wind_body: np.ndarray) -> AirData:
    """Air data from the state (n, 12) and the air-mass velocity in body axes (n, 3) (ft/s)."""
    v_air = state[:, 3:6] - wind_body
    ua, va, wa = v_air[:, 0], v_air[:, 1], v_air[:, 2]
    uw2 = ua * ua + wa * wa
    airspeed = np.sqrt(uw2 + va * va)
    alpha = np.arctan2(wa, ua)
    # sin/cos of atan2(w, u) are w / |(u, w)| and u / |(u, w)|; alpha = 0 where u = w = 0.
    uw = np.sqrt(uw2)
    zero = uw == 0.0
    inv = 1.0 / np.where(zero, 1.0, uw)
    sin_alpha = wa * inv
    cos_alpha = np.where(zero, 1.0, ua * inv)
    beta = np.arcsin(np.minimum(np.maximum(va / np.maximum(airspeed, 1e-9), -1.0), 1.0))
    rho = density(-state[:, 2])
    return AirData(v_air, airspeed, alpha, beta, 0.5 * rho * airspeed ** 2, rho, sin_alpha,
                   cos_alpha)


def lift_coefficient(vehicle: LiftCruiseVehicle, alpha: np.ndarray,
                     sin_cos: tuple[np.ndarray, np.ndarray] | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """CL(alpha): linear CL0 + CL_alpha alpha blended into flat-plate 2 sin^2(a) cos(a) past stall.

    ``sin_cos`` passes sin(alpha), cos(alpha) when already known. Returns (CL, stall blend
    weight in [0, 1]; 1 = fully stalled).

    The sigmoid blend (Beard & McLain, "Small Unmanned Aircraft", Eq. 4.9) keeps CL smooth
    through stall and finite for any alpha, which hover (alpha anywhere) needs.
    """
    m, a0 = vehicle.stall_sharpness, vehicle.alpha_stall
    # exp arguments are clipped: beyond +-50 the blend is saturated anyway.
    e1 = np.exp(np.clip(-m * (alpha - a0), -50.0, 50.0))
    e2 = np.exp(np.clip(m * (alpha + a0), -50.0, 50.0))
    sigma = (1.0 + e1 + e2) / ((1.0 + e1) * (1.0 + e2))
    sa, ca = (np.sin(alpha), np.cos(alpha)) if sin_cos is None else sin_cos
    flat = 2.0 * np.sign(alpha) * sa * sa * ca
    return (1.0 - sigma) * (vehicle.cl0 + vehicle.cl_alpha * alpha) + sigma * flat, sigma


def airframe_forces_moments(vehicle: LiftCruiseVehicle, state: np.ndarray, air: AirData,
                            surfaces: np.ndarray | None) -> np.ndarray:
    """Wing-body aerodynamic forces and moments (n, 6), body axes, gravity excluded.

    Args:
        vehicle: constants.
        state: (n, 12) states.
        air: air data of the state.
        surfaces: (n, 3) aileron, elevator, rudder (rad), or None for zero deflection (used by
            the controller to predict the moments it must add).
    """
    sa, ca = air.sin_alpha, air.cos_alpha
    cl, stall = lift_coefficient(vehicle, air.alpha, (sa, ca))
    cd = vehicle.cd0 + vehicle.cd_k * cl ** 2 + 1.2 * stall * sa * sa
    qs = air.qbar * vehicle.wing_area
    v_hat = air.v_air / np.maximum(air.airspeed, 1e-9)[:, None]
    fx = qs * (cl * sa - cd * v_hat[:, 0])
    fy = qs * (vehicle.cy_beta * air.beta - cd * v_hat[:, 1])
    fz = qs * (-cl * ca - cd * v_hat[:, 2])
    # Rate damping in dimensional form qbar S b Clp (p b / 2V) = rho V S b^2 Clp p / 4, so it
    # is finite (zero) at hover instead of dividing by V.
    damp = 0.25 * air.rho * air.airspeed * vehicle.wing_area
    b, c = vehicle.span, vehicle.mac
    p, q, r = state[:, 6], state[:, 7], state[:, 8]
    # Pitch stiffness acts on sin(2 alpha)/2: equal to alpha at small angles, bounded past
    # stall, and continuous through alpha = +-180 deg (flying backwards in hover), where a
    # clipped alpha would flip sign and make the moment jump.
    a_m = sa * ca
    if surfaces is None:
        da = de = dr = 0.0
    else:
        da, de, dr = surfaces[:, 0], surfaces[:, 1], surfaces[:, 2]
    roll = qs * b * (vehicle.cl_beta * air.beta + vehicle.cl_da * da) + damp * b * b * (
        vehicle.cl_p * p + vehicle.cl_r * r)
    pitch = qs * c * (vehicle.cm0 + vehicle.cm_alpha * a_m + vehicle.cm_de * de) + damp * c * c * (
        vehicle.cm_q * q)
    yaw = qs * b * (vehicle.cn_beta * air.beta + vehicle.cn_dr * dr) + damp * b * b * vehicle.cn_r * r
    return stack([fx, fy, fz, roll, pitch, yaw])


def rotor_forces_moments(vehicle: LiftCruiseVehicle, state: np.ndarray, air: AirData,
                         rotor_omega: np.ndarray) -> np.ndarray:
    """Forces and moments (n, 6) of the eight lift rotors about the CG, body axes.

    Thrust k_T Omega^2 along -z body, reaction torque about z, H-force opposing the edgewise
    air velocity (proportional to Omega and the in-plane airspeed), and a rate damping
    proportional to the mean rotor speed (differential inflow on a rolling/pitching vehicle).
    """
    # Sums over rotors as two small matmuls: thrust-weighted (total, L, M, N from thrust and
    # torque) and speed-weighted (sum Omega, sum x Omega, sum y Omega, sum z Omega) for the
    # H-forces, which are linear in Omega.
    thrust_map, omega_map = _rotor_maps(vehicle)
    t_sum = rowwise_matmul(vehicle.rotor_kt * rotor_omega ** 2, thrust_map)  # (n, 4): -Z, L, M, N
    o_sum = rowwise_matmul(rotor_omega, omega_map)  # (n, 4)
    ch = vehicle.rotor_h_coeff
    ua, va = air.v_air[:, 0], air.v_air[:, 1]
    fx = -ch * ua * o_sum[:, 0]
    fy = -ch * va * o_sum[:, 0]
    # r x F with F_i = (-ch Omega_i ua, -ch Omega_i va, -T_i) at (x_i, y_i, z_i).
    damping = vehicle.rotor_damping * o_sum[:, 0] / len(vehicle.rotor_positions)
    roll = t_sum[:, 1] + ch * va * o_sum[:, 3] - damping * state[:, 6]
    pitch = t_sum[:, 2] - ch * ua * o_sum[:, 3] - damping * state[:, 7]
    yaw = t_sum[:, 3] - ch * (va * o_sum[:, 1] - ua * o_sum[:, 2])
    return stack([fx, fy, -t_sum[:, 0], roll, pitch, yaw])


@lru_cache(maxsize=8)
def _rotor_maps(vehicle: LiftCruiseVehicle) -> tuple[np.ndarray, np.ndarray]:
    xyz = vehicle.rotor_xyz
    spin = np.asarray(vehicle.rotor_spin)
    ones = np.ones(len(xyz))
    thrust_map = np.stack([ones, -xyz[:, 1], xyz[:, 0], spin * vehicle.rotor_torque_ratio_ft], 1)
    omega_map = np.stack([ones, xyz[:, 0], xyz[:, 1], xyz[:, 2]], 1)
    return thrust_map, omega_map


def pusher_thrust(vehicle: LiftCruiseVehicle, omega: np.ndarray, u_air: np.ndarray) -> np.ndarray:
    """Pusher thrust (lbf): k_T Omega (Omega - Omega_0(V)), zero at the zero-thrust advance ratio.

    Omega_0 = u_air / (ratio * R) is the speed at which the propeller neither pushes nor drags,
    so thrust falls linearly with airspeed at fixed rpm and turns into windmilling drag below it.
    """
    omega0 = np.maximum(u_air, 0.0) / (vehicle.pusher_zero_thrust_ratio * 0.5 * vehicle.pusher_diameter)
    return vehicle.pusher_kt * omega * (omega - omega0)


def pusher_omega_for_thrust(vehicle: LiftCruiseVehicle, thrust: np.ndarray,
                            u_air: np.ndarray) -> np.ndarray:
    """Inverse of ``pusher_thrust`` for thrust >= 0 (rad/s), the positive root."""
    omega0 = np.maximum(u_air, 0.0) / (vehicle.pusher_zero_thrust_ratio * 0.5 * vehicle.pusher_diameter)
    t = np.maximum(thrust, 0.0) / vehicle.pusher_kt
    return 0.5 * (omega0 + np.sqrt(omega0 ** 2 + 4.0 * t))


def pusher_forces_moments(vehicle: LiftCruiseVehicle, air: AirData, omega: np.ndarray) -> np.ndarray:
    """Pusher force along +x body and its reaction roll torque (n, 6)."""
    thrust = pusher_thrust(vehicle, omega, air.v_air[:, 0])
    zeros = np.zeros_like(thrust)
    torque = -vehicle.pusher_torque_ratio_ft * vehicle.pusher_kt * omega ** 2
    return stack([thrust, zeros, zeros, torque, zeros, zeros])


def forces_moments(vehicle: LiftCruiseVehicle, state: np.ndarray, wind_body: np.ndarray,
                   effectors: Effectors) -> tuple[np.ndarray, AirData]:
    """Total aero-propulsive forces and moments X Y Z L M N (n, 6), gravity excluded.

    Args:
        vehicle: constants.
        state: (n, 12) states.
        wind_body: (n, 3) air-mass velocity (mean wind + gusts + turbulence) in body axes (ft/s).
        effectors: actual effector states.

    Returns:
        (forces_moments, air_data).
    """
    air = air_data(state, wind_body)
    fm = (airframe_forces_moments(vehicle, state, air, effectors.surfaces)
          + rotor_forces_moments(vehicle, state, air, effectors.rotor_omega)
          + pusher_forces_moments(vehicle, air, effectors.pusher_omega))
    return fm, air
