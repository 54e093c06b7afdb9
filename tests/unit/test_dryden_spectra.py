"""Dryden filter output vs the MIL-HDBK-1797 / MIL-F-8785C formulas (uam_pinn.sim.turbulence).

Analytic one-sided PSDs in the frequency f (Hz), from the Dryden forms with T = L / V,
omega = 2 pi f (written out here, not taken from the code):
  u:    Phi_u(f) = 4 sigma^2 T / (1 + (omega T)^2)
  v, w: Phi(f)   = 2 sigma^2 T (1 + 3 (omega T)^2) / (1 + (omega T)^2)^2
(both integrate to sigma^2 over f in [0, inf)). A long filtered sequence at fixed (V, h, W20)
is compared with them by Welch's method over the band omega T in [0.5, 3] (where the estimate has
enough averages), and its variance with sigma^2. Speeds: hover (0 ft/s, so the W20
log-profile floor sets V), transition (85 ft/s) and cruise (200 ft/s) at 300 ft, W20 = 30 kt.
Tolerances: band-mean PSD ratio within 10 %, variance within 10 % (estimates from ~250-1500
correlation times; the statistical spread is a few %).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import welch

from uam_pinn.sim.turbulence import DrydenFilter

KT = 1852.0 / 3600.0 / 0.3048
H, W20 = 300.0, 30.0 * KT
DT = 0.05


def _sigma_length(h: float, w20: float):
    s = 0.177 + 0.000823 * h
    sw = 0.1 * w20
    return np.array([sw / s ** 0.4, sw / s ** 0.4, sw]), np.array([h / s ** 1.2, h / s ** 1.2, h])


@pytest.mark.parametrize("v", [0.0, 85.0, 200.0])
def test_variance_and_psd_match_dryden(v: float) -> None:
    n_runs, n = 8, 60000
    filt = DrydenFilter(n_runs, DT)
    rng = np.random.default_rng(5)
    filt.reset(rng.standard_normal((n_runs, 5)))
    coeff = filt.coefficients(np.full(n_runs, v), np.full(n_runs, H), np.full(n_runs, W20))
    out = np.empty((n, n_runs, 3))
    for k in range(n):
        out[k] = filt.advance(rng.standard_normal((n_runs, 5)), coeff)
    sigma, length = _sigma_length(H, W20)
    # Speed through the frozen field: the airspeed, floored by the W20 log profile at h.
    v_eff = max(v, W20 * np.log(H / 0.15) / np.log(20.0 / 0.15))
    np.testing.assert_allclose(out.reshape(-1, 3).std(axis=0), sigma, rtol=0.10)
    for c in range(3):
        tc = length[c] / v_eff
        f, p = welch(out[:, :, c], fs=1.0 / DT, nperseg=min(n // 4, int(32 * tc / DT)), axis=0)
        p = p.mean(axis=1)
        om_t = 2 * np.pi * f * tc
        if c == 0:
            ref = 4 * sigma[c] ** 2 * tc / (1 + om_t ** 2)
        else:
            ref = 2 * sigma[c] ** 2 * tc * (1 + 3 * om_t ** 2) / (1 + om_t ** 2) ** 2
        band = (om_t > 0.5) & (om_t < 3.0) & (f < 0.2 / DT)
        assert band.sum() >= 5
        assert np.mean(p[band] / ref[band]) == pytest.approx(1.0, abs=0.10), (c, v)
