"""``rotor-health``: the companion service's command line.

rotor-health run        the service (what systemd starts)
rotor-health diagnose   one session now, print the report (exit 0 verdict, 3 inconclusive
                        or aborted, 2 usage or connection error)
rotor-health calibrate  healthy sessions -> the vehicle's baseline
rotor-health demo       emulator + MAVSDK + calibrate + fault + diagnose, then clean up
rotor-health history    the stored sessions, baseline and trend (read-only; exit 0, or 2
                        when the store cannot be read)
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from companion.adapters.logsetup import setup_logging
from companion.config import DEFAULT_CONFIG_PATH, Config, apply_overrides, load_config
from companion.diagnosis.result import Verdict
from companion.errors import ConfigError, RotorHealthError

__all__ = ["EXIT_ERROR", "EXIT_INCONCLUSIVE", "EXIT_OK", "main", "main_entry"]

EXIT_OK = 0
EXIT_ERROR = 2
EXIT_INCONCLUSIVE = 3

log = logging.getLogger("rotor_health.cli")


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--connect",
        metavar="URL",
        help="udpin:0.0.0.0:14540 (default), udpout:H:P, tcp:H:P, serial:/dev/ttyX:BAUD",
    )
    p.add_argument(
        "--config",
        metavar="FILE",
        type=Path,
        help=f"TOML configuration (default {DEFAULT_CONFIG_PATH} if present); flags override it",
    )
    p.add_argument("--state-dir", metavar="DIR", type=Path, help="history and baseline (SQLite)")
    p.add_argument("--mqtt", metavar="mqtt://[user:pass@]host:port", help="fleet reporting")
    p.add_argument("--vehicle-name", metavar="NAME", help="MQTT <vehicle> (default sys<sysid>)")
    p.add_argument("--signing-key", metavar="FILE", type=Path, help="MAVLink 2 signing key")
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"), help="log level")
    p.add_argument(
        "--autopilot",
        choices=("auto", "generic", "ardupilot", "px4"),
        help="the vehicle's stack (default auto: from its HEARTBEAT.autopilot)",
    )


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rotor-health", description="In-hover rotor diagnostics from ESC telemetry."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser("run", help="the companion service (what systemd starts)")
    _add_common(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--auto", dest="auto", action="store_true", default=None, help="automatic sessions on"
    )
    g.add_argument("--no-auto", dest="auto", action="store_false", help="automatic sessions off")

    p = sub.add_parser("diagnose", help="one session now; prints the report")
    _add_common(p)
    p.add_argument(
        "--timeout",
        type=float,
        default=300.0,
        metavar="S",
        help="wait for steady hover at most S seconds",
    )
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument(
        "--payload-kg",
        type=float,
        default=None,
        metavar="KG",
        help="payload carried this session on top of the usual take-off mass, recorded in the"
        " history (default: [vehicle] payload_kg, 0)",
    )
    p.add_argument(
        "--no-gate",
        action="store_true",
        help="ask the vehicle for DIAG_HOVER at once and let it judge (experts, tests)",
    )

    p = sub.add_parser("calibrate", help="run healthy sessions and store the vehicle's baseline")
    _add_common(p)
    p.add_argument(
        "--sessions",
        type=int,
        default=5,
        metavar="N",
        help="healthy sessions (default 5; fewer calibrate the rotor scores, not the common mode)",
    )
    p.add_argument(
        "--timeout", type=float, default=300.0, metavar="S", help="per-session hover wait"
    )
    p.add_argument("--json", action="store_true", help="print the result as JSON")

    p = sub.add_parser("demo", help="the bundled emulator, calibrated, faulted, diagnosed")
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="M:kt=S|M:friction=B",
        help="fault injected in flight (repeatable; default 3:kt=0.9)",
    )
    p.add_argument("--speedup", type=float, default=4.0, help="emulator speed-up (default 4)")
    p.add_argument("--seed", type=int, default=7, help="emulator seed")
    p.add_argument("--calibration-sessions", type=int, default=3)
    p.add_argument("--duration", type=float, default=20.0, help="excitation time per session [s]")
    p.add_argument("--noise", choices=("none", "paper", "realistic"), default="realistic")
    p.add_argument(
        "--log-level",
        choices=("debug", "info", "warning", "error"),
        default="error",
        help="service log level on stderr (default error: the demo narrates on stdout)",
    )
    p.add_argument("--json", action="store_true", help="print the final report as JSON")

    p = sub.add_parser("history", help="the stored sessions, baseline and trend (read-only)")
    p.add_argument(
        "--state-dir",
        metavar="DIR",
        type=Path,
        help="history and baseline (default: the configuration's [state] dir)",
    )
    p.add_argument(
        "--config",
        metavar="FILE",
        type=Path,
        help=f"TOML configuration (default {DEFAULT_CONFIG_PATH} if present)",
    )
    p.add_argument("--vehicle", metavar="NAME", help="only this vehicle (default: every one)")
    p.add_argument(
        "--limit",
        type=_positive_int,
        default=20,
        metavar="N",
        help="newest N sessions per vehicle (default 20)",
    )
    p.add_argument("--json", action="store_true", help="print the history as one JSON object")
    return parser


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return value


def _history(args: argparse.Namespace) -> int:
    from companion.adapters.history import read_history
    from companion.history_report import history_payload, render_history_text

    # The config gives the state directory and the vehicle's mass (the history
    # test's payload covariate); a missing default file means all defaults.
    cfg = load_config(args.config)
    state_dir = args.state_dir if args.state_dir is not None else cfg.state.dir
    view = read_history(
        state_dir,
        vehicle=args.vehicle,
        limit=args.limit,
        history_config=cfg.build_history_config(),
    )
    if args.json:
        print(json.dumps(history_payload(view), sort_keys=True, allow_nan=False))
    else:
        print(render_history_text(view, vehicle=args.vehicle))
    return EXIT_OK


def _config_from(args: argparse.Namespace) -> Config:
    cfg = load_config(args.config)
    overrides: dict[str, Any] = {
        "mavlink.connect": args.connect,
        "state.dir": args.state_dir,
        "mqtt.url": args.mqtt,
        "mqtt.vehicle": args.vehicle_name,
        "mavlink.signing_key": args.signing_key,
        "log.level": args.log_level,
        "vehicle.autopilot": args.autopilot,
        "vehicle.payload_kg": getattr(args, "payload_kg", None),
    }
    if getattr(args, "auto", None) is not None:
        overrides["trigger.auto"] = args.auto
    return apply_overrides(cfg, overrides)


async def _with_signals(coro: Any) -> Any:
    """Run ``coro``; SIGTERM / SIGINT cancel it (its cleanup leaves the vehicle safe)."""
    loop = asyncio.get_running_loop()
    task = asyncio.ensure_future(coro)
    for sig in (signal.SIGTERM, signal.SIGINT):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, task.cancel)
    try:
        return await task
    finally:
        for sig in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.remove_signal_handler(sig)


async def _run(cfg: Config) -> int:
    from companion.service import RotorHealthService

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    await RotorHealthService(cfg).serve(stop)
    return EXIT_OK


async def _diagnose(cfg: Config, args: argparse.Namespace) -> int:
    from companion.service import RotorHealthService

    svc = RotorHealthService(cfg)

    async def body() -> Any:
        async with svc.running(detect_timeout_s=min(args.timeout, 30.0)):
            return await svc.diagnose_once(timeout_s=args.timeout, require_gate=not args.no_gate)

    report = await _with_signals(body())
    if args.json:
        print(json.dumps(report.mqtt_payload(), sort_keys=True))
    else:
        print(report.render_text())
    return EXIT_OK if report.result.verdict in _VERDICTS else EXIT_INCONCLUSIVE


_VERDICTS = (Verdict.HEALTHY, Verdict.LOCALIZED, Verdict.GLOBAL)


async def _calibrate(cfg: Config, args: argparse.Namespace) -> int:
    from companion.service import RotorHealthService

    if args.sessions < 2:
        raise ConfigError("--sessions: at least 2 healthy sessions make a baseline")
    svc = RotorHealthService(cfg)

    async def body() -> Any:
        async with svc.running(detect_timeout_s=30.0):
            return await svc.calibrate(args.sessions, timeout_s=args.timeout)

    _, reports = await _with_signals(body())
    if args.json:
        print(
            json.dumps(
                {"vehicle": svc.vehicle_name, "sessions": [r.mqtt_payload() for r in reports]}
            )
        )
    else:
        print(f"baseline stored for {svc.vehicle_name} from {len(reports)} sessions:")
        for r in reports:
            print("  " + r.summary())
    return EXIT_OK


def _unwrap(exc: BaseException) -> BaseException:
    """The one meaningful error inside TaskGroup exception groups."""
    while isinstance(exc, BaseExceptionGroup):
        inner = [e for e in exc.exceptions if not isinstance(e, asyncio.CancelledError)]
        exc = (inner or list(exc.exceptions))[0]
    return exc


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``rotor-health`` with ``argv``; return the exit code."""
    parser = _build_parser()
    try:
        args = parser.parse_args(list(argv) if argv is not None else None)
    except SystemExit as exc:  # argparse: usage errors are exit 2, --help exit 0
        return int(exc.code or 0)
    try:
        if args.command == "demo":
            from companion.demo import run_demo

            setup_logging(args.log_level)
            return asyncio.run(run_demo(args))
        if args.command == "history":
            return _history(args)
        cfg = _config_from(args)
        setup_logging(cfg.log.level)
        if args.command == "run":
            return asyncio.run(_run(cfg))
        if args.command == "diagnose":
            return asyncio.run(_diagnose(cfg, args))
        if args.command == "calibrate":
            return asyncio.run(_calibrate(cfg, args))
    except BaseException as exc:
        err = _unwrap(exc)
        if isinstance(err, RotorHealthError):
            print(f"rotor-health: {err}", file=sys.stderr)
            return EXIT_ERROR
        if isinstance(err, (KeyboardInterrupt, asyncio.CancelledError)):
            print("rotor-health: interrupted; the vehicle was left in POSHOLD", file=sys.stderr)
            return EXIT_INCONCLUSIVE
        raise
    parser.error(f"unknown command {args.command}")
    return EXIT_ERROR


def main_entry() -> None:
    """Console-script entry point."""
    sys.exit(main())
