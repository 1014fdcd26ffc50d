"""``quad-sitl hover``: fly one simulated vehicle to hover and print its rotor telemetry.

No MAVLink: the quickest look at the model (arm, take off, hold, optionally
inject a fault in flight, print what the ESCs would report).
"""

from __future__ import annotations

import argparse
import math

from sitl_sim.faults import FaultSpec, parse_fault
from sitl_sim.params import DEFAULT_PARAMS, ESC_MODES
from sitl_sim.telemetry import NOISE_PRESETS
from sitl_sim.vehicle import SimVehicle

__all__ = ["configure_parser", "run"]


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Add the ``hover`` options."""
    parser.add_argument("--altitude", type=float, default=5.0, help="hover altitude [m]")
    parser.add_argument("--duration", type=float, default=10.0, help="hover time [s]")
    parser.add_argument("--period", type=float, default=1.0, help="print period [s]")
    parser.add_argument(
        "--fault",
        action="append",
        default=[],
        type=parse_fault,
        metavar="M:kt=S|M:friction=B",
        help="inject a rotor fault once in hover (repeatable; M may be 'all')",
    )
    parser.add_argument(
        "--esc-mode",
        choices=ESC_MODES,
        default="speed",
        help="ESC control: speed = closed speed loop (default), duty = open loop (duty cycle)",
    )
    parser.add_argument("--noise", choices=NOISE_PRESETS, default="realistic")
    parser.add_argument("--seed", type=int, default=1)


def run(args: argparse.Namespace) -> int:
    """Fly and print; returns 0."""
    params = DEFAULT_PARAMS.with_esc_mode(getattr(args, "esc_mode", "speed"))
    v = SimVehicle(params, noise=args.noise, seed=args.seed)
    v.arm(True)
    v.takeoff(args.altitude)
    t_climb = 0.0
    while v.landed_state != 2 and t_climb < 30.0:
        v.advance(0.1)
        t_climb += 0.1
    v.advance(2.0)
    faults: list[FaultSpec] = list(args.fault)
    for f in faults:
        for name, value in f.params():
            v.set_param(name, value)
    if faults:
        print("faults: " + ", ".join(str(f) for f in faults))
    print(f"hover at {-v.position_ned_m[2]:.2f} m after {t_climb:.1f} s climb")
    header = "  t[s]  " + "".join(f"   M{i + 1} rpm    I[A]" for i in range(4)) + "   Vbus[V]  T[C]"
    print(header)
    t_end = v.time_s + args.duration
    while v.time_s < t_end - 1e-9:
        v.advance(args.period)
        e = v.esc_sample()
        cols = "".join(f" {r:8.0f} {i:7.3f}" for r, i in zip(e.rpm, e.current_a, strict=True))
        print(f"{e.time_s:6.1f}  {cols}   {e.voltage_v[0]:7.3f}  {max(e.temperature_c):5.1f}")
    roll, pitch, yaw = v.attitude_rad
    print(
        f"attitude roll {math.degrees(roll):+.3f} deg, pitch {math.degrees(pitch):+.3f} deg, "
        f"yaw {math.degrees(yaw):+.2f} deg; battery {v.battery_remaining * 100:.1f} %"
    )
    return 0
