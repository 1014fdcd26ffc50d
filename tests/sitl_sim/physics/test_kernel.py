"""The compiled model and the interpreted one are the same model.

The kernel's source runs compiled by numba in this process (when numba is
installed) and interpreted in a subprocess started with ``ROTOR_HEALTH_JIT=0``;
both fly the same scripted inputs (speed and duty ESCs, faults, the excitation,
a yaw-rate feed-forward, a take-off from the ground) and must agree to rounding.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sitl_sim.batch import BatchSpec, run_hover_batch
from sitl_sim.params import DEFAULT_PARAMS, friction_for_fraction
from sitl_sim.physics import layout
from sitl_sim.physics.core import CoreInputs, derive, electrical, initial_state, step

ROOT = Path(__file__).resolve().parents[3]


def trajectory() -> dict[str, list[float]]:
    """State vectors and currents along scripted flights, and a small campaign batch."""
    out: dict[str, list[float]] = {}
    for mode in ("speed", "duty"):
        d = derive(DEFAULT_PARAMS.with_esc_mode(mode))
        # A take-off from the ground (contact, integrators held, then released).
        s = initial_state(d, zeros=0.0, hover=False, soc=0.8)
        inp = CoreInputs(
            armed=1.0,
            flying=0.0,
            x_sp_m=0.0,
            y_sp_m=0.0,
            z_sp_m=0.0,
            yaw_sp_rad=0.0,
            yaw_release=0.0,
            offsets=[0.0] * 4,
            kt_scale=[1.0, 0.97, 1.0, 1.0],
            friction_nms_rad=[0.0, 0.0, friction_for_fraction(0.05), 0.0],
            density_ratio=0.93,
            payload_kg=0.2,
            ambient_offset_k=-10.0,
        )
        step(s, inp, d, 300)
        inp.flying = 1.0
        inp.z_sp_m = -3.0
        inp.x_sp_m = 0.5
        step(s, inp, d, 2500)
        inp.yaw_release = 1.0
        inp.yaw_rate_ff_rad_s = 0.05
        for k in range(1500):
            e = 0.013 * math.sin(2.0 * math.pi * 5.0 * s.t_s)
            inp.offsets = [e, e, -e, -e]
            step(s, inp, d, 1)
            if k % 250 == 0:
                out[f"{mode}/current/{k}"] = [float(v) for v in electrical(s, d)]
        out[f"{mode}/state"] = s.values.tolist()
        rec = run_hover_batch(
            BatchSpec(
                kt_scale=np.array([[1.0] * 4, [1.0, 1.0, 0.9, 1.0]]),
                friction_nms_rad=np.zeros((2, 4)),
                seeds=np.array([3, 4]),
                duration_s=0.5,
                settle_s=0.5,
                esc_mode=mode,
            )
        )
        out[f"{mode}/batch"] = np.concatenate(
            [rec.omega_rad_s.ravel(), rec.current_a.ravel(), rec.command.ravel()]
        ).tolist()
    return out


@pytest.mark.slow
@pytest.mark.skipif(not layout.COMPILED, reason="numba is not installed: nothing compiled")
def test_compiled_and_interpreted_runs_agree() -> None:
    compiled = trajectory()
    code = (
        "import json; from tests.sitl_sim.physics.test_kernel import trajectory;"
        "from sitl_sim.physics import layout; assert not layout.COMPILED;"
        "print(json.dumps(trajectory()))"
    )
    env = {**os.environ, "ROTOR_HEALTH_JIT": "0", "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, check=True
    )
    interpreted = json.loads(done.stdout.strip().splitlines()[-1])
    assert interpreted.keys() == compiled.keys()
    for key, values in compiled.items():
        a = np.asarray(values)
        b = np.asarray(interpreted[key])
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=key)
    # The flights are not trivial: the vehicle took off, the rotors differ.
    state = np.asarray(compiled["speed/state"])
    assert state[layout.STATE_SCALARS.index("pz")] < -2.5
    w = state[layout.NS : layout.NS + 4]
    assert np.ptp(w) > 1.0


def test_the_cache_directory_follows_the_model_source(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A copy of the model's sources: editing any one of them, or changing numba,
    # must move the cache (numba itself checks only the timestamp of the file a
    # cached function is defined in, not of the files it calls into).
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    copies = []
    for k, src in enumerate(layout.MODEL_SOURCES):
        dst = tmp_path / "src" / str(k) / src.name
        dst.parent.mkdir(parents=True)
        dst.write_bytes(src.read_bytes())
        copies.append(dst)
    sources = tuple(copies)
    a = layout.cache_dir("0.0", sources)
    assert a.parent == tmp_path / "cache" / "rotor-health" / "numba"
    assert a == layout.cache_dir("0.0", sources)
    assert a != layout.cache_dir("0.1", sources)
    # The real sources hash like their copies.
    assert layout.cache_dir("0.0") == a
    for path in sources:
        original = path.read_bytes()
        path.write_bytes(original.replace(b"\n", b"\n\n", 1))
        edited = layout.cache_dir("0.0", sources)
        assert edited != a, path.name
        path.write_bytes(original)
        assert layout.cache_dir("0.0", sources) == a
