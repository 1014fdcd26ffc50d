"""What a receiver of real ESC telemetry gets: per-ESC refresh, means, wire formats, stamps.

One model for the live emulator and the batch campaign (docs/TELEMETRY.md). The
live emulator runs it one poll at a time (:class:`sitl_sim.personality.esc.EscRoundRobin`);
:func:`esc_telemetry` runs it on whole recorded series, vectorised over vehicles,
and a test checks that both give the same refresh instants, held values and mean
currents for the same input.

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
   charge integral when the record has one (``charge_as``, what the live core
   keeps as ``q_dc_as``), otherwise the trapezoidal integral of the recorded
   samples. The first refresh of each ESC has no previous one and is a point
   sample, as in the live path. Noise already on the record (the presets of
   :mod:`sitl_sim.telemetry` describe reported values) stays on top of the mean:
   ``reported = noisy point + (clean mean - clean point)``, the live path's rule.
3. **Slow current** (``current_rate_hz``, DShot extended telemetry): current and
   voltage come in their own, slower frames; between them the last ones are held
   while the speed keeps refreshing.
4. **Low-pass** (``current_tau_s``): an optional first-order filter on each ESC's
   reported current sequence, ``y += (1 - exp(-dt / tau)) (x - y)``.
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
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "JITTER_KINDS",
    "TELEMETRY_PRESETS",
    "EscTelemetry",
    "EscTelemetryModel",
    "esc_telemetry",
    "telemetry_preset",
]

JITTER_KINDS = ("uniform", "exponential")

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
        every ESC with point values, exactly the record (the ``ideal`` preset).
    round_robin
        One ESC per poll (True) or all at once (False).
    timestamps
        The receiver gets each refresh instant (True) or only arrival times.
    mean_current
        Report the mean current since the ESC's previous refresh (True) or a
        point sample.
    rpm_quantum, current_quantum_a, voltage_quantum_v
        Wire resolution; 0 leaves the value as it is.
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

    @property
    def is_identity(self) -> bool:
        """The receiver gets the record itself (no resampling, rounding or stamp error)."""
        return (
            self.esc_rate_hz is None
            and self.timestamps
            and self.current_rate_hz is None
            and self.current_tau_s == 0.0
            and self.rpm_quantum == 0.0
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
# (companion/mavlink/vehicle/decode.py), which bounds the error by about one stream
# period instead of letting the receiver's own scheduling delays through.
_LATENCY_S = 0.002
_JITTER_S = 0.005

#: The named models (docs/TELEMETRY.md gives the sources).
TELEMETRY_PRESETS: dict[str, EscTelemetryModel] = {
    # Today's campaign: every recorded sample (200 Hz) of every ESC, timestamped,
    # no rounding beyond the noise preset's. The default: results do not change.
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
    # libraries/AP_BLHeli/AP_BLHeli.cpp); ESC_TELEMETRY_1_TO_4 carries rpm,
    # voltage in cV and current in cA, and no timestamp.
    "blheli32": EscTelemetryModel(
        name="blheli32",
        esc_rate_hz=10.0,
        timestamps=False,
        rpm_quantum=1.0,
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
    "edt": EscTelemetryModel(
        name="edt",
        esc_rate_hz=None,  # resolved to the record's rate
        round_robin=False,
        timestamps=True,
        rpm_quantum=1.0,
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
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Record index of every poll and the ESCs it refreshes, (P,) and (P, n)."""
    poll_hz = rate_hz * n if round_robin else rate_hz
    span = float(t[-1]) - anchor_s
    n_polls = max(0, math.floor(span * poll_hz + 1e-9) + 1) if span >= 0 else 0
    nominal = anchor_s + np.arange(n_polls) / poll_hz
    # The first recorded sample at or after each nominal instant (1 ns tolerance
    # for the grid's rounding).
    idx = np.searchsorted(t, nominal - 1e-9, side="left").astype(np.int64)
    keep = idx < t.size
    idx = idx[keep]
    polls = np.flatnonzero(keep)
    if round_robin:
        fresh = (polls[:, None] % n) == np.arange(n)[None, :]
    else:
        fresh = np.ones((idx.size, n), dtype=bool)
    return idx, fresh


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


