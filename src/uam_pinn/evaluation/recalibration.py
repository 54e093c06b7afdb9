"""Post-hoc recalibration of probabilistic forecasts, fitted on the validation split only.

A ``VarianceScale`` multiplies a forecast's position variance by one factor per horizon and
NED axis, chosen so that the central ``level`` Gaussian band (mean +- z sigma, z the normal
quantile) covers exactly ``level`` of the validation truths: factor = (q / z)^2 with q the
``level`` quantile of |error| / sigma over the valid validation origins. The mean is not
touched, so errors are unchanged and only coverage, band width and the scores that use the
variance move. Forecasts that diverged or have no variance at a horizon are skipped in the fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import norm

from uam_pinn.models.kinematic import Forecast


@dataclass(frozen=True)
class VarianceScale:
    """Variance factors (H, 3) per horizon and NED axis, fitted at ``level``."""

    factor: np.ndarray
    level: float

    @classmethod
    def fit(cls, forecast: Forecast, truth_pos: np.ndarray, level: float = 0.95
            ) -> VarianceScale:
        """Fit on validation forecasts against true positions (N, H, 3) (NaN: not valid).

        Raises:
            ValueError: a forecast without variance, ``level`` outside (0, 1), or a horizon
                and axis without one finite validation ratio.
        """
        if forecast.pos_var is None:
            raise ValueError("recalibration needs a probabilistic forecast (pos_var is None)")
        if not 0.0 < level < 1.0:
            raise ValueError(f"level = {level!r}: must lie in (0, 1)")
        with np.errstate(all="ignore"):
            ratio = np.abs(forecast.pos_mean - truth_pos) / np.sqrt(forecast.pos_var)
        ratio = np.where(np.isfinite(ratio), ratio, np.nan)
        if np.isnan(ratio).all(axis=0).any():
            raise ValueError("recalibration: a horizon has no finite validation forecast")
        q = np.nanquantile(ratio, level, axis=0)
        z = norm.ppf(0.5 + level / 2.0)
        return cls(factor=(q / z) ** 2, level=level)

    def apply(self, forecast: Forecast) -> Forecast:
        """The same forecast with its position variance (and both parts) times the factor."""
        if forecast.pos_var is None:
            raise ValueError("recalibration needs a probabilistic forecast (pos_var is None)")
        if forecast.pos_mean.shape[1:] != self.factor.shape:
            raise ValueError(f"forecast has {forecast.pos_mean.shape[1]} horizons, the scale "
                             f"{self.factor.shape[0]}")

        def scaled(v: np.ndarray | None) -> np.ndarray | None:
            return None if v is None else v * self.factor

        return Forecast(pos_mean=forecast.pos_mean, pos_var=scaled(forecast.pos_var),
                        vel_mean=forecast.vel_mean, att_mean=forecast.att_mean,
                        pos_var_epistemic=scaled(forecast.pos_var_epistemic),
                        pos_var_aleatoric=scaled(forecast.pos_var_aleatoric))
