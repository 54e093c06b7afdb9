"""Rotations between the NED inertial frame and body axes, and Euler-angle kinematics.

Conventions: 3-2-1 (yaw psi, pitch theta, roll phi) Euler angles in rad; body axes x forward,
y right, z down. Every function is element-wise over leading dimensions and accepts numpy
arrays or torch tensors (see ``backend``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

from uam_pinn.physics.backend import namespace, stack

Array = Any


class EulerTrig(NamedTuple):
    """Sines and cosines of the 3-2-1 Euler angles, computed once and shared by the rotations
    and the Euler kinematics of one state (each is an array of the angles' shape)."""

    sf: Array
    cf: Array
    st: Array
    ct: Array
    sp: Array
    cp: Array


def euler_trig(phi: Array, theta: Array, psi: Array) -> EulerTrig:
    """sin/cos of roll phi, pitch theta and yaw psi (rad)."""
    xp = namespace(phi)
    return EulerTrig(xp.sin(phi), xp.cos(phi), xp.sin(theta), xp.cos(theta), xp.sin(psi),
                     xp.cos(psi))


def dcm_from_trig(e: EulerTrig) -> list[list[Array]]:
    """Direction-cosine matrix C_b->NED (nested 3x3 lists) from the angles' sines and cosines."""
    sfst, cfst = e.sf * e.st, e.cf * e.st
    return [
        [e.ct * e.cp, sfst * e.cp - e.cf * e.sp, cfst * e.cp + e.sf * e.sp],
        [e.ct * e.sp, sfst * e.sp + e.cf * e.cp, cfst * e.sp - e.sf * e.cp],
        [-e.st, e.sf * e.ct, e.cf * e.ct],
    ]


def dcm_body_to_ned(phi: Array, theta: Array, psi: Array) -> list[list[Array]]:
    """Direction-cosine matrix C_b->NED as nested 3x3 lists of arrays.

    ``v_ned[i] = sum_j C[i][j] * v_body[j]``.

    Args:
        phi, theta, psi: Euler angles (rad), any matching shapes.

    Returns:
        3x3 nested list; each entry has the broadcast shape of the inputs.
    """
    return dcm_from_trig(euler_trig(phi, theta, psi))


def rotate_body_to_ned(c: list[list[Array]], vec_b: Array) -> Array:
    """``C vec_b`` for a DCM from ``dcm_body_to_ned`` and body-axis vectors (..., 3)."""
    b0, b1, b2 = vec_b[..., 0], vec_b[..., 1], vec_b[..., 2]
    return stack([c[i][0] * b0 + c[i][1] * b1 + c[i][2] * b2 for i in range(3)])


def rotate_ned_to_body(c: list[list[Array]], vec_n: Array) -> Array:
    """``C^T vec_n``: NED vectors (..., 3) into body axes."""
    n0, n1, n2 = vec_n[..., 0], vec_n[..., 1], vec_n[..., 2]
    return stack([c[0][j] * n0 + c[1][j] * n1 + c[2][j] * n2 for j in range(3)])


def body_to_ned(vec_b: Array, phi: Array, theta: Array, psi: Array) -> Array:
    """Rotate body-axis vectors (..., 3) into NED (..., 3)."""
    return rotate_body_to_ned(dcm_body_to_ned(phi, theta, psi), vec_b)


def ned_to_body(vec_n: Array, phi: Array, theta: Array, psi: Array) -> Array:
    """Rotate NED vectors (..., 3) into body axes (..., 3) (transpose of ``body_to_ned``)."""
    return rotate_ned_to_body(dcm_body_to_ned(phi, theta, psi), vec_n)


def euler_rates(p: Array, q: Array, r: Array, phi: Array, theta: Array,
                trig: EulerTrig | None = None) -> tuple[Array, Array, Array]:
    """Euler-angle rates from body rates (3-2-1 kinematics).

    phi_dot = p + (q sin phi + r cos phi) tan theta,
    theta_dot = q cos phi - r sin phi,
    psi_dot = (q sin phi + r cos phi) / cos theta.  Singular at theta = +-90 deg.

    Args:
        p, q, r: body rates (rad/s).
        phi, theta: roll and pitch (rad).
        trig: their sines and cosines if already computed (``euler_trig``).

    Returns:
        (phi_dot, theta_dot, psi_dot) in rad/s.
    """
    if trig is None:
        xp = namespace(phi)
        sf, cf, st, ct = xp.sin(phi), xp.cos(phi), xp.sin(theta), xp.cos(theta)
    else:
        sf, cf, st, ct = trig.sf, trig.cf, trig.st, trig.ct
    qr = q * sf + r * cf
    return p + qr * st / ct, q * cf - r * sf, qr / ct


def body_rates_from_euler_rates(phi_dot: Array, theta_dot: Array, psi_dot: Array,
                                phi: Array, theta: Array) -> tuple[Array, Array, Array]:
    """Inverse of ``euler_rates``: body rates (p, q, r) in rad/s from Euler-angle rates."""
    xp = namespace(phi)
    sf, cf = xp.sin(phi), xp.cos(phi)
    st, ct = xp.sin(theta), xp.cos(theta)
    p = phi_dot - psi_dot * st
    q = theta_dot * cf + psi_dot * sf * ct
    r = -theta_dot * sf + psi_dot * cf * ct
    return p, q, r
