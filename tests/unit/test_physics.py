"""Tests for uam_pinn.physics (6-DOF equations of motion, frames, atmosphere).

Every expected value comes from an analytic solution, a conservation law or an independent
formula written out here (textbook scalar Euler equations, Stevens & Lewis coefficients,
elementary rotations, the ISA definition, standard-atmosphere table values). Integration uses
the fixed-step RK4 below, not any integrator of the package.

Units: ft, slug, lbf, s, rad. NED inertial frame, body x forward / y right / z down.
State order: x y z u v w p q r phi theta psi.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from uam_pinn.physics.atmosphere import density
from uam_pinn.physics.eom import (
    RigidBody,
    angular_momentum_body,
    rotational_dynamics,
    rotational_energy,
    state_derivative,
    translational_dynamics,
)
from uam_pinn.physics.frames import (
    body_rates_from_euler_rates,
    body_to_ned,
    dcm_body_to_ned,
    euler_rates,
    ned_to_body,
)

# GUAM Lift+Cruise mass properties, written out here (not imported from the package).
MASS = 181.789  # slug
IXX, IYY, IZZ = 13051.7, 16660.8, 24735.1  # slug ft^2
G = 32.174  # ft/s^2
#: Hypothetical product of inertia used for the Ixz != 0 cases (Ixx*Izz >> Ixz^2, so PD).
IXZ = 1500.0

BODY = RigidBody.from_principal(MASS, IXX, IYY, IZZ)
BODY_XZ = RigidBody.from_principal(MASS, IXX, IYY, IZZ, IXZ)

# Indices into the state vector.
X, Y, Z, U, V, W, P, Q, R, PHI, THETA, PSI = range(12)

HYP = settings(max_examples=200, deadline=None, database=None)


# --------------------------------------------------------------------------------------------
# helpers (independent of the package)
# --------------------------------------------------------------------------------------------

def inertia_matrix(ixx: float, iyy: float, izz: float, ixz: float = 0.0) -> np.ndarray:
    """Inertia tensor with Ixz = int(x z dm) entering off the diagonal as -Ixz."""
    return np.array([[ixx, 0.0, -ixz], [0.0, iyy, 0.0], [-ixz, 0.0, izz]])


def rk4(f, y0: np.ndarray, dt: float, n_steps: int, record_every: int = 1) -> np.ndarray:
    """Classic fixed-step RK4; returns the trajectory sampled every ``record_every`` steps
    (including the initial state), shape (n_samples, *y0.shape)."""
    y = np.array(y0, dtype=float)
    out = [y.copy()]
    for k in range(1, n_steps + 1):
        k1 = f(y)
        k2 = f(y + 0.5 * dt * k1)
        k3 = f(y + 0.5 * dt * k2)
        k4 = f(y + dt * k3)
        y = y + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if k % record_every == 0:
            out.append(y.copy())
    return np.stack(out)


def rot_x(a: float) -> np.ndarray:
    """Frame rotation about x by angle a (passive, child-to-parent written as its transpose)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def dcm_reference(phi: float, theta: float, psi: float) -> np.ndarray:
    """C_b->n for the 3-2-1 sequence built from elementary rotations: C_n->b = R1 R2 R3."""
    return (rot_x(phi) @ rot_y(theta) @ rot_z(psi)).T


def dcm_np(phi, theta, psi) -> np.ndarray:
    """The package's DCM as an (..., 3, 3) numpy array."""
    c = dcm_body_to_ned(np.asarray(phi, float), np.asarray(theta, float), np.asarray(psi, float))
    return np.moveaxis(np.array([[np.asarray(e) for e in row] for row in c]), (0, 1), (-2, -1))


def skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def make_state(pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0),
               euler=(0.0, 0.0, 0.0)) -> np.ndarray:
    return np.array([*pos, *vel, *rates, *euler], dtype=float)


def attitude_with_h_down(h_body: np.ndarray, psi: float) -> tuple[float, float, float]:
    """Euler angles with C_b->n @ h_body pointing NED down, i.e. C_n->b e_z = h/|h|, where
    C_n->b e_z = (-sin theta, sin phi cos theta, cos phi cos theta); psi is free."""
    hn = h_body / np.linalg.norm(h_body)
    return math.atan2(hn[1], hn[2]), -math.asin(hn[0]), psi


# --------------------------------------------------------------------------------------------
# 1. free fall
# --------------------------------------------------------------------------------------------

