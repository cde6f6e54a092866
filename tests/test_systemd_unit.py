"""The shipped unit passes `systemd-analyze verify` and keeps the hardening the issue asks for."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[1] / "systemd" / "quadfdi.service"
ANALYZE = shutil.which("systemd-analyze")


def _settings() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in UNIT.read_text().splitlines():
        if "=" in line and not line.startswith(("#", "[")):
            key, value = line.split("=", 1)
            out.setdefault(key, []).append(value)
    return out


def test_unit_has_notify_watchdog_restart_and_hardening() -> None:
    s = _settings()
    expected = {"Type": "notify", "Restart": "on-failure", "DynamicUser": "yes", "StateDirectory": "quadfdi",
                "LogsDirectory": "quadfdi", "ConfigurationDirectory": "quadfdi", "NoNewPrivileges": "yes",
                "ProtectSystem": "strict", "ProtectHome": "yes", "PrivateTmp": "yes", "PrivateDevices": "yes",
                "RestrictAddressFamilies": "AF_UNIX AF_INET AF_INET6", "SystemCallFilter": "@system-service"}
    for key, value in expected.items():
        assert s.get(key) == [value], key
    assert int(s["WatchdogSec"][0]) >= 5
    assert "--config /etc/quadfdi/quadfdi.toml" in s["ExecStart"][0]


@pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze is not installed (Debian package `systemd`)")
def test_systemd_analyze_verify_passes(tmp_path: Path) -> None:
    # verify also checks that ExecStart exists: point it at this environment's quadfdi
    unit = tmp_path / "quadfdi.service"
    unit.write_text(UNIT.read_text().replace("/opt/quadfdi/bin/quadfdi", str(Path(sys.executable).parent / "quadfdi")))
    result = subprocess.run([ANALYZE, "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and result.stderr.strip() == "", result.stderr
