"""SimVehicle: flight, trim, null-space excitation, faults, DIAG envelope, reproducibility."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from sitl_sim.params import DEFAULT_PARAMS, friction_for_fraction, hover_equilibrium
from sitl_sim.vehicle import FlightMode, SimVehicle

HOVER_CMD = DEFAULT_PARAMS.hover_command()


def _fly_to_hover(v: SimVehicle, alt: float = 5.0, settle_s: float = 8.0) -> None:
    assert v.arm(True).accepted
    assert v.takeoff(alt).accepted
    v.advance(settle_s)


@pytest.fixture(scope="module")
def hovering() -> SimVehicle:
    v = SimVehicle(noise="none", seed=7)
    _fly_to_hover(v)
    v.advance(4.0)
    return v


def _lockin(t: np.ndarray, x: np.ndarray, f_hz: float) -> float:
    a = np.column_stack(
        [np.sin(2 * np.pi * f_hz * t), np.cos(2 * np.pi * f_hz * t), np.ones_like(t), t]
    )
    c, *_ = np.linalg.lstsq(a, x, rcond=None)
    return float(np.hypot(c[0], c[1]))


def test_takeoff_hold_land() -> None:
    v = SimVehicle(noise="none", seed=1)
    assert v.landed and not v.armed
    assert v.arm(True).accepted
    assert v.takeoff(5.0).accepted
    max_alt = 0.0
    for _ in range(200):
        v.advance(0.05)
        max_alt = max(max_alt, -v.position_ned_m[2])
    assert v.landed_state == 2 and v.mode is FlightMode.POSHOLD
    assert 5.0 * 0.98 < max_alt <= 5.0 * 1.10  # no overshoot above 10 %
    v.advance(6.0)
    x, y, z = v.position_ned_m
    assert math.hypot(x, y) < 0.05 and abs(z + 5.0) < 0.05  # hold within 5 cm
    assert v.land().accepted
    v.advance(12.0)
    assert v.landed and not v.armed
    assert v.position_ned_m[2] == 0.0


def test_hover_trim_matches_analytic_equilibrium() -> None:
    v = SimVehicle(noise="none", seed=1, manufacturing_spread=False)
    _fly_to_hover(v, settle_s=15.0)
    e = v.esc_sample()
    eq = hover_equilibrium(
        DEFAULT_PARAMS, soc=v.battery_remaining, temperature_c=float(np.mean(e.temperature_c))
    )
    for i in range(4):
        assert e.rpm[i] == pytest.approx(eq.rpm, rel=0.01)
        assert e.current_a[i] == pytest.approx(eq.esc_current_a, rel=0.01)
        assert e.voltage_v[i] == pytest.approx(eq.bus_voltage_v, rel=0.01)


def _excite(
    v: SimVehicle, pattern: np.ndarray, seconds: float, skip_s: float = 1.0
) -> dict[str, np.ndarray]:
    v.companion_heartbeat()
    assert v.set_mode(FlightMode.DIAG_HOVER).accepted
    rows: list[tuple[float, ...]] = []
    t_end = v.time_s + seconds
    t0 = v.time_s
    while v.time_s < t_end:
        e = math.sin(2 * math.pi * 5.0 * v.time_s)
        v.submit_offsets(list(e * pattern))
        v.companion_heartbeat()
        v.advance(0.004)
        if v.time_s - t0 >= skip_s:
            r, p, y = v.attitude_rad
            rows.append((v.time_s, r, p, y, v.position_ned_m[2]))
    arr = np.array(rows)
    return {"t": arr[:, 0], "roll": arr[:, 1], "pitch": arr[:, 2], "yaw": arr[:, 3], "z": arr[:, 4]}


def test_null_space_excitation_leaves_roll_pitch_altitude(hovering: SimVehicle) -> None:
    v = copy.deepcopy(hovering)
    a = 0.03 * HOVER_CMD
    tr = _excite(v, a * np.array([1.0, 1.0, -1.0, -1.0]), 6.0)
    assert np.max(np.abs(np.degrees(tr["roll"]))) < 0.2
    assert np.max(np.abs(np.degrees(tr["pitch"]))) < 0.2
    assert np.ptp(tr["z"]) / 2 < 0.02
    # The yaw oscillation: small, and at 5 Hz.
    yaw = np.unwrap(tr["yaw"])
    a5 = _lockin(tr["t"], yaw, 5.0)
    assert 0.0 < math.degrees(a5) < 2.0
    assert a5 > 5 * max(_lockin(tr["t"], yaw, 3.0), _lockin(tr["t"], yaw, 7.5))


def test_projection_removes_a_roll_component(hovering: SimVehicle) -> None:
    a = 0.03 * HOVER_CMD
    pure = a * np.array([1.0, 1.0, -1.0, -1.0])
    roll_part = a * np.array([-1.0, 1.0, 1.0, -1.0])
    tr_pure = _excite(copy.deepcopy(hovering), pure, 4.0)
    tr_mixed = _excite(copy.deepcopy(hovering), pure + roll_part, 4.0)
    max_pure = np.max(np.abs(tr_pure["roll"]))
    assert np.max(np.abs(tr_mixed["roll"])) <= max_pure * 1.05 + 1e-6
    # Control experiment: the same roll component injected behind the
    # projection's back does roll the vehicle, so the check above can fail.
    v = copy.deepcopy(hovering)
    v.companion_heartbeat()
    v.set_mode(FlightMode.DIAG_HOVER)
    inp = v._inp  # deliberately bypassing the safety envelope
    worst = 0.0
    for _ in range(500):
        e = math.sin(2 * math.pi * 5.0 * v.time_s)
        inp.offsets = list(e * (pure + roll_part))
        v.advance(0.004)
        worst = max(worst, abs(v.attitude_rad[0]))
    assert worst > 5 * max_pure


def test_thrust_loss_makes_the_rotor_spin_faster_and_draw_more(hovering: SimVehicle) -> None:
    v = copy.deepcopy(hovering)
    v.set_param("SIM_M3_KT", 0.9)
    v.advance(5.0)
    e = v.esc_sample()
    others = [e.rpm[i] for i in (0, 1, 3)]
    assert e.rpm[2] > 1.02 * max(others)
    assert e.current_a[2] > 1.05 * max(e.current_a[i] for i in (0, 1, 3))


def test_friction_raises_current_at_unchanged_speed(hovering: SimVehicle) -> None:
    v = copy.deepcopy(hovering)
    before = v.esc_sample()
    v.set_param("SIM_M2_FRIC", friction_for_fraction(0.05))
    v.advance(5.0)
    after = v.esc_sample()
    assert after.rpm[1] == pytest.approx(before.rpm[1], rel=0.003)
    assert after.current_a[1] > 1.03 * before.current_a[1]
    assert after.current_a[0] == pytest.approx(before.current_a[0], rel=0.01)


def test_diag_hover_refused_on_ground_and_when_not_armed() -> None:
    v = SimVehicle(noise="none", seed=1)
    out = v.set_mode(FlightMode.DIAG_HOVER)
    assert not out.accepted and "not armed" in out.reason
    v.arm(True)
    out = v.set_mode(FlightMode.DIAG_HOVER)
    assert not out.accepted and "airborne" in out.reason
    assert v.mode is FlightMode.POSHOLD


def test_offsets_fade_after_timeout_and_mode_falls_back(hovering: SimVehicle) -> None:
    v = copy.deepcopy(hovering)
    v.companion_heartbeat()
    assert v.set_mode(FlightMode.DIAG_HOVER).accepted
    a = 0.03 * HOVER_CMD
    for _ in range(100):
        e = math.sin(2 * math.pi * 5.0 * v.time_s)
        v.submit_offsets([a * e, a * e, -a * e, -a * e])
        v.companion_heartbeat()
        v.advance(0.01)
    t_stop = v.time_s
    timeout = v.get_param("DIAG_TIMEOUT")
    gone_at = None
    back_at = None
    while v.time_s - t_stop < 1.5:
        v.companion_heartbeat()
        v.advance(0.005)
        if gone_at is None and all(x == 0.0 for x in v.applied_offsets()):
            gone_at = v.time_s - t_stop
        if back_at is None and v.mode is FlightMode.POSHOLD:
            back_at = v.time_s - t_stop
    assert gone_at is not None and gone_at <= timeout + 0.1
    assert back_at is not None and back_at <= 1.1
    assert any("back to POSHOLD" in e.text for e in v.pop_events())


def test_offsets_are_clipped_to_diag_max_amp(hovering: SimVehicle) -> None:
    v = copy.deepcopy(hovering)
    v.companion_heartbeat()
    v.set_mode(FlightMode.DIAG_HOVER)
    v.set_param("DIAG_MAX_AMP", 0.02)
    v.submit_offsets([0.5, 0.5, -0.5, -0.5])
    assert max(abs(x) for x in v.applied_offsets()) <= 0.02 + 1e-12
    with pytest.raises(ValueError):
        v.set_param("DIAG_MAX_AMP", math.nan)
    with pytest.raises(KeyError):
        v.set_param("NOPE", 1.0)


def test_seeded_runs_are_bit_reproducible() -> None:
    def run(seed: int) -> list[tuple[float, ...]]:
        v = SimVehicle(noise="realistic", seed=seed)
        _fly_to_hover(v, settle_s=3.0)
        out = []
        for _ in range(20):
            v.advance(0.05)
            e = v.esc_sample()
            out.append(e.rpm + e.current_a + e.voltage_v)
        return out

    assert run(11) == run(11)
    assert run(11) != run(12)


def test_sim_esc_mode_parameter() -> None:
    v = SimVehicle(noise="none", seed=1)
    assert v.get_param("SIM_ESC_MODE") == 0.0 and v.esc_mode == "speed"
    assert SimVehicle(DEFAULT_PARAMS.with_esc_mode("duty")).get_param("SIM_ESC_MODE") == 1.0
    for bad in (0.5, 2.0, -1.0):
        with pytest.raises(ValueError):
            v.set_param("SIM_ESC_MODE", bad)
    assert v.set_param("SIM_ESC_MODE", 1.0) == 1.0
    assert v.esc_mode == "duty" and v.params.propulsion.esc_mode == "duty"


def test_duty_esc_vehicle_hovers_at_the_speed_esc_vehicles_speed() -> None:
    rpm = {}
    for mode in ("speed", "duty"):
        v = SimVehicle(
            DEFAULT_PARAMS.with_esc_mode(mode), noise="none", seed=1, manufacturing_spread=False
        )
        assert v.arm(True).accepted and v.takeoff(5.0).accepted
        worst = 0.0
        for _ in range(80):
            v.advance(0.1)
            worst = max(worst, -v.position_ned_m[2])
        assert worst <= 5.0 * 1.10
        z0 = v.position_ned_m[2]
        v.advance(2.0)
        assert abs(v.position_ned_m[2] - z0) < 0.02 and abs(v.position_ned_m[2] + 5.0) < 0.05
        rpm[mode] = v.esc_sample().rpm
        # The applied command is the hover command of the mode: speed reference or duty.
        cmd = DEFAULT_PARAMS.with_esc_mode(mode).hover_command()
        assert all(u == pytest.approx(cmd, rel=0.01) for u in v.actuator_outputs())
    for a, b in zip(rpm["speed"], rpm["duty"], strict=True):
        assert b == pytest.approx(a, rel=1e-3)


def test_switching_sim_esc_mode_in_hover_is_bumpless(hovering: SimVehicle) -> None:
    v = copy.deepcopy(hovering)
    z0 = v.position_ned_m[2]
    for mode, cmd in ((1.0, 0.464), (0.0, 0.412)):
        v.set_param("SIM_ESC_MODE", mode)
        worst = 0.0
        for _ in range(100):
            v.advance(0.02)
            worst = max(worst, abs(v.position_ned_m[2] - z0))
        assert worst < 0.02
        assert all(u == pytest.approx(cmd, abs=0.003) for u in v.actuator_outputs())
