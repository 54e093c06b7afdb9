"""Environment disturbances: Dryden turbulence, discrete 1-cosine gusts and mean wind.

GUAM units throughout: ft, s, rad, ft/s. Inertial frame NED; body axes x fwd, y right, z down.

Everything is vectorised over runs (leading axis ``n``). The module never draws random
numbers by itself: the simulator pre-draws standard normals per run from per-run generators
and passes them in, so a run is reproducible on its own whatever the batch it is stepped in.
The only exception is :func:`draw_gusts`, which takes an explicit ``numpy.random.Generator``
for ONE run.

References: MIL-F-8785C sec. 3.7 and MIL-HDBK-1797 sec. 4.9.1.4 (Dryden forms).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uam_pinn.physics.constants import KT_TO_FPS

#: Wind speed at 20 ft (kt) that sets the low-altitude turbulence intensity, MIL-F-8785C.
#: An out-of-distribution "extreme" level is deliberately absent: callers scale "severe" by a
#: factor and pass the result per run as ``w20_fps``.
TURBULENCE_W20_KT: dict[str, float] = {"none": 0.0, "light": 15.0, "moderate": 30.0, "severe": 45.0}

#: Number of standard normals :meth:`DrydenFilter.reset` needs per run (the filter state size).
STATE_DIM = 5
#: Number of standard normals per run per step for the (accurate, rank-1) step; pass
#: ``STATE_DIM`` columns instead for the exact discretisation.
NOISE_DIM = 3

_H_MIN_FT = 10.0  # lower altitude limit of the MIL-F-8785C low-altitude model
_H_LOW_FT = 1000.0  # top of the low-altitude model
_H_HIGH_FT = 2000.0  # bottom of the medium/high-altitude model
_L_HIGH_FT = 1750.0  # medium/high-altitude scale length, all components
_SQRT3 = np.sqrt(3.0)


def w20_fps(level: str) -> float:
    """W20 (ft/s) for a named turbulence level of :data:`TURBULENCE_W20_KT`."""
    return TURBULENCE_W20_KT[level] * KT_TO_FPS


def _low_altitude(h: NDArray, w20: NDArray) -> tuple[NDArray, NDArray]:
    """MIL-F-8785C low-altitude sigma and L, each (n, 3), for h already clamped to [10, 1000] ft."""
    s = 0.177 + 0.000823 * h
    sigma_w = 0.1 * w20
    sigma_uv = sigma_w / s**0.4
    length_uv = h / s**1.2
    sigma = np.stack([sigma_uv, sigma_uv, sigma_w], axis=-1)
    length = np.stack([length_uv, length_uv, h], axis=-1)
    return sigma, length


def dryden_parameters(h_ft: ArrayLike, w20_fps: ArrayLike) -> tuple[NDArray, NDArray]:
    """Dryden turbulence intensities and scale lengths for the u, v, w components.

    * h <= 1000 ft: MIL-F-8785C low-altitude form with h clamped to >= 10 ft (the model's lower
      limit, so hover at or near the ground stays defined)::

          sigma_w = 0.1 W20,  sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4
          L_w = h,            L_u = L_v = h / (0.177 + 0.000823 h)^1.2

    * h >= 2000 ft: approximation of the medium/high-altitude form: isotropic, L = 1750 ft and
      sigma = 0.1 W20 for all three components. This equals the low-altitude sigma at 1000 ft
      (where the factor above is exactly 1 and the low-altitude model is isotropic), i.e. the
      intensity is held at its 1000 ft value instead of using the spec's probability-of-
      exceedance table, which is keyed to a different severity parameter.
    * 1000 < h < 2000 ft: sigma and L are interpolated linearly between the two (as in the
      Simulink Dryden block), so both are continuous in h.

    W20 = 0 gives sigma = 0 exactly.

    Args:
        h_ft: Altitude above ground (ft, positive up), shape (n,) or scalar.
        w20_fps: Wind speed at 20 ft (ft/s), shape (n,) or scalar; broadcast against ``h_ft``.

    Returns:
        ``(sigma, length)``: RMS intensities (ft/s) and scale lengths (ft), each (n, 3) ordered
        (u, v, w).
    """
    h, w20 = np.broadcast_arrays(np.atleast_1d(np.asarray(h_ft, dtype=float)),
                                 np.atleast_1d(np.asarray(w20_fps, dtype=float)))
    sigma_low, length_low = _low_altitude(np.clip(h, _H_MIN_FT, _H_LOW_FT), w20)
    sigma_high = np.repeat((0.1 * w20)[..., None], 3, axis=-1)
    length_high = np.full_like(length_low, _L_HIGH_FT)
    # f = 0 at and below 1000 ft (pure low-altitude), 1 at and above 2000 ft.
    f = np.clip((h - _H_LOW_FT) / (_H_HIGH_FT - _H_LOW_FT), 0.0, 1.0)[..., None]
    sigma = sigma_low + f * (sigma_high - sigma_low)
    length = length_low + f * (length_high - length_low)
    return sigma, length


#: Surface roughness length of the MIL-F-8785C / MIL-HDBK-1797 wind-shear profile (ft).
Z0_FT = 0.15


def mean_wind_profile(h_ft: ArrayLike, w20_fps: ArrayLike) -> NDArray:
    """Mean wind speed (ft/s) at altitude h (ft, up) implied by W20 (ft/s): the logarithmic
    profile W20 ln(h / z0) / ln(20 / z0), z0 = 0.15 ft, with h clamped to [20, 1000] ft (the
    low-altitude model's range; the profile is held at or below 20 ft and above 1000 ft)."""
    h = np.clip(np.asarray(h_ft, dtype=float), 20.0, _H_LOW_FT)
    return np.asarray(w20_fps, dtype=float) * (np.log(h / Z0_FT) / np.log(20.0 / Z0_FT))


def _gamma_p123(x: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Regularised lower incomplete gamma P(n, x) = 1 - exp(-x) sum_{k<n} x^k / k! for n = 1, 2, 3.

    The closed form cancels catastrophically for small x (here x = 2 dt / T is ~1e-4 to 1e-2),
    so for x < 0.25 the tails exp(-x) sum_{k>=n} x^k / k! are summed instead (all terms positive;
    12 terms leave a relative truncation error below 1e-18).
    """
    xs = np.minimum(x, 0.25)
    term = xs**3 / 6.0
    tail3 = term.copy()
    for k in range(4, 16):
        term = term * xs / k
        tail3 += term
    tail2 = 0.5 * xs**2 + tail3
    tail1 = xs + tail2
    e_s = np.exp(-xs)
    e = np.exp(-x)
    small = x < 0.25
    p1 = np.where(small, e_s * tail1, -np.expm1(-x))
    p2 = np.where(small, e_s * tail2, 1.0 - e * (1.0 + x))
    p3 = np.where(small, e_s * tail3, 1.0 - e * (1.0 + x + 0.5 * x**2))
    return p1, p2, p3


class DrydenFilter:
    """Discrete-time Dryden turbulence shaping filters for ``n_runs`` vehicles.

    Continuous model (MIL-HDBK-1797), driven by unit white noise, T = L / V::

        H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + T_u s)
        H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) T_v s) / (1 + T_v s)^2   (same for w)

    giving autocorrelations sigma^2 exp(-V tau / L) for u and
    sigma^2 (1 - V tau / (2 L)) exp(-V tau / L) for v and w.

    Implementation: each component is realised as a *unit-variance* process scaled by sigma at
    the output. u is an Ornstein-Uhlenbeck state x_u; v and w are the cascade
    ``T x2' = -x2 + noise`` (unit-variance OU), ``T x1' = -x1 + x2``, with output
    ``((1 - sqrt 3) x1 + sqrt 3 x2) / sqrt 2``, whose spectrum is exactly the Dryden one. In these
    coordinates the stationary state covariance does not depend on T ([[1/2, 1/2], [1/2, 1]] for
    (x1, x2), 1 for x_u), so the state stays in its stationary distribution when V and h change
    from step to step, and the output std is sigma(h) at every step, independent of dt.

    Each step propagates with the exact transition matrix for T held constant over the step
    (piecewise-constant parameters). The process noise covariance Q_d of the exact discretisation
    is rank 2 for v and w; with ``NOISE_DIM`` (3) normals per step the noise is injected along
    its dominant direction only, which lowers the stationary output variance by a relative
    ~0.27 (V dt / L)^2 / 12 (below 1e-6 for V = 150 ft/s, dt = 0.005 s, L = 300 ft); pass
    ``STATE_DIM`` (5) normals per step for the exact update.

    Speed through the frozen field: the frozen-turbulence (Taylor) hypothesis maps spatial
    scale L to time scale L / V, with V the vehicle's speed relative to the air mass that
    carries the turbulence, i.e. relative to the MEAN wind. The simulator passes the air data
    airspeed |v_ground - wind|, whose wind is the mean wind plus gusts and the previous step's
    turbulence: the mean wind is therefore already in it (frozen turbulence carried by the
    wind); the gust/turbulence part moves it by a few ft/s, which only modulates T.

    Floor: V -> 0 (hover in still mean air) makes L / V singular, and the old fixed 10 ft/s
    floor made hover turbulence nearly a steady wind (T_u = L_u / 10 ~ 80 s at 300 ft). But
    MIL-F-8785C's low-altitude turbulence is defined by the wind speed W20 at 20 ft: a
    turbulence level implies its own mean wind, which advects the eddies past a hovering
    vehicle. The speed used is therefore max(V, U(h), v_floor_fps) with the MIL-HDBK-1797 /
    MIL-F-8785C logarithmic profile U(h) = W20 ln(h / z0) / ln(20 / z0), z0 = 0.15 ft
    (Category C terminal flight), h clamped to [20, 1000] ft, and v_floor_fps (default 1 ft/s)
    only keeping W20 = 0 (where the output is exactly 0 anyway) well defined. For light,
    moderate and severe turbulence at 300 ft this is 39, 77 and 116 ft/s: the hover correlation
    times become L / U ~ 2-20 s instead of 30-85 s.

    Frame: the components are those of the Dryden model, defined along the vehicle's flight
    path (u along the relative wind, v right, w down). The caller applies them in body axes,
    the usual approximation for small angle of attack and sideslip.

    Attributes:
        n_runs: Number of vehicles.
        dt: Step (s).
        v_floor_fps: Airspeed floor (ft/s).
    """

    def __init__(self, n_runs: int, dt: float = 0.005, v_floor_fps: float = 1.0,
                 wind_profile_floor: bool = True) -> None:
        """Create the filters with zero state (call :meth:`reset` for a stationary start).

        Args:
            n_runs: Number of runs (vehicles) stepped together.
            dt: Fixed step (s).
            v_floor_fps: Lower bound on the airspeed used in T = L / V (ft/s), > 0.
            wind_profile_floor: Also floor V by the W20 log-profile wind U(h) (class doc).
        """
        if dt <= 0.0 or v_floor_fps <= 0.0:
            raise ValueError("dt and v_floor_fps must be positive")
        self.n_runs = int(n_runs)
        self.dt = float(dt)
        self.v_floor_fps = float(v_floor_fps)
        self.wind_profile_floor = bool(wind_profile_floor)
        self._xu = np.zeros(self.n_runs)  # u: unit-variance OU state
        self._x1 = np.zeros((self.n_runs, 2))  # v, w: second (output-side) cascade state
        self._x2 = np.zeros((self.n_runs, 2))  # v, w: first (unit-variance OU) cascade state

    @property
    def state(self) -> NDArray:
        """Copy of the normalised filter state, (n, 5): [x_u, x2_v, x2_w, x1_v, x1_w]."""
        return np.column_stack([self._xu, self._x2, self._x1])

    def reset(self, initial_noise: ArrayLike | None = None) -> None:
        """Set the state, from the stationary distribution if noise is given.

        Args:
            initial_noise: Standard normals, (n, STATE_DIM) = (n, 5), columns
                [u, v, w, v_extra, w_extra] (same column order as the exact-step noise). ``None``
                zeroes the state: the output then starts at 0 and needs a few L / V to become
                stationary (a warm-up transient), so pass noise for stationary segments.
        """
        if initial_noise is None:
            self._xu[:] = 0.0
            self._x1[:] = 0.0
            self._x2[:] = 0.0
            return
        z = np.asarray(initial_noise, dtype=float)
        if z.shape != (self.n_runs, STATE_DIM):
            raise ValueError(
                f"initial_noise must have shape {(self.n_runs, STATE_DIM)}, got {z.shape}"
            )
        self._xu[:] = z[:, 0]
        # Cholesky of the stationary covariance [[1/2, 1/2], [1/2, 1]] of (x1, x2).
        self._x2[:] = z[:, 1:3]
        self._x1[:] = 0.5 * (z[:, 1:3] + z[:, 3:5])

    def keep(self, mask: NDArray) -> None:
        """Keep only the runs where the boolean ``mask`` (n,) is True (their states unchanged)."""
        self._xu, self._x1, self._x2 = self._xu[mask], self._x1[mask], self._x2[mask]
        self.n_runs = len(self._xu)

    def _output(self, sigma: NDArray) -> NDArray:
        """Turbulence (n, 3) in ft/s from the current state, scaled by sigma (n, 3)."""
        y_vw = ((1.0 - _SQRT3) * self._x1 + _SQRT3 * self._x2) / np.sqrt(2.0)
        return sigma * np.column_stack([self._xu, y_vw])

    def step(self, eta: ArrayLike, V: ArrayLike, h: ArrayLike, w20_fps: ArrayLike) -> NDArray:
        """Return the turbulence for the current step, then advance the filters by dt.

        The output uses sigma at the current ``h``; the state is then propagated to t + dt with
        T = L(h) / max(V, v_floor) held constant over the step (zero-order hold, consistent with
        the simulator holding the returned value over [t, t + dt)).

        Args:
            eta: Standard normals for this step, (n, 3) columns [u, v, w] (accurate update), or
                (n, 5) columns [u, v, w, v_extra, w_extra] (exact update).
            V: Airspeed (ft/s), (n,).
            h: Altitude above ground (ft, positive up), (n,).
            w20_fps: Wind speed at 20 ft (ft/s), (n,); 0 gives zero turbulence.

        Returns:
            (n, 3) turbulence velocity (u_g, v_g, w_g) in ft/s, Dryden frame (see class doc).
        """
        return self.advance(eta, self.coefficients(V, h, w20_fps))

    def coefficients(self, V: ArrayLike, h: ArrayLike, w20_fps: ArrayLike) -> DrydenCoefficients:
        """Output scale and exact one-step transition/noise gains for airspeed V (ft/s),
        altitude h (ft, up) and W20 (ft/s), each (n,); see ``step``."""
        sigma, length = dryden_parameters(h, w20_fps)
        sigma = np.broadcast_to(sigma, (self.n_runs, 3))
        v = np.maximum(np.asarray(V, dtype=float), self.v_floor_fps)
        if self.wind_profile_floor:
            v = np.maximum(v, mean_wind_profile(h, w20_fps))
        d = self.dt * np.broadcast_to(v, (self.n_runs,))[:, None] / length  # dt / T, (n, 3)
        d = np.broadcast_to(d, (self.n_runs, 3))
        a = np.exp(-d)
        # Exact discrete noise covariance for unit-variance states, with r = s / T:
        # Q = 2 int_0^d exp(-2r) [[r^2, r], [r, 1]] dr  ->  entries P(3,2d)/2, P(2,2d)/2, P(1,2d).
        p1, p2, p3 = _gamma_p123(2.0 * d)
        dvw = d[:, 1:]
        q22, q12, q11 = p1[:, 1:], 0.5 * p2[:, 1:], 0.5 * p3[:, 1:]
        g2 = np.sqrt(q22)
        g1 = q12 / g2  # noise on x1 correlated with x2's noise
        # Remaining (conditional) variance of x1's noise for the exact update: tiny, ~ d^3 / 6.
        g1_extra = np.sqrt(np.maximum(q11 - g1**2, 0.0))
        return DrydenCoefficients(sigma, a[:, 0], np.sqrt(p1[:, 0]), a[:, 1:], dvw, g1, g2,
                                  g1_extra)

    def advance(self, eta: ArrayLike, c: DrydenCoefficients) -> NDArray:
        """``step`` with precomputed ``coefficients`` (which a caller may hold over steps)."""
        eta = np.asarray(eta, dtype=float)
        if eta.shape not in ((self.n_runs, NOISE_DIM), (self.n_runs, STATE_DIM)):
            raise ValueError(f"eta must have shape (n_runs, {NOISE_DIM}) or (n_runs, {STATE_DIM})")
        out = self._output(c.sigma)
        self._xu = c.a_u * self._xu + c.g_u * eta[:, 0]
        x1_new = c.a_vw * (self._x1 + c.d_vw * self._x2) + c.g1 * eta[:, 1:3]
        if eta.shape[1] == STATE_DIM:
            x1_new += c.g1_extra * eta[:, 3:5]
        self._x2 = c.a_vw * self._x2 + c.g2 * eta[:, 1:3]
        self._x1 = x1_new
        return out


class DrydenCoefficients(NamedTuple):
    """One step's Dryden filter coefficients for n runs (see ``DrydenFilter.coefficients``):
    output sigma (n, 3) ft/s; u transition a_u and noise gain g_u (n,); v/w transition a_vw,
    dt/T d_vw, noise gains g1, g2 and the exact update's extra gain g1_extra (n, 2)."""

    sigma: NDArray
    a_u: NDArray
    g_u: NDArray
    a_vw: NDArray
    d_vw: NDArray
    g1: NDArray
    g2: NDArray
    g1_extra: NDArray


