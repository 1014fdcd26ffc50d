"""The ESC telemetry model (docs/TELEMETRY.md): refresh, means, wire formats, stamps."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest
from numpy.typing import NDArray

from sitl_sim.esc_telemetry import (
    TELEMETRY_PRESETS,
    EscTelemetryCore,
    EscTelemetryModel,
    encode_rpm,
    esc_telemetry,
    telemetry_preset,
)
from sitl_sim.personality.esc import EscRoundRobin

RPM = 60.0 / (2.0 * math.pi)


@dataclass(frozen=True)
class Record:
    t_s: NDArray[np.float64]
    omega_rad_s: NDArray[np.float64]
    current_a: NDArray[np.float64]
    voltage_v: NDArray[np.float64]
    charge_as: NDArray[np.float64] | None = None


def _record(fs: float = 1000.0, dur: float = 2.0, n_veh: int = 2, seed: int = 0) -> Record:
    """Four rotors with distinct speeds, a current with 5 Hz and 130 Hz content."""
    k = round(fs * dur)
    t = 3.0 + np.arange(k) / fs
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi, (n_veh, 1, 4))
    w = 480.0 + 10.0 * np.arange(4) + 15.0 * np.sin(2 * np.pi * 5 * t[None, :, None] + phase)
    i = (
        2.6
        + 0.1 * np.arange(4)
        + 0.9 * np.sin(2 * np.pi * 5 * t[None, :, None] + phase)
        + 0.4 * np.sin(2 * np.pi * 130 * t[None, :, None])
    )
    v = 15.1 - 0.001 * (t - 3.0)[None, :, None] * np.ones((n_veh, 1, 4))
    # The core's charge integral: left Riemann sum of the current at every step.
    dt = 1.0 / fs
    q = np.concatenate([np.zeros((n_veh, 1, 4)), np.cumsum(i[:, :-1] * dt, axis=1)], axis=1)
    return Record(t, w, i, v, q)


def test_round_robin_refresh_instants_and_counts() -> None:
    rec = _record()
    model = EscTelemetryModel(esc_rate_hz=25.0)
    out = esc_telemetry(rec, model)
    # ESC i at anchor + (k n + i) / (n rate): one poll every 10 ms, ESC 1..4 in turn.
    assert out.n_messages == 200
    assert np.allclose(out.refresh_t_s, 3.0 + np.arange(200) * 0.01)
    assert np.array_equal(np.argmax(out.fresh, axis=1), np.arange(200) % 4)
    assert np.all(out.fresh.sum(axis=1) == 1)
    for i in range(4):
        times = out.refresh_t_s[out.fresh[:, i]]
        assert np.allclose(np.diff(times), 0.04)  # 25 Hz per ESC
    assert out.count[-1].tolist() == [51, 51, 51, 51]  # initial fill + 50 refreshes
    assert np.array_equal(out.t_s, out.refresh_t_s)  # timestamped


def test_refresh_takes_the_sample_at_or_after_its_instant() -> None:
    rec = _record(fs=200.0)
    out = esc_telemetry(rec, EscTelemetryModel(esc_rate_hz=60.0))  # 240 polls/s on a 200 Hz grid
    nominal = 3.0 + np.arange(out.n_messages) / 240.0
    assert np.all(out.refresh_t_s >= nominal - 1e-9)
    assert np.all(out.refresh_t_s - nominal < 1 / 200.0)
    with pytest.raises(ValueError, match="exceeds"):
        esc_telemetry(rec, EscTelemetryModel(esc_rate_hz=250.0))


def test_values_are_held_between_refreshes_and_received_as_nan() -> None:
    rec = _record(n_veh=1)
    out = esc_telemetry(rec, EscTelemetryModel(esc_rate_hz=10.0, mean_current=False))
    rpm = rec.omega_rad_s[0] * RPM
    for m in range(out.n_messages):
        for i in range(4):
            last = np.flatnonzero(out.fresh[: m + 1, i])
            j = out.sample_index[last[-1]] if last.size else 0  # the initial fill
            assert out.rpm[0, m, i] == pytest.approx(rpm[j, i])
            assert out.current_a[0, m, i] == pytest.approx(rec.current_a[0, j, i])
    t, r, v, c = out.received()
    assert np.array_equal(np.isfinite(r[0]), out.fresh)
    assert np.array_equal(np.isfinite(c[0]), out.fresh)
    assert np.array_equal(np.isfinite(v[0]), out.fresh)
    assert t is out.t_s


def test_mean_current_is_the_true_mean_since_the_previous_refresh() -> None:
    rec = _record()
    out = esc_telemetry(rec, EscTelemetryModel(esc_rate_hz=25.0))
    for i in range(4):
        rows = np.flatnonzero(out.fresh[:, i])
        j = out.sample_index[rows]
        for a, b, m in zip(j[:-1], j[1:], rows[1:], strict=True):
            true = rec.current_a[:, a:b, i].mean(axis=1)  # the left sum the core keeps
            assert np.allclose(out.current_a[:, m, i], true)
        # The first refresh of each ESC is a point sample, as in the live path.
        assert np.allclose(out.current_a[:, rows[0], i], rec.current_a[:, j[0], i])


def test_mean_current_without_a_charge_integral_uses_the_samples() -> None:
    # A ramp: the trapezoid is exact.
    t = np.arange(400) / 200.0
    cur = (1.0 + 0.5 * t)[None, :, None] * np.ones((1, 1, 4))
    rec = Record(t, np.full_like(cur, 400.0), cur, np.full_like(cur, 15.0))
    out = esc_telemetry(rec, EscTelemetryModel(esc_rate_hz=10.0))
    for i in range(4):
        rows = np.flatnonzero(out.fresh[:, i])
        tt = out.refresh_t_s[rows]
        expect = 1.0 + 0.5 * 0.5 * (tt[1:] + tt[:-1])
        assert np.allclose(out.current_a[0, rows[1:], i], expect)


def test_noise_rides_on_the_clean_mean() -> None:
    clean = _record(n_veh=1)
    noise = np.random.default_rng(3).normal(0, 0.25, clean.current_a.shape)
    noisy = Record(clean.t_s, clean.omega_rad_s, clean.current_a + noise, clean.voltage_v)
    a = esc_telemetry(noisy, EscTelemetryModel(esc_rate_hz=25.0), clean=clean)
    b = esc_telemetry(clean, EscTelemetryModel(esc_rate_hz=25.0))
    rows = np.arange(a.n_messages)
    esc = np.argmax(a.fresh, axis=1)
    diff = a.current_a[0, rows, esc] - b.current_a[0, rows, esc]
    assert np.allclose(diff, noise[0, a.sample_index, esc])


def test_quantisation_of_the_wire_formats() -> None:
    rec = _record(n_veh=1)
    blh = esc_telemetry(rec, telemetry_preset("blheli32"), np.random.default_rng(0))
    assert np.allclose(blh.rpm, np.round(blh.rpm))
    assert np.allclose(blh.current_a * 100, np.round(blh.current_a * 100))
    assert np.allclose(blh.voltage_v * 100, np.round(blh.voltage_v * 100))
    edt = esc_telemetry(rec, telemetry_preset("edt"))
    assert np.allclose(edt.current_a, np.round(edt.current_a))  # 1 A steps
    assert np.allclose(edt.voltage_v * 4, np.round(edt.voltage_v * 4))  # 0.25 V steps


def test_edt_speed_every_frame_current_slow() -> None:
    rec = _record(n_veh=1, dur=4.0)
    out = esc_telemetry(rec, telemetry_preset("edt"))
    assert out.n_messages == rec.t_s.size  # every sample, every ESC
    assert out.fresh.all()
    # Current changes only at its ~1 Hz frames (four per ESC in 4 s, plus the fill).
    for i in range(4):
        changes = np.count_nonzero(np.diff(out.current_a[0, :, i]))
        assert changes <= 4


def test_low_pass_smooths_the_current() -> None:
    rec = _record(n_veh=1)
    raw = esc_telemetry(rec, EscTelemetryModel(esc_rate_hz=50.0))
    lp = esc_telemetry(rec, EscTelemetryModel(esc_rate_hz=50.0, current_tau_s=0.05))
    rows = np.flatnonzero(raw.fresh[:, 0])
    x, y = raw.current_a[0, rows, 0], lp.current_a[0, rows, 0]
    assert y[0] == pytest.approx(x[0])
    a = math.exp(-0.02 / 0.05)
    assert y[1] == pytest.approx(a * y[0] + (1 - a) * x[1])
    assert np.std(y) < np.std(x)


def test_arrival_times_uniform_jitter_statistics() -> None:
    rec = _record(fs=200.0, dur=20.0, n_veh=20)
    model = EscTelemetryModel(esc_rate_hz=25.0, timestamps=False, latency_s=0.002, jitter_s=0.005)
    out = esc_telemetry(rec, model, np.random.default_rng(0))
    assert out.t_s.shape == (20, out.n_messages)
    delay = out.t_s - out.refresh_t_s[None, :]
    # 10 ms between polls, at most 5 ms of jitter: FIFO never holds a message back.
    assert delay.min() >= 0.002 and delay.max() <= 0.007
    assert delay.mean() == pytest.approx(0.0045, abs=1e-4)
    assert delay.std() == pytest.approx(0.005 / math.sqrt(12), rel=0.03)
    assert np.all(np.diff(out.t_s, axis=1) >= 0)


def test_arrival_times_exponential_jitter_statistics_and_fifo() -> None:
    rec = _record(fs=200.0, dur=20.0, n_veh=20)
    model = EscTelemetryModel(
        esc_rate_hz=25.0, timestamps=False, latency_s=0.003, jitter_s=0.002, jitter="exponential"
    )
    out = esc_telemetry(rec, model, np.random.default_rng(1))
    delay = out.t_s - out.refresh_t_s[None, :]
    assert delay.min() >= 0.003
    assert delay.mean() == pytest.approx(0.005, abs=2e-4)  # latency + mean jitter
    assert np.all(np.diff(out.t_s, axis=1) >= 0)  # first in, first out
    with pytest.raises(ValueError, match="rng"):
        esc_telemetry(rec, model)


def test_presets() -> None:
    assert set(TELEMETRY_PRESETS) >= {"ideal", "dronecan", "blheli32", "edt"}
    assert TELEMETRY_PRESETS["ideal"].is_identity
    assert TELEMETRY_PRESETS["blheli32"].esc_rate_hz == 10.0
    assert not TELEMETRY_PRESETS["blheli32"].timestamps
    assert TELEMETRY_PRESETS["dronecan"].timestamps
    m = TELEMETRY_PRESETS["blheli32"].with_overrides(esc_rate_hz=25.0, timestamps=True)
    assert (m.esc_rate_hz, m.timestamps, m.name) == (25.0, True, "blheli32")
    with pytest.raises(ValueError, match="unknown telemetry preset"):
        telemetry_preset("bogus")
    with pytest.raises(ValueError, match="esc_rate_hz"):
        EscTelemetryModel(esc_rate_hz=0.0)


@dataclass(frozen=True)
class _Sample:
    time_s: float
    rpm: tuple[float, ...]
    voltage_v: tuple[float, ...]
    current_a: tuple[float, ...]
    temperature_c: tuple[float, ...]


#: Every preset, and the paths no preset takes: a round robin with slow current
#: frames, a low-pass, point samples, simultaneous refreshes with mean currents.
_LIVE_MODELS = {
    **{name: m for name, m in TELEMETRY_PRESETS.items() if name != "ideal"},
    "ideal@1000": TELEMETRY_PRESETS["ideal"],
    "blheli32@25": TELEMETRY_PRESETS["blheli32"].with_overrides(esc_rate_hz=25.0),
    "rr-slow-current": EscTelemetryModel(
        esc_rate_hz=50.0, current_rate_hz=3.0, current_quantum_a=0.1, voltage_quantum_v=0.25
    ),
    "low-pass": EscTelemetryModel(esc_rate_hz=50.0, current_tau_s=0.05, current_quantum_a=0.01),
    "edt-low-pass": replace(TELEMETRY_PRESETS["edt"], current_tau_s=0.5, esc_rate_hz=250.0),
    "point": EscTelemetryModel(esc_rate_hz=40.0, mean_current=False, rpm_quantum=1.0),
    "simultaneous": EscTelemetryModel(esc_rate_hz=100.0, round_robin=False),
}


@pytest.mark.parametrize("name", list(_LIVE_MODELS))
def test_live_path_and_batch_path_hold_the_same_bits(name: str) -> None:
    """The live EscRoundRobin (one poll at a time, plain floats) and esc_telemetry
    (every poll at once, vectorised over vehicles) are one model: polled at the
    batch schedule's instants with the same record, they hold the same values,
    counts and mean currents, bit for bit."""
    clean = _record(n_veh=1, dur=4.0)
    rng = np.random.default_rng(7)
    noisy = Record(
        clean.t_s,
        clean.omega_rad_s + rng.normal(0, 1.0, clean.omega_rad_s.shape),
        clean.current_a + rng.normal(0, 0.25, clean.current_a.shape),
        clean.voltage_v + rng.normal(0, 0.05, clean.voltage_v.shape),
    )
    model = _LIVE_MODELS[name]
    batch = esc_telemetry(noisy, model, np.random.default_rng(0), clean=clean)
    assert clean.charge_as is not None
    # The batch path differences the charge from the record's start; this one's is 0.
    assert np.all(clean.charge_as[:, 0] == 0.0)

    def sample(j: int) -> _Sample:
        return _Sample(
            float(noisy.t_s[j]),
            tuple(float(x) for x in noisy.omega_rad_s[0, j] * RPM),
            tuple(float(x) for x in noisy.voltage_v[0, j]),
            tuple(float(x) for x in noisy.current_a[0, j]),
            (30.0,) * 4,
        )

    rate = model.esc_rate_hz if model.esc_rate_hz is not None else 1000.0  # the record's
    simultaneous = model.esc_rate_hz is None or not model.round_robin
    live_model = replace(model, round_robin=False) if simultaneous else model
    live = EscRoundRobin(4, rate, sample(0), live_model)
    assert live.poll_interval_s == pytest.approx(1 / rate if simultaneous else 1 / (4 * rate))
    mean = model.mean_current
    for m, j in enumerate(batch.sample_index.tolist()):
        assert clean.charge_as is not None
        average = (tuple(clean.charge_as[0, j]), tuple(clean.current_a[0, j])) if mean else None
        i = live.poll(sample(j), average)
        if simultaneous:
            assert i is None and batch.fresh[m].all()
        else:
            assert i is not None and batch.fresh[m, i] and batch.fresh[m].sum() == 1
            assert batch.refresh_t_s[m] == live.readings[i].time_s
        held = live.readings
        assert [r.rpm for r in held] == batch.rpm[0, m].tolist()
        assert [r.current_a for r in held] == batch.current_a[0, m].tolist()
        assert [r.voltage_v for r in held] == batch.voltage_v[0, m].tolist()
        assert [r.count for r in held] == batch.count[m].tolist()
    # The model did something: the current was refreshed and, with a mean, averaged.
    changes = np.count_nonzero(np.diff(batch.current_a[0], axis=0))
    assert changes > 0
    if mean and name != "ideal@1000":
        point = noisy.current_a[0, batch.sample_index]
        assert not np.allclose(batch.received()[3][0][batch.fresh], point[batch.fresh])


def test_core_runs_of_polls_split_anywhere_give_the_same_readings() -> None:
    """The core carries its state from call to call: any split of the polls agrees."""
    rec = _record(n_veh=3, dur=3.0)
    assert rec.charge_as is not None
    rpm = rec.omega_rad_s * RPM
    for model in (
        TELEMETRY_PRESETS["edt"].with_overrides(esc_rate_hz=200.0),
        EscTelemetryModel(esc_rate_hz=25.0, current_tau_s=0.1, current_quantum_a=0.01),
        EscTelemetryModel(esc_rate_hz=50.0, current_rate_hz=2.0),
    ):
        idx = np.arange(0, rec.t_s.size, 5)

        def core(model: EscTelemetryModel = model) -> EscTelemetryCore:
            rate = model.esc_rate_hz
            assert rate is not None
            return EscTelemetryCore(
                model, rate, float(rec.t_s[0]), rpm[:, 0], rec.current_a[:, 0], rec.voltage_v[:, 0]
            )

        args = (rpm, rec.current_a, rec.voltage_v, rec.current_a, rec.charge_as)
        whole = core().polls(rec.t_s, idx, *args)
        assert whole is not None
        split = core()
        parts = [split.polls(rec.t_s, chunk, *args) for chunk in np.split(idx, [1, 7, 8, 250])]
        for field in ("fresh", "rpm", "current_a", "voltage_v", "count"):
            axis = 0 if field in ("fresh", "count") else 1
            joined = np.concatenate([getattr(p, field) for p in parts if p is not None], axis=axis)
            assert np.array_equal(joined, getattr(whole, field)), field


def _erpm100_rpm(rpm: float, poles: int) -> int:
    # AP_BLHeli.cpp: the frame carries eRPM / 100; rpm = erpm100 * 200 / motor_poles.
    return (int(rpm * poles / 2) // 100 * 200) // poles


def _dshot_period_rpm(rpm: float, poles: int) -> int:
    # RCOutput_bdshot.cpp: period [us] = mantissa (9 bits) << exponent (3 bits);
    # erpm100 = (600000 + period / 2) / period; rpm = erpm100 * 200 / motor_poles.
    period = int(60e6 / (rpm * poles / 2))
    e = 0
    while (period >> e) > 511:
        e += 1
    q = (period >> e) << e
    return ((600000 + q // 2) // q * 200) // poles


@pytest.mark.parametrize("poles", [12, 14])
def test_erpm_encodings_follow_the_flight_controllers_integer_decoding(poles: int) -> None:
    rpm = np.random.default_rng(poles).uniform(300.0, 15000.0, 5000)
    for encoding, ref in (("erpm100", _erpm100_rpm), ("dshot_period", _dshot_period_rpm)):
        model = EscTelemetryModel(rpm_encoding=encoding, motor_poles=poles)
        got = encode_rpm(rpm, model)
        assert np.array_equal(got, [ref(float(r), poles) for r in rpm]), encoding
        # The live path's scalar form gives the same number for every speed.
        assert [encode_rpm(float(r), model) for r in rpm] == got.tolist()
        if encoding == "erpm100":
            # Steps of 200 / poles rpm (14.3 at 14 poles), truncated.
            assert np.all((rpm - got >= 0.0) & (rpm - got < 200.0 / poles + 1.0))
        else:
            # The eRPM / 100 step (rounded) plus the period's dropped low bits
            # (at most 2 us of 511-1022 us: 0.4 %).
            assert np.all(np.abs(got - rpm) < 200.0 / poles + 0.004 * rpm + 1.0)
    assert telemetry_preset("blheli32").rpm_encoding == "erpm100"
    assert telemetry_preset("edt").rpm_encoding == "dshot_period"
    zero = encode_rpm(np.array([0.0, -5.0, np.nan]), telemetry_preset("blheli32"))
    assert zero[0] == 0.0 and zero[1] == 0.0 and np.isnan(zero[2])
    with pytest.raises(ValueError, match="rpm_encoding"):
        EscTelemetryModel(rpm_encoding="hall")
