"""`quadfdi demo`: simulator -> daemon -> alert display on loopback; the display shows the alerts."""

from __future__ import annotations

import io
import socket
from pathlib import Path

from quadfdi.daemon.demo import run_demo
from quadfdi.daemon.sources import McapSource, TlogSource


def _two_free_ports() -> int:
    """A port p such that p and p + 1 are both free on loopback (the demo uses both)."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a, socket.socket(socket.AF_INET,
                                                                                  socket.SOCK_DGRAM) as b:
            a.bind(("127.0.0.1", 0))
            port = a.getsockname()[1]
            if port < 65535:
                try:
                    b.bind(("127.0.0.1", port + 1))
                except OSError:
                    continue
                return port
    raise RuntimeError("no two consecutive free UDP ports")


def test_demo_shows_the_roll_alert_and_writes_logs(tmp_path: Path) -> None:
    port = _two_free_ports()
    out = io.StringIO()
    flown, stats = run_demo(speed=10.0, duration=26.0, port=port, tlog=tmp_path / "demo.tlog",
                            mcap=tmp_path / "demo.mcap", out=out)
    text = out.getvalue()
    assert "roll abrupt +0.1 at 20 s" in text
    shown = [line for line in text.splitlines() if "[FDI]" in line and "sensor fault" in line]
    assert len(shown) == 1 and "sys 1 comp 191" in shown[0] and "CRITICAL" in shown[0], text
    assert "FDI: roll sensor fault (p=" in shown[0]
    assert "active faults: sys 1: roll" in text
    events = [line for line in text.splitlines() if line.startswith("daemon event: ")]
    assert len(events) == len(stats.events) == 1 and '"fault":"roll"' in events[0]
    assert 20.0 <= stats.events[0].t <= 21.0
    assert not flown.interrupted and stats.messages == flown.packets
    assert sum(1 for _ in TlogSource(tmp_path / "demo.tlog")) == flown.packets
    assert sum(1 for _ in McapSource(tmp_path / "demo.mcap")) == stats.messages
