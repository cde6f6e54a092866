"""The live demo streams a faulty flight over loopback; the listener's pipeline finds the fault."""

from __future__ import annotations

import io
import socket
from pathlib import Path

from pymavlink import mavutil

from quadfdi.daemon.demo import run_demo


def test_demo_streams_and_detects_the_roll_fault(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = io.StringIO()
    result = run_demo(speed=10.0, duration=26.0, port=port, tlog=tmp_path / "demo.tlog", out=out)
    text = out.getvalue()
    lines = [line for line in text.splitlines() if line.startswith("t=")]
    assert "roll abrupt +0.1 at 20 s" in text
    found = [line for line in text.splitlines() if ">>> FDI:" in line]
    assert len(found) == 1 and "roll sensor fault" in found[0], text
    assert 20.0 <= float(found[0].split("s")[0][2:]) <= 21.0
    assert len(lines) >= 20  # about one line per flight second
    assert result.packets > 6 * 250 and not result.interrupted
    conn = mavutil.mavlink_connection(str(tmp_path / "demo.tlog"))
    n = 0
    while conn.recv_match() is not None:
        n += 1
    conn.close()
    assert n == result.packets
