"""The shipped systemd unit: content, `systemd-analyze verify`, security exposure."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
UNIT = ROOT / "deploy" / "rotor-health.service"
MAX_EXPOSURE = 2.0

analyze = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(analyze is None, reason="systemd-analyze is not installed")


def _directives(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";", "[")):
            continue
        key, _, value = line.partition("=")
        out.setdefault(key.strip(), []).append(value.strip())
    return out


def test_unit_declares_notify_restart_and_watchdog() -> None:
    d = _directives(UNIT.read_text())
    assert d["Type"] == ["notify"]
    assert d["Restart"] == ["on-failure"]
    assert d["WatchdogSec"] and d["WatchdogSec"][0] not in ("", "0", "infinity")
    assert d["StateDirectory"] == ["rotor-health"]
    assert d["ConfigurationDirectory"] == ["rotor-health"]
    assert d["DynamicUser"] == ["yes"] or d.get("User", [""])[0] not in ("", "root")
    assert d["ProtectSystem"] == ["strict"]
    assert d["NoNewPrivileges"] == ["yes"]
    assert d["CapabilityBoundingSet"] == [""]
    assert d["RestrictAddressFamilies"] == ["AF_UNIX AF_INET AF_INET6"]
    assert "dialout" in d["SupplementaryGroups"][0].split()
    assert any(v.startswith("char-tty") for v in d["DeviceAllow"])
    (exec_start,) = d["ExecStart"]
    assert exec_start.split() == [
        "/usr/bin/env",
        "rotor-health",
        "run",
        "--config",
        "/etc/rotor-health/config.toml",
    ]


def _installed_copy(tmp_path: Path) -> Path:
    """The shipped unit with ExecStart pointing at this venv's real console script."""
    script = Path(sys.executable).with_name("rotor-health")
    if not script.exists():
        pytest.skip(f"{script} missing: run `pip install -e .` first")
    text = UNIT.read_text()
    new, n = re.subn(
        r"^ExecStart=/usr/bin/env rotor-health ", f"ExecStart={script} ", text, flags=re.M
    )
    assert n == 1
    copy = tmp_path / "rotor-health.service"
    copy.write_text(new)
    return copy


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    assert analyze is not None
    return subprocess.run([analyze, *args], capture_output=True, text=True, timeout=60, check=False)


@pytest.mark.integration
@needs_analyze
def test_verify_is_clean_for_the_shipped_file() -> None:
    proc = _run("verify", str(UNIT))
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip() == ""


@pytest.mark.integration
@needs_analyze
def test_verify_is_clean_with_the_installed_script(tmp_path: Path) -> None:
    proc = _run("verify", str(_installed_copy(tmp_path)))
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip() == ""


@pytest.mark.integration
@needs_analyze
def test_security_exposure_is_at_most_two() -> None:
    proc = _run("security", "--offline=yes", "--no-pager", str(UNIT))
    out = proc.stdout + proc.stderr
    m = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", out)
    assert m, out[-2000:]
    exposure = float(m.group(1))
    assert exposure <= MAX_EXPOSURE, out[-4000:]
