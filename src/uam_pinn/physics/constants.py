"""Physical constants and unit conversions (GUAM units: ft, slug, lbf, s, rad): one definition
each, imported by the simulator, the PINN loss and the data-set code."""

from __future__ import annotations

#: Standard gravity (ft/s^2), GUAM's value.
G_FTPS2 = 32.174
#: Sea-level standard density (slug/ft^3), the value GUAM uses.
RHO_SEA_LEVEL = 0.0023769
#: Knots to ft/s (1 kt = 1852 m/h, 1 ft = 0.3048 m).
KT_TO_FPS = 1852.0 / 3600.0 / 0.3048
