"""ESC telemetry refreshed round-robin, as DShot / BLHeli telemetry is.

Real ESC telemetry does not arrive for every ESC at every instant: the flight
controller polls one ESC at a time (ArduPilot's AP_BLHeli asks each ESC in turn
at SERVO_BLH_TRATE Hz per ESC, libraries/AP_BLHeli/AP_BLHeli.cpp; PX4's DShot
driver requests telemetry from one motor per cycle, src/drivers/dshot/DShot.cpp),
and what is streamed in between repeats the last values of each ESC.

The current an ESC reports is its mean since its previous report, not a point
sample: ESC current sensing is filtered (BLHeli_32 and AM32 average the shunt
reading between telemetry frames). A point sample every 1/rate s would alias the
motor command's high-frequency content (the steps of a 50-60 Hz setpoint stream,
the rate loop's output) onto the excitation frequency, differently for each ESC
since each is polled at its own phase; measured on the ardupilot personality
with point samples: the 5 Hz current response of four identical rotors spread
over 0.57-0.94 A while their speed responses agreed within 1 %.

:class:`EscRoundRobin` holds those values. The MAVLink face calls
:meth:`EscRoundRobin.poll` at every poll instant (``n * rate`` per second, so each
ESC is refreshed at ``rate`` Hz, ESC ``i`` at ``anchor + (k n + i) / (n rate)``;
``rate`` per second when a model refreshes every ESC at once); the telemetry
builders only read. Pure: no clock.

What a refresh reports is not computed here: :class:`EscRoundRobin` drives the
one ESC telemetry model of :mod:`sitl_sim.esc_telemetry`
(:class:`~sitl_sim.esc_telemetry.EscTelemetryCore`, one vehicle) that the batch
campaign runs over whole records, so a preset's quanta, slow EDT current
frames and low-pass are the same in both (docs/TELEMETRY.md). The default model
is today's live one: round robin, mean current, no quanta (the personalities'
message builders round to their wire formats, ESC_TELEMETRY_1_TO_4's cA and
cV; ESC_STATUS carries floats).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sitl_sim.esc_telemetry import EscTelemetryCore, EscTelemetryModel

__all__ = ["EscReading", "EscRoundRobin", "EscSampleLike"]


class EscSampleLike(Protocol):
    """What a vehicle's ESC sample offers (:class:`sitl_sim.vehicle.EscSample`)."""

    @property
    def time_s(self) -> float: ...
    @property
    def rpm(self) -> tuple[float, ...]: ...
    @property
    def voltage_v(self) -> tuple[float, ...]: ...
    @property
    def current_a(self) -> tuple[float, ...]: ...
    @property
    def temperature_c(self) -> tuple[float, ...]: ...


@dataclass(frozen=True)
class EscReading:
    """One ESC's last telemetry, as held between its refreshes.

    Attributes
    ----------
    time_s
        Simulated time of the refresh [s].
    rpm, voltage_v, current_a, temperature_c
        Values at that refresh (noise preset applied).
    consumed_mah
        Charge drawn by this ESC since boot [mAh], integrated at its refreshes.
    count
        Refreshes of this ESC so far (ESC_TELEMETRY ``count``, wraps at 65536).
    """

    time_s: float
    rpm: float
    voltage_v: float
    current_a: float
    temperature_c: float
    consumed_mah: float
    count: int