def test_free_fall_level_w_dot_is_g_and_position_is_parabola() -> None:
    z0 = -1000.0
    s0 = make_state(pos=(0.0, 0.0, z0))
    zero_fm = np.zeros(6)

    d = state_derivative(s0, zero_fm, BODY)
    np.testing.assert_allclose(d[W], G, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.delete(d, W), 0.0, atol=1e-12)

    dt, n = 0.01, 500  # 5 s
    traj = rk4(lambda s: state_derivative(s, zero_fm, BODY), s0, dt, n)
    t = dt * np.arange(n + 1)
    # RK4 is exact for the polynomial solution (w linear, z quadratic in t), so only round-off
    # (~500 steps * 1e-13 ft) remains: 1e-8 ft is a comfortable bound.
    np.testing.assert_allclose(traj[:, Z], z0 + 0.5 * G * t**2, rtol=0, atol=1e-8)
    np.testing.assert_allclose(traj[:, W], G * t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(traj[:, [X, Y, U, V, P, Q, R, PHI, THETA, PSI]], 0.0, atol=1e-12)
    assert traj[-1, Z] - z0 == pytest.approx(0.5 * G * 25.0, rel=1e-12)  # 402.175 ft fallen


@pytest.mark.parametrize("phi,theta,psi", [(0.0, 0.3, 0.0), (0.0, -0.7, 1.2),
                                           (0.4, 0.25, -2.0), (-1.1, 1.0, 3.0)])
def test_free_fall_attitude_gravity_components(phi: float, theta: float, psi: float) -> None:
    s0 = make_state(pos=(10.0, -5.0, -300.0), euler=(phi, theta, psi))
    d = state_derivative(s0, np.zeros(6), BODY)
    expected_body = np.array([-G * math.sin(theta),
                              G * math.sin(phi) * math.cos(theta),
                              G * math.cos(phi) * math.cos(theta)])
    np.testing.assert_allclose(d[U:W + 1], expected_body, rtol=0, atol=1e-12)
    # gravity seen in body axes is C_n->b (0, 0, g) (independent DCM)
    np.testing.assert_allclose(d[U:W + 1], dcm_reference(phi, theta, psi).T @ [0, 0, G],
                               atol=1e-12)
    # zero rates: C constant, so the NED acceleration is C v_dot = (0, 0, g)
    np.testing.assert_allclose(dcm_reference(phi, theta, psi) @ d[U:W + 1], [0.0, 0.0, G],
                               atol=1e-12)
    np.testing.assert_allclose(d[PHI:], 0.0, atol=1e-15)
    np.testing.assert_allclose(d[P:R + 1], 0.0, atol=1e-15)

    # integrated: the NED position still follows the vertical parabola, attitude stays put
    dt, n = 0.01, 500
    traj = rk4(lambda s: state_derivative(s, np.zeros(6), BODY), s0, dt, n)
    t = dt * np.arange(n + 1)
    np.testing.assert_allclose(traj[:, X], 10.0, atol=1e-8)
    np.testing.assert_allclose(traj[:, Y], -5.0, atol=1e-8)
    np.testing.assert_allclose(traj[:, Z], -300.0 + 0.5 * G * t**2, atol=1e-8)
    np.testing.assert_allclose(traj[:, PHI:], np.broadcast_to([phi, theta, psi], (n + 1, 3)),
                               atol=1e-14)


def test_ned_acceleration_of_tumbling_body_is_gravity_plus_force() -> None:
    """Transport terms: d/dt(C v) = C (omega x v + v_dot) must be (0,0,g) + C F/m for ANY
    state (velocities, rates, attitude) -- checks the r v - q w ... terms of Eqs. 1-3."""
    rng = np.random.default_rng(1)
    for _ in range(50):
        vel = rng.uniform(-150, 150, 3)
        w = rng.uniform(-1.5, 1.5, 3)
        phi, psi = rng.uniform(-math.pi, math.pi, 2)
        theta = rng.uniform(-1.4, 1.4)
        forces = rng.uniform(-5000, 5000, 3)
        s = make_state(pos=rng.uniform(-1e3, 1e3, 3), vel=vel, rates=w, euler=(phi, theta, psi))
        v_dot = translational_dynamics(s, forces, BODY)
        c = dcm_reference(phi, theta, psi)
        a_ned = c @ (np.cross(w, vel) + v_dot)
        np.testing.assert_allclose(a_ned, np.array([0, 0, G]) + c @ forces / MASS,
                                   rtol=0, atol=1e-10)


def test_tumbling_free_fall_cg_follows_ballistic_parabola() -> None:
    """Zero forces and moments but rotating and moving: the CG path in NED is
    p0 + V0 t + 0.5 g t^2 e_z whatever the body does (integrates all 12 states together)."""
    vel = np.array([80.0, -10.0, 5.0])
    rates = np.array([0.2, -0.3, 0.5])
    euler = (0.1, 0.2, 0.3)
    s0 = make_state(pos=(0.0, 0.0, -2000.0), vel=vel, rates=rates, euler=euler)
    v0_ned = dcm_reference(*euler) @ vel
    dt, n = 0.005, 1000  # 5 s
    traj = rk4(lambda s: state_derivative(s, np.zeros(6), BODY), s0, dt, n)
    assert np.max(np.abs(traj[:, THETA])) < 1.3  # precondition: away from gimbal lock
    t = dt * np.arange(n + 1)[:, None]
    expected = s0[:3] + v0_ned * t + 0.5 * np.array([0.0, 0.0, G]) * t**2
    # The exact position is a parabola but the integrated body states are not polynomial:
    # RK4 global error ~ C (omega dt)^4 * |V| t ~ 1e-9 ft here; allow 1e-6 ft (0.3 micrometre).
    np.testing.assert_allclose(traj[:, :3], expected, rtol=0, atol=1e-6)
    # the body did rotate (so this is not the trivial case)
    assert np.ptp(traj[:, PSI]) > 1.0


# --------------------------------------------------------------------------------------------
# 2. constant force
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("psi", [0.0, 0.6, -2.5])
def test_constant_body_force_gives_uniform_acceleration(psi: float) -> None:
    a = 3.5  # ft/s^2
    fm = np.array([MASS * a, 0.0, -MASS * G, 0.0, 0.0, 0.0])  # thrust + lift balancing weight
    s0 = make_state(pos=(100.0, 200.0, -500.0), euler=(0.0, 0.0, psi))
    d = state_derivative(s0, fm, BODY)
    np.testing.assert_allclose(d[U:W + 1], [a, 0.0, 0.0], atol=1e-12)

    dt, n = 0.01, 1000  # 10 s
    traj = rk4(lambda s: state_derivative(s, fm, BODY), s0, dt, n)
    t = dt * np.arange(n + 1)
    along = 0.5 * a * t**2
    # polynomial solution -> RK4 exact up to round-off (positions ~ 1e2 ft: atol 1e-8 ft)
    np.testing.assert_allclose(traj[:, X], 100.0 + along * math.cos(psi), atol=1e-8)
    np.testing.assert_allclose(traj[:, Y], 200.0 + along * math.sin(psi), atol=1e-8)
    np.testing.assert_allclose(traj[:, Z], -500.0, atol=1e-9)
    np.testing.assert_allclose(traj[:, U], a * t, atol=1e-10)
    np.testing.assert_allclose(traj[:, [V, W, P, Q, R, PHI, THETA]], 0.0, atol=1e-12)
    np.testing.assert_allclose(traj[:, PSI], psi, atol=1e-14)


# --------------------------------------------------------------------------------------------
# 3. torque-free rigid body
# --------------------------------------------------------------------------------------------

def _torque_free(body: RigidBody):
    zero = np.zeros(6)
    return lambda s: state_derivative(s, np.broadcast_to(zero, s.shape[:-1] + (6,)), body)


def _random_rates(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random body-rate vectors, |omega| in [0.2, 1] rad/s, random directions."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * rng.uniform(0.2, 1.0, (n, 1))


@pytest.mark.parametrize("body,ixz", [(BODY, 0.0), (BODY_XZ, IXZ)], ids=["diag", "ixz"])
def test_torque_free_energy_and_momentum_magnitude_conserved(body: RigidBody, ixz: float) -> None:
    rng = np.random.default_rng(7)
    n_ic = 16
    states = np.zeros((n_ic, 12))
    states[:, P:R + 1] = _random_rates(rng, n_ic)
    states[:, PHI:] = rng.uniform(-0.5, 0.5, (n_ic, 3))
    traj = rk4(_torque_free(body), states, 0.005, 4000, record_every=20)  # 20 s

    inertia = inertia_matrix(IXX, IYY, IZZ, ixz)
    w = traj[..., P:R + 1]
    h = w @ inertia.T
    energy = 0.5 * np.einsum("...i,...i->...", w, h)
    hmag = np.linalg.norm(h, axis=-1)
    # The package's own helpers agree with the independent formulas ...
    np.testing.assert_allclose(rotational_energy(traj, body), energy, rtol=1e-13)
    np.testing.assert_allclose(angular_momentum_body(traj, body), h, rtol=1e-13, atol=1e-9)
    # ... and both invariants stay constant. RK4 local error ~ (|omega| dt)^5 ~ 1e-13 per step,
    # 4000 steps -> <~ 1e-9 relative drift; 1e-8 leaves an order of magnitude margin.
    np.testing.assert_allclose(energy, np.broadcast_to(energy[0], energy.shape), rtol=1e-8)
    np.testing.assert_allclose(hmag, np.broadcast_to(hmag[0], hmag.shape), rtol=1e-8)
    # not trivially constant: the body rates themselves change substantially
    assert np.max(np.ptp(w, axis=0)) > 0.1


@pytest.mark.parametrize("body,ixz", [(BODY, 0.0), (BODY_XZ, IXZ)], ids=["diag", "ixz"])
def test_torque_free_angular_momentum_vector_constant_in_ned(body: RigidBody, ixz: float) -> None:
    """C_b->n I omega is constant: checks rotational dynamics AND Euler kinematics together."""
    rng = np.random.default_rng(11)
    inertia = inertia_matrix(IXX, IYY, IZZ, ixz)
    n_ic = 8
    states = np.zeros((n_ic, 12))
    for i in range(n_ic):
        # tumbling (all three rates comparable) but on a polhode around the max-inertia axis,
        # with H pointing down in NED: then sin(theta) = -H_x/|H| stays well below 1
        w0 = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(0.5, 0.8)])
        h0 = inertia @ w0
        phi, theta, psi = attitude_with_h_down(h0, rng.uniform(-math.pi, math.pi))
        states[i, P:R + 1] = w0
        states[i, PHI:] = (phi, theta, psi)
    traj = rk4(_torque_free(body), states, 0.005, 4000, record_every=20)  # 20 s
    assert np.max(np.abs(traj[..., THETA])) < math.radians(70)  # precondition: no gimbal lock

    c = dcm_np(traj[..., PHI], traj[..., THETA], traj[..., PSI])
    h_body = traj[..., P:R + 1] @ inertia.T
    h_ned = np.einsum("...ij,...j->...i", c, h_body)
    h0_ned = h_ned[0]
    np.testing.assert_allclose(h0_ned[:, :2], 0.0, atol=1e-9 * np.abs(h0_ned).max())
    err = np.linalg.norm(h_ned - h0_ned, axis=-1) / np.linalg.norm(h0_ned, axis=-1)
    # RK4 global error of the 12-state integration ~ (|omega| dt)^4 * |omega| t ~ 1e-10 worst
    # case here (observed ~1e-13); 1e-9 relative. Any wrong term in Euler's equation or in the
    # Euler kinematics makes this O(1e-2..1).
    assert err.max() < 1e-9, err.max()
    # the attitude really moved (H_ned constancy is non-trivial)
    assert np.max(np.ptp(traj[..., PSI], axis=0)) > 2.0
    assert np.max(np.ptp(traj[..., PHI], axis=0)) > 0.2


