"""`quadfdi daemon` as a process: it says when it is ready, and SIGTERM / Ctrl-C / SIGKILL leave an
MCAP that holds what it received (all of it, or all but the last chunk after SIGKILL)."""

from __future__ import annotations

import os
import selectors
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.daemon.mcap_log import read_mcap
from quadfdi.daemon.sources import McapSource

QUADFDI = [str(Path(sys.executable).parent / "quadfdi")]


def _packets(n: int, sysid: int = 1) -> list[bytes]:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return [mavlink.MAVLink_attitude_message(100 * (i + 1), 0.01, 0.02, 0.03, 0.0, 0.0, 0.0).pack(mav)
            for i in range(n)]


def _start(tmp_path: Path, *args: str) -> tuple[subprocess.Popen, int]:
    """The daemon on a free loopback port; returns once it printed that it is listening."""
    proc = subprocess.Popen([*QUADFDI, "daemon", "--listen", "udpin:127.0.0.1:0", "--mcap", str(tmp_path / "run.mcap"),
                             *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            text=True, cwd=tmp_path, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    sel = selectors.DefaultSelector()
    sel.register(proc.stderr, selectors.EVENT_READ)
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        if sel.select(timeout=1.0):
            line = proc.stderr.readline()
            if "listening on udpin:127.0.0.1:" in line:
                return proc, int(line.split("udpin:127.0.0.1:")[1].split()[0].rstrip(","))
            if not line and proc.poll() is not None:
                break
    proc.kill()
    raise AssertionError(f"daemon did not start: {proc.communicate(timeout=10)}")


def _send(port: int, packets: list[bytes]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for i, p in enumerate(packets):
            tx.sendto(p, ("127.0.0.1", port))
            if i % 50 == 0:
                time.sleep(0.01)  # do not outrun the receive buffer


def _stop(proc: subprocess.Popen, sig: int) -> tuple[int, str, str]:
    proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate(timeout=10)
    return proc.returncode, out, err


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 0), (signal.SIGINT, 130)])
def test_stop_signals_finish_the_mcap_with_every_message(tmp_path: Path, sig: int, code: int) -> None:
    proc, port = _start(tmp_path)
    try:
        _send(port, _packets(400))
        time.sleep(0.5)
    finally:
        rc, _out, err = _stop(proc, sig)
    assert rc == code, err
    assert "Traceback" not in err
    raw = [bytes(m.data) for ch, m in read_mcap(tmp_path / "run.mcap") if ch.topic == "/mavlink/raw"]
    assert raw == _packets(400)
    data = (tmp_path / "run.mcap").read_bytes()
    assert data.endswith(b"\x89MCAP0\r\n") and len(data) > 1000  # footer and closing magic: finished


def test_sigkill_leaves_all_but_the_last_chunk_and_a_restart_writes_a_new_file(tmp_path: Path) -> None:
    proc, port = _start(tmp_path, "--mcap", str(tmp_path / "logs") + "/")
    try:
        _send(port, _packets(300))
        time.sleep(2.5)  # > the logger's 1 s chunk timer, with a packet after it to trigger the flush
        _send(port, _packets(1))
        time.sleep(0.3)
    finally:
        proc.kill()
        proc.communicate(timeout=10)
    (first,) = (tmp_path / "logs").glob("*.mcap")
    assert sum(1 for _ in McapSource(first)) >= 300
    proc, port = _start(tmp_path, "--mcap", str(tmp_path / "logs") + "/")
    _stop(proc, signal.SIGTERM)
    assert len(list((tmp_path / "logs").glob("*.mcap"))) == 2
