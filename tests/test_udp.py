"""Live streaming over loopback UDP: a pymavlink listener receives the paced stream."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from conftest import scenario
from quadfdi.sim.run import simulate
from quadfdi.sim.stream import StreamError, stream_live
from quadfdi.sim.tlog import truth_path


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Listener:
    """A pymavlink udpin endpoint collecting (receive time, message) until stopped."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
        self.received: list[tuple[float, object]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            if msg is not None:
                self.received.append((time.monotonic(), msg))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.conn.close()


@pytest.fixture
def listener():
    port = _free_port()
    lst = Listener(port)
    yield port, lst
    lst.close()


def test_stream_is_received_and_paced(listener, tmp_path: Path) -> None:
    port, lst = listener
    log = simulate(scenario(duration_s=5.0))
    started = time.monotonic()
    result = stream_live(log, f"udpout:127.0.0.1:{port}", sysid=3, speed=10.0, tlog_path=tmp_path / "sent.tlog")
    wall = time.monotonic() - started
    time.sleep(0.3)
    lst.close()
    attitude = [(t, m) for t, m in lst.received if m.get_type() == "ATTITUDE"]
    assert result.packets == 6 * 50 + 2 * 6 and not result.interrupted
    assert len(attitude) == 50
    assert [m.time_boot_ms for _, m in attitude] == list(range(100, 5001, 100))
    assert all(m.get_srcSystem() == 3 for _, m in lst.received)
    assert wall >= 0.45  # 5 s of flight at 10x: paced by the wall clock, not dumped at once
    assert attitude[-1][0] - attitude[0][0] >= 0.4
    # The tlog recorded with --udp holds exactly what was sent, in order.
    sent = mavutil.mavlink_connection(str(tmp_path / "sent.tlog"))
    recorded = []
    while (m := sent.recv_match()) is not None:
        recorded.append(m.get_msgbuf())
    sent.close()
    assert recorded == [bytes(m.get_msgbuf()) for _, m in lst.received]


def test_ctrl_c_stops_cleanly_and_the_tlog_holds_what_was_sent(listener, tmp_path: Path) -> None:
    port, _ = listener
    log = simulate(scenario(duration_s=30.0, faults=[
        {"sensor": "z", "kind": "abrupt", "onset_s": 1.0, "magnitude": 0.1},
        {"sensor": "yaw", "kind": "abrupt", "onset_s": 20.0, "magnitude": 0.1}]))

    def interrupt(t: float) -> None:
        if t >= 2.0:
            raise KeyboardInterrupt

    tlog = tmp_path / "partial.tlog"
    result = stream_live(log, f"udpout:127.0.0.1:{port}", speed=50.0, tlog_path=tlog, on_sample=interrupt)
    assert result.interrupted and result.flight_s == pytest.approx(2.0)
    conn = mavutil.mavlink_connection(str(tlog))
    count = 0
    while conn.recv_match() is not None:
        count += 1
    conn.close()
    assert count == result.packets == 6 * 20 + 2 * 3
    truth = json.loads(truth_path(tlog).read_text())
    assert truth["flight_end_s"] == pytest.approx(2.0)
    assert [f["sensor"] for f in truth["faults"]] == ["z"]  # the yaw fault never happened


def test_bad_connection_string_is_a_clear_error() -> None:
    log = simulate(scenario(duration_s=1.0))
    with pytest.raises(StreamError, match="cannot open 'nonsense:1:2:3'"):
        stream_live(log, "nonsense:1:2:3")


def test_sigint_to_the_cli_exits_cleanly(tmp_path: Path) -> None:
    port = _free_port()
    exe = Path(sys.executable).with_name("quadfdi")
    tlog = tmp_path / "live.tlog"
    proc = subprocess.Popen([str(exe), "sim", "--duration", "60", "--udp", f"udpout:127.0.0.1:{port}",
                             "--tlog", str(tlog)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (tlog.exists() and tlog.stat().st_size > 0):
            time.sleep(0.1)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "stopped" in out and "by Ctrl-C" in out
    assert truth_path(tlog).exists()
    conn = mavutil.mavlink_connection(str(tlog))
    n = 0
    while conn.recv_match() is not None:
        n += 1
    conn.close()
    assert n > 6
