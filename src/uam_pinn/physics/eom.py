"""Rigid-body 6-DOF equations of motion: the ONE implementation shared by simulator and PINN.

Flat earth, NED inertial frame, body axes x forward / y right / z down, GUAM units (ft, slug,
lbf, s, rad). State order ``x y z u v w p q r phi theta psi`` (``schema.STATES``); forces and
moments ``X Y Z L M N`` are the aero-propulsive ones in body axes, gravity excluded.

The functions work element-wise on numpy arrays and torch tensors (autograd and ``torch.func``
transforms pass through), because only arithmetic, sin/cos/tan and stacking are used and the
inertia enters as Python floats.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uam_pinn.physics.backend import concat, namespace, stack
from uam_pinn.physics.constants import G_FTPS2
from uam_pinn.physics.frames import (
    EulerTrig,
    dcm_from_trig,
    euler_rates,
    euler_trig,
    rotate_body_to_ned,
)

Array = Any



@dataclass(frozen=True)
class RigidBody:
    """Mass properties of a rigid body.

    Attributes:
        mass: mass (slug).
        inertia: full 3x3 inertia tensor about the CG in body axes (slug*ft^2), as nested
            tuples. With the usual product of inertia Ixz = int(x z dm) the tensor holds -Ixz
            off the diagonal; any symmetric positive-definite tensor is accepted.
        g: gravitational acceleration (ft/s^2).
    """

    mass: float
    inertia: tuple[tuple[float, float, float], ...]
    g: float = G_FTPS2
    inertia_inv: tuple[tuple[float, ...], ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        i = np.asarray(self.inertia, dtype=float)
        if i.shape != (3, 3) or not np.allclose(i, i.T):
            raise ValueError(f"inertia must be a symmetric 3x3 tensor, got {self.inertia!r}")
        if self.mass <= 0 or np.any(np.linalg.eigvalsh(i) <= 0):
            raise ValueError("mass and the inertia eigenvalues must be positive")
        object.__setattr__(self, "inertia", tuple(tuple(float(v) for v in row) for row in i))
        inv = np.linalg.inv(i)
        object.__setattr__(self, "inertia_inv", tuple(tuple(float(v) for v in row) for row in inv))

    @classmethod
    def from_principal(cls, mass: float, ixx: float, iyy: float, izz: float, ixz: float = 0.0,
                       g: float = G_FTPS2) -> "RigidBody":
        """Build from principal moments and the product of inertia Ixz = int(x z dm)."""
        return cls(mass, ((ixx, 0.0, -ixz), (0.0, iyy, 0.0), (-ixz, 0.0, izz)), g)


def _matvec(m: tuple[tuple[float, ...], ...], a: Array, b: Array, c: Array) -> list[Array]:
    return [m[i][0] * a + m[i][1] * b + m[i][2] * c for i in range(3)]


def translational_dynamics(state: Array, forces: Array, body: RigidBody,
                           trig: EulerTrig | None = None) -> Array:
    """Body-axis acceleration (u_dot, v_dot, w_dot) in ft/s^2 (paper Eqs. 1-3).

    u_dot = r v - q w - g sin(theta) + X/m
    v_dot = p w - r u + g sin(phi) cos(theta) + Y/m
    w_dot = q u - p v + g cos(phi) cos(theta) + Z/m

    Args:
        state: (..., 12) states in ``schema.STATES`` order.
        forces: (..., 3) aero-propulsive body forces X, Y, Z (lbf), gravity excluded.
        body: mass properties.
        trig: sines and cosines of the state's Euler angles if already computed.
    """
    u, v, w, p, q, r = (state[..., i] for i in range(3, 9))
    if trig is None:
        xp = namespace(state)
        sf, cf = xp.sin(state[..., 9]), xp.cos(state[..., 9])
        st, ct = xp.sin(state[..., 10]), xp.cos(state[..., 10])
    else:
        sf, cf, st, ct = trig.sf, trig.cf, trig.st, trig.ct
    g, m = body.g, body.mass
    return stack([
        r * v - q * w - g * st + forces[..., 0] / m,
        p * w - r * u + g * sf * ct + forces[..., 1] / m,
        q * u - p * v + g * cf * ct + forces[..., 2] / m,
    ])


def rotational_dynamics(state: Array, moments: Array, body: RigidBody) -> Array:
    """Body angular acceleration (p_dot, q_dot, r_dot) in rad/s^2 (paper Eqs. 4-6).

    Euler's equation omega_dot = I^-1 (M - omega x I omega) with the full inertia tensor, so a
    non-zero Ixz is handled without any sign convention of the scalar form.

    Args:
        state: (..., 12) states.
        moments: (..., 3) aero-propulsive body moments L, M, N (ft*lbf).
        body: mass properties.
    """
    p, q, r = state[..., 6], state[..., 7], state[..., 8]
    hx, hy, hz = _matvec(body.inertia, p, q, r)
    # omega x (I omega)
    gx = q * hz - r * hy
    gy = r * hx - p * hz
    gz = p * hy - q * hx
    return stack(_matvec(body.inertia_inv, moments[..., 0] - gx, moments[..., 1] - gy,
                         moments[..., 2] - gz))


def kinematics(state: Array, trig: EulerTrig | None = None) -> tuple[Array, Array]:
    """Position rates (NED, ft/s) and Euler-angle rates (rad/s) of the state (..., 12)."""
    phi, theta, psi = state[..., 9], state[..., 10], state[..., 11]
    trig = euler_trig(phi, theta, psi) if trig is None else trig
    pos_dot = rotate_body_to_ned(dcm_from_trig(trig), state[..., 3:6])
    att_dot = stack(list(euler_rates(state[..., 6], state[..., 7], state[..., 8], phi, theta,
                                     trig)))
    return pos_dot, att_dot


def state_derivative(state: Array, forces_moments: Array, body: RigidBody,
                     trig: EulerTrig | None = None) -> Array:
    """Full 12-state time derivative (``schema.STATE_DOTS`` order).

    Args:
        state: (..., 12) states (ft, ft/s, rad/s, rad).
        forces_moments: (..., 6) X, Y, Z (lbf), L, M, N (ft*lbf) in body axes, gravity excluded.
        body: mass properties.
        trig: ``frames.euler_trig`` of the state's attitude if the caller already has it.

    Returns:
        (..., 12) derivatives: NED velocity, body accelerations, angular accelerations, Euler
        rates.
    """
    # The sines and cosines of the attitude are computed once for all three parts.
    if trig is None:
        trig = euler_trig(state[..., 9], state[..., 10], state[..., 11])
    pos_dot, att_dot = kinematics(state, trig)
    vel_dot = translational_dynamics(state, forces_moments[..., 0:3], body, trig)
    rate_dot = rotational_dynamics(state, forces_moments[..., 3:6], body)
    return concat([pos_dot, vel_dot, rate_dot, att_dot])


def angular_momentum_body(state: Array, body: RigidBody) -> Array:
    """Angular momentum I omega in body axes (slug*ft^2/s), shape (..., 3)."""
    return stack(_matvec(body.inertia, state[..., 6], state[..., 7], state[..., 8]))


def rotational_energy(state: Array, body: RigidBody) -> Array:
    """Rotational kinetic energy 0.5 omega . I omega (ft*lbf)."""
    h = angular_momentum_body(state, body)
    return 0.5 * (state[..., 6] * h[..., 0] + state[..., 7] * h[..., 1] + state[..., 8] * h[..., 2])