def _polhode_bound_p_q(w0: np.ndarray) -> tuple[float, float]:
    """Exact bounds on |p|, |q| for torque-free motion near the z (max inertia) axis.

    With Hi = Ii wi: 2 T Izz - H^2 = Hx^2 (Izz/Ixx - 1) + Hy^2 (Izz/Iyy - 1) is conserved and
    both coefficients are positive, so each term is bounded by the initial value.
    """
    hx, hy = IXX * w0[0], IYY * w0[1]
    c = hx**2 * (IZZ / IXX - 1) + hy**2 * (IZZ / IYY - 1)
    return math.sqrt(c / (IZZ / IXX - 1)) / IXX, math.sqrt(c / (IZZ / IYY - 1)) / IYY


def test_rotation_about_max_inertia_axis_is_stable_and_intermediate_is_not() -> None:
    eps, spin = 1e-3, 1.0
    s = np.zeros((2, 12))
    s[0, P:R + 1] = (eps, eps, spin)  # around z: max inertia, stable
    s[1, P:R + 1] = (eps, spin, eps)  # around y: intermediate inertia, unstable
    traj = rk4(_torque_free(BODY), s, 0.005, 4000, record_every=10)  # 20 s
    w_z, w_y = traj[:, 0, P:R + 1], traj[:, 1, P:R + 1]

    pmax, qmax = _polhode_bound_p_q(s[0, P:R + 1])
    assert pmax < 3 * eps and qmax < 3 * eps  # the analytic bound itself is small
    assert np.abs(w_z[:, 0]).max() <= pmax * (1 + 1e-6)
    assert np.abs(w_z[:, 1]).max() <= qmax * (1 + 1e-6)
    assert np.abs(w_z[:, 2] - spin).max() < 1e-5
    # intermediate axis: linear growth rate sqrt((Iyy-Ixx)(Izz-Iyy)/(Ixx Izz)) * spin = 0.30/s,
    # e^(0.30*20) ~ 400 -> the perturbation grows to O(0.1..1) rad/s (Dzhanibekov effect).
    lam = spin * math.sqrt((IYY - IXX) * (IZZ - IYY) / (IXX * IZZ))
    assert lam * 20 > 5
    assert np.abs(w_y[:, [0, 2]]).max() > 100 * eps


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("body,ixz", [(BODY, 0.0), (BODY_XZ, IXZ)], ids=["diag", "ixz"])
def test_steady_spin_about_principal_axis_has_zero_omega_dot(body, ixz, axis) -> None:
    inertia = inertia_matrix(IXX, IYY, IZZ, ixz)
    _, vecs = np.linalg.eigh(inertia)
    for spin in (0.3, -2.0):
        s = make_state(rates=spin * vecs[:, axis], euler=(0.2, -0.1, 0.5))
        wd = rotational_dynamics(s, np.zeros(3), body)
        np.testing.assert_allclose(wd, 0.0, atol=1e-14)


