"""Rotor and propeller thrust/torque with axial inflow: blade-element + momentum theory (BEMT).

Pure functions of arrays (numpy, any shape, broadcast together). Units: ft, slug, lbf, s, rad.
Sign convention: thrust T > 0 along the rotor axis (lift rotors: -z body; pusher: +x body);
the axial "climb" velocity V_c (ft/s) is the speed of the rotor hub relative to the air mass
along the thrust direction (air flowing into the disk from the side the thrust points to), so
a lift rotor in a descent, or hit by an up-gust, has V_c < 0.

Model (Leishman, "Principles of Helicopter Aerodynamics", 2nd ed., ch. 2-3; uniform inflow,
untwisted blade with the pitch theta_75 at 0.75 R, linear lift slope ``a``, tip speed
U = Omega R, total inflow velocity v = V_c + v_i through the disk, disk area A):

* blade element:  T = rho A (sigma a / 2) (theta_75 U^2 / 3 - v U / 2)
  (i.e. C_T = (sigma a / 2)(theta_75 / 3 - lambda / 2), lambda = v / U);
* momentum (hover/climb branch, continued into descent):  T = 2 rho A v (v - V_c),
  i.e. v_i = -V_c / 2 + sqrt((V_c / 2)^2 + T / (2 rho A)).

Equating the two gives a quadratic in v, ``2 v^2 + (sigma a U / 4 - 2 V_c) v
- sigma a theta_75 U^2 / 6 = 0``, whose roots have a non-positive product, so the non-negative
root is unique, smooth in (U, V_c) and the exact joint solution: no iteration is needed
(cheaper and more accurate than the fixed-point/Newton loop one would need with the
forward-flight inflow sqrt(mu^2 + lambda^2), which is not modelled here; edgewise flow enters
the vehicle model through the separate H-force).

Descent / vortex-ring state: the momentum relation used for V_c < 0 is the continuation of the
climb branch (the "normal working state" formula). It stays smooth and finite for any V_c and
keeps v > 0 (flow down through the disk), so the windmill-brake state is never entered. Against
the measured induced velocities in axial descent (Leishman Fig. 2.23; its empirical quartic
fit) it under-predicts v_i by roughly 10-20 % for -1 < V_c / v_h < -0.3 and is invalid below
V_c ~ -1.5 v_h; the simulator's envelope (vertical speeds < 10 ft/s plus gusts/turbulence of a
few ft/s against v_h ~ 44 ft/s) stays above about -0.5 v_h. Documented, not corrected.

Torque: Q = T v / Omega + rho A sigma C_d0 U^2 R / 8 (induced + profile power over Omega).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class RotorBlades:
    """Blade constants of one rotor/propeller.

    Attributes:
        radius: R (ft).
        solidity: sigma = N_b c / (pi R) (-).
        lift_slope: a, blade section lift-curve slope (1/rad).
        theta_75: blade pitch at 0.75 R (rad), fixed pitch.
        cd0: blade section profile drag coefficient (-).
    """

    radius: float
    solidity: float
    lift_slope: float
    theta_75: float
    cd0: float = 0.01

    @property
    def area(self) -> float:
        """Disk area pi R^2 (ft^2)."""
        return np.pi * self.radius ** 2

    @cached_property
    def inflow_coefficients(self) -> tuple[float, float]:
        """(sigma a R / 4, 4 sigma a theta_75 R^2 / 3) for ``inflow_velocity`` (per rad/s)."""
        sa = self.solidity * self.lift_slope
        return 0.25 * sa * self.radius, 4.0 * sa * self.theta_75 * self.radius ** 2 / 3.0

    @cached_property
    def load_coefficients(self) -> tuple[float, float, float]:
        """(kappa1, kappa2, kappa3) of ``thrust_torque_per_density`` (ft^4, ft^3, ft^5)."""
        sa, r, a = self.solidity * self.lift_slope, self.radius, self.area
        return (a * 0.5 * sa * self.theta_75 * r * r / 3.0, a * 0.25 * sa * r,
                a * self.solidity * self.cd0 * r ** 3 / 8.0)

    @classmethod
    def sized_for(cls, radius: float, solidity: float, lift_slope: float, thrust: float,
                  omega: float, rho: float, cd0: float = 0.01) -> "RotorBlades":
        """Blades whose static (V_c = 0) thrust at speed ``omega`` (rad/s) and density ``rho``
        (slug/ft^3) is ``thrust`` (lbf): theta_75 = 3 (2 C_T / (sigma a) + lambda_h / 2),
        lambda_h = sqrt(C_T / 2) (hover momentum + blade element)."""
        c_t = thrust / (rho * np.pi * radius ** 2 * (omega * radius) ** 2)
        theta = 3.0 * (2.0 * c_t / (solidity * lift_slope) + 0.5 * np.sqrt(0.5 * c_t))
        return cls(radius, solidity, lift_slope, float(theta), cd0)


def inflow_velocity(blades: RotorBlades, omega, v_climb):
    """Total inflow velocity v = V_c + v_i through the disk (ft/s), the joint BEMT/momentum root.

    Args:
        blades: blade constants.
        omega: rotor speed Omega (rad/s), >= 0.
        v_climb: axial climb velocity V_c (ft/s), see the module doc for the sign.
    """
    beta1, beta8 = blades.inflow_coefficients
    b = beta1 * omega - 2.0 * v_climb
    # Non-negative root of 2 v^2 + b v - c = 0 (c = sigma a theta U^2 / 6 = beta8 Omega^2 / 8).
    # Where b >> sqrt(8 c) (a slow rotor in a fast descent) the difference cancels, but its
    # absolute error, ~1e-16 |b|, is irrelevant here. A stopped rotor gets v = max(V_c, 0).
    return 0.25 * (np.sqrt(b * b + beta8 * (omega * omega)) - b)


def thrust_torque_per_density(blades: RotorBlades, omega, v_climb):
    """Thrust / rho (lbf per slug/ft^3) and torque / rho at speed ``omega`` (rad/s) and axial
    climb velocity ``v_climb`` (ft/s); returns (T / rho, Q / rho, v). Both are proportional to
    rho at given (Omega, V_c) (v does not depend on rho), so a caller can sum over rotors first
    and scale by each run's density once.

    T = rho Omega (kappa1 Omega - kappa2 v), kappa1 = A (sigma a / 2) theta_75 R^2 / 3,
    kappa2 = A (sigma a / 4) R; Q = T v / Omega + rho kappa3 Omega^2, kappa3 = A sigma C_d0 R^3
    / 8 (so a stopped rotor has zero torque).
    """
    k1, k2, k3 = blades.load_coefficients
    v = inflow_velocity(blades, omega, v_climb)
    g = k1 * omega - k2 * v
    return omega * g, v * g + k3 * (omega * omega), v


def thrust_torque(blades: RotorBlades, rho, omega, v_climb):
    """Thrust T (lbf) and shaft torque Q (ft lbf) at speed ``omega`` (rad/s), axial climb
    velocity ``v_climb`` (ft/s) and density ``rho`` (slug/ft^3). Returns (T, Q, v)."""
    t, q, v = thrust_torque_per_density(blades, omega, v_climb)
    return rho * t, rho * q, v


def omega_for_thrust(blades: RotorBlades, rho, thrust, v_climb):
    """Rotor speed Omega (rad/s) that gives ``thrust`` >= 0 (lbf) at climb velocity ``v_climb``
    (ft/s), density ``rho``: the exact inverse of ``thrust_torque`` (closed form).

    Momentum gives v for the wanted T, v = V_c / 2 + sqrt((V_c / 2)^2 + T / (2 rho A)); the blade
    element relation is then a quadratic in U = Omega R, (theta/3) U^2 - (v/2) U - K = 0 with
    K = T / (rho A sigma a / 2) >= 0, of which the non-negative root is taken.
    """
    t = np.maximum(thrust, 0.0)
    k = rho * blades.area
    half_vc = 0.5 * v_climb
    v = half_vc + np.sqrt(half_vc * half_vc + t / (2.0 * k))
    kk = t / (k * 0.5 * blades.solidity * blades.lift_slope)
    th3 = blades.theta_75 / 3.0
    u = (0.5 * v + np.sqrt(0.25 * v * v + 4.0 * th3 * kk)) / (2.0 * th3)
    return u / blades.radius