def _per_esc_values(
    t: NDArray[np.float64],
    idx: NDArray[np.int64],
    fresh: NDArray[np.bool_],
    point: NDArray[np.float64],
    clean: NDArray[np.float64],
    q: NDArray[np.float64],
    mean: bool,
    tau_s: float,
) -> NDArray[np.float64]:
    """(V, P, n) current of each ESC at each of its refreshes (anything elsewhere)."""
    v_n, _, n = point.shape
    out = np.zeros((v_n, idx.size, n))
    for i in range(n):
        rows = np.flatnonzero(fresh[:, i])
        if rows.size == 0:
            continue
        j = idx[rows]
        val = point[:, j, i]
        if mean and j.size > 1:
            dt = t[j[1:]] - t[j[:-1]]
            with np.errstate(invalid="ignore", divide="ignore"):
                m = (q[:, j[1:], i] - q[:, j[:-1], i]) / dt[None, :]
            m = np.where(dt[None, :] > 0, m, clean[:, j[1:], i])
            # The noise at the refresh rides on top of the clean mean.
            val = val.copy()
            val[:, 1:] = point[:, j[1:], i] - clean[:, j[1:], i] + m
        if tau_s > 0.0 and j.size > 1:
            from scipy.signal import lfilter

            step = float(np.median(np.diff(t[j])))
            a = math.exp(-step / tau_s)
            val = lfilter([1.0 - a], [1.0, -a], val, axis=-1, zi=a * val[:, :1])[0]
        out[:, rows, i] = val
    return out


def _hold(
    fresh: NDArray[np.bool_], values: NDArray[np.float64], initial: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Forward-fill (V, P, n) ``values`` where ``fresh`` (P, n); ``initial`` (V, n) before."""
    p_n = fresh.shape[0]
    last = np.maximum.accumulate(np.where(fresh, np.arange(p_n)[:, None], -1), axis=0)
    ext = np.concatenate([initial[:, None, :], values], axis=1)  # row 0: the initial fill
    return np.take_along_axis(ext, (last + 1)[None, :, :], axis=1)


def _quantise(x: NDArray[np.float64], q: float) -> NDArray[np.float64]:
    return x if q <= 0.0 else np.round(x / q) * q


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
    rpm_in = np.asarray(record.omega_rad_s, dtype=float) * _RPM_PER_RAD_S
    cur_in = np.asarray(record.current_a, dtype=float)
    volt_in = np.asarray(record.voltage_v, dtype=float)
    src = record if clean is None else clean
    cur_clean = np.asarray(src.current_a, dtype=float)
    v_n, k_n, n = rpm_in.shape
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
    idx, fresh = _schedule(t, n, rate, round_robin, anchor)
    p_n = idx.size
    q = _charge(t, cur_clean, getattr(src, "charge_as", None)) if model.mean_current else cur_clean

    def initial(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(x[:, 0, :])

    rpm_w = _hold(fresh, rpm_in[:, idx, :], initial(rpm_in))
    if model.current_rate_hz is None:
        cur_f = _per_esc_values(
            t, idx, fresh, cur_in, cur_clean, q, model.mean_current, model.current_tau_s
        )
        cur_w = _hold(fresh, cur_f, initial(cur_in))
        volt_w = _hold(fresh, volt_in[:, idx, :], initial(volt_in))
    else:
        # Current and voltage in their own slower frames (staggered like a round
        # robin), held at every speed refresh in between.
        c_idx, c_fresh = _schedule(t, n, model.current_rate_hz, True, anchor)
        cur_c = _per_esc_values(
            t, c_idx, c_fresh, cur_in, cur_clean, q, model.mean_current, model.current_tau_s
        )
        cur_c = _hold(c_fresh, cur_c, initial(cur_in))
        volt_c = _hold(c_fresh, volt_in[:, c_idx, :], initial(volt_in))
        # The latest current frame at or before each speed refresh (same sample: taken).
        pos = np.searchsorted(c_idx, idx, side="right") - 1
        ext_c = np.concatenate([initial(cur_in)[:, None, :], cur_c], axis=1)
        ext_v = np.concatenate([initial(volt_in)[:, None, :], volt_c], axis=1)
        cur_w = ext_c[:, pos + 1, :]
        volt_w = ext_v[:, pos + 1, :]
    rpm_w = _quantise(rpm_w, model.rpm_quantum)
    cur_w = _quantise(cur_w, model.current_quantum_a)
    volt_w = _quantise(volt_w, model.voltage_quantum_v)
    count = ((1 + np.cumsum(fresh, axis=0)) % 65536).astype(np.int64)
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