def test_spin_about_body_z_with_ixz_is_not_steady() -> None:
    """Body z is not principal when Ixz != 0: q_dot = Ixz r^2 / Iyy (from the scalar form)."""
    r = 0.8
    wd = rotational_dynamics(make_state(rates=(0.0, 0.0, r)), np.zeros(3), BODY_XZ)
    np.testing.assert_allclose(wd, [0.0, IXZ * r**2 / IYY, 0.0], rtol=1e-12, atol=1e-15)


# --------------------------------------------------------------------------------------------
# 4. Euler's equation vs independent forms
# --------------------------------------------------------------------------------------------

def test_euler_equation_diagonal_matches_textbook_scalar_form() -> None:
    rng = np.random.default_rng(3)
    n = 200
    s = np.zeros((n, 12))
    s[:, P:R + 1] = rng.uniform(-2, 2, (n, 3))
    s[:, PHI:] = rng.uniform(-1, 1, (n, 3))
    mom = rng.uniform(-2e4, 2e4, (n, 3))
    p, q, r = s[:, P], s[:, Q], s[:, R]
    lm, mm, nm = mom.T
    expected = np.stack([((IYY - IZZ) * q * r + lm) / IXX,
                         ((IZZ - IXX) * p * r + mm) / IYY,
                         ((IXX - IYY) * p * q + nm) / IZZ], axis=-1)
    np.testing.assert_allclose(rotational_dynamics(s, mom, BODY), expected, rtol=1e-12,
                               atol=1e-14)


