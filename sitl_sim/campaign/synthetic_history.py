"""Synthetic vehicle histories made with the environment model's own physics.

Per session: air temperature N(15, temp_std) degC and pressure altitude
N(200, alt_std) m give the ISA density (docs/METHOD.md, "Environment"); the
bus voltage is uniform over a 4S pack's 14.8-16.8 V, the ESC temperature the
air's + 10 K + N(0, 3 K). The indicators follow the physics the model fixes
(hover speed: -1/2 on ln rho, +1/2 on ln total mass; P/w^3: +1 on ln rho)
plus the free slopes it has to fit (voltage, temperature) and a residual noise:
0.4 % on the hover speed, 1 % on P/w^3 and on the lock-in CM by default. The
noise levels are assumptions of this synthetic study, not measurements.

With ``ac_dc=True`` the sessions also carry the current AC/DC ratio: +0.045 on
ln rho (fitted on the emulator's healthy histories), -0.5 on ln total mass (an
assumption: the mean current goes as the mass, the drag part of its lock-in
amplitude as its square root), 0.4 % noise (the emulator's, realistic preset).

Used by the history test's unit tests and ``benchmarks/history_study.py``;
imports of the service only ``companion.environment_model`` (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math

import numpy as np

from companion.environment_model import RHO0_KG_M3, HistorySession

__all__ = ["DAY_S", "T0_S", "history", "isa_density"]

DAY_S = 86400.0
T0_S = 1.7e9
M0_KG = 1.27


def isa_density(alt_m: np.ndarray, temp_c: np.ndarray) -> np.ndarray:
    """ISA pressure at ``alt_m`` and the ideal gas at ``temp_c`` [kg/m^3]."""
    p = 101325.0 * (1.0 - 2.25577e-5 * alt_m) ** 5.25588
    return np.asarray(p / (287.05 * (temp_c + 273.15)), dtype=float)


def history(
    rng: np.random.Generator,
    n: int = 40,
    *,
    step_at: int | None = None,
    speed_step: float = 0.0,
    p_w3_step: float = 0.0,
    payload_at: int | None = None,
    payload_kg: float = 0.127,
    declared: bool = True,
    temp_std: float = 8.0,
    alt_std: float = 300.0,
    speed_noise: float = 0.004,
    p_w3_noise: float = 0.01,
    cm_noise: float = 0.01,
    ac_dc: bool = False,
    ac_dc_step: float = 0.0,
    ac_dc_noise: float = 0.004,
) -> list[HistorySession]:
    """One vehicle's ``n`` sessions, a day apart (steps from ``step_at`` on)."""
    temp = 15.0 + temp_std * rng.standard_normal(n)
    alt = 200.0 + alt_std * rng.standard_normal(n)
    rho = isa_density(alt, temp)
    volt = rng.uniform(14.8, 16.8, n)
    t_esc = temp + 10.0 + 3.0 * rng.standard_normal(n)
    pay = np.zeros(n)
    if payload_at is not None:
        pay[payload_at:] = payload_kg
    lr = np.log(rho / RHO0_KG_M3)
    lm = np.log1p(pay / M0_KG)
    ln_speed = math.log(4528.0) - 0.5 * lr + 0.5 * lm + speed_noise * rng.standard_normal(n)
    copper = 0.0015 * (t_esc - 25.0)
    ln_p_w3 = -20.0 + lr + copper + 0.05 * np.log(volt) + p_w3_noise * rng.standard_normal(n)
    ln_cm = math.log(300.0) + 0.02 * np.log(volt) + cm_noise * rng.standard_normal(n)
    ln_ac = math.log(0.37) + 0.045 * lr - 0.5 * lm + ac_dc_noise * rng.standard_normal(n)
    if not ac_dc:
        ln_ac[:] = math.nan
    if step_at is not None:
        ln_speed[step_at:] += math.log1p(speed_step)
        ln_p_w3[step_at:] += math.log1p(p_w3_step)
        ln_ac[step_at:] += math.log1p(ac_dc_step)
    return [
        HistorySession(
            time_s=T0_S + DAY_S * i,
            ln_speed=float(ln_speed[i]),
            ln_p_w3=float(ln_p_w3[i]),
            ln_cm=float(ln_cm[i]),
            ln_current_ac_dc=float(ln_ac[i]),
            air_density_kg_m3=float(rho[i]),
            payload_kg=float(pay[i]) if declared else math.nan,
            bus_voltage_v=float(volt[i]),
            temperature_c=float(t_esc[i]),
        )
        for i in range(n)
    ]
