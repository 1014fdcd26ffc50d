"""Live vs batch current AC/DC ratio: where the live path's flight-to-flight shift comes from.

docs/DIAGNOSIS.md ("In flight") reports the live ratio (median over rotors of
``ln(A_I / I) - ln(ref)``) scattering 0.9-1.7 % from flight to flight against
0.36-0.5 % in the batch histories. This study flies the live vehicle class
in-process (no sockets) through a DIAG_HOVER session with the companion's own
offsets (``excitation_offsets`` at ``offset_hz``, zero-order hold), applied
the way the emulator takes datagrams: at its pacing ticks (``tick_ms``; at
--speedup 2 a 2 ms wall tick is about 4 ms of vehicle time) or, with
``tick_ms=0``, at the first physics step after they are due. It flies the
batch engine at the same air and charge and computes the ratio with the
companion's own feature code (``analyse_sessions``) from:

- ``inst``: the 200 Hz instantaneous samples (what ESC_STATUS and
  ACTUATOR_OUTPUT_STATUS carry, and what the batch records);
- ``avg``: current and command averaged over each 5 ms report interval;
- ``imean``: current averaged over each interval, command instantaneous;
- ``full``: every 1 kHz physics step (no sampling at all);
- ``report``: what the emulator's 200 Hz reports now carry
  (``SimVehicle.esc_report`` and ``reported_outputs``: each interval's mean
  current and command, from the integrals the step keeps at 1 kHz).

The batch records each sample interval's mean current and command
(``sitl_sim.batch``), so ``report`` is the one to compare with it.

Run: ``PYTHONPATH=. nice -n 15 .venv/bin/python -m harness.acdc_alias``
(about a minute). Figures measured with it are in docs/DIAGNOSIS.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.diagnosis import DiagnosisConfig, analyse_sessions
from companion.diagnosis.features import SessionFeatures
from companion.environment_model import HistorySession
from companion.excitation import ExcitationConfig, excitation_offsets
from sitl_sim.batch import BatchSpec, default_amplitude, run_hover_batch
from sitl_sim.params import Environment
from sitl_sim.vehicle import FlightMode, SimVehicle

#: The companion's default offset rate (companion/session/config.py, offset_rate_hz).
OFFSET_RATE_HZ = 60.0
#: ESC_STATUS / ACTUATOR_OUTPUT_STATUS rate of the flights [Hz].
SAMPLE_RATE_HZ = 200.0
AMPLITUDE = default_amplitude("speed")
CONFIG = DiagnosisConfig()


def ln_ac_dc(feats: SessionFeatures) -> float:
    """The history test's fourth indicator, as the service computes it."""
    return HistorySession.from_features(0.0, feats.to_dict()).ln_current_ac_dc