@pytest.mark.parametrize("ixz", [IXZ, -IXZ, 4000.0])
def test_euler_equation_with_ixz_matches_linalg_and_stevens_lewis(ixz: float) -> None:
    body = RigidBody.from_principal(MASS, IXX, IYY, IZZ, ixz)
    inertia = inertia_matrix(IXX, IYY, IZZ, ixz)
    rng = np.random.default_rng(5)
    n = 100
    s = np.zeros((n, 12))
    s[:, P:R + 1] = rng.uniform(-2, 2, (n, 3))
    mom = rng.uniform(-2e4, 2e4, (n, 3))
    got = rotational_dynamics(s, mom, body)

    w = s[:, P:R + 1]
    ref = np.stack([np.linalg.solve(inertia, mom[i] - np.cross(w[i], inertia @ w[i]))
                    for i in range(n)])
    np.testing.assert_allclose(got, ref, rtol=1e-11, atol=1e-13)

    # Stevens & Lewis, Aircraft Control and Simulation, Table 2.5-1 (Jxz = int(x z dm))
    jx, jy, jz, jxz = IXX, IYY, IZZ, ixz
    gam = jx * jz - jxz**2
    c1 = ((jy - jz) * jz - jxz**2) / gam
    c2 = ((jx - jy + jz) * jxz) / gam
    c3, c4 = jz / gam, jxz / gam
    c5, c6, c7 = (jz - jx) / jy, jxz / jy, 1 / jy
    c8, c9 = (jx * (jx - jy) + jxz**2) / gam, jx / gam
    p, q, r = w.T
    lm, mm, nm = mom.T
    sl = np.stack([(c1 * r + c2 * p) * q + c3 * lm + c4 * nm,
                   c5 * p * r - c6 * (p**2 - r**2) + c7 * mm,
                   (c8 * p - c2 * r) * q + c4 * lm + c9 * nm], axis=-1)
    np.testing.assert_allclose(got, sl, rtol=1e-10, atol=1e-12)


