"""The sensor model: what a state recorder measures of the true 12 states.

measured = truth + sensor noise + injected glitches. The noise is white and Gaussian with one
standard deviation per state group (``SensorNoiseConfig``: position ft, body velocity ft/s, body
rates rad/s, Euler angles rad); a glitch adds ``magnitude_sigma`` times the segment's standard
deviation of that state (floored per group, ``GLITCH_FLOOR``) with a random sign to one state of
a sample, at ``GlitchConfig.rate`` per sample. The derivatives, forces and air data are not
measured here: they stay exact.
"""

from __future__ import annotations

import numpy as np

from uam_pinn.data.schema import STATES
from uam_pinn.sim.config import GlitchConfig, SensorNoiseConfig

#: Floor of the glitch size per state group (ft, ft/s, rad/s, rad): a glitch on a nearly
#: constant signal must still be an outlier.
GLITCH_FLOOR = np.array([1.0] * 3 + [0.5] * 3 + [0.01] * 3 + [0.01] * 3)


def noise_sigma(noise: SensorNoiseConfig) -> np.ndarray:
    """(12,) sensor noise standard deviation per state in ``STATES`` order (0 when disabled)."""
    sigma = np.repeat([noise.position_ft, noise.velocity_fps, noise.rate_rps, noise.angle_rad], 3)
    return sigma if noise.enabled else np.zeros(12)


def measure(rng: np.random.Generator, truth: np.ndarray, noise: SensorNoiseConfig,
            glitches: GlitchConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measured states of one segment.

    Args:
        rng: the segment's own generator (the draws do not touch the simulation's streams).
        truth: (n_t, 12) true states, ``STATES`` order, physical units.

    Returns:
        (measured (n_t, 12), glitch flag per sample (n_t,) bool, glitched state index per
        sample (n_t,) int8, -1 where none). ``measured - truth`` is the noise plus the glitch.
    """
    n_t = truth.shape[0]
    measured = truth.copy()
    eta = rng.standard_normal(truth.shape)  # drawn even when disabled: glitches stay put
    if noise.enabled:
        measured += eta * noise_sigma(noise)
    flagged = rng.random(n_t) < glitches.rate
    which = rng.integers(0, len(STATES), n_t)
    sign = rng.choice([-1.0, 1.0], n_t)
    size = glitches.magnitude_sigma * np.maximum(truth.std(axis=0), GLITCH_FLOOR)
    rows = np.flatnonzero(flagged)
    measured[rows, which[rows]] += sign[rows] * size[which[rows]]
    glitch_state = np.where(flagged, which, -1).astype(np.int8)
    return measured, flagged, glitch_state