@dataclass(frozen=True)
class LiveRecord:
    """Every physics step of the measuring interval: time, rpm, current, volts, command."""

    t_s: NDArray[np.float64]
    rpm: NDArray[np.float64]
    current_a: NDArray[np.float64]
    voltage_v: NDArray[np.float64]
    command: NDArray[np.float64]
    #: What the 200 Hz reports carry at every fifth step (``esc_report``,
    #: ``reported_outputs``: interval means).
    report_current_a: NDArray[np.float64]
    report_command: NDArray[np.float64]

    def _ratio(self, t, rpm, cur, volt, cmd) -> float:  # type: ignore[no-untyped-def]
        f = analyse_sessions(t, rpm[None], volt[None], cur[None], t, cmd[None], CONFIG)[0]
        return ln_ac_dc(f)

    def ratios(self) -> dict[str, float]:
        """``inst``, ``avg`` and ``full`` (module docstring)."""
        per = round(1.0 / (SAMPLE_RATE_HZ * float(np.median(np.diff(self.t_s)))))
        n = (len(self.t_s) // per) * per
        s = slice(per - 1, n, per)

        def mean(x: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.asarray(x[:n].reshape(-1, per, x.shape[1]).mean(axis=1))

        t, w, v = self.t_s[s], self.rpm[s], self.voltage_v[s]
        return {
            "inst": self._ratio(t, w, self.current_a[s], v, self.command[s]),
            "avg": self._ratio(t, w, mean(self.current_a), v, mean(self.command)),
            "imean": self._ratio(t, w, mean(self.current_a), v, self.command[s]),
            "full": self._ratio(self.t_s, self.rpm, self.current_a, self.voltage_v, self.command),
            "report": self._ratio(t, w, self.report_current_a, v, self.report_command),
        }


def fly_live(
    env: Environment,
    soc: float,
    *,
    tick_ms: float = 0.0,
    offset_hz: float = OFFSET_RATE_HZ,
    measure_s: float = 20.0,
    seed: int = 3,
) -> LiveRecord:
    """One DIAG_HOVER session of the live vehicle (noise ``none``), offsets at the ticks."""
    v = SimVehicle(noise="none", seed=seed, environment=env)
    v.set_param("SIM_BATT_SOC", soc)
    assert v.arm(True).accepted and v.takeoff(5.0).accepted
    while v.landed_state != 2 or not v.is_steady_hover():
        v.advance(0.1)
    v.advance(1.0)
    assert v.set_mode(int(FlightMode.DIAG_HOVER)).accepted
    exc = ExcitationConfig(amplitude=AMPLITUDE, ramp_s=1.0)
    t0 = v.time_s
    t_meas0 = t0 + exc.ramp_s + 3.0
    t_stop = t_meas0 + measure_s + 1.0 + exc.ramp_s
    dt = v.physics_dt_s
    next_send, next_tick = t0, t0
    latest: tuple[float, ...] | None = None
    rows: list[tuple[float, ...]] = []
    reports: list[tuple[float, ...]] = []
    per = round(1.0 / (SAMPLE_RATE_HZ * dt))
    while v.time_s < t_stop - 1e-9:
        now = v.time_s
        while next_send <= now + 1e-9:  # the companion sends on its grid...
            latest = excitation_offsets(exc, next_send, t0, t_stop)
            next_send += 1.0 / offset_hz
        if now >= next_tick - 1e-9:  # ...the emulator takes the newest at its tick
            if latest is not None:
                v.submit_offsets(latest)
                latest = None
            next_tick += tick_ms * 1e-3
        v.advance(dt)
        if t_meas0 - 0.5 / SAMPLE_RATE_HZ < v.time_s < t_meas0 + measure_s:
            e = v.esc_sample()
            rows.append((e.time_s, *e.rpm, *e.current_a, *e.voltage_v, *v.actuator_outputs()))
            if len(rows) % per == 0 or len(rows) == 1:
                # The reports at the sample instants; the one at the first step
                # opens the first interval (so the first report's mean is over
                # one step fewer than the others').
                r = (*v.esc_report().current_a, *v.reported_outputs())
                if len(rows) % per == 0:
                    reports.append(r)
    assert v.mode is FlightMode.DIAG_HOVER
    a = np.array(rows)
    n = v.params.n_rotors
    rep = np.array(reports)
    cols = [a[:, 1 + k * n : 1 + (k + 1) * n] for k in range(4)]
    return LiveRecord(a[:, 0], cols[0], cols[1], cols[2], cols[3], rep[:, :n], rep[:, n:])


def fly_batch(
    envs: list[Environment], socs: list[float], *, measure_s: float = 20.0, seed: int = 3
) -> list[float]:
    """The batch engine's ratio at the same air and charge (one vehicle each)."""
    n = len(envs)
    spec = BatchSpec(
        kt_scale=np.ones((n, 4)),
        friction_nms_rad=np.zeros((n, 4)),
        seeds=np.full(n, seed, dtype=np.int64),
        duration_s=measure_s,
        settle_s=3.0,
        excitation_amplitude=AMPLITUDE,
        sample_rate_hz=SAMPLE_RATE_HZ,
        temperature_c=np.array([e.temperature_c for e in envs]),
        baro_alt_m=np.array([e.baro_alt_m for e in envs]),
        soc=np.array(socs),
    )
    rec = run_hover_batch(spec, threads=False)
    fs = analyse_sessions(
        rec.t_s, rec.rpm, rec.voltage_v, rec.current_a, rec.t_s, rec.command, CONFIG
    )
    return [ln_ac_dc(f) for f in fs]


def main() -> None:
    envs = [Environment(baro_alt_m=0.0), Environment(baro_alt_m=1500.0)]
    cases = [(e, s) for s in (1.0, 0.75) for e in envs]
    batch = fly_batch([c[0] for c in cases], [c[1] for c in cases])
    print("live - batch, ln ratio (x100 = %); batch ratio in the first column")
    for tick_ms in (0.0, 4.0, 4.1, 4.2, 4.4):
        for (env, soc), rb in zip(cases, batch, strict=True):
            r = fly_live(env, soc, tick_ms=tick_ms).ratios()
            print(
                f"tick {tick_ms:3.1f} ms  ln_rho {math.log(env.density_ratio):+.3f} soc {soc:.2f}"
                f"  batch {rb:+.5f}  " + "  ".join(f"{k} {x - rb:+.5f}" for k, x in r.items()),
                flush=True,
            )


if __name__ == "__main__":
    main()
