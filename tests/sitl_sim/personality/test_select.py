"""``--autopilot`` / ``--esc-rate``: the generic face is unchanged, SIM_ESC_RATE everywhere."""

from __future__ import annotations

import argparse
import itertools

import numpy as np
import pytest

from sitl_sim.emulator import configure_parser
from sitl_sim.mavlink import MavlinkVehicle
from sitl_sim.personality.ardupilot import ArduCopterFace
from sitl_sim.personality.px4 import Px4Face
from tests.sitl_sim.personality.helpers import Rig

COMMON = ("SIM_M1_KT", "SIM_M4_FRIC", "DIAG_MAX_AMP", "DIAG_TIMEOUT", "SIM_ESC_RATE")


def test_cli_options() -> None:
    parser = argparse.ArgumentParser()
    configure_parser(parser)
    args = parser.parse_args([])
    assert (args.autopilot, args.esc_rate) == ("generic", None)
    args = parser.parse_args(["--autopilot", "px4", "--esc-rate", "40"])
    assert (args.autopilot, args.esc_rate) == ("px4", 40.0)
    with pytest.raises(SystemExit):
        parser.parse_args(["--autopilot", "inav"])
    with pytest.raises(SystemExit):
        parser.parse_args(["--esc-rate", "-1"])


@pytest.mark.parametrize(
    ("autopilot", "cls", "esc_rate"),
    [("generic", MavlinkVehicle, 0.0), ("ardupilot", ArduCopterFace, 10.0), ("px4", Px4Face, 20.0)],
)
def test_every_personality_has_the_common_parameters(
    autopilot: str, cls: type, esc_rate: float
) -> None:
    rig = Rig(autopilot)
    assert type(rig.face) is cls
    names = rig.face._param_names
    for name in COMMON:
        assert name in names
    assert rig.sim.get_param("SIM_ESC_RATE") == esc_rate


def test_generic_default_refreshes_esc_status_at_every_sample() -> None:
    rig = Rig("generic", noise="realistic")
    rig.set_rate(291, 100.0)
    mark = len(rig.gcs.received)
    rig.run(1.0)
    msgs = rig.since(mark, "ESC_STATUS")
    # Noise is drawn per sample: every message differs from the one before, and
    # carries its own instant.
    assert all(a.current != b.current for a, b in itertools.pairwise(msgs))
    assert np.allclose(np.diff([m.time_usec for m in msgs]), 10_000)


def test_generic_with_an_esc_rate_refreshes_round_robin() -> None:
    rig = Rig("generic", noise="realistic", esc_rate_hz=25.0)
    rig.set_rate(291, 200.0)
    mark = len(rig.gcs.received)
    rig.run(2.0)
    msgs = rig.since(mark, "ESC_STATUS")
    for i in range(4):
        k = [j for j in range(1, len(msgs)) if msgs[j].current[i] != msgs[j - 1].current[i]]
        assert np.allclose(np.diff(k) / 200.0, 1 / 25.0, atol=0.006)
