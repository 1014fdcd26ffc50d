"""``rotor-health demo``: the newcomer's first command.

Starts the bundled emulator (``python -m sitl_sim run``) on two free UDP ports,
flies it to hover with MAVSDK as a ground station would, runs the companion
service against it, calibrates the healthy vehicle, injects the requested
fault in flight through the parameter protocol (as a test pilot would), runs
one diagnostic session, prints the report, lands and cleans up.

This is the one place in :mod:`companion` that uses the emulator; it runs it as
a separate process, so the service itself never imports :mod:`sitl_sim`.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import socket
import sys
import tempfile
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

from companion.config import apply_overrides, parse_config
from companion.diagnosis.result import Verdict
from companion.errors import LinkError

__all__ = ["free_udp_port", "run_demo"]

TAKEOFF_ALT_M = 5.0


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _say(text: str) -> None:
    print(text, flush=True)


@contextlib.asynccontextmanager
async def _emulator(
    args: argparse.Namespace, ports: list[int]
) -> AsyncIterator[asyncio.subprocess.Process]:
    cmd = [sys.executable, "-m", "sitl_sim", "run", "--speedup", str(args.speedup)]
    cmd += ["--seed", str(args.seed), "--noise", args.noise, "--log-level", "warning"]
    for p in ports:
        cmd += ["--out", f"udp:127.0.0.1:{p}"]
    proc = await asyncio.create_subprocess_exec(
        *cmd, stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.PIPE
    )
    try:
        yield proc
    finally:
        if proc.returncode is None:
            proc.terminate()
            try:
                await asyncio.wait_for(proc.wait(), 10.0)
            except TimeoutError:
                proc.kill()
                await proc.wait()


async def _first(gen: Any, cond: Callable[[Any], bool], timeout_s: float) -> Any:
    async def scan() -> Any:
        async for item in gen:
            if cond(item):
                return item
        raise LinkError("telemetry subscription ended")

    try:
        return await asyncio.wait_for(scan(), timeout_s)
    finally:
        await gen.aclose()


def _quiet_mavsdk() -> None:
    """Route MAVSDK's own console chatter into Python logging (warnings and errors only)."""
    import mavsdk

    mlog = logging.getLogger("mavsdk")

    def handler(level: Any, message: str, file: str | None, line: int) -> bool:
        if int(level) >= int(mavsdk.LogLevel.WARN):
            mlog.warning("%s", message)
        return True  # handled: suppress MAVSDK's default printing

    mavsdk.log_subscribe(handler)


async def run_demo(args: argparse.Namespace) -> int:
    """The whole demo; returns the exit code (0 when the session reached a verdict)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from companion.service import RotorHealthService
    from sitl_sim.faults import parse_fault

    _quiet_mavsdk()
    faults = [parse_fault(f) for f in (args.fault or ["3:kt=0.9"])]
    t0 = time.monotonic()
    p_gcs, p_comp = free_udp_port(), free_udp_port()
    with tempfile.TemporaryDirectory(prefix="rotor-health-demo-") as tmp:
        _say(f"[demo] starting the emulator (speed-up x{args.speedup:g}, noise {args.noise})")
        async with _emulator(args, [p_gcs, p_comp]) as proc:
            config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
            async with Mavsdk(config) as sdk:
                await sdk.add_any_connection(f"udpin://127.0.0.1:{p_gcs}")
                system = await sdk.first_autopilot(timeout_s=30.0)
                if system is None:
                    err = await proc.stderr.read() if proc.stderr else b""
                    raise LinkError(
                        f"MAVSDK saw no autopilot: {err.decode(errors='replace')[-400:]}"
                    )
                action = ActionAsync(system)
                telemetry = TelemetryAsync(system)
                param = ParamAsync(system)
                _say("[demo] MAVSDK: arm, take off to 5 m")
                await action.arm()
                await action.set_takeoff_altitude(TAKEOFF_ALT_M)
                await action.takeoff()
                await _first(
                    telemetry.subscribe_position(),
                    lambda p: p.relative_altitude_m > TAKEOFF_ALT_M - 0.3,
                    60,
                )
                cfg = apply_overrides(
                    parse_config("", source="demo"),
                    {
                        "mavlink.connect": f"udpin:127.0.0.1:{p_comp}",
                        "state.dir": Path(tmp),
                        "session.measure_s": args.duration,
                        "session.gate_steady_time_s": 2.0,
                    },
                )
                svc = RotorHealthService(cfg)
                async with svc.running(detect_timeout_s=20.0):
                    _say(
                        f"[demo] calibrating on the healthy vehicle "
                        f"({args.calibration_sessions} sessions of {args.duration:g} s)"
                    )
                    _, cal = await svc.calibrate(args.calibration_sessions, timeout_s=60.0)
                    for r in cal:
                        _say(f"[demo]   {r.summary()}")
                    for f in faults:
                        for name, value in f.params():
                            await param.set_param_float(name, value)
                    _say("[demo] injected in flight: " + ", ".join(str(f) for f in faults))
                    report = await svc.diagnose_once(timeout_s=60.0)
                _say("[demo] landing")
                with contextlib.suppress(Exception):
                    await action.land()
                    await _first(telemetry.subscribe_armed(), lambda a: not a, 30)
    if args.json:
        print(json.dumps(report.mqtt_payload(), sort_keys=True))
    else:
        print()
        print(report.render_text())
    _say(f"[demo] done in {time.monotonic() - t0:.1f} s wall")
    return 0 if report.result.verdict in (Verdict.HEALTHY, Verdict.LOCALIZED, Verdict.GLOBAL) else 3