class EscRoundRobin:
    """Per-ESC telemetry refreshed one ESC at a time (or all at once, per the model).

    Parameters
    ----------
    n_escs
        Number of ESCs polled in turn.
    rate_hz
        Refresh rate of each ESC [Hz] (> 0).
    first
        A sample that fills every ESC at once (the state at boot or at a rate change).
    model
        The telemetry model (:data:`sitl_sim.esc_telemetry.TELEMETRY_PRESETS`);
        its refresh rate and stamps are the face's (``rate_hz``; the links), the
        rest applies. Default: round robin, mean current, no quanta.
    """

    def __init__(
        self,
        n_escs: int,
        rate_hz: float,
        first: EscSampleLike,
        model: EscTelemetryModel | None = None,
    ) -> None:
        if not rate_hz > 0.0:
            raise ValueError(f"ESC refresh rate must be positive, got {rate_hz}")
        self.n_escs = n_escs
        self.rate_hz = float(rate_hz)
        self.model = EscTelemetryModel(esc_rate_hz=self.rate_hz) if model is None else model
        self._core = EscTelemetryCore(
            self.model,
            self.rate_hz,
            float(first.time_s),
            _row(first.rpm),
            _row(first.current_a),
            _row(first.voltage_v),
        )
        # What the core does not model: temperature (refreshed with the speed) and
        # the consumed charge, integrated at each ESC's refreshes.
        self._temperature_c = [float(first.temperature_c[i]) for i in range(n_escs)]
        self._consumed_mah = [0.0] * n_escs
        self._readings: tuple[EscReading, ...] | None = None

    @property
    def poll_interval_s(self) -> float:
        """Time between two polls [s]: ``1 / (n rate)`` in a round robin, else ``1 / rate``."""
        if self._core.round_robin:
            return 1.0 / (self.n_escs * self.rate_hz)
        return 1.0 / self.rate_hz

    @property
    def readings(self) -> tuple[EscReading, ...]:
        """Every ESC's last reading, ESC 1 first."""
        if self._readings is None:
            c = self._core
            rpm, volt, cur = c.rpm[0].tolist(), c.voltage_v[0].tolist(), c.current_a[0].tolist()
            state = [c.esc_state(i) for i in range(self.n_escs)]
            self._readings = tuple(
                EscReading(
                    time_s=state[i][1],
                    rpm=rpm[i],
                    voltage_v=volt[i],
                    current_a=cur[i],
                    temperature_c=self._temperature_c[i],
                    consumed_mah=self._consumed_mah[i],
                    count=state[i][0],
                )
                for i in range(self.n_escs)
            )
        return self._readings

    @property
    def next_index(self) -> int:
        """Index (0-based) of the ESC the next poll refreshes."""
        return self._core.next_index

    @property
    def newest_time_s(self) -> float:
        """Time of the most recent refresh of any ESC [s]."""
        return max(self._core.esc_state(i)[1] for i in range(self.n_escs))

    def poll(
        self,
        sample: EscSampleLike,
        average: tuple[Sequence[float], Sequence[float]] | None = None,
    ) -> int | None:
        """Refresh the next ESC in turn (or every ESC) from ``sample`` (taken now).

        ``average`` is ``(charge since boot [A s], current now [A])`` per ESC,
        noise-free: the reported current becomes the mean since this ESC's
        previous refresh, with the sample's noise on top. None: a point sample.
        Returns the ESC refreshed, None when every ESC was.
        """
        core = self._core
        t_s = float(sample.time_s)
        refreshed = (core.next_index,) if core.round_robin else tuple(range(self.n_escs))
        before_s = [core.esc_state(e)[1] for e in refreshed]
        i = core.poll(
            t_s,
            sample.rpm,
            sample.current_a,
            sample.voltage_v,
            None if average is None else average[1],
            None if average is None else average[0],
        )
        cur = core.current_a[0].tolist()
        # Consumed charge: the reported current over the time since the ESC's
        # previous refresh (the live path's rule before the shared model).
        for e, last_s in zip(refreshed, before_s, strict=True):
            dt_h = max(0.0, t_s - last_s) / 3600.0
            self._consumed_mah[e] += 1000.0 * cur[e] * dt_h
            self._temperature_c[e] = float(sample.temperature_c[e])
        self._readings = None
        return i


def _row(values: Sequence[float]) -> np.ndarray:  # type: ignore[type-arg]
    """One vehicle's per-ESC values as the core's (1, n)."""
    return np.asarray(values, dtype=float).reshape(1, -1)
