"""The multi-horizon forecast protocol: where the forecast origins are and which horizons each
origin can be scored at (docs/design.md, "Evaluation protocol").

Time in seconds, sample indices into one segment sampled every ``dt_s`` (200 Hz: 0.005 s).

- Origins every ``origin_step_s`` (0.5 s), the first once ``history_s`` (2 s) of history exists,
  i.e. at index ``history_s / dt_s``; the history of origin ``i`` is samples
  ``i - history_s/dt_s .. i`` inclusive.
- An origin is kept if at least the shortest horizon fits after it.
- Each horizon has its own subset of those origins: ``valid(origin, horizon)`` holds when
  ``origin + horizon_steps <= n_samples - 1``. Scores at a horizon use only its valid origins
  (the caller passes NaN truth for the others; ``forecast_metrics.score`` masks them), so the
  15 s row is scored on fewer origins than the 0.5 s row.

``Forecast`` and ``forecast_from_states`` are defined in ``models.kinematic`` (models may not
import evaluation) and re-exported here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uam_pinn.models.kinematic import Forecast, forecast_from_states

__all__ = ["Forecast", "ProtocolConfig", "forecast_from_states", "horizon_steps",
           "origin_indices", "valid", "valid_mask"]


@dataclass(frozen=True, kw_only=True)
class ProtocolConfig:
    """Forecast-origin spacing, history length and horizons (s), and the sample spacing."""

    origin_step_s: float = 0.5
    history_s: float = 2.0
    horizons_s: tuple[float, ...] = (0.5, 1.0, 2.0, 5.0, 10.0, 15.0)
    dt_s: float = 0.005

    def __post_init__(self) -> None:
        if self.dt_s <= 0 or self.origin_step_s <= 0 or self.history_s < 0:
            raise ValueError(f"invalid protocol timing: {self}")
        if not self.horizons_s or min(self.horizons_s) <= 0:
            raise ValueError(f"horizons must be positive seconds, got {self.horizons_s}")

    @property
    def history_steps(self) -> int:
        """Samples of history before the origin (the window holds ``history_steps + 1``)."""
        return _steps(self.history_s, self.dt_s)

    @property
    def origin_step(self) -> int:
        return max(1, _steps(self.origin_step_s, self.dt_s))


def _steps(seconds: float, dt_s: float) -> int:
    return round(seconds / dt_s)


def horizon_steps(cfg: ProtocolConfig) -> np.ndarray:
    """(H,) horizons in samples."""
    return np.array([_steps(h, cfg.dt_s) for h in cfg.horizons_s], dtype=np.int64)


def valid(origin: int | np.ndarray, horizon: int | np.ndarray, n_samples: int
          ) -> bool | np.ndarray:
    """Whether the truth ``horizon`` samples after ``origin`` lies inside a segment of
    ``n_samples`` samples (``origin + horizon <= n_samples - 1``); broadcasts."""
    return np.asarray(origin) + np.asarray(horizon) <= n_samples - 1


def origin_indices(n_samples: int, cfg: ProtocolConfig) -> np.ndarray:
    """Sample indices (int64, ascending) of the forecast origins in a segment.

    Every ``origin_step_s`` from index ``history_s / dt_s``, while the shortest horizon still
    fits (``valid``). Empty when the segment is too short.
    """
    first = cfg.history_steps
    last = n_samples - 1 - int(horizon_steps(cfg).min())
    if last < first:
        return np.zeros(0, dtype=np.int64)
    return np.arange(first, last + 1, cfg.origin_step, dtype=np.int64)


def valid_mask(origins: np.ndarray, n_samples: int, cfg: ProtocolConfig) -> np.ndarray:
    """(N, H) bool: which horizons each origin can be scored at."""
    return valid(np.asarray(origins)[:, None], horizon_steps(cfg)[None, :], n_samples)
