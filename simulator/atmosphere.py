"""1976 US Standard Atmosphere, troposphere and lower stratosphere (spec vfa-model.md, "Atmosphere").

Geometric altitude is converted to geopotential altitude with Earth radius 20,926,476 ft; the
layer above 36,089.239 ft (geopotential) is isothermal at 389.97 R. Written with plain
arithmetic and an injectable ``exp`` (:func:`density_function`) so that the one definition serves the
Python model, its complex-step differentiation (``cmath.exp``) and the compiled plant
(``simulator.kernels``, which compiles the ``math.exp`` closure with numba).
"""

from __future__ import annotations

import math
from collections.abc import Callable

EARTH_RADIUS_FT = 20_926_476.0
GAS_CONSTANT_FT2_S2_R = 1716.55
STANDARD_GRAVITY_FT_S2 = 32.17405
SEA_LEVEL_TEMPERATURE_R = 518.67
SEA_LEVEL_PRESSURE_LBF_FT2 = 2116.22
TROPOSPHERE_LAPSE_R_PER_FT = -0.00356616
TROPOPAUSE_GEOPOTENTIAL_FT = 36_089.239
STRATOSPHERE_TEMPERATURE_R = 389.97
STRATOSPHERE_TOP_GEOPOTENTIAL_FT = 65_616.798

_TROPOPAUSE_PRESSURE = SEA_LEVEL_PRESSURE_LBF_FT2 * (
    STRATOSPHERE_TEMPERATURE_R / SEA_LEVEL_TEMPERATURE_R
) ** (-STANDARD_GRAVITY_FT_S2 / (TROPOSPHERE_LAPSE_R_PER_FT * GAS_CONSTANT_FT2_S2_R))


def geopotential_altitude_ft(geometric_altitude_ft):
    """h_gp = R_e h / (R_e + h)."""
    return EARTH_RADIUS_FT * geometric_altitude_ft / (EARTH_RADIUS_FT + geometric_altitude_ft)


def density_function(exp: Callable) -> Callable:
    """The air density (slug/ft^3) at a geometric altitude in [0, 65,617 ft geopotential], as a
    function of the altitude alone, with this ``exp`` (``math.exp``, or ``cmath.exp`` for complex step).

    The layer is chosen on the real part so that a complex-step perturbation stays in it (``.real`` of
    a float is the float itself). Plain arithmetic on module constants: numba compiles it as it is.
    """

    def density(geometric_altitude_ft):
        h_gp = EARTH_RADIUS_FT * geometric_altitude_ft / (EARTH_RADIUS_FT + geometric_altitude_ft)   # geopotential
        if h_gp.real <= TROPOPAUSE_GEOPOTENTIAL_FT:
            temperature = SEA_LEVEL_TEMPERATURE_R + TROPOSPHERE_LAPSE_R_PER_FT * h_gp
            pressure = SEA_LEVEL_PRESSURE_LBF_FT2 * (temperature / SEA_LEVEL_TEMPERATURE_R) ** (
                -STANDARD_GRAVITY_FT_S2 / (TROPOSPHERE_LAPSE_R_PER_FT * GAS_CONSTANT_FT2_S2_R)
            )
        else:
            temperature = STRATOSPHERE_TEMPERATURE_R
            pressure = _TROPOPAUSE_PRESSURE * exp(
                -STANDARD_GRAVITY_FT_S2 * (h_gp - TROPOPAUSE_GEOPOTENTIAL_FT)
                / (GAS_CONSTANT_FT2_S2_R * STRATOSPHERE_TEMPERATURE_R)
            )
        return pressure / (GAS_CONSTANT_FT2_S2_R * temperature)

    return density


def density_slug_ft3(geometric_altitude_ft, exp: Callable = math.exp):
    """Air density (slug/ft^3) at a geometric altitude in [0, 65,617 ft geopotential]
    (:func:`density_function` with this ``exp``)."""
    return density_function(exp)(geometric_altitude_ft)


def altitude_in_range(geometric_altitude_ft: float) -> bool:
    """True where this two-layer atmosphere is defined."""
    return (
        math.isfinite(geometric_altitude_ft)
        and geometric_altitude_ft >= 0.0
        and geopotential_altitude_ft(geometric_altitude_ft) <= STRATOSPHERE_TOP_GEOPOTENTIAL_FT
    )
