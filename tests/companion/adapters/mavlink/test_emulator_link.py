"""The vehicle proxy against the real emulator (``python -m sitl_sim run``) over UDP."""

from __future__ import annotations

import asyncio
import itertools
import statistics
import sys
from typing import Any

import pytest

from companion.adapters.mavlink.link import UdpLink, open_link
from companion.adapters.mavlink.signing import load_signing_key
from companion.adapters.mavlink.vehicle import open_vehicle
from companion.telemetry import ActuatorReport, EscReport, StatusTextReport
from rotorlink.dialect import COMPANION_COMPONENT_ID, MODE_DIAG_HOVER, mavlink

from .udp_peer import UdpPeer

pytest.importorskip("sitl_sim.emulator")


async def _collect(
    sub: Any, n_esc: int
) -> tuple[list[EscReport], list[ActuatorReport], list[StatusTextReport]]:
    escs: list[EscReport] = []
    acts: list[ActuatorReport] = []
    texts: list[StatusTextReport] = []
    while len(escs) < n_esc or not acts:
        r = await sub.get()
        if isinstance(r, EscReport):
            escs.append(r)
        elif isinstance(r, ActuatorReport):
            acts.append(r)
        elif isinstance(r, StatusTextReport):
            texts.append(r)
    return escs, acts, texts


@pytest.mark.integration
def test_proxy_against_emulator() -> None:
    async def main() -> None:
        gcs = await UdpPeer.open(system=255, component=190)
        async with open_link("udpin:127.0.0.1:0", source_system=1) as link:
            assert isinstance(link, UdpLink)
            proc = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "sitl_sim", "run",
                "--out", f"udp:127.0.0.1:{gcs.port}",
                "--out", f"udp:127.0.0.1:{link.local_address[1]}",
                "--seed", "3",
            )  # fmt: skip
            try:
                async with open_vehicle(link) as vehicle:
                    assert await vehicle.wait_detected(30) == 1
                    with vehicle.subscribe() as sub:
                        escs, acts, _ = await asyncio.wait_for(_collect(sub, 300), 20)
                        # >= 100 Hz in the vehicle's own time (200 Hz requested).
                        times = [e.time_s for e in escs[-200:]]
                        assert (
                            statistics.median(b - a for a, b in itertools.pairwise(times)) <= 0.01
                        )
                        assert len(escs[-1].rpm) == 4 and len(acts[-1].command) == 4
                        # On the ground DIAG_HOVER is refused, with a reason.
                        result = await vehicle.set_mode(MODE_DIAG_HOVER)
                        assert result in (
                            mavlink.MAV_RESULT_DENIED,
                            mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                        )
                        async with asyncio.timeout(5):
                            while not isinstance(r := await sub.get(), StatusTextReport):
                                pass
                        assert "DIAG" in r.text.upper()
                    # What we send reaches the ground-station link through the vehicle.
                    text = "RH: " + "chunked report " * 6
                    vehicle.send_statustext(mavlink.MAV_SEVERITY_NOTICE, text)
                    vehicle.send_named_float("RH_VERDICT", 3.0)
                    async with asyncio.timeout(10):
                        chunks: list[Any] = []
                        nvf = None
                        while nvf is None or "".join(c.text for c in chunks) != text:
                            msg = await gcs.inbox.get()
                            if msg.get_srcComponent() != COMPANION_COMPONENT_ID:
                                continue
                            if msg.get_type() == "STATUSTEXT":
                                chunks.append(msg)
                            elif msg.get_type() == "NAMED_VALUE_FLOAT":
                                nvf = msg
                    assert (nvf.name, nvf.value) == ("RH_VERDICT", 3.0)
                    assert [c.chunk_seq for c in chunks] == list(range(len(chunks)))
            finally:
                proc.terminate()
                await proc.wait()
        gcs.close()

    asyncio.run(asyncio.wait_for(main(), 60))


@pytest.mark.integration
def test_signed_link_with_emulator(tmp_path: Any) -> None:
    key_file = tmp_path / "signing.key"
    key_file.write_text("rotor-health shared secret\n")
    key = load_signing_key(key_file)

    async def main() -> None:
        async with open_link("udpin:127.0.0.1:0", source_system=1, signing_key=key) as link:
            assert isinstance(link, UdpLink)
            proc = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "sitl_sim", "run",
                "--out", f"udp:127.0.0.1:{link.local_address[1]}",
                "--signing-key", str(key_file),
            )  # fmt: skip
            try:
                async with open_vehicle(link) as vehicle:
                    await vehicle.wait_detected(30)
                    with vehicle.subscribe(kinds=(EscReport,)) as sub:
                        await asyncio.wait_for(sub.get(), 20)  # streams were requested: signed
                    assert await vehicle.set_mode(MODE_DIAG_HOVER) != mavlink.MAV_RESULT_ACCEPTED
                    assert link.stats.rejected == 0
            finally:
                proc.terminate()
                await proc.wait()

    asyncio.run(asyncio.wait_for(main(), 60))
