"""The reports' interval means: live (SimVehicle) and batch record, from the 1 kHz integrals."""

from __future__ import annotations

import numpy as np
import pytest

from sitl_sim.batch import BatchSpec, run_hover_batch
from sitl_sim.vehicle import SimVehicle


def _hovering() -> SimVehicle:
    v = SimVehicle(noise="none", seed=3)
    assert v.arm(True).accepted and v.takeoff(5.0).accepted
    v.advance(3.0)
    return v


def test_esc_report_is_the_mean_of_the_step_currents_since_the_last_report() -> None:
    v = _hovering()
    first = v.esc_report()  # no previous report: a point sample
    assert first.current_a == v.esc_sample().current_a
    assert v.reported_outputs() == v.actuator_outputs()
    currents, commands = [], []
    for _ in range(5):
        v.advance(v.physics_dt_s)
        currents.append(v.esc_sample().current_a)
        commands.append(v.actuator_outputs())
    report = v.esc_report()
    assert report.current_a == pytest.approx(np.mean(currents, axis=0), rel=1e-9)
    assert v.esc_report().current_a == report.current_a  # same instant: same interval
    assert v.reported_outputs() == pytest.approx(np.mean(commands, axis=0), rel=1e-9)


def test_batch_record_current_and_command_are_interval_means() -> None:
    spec = BatchSpec(
        kt_scale=np.ones((2, 4)),
        friction_nms_rad=np.zeros((2, 4)),
        seeds=np.array([1, 2]),
        duration_s=0.5,
        settle_s=0.2,
    )
    rec = run_hover_batch(spec, threads=False)
    assert rec.charge_as is not None
    span = float(rec.t_s[1] - rec.t_s[0])
    np.testing.assert_allclose(
        rec.current_a[:, 1:], np.diff(rec.charge_as, axis=1) / span, rtol=1e-9
    )
    # The record is the same whatever the slicing (a progress callback slices it).
    sliced = run_hover_batch(spec, threads=False, progress=lambda _: None)
    np.testing.assert_array_equal(sliced.current_a, rec.current_a)
    np.testing.assert_array_equal(sliced.command, rec.command)
