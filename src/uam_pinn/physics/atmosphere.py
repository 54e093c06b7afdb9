"""Standard-atmosphere density in the troposphere (GUAM units: ft, slug/ft^3)."""

from __future__ import annotations

from typing import Any

from uam_pinn.physics.backend import namespace
from uam_pinn.physics.constants import RHO_SEA_LEVEL

#: Standard lapse-rate exponent and coefficient of the ISA troposphere (h in ft).
_LAPSE_PER_FT = 6.8756e-6
_EXPONENT = 4.2559


def density(altitude_ft: Any) -> Any:
    """ISA troposphere density (slug/ft^3) at geometric altitude ``altitude_ft`` (ft, up).

    rho = rho0 (1 - 6.8756e-6 h)^4.2559, valid below 36,089 ft; altitudes below sea level are
    clamped to 0 ft so the result stays finite.
    """
    xp = namespace(altitude_ft)
    h = xp.clip(altitude_ft, 0.0, 36_000.0)
    return RHO_SEA_LEVEL * (1.0 - _LAPSE_PER_FT * h) ** _EXPONENT
