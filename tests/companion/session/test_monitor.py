"""VehicleMonitor's one-pass ESC_STATUS bookkeeping keeps what the general path keeps."""

from __future__ import annotations

import math
import random

from companion.session import GateConfig
from companion.session.monitor import VehicleMonitor
from companion.telemetry import EscReport


class _GeneralPath(VehicleMonitor):
    """The monitor with the ESC_STATUS shortcut turned off."""

    def _take_esc_status(self, report: EscReport) -> bool:
        return False


def test_esc_status_shortcut_equals_the_general_path() -> None:
    rng = random.Random(3)
    fast, slow = VehicleMonitor(4, GateConfig()), _GeneralPath(4, GateConfig())
    rpm = [9000.0, 9100.0, 9200.0, 9300.0]
    for k in range(3000):
        # Round-robin refreshes (repeats), NaN and zero rpm, a short report now and then.
        i = rng.randrange(4)
        rpm[i] = rng.choice([rpm[i] + 1.0, 0.0, math.nan, math.inf, 9000.0 + k % 7])
        n = 3 if k % 97 == 0 else 4
        t = 0.004 * k
        rep = EscReport(
            received_s=t + 0.001 * rng.random(),
            time_s=t,
            rpm=tuple(rpm[:n]),
            voltage_v=(15.0,) * n,
            current_a=tuple(rng.choice([1.0, 1.0, 2.0]) for _ in range(n)),
        )
        fast.update(rep)
        slow.update(rep)
        assert fast.last_fresh == slow.last_fresh
        assert fast._esc_seen_s == slow._esc_seen_s
        assert fast._esc_valid_s == slow._esc_valid_s
        assert fast._esc_last == slow._esc_last
        if k % 100 == 0:
            assert fast.esc_problems(t, in_session=True) == slow.esc_problems(t, in_session=True)
            got, want = fast.esc_rate_hz(), slow.esc_rate_hz()
            assert all(
                (g == w) or (math.isnan(g) and math.isnan(w))
                for g, w in zip(got, want, strict=True)
            )
    # A report with unequal value tuples is the general path's.
    odd = EscReport(
        received_s=99.0, time_s=99.0, rpm=(1.0,) * 4, voltage_v=(15.0,) * 3, current_a=(1.0,) * 4
    )
    assert not fast._take_esc_status(odd)
