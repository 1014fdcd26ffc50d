"""``quad-sitl run``'s command line: arguments, clear errors, faults at start."""

from __future__ import annotations

import argparse
import socket
from collections.abc import Callable
from pathlib import Path

import pytest

from harness.mavclient import MavClient
from rotorlink.dialect import mavlink
from sitl_sim.emulator import LinkSpec, main, parse_link
from tests.sitl_sim.conftest import Emulator


def test_parse_link() -> None:
    assert parse_link("udp:127.0.0.1:14550") == LinkSpec("udp", "127.0.0.1", 14550)
    assert parse_link("udpin:0.0.0.0:0") == LinkSpec("udpin", "0.0.0.0", 0)
    assert parse_link("udp:[::1]:5") == LinkSpec("udp", "::1", 5)
    assert parse_link("udp:127.0.0.1:9,single") == LinkSpec("udp", "127.0.0.1", 9, "single")
    assert parse_link("udpin:[::1]:9,batched") == LinkSpec("udpin", "::1", 9, "batched")
    assert str(parse_link("udp:h:9,single")) == "udp:h:9,single"
    assert str(parse_link("udp:h:9")) == "udp:h:9"
    for bad in (
        "tcp:1.2.3.4:5",
        "udp:1.2.3.4",
        "udp::5",
        "udp:h:0",
        "udp:h:70000",
        "udp:h:x",
        "udp:h:5,",
        "udp:h:5,many",
    ):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_link(bad)


@pytest.mark.parametrize(
    "argv",
    [
        ["--out", "tcp:127.0.0.1:14550"],
        ["--speedup", "0"],
        ["--speedup", "nan"],
        ["--sysid", "256"],
        ["--fault", "5:kt=0.9"],
        ["--fault", "1:kt=7"],
        ["--fault", "all:drag=1"],
        ["--noise", "loud"],
        ["--esc-mode", "torque"],
        ["--datagrams", "many"],
        ["--framing", "slow"],
    ],
)
def test_bad_arguments_exit_2_with_a_message(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_missing_signing_key_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "nokey"
    assert main(["--signing-key", str(missing), "--out", "udp:127.0.0.1:9"]) == 2
    assert "cannot read signing key" in capsys.readouterr().err


@pytest.mark.integration
def test_taken_port_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        assert main(["--out", f"udpin:127.0.0.1:{port}", "--log-level", "error"]) == 2
    err = capsys.readouterr().err
    assert f"cannot open udpin:127.0.0.1:{port}" in err
    assert "in use" in err


@pytest.mark.integration
def test_faults_given_at_start_are_in_force(
    emulator_with_client: Callable[..., tuple[Emulator, MavClient]],
) -> None:
    emu, client = emulator_with_client(
        "--fault", "3:kt=0.9", "--fault", "all:friction=2e-5", "--sysid", "1"
    )
    mark = len(client.log)
    client.send(mavlink.MAVLink_param_request_list_message(1, 1))
    client.wait_for("PARAM_VALUE", 5, since=mark)
    client.pump(0.5)
    values = {m.param_id: m.param_value for m in client.log[mark:] if m.get_type() == "PARAM_VALUE"}
    assert values["SIM_M3_KT"] == pytest.approx(0.9)
    assert values["SIM_M1_KT"] == pytest.approx(1.0)
    for m in range(1, 5):
        assert values[f"SIM_M{m}_FRIC"] == pytest.approx(2e-5)
    assert emu.stop() == 0


@pytest.mark.integration
def test_esc_mode_given_at_start_is_sim_esc_mode(
    emulator_with_client: Callable[..., tuple[Emulator, MavClient]],
) -> None:
    emu, client = emulator_with_client("--esc-mode", "duty")
    mark = len(client.log)
    client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"SIM_ESC_MODE", -1))
    value = client.wait_for("PARAM_VALUE", 5, lambda m: m.param_id == "SIM_ESC_MODE", mark)
    assert value.param_value == pytest.approx(1.0)
    assert emu.stop() == 0
