"""What a receiver of real ESC telemetry gets: per-ESC refresh, means, wire formats, stamps.

One model for the live emulator and the batch campaign (docs/TELEMETRY.md), in
one place: :class:`EscTelemetryCore` does one poll (steps 2-5 below) on the held
readings of V vehicles at once. The live emulator drives it with V = 1 at every
poll instant of its scheduler (:class:`sitl_sim.personality.esc.EscRoundRobin`);
:func:`esc_telemetry` drives it over the polls of a whole recorded series,
vectorised over the vehicles, and adds the refresh schedule (step 1) and the
arrival stamps (step 6), which the live emulator gets from its clock and its
links. A test feeds both paths the same recorded input and checks that they hold
the same values, counts and mean currents, bit for bit, for every preset.

The model, in the order the signal meets it:

1. **Refresh.** ESC ``i`` is refreshed at ``anchor + (k n + i) / (n rate)``
   (round robin: the flight controller asks one ESC per poll, ``n rate`` polls
   per second), or every ESC at ``anchor + k / rate`` (simultaneous: bidirectional
   DShot returns an eRPM frame from every motor with every command frame). A
   refresh takes the recorded sample at or after its nominal instant (the poll
   runs on the first scheduler tick that is due), so the reported stamp and the
   values always belong together.
2. **Mean current.** The current an ESC reports is its mean since its previous
   refresh (ESC firmware averages the shunt between telemetry frames), from the
   charge integral when the record has one (``charge_as``: the batch record's,
   what the core keeps as ``q_dc_as``, summed at every 1 kHz step), otherwise
   the trapezoidal integral of the recorded samples. The first refresh of each
   ESC has no previous one and is a point sample, as in the live path. Noise
   already on the record (the presets of :mod:`sitl_sim.telemetry` describe
   reported values) stays on top of the mean:
   ``reported = noisy point + (clean mean - clean point)``, the live path's rule.
3. **Slow current** (``current_rate_hz``, DShot extended telemetry): current and
   voltage come in their own, slower frames; between them the last ones are held
   while the speed keeps refreshing. ESC ``i``'s frames are due at
   ``anchor + (m n + i) / (n current_rate)`` and go with its first refresh at or
   after that instant (it only answers when asked), so with a refresh at every
   sample (``edt``) a frame takes the sample at or after its instant.
4. **Low-pass** (``current_tau_s``): an optional first-order filter on each ESC's
   reported current sequence, ``y = (1 - a) x + a y_prev``, ``a = exp(-T / tau)``
   with ``T`` the frames' nominal interval (as an ESC's firmware filter runs at
   its own fixed rate; the batch path used the median of the actual intervals,
   the same on a regular grid but not known one poll at a time); the first
   frame starts the filter at itself.
5. **Wire format.** rpm, current and voltage rounded to the message's quanta
   (ESC_TELEMETRY_1_TO_4: whole rpm, cA, cV; DShot EDT: 1 A, 0.25 V).
6. **Stamps.** With ``timestamps`` the receiver knows each refresh instant (a
   timestamped message such as ESC_STATUS or DroneCAN esc.Status). Without,
   it only has an arrival time: ``refresh + latency + jitter``, with the link's
   first-in-first-out order kept (a message never arrives before the previous one).

What the companion feeds its diagnosis is :meth:`EscTelemetry.received`: every
message with its stamp, the ESCs it refreshed with their values, NaN for the
others (the stale ones the live companion also masks).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "JITTER_KINDS",
    "RPM_ENCODINGS",
    "TELEMETRY_PRESETS",
    "EscHeld",
    "EscTelemetry",
    "EscTelemetryCore",
    "EscTelemetryModel",
    "encode_rpm",
    "esc_telemetry",
    "telemetry_preset",
]

JITTER_KINDS = ("uniform", "exponential")
#: Speed encodings on the ESC's wire (EscTelemetryModel.rpm_encoding).
RPM_ENCODINGS = ("plain", "erpm100", "dshot_period")

_RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)


@dataclass(frozen=True)
class EscTelemetryModel:
    """How ESC telemetry reaches a receiver (see the module notes for the order).

    Attributes
    ----------
    name
        Preset name, or ``"custom"``.
    esc_rate_hz
        Refresh rate of each ESC [Hz]; None: every recorded sample refreshes
        every ESC with the record's values, exactly the record (the ``ideal``
        preset; a :class:`sitl_sim.batch.BatchRecord`'s current is already each
        sample interval's mean).
    round_robin
        One ESC per poll (True) or all at once (False).
    timestamps
        The receiver gets each refresh instant (True) or only arrival times.
    mean_current
        Report the mean current since the ESC's previous refresh (True) or a
        point sample.
    rpm_quantum, current_quantum_a, voltage_quantum_v
        Wire resolution; 0 leaves the value as it is. ``rpm_quantum`` applies
        to the ``"plain"`` rpm encoding only.
    rpm_encoding
        How the speed reaches the flight controller (:data:`RPM_ENCODINGS`):
        ``"plain"`` (an rpm number rounded to ``rpm_quantum``), ``"erpm100"``
        (BLHeli_32 / KISS serial telemetry: electrical rpm / 100 as an
        integer, turned into rpm by ArduPilot as ``erpm100 * 200 / poles`` in
        integers, libraries/AP_BLHeli/AP_BLHeli.cpp; 14.3 rpm steps with 14
        poles) or ``"dshot_period"`` (bidirectional DShot: the electrical
        period in microseconds as a 9-bit mantissa and 3-bit exponent, decoded
        to ``(600000 + period/2) / period`` eRPM / 100 and then to rpm as
        above, libraries/AP_HAL_ChibiOS/RCOutput_bdshot.cpp; Betaflight and
        PX4 decode the same frame alike).
    motor_poles
        Magnet poles of the motor (ArduPilot's SERVO_BLH_POLES, default 14),
        for the eRPM encodings.
    current_rate_hz
        Refresh rate of current and voltage when slower than the speed's
        (DShot extended telemetry); None: with the speed.
    current_tau_s
        Time constant of a first-order low-pass on the reported current [s]; 0: none.
    latency_s
        Fixed transport delay of an untimestamped message [s].
    jitter_s
        Scale of the random part of the delay [s]: the width of a uniform
        jitter, or the mean of an exponential one.
    jitter
        ``"uniform"`` or ``"exponential"``.
    """

    name: str = "custom"
    esc_rate_hz: float | None = None
    round_robin: bool = True
    timestamps: bool = True
    mean_current: bool = True
    rpm_quantum: float = 0.0
    rpm_encoding: str = "plain"
    motor_poles: int = 14
    current_quantum_a: float = 0.0
    voltage_quantum_v: float = 0.0
    current_rate_hz: float | None = None
    current_tau_s: float = 0.0
    latency_s: float = 0.002
    jitter_s: float = 0.005
    jitter: str = "uniform"

    def __post_init__(self) -> None:
        for key in ("esc_rate_hz", "current_rate_hz"):
            v = getattr(self, key)
            if v is not None and not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{key} must be a positive number, got {v!r}")
        for key in (
            "rpm_quantum",
            "current_quantum_a",
            "voltage_quantum_v",
            "current_tau_s",
            "latency_s",
            "jitter_s",
        ):
            v = getattr(self, key)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{key} must be a number >= 0, got {v!r}")
        if self.jitter not in JITTER_KINDS:
            raise ValueError(f"jitter must be one of {JITTER_KINDS}, got {self.jitter!r}")
        if self.rpm_encoding not in RPM_ENCODINGS:
            raise ValueError(
                f"rpm_encoding must be one of {RPM_ENCODINGS}, got {self.rpm_encoding!r}"
            )
        if not (isinstance(self.motor_poles, int) and self.motor_poles >= 2):
            raise ValueError(f"motor_poles must be an integer >= 2, got {self.motor_poles!r}")

    @property
    def is_identity(self) -> bool:
        """The receiver gets the record itself (no resampling, rounding or stamp error)."""
        return (
            self.esc_rate_hz is None
            and self.timestamps
            and self.current_rate_hz is None
            and self.current_tau_s == 0.0
            and self.rpm_quantum == 0.0
            and self.rpm_encoding == "plain"
            and self.current_quantum_a == 0.0
            and self.voltage_quantum_v == 0.0
        )

    def with_overrides(
        self, esc_rate_hz: float | None = None, timestamps: bool | None = None
    ) -> EscTelemetryModel:
        """This model with an explicit per-ESC rate and/or stamp mode (None: keep)."""
        out = self
        if esc_rate_hz is not None:
            out = replace(out, esc_rate_hz=float(esc_rate_hz))
        if timestamps is not None:
            out = replace(out, timestamps=bool(timestamps))
        return out

    def describe(self) -> dict[str, Any]:
        """Plain JSON values (results.json)."""
        return {
            "name": self.name,
            "esc_rate_hz": self.esc_rate_hz,
            "round_robin": self.round_robin,
            "timestamps": self.timestamps,
            "mean_current": self.mean_current,
            "rpm_quantum": self.rpm_quantum,
            "rpm_encoding": self.rpm_encoding,
            "motor_poles": self.motor_poles,
            "current_quantum_a": self.current_quantum_a,
            "voltage_quantum_v": self.voltage_quantum_v,
            "current_rate_hz": self.current_rate_hz,
            "current_tau_s": self.current_tau_s,
            "latency_s": self.latency_s,
            "jitter_s": self.jitter_s,
            "jitter": self.jitter,
        }


# Arrival-time model of an untimestamped message (``timestamps = false``), shared by
# the presets: a fixed 2 ms (the ESC's 10-byte telemetry frame at 115200 baud,
# 0.9 ms, plus the ~1 ms to the flight controller's next scheduler tick and the
# 56-byte MAVLink frame at 921600 baud, 0.6 ms) plus a uniform 0-5 ms for the wait
# for the message's stream slot and the receiver's read. Uniform, not a heavy
# tail: the companion stamps an untimestamped ESC message with the vehicle time
# of the timestamped message just before it in the stream
# (companion/adapters/mavlink/vehicle/decode.py), which bounds the error by about one stream
# period instead of letting the receiver's own scheduling delays through.
_LATENCY_S = 0.002
_JITTER_S = 0.005

#: The named models (docs/TELEMETRY.md gives the sources).
TELEMETRY_PRESETS: dict[str, EscTelemetryModel] = {
    # The campaign's default: every recorded sample (200 Hz) of every ESC,
    # timestamped, no rounding beyond the noise preset's; the record's current is
    # each 5 ms interval's mean (sitl_sim.batch), as an ESC reports it.
    "ideal": EscTelemetryModel(name="ideal"),
    # DroneCAN uavcan.equipment.esc.Status: every ESC broadcasts on its own at a
    # rate set in the ESC (typically 50-100 Hz; docs/METHOD.md, "What real
    # autopilots offer"); the flight controller time-stamps each frame on receipt
    # over a ~1 Mbit/s bus, so the receiver has the refresh instant. Values are
    # float16 (about 2 mA at hover current, finer than the noise); on the way to
    # the companion ESC_TELEMETRY_1_TO_4 (ArduPilot) rounds them to cA and cV.
    "dronecan": EscTelemetryModel(
        name="dronecan",
        esc_rate_hz=50.0,
        timestamps=True,
        rpm_quantum=1.0,
        current_quantum_a=0.01,
        voltage_quantum_v=0.01,
        latency_s=_LATENCY_S,
        jitter_s=_JITTER_S,
    ),
    # BLHeli_32 / AM32 serial telemetry through ArduPilot's AP_BLHeli: one ESC
    # asked per poll, SERVO_BLH_TRATE Hz per ESC (default 10,
    # libraries/AP_BLHeli/AP_BLHeli.cpp); the 10-byte frame carries eRPM / 100,
    # which AP_BLHeli turns into rpm as `erpm100 * 200 / motor_poles` in integers
    # (SERVO_BLH_POLES, default 14: 14.3 rpm steps); ESC_TELEMETRY_1_TO_4 carries
    # that rpm, voltage in cV and current in cA, and no timestamp.
    "blheli32": EscTelemetryModel(
        name="blheli32",
        esc_rate_hz=10.0,
        timestamps=False,
        rpm_encoding="erpm100",
        current_quantum_a=0.01,
        voltage_quantum_v=0.01,
        latency_s=_LATENCY_S,
        jitter_s=_JITTER_S,
    ),
    # Bidirectional DShot with extended telemetry (EDT; the extended-dshot-telemetry
    # specification of the Bluejay/AM32/BLHeli_32 firmwares): an eRPM frame from
    # every motor with every command frame (here every recorded sample, 200 Hz;
    # real loops run at 400 Hz or more), and current (1 A steps) and voltage
    # (0.25 V steps) in extended frames interleaved about once a second. The
    # flight controller time-stamps the eRPM (PX4's ESC_STATUS has time_usec).
    # The eRPM frame is the electrical period in microseconds, 9-bit mantissa
    # and 3-bit exponent, decoded to eRPM / 100 and then to rpm as for BLHeli
    # (libraries/AP_HAL_ChibiOS/RCOutput_bdshot.cpp).
    "edt": EscTelemetryModel(
        name="edt",
        esc_rate_hz=None,  # resolved to the record's rate
        round_robin=False,
        timestamps=True,
        rpm_encoding="dshot_period",
        current_quantum_a=1.0,
        voltage_quantum_v=0.25,
        current_rate_hz=1.0,
        latency_s=_LATENCY_S,
        jitter_s=_JITTER_S,
    ),
}


def telemetry_preset(name: str) -> EscTelemetryModel:
    """The preset called ``name``.

    Raises
    ------
    ValueError
        If there is no such preset (the message lists them).
    """
    try:
        return TELEMETRY_PRESETS[name]
    except KeyError:
        raise ValueError(
            f"unknown telemetry preset {name!r}; choose one of {', '.join(TELEMETRY_PRESETS)}"
        ) from None


@dataclass(frozen=True)
class EscTelemetry:
    """ESC messages as a receiver gets them, for V vehicles over M messages.

    Attributes
    ----------
    refresh_t_s
        (M,) true instant of each message's refresh [s] (a recorded sample time).
    sample_index
        (M,) index of that sample in the record.
    t_s
        The receiver's stamp of each message: (M,) when timestamped (the
        refresh instants), (V, M) arrival times otherwise.
    fresh
        (M, n) which ESCs each message refreshes.
    rpm, current_a, voltage_v
        (V, M, n) wire values of every ESC, the stale ones held (what an
        ESC_STATUS message carries).
    count
        (M, n) refreshes of each ESC so far (the initial fill counts 1, as the
        live path's), wrapping at 65536 like ESC_TELEMETRY's ``count``.
    model
        The model that made it.
    """

    refresh_t_s: NDArray[np.float64]
    sample_index: NDArray[np.int64]
    t_s: NDArray[np.float64]
    fresh: NDArray[np.bool_]
    rpm: NDArray[np.float64]
    current_a: NDArray[np.float64]
    voltage_v: NDArray[np.float64]
    count: NDArray[np.int64]
    model: EscTelemetryModel

    @property
    def n_messages(self) -> int:
        """Number of messages M."""
        return int(self.refresh_t_s.size)

    def received(
        self,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(t_s, rpm, voltage_v, current_a)`` with NaN for the ESCs a message did not refresh."""
        mask = self.fresh[None, :, :]
        nan = np.nan
        return (
            self.t_s,
            np.where(mask, self.rpm, nan),
            np.where(mask, self.voltage_v, nan),
            np.where(mask, self.current_a, nan),
        )


def _schedule(
    t: NDArray[np.float64], n: int, rate_hz: float, round_robin: bool, anchor_s: float
) -> NDArray[np.int64]:
    """(P,) record index of every poll (which ESCs each refreshes is the core's turn)."""
    poll_hz = rate_hz * n if round_robin else rate_hz
    span = float(t[-1]) - anchor_s
    n_polls = max(0, math.floor(span * poll_hz + 1e-9) + 1) if span >= 0 else 0
    nominal = anchor_s + np.arange(n_polls) / poll_hz
    # The first recorded sample at or after each nominal instant (1 ns tolerance
    # for the grid's rounding).
    idx = np.searchsorted(t, nominal - 1e-9, side="left").astype(np.int64)
    # Only the last polls can fall past the record's end.
    out: NDArray[np.int64] = idx[idx < t.size]
    return out


def _charge(
    t: NDArray[np.float64], current: NDArray[np.float64], charge: NDArray[np.float64] | None
) -> NDArray[np.float64]:
    """(V, K, n) charge since the record's start [A s]: the given integral or a trapezoid."""
    if charge is not None:
        q: NDArray[np.float64] = np.asarray(charge, dtype=float)
        return q - q[:, :1]
    dt = np.diff(t)[None, :, None]
    inc = 0.5 * (current[:, 1:] + current[:, :-1]) * dt
    return np.concatenate([np.zeros_like(current[:, :1]), np.cumsum(inc, axis=1)], axis=1)


@dataclass(frozen=True)
class EscHeld:
    """What an :class:`EscTelemetryCore` holds after each poll of a run of P polls.

    Attributes
    ----------
    fresh
        (P, n) the ESCs each poll refreshed.
    rpm, current_a, voltage_v
        (V, P, n) every ESC's held wire values after each poll (quanta applied).
    count
        (P, n) refreshes of each ESC so far (ESC_TELEMETRY ``count``).
    """

    fresh: NDArray[np.bool_]
    rpm: NDArray[np.float64]
    current_a: NDArray[np.float64]
    voltage_v: NDArray[np.float64]
    count: NDArray[np.int64]


class EscTelemetryCore:
    """Held ESC readings of V vehicles, advanced over polls (steps 2-5 of the module notes).

    The one implementation of what an ESC reports at a refresh: the mean current
    since its previous current frame, the slow current/voltage frames, the
    low-pass and the wire quanta. Pure (no clock): the driver says when the polls
    happen and what the ESCs measure then, and the core carries its state from
    one call to the next, so any split of a run of polls into calls gives the
    same readings. The live emulator calls :meth:`poll` at each poll of its
    scheduler with V = 1 (:class:`sitl_sim.personality.esc.EscRoundRobin`);
    :func:`esc_telemetry` calls :meth:`polls` once with every poll of a record's
    schedule and all its vehicles.

    Parameters
    ----------
    model
        The telemetry model; its ``round_robin``, ``mean_current``, quanta,
        ``current_rate_hz`` and ``current_tau_s`` are used here (the stamps
        belong to the driver).
    rate_hz
        Refresh rate of each ESC [Hz] (the poll rate is ``n rate_hz`` in a round
        robin); it sets the low-pass step.
    t0_s
        Time of ``rpm0`` etc. [s]: the initial fill.
    rpm0, current0_a, voltage0_v
        (V, n) values that fill every ESC at once (the state at boot or at a rate
        change; a record's first sample); they count as refresh 1 and are point
        values.
    round_robin
        One ESC per poll (True) or all at once; None: the model's.
    anchor_s
        Nominal instant of the first slow current frame [s] (default ``t0_s``).

    Attributes
    ----------
    rpm, current_a, voltage_v
        (V, n) every ESC's held wire values now.

    Notes
    -----
    Why runs of polls and not one poll per call: the campaign's EDT preset polls
    at every 200 Hz sample, 4,000 polls per 20 s session, and a numpy call per
    poll alone costs about a fifth of the whole conversion; vectorised over the
    polls (each ESC's frames at once: the mean needs only the previous frame's
    charge and time, the hold is a forward fill, the low-pass a linear filter
    with its state carried in), a run costs what one poll does.
    """

    def __init__(
        self,
        model: EscTelemetryModel,
        rate_hz: float,
        t0_s: float,
        rpm0: NDArray[np.float64],
        current0_a: NDArray[np.float64],
        voltage0_v: NDArray[np.float64],
        *,
        round_robin: bool | None = None,
        anchor_s: float | None = None,
    ) -> None:
        shape = np.shape(rpm0)
        if len(shape) != 2 or np.shape(current0_a) != shape or np.shape(voltage0_v) != shape:
            raise ValueError(f"initial values must all be (V, n), got {shape}")
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"ESC refresh rate must be positive, got {rate_hz}")
        v_n, n = shape
        self.model = model
        self.rate_hz = float(rate_hz)
        self.n_escs = n
        self.round_robin = model.round_robin if round_robin is None else bool(round_robin)
        self.rpm = encode_rpm(np.array(rpm0, dtype=float), model)
        self.current_a = _quantise(np.array(current0_a, dtype=float), model.current_quantum_a)
        self.voltage_v = _quantise(np.array(voltage0_v, dtype=float), model.voltage_quantum_v)
        # Per-ESC bookkeeping in plain lists: poll() reads and writes it per ESC.
        self._count = [1] * n
        self._refresh_t_s = [float(t0_s)] * n
        self._next = 0
        # Per ESC: time and charge of its last current frame (NaN: none yet, so its
        # first frame is a point sample: the initial fill has no charge to
        # difference against, as an ESC that has just started has no previous
        # frame), and the low-pass output.
        self._frame_t_s = [math.nan] * n
        self._frame_q_as = np.zeros((v_n, n))
        self._lp_a = np.zeros((v_n, n))
        # Slow current (DShot EDT): ESC i's current frame m is due at slot
        # anchor + (m n + i) / (n current_rate), staggered as a round robin would
        # be, and goes with the first refresh of that ESC at or after it (an ESC
        # only answers when asked; a late poll does not send the frames it missed).
        # _slots writes the instants as _schedule writes a poll's, 1 ns tolerance
        # included, so both round alike. _slot_m: each ESC's next slot m.
        self._anchor_s = float(t0_s if anchor_s is None else anchor_s)
        self._slot_m = [0] * n

    @property
    def next_index(self) -> int:
        """Index (0-based) of the ESC the next round-robin poll refreshes."""
        return self._next

    @property
    def count(self) -> NDArray[np.int64]:
        """(n,) refreshes of each ESC so far (the initial fill counts 1), wrapping at 65536."""
        return np.array(self._count, dtype=np.int64)

    @property
    def refresh_t_s(self) -> NDArray[np.float64]:
        """(n,) time of each ESC's last speed refresh [s]."""
        return np.array(self._refresh_t_s)

    def esc_state(self, i: int) -> tuple[int, float]:
        """ESC ``i``'s ``(count, last refresh time [s])``, as plain numbers."""
        return self._count[i], self._refresh_t_s[i]

    def poll(
        self,
        t_s: float,
        rpm: Sequence[float],
        current_a: Sequence[float],
        voltage_v: Sequence[float],
        clean_current_a: Sequence[float] | None = None,
        charge_as: Sequence[float] | None = None,
    ) -> int | None:
        """One poll of one vehicle (V = 1) at ``t_s``, in plain floats: the live path.

        The same model as :meth:`polls` (the same formulas, state and slots, and a
        test holds both to the same bits), written per ESC for the live emulator,
        whose scheduler polls one ESC at a time: a run of one poll through
        :meth:`polls` costs some fifty numpy calls, about fifty times this.

        Parameters
        ----------
        t_s
            Time of the poll [s], not before the previous one.
        rpm, current_a, voltage_v
            (n,) reported values now, noise included.
        clean_current_a, charge_as
            (n,) noise-free current now [A] and charge integral [A s], as in
            :meth:`polls`; None: a point sample.

        Returns
        -------
        int or None
            The ESC refreshed, or None when every ESC was (simultaneous).

        Raises
        ------
        ValueError
            If the core holds more than one vehicle.
        """
        if self.rpm.shape[0] != 1:
            raise ValueError("poll() drives one vehicle; use polls() for V > 1")
        model, n = self.model, self.n_escs
        mean = model.mean_current and charge_as is not None and clean_current_a is not None
        if self.round_robin:
            i: int | None = self._next
            escs: Sequence[int] = (self._next,)
            self._next = (self._next + 1) % n
        else:
            i, escs = None, range(n)
        for e in escs:
            self.rpm[0, e] = encode_rpm(float(rpm[e]), model)
            self._count[e] = (self._count[e] + 1) % 65536
            self._refresh_t_s[e] = t_s
            if model.current_rate_hz is not None:
                m = self._slot_m[e]
                if t_s < self._slot_s(m, e):
                    continue  # no current frame with this refresh
                while t_s >= self._slot_s(m, e):
                    m += 1
                self._slot_m[e] = m
            value = float(current_a[e])
            dt_s = t_s - self._frame_t_s[e]  # NaN before the first frame
            if mean:
                assert charge_as is not None and clean_current_a is not None
                q = float(charge_as[e])
                if dt_s > 0.0:
                    value = _reported_current(
                        value, float(clean_current_a[e]), q, float(self._frame_q_as[0, e]), dt_s
                    )
                self._frame_q_as[0, e] = q
            if model.current_tau_s > 0.0:
                # y = (1 - a) x + a y_prev, lfilter's order of operations in polls();
                # the first frame starts the filter at itself.
                a = self._lp_coefficient()
                y_prev = float(self._lp_a[0, e]) if math.isfinite(dt_s) else value
                value = (1.0 - a) * value + a * y_prev
                self._lp_a[0, e] = value
            self._frame_t_s[e] = t_s
            self.current_a[0, e] = _quantise(value, model.current_quantum_a)
            self.voltage_v[0, e] = _quantise(float(voltage_v[e]), model.voltage_quantum_v)
        return i

    def polls(
        self,
        t_s: NDArray[np.float64],
        sample_index: NDArray[np.int64],
        rpm: NDArray[np.float64],
        current_a: NDArray[np.float64],
        voltage_v: NDArray[np.float64],
        clean_current_a: NDArray[np.float64] | None = None,
        charge_as: NDArray[np.float64] | None = None,
        *,
        record: bool = True,
    ) -> EscHeld | None:
        """A run of P polls, after the ones before.

        Parameters
        ----------
        t_s
            (K,) sample times [s], ascending, not before the previous poll.
        sample_index
            (P,) the sample each poll takes, ascending.
        rpm, current_a, voltage_v
            (V, K, n) reported values, noise included.
        clean_current_a, charge_as
            (V, K, n) noise-free current [A] and charge integral [A s] (any
            origin): with ``mean_current``, the reported current is the mean since
            the ESC's previous current frame, with the noise of ``current_a`` on
            top (module notes, step 2). None: point samples.
        record
            Return the readings after every poll (False: only update the state).

        Returns
        -------
        EscHeld or None
            The readings after each poll (None without ``record``).
        """
        model, n = self.model, self.n_escs
        p_n = int(sample_index.size)
        if p_n == 0:
            return None
        t_p = t_s[sample_index]
        if self.round_robin:
            esc = (self._next + np.arange(p_n)) % n
            fresh = esc[:, None] == np.arange(n)[None, :]
            self._next = int(esc[-1] + 1) % n
        else:
            fresh = np.ones((p_n, n), dtype=bool)
        count = (np.array(self._count)[None, :] + np.cumsum(fresh, axis=0)) % 65536
        rpm_p = encode_rpm(rpm[:, sample_index, :], model)
        rpm_w = rpm_p if not self.round_robin else _hold(fresh, rpm_p, self.rpm)
        frames = np.zeros((p_n, n), dtype=bool)
        cur_f = np.empty_like(rpm_p)
        volt_f = np.empty_like(rpm_p)
        mean = model.mean_current and charge_as is not None and clean_current_a is not None
        for i in range(n):
            rows = np.flatnonzero(fresh[:, i])
            if rows.size == 0:
                continue
            self._refresh_t_s[i] = float(t_p[rows[-1]])
            rows = self._frame_rows(i, t_p, rows)
            if rows.size == 0:
                continue
            frames[rows, i] = True
            j = sample_index[rows]
            tf = t_p[rows]
            val = current_a[:, j, i]
            if mean:
                assert charge_as is not None and clean_current_a is not None
                q = charge_as[:, j, i]
                prev_t = np.concatenate(([self._frame_t_s[i]], tf[:-1]))
                prev_q = np.concatenate((self._frame_q_as[:, i : i + 1], q[:, :-1]), axis=1)
                dt = tf - prev_t  # NaN before the ESC's first frame: a point sample
                with np.errstate(invalid="ignore", divide="ignore"):
                    mean_val = _reported_current(val, clean_current_a[:, j, i], q, prev_q, dt)
                val = np.where(dt[None, :] > 0, mean_val, val)
                self._frame_q_as[:, i] = q[:, -1]
            if model.current_tau_s > 0.0:
                val = self._low_pass(i, val)
            self._frame_t_s[i] = float(tf[-1])
            cur_f[:, rows, i] = val
            volt_f[:, rows, i] = voltage_v[:, j, i]
        cur_w = _hold(frames, _quantise(cur_f, model.current_quantum_a), self.current_a)
        volt_w = _hold(frames, _quantise(volt_f, model.voltage_quantum_v), self.voltage_v)
        self.rpm = np.array(rpm_w[:, -1, :])
        self.current_a = np.array(cur_w[:, -1, :])
        self.voltage_v = np.array(volt_w[:, -1, :])
        self._count = count[-1].tolist()
        if not record:
            return None
        return EscHeld(fresh, rpm_w, cur_w, volt_w, count.astype(np.int64))

    def _slot_s(self, m: Any, i: int) -> Any:
        """Instant of ESC ``i``'s slow current slot(s) ``m``, less the 1 ns tolerance [s].

        Written as :func:`_schedule` writes a nominal poll instant (``anchor + c /
        poll_hz``, ``c = m n + i``), for an int or an int array alike.
        """
        rate = self.model.current_rate_hz
        assert rate is not None
        return self._anchor_s + (m * self.n_escs + i) / (rate * self.n_escs) - 1e-9

    def _lp_coefficient(self) -> float:
        """``exp(-T / tau)``: one low-pass step per current frame, ``T`` their nominal interval."""
        rate = self.model.current_rate_hz or self.rate_hz
        return math.exp(-1.0 / (rate * self.model.current_tau_s))

    def _frame_rows(
        self, i: int, t_p: NDArray[np.float64], rows: NDArray[np.intp]
    ) -> NDArray[np.intp]:
        """Which of ESC ``i``'s refreshes (poll ``rows``) carry a current frame."""
        rate = self.model.current_rate_hz
        if rate is None:
            return rows  # current and voltage in every frame
        t = t_p[rows]
        m0 = int(self._slot_m[i])
        m_hi = max(m0, math.floor((float(t[-1]) - self._anchor_s) * rate + 1e-6) + 2)
        slots = self._slot_s(np.arange(m0, m_hi + 1), i)
        # Slots due by each refresh; a refresh is a frame when that number grows
        # (several missed slots still make one frame).
        due = m0 + np.searchsorted(slots, t, side="right")
        grew = np.diff(np.concatenate(([m0], due))) > 0
        self._slot_m[i] = int(due[-1])
        return rows[grew]

    def _low_pass(self, i: int, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """ESC ``i``'s current frames ``x`` (V, F) through the first-order low-pass."""
        from scipy.signal import lfilter

        a = self._lp_coefficient()
        y0 = self._lp_a[:, i] if math.isfinite(self._frame_t_s[i]) else x[:, 0]
        y: NDArray[np.float64] = lfilter([1.0 - a], [1.0, -a], x, axis=-1, zi=(a * y0)[:, None])[0]
        self._lp_a[:, i] = y[:, -1]
        return y


def _hold(
    fresh: NDArray[np.bool_], values: NDArray[np.float64], initial: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Forward-fill (V, P, n) ``values`` where ``fresh`` (P, n); ``initial`` (V, n) before."""
    p_n = fresh.shape[0]
    last = np.maximum.accumulate(np.where(fresh, np.arange(p_n)[:, None], -1), axis=0)
    ext = np.concatenate([initial[:, None, :], values], axis=1)  # row 0: the held state
    return np.take_along_axis(ext, (last + 1)[None, :, :], axis=1)


def _quantise(x: Any, q: float) -> Any:
    """``x`` (a float or an array) on the wire's grid ``q`` (0: as it is), half to even."""
    return x if q <= 0.0 else np.round(x / q) * q


def encode_rpm(rpm: Any, model: EscTelemetryModel) -> Any:
    """The speed [rpm] a float or an array reaches the receiver as, per ``model.rpm_encoding``.

    Notes
    -----
    ``"erpm100"``: the ESC sends ``floor(eRPM / 100)`` (eRPM = rpm * poles / 2)
    and the flight controller computes ``floor(erpm100 * 200 / poles)``
    (AP_BLHeli.cpp, integer arithmetic). ``"dshot_period"``: the ESC sends its
    electrical period ``floor(60e6 / eRPM)`` [us] as ``m << e`` with a 9-bit
    ``m`` (the smallest ``e`` that fits, lower bits dropped); the flight
    controller decodes ``erpm100 = (600000 + p / 2) // p`` and the rpm as
    above (RCOutput_bdshot.cpp). Zero or negative speeds stay 0. Both grids
    are coarser than the noise-free signal's 5 Hz swing only in the sense of
    dithering: 14.3 rpm steps against a ~100 rpm response.
    """
    if model.rpm_encoding == "plain":
        return _quantise(rpm, model.rpm_quantum)
    if isinstance(rpm, float | int):
        # The live emulator's per-poll path: plain integer arithmetic, as the
        # decoders do it, without building arrays for one number.
        return _encode_rpm_float(float(rpm), model)
    x = np.asarray(rpm, dtype=float)
    poles = float(model.motor_poles)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        erpm = np.where(x > 0.0, x * poles / 2.0, 0.0)
        if model.rpm_encoding == "erpm100":
            erpm100 = np.floor(erpm / 100.0)
        else:
            period = np.floor(np.where(erpm > 0.0, 60e6 / erpm, 0.0))
            period = np.minimum(period, float(511 << 7))  # the frame's largest period
            # The smallest exponent whose mantissa fits 9 bits (period >> e <= 511).
            shift = np.maximum(np.ceil(np.log2((period + 1.0) / 512.0)), 0.0)
            step = np.exp2(shift)
            period_q = np.floor(period / step) * step
            erpm100 = np.where(
                period_q > 0.0, np.floor((600000.0 + np.floor(period_q / 2.0)) / period_q), 0.0
            )
        out = np.where(np.isfinite(x), np.floor(erpm100 * 200.0 / poles), x)
    return out


def _encode_rpm_float(rpm: float, model: EscTelemetryModel) -> float:
    """:func:`encode_rpm` of one speed (the same numbers, element for element)."""
    if not math.isfinite(rpm):
        return rpm
    if rpm <= 0.0:
        return 0.0
    poles = model.motor_poles
    erpm = rpm * poles / 2.0
    if model.rpm_encoding == "erpm100":
        erpm100 = math.floor(erpm / 100.0)
    else:
        period = min(math.floor(60e6 / erpm), 511 << 7)
        shift = max(period.bit_length() - 9, 0)  # smallest e with period >> e <= 511
        period_q = (period >> shift) << shift
        erpm100 = (600_000 + period_q // 2) // period_q if period_q > 0 else 0
    return float(math.floor(erpm100 * 200.0 / poles))


def _reported_current(point: Any, clean: Any, q: Any, q_prev: Any, dt_s: Any) -> Any:
    """The reported current, floats or arrays: the clean mean since the previous frame
    with the noise at the refresh on top (module notes, step 2),
    ``noisy point + (clean mean - clean point)``."""
    return point - clean + (q - q_prev) / dt_s


def esc_telemetry(
    record: Any,
    model: EscTelemetryModel,
    rng: np.random.Generator | None = None,
    *,
    clean: Any | None = None,
    anchor_s: float | None = None,
) -> EscTelemetry:
    """Turn recorded per-rotor series into the ESC messages a receiver gets.

    Parameters
    ----------
    record
        A :class:`sitl_sim.batch.BatchRecord` or anything with ``t_s`` (K,)
        ascending and ``omega_rad_s``, ``current_a``, ``voltage_v`` (V, K, n):
        the reported signals, noise included if any.
    model
        The telemetry model; ``esc_rate_hz`` None refreshes every ESC at every
        sample (with ``round_robin`` False and a slow current, the EDT case).
    rng
        Draws the arrival jitter (needed only without timestamps).
    clean
        The noise-free record the means are taken from (default ``record``);
        its optional ``charge_as`` (V, K, n) is the exact charge integral.
    anchor_s
        Nominal instant of the first poll (default the record's first sample).

    Raises
    ------
    ValueError
        If a refresh rate exceeds the record's sample rate, or arrival times
        are asked for without ``rng``.
    """
    t = np.asarray(record.t_s, dtype=float)
    omega_in = np.asarray(record.omega_rad_s, dtype=float)
    cur_in = np.asarray(record.current_a, dtype=float)
    volt_in = np.asarray(record.voltage_v, dtype=float)
    src = record if clean is None else clean
    cur_clean = np.asarray(src.current_a, dtype=float)
    v_n, k_n, n = omega_in.shape
    if k_n == 0:
        raise ValueError("the record has no samples")
    fs = (k_n - 1) / (float(t[-1]) - float(t[0])) if k_n > 1 else math.inf
    anchor = float(t[0]) if anchor_s is None else float(anchor_s)
    rate = model.esc_rate_hz
    round_robin = model.round_robin
    if rate is None:
        # Every sample refreshes every ESC.
        rate, round_robin = fs, False
    if rate > fs * (1.0 + 1e-9):
        raise ValueError(f"ESC refresh rate {rate:g} Hz exceeds the record's {fs:g} Hz")
    if model.current_rate_hz is not None and model.current_rate_hz > fs * (1.0 + 1e-9):
        raise ValueError(
            f"current refresh rate {model.current_rate_hz:g} Hz exceeds the record's {fs:g} Hz"
        )
    idx = _schedule(t, n, rate, round_robin, anchor)
    p_n = idx.size
    q = _charge(t, cur_clean, getattr(src, "charge_as", None)) if model.mean_current else None
    rpm_in = omega_in * _RPM_PER_RAD_S
    core = EscTelemetryCore(
        model,
        rate,
        float(t[0]),
        rpm_in[:, 0, :],
        cur_in[:, 0, :],
        volt_in[:, 0, :],
        round_robin=round_robin,
        anchor_s=anchor,
    )
    # Every poll of the schedule in one run: the same code the live emulator runs
    # one poll at a time.
    held = core.polls(t, idx, rpm_in, cur_in, volt_in, cur_clean, q)
    if held is None:  # no poll falls in the record
        empty = np.zeros((v_n, 0, n))
        held = EscHeld(np.zeros((0, n), bool), empty, empty, empty, np.zeros((0, n), np.int64))
    fresh, rpm_w, cur_w, volt_w, count = (
        held.fresh,
        held.rpm,
        held.current_a,
        held.voltage_v,
        held.count,
    )
    refresh_t = t[idx]
    if model.timestamps:
        stamps = refresh_t.copy()
    else:
        if rng is None:
            raise ValueError("arrival times (timestamps = false) need an rng")
        if model.jitter == "uniform":
            jit = rng.uniform(0.0, model.jitter_s, (v_n, p_n))
        else:
            jit = (
                rng.exponential(model.jitter_s, (v_n, p_n))
                if model.jitter_s > 0
                else np.zeros((v_n, p_n))
            )
        arrival = refresh_t[None, :] + model.latency_s + jit
        # First in, first out: a message never arrives before the one sent before it.
        stamps = np.maximum.accumulate(arrival, axis=1)
    return EscTelemetry(
        refresh_t_s=refresh_t,
        sample_index=idx,
        t_s=stamps,
        fresh=fresh,
        rpm=rpm_w,
        current_a=cur_w,
        voltage_v=volt_w,
        count=count,
        model=model,
    )