def test_rigid_body_inverse_and_helpers() -> None:
    inertia = inertia_matrix(IXX, IYY, IZZ, IXZ)
    np.testing.assert_allclose(np.array(BODY_XZ.inertia), inertia, rtol=0, atol=0)
    np.testing.assert_allclose(np.array(BODY_XZ.inertia_inv) @ inertia, np.eye(3), atol=1e-14)
    assert BODY.g == G and BODY.mass == MASS
    w = np.array([0.3, -0.2, 0.9])
    s = make_state(rates=w)
    np.testing.assert_allclose(angular_momentum_body(s, BODY_XZ), inertia @ w, rtol=1e-14)
    assert float(rotational_energy(s, BODY_XZ)) == pytest.approx(0.5 * w @ inertia @ w, rel=1e-14)


# --------------------------------------------------------------------------------------------
# 5. frames
# --------------------------------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False)
angle = st.floats(-4 * math.pi, 4 * math.pi)
theta_ok = st.floats(-math.radians(80), math.radians(80))
rate = st.floats(-5.0, 5.0)
vec = st.tuples(*(st.floats(-1e4, 1e4),) * 3)


@HYP
@given(finite, finite, finite)
def test_dcm_finite_and_orthonormal_for_any_finite_angles(phi, theta, psi) -> None:
    c = dcm_np(phi, theta, psi)
    assert np.all(np.isfinite(c))
    np.testing.assert_allclose(c @ c.T, np.eye(3), rtol=0, atol=1e-12)
    assert np.linalg.det(c) == pytest.approx(1.0, abs=1e-12)


@HYP
@given(angle, angle, angle)
def test_dcm_matches_elementary_rotations(phi, theta, psi) -> None:
    np.testing.assert_allclose(dcm_np(phi, theta, psi), dcm_reference(phi, theta, psi),
                               rtol=0, atol=1e-14)


