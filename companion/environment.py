"""The air a session flew in: density from the barometer, or from altitude (pure).

The steady-state levels the diagnosis watches (hover speed, P / w^3, the
lock-in common mode) move with air density and mass as much as faults on all
rotors do: thrust is ``kT (rho / rho0) w^2``, so the hover speed goes as
``sqrt(m g / (n kT rho / rho0))``. The companion records each session's air
density beside its bus voltage and ESC temperatures so that a vehicle's
healthy history can be fitted against it (docs/METHOD.md, "Environment").

Formulas (dry air, ISA troposphere, ICAO Doc 7488 / ISO 2533):

- ``rho = p / (R T)``, R = 287.05 J/(kg K), T in kelvin;
- ``p = 101325 (1 - 2.25577e-5 h)^5.25588`` Pa at pressure altitude h [m];
- ``T = 15 - 0.0065 h`` degC, the ISA temperature at h.

No I/O, no clock: floats in, floats out.
"""

from __future__ import annotations

import math

__all__ = [
    "DRY_AIR_GAS_CONSTANT_J_KG_K",
    "ISA_LAPSE_RATE_K_PER_M",
    "ISA_SEA_LEVEL_DENSITY_KG_M3",
    "ISA_SEA_LEVEL_PRESSURE_PA",
    "ISA_SEA_LEVEL_TEMPERATURE_C",
    "air_density_kg_m3",
    "density_from_altitude_kg_m3",
    "isa_pressure_pa",
    "session_air_density_kg_m3",
]

#: ISA sea-level pressure [Pa] (ICAO Doc 7488).
ISA_SEA_LEVEL_PRESSURE_PA = 101325.0
#: ISA sea-level temperature [degC] (ICAO Doc 7488).
ISA_SEA_LEVEL_TEMPERATURE_C = 15.0
#: ISA troposphere lapse rate [K/m] (ICAO Doc 7488).
ISA_LAPSE_RATE_K_PER_M = 0.0065
#: Specific gas constant of dry air [J/(kg K)] (R* / M = 8.31446 / 0.0289644).
DRY_AIR_GAS_CONSTANT_J_KG_K = 287.05
#: ISA sea-level density [kg/m^3] from the formulas here (1.2250).
ISA_SEA_LEVEL_DENSITY_KG_M3 = ISA_SEA_LEVEL_PRESSURE_PA / (
    DRY_AIR_GAS_CONSTANT_J_KG_K * (ISA_SEA_LEVEL_TEMPERATURE_C + 273.15)
)
_KELVIN = 273.15
_ISA_K_PER_M = 2.25577e-5
_ISA_EXPONENT = 5.25588
#: The ISA law holds in the troposphere (to 11 km); below -500 m nothing flies.
_ALTITUDE_RANGE_M = (-500.0, 11000.0)


def air_density_kg_m3(pressure_pa: float, temperature_c: float) -> float:
    """Dry-air density [kg/m^3] from static pressure [Pa] and air temperature [degC].

    Returns NaN unless the pressure is positive and the temperature above
    absolute zero (both finite).
    """
    t_k = temperature_c + _KELVIN
    if not (math.isfinite(pressure_pa) and pressure_pa > 0.0 and math.isfinite(t_k) and t_k > 0):
        return math.nan
    return pressure_pa / (DRY_AIR_GAS_CONSTANT_J_KG_K * t_k)


def isa_pressure_pa(altitude_m: float) -> float:
    """ISA static pressure [Pa] at ``altitude_m`` (NaN outside -500 .. 11000 m or non-finite)."""
    lo, hi = _ALTITUDE_RANGE_M
    if not (math.isfinite(altitude_m) and lo <= altitude_m <= hi):
        return math.nan
    return float(ISA_SEA_LEVEL_PRESSURE_PA * (1.0 - _ISA_K_PER_M * altitude_m) ** _ISA_EXPONENT)


def density_from_altitude_kg_m3(altitude_m: float, temperature_c: float | None = None) -> float:
    """Density [kg/m^3] at ``altitude_m`` (AMSL) in the standard atmosphere.

    The fallback without a barometer: ISA pressure at the altitude, and the
    measured ``temperature_c`` when there is one, else the ISA temperature there.
    Weather moves the real pressure by a few percent around it. NaN when the
    altitude is unusable.
    """
    p = isa_pressure_pa(altitude_m)
    t = (
        ISA_SEA_LEVEL_TEMPERATURE_C - ISA_LAPSE_RATE_K_PER_M * altitude_m
        if temperature_c is None or not math.isfinite(temperature_c)
        else temperature_c
    )
    return air_density_kg_m3(p, t)


def session_air_density_kg_m3(
    pressure_pa: float | None,
    temperature_c: float | None,
    altitude_m: float | None = None,
) -> tuple[float, str] | None:
    """A session's air density and where it came from, or None when nothing tells.

    Parameters
    ----------
    pressure_pa, temperature_c
        Mean barometer pressure [Pa] and air temperature [degC] (SCALED_PRESSURE),
        None or NaN when not received.
    altitude_m
        Altitude AMSL [m] (e.g. the home altitude), the fallback.

    Returns
    -------
    tuple[float, str] or None
        ``(density_kg_m3, source)`` with source ``"baro"`` (pressure and
        temperature), ``"baro_isa_temperature"`` (pressure, ISA temperature of
        the pressure altitude) or ``"altitude"`` (standard atmosphere at
        ``altitude_m``); None without any.
    """
    t_ok = temperature_c is not None and math.isfinite(temperature_c)
    if pressure_pa is not None and math.isfinite(pressure_pa) and pressure_pa > 0.0:
        if t_ok:
            assert temperature_c is not None
            rho = air_density_kg_m3(pressure_pa, temperature_c)
            if math.isfinite(rho):
                return rho, "baro"
        ratio = float((pressure_pa / ISA_SEA_LEVEL_PRESSURE_PA) ** (1.0 / _ISA_EXPONENT))
        h = (1.0 - ratio) / _ISA_K_PER_M
        t_isa = ISA_SEA_LEVEL_TEMPERATURE_C - ISA_LAPSE_RATE_K_PER_M * h
        rho = air_density_kg_m3(pressure_pa, t_isa)
        if math.isfinite(rho):
            return rho, "baro_isa_temperature"
    if altitude_m is not None:
        rho = density_from_altitude_kg_m3(altitude_m, temperature_c if t_ok else None)
        if math.isfinite(rho):
            return rho, "altitude"
    return None
