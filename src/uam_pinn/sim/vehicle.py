"""GUAM-like Lift+Cruise vehicle: constants and the aero-propulsive force/moment model.

Mass properties and geometry follow GUAM's ``LpC_model_parameters.m`` (docs/design.md). The aero
and propulsion model is a lumped component model, not GUAM's polynomial tables: eight vertical
lift rotors (blade-element/momentum thrust and torque with the axial inflow of each rotor,
``sim.rotor``; in-plane H-force from edgewise flow), a pusher propeller whose BEMT thrust falls
with advance ratio, and a wing-body with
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
from uam_pinn.physics.constants import G_FTPS2, RHO_SEA_LEVEL
from uam_pinn.physics.eom import RigidBody
from uam_pinn.sim.rotor import (
    RotorBlades,
    omega_for_thrust,
    thrust_torque,
    thrust_torque_per_density,
)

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
    hover_trim_rpm: float = 905.0  # GUAM's hover trim: sets the blade pitch (see ``rotor_blades``)
    rotor_max_rpm: float = 1600.0
    # Lift-rotor blades (BEMT, ``sim.rotor``): solidity 0.15 gives a blade loading
    # C_T / sigma = 0.116 at the hover trim (C_T = 0.0174 for W / 8 = 731 lbf at 474 ft/s tip
    # speed), inside the usual 0.08-0.12 band; a = 5.73 /rad is 2 pi less ~9 % for 3-D/tip
    # effects; C_d0 = 0.01 a typical section profile drag. The pitch theta_75 follows from
    # hover at the trim rpm (~15.0 deg).
    rotor_solidity: float = 0.15
    rotor_lift_slope: float = 5.73
    rotor_cd0: float = 0.01
    # k_Q / k_T (ft) used by the controller's yaw allocation only: the BEMT torque / thrust of a
    # lift rotor is 0.52 ft at the hover trim (``rotor_forces_moments`` uses the BEMT torque).
    rotor_torque_ratio_ft: float = 0.5
    rotor_h_coeff: float = 2.5e-3  # in-plane H-force per rotor, lbf per (rad/s * ft/s)
    rotor_damping: float = 25.0  # roll/pitch rate damping of spinning rotors, ft*lbf*s per rad/s
    # Pusher: 9 ft propeller at the tail, thrust along +x body.
    pusher_diameter: float = 9.0
    pusher_max_rpm: float = 2000.0
    pusher_static_thrust_max: float = 3000.0  # lbf at max rpm and zero airspeed (sets the pitch)
    # Pusher blades (BEMT): solidity 0.06 puts theta_75 at ~31 deg so the fixed-pitch propeller
    # still gives ~1470 lbf at max rpm and 120 kt (twice the cruise drag) and reaches zero thrust
    # at V / (Omega R) = 2 theta_75 / 3 = 0.37 (advance ratio J = pi V / (Omega R) = 1.15);
    # a higher solidity lowers the pitch and leaves no cruise thrust. The small-angle BEMT is
    # a stretch at 31 deg: the trend with advance ratio, not the exact curve, is the point.
    pusher_solidity: float = 0.06
    pusher_lift_slope: float = 5.73
    pusher_cd0: float = 0.01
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
    #: Lift-rotor blades, pitch sized so that the static thrust at the hover trim rpm and
    #: sea-level density is the weight share W / 8 (the trim also flies at 0-500 ft, where the
    #: density is within 1.5 % of sea level; the controller absorbs the rest).
    rotor_blades: RotorBlades = field(init=False, repr=False)
    #: Pusher blades, pitch sized for ``pusher_static_thrust_max`` at max rpm, sea level.
    pusher_blades: RotorBlades = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "body", RigidBody.from_principal(
            self.mass, self.ixx, self.iyy, self.izz, self.ixz, self.g))
        object.__setattr__(self, "rotor_blades", RotorBlades.sized_for(
            self.rotor_diameter / 2.0, self.rotor_solidity, self.rotor_lift_slope,
            self.weight / len(self.rotor_positions), self.hover_trim_rpm * RPM_TO_RADPS,
            RHO_SEA_LEVEL, self.rotor_cd0))
        object.__setattr__(self, "pusher_blades", RotorBlades.sized_for(
            self.pusher_diameter / 2.0, self.pusher_solidity, self.pusher_lift_slope,
            self.pusher_static_thrust_max, self.pusher_max_rpm * RPM_TO_RADPS, RHO_SEA_LEVEL,
            self.pusher_cd0))

    # Derived constants -------------------------------------------------------------------
    @property
    def weight(self) -> float:
        """Weight (lbf)."""
        return self.mass * self.g

    @property
    def rotor_kt(self) -> float:
        """Static sea-level thrust per (rad/s)^2 of a lift rotor at the hover trim (lbf s^2):
        W / (8 Omega_trim^2). The BEMT thrust equals k_T Omega^2 only at V_c = 0, sea level."""
        return self.weight / (len(self.rotor_positions) * (self.hover_trim_rpm * RPM_TO_RADPS) ** 2)

    @property
    def rotor_thrust_max(self) -> float:
        """Static sea-level thrust of one lift rotor at max rpm (lbf)."""
        return float(thrust_torque(self.rotor_blades, RHO_SEA_LEVEL, self.rotor_omega_max, 0.0)[0])

    @property
    def rotor_omega_max(self) -> float:
        return self.rotor_max_rpm * RPM_TO_RADPS

    @property
    def pusher_omega_max(self) -> float:
        return self.pusher_max_rpm * RPM_TO_RADPS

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


def rotor_inflow(vehicle: LiftCruiseVehicle, state: np.ndarray, air: AirData) -> np.ndarray:
    """Axial climb velocity V_c (ft/s) of each lift rotor, (n, 8): minus the body-z component of
    the rotor hub's air-relative velocity v_air + omega x r_i, i.e. -(w_a + p y_i - q x_i).

    V_c > 0 when the rotor moves up (-z body) through the air (climb, down-gust), < 0 in a
    descent or an up-gust (air arriving from below).
    """
    x, y = _rotor_xy(vehicle)
    return state[:, 7:8] * x - state[:, 6:7] * y - air.v_air[:, 2:3]


@lru_cache(maxsize=8)
def _rotor_xy(vehicle: LiftCruiseVehicle) -> tuple[np.ndarray, np.ndarray]:
    xyz = vehicle.rotor_xyz
    return xyz[:, 0].copy(), xyz[:, 1].copy()


def rotor_forces_moments(vehicle: LiftCruiseVehicle, state: np.ndarray, air: AirData,
                         rotor_omega: np.ndarray) -> np.ndarray:
    """Forces and moments (n, 6) of the eight lift rotors about the CG, body axes.

    Thrust T_i and reaction torque Q_i from blade-element/momentum theory with each rotor's
    axial inflow (``rotor_inflow``, ``sim.rotor.thrust_torque``): thrust along -z body, torque
    spin_i Q_i about z. Plus an H-force opposing the edgewise air velocity (proportional to
    Omega and the in-plane airspeed) and a rate damping proportional to the mean rotor speed.
    """
    # Sums over rotors as two small matmuls: [T, Q]-weighted (total thrust, L, M from thrust,
    # N from torque) and speed-weighted (sum Omega, sum x Omega, sum y Omega, sum z Omega) for
    # the H-forces, which are linear in Omega.
    tq_map, omega_map = _rotor_maps(vehicle)
    thrust, torque, _ = thrust_torque_per_density(vehicle.rotor_blades, rotor_omega,
                                                  rotor_inflow(vehicle, state, air))
    # Density is common to a run's rotors: sum first, scale once. -Z, L, M, N:
    t_sum = air.rho[:, None] * rowwise_matmul(np.concatenate([thrust, torque], axis=1), tq_map)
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
    ones, zeros = np.ones(len(xyz)), np.zeros(len(xyz))
    tq_map = np.concatenate([np.stack([ones, -xyz[:, 1], xyz[:, 0], zeros], 1),
                             np.stack([zeros, zeros, zeros, spin], 1)])  # (16, 4)
    omega_map = np.stack([ones, xyz[:, 0], xyz[:, 1], xyz[:, 2]], 1)
    return tq_map, omega_map


def pusher_thrust(vehicle: LiftCruiseVehicle, omega: np.ndarray, u_air: np.ndarray,
                  rho: np.ndarray | float = RHO_SEA_LEVEL) -> np.ndarray:
    """Pusher thrust (lbf) along +x body: BEMT with the axial inflow V_c = u_air (ft/s, body-x
    air-relative velocity), speed ``omega`` (rad/s), density ``rho`` (slug/ft^3).

    At fixed rpm the thrust falls with the advance ratio u_air / (Omega R), through zero at
    2 theta_75 / 3 (~0.37), and turns into windmilling drag beyond it.
    """
    return thrust_torque(vehicle.pusher_blades, rho, omega, u_air)[0]


def pusher_omega_for_thrust(vehicle: LiftCruiseVehicle, thrust: np.ndarray,
                            u_air: np.ndarray, rho: np.ndarray | float = RHO_SEA_LEVEL
                            ) -> np.ndarray:
    """Inverse of ``pusher_thrust`` for thrust >= 0 (rad/s), closed form (``sim.rotor``)."""
    return omega_for_thrust(vehicle.pusher_blades, rho, thrust, u_air)


def pusher_forces_moments(vehicle: LiftCruiseVehicle, air: AirData, omega: np.ndarray) -> np.ndarray:
    """Pusher force along +x body and its reaction roll torque -Q (n, 6)."""
    thrust, torque, _ = thrust_torque(vehicle.pusher_blades, air.rho, omega, air.v_air[:, 0])
    zeros = np.zeros_like(thrust)
    return stack([thrust, zeros, zeros, -torque, zeros, zeros])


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
