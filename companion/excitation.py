"""Null-space excitation and the vehicle clock it runs on (pure, no I/O).

Three pieces, all plain functions and small classes:

- :func:`null_space_pattern` computes the per-rotor pattern ``n`` from the
  roll / pitch / thrust rows of a layout's allocation matrix (SVD), so the same
  code serves quad-, hexa- and octocopters (docs/METHOD.md, "Null-space excitation");
  it lives in :mod:`companion.diagnosis.config`, shared with the diagnosis
  default and the emulator's batch bench, and is re-exported here.
- :class:`ExcitationConfig` and :func:`excitation_offsets` give the offsets
  ``u(t) = a * ramp(t) * sin(2 pi f_e (t - t0)) * n / max|n|`` at a *vehicle*
  time ``t``, with raised-cosine ramps at both ends.
- :class:`VehicleClock` estimates the vehicle's boot time at a local instant
  from the timestamped reports, so the offsets follow the vehicle's clock:
  unchanged against an emulator at ``--speedup 10`` and robust to a jittery
  radio link.

Notes
-----
The lock-in takes its reference phase from the commands the vehicle reports
as applied (ACTUATOR_OUTPUT_STATUS), not from this module. What the excitation
must guarantee is a clean sinusoid at ``f_e`` *in vehicle time*: a constant
transport delay only shifts the phase, which the lock-in absorbs, but a clock
running at the wrong rate would put the excitation at the wrong frequency
(at ``--speedup 10`` a local-clock sine would reach the vehicle at 0.5 Hz).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from companion.diagnosis.config import null_space_pattern
from companion.errors import ConfigError

__all__ = [
    "QUAD_X_ROWS",
    "ExcitationConfig",
    "VehicleClock",
    "excitation_offsets",
    "null_space_pattern",
    "ramp_gain",
]

#: Roll, pitch and thrust rows of the quad-X allocation in the motor order of docs/INTERFACES.md
#: (1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW), arm
#: projection normalised to 1 (the null space does not depend on it).
QUAD_X_ROWS: tuple[tuple[float, ...], ...] = (
    (-1.0, +1.0, +1.0, -1.0),
    (+1.0, -1.0, +1.0, -1.0),
    (1.0, 1.0, 1.0, 1.0),
)


@dataclass(frozen=True)
class ExcitationConfig:
    """Excitation parameters (docs/METHOD.md, "Null-space excitation").

    Attributes
    ----------
    frequency_hz
        ``f_e``, above the vehicle's motion bandwidth, inside the motor/ESC one.
    amplitude
        ``a``, peak per-rotor offset in normalised command units (the largest
        offset ever sent; the vehicle clips at DIAG_MAX_AMP, default 0.08).
    ramp_s
        Raised-cosine ramp-in and ramp-out duration [vehicle s].
    pattern
        Per-rotor pattern ``n / max|n|`` (see :func:`null_space_pattern`).
    """

    frequency_hz: float = 5.0
    amplitude: float = 0.013
    ramp_s: float = 1.0
    pattern: tuple[float, ...] = (1.0, 1.0, -1.0, -1.0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.frequency_hz) and self.frequency_hz > 0):
            raise ConfigError(f"excitation frequency must be > 0 Hz, got {self.frequency_hz}")
        if not (math.isfinite(self.amplitude) and 0 < self.amplitude <= 0.2):
            raise ConfigError(
                f"excitation amplitude must be in (0, 0.2] (normalised), got {self.amplitude}"
            )
        if not (math.isfinite(self.ramp_s) and self.ramp_s >= 0):
            raise ConfigError(f"excitation ramp must be >= 0 s, got {self.ramp_s}")
        if not self.pattern or max(abs(x) for x in self.pattern) != 1.0:
            raise ConfigError("excitation pattern must be normalised to max|n| = 1")

    @classmethod
    def for_layout(
        cls, rows: Sequence[Sequence[float]] = QUAD_X_ROWS, **kwargs: float
    ) -> ExcitationConfig:
        """Config whose pattern is the null space of ``rows`` (default quad-X)."""
        return cls(pattern=null_space_pattern(rows), **kwargs)


def ramp_gain(elapsed_s: float, ramp_s: float) -> float:
    """Raised-cosine ramp from 0 to 1 over ``ramp_s``; 0 before, 1 after.

    Notes
    -----
    ``0.5 * (1 - cos(pi * tau / T))`` has zero slope at both ends, so switching
    the excitation on or off puts no step into the motor commands.
    """
    if elapsed_s <= 0.0:
        return 0.0
    if ramp_s <= 0.0 or elapsed_s >= ramp_s:
        return 1.0
    return 0.5 * (1.0 - math.cos(math.pi * elapsed_s / ramp_s))


def excitation_offsets(
    config: ExcitationConfig,
    time_s: float,
    start_s: float,
    stop_s: float,
) -> tuple[float, ...]:
    """Per-rotor offsets at vehicle time ``time_s``.

    Parameters
    ----------
    config
        Frequency, amplitude, ramp and pattern.
    time_s
        Vehicle time at which the offsets apply [s].
    start_s
        Vehicle time of the excitation's start (phase origin, ramp-in begins).
    stop_s
        Vehicle time at which the excitation has ramped back to zero
        (ramp-out ends here).

    Returns
    -------
    tuple of float
        ``a * ramp(t) * sin(2 pi f_e (t - start_s)) * n``; all zeros outside
        ``[start_s, stop_s]``. Never exceeds ``a`` in magnitude.
    """
    gain = min(
        ramp_gain(time_s - start_s, config.ramp_s), ramp_gain(stop_s - time_s, config.ramp_s)
    )
    if gain <= 0.0:
        return tuple(0.0 for _ in config.pattern)
    s = math.sin(2.0 * math.pi * config.frequency_hz * (time_s - start_s))
    scale = config.amplitude * gain * s
    return tuple(scale * n for n in config.pattern)


class VehicleClock:
    """Estimate of the vehicle's boot time at a local (companion) instant.

    Each timestamped report pairs a vehicle time ``time_s`` with the local
    receipt time ``received_s``. Transport delay is never negative, so the
    vehicle clock at receipt is at least ``time_s``; the estimate is the upper
    envelope over recent reports, ``max_k(time_k + rate * (now - received_k))``,
    i.e. it trusts the least-delayed reports. The rate (vehicle seconds per
    local second: 1 live, 10 at ``--speedup 10``) is a least-squares slope
    through those least-delayed points.

    The envelope is capped at ``latest + rate * (now - its receipt + margin_s)``
    (``latest`` the newest vehicle time seen): on a steady clock the cap only
    bites when the newest report came unusually late (costing < ``margin_s``),
    but it stops the envelope from running ahead of a clock that advances in
    bursts, as an emulator's does when the machine cannot keep its speedup
    (measured against the live emulator at ``--speedup 4`` on a loaded 2-core
    machine: prediction spread 36 ms without the cap, 12 ms with it; on a
    steady clock with 5 ms mean exponential jitter: 0.04 ms and 0.8 ms).

    Parameters
    ----------
    bin_s
        Local-time bin width; each bin keeps its least-delayed report.
    window_bins
        Number of bins kept for the rate fit (1 s by default).
    envelope_bins
        Number of most recent closed bins the envelope uses (0.2 s by default:
        short, so a rate error extrapolates over little time).
    margin_s
        Cap margin [local s] (see above).
    nominal_rate
        Rate assumed until enough history exists for a fit.
    reboot_jump_s, reboot_reports
        ``reboot_reports`` consecutive vehicle times this far behind the
        latest one mean the vehicle rebooted: the history is dropped and
        :meth:`observe` returns True. Fewer are late packets, ignored.

    Notes
    -----
    The output never goes backwards (it is clamped to the last value
    returned) except across a detected reboot, and it is O(1) per report, so
    feeding it every 250 Hz ESC and actuator report at 10x speedup costs
    little. Bins age out, so the estimate follows a vehicle whose rate drifts
    (an emulator falling behind its speedup on a busy machine).
    """

    def __init__(
        self,
        bin_s: float = 0.05,
        window_bins: int = 20,
        envelope_bins: int = 4,
        margin_s: float = 0.003,
        nominal_rate: float = 1.0,
        reboot_jump_s: float = 1.0,
        reboot_reports: int = 3,
    ) -> None:
        if bin_s <= 0 or window_bins < 3 or nominal_rate <= 0 or envelope_bins < 1:
            raise ConfigError(
                "VehicleClock needs bin_s > 0, window_bins >= 3, envelope_bins >= 1,"
                " nominal_rate > 0"
            )
        self._bin_s = bin_s
        self._envelope_bins = envelope_bins
        self._margin_s = margin_s
        self._latest_rcv_s = 0.0
        self._nominal_rate = nominal_rate
        self._reboot_jump_s = reboot_jump_s
        self._bins: deque[tuple[float, float]] = deque(maxlen=window_bins)
        self._current: tuple[float, float] | None = None
        self._current_bin = -1
        self._rate = nominal_rate
        self._latest_time_s = -math.inf
        self._last_out: float | None = None
        self._behind = 0
        self._reboot_reports = reboot_reports
        self._env_closed = -math.inf

    @property
    def rate(self) -> float:
        """Current estimate of vehicle seconds per local second."""
        return self._rate

    @property
    def latest_time_s(self) -> float | None:
        """Largest vehicle timestamp seen since the last reset (None if none)."""
        return None if self._latest_time_s == -math.inf else self._latest_time_s

    def reset(self) -> None:
        """Forget everything (vehicle reboot)."""
        self._bins.clear()
        self._current = None
        self._current_bin = -1
        self._rate = self._nominal_rate
        self._latest_time_s = -math.inf
        self._last_out = None
        self._env_closed = -math.inf

    def observe(self, received_s: float, time_s: float) -> bool:
        """Take one timestamped report; True if it reveals a vehicle reboot."""
        if not (math.isfinite(received_s) and math.isfinite(time_s)):
            return False
        rebooted = False
        if time_s < self._latest_time_s - self._reboot_jump_s:
            # One very late packet is not a reboot; a run of them is.
            self._behind += 1
            if self._behind < self._reboot_reports:
                return False
            self.reset()
            rebooted = True
        self._behind = 0
        if time_s > self._latest_time_s:
            self._latest_time_s = time_s
            self._latest_rcv_s = received_s
        b = math.floor(received_s / self._bin_s)
        if b != self._current_bin:
            if self._current is not None:
                self._bins.append(self._current)
                self._refit()
            self._current_bin = b
            self._current = (received_s, time_s)
        else:
            cur = self._current
            assert cur is not None
            # Least delayed = largest vehicle time for its receipt instant.
            if time_s - self._rate * received_s > cur[1] - self._rate * cur[0]:
                self._current = (received_s, time_s)
        return rebooted

    def _refit(self) -> None:
        self._refit_rate()
        rate = self._rate
        bins = self._bins
        k = min(self._envelope_bins, len(bins))
        self._env_closed = max(bins[-i][1] - rate * bins[-i][0] for i in range(1, k + 1))

    def _refit_rate(self) -> None:
        n = len(self._bins)
        if n < 3:
            return
        span = self._bins[-1][0] - self._bins[0][0]
        if span < 2.0 * self._bin_s:
            return
        mr = sum(p[0] for p in self._bins) / n
        mt = sum(p[1] for p in self._bins) / n
        sxx = sum((p[0] - mr) ** 2 for p in self._bins)
        sxy = sum((p[0] - mr) * (p[1] - mt) for p in self._bins)
        if sxx > 0:
            slope = sxy / sxx
            if slope > 0 and math.isfinite(slope):
                self._rate = slope

    def now(self, now_s: float) -> float | None:
        """Estimated vehicle time at local time ``now_s``; None before any report."""
        cur = self._current
        if cur is None:
            return None
        # Envelope max_k(t_k - rate r_k) of the closed bins is cached at each
        # bin close; only the open bin is compared here: O(1) per query.
        rate = self._rate
        env = max(self._env_closed, cur[1] - rate * cur[0])
        est = env + rate * now_s
        cap = self._latest_time_s + rate * (now_s - self._latest_rcv_s + self._margin_s)
        if cap < est:
            est = cap
        if self._last_out is not None and est < self._last_out:
            est = self._last_out
        self._last_out = est
        return est