@HYP
@given(vec, angle, angle, angle)
def test_ned_to_body_inverts_body_to_ned(v, phi, theta, psi) -> None:
    vb = np.array(v)
    vn = body_to_ned(vb, phi, theta, psi)
    np.testing.assert_allclose(vn, dcm_reference(phi, theta, psi) @ vb, rtol=0, atol=1e-10)
    assert np.linalg.norm(vn) == pytest.approx(np.linalg.norm(vb), rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(ned_to_body(vn, phi, theta, psi), vb, rtol=0, atol=1e-10)
    np.testing.assert_allclose(body_to_ned(ned_to_body(vb, phi, theta, psi), phi, theta, psi),
                               vb, rtol=0, atol=1e-10)


def test_known_rotations() -> None:
    ex, ey = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    # heading 90 deg: nose points East
    np.testing.assert_allclose(body_to_ned(ex, 0.0, 0.0, math.pi / 2), [0, 1, 0], atol=1e-15)
    # heading 180 deg: nose South, right wing West
    np.testing.assert_allclose(body_to_ned(ex, 0.0, 0.0, math.pi), [-1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(body_to_ned(ey, 0.0, 0.0, math.pi), [0, -1, 0], atol=1e-15)
    # nose up 90 deg - eps: body x points up (-z NED), x component ~ eps
    eps = 1e-6
    np.testing.assert_allclose(body_to_ned(ex, 0.0, math.pi / 2 - eps, 0.0), [eps, 0, -1],
                               atol=1e-12)
    # right roll 90 deg: right wing points down
    np.testing.assert_allclose(body_to_ned(ey, math.pi / 2, 0.0, 0.0), [0, 0, 1], atol=1e-15)
    # level: gravity along body z
    np.testing.assert_allclose(ned_to_body(np.array([0, 0, G]), 0.0, 0.0, 0.7), [0, 0, G],
                               atol=1e-12)


@HYP
@given(rate, rate, rate, angle, theta_ok)
def test_body_rates_from_euler_rates_inverts_euler_rates(a, b, c, phi, theta) -> None:
    # body -> euler -> body
    e = euler_rates(a, b, c, phi, theta)
    back = body_rates_from_euler_rates(*e, phi, theta)
    np.testing.assert_allclose(back, (a, b, c), rtol=0, atol=1e-11)
    # euler -> body -> euler
    bd = body_rates_from_euler_rates(a, b, c, phi, theta)
    np.testing.assert_allclose(euler_rates(*bd, phi, theta), (a, b, c), rtol=0, atol=1e-11)


@HYP
@given(rate, rate, rate, angle, st.floats(-1.3, 1.3), angle)
def test_euler_kinematics_match_dcm_derivative(p, q, r, phi, theta, psi) -> None:
    """C_dot = C [omega]x, C_dot by central finite difference along the Euler-rate direction."""
    w = np.array([p, q, r])
    e_dot = np.array(euler_rates(p, q, r, phi, theta))
    h = 1e-5
    ang = np.array([phi, theta, psi])
    c_dot = (dcm_reference(*(ang + h * e_dot)) - dcm_reference(*(ang - h * e_dot))) / (2 * h)
    # central difference error ~ h^2 |e_dot|^3 <~ 1e-10 * 5e3; round-off ~ 1e-16 / h
    scale = 1.0 + np.abs(e_dot).max() ** 3
    np.testing.assert_allclose(c_dot, dcm_reference(phi, theta, psi) @ skew(w), rtol=0,
                               atol=2e-9 * scale)


# --------------------------------------------------------------------------------------------
# 6. numpy vs torch
# --------------------------------------------------------------------------------------------

def _random_batch(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    s = np.empty((n, 12))
    s[:, :3] = rng.uniform(-5e3, 5e3, (n, 3))
    s[:, 3:6] = rng.uniform(-150, 150, (n, 3))
    s[:, 6:9] = rng.uniform(-1.5, 1.5, (n, 3))
    s[:, 9] = rng.uniform(-math.pi, math.pi, n)
    s[:, 10] = rng.uniform(-1.3, 1.3, n)
    s[:, 11] = rng.uniform(-math.pi, math.pi, n)
    fm = np.concatenate([rng.uniform(-8000, 8000, (n, 3)), rng.uniform(-3e4, 3e4, (n, 3))], 1)
    return s, fm


@pytest.mark.parametrize("body", [BODY, BODY_XZ], ids=["diag", "ixz"])
def test_state_derivative_numpy_matches_torch(body: RigidBody) -> None:
    s, fm = _random_batch(np.random.default_rng(21), 256)
    d_np = state_derivative(s, fm, body)
    d_t = state_derivative(torch.from_numpy(s), torch.from_numpy(fm), body)
    assert isinstance(d_t, torch.Tensor) and d_t.dtype == torch.float64
    assert d_np.shape == d_t.shape == (256, 12)
    # same arithmetic, only libm sin/cos/tan may differ by an ulp
    np.testing.assert_allclose(d_t.numpy(), d_np, rtol=1e-12, atol=1e-12)
    # row-wise evaluation equals batched evaluation, and extra leading dims broadcast
    np.testing.assert_allclose(state_derivative(s[5], fm[5], body), d_np[5], rtol=1e-14)
    d3 = state_derivative(s.reshape(4, 64, 12), fm.reshape(4, 64, 6), body)
    np.testing.assert_allclose(d3.reshape(256, 12), d_np, rtol=1e-14)
    # and the numpy result equals the independent per-block formulas
    w = s[:, 6:9]
    inertia = inertia_matrix(IXX, IYY, IZZ, -np.array(body.inertia)[0, 2])
    for i in range(0, 256, 37):
        c = dcm_reference(*s[i, 9:])
        np.testing.assert_allclose(d_np[i, :3], c @ s[i, 3:6], rtol=1e-12, atol=1e-10)
        acc = c.T @ [0, 0, G] + fm[i, :3] / MASS - np.cross(w[i], s[i, 3:6])
        np.testing.assert_allclose(d_np[i, 3:6], acc, rtol=1e-12, atol=1e-10)
        wd = np.linalg.solve(inertia, fm[i, 3:] - np.cross(w[i], inertia @ w[i]))
        np.testing.assert_allclose(d_np[i, 6:9], wd, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("body", [BODY, BODY_XZ], ids=["diag", "ixz"])
def test_state_derivative_gradcheck(body: RigidBody) -> None:
    s, fm = _random_batch(np.random.default_rng(23), 3)
    st_ = torch.tensor(s, dtype=torch.float64, requires_grad=True)
    fm_ = torch.tensor(fm, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: state_derivative(a, b, body), (st_, fm_),
                                    eps=1e-6, atol=1e-6, rtol=1e-5)


def test_state_derivative_jacobian_torch_func_vs_numpy_fd() -> None:
    s, fm = _random_batch(np.random.default_rng(29), 1)
    s, fm = s[0], fm[0]
    jac = torch.func.jacrev(lambda a: state_derivative(a, torch.from_numpy(fm), BODY_XZ))(
        torch.from_numpy(s)).numpy()
    h = 1e-6
    fd = np.empty((12, 12))
    for j in range(12):
        e = np.zeros(12)
        e[j] = h * max(1.0, abs(s[j]))
        fd[:, j] = (state_derivative(s + e, fm, BODY_XZ) - state_derivative(s - e, fm, BODY_XZ)) \
            / (2 * e[j])
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-6)
    # the position does not enter the dynamics (flat earth, no altitude dependence here)
    np.testing.assert_allclose(jac[:, :3], 0.0, atol=0)


# --------------------------------------------------------------------------------------------
# 7. atmosphere
# --------------------------------------------------------------------------------------------

def _isa_density_si(h_ft: np.ndarray) -> np.ndarray:
    """ISA troposphere from its SI definition, converted to slug/ft^3 (independent constants):
    T = 288.15 K - 0.0065 K/m h, p = p0 (T/T0)^(g0/(R L)), rho = p / (R T)."""
    h = np.asarray(h_ft, float) * 0.3048
    t = 288.15 - 0.0065 * h
    p = 101325.0 * (t / 288.15) ** (9.80665 / (287.05287 * 0.0065))
    kg_m3_per_slug_ft3 = 14.5939029 / 0.3048**3
    return p / (287.05287 * t) / kg_m3_per_slug_ft3


def test_density_sea_level_and_standard_values() -> None:
    assert float(density(0.0)) == pytest.approx(0.0023769, rel=1e-12)
    # standard-atmosphere table value at 5000 ft (slug/ft^3)
    assert float(density(5000.0)) == pytest.approx(0.0020482, rel=1e-3)
    # the SI reference itself reproduces the sea-level value (sanity of the reference)
    assert float(_isa_density_si(0.0)) == pytest.approx(0.0023769, rel=1e-4)
    # whole troposphere: the 4-5 significant digits of the module's constants (6.8756e-6,
    # 4.2559) give <~ 1e-4 relative deviation; 3e-4 bounds it with margin.
    hs = np.linspace(0.0, 35000.0, 71)
    np.testing.assert_allclose(density(hs), _isa_density_si(hs), rtol=3e-4)


def test_density_decreasing_and_backends() -> None:
    hs = np.linspace(0.0, 35000.0, 351)
    rho = density(hs)
    assert rho.shape == hs.shape
    assert np.all(np.diff(rho) < 0)
    assert np.all(rho > 0)
    ht = torch.tensor(hs)
    np.testing.assert_allclose(density(ht).numpy(), rho, rtol=1e-14)
    # below sea level is clamped (documented) so the value stays finite and physical
    assert float(density(-500.0)) == pytest.approx(0.0023769, rel=1e-12)


# --------------------------------------------------------------------------------------------
# 8. RigidBody validation
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("inertia", [
    ((IXX, 10.0, 0.0), (0.0, IYY, 0.0), (0.0, 0.0, IZZ)),  # not symmetric
    ((IXX, 0.0, 500.0), (0.0, IYY, 0.0), (-500.0, 0.0, IZZ)),  # antisymmetric part
    ((IXX, 0.0, 0.0), (0.0, IYY, 0.0), (0.0, 0.0, -IZZ)),  # negative eigenvalue
    ((IXX, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, IZZ)),  # singular
    ((1.0, 0.0, 2.0), (0.0, 1.0, 0.0), (2.0, 0.0, 1.0)),  # symmetric, positive diag, indefinite
    ((IXX, 0.0), (0.0, IYY)),  # wrong shape
])
def test_rigid_body_rejects_bad_inertia(inertia) -> None:
    with pytest.raises(ValueError):
        RigidBody(MASS, inertia)


def test_rigid_body_rejects_bad_mass_and_ixz() -> None:
    with pytest.raises(ValueError):
        RigidBody.from_principal(0.0, IXX, IYY, IZZ)
    with pytest.raises(ValueError):
        RigidBody.from_principal(-MASS, IXX, IYY, IZZ)
    with pytest.raises(ValueError):  # Ixz^2 > Ixx Izz -> not positive definite
        RigidBody.from_principal(MASS, IXX, IYY, IZZ, 1.01 * math.sqrt(IXX * IZZ))
    # valid tensors are accepted
    RigidBody.from_principal(MASS, IXX, IYY, IZZ, 0.99 * math.sqrt(IXX * IZZ))
