"""What the session knows of the vehicle: latest reports, the steady-hover gate,
ESC freshness and rates, the vehicle clock. Pure (no clock of its own).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.excitation import VehicleClock
from companion.session.actions import (
    _LANDED_NAMES,
    MAV_LANDED_STATE_IN_AIR,
)
from companion.session.config import GateConfig
from companion.telemetry import (
    ActuatorReport,
    AttitudeReport,
    EscInfoReport,
    EscReport,
    ExtendedStateReport,
    HeartbeatReport,
    PositionReport,
    StatusTextReport,
    TelemetryReport,
)
from rotorlink.stacks import GENERIC, Stack

__all__ = [
    "GateStatus",
    "VehicleMonitor",
    "arrival_jitter_s",
    "tilt_rad",
]


# ----------------------------------------------------------------------------- vehicle monitor


@dataclass(frozen=True)
class GateStatus:
    """The gate's verdict at one instant.

    Attributes
    ----------
    ok
        All conditions hold, steadily for ``steady_time_s``.
    missing
        Every unmet condition, readable ("not armed", "on ground",
        "ESC 3 telemetry lost", "steady for 1.2 s of 5 s").
    blocking
        The subset of ``missing`` that makes a session unsafe or impossible
        now (everything except not-yet-steady motion): a ground-station start
        is DENIED for these and merely waits for the rest.
    steady_for_s
        How long [vehicle s] all conditions have held continuously (0 if not).
    """

    ok: bool
    missing: tuple[str, ...]
    blocking: tuple[str, ...]
    steady_for_s: float

    @property
    def reason(self) -> str:
        """``missing`` as one phrase."""
        return ", ".join(self.missing) if self.missing else "ready"


class VehicleMonitor:
    """Latest vehicle state from the reports: the gate and the loss checks.

    Pure bookkeeping, O(n_rotors) per report. Owns the :class:`VehicleClock`.
    """

    def __init__(self, n_rotors: int, gate: GateConfig) -> None:
        self._n = n_rotors
        self._cfg = gate
        self.clock = VehicleClock()
        self.heartbeat: HeartbeatReport | None = None
        self.landed_state: int | None = None
        self.attitude: AttitudeReport | None = None
        self.position: PositionReport | None = None
        self.last_statustext: StatusTextReport | None = None
        self.temperature_c: tuple[float, ...] | None = None
        self.rebooted = False
        #: The stack the vehicle runs (names modes; which modes hold position).
        self.stack: Stack = GENERIC
        #: Which ESCs the latest ESC report refreshed (packet counter moved, or a
        #: value changed): ESCs refreshed round-robin repeat old values between
        #: their own refreshes, on every stack.
        self.last_fresh: tuple[bool, ...] = ()
        self._esc_last: list[tuple[float, float, float] | None] = [None] * n_rotors
        self._esc_fresh_v: list[deque[float]] = [deque(maxlen=512) for _ in range(n_rotors)]
        self._esc_seen_s = [-math.inf] * n_rotors
        #: Newest ``received_s`` of any report from the vehicle: the evidence that the
        #: link delivered up to then (see :meth:`esc_problems`).
        self._rx_s = -math.inf
        #: When the consumer last read everything the link held (:meth:`link_read`).
        self._read_s: float | None = None
        self._esc_valid_s = [-math.inf] * n_rotors
        self._att_ok_since: float | None = None
        self._pos_ok_since: float | None = None
        self._state_ok_since: float | None = None
        self._alt_ref_m: float | None = None

    # --- intake -----------------------------------------------------------------------------

    def update(self, report: TelemetryReport) -> None:
        """Take one report."""
        if report.received_s > self._rx_s:
            self._rx_s = report.received_s
        if isinstance(report, EscReport):
            self._observe_time(report.received_s, report.time_s)
            if not report.sample_count and self._take_esc_status(report):
                return
            self.last_fresh = self.fresh_mask(report, record=True)
            seen, valid, received_s = self._esc_seen_s, self._esc_valid_s, report.received_s
            for i, rpm in enumerate(report.rpm[: self._n]):
                if math.isfinite(rpm):
                    seen[i] = received_s
                    if rpm > 0.0:
                        valid[i] = received_s
        elif isinstance(report, ActuatorReport):
            self._observe_time(report.received_s, report.time_s)
        elif isinstance(report, AttitudeReport):
            self._observe_time(report.received_s, report.time_s)
            tilt = tilt_rad(report)
            if math.isnan(tilt):
                # Unusable: not steady, and not fresh either (it cannot show an excursion).
                self._att_ok_since = None
                return
            self.attitude = report
            if tilt > self._cfg.max_tilt_rad:
                self._att_ok_since = None
            elif self._att_ok_since is None:
                self._att_ok_since = report.time_s
        elif isinstance(report, PositionReport):
            self._observe_time(report.received_s, report.time_s)
            if not (
                math.isfinite(report.x_m)
                and math.isfinite(report.y_m)
                and math.isfinite(report.z_m)
            ):
                self._pos_ok_since = None
                self._alt_ref_m = None
                return
            self.position = report
            cfg = self._cfg
            steady = (
                math.hypot(report.vx_m_s, report.vy_m_s) <= cfg.max_horizontal_speed_m_s
                and abs(report.vz_m_s) <= cfg.max_vertical_speed_m_s
            )
            if steady and self._alt_ref_m is not None:
                steady = abs(report.z_m - self._alt_ref_m) <= cfg.max_altitude_change_m
            if not steady:
                self._pos_ok_since = None
                self._alt_ref_m = None
            elif self._pos_ok_since is None:
                self._pos_ok_since = report.time_s
                self._alt_ref_m = report.z_m
        elif isinstance(report, EscInfoReport):
            self._observe_time(report.received_s, report.time_s)
            self.temperature_c = report.temperature_c
        elif isinstance(report, HeartbeatReport):
            self.heartbeat = report
            if not report.armed or report.custom_mode not in self.stack.hold_modes:
                self._state_ok_since = None
        elif isinstance(report, ExtendedStateReport):
            self.landed_state = report.landed_state
            if report.landed_state != MAV_LANDED_STATE_IN_AIR:
                self._state_ok_since = None
        elif isinstance(report, StatusTextReport) and not report.text.startswith("RH: "):
            # Our own reports may come back through the autopilot's routing.
            self.last_statustext = report

    def _take_esc_status(self, report: EscReport) -> bool:
        """:meth:`update`'s ESC bookkeeping (``fresh_mask(record=True)``, then the seen
        and valid times) in one pass, for reports without packet counters whose three
        value tuples are equally long (ESC_STATUS, 250 times a second); False, having
        done nothing, for any other report."""
        rpms, currents, voltages = report.rpm, report.current_a, report.voltage_v
        if not len(rpms) == len(currents) == len(voltages):
            return False
        last, fresh_v = self._esc_last, self._esc_fresh_v
        seen, valid = self._esc_seen_s, self._esc_valid_s
        received_s, time_s = report.received_s, report.time_s
        isfinite = math.isfinite
        out: list[bool] = []
        for i, triple in enumerate(zip(rpms[: self._n], currents, voltages, strict=False)):
            rpm = triple[0]
            if isfinite(rpm):
                seen[i] = received_s
                if rpm > 0.0:
                    valid[i] = received_s
                if triple != last[i]:
                    last[i] = triple
                    fresh_v[i].append(time_s)
                    out.append(True)
                    continue
            out.append(False)
        self.last_fresh = tuple(out)
        return True

    def fresh_mask(self, report: EscReport, *, record: bool = False) -> tuple[bool, ...]:
        """Which ESCs in ``report`` carry a new sample.

        A sample is new when the ESC's packet counter moved (ESC_TELEMETRY's
        ``count``), or, for messages without one, when any of its values changed.

        With ``record`` the new values become the reference and the fresh
        sample times feed :meth:`esc_rate_hz`.
        """
        out: list[bool] = []
        rpms, currents, voltages = report.rpm, report.current_a, report.voltage_v
        n = min(self._n, len(rpms), len(currents), len(voltages))
        counts = report.sample_count
        last = self._esc_last
        isfinite = math.isfinite
        if not counts:
            # ESC_STATUS (no packet counters): the keys are the value triples, built by
            # zip in one go (this runs for every ESC report, 250 times a second).
            for i, triple in enumerate(zip(rpms[:n], currents, voltages, strict=False)):
                fresh = triple != last[i] and isfinite(triple[0])
                if record and fresh:
                    last[i] = triple
                    self._esc_fresh_v[i].append(report.time_s)
                out.append(fresh)
            return tuple(out)
        for i in range(n):
            rpm = rpms[i]
            if len(counts) > i:
                # The ESC's own packet counter: a repeat of every value is still a sample.
                key: tuple[float, float, float] = (float(counts[i]), 0.0, 0.0)
            else:
                key = (rpm, currents[i], voltages[i])
            fresh = key != last[i] and isfinite(rpm)
            if record and fresh:
                last[i] = key
                self._esc_fresh_v[i].append(report.time_s)
            out.append(fresh)
        return tuple(out)

    def esc_rate_hz(self, span_s: float = 3.0) -> tuple[float, ...]:
        """Per-ESC rate of fresh samples over the latest ``span_s`` [vehicle s].

        NaN for an ESC with fewer than three fresh samples, or whose samples
        cover less than a third of ``span_s`` (not measured yet).
        """
        rates: list[float] = []
        latest = self.clock.latest_time_s
        for times in self._esc_fresh_v:
            if latest is None or len(times) < 3:
                rates.append(math.nan)
                continue
            recent = [t for t in times if t >= latest - span_s]
            if len(recent) < 3 or recent[-1] - recent[0] < span_s / 3.0:
                rates.append(math.nan if len(recent) >= 1 else 0.0)
                continue
            rates.append((len(recent) - 1) / (recent[-1] - recent[0]))
        return tuple(rates)

    def _observe_time(self, received_s: float, time_s: float) -> None:
        if self.clock.observe(received_s, time_s):
            self.rebooted = True
            self._att_ok_since = self._pos_ok_since = self._state_ok_since = None
            self._alt_ref_m = None

    # --- queries ----------------------------------------------------------------------------

    # A stream is judged lost against the newest report of any kind, not against the
    # clock: a report that came after the stream's last one shows the link delivered
    # and the stream did not. Against ``now_s`` alone a companion that stalled (its
    # event loop starved longer than a timeout, the backlog not read yet) or a link
    # that paused as a whole would blame the ESCs or the attitude for its own gap.
    # The whole link going silent is judged apart (:meth:`link_silent_s`), against the
    # last time the consumer read the link, not against ``now_s``.

    def link_read(self, read_s: float) -> None:
        """The consumer has read everything the link held at local time ``read_s``.

        The service calls this on every pass of its loop, right after reading the
        socket; a silence is then measured up to that read, so a loop that stalls
        between its read and its checks does not see a silence that is only its own.
        Without calls, ``now_s`` of the queries is taken as read.
        """
        self._read_s = read_s

    def link_silent_s(self, now_s: float) -> float:
        """How long [local s] no report at all came from the vehicle, up to the last
        read of the link (inf if none ever came)."""
        read_s = now_s if self._read_s is None else min(now_s, self._read_s)
        return max(0.0, read_s - self._rx_s)

    def heartbeat_fresh(self, now_s: float) -> bool:
        """A vehicle HEARTBEAT arrived within the timeout of the newest report, and
        the link was not silent for longer than that."""
        hb = self.heartbeat
        timeout = self._cfg.heartbeat_timeout_s
        return (
            hb is not None
            and self._rx_s - hb.received_s <= timeout
            and self.link_silent_s(now_s) <= timeout
        )

    def _stale(self, seen_s: float, timeout_s: float) -> bool:
        # Never seen is stale; otherwise other reports came more than the timeout after.
        return seen_s == -math.inf or self._rx_s - seen_s > timeout_s

    def esc_problems(self, now_s: float, *, in_session: bool) -> list[str]:
        """Readable ESC problems: lost / never seen / zero-rpm ESCs, named 1-based.

        An ESC is lost when other reports from the vehicle arrived more than
        ``esc_timeout_s`` after its last valid sample (``now_s`` is not used: a
        silent link is :meth:`heartbeat_fresh`'s to report).
        """
        timeout = self._cfg.esc_timeout_s
        rx_s = self._rx_s
        # Every ESC fresh and turning (what each session tick finds): nothing to say.
        # A never-seen ESC (-inf) fails the test (inf or NaN is not <= the timeout).
        if (
            self._n
            and all(rx_s - s <= timeout for s in self._esc_seen_s)
            and all(rx_s - s <= timeout for s in self._esc_valid_s)
        ):
            return []
        stale = [i + 1 for i in range(self._n) if self._stale(self._esc_seen_s[i], timeout)]
        if len(stale) == self._n:
            never = all(s == -math.inf for s in self._esc_seen_s)
            return ["no ESC telemetry" if never and not in_session else "ESC telemetry lost"]
        out: list[str] = []
        if stale:
            out.append(f"ESC {', '.join(map(str, stale))} telemetry lost")
        zero = [
            i + 1
            for i in range(self._n)
            if (i + 1) not in stale and self._stale(self._esc_valid_s[i], timeout)
        ]
        if zero:
            out.append(f"ESC {', '.join(map(str, zero))} reports 0 rpm")
        return out

    def telemetry_problems(self, now_s: float) -> list[str]:
        """ATTITUDE / LOCAL_POSITION_NED missing or stale (against the newest report,
        as in :meth:`esc_problems`)."""
        timeout = self._cfg.telemetry_timeout_s
        out: list[str] = []
        if self.attitude is None:
            out.append("no attitude telemetry")
        elif self._stale(self.attitude.received_s, timeout):
            out.append("attitude telemetry lost")
        if self.position is None:
            out.append("no position telemetry")
        elif self._stale(self.position.received_s, timeout):
            out.append("position telemetry lost")
        return out

    def gate(self, now_s: float) -> GateStatus:
        """Evaluate the steady-hover gate at local time ``now_s``."""
        cfg = self._cfg
        blocking: list[str] = []
        hb = self.heartbeat
        if hb is None:
            blocking.append("no heartbeat")
        elif not self.heartbeat_fresh(now_s):
            blocking.append("vehicle heartbeat lost")
        else:
            if not hb.armed:
                blocking.append("not armed")
            if self.landed_state != MAV_LANDED_STATE_IN_AIR:
                blocking.append(_LANDED_NAMES.get(self.landed_state or 0, "not airborne"))
            stack = self.stack
            if hb.custom_mode not in stack.hold_modes:
                blocking.append(
                    f"not in {stack.hold_names()} (in {stack.mode_name(hb.custom_mode)})"
                )
        blocking += self.esc_problems(now_s, in_session=False)
        blocking += self.telemetry_problems(now_s)

        latest = self.clock.latest_time_s
        if blocking or latest is None:
            self._state_ok_since = None
        elif self._state_ok_since is None:
            self._state_ok_since = latest

        waiting: list[str] = []
        att, pos = self.attitude, self.position
        if att is not None and self._att_ok_since is None:
            waiting.append(
                f"tilt {math.degrees(tilt_rad(att)):.1f} deg > "
                f"{math.degrees(cfg.max_tilt_rad):.1f} deg"
            )
        if pos is not None and self._pos_ok_since is None:
            h = math.hypot(pos.vx_m_s, pos.vy_m_s)
            if h > cfg.max_horizontal_speed_m_s:
                waiting.append(
                    f"horizontal speed {h:.2f} m/s > {cfg.max_horizontal_speed_m_s:g} m/s"
                )
            elif abs(pos.vz_m_s) > cfg.max_vertical_speed_m_s:
                waiting.append(
                    f"vertical speed {abs(pos.vz_m_s):.2f} m/s > {cfg.max_vertical_speed_m_s:g} m/s"
                )
            else:
                waiting.append(f"altitude changed by more than {cfg.max_altitude_change_m:g} m")

        steady_for = 0.0
        sinces = (self._att_ok_since, self._pos_ok_since, self._state_ok_since)
        if latest is not None and not blocking and not waiting and None not in sinces:
            steady_for = max(0.0, latest - max(s for s in sinces if s is not None))
            if steady_for < cfg.steady_time_s:
                waiting.append(f"steady for {steady_for:.1f} s of {cfg.steady_time_s:g} s")
        missing = tuple(blocking + waiting)
        return GateStatus(
            ok=not missing, missing=missing, blocking=tuple(blocking), steady_for_s=steady_for
        )


def arrival_jitter_s(stamps: Sequence[float]) -> float:
    """Timing noise of arrival-stamped samples [s]; NaN with fewer than 10 samples.

    ``1.4826 * MAD(d - median(d)) / sqrt(2)`` over the intervals ``d``: the MAD
    ignores the occasional batch gap, and each interval carries the error of
    two stamps.

    Examples
    --------
    >>> round(arrival_jitter_s([0.01 * k for k in range(50)]), 6)
    0.0
    """
    if len(stamps) < 10:
        return math.nan
    d = np.diff(np.asarray(stamps, dtype=float))
    dev = np.abs(d - np.median(d))
    return float(1.4826 * np.median(dev) / math.sqrt(2.0))


def tilt_rad(att: AttitudeReport) -> float:
    """Angle between the body z axis and the vertical [rad]."""
    if not (math.isfinite(att.roll_rad) and math.isfinite(att.pitch_rad)):
        return math.nan  # math.cos(inf) raises; NaN through the clamp would read as level
    c = math.cos(att.roll_rad) * math.cos(att.pitch_rad)
    return math.acos(max(-1.0, min(1.0, c)))
