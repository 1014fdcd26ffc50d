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
ESC is refreshed at ``rate`` Hz, ESC ``i`` at ``anchor + (k n + i) / (n rate)``);
the telemetry builders only read. Pure: no clock.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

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
    """Per-ESC telemetry refreshed one ESC at a time.

    Parameters
    ----------
    n_escs
        Number of ESCs polled in turn.
    rate_hz
        Refresh rate of each ESC [Hz] (> 0).
    first
        A sample that fills every ESC at once (the state at boot or at a rate change).
    """

    def __init__(self, n_escs: int, rate_hz: float, first: EscSampleLike) -> None:
        if not rate_hz > 0.0:
            raise ValueError(f"ESC refresh rate must be positive, got {rate_hz}")
        self.n_escs = n_escs
        self.rate_hz = float(rate_hz)
        self._next = 0
        self._readings = [self._reading(first, i, None) for i in range(n_escs)]
        self._charge_as: list[float | None] = [None] * n_escs

    @property
    def poll_interval_s(self) -> float:
        """Time between two polls (of successive ESCs) [s]: ``1 / (n rate)``."""
        return 1.0 / (self.n_escs * self.rate_hz)

    @property
    def readings(self) -> tuple[EscReading, ...]:
        """Every ESC's last reading, ESC 1 first."""
        return tuple(self._readings)

    @property
    def next_index(self) -> int:
        """Index (0-based) of the ESC the next poll refreshes."""
        return self._next

    @property
    def newest_time_s(self) -> float:
        """Time of the most recent refresh of any ESC [s]."""
        return max(r.time_s for r in self._readings)

    def poll(
        self,
        sample: EscSampleLike,
        average: tuple[Sequence[float], Sequence[float]] | None = None,
    ) -> int:
        """Refresh the next ESC in turn from ``sample`` (taken now); return its index.

        ``average`` is ``(charge since boot [A s], current now [A])`` per ESC,
        noise-free: the reported current becomes the mean since this ESC's
        previous refresh, with the sample's noise on top. None: a point sample.
        """
        i = self._next
        previous = self._readings[i]
        mean_a: float | None = None
        if average is not None:
            charge_as, now_a = float(average[0][i]), float(average[1][i])
            last = self._charge_as[i]
            dt_s = float(sample.time_s) - previous.time_s
            if last is not None and dt_s > 0.0:
                mean_a = float(sample.current_a[i]) - now_a + (charge_as - last) / dt_s
            self._charge_as[i] = charge_as
        self._readings[i] = self._reading(sample, i, previous, mean_a)
        self._next = (i + 1) % self.n_escs
        return i

    @staticmethod
    def _reading(
        sample: EscSampleLike, i: int, previous: EscReading | None, mean_a: float | None = None
    ) -> EscReading:
        current = float(sample.current_a[i]) if mean_a is None else mean_a
        consumed, count = 0.0, 1
        if previous is not None:
            dt_h = max(0.0, sample.time_s - previous.time_s) / 3600.0
            consumed = previous.consumed_mah + 1000.0 * current * dt_h
            count = (previous.count + 1) % 65536
        return EscReading(
            time_s=float(sample.time_s),
            rpm=float(sample.rpm[i]),
            voltage_v=float(sample.voltage_v[i]),
            current_a=current,
            temperature_c=float(sample.temperature_c[i]),
            consumed_mah=consumed,
            count=count,
        )
