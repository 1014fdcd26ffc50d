"""SCALED_PRESSURE from the emulator's MAVLink face: default stream, interval, values."""

from __future__ import annotations

import pytest

from companion.adapters.mavlink.vehicle import scaled_pressure_report
from companion.environment import air_density_kg_m3
from rotorlink.dialect import mavlink
from sitl_sim.mavlink import DEFAULT_HOME
from sitl_sim.params import Environment, isa_pressure_pa
from sitl_sim.personality.select import build_face
from sitl_sim.vehicle import SimVehicle
from tests.sitl_sim.mavlink.test_vehicle import GCS, Peer, command, deliver

ENV = Environment(temperature_c=27.0, baro_alt_m=650.0)


@pytest.mark.parametrize("autopilot", ["generic", "ardupilot", "px4"])
def test_scaled_pressure_streams_by_default_on_every_personality(autopilot: str) -> None:
    sim = SimVehicle(noise="realistic", seed=2, environment=ENV)
    core = build_face(autopilot, sim, n_links=1, home=DEFAULT_HOME)
    gcs = Peer(core, 0, GCS)
    core.advance_to(5.0)
    deliver(core, gcs)
    msgs = gcs.of_type("SCALED_PRESSURE")
    assert 10 <= len(msgs) <= 11  # 2 Hz
    for m in msgs:
        assert m.press_abs == pytest.approx(isa_pressure_pa(650.0) / 100.0, abs=0.06)
        assert m.temperature == pytest.approx(2700, abs=5)
        report = scaled_pressure_report(m, 0.0)
        rho = air_density_kg_m3(report.pressure_pa, report.temperature_c)
        assert rho == pytest.approx(ENV.density_kg_m3, rel=5e-4)
    assert [m.time_boot_ms for m in msgs][:3] == [0, 500, 1000]


def test_scaled_pressure_interval_is_settable() -> None:
    sim = SimVehicle(noise="none", seed=2)
    core = build_face("generic", sim, n_links=1, home=DEFAULT_HOME)
    gcs = Peer(core, 0, GCS)
    set_interval = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    command(gcs, set_interval, mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE, 1e5)  # 10 Hz
    core.advance_to(2.0)
    deliver(core, gcs)
    acks = [a for a in gcs.of_type("COMMAND_ACK") if a.command == set_interval]
    assert acks and acks[0].result == mavlink.MAV_RESULT_ACCEPTED
    msgs = gcs.of_type("SCALED_PRESSURE")
    assert 20 <= len(msgs) <= 22
    assert msgs[-1].press_abs == pytest.approx(1013.25, abs=1e-3)  # noise none, on the ground
    assert msgs[-1].temperature == 1500
    # Changing the environment shows at once.
    sim.set_param("SIM_BARO_ALT_M", 1000.0)
    core.advance_to(2.5)
    deliver(core, gcs)
    assert gcs.of_type("SCALED_PRESSURE")[-1].press_abs == pytest.approx(898.75, abs=0.01)


def test_a_vehicle_without_a_barometer_reports_nan() -> None:
    msg = mavlink.MAVLink_scaled_pressure_message(1000, 0.0, 0.0, 0, 0)
    report = scaled_pressure_report(msg, 3.0)
    assert report.time_s == 1.0 and report.received_s == 3.0
    assert report.pressure_pa != report.pressure_pa  # NaN