def one_minus_cosine_gusts(
    t: ArrayLike, t_start: ArrayLike, duration: ArrayLike, amplitude_ned: ArrayLike
) -> NDArray:
    """Sum of discrete full 1-cosine gusts in time, NED (ft/s).

    Gust j of run i contributes A/2 (1 - cos(2 pi (t - t0) / T)) for t0 <= t <= t0 + T, else 0;
    it peaks at A at t0 + T/2 and integrates to A T / 2. Unused slots can be padded with zero
    amplitude; a non-positive duration makes a slot inactive.

    Args:
        t: Time (s), scalar or (n,).
        t_start: Gust start times t0 (s), (n, k); k may be 0.
        duration: Gust durations T (s), (n, k).
        amplitude_ned: Peak gust velocity A (ft/s, NED), (n, k, 3).

    Returns:
        (n, 3) gust wind velocity in NED (ft/s).
    """
    t0 = np.asarray(t_start, dtype=float)
    dur = np.asarray(duration, dtype=float)
    amp = np.asarray(amplitude_ned, dtype=float)
    tt = np.asarray(t, dtype=float)
    tt = tt[:, None] if tt.ndim == 1 else tt  # (n, 1) or scalar, against (n, k)
    valid = dur > 0.0
    phase = np.divide(tt - t0, dur, out=np.full(np.broadcast_shapes(np.shape(tt), t0.shape), -1.0),
                      where=valid)
    active = valid & (phase >= 0.0) & (phase <= 1.0)
    shape = np.where(active, 0.5 * (1.0 - np.cos(2.0 * np.pi * phase)), 0.0)
    return np.einsum("nk,nkc->nc", shape, amp)


