"""Lift-rotor and pusher thrust with axial inflow (uam_pinn.sim.rotor, sim.vehicle).

Expected values come from the stated parameters and textbook momentum/blade-element formulas
written out here (Leishman, Principles of Helicopter Aerodynamics, ch. 2-3), not from the code:
- hover: 8 rotors at GUAM's 905 rpm trim carry m g = 181.789 x 32.174 lbf at sea level;
- climb inflow lowers thrust monotonically; an up-gust raises it;
- vertical gust: the linearised BEMT/momentum sensitivity at hover,
  dC_T/dlambda_c = -(sigma a / 8) / (1 + sigma a / (16 lambda_h)), lambda_h = sqrt(C_T / 2),
  gives dT/dV_c = rho A Omega R dC_T/dlambda_c per rotor;
- pusher: thrust falls with advance ratio and vanishes at lambda_c = 2 theta_75 / 3 (where
  lambda_i = 0 satisfies both relations).
Units: ft, slug, lbf, s, rad; body z down.
"""

from __future__ import annotations

import numpy as np
import pytest

from uam_pinn.sim.rotor import omega_for_thrust, thrust_torque
from uam_pinn.sim.vehicle import Effectors, LiftCruiseVehicle, forces_moments

RHO0 = 0.0023769  # slug/ft^3, ISA sea level
M, G = 181.789, 32.174
OMEGA_TRIM = 905.0 * 2.0 * np.pi / 60.0
VEH = LiftCruiseVehicle()


def _hover_fm(wind_body_w: float, omega: float = OMEGA_TRIM) -> np.ndarray:
    """Forces/moments of the vehicle at rest at sea level, rotors at ``omega``."""
    state = np.zeros((1, 12))
    wind = np.array([[0.0, 0.0, wind_body_w]])
    eff = Effectors(np.full((1, 8), omega), np.zeros(1), np.zeros((1, 3)))
    return forces_moments(VEH, state, wind, eff)[0][0]


def test_static_hover_thrust_is_weight_share_at_trim_rpm() -> None:
    t, q, _ = thrust_torque(VEH.rotor_blades, RHO0, OMEGA_TRIM, 0.0)
    assert t == pytest.approx(M * G / 8.0, rel=1e-6)
    # Torque/thrust of a hovering rotor: R (lambda_h + sigma Cd0 / (8 C_T)), ~0.5 ft here.
    ct = M * G / 8.0 / (RHO0 * np.pi * 25.0 * (OMEGA_TRIM * 5.0) ** 2)
    ratio = 5.0 * (np.sqrt(ct / 2) + VEH.rotor_solidity * VEH.rotor_cd0 / (8 * ct))
    assert q / t == pytest.approx(ratio, rel=1e-6)
    fm = _hover_fm(0.0)
    assert -fm[2] == pytest.approx(M * G, rel=1e-6)
    np.testing.assert_allclose(fm[[0, 1, 3, 4, 5]], 0.0, atol=1e-6)  # symmetric, spins cancel


def test_thrust_falls_monotonically_with_climb_inflow() -> None:
    vc = np.linspace(-20.0, 60.0, 401)
    t, _, v = thrust_torque(VEH.rotor_blades, RHO0, OMEGA_TRIM, vc)
    assert np.all(np.diff(t) < 0.0)
    assert np.all(v > 0.0)
    # Induced velocity v_i = v - V_c obeys momentum theory T = 2 rho A v v_i on the result.
    np.testing.assert_allclose(t, 2 * RHO0 * np.pi * 25.0 * v * (v - vc), rtol=1e-10)


def test_vertical_gust_step_thrust_change_matches_linearised_bemt() -> None:
    sa = VEH.rotor_solidity * VEH.rotor_lift_slope
    tip = OMEGA_TRIM * 5.0
    area = np.pi * 25.0
    ct = M * G / 8.0 / (RHO0 * area * tip ** 2)
    lam_h = np.sqrt(ct / 2.0)
    dct_dlc = -(sa / 8.0) / (1.0 + sa / (16.0 * lam_h))
    dT_dVc = RHO0 * area * tip * dct_dlc  # lbf per ft/s, one rotor (~ -6 lbf/(ft/s))
    z0 = _hover_fm(0.0)[2]
    for gust_up in (-0.5, 0.5):  # ft/s; air moving up = body wind w = -gust_up
        dz = _hover_fm(-gust_up)[2] - z0
        # Up-gust: rotor descends relative to the air, V_c = -gust_up, thrust grows, Z falls.
        expected = -8.0 * dT_dVc * (-gust_up)
        assert np.sign(dz) == np.sign(expected) == (-1.0 if gust_up > 0 else 1.0)
        assert dz == pytest.approx(expected, rel=0.02)


def test_pitch_rate_gives_differential_inflow() -> None:
    """Nose-up rate q: front rotors (x > 0) move up through the air -> less thrust -> a
    nose-down (negative) pitch moment, i.e. damping."""
    state = np.zeros((1, 12))
    state[0, 7] = 0.1
    eff = Effectors(np.full((1, 8), OMEGA_TRIM), np.zeros(1), np.zeros((1, 3)))
    fm_q = forces_moments(VEH, state, np.zeros((1, 3)), eff)[0][0]
    fm_0 = _hover_fm(0.0)
    assert fm_q[4] - fm_0[4] < -VEH.rotor_damping * OMEGA_TRIM * 0.1  # beyond the lumped damping


def test_omega_for_thrust_inverts_thrust() -> None:
    vc = np.array([-15.0, -3.0, 0.0, 4.0, 20.0])
    thrust = np.array([200.0, 731.0, 900.0, 1500.0, 400.0])
    omega = omega_for_thrust(VEH.rotor_blades, RHO0, thrust, vc)
    np.testing.assert_allclose(thrust_torque(VEH.rotor_blades, RHO0, omega, vc)[0], thrust,
                               rtol=1e-10)


def test_pusher_thrust_falls_with_advance_ratio() -> None:
    omega = 2000.0 * 2.0 * np.pi / 60.0
    tip = omega * 4.5
    u = np.linspace(0.0, 400.0, 201)  # ft/s body-x airspeed
    t = thrust_torque(VEH.pusher_blades, RHO0, omega, u)[0]
    assert t[0] == pytest.approx(3000.0, rel=1e-6)  # stated static thrust at max rpm
    assert np.all(np.diff(t) < 0.0)
    lam0 = 2.0 * VEH.pusher_blades.theta_75 / 3.0
    assert thrust_torque(VEH.pusher_blades, RHO0, omega, lam0 * tip)[0] == pytest.approx(
        0.0, abs=1e-6)
    # The same curve against advance ratio at another rpm: T / (rho A (Omega R)^2) = C_T(J).
    omega2 = 0.7 * omega
    t2 = thrust_torque(VEH.pusher_blades, RHO0, omega2, u * 0.7)[0]
    np.testing.assert_allclose(t2, t * 0.49, rtol=1e-9, atol=1e-9)
    # Cruise: still more thrust than the ~800 lbf cruise drag at 120 kt (202.5 ft/s).
    assert thrust_torque(VEH.pusher_blades, RHO0, omega, 202.5)[0] > 1000.0