def mean_wind_ned(speed_fps: ArrayLike, from_direction_rad: ArrayLike) -> NDArray:
    """Horizontal mean wind velocity in NED (ft/s).

    Meteorological convention: ``from_direction_rad`` is where the wind blows FROM, measured
    clockwise from north (0 = from north, so the air moves south; pi/2 = from east).

    Args:
        speed_fps: Wind speed (ft/s), (n,).
        from_direction_rad: Direction the wind comes from (rad), (n,).

    Returns:
        (n, 3) air velocity [N, E, D] (ft/s); the down component is 0.
    """
    speed = np.atleast_1d(np.asarray(speed_fps, dtype=float))
    psi = np.atleast_1d(np.asarray(from_direction_rad, dtype=float))
    speed, psi = np.broadcast_arrays(speed, psi)
    return np.stack([-speed * np.cos(psi), -speed * np.sin(psi), np.zeros_like(speed)], axis=-1)


def draw_gusts(
    rng: np.random.Generator,
    n_gusts_max: int,
    run_duration_s: float,
    amp_max_fps: float,
    duration_range_s: tuple[float, float] = (1.0, 5.0),
) -> tuple[NDArray, NDArray, NDArray]:
    """Draw the discrete gusts of ONE run (one row of :func:`one_minus_cosine_gusts`' inputs).

    The number of gusts is uniform in {0, ..., n_gusts_max}; each has a duration uniform in
    ``duration_range_s``, a start time uniform such that the whole pulse fits in the run (start 0
    if it does not), a peak speed uniform in [0, amp_max_fps] and a direction uniform on the
    sphere (NED). All n_gusts_max slots are always drawn, so the generator consumes a fixed
    number of values whatever the count; unused slots get zero amplitude.

    Args:
        rng: Generator of this run.
        n_gusts_max: Number of gust slots k (>= 0).
        run_duration_s: Length of the run (s).
        amp_max_fps: Largest peak gust speed (ft/s).
        duration_range_s: (min, max) gust duration (s), min > 0.

    Returns:
        ``(t_start (k,), duration (k,), amplitude_ned (k, 3))``.
    """
    k = int(n_gusts_max)
    count = rng.integers(0, k + 1)
    duration = rng.uniform(duration_range_s[0], duration_range_s[1], size=k)
    t_start = rng.uniform(0.0, 1.0, size=k) * np.maximum(run_duration_s - duration, 0.0)
    speed = rng.uniform(0.0, amp_max_fps, size=k)
    direction = rng.standard_normal((k, 3))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    amplitude = speed[:, None] * direction * (np.arange(k) < count)[:, None]
    return t_start, duration, amplitude
