"""The sd_notify protocol against real AF_UNIX datagram sockets: path and abstract names, watchdog."""

from __future__ import annotations

import os
import socket
import threading
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.daemon.config import DaemonConfig
from quadfdi.daemon.mcap_log import McapLog
from quadfdi.daemon.monitor import Monitor
from quadfdi.daemon.sd_notify import Notifier
from quadfdi.daemon.service import run_daemon, status_line
from quadfdi.models.bundle import Bundle


def _receiver(address: str | bytes) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    sock.settimeout(5)
    return sock


@pytest.mark.parametrize("abstract", [False, True])
def test_ready_status_watchdog_stopping_reach_the_socket(tmp_path: Path, abstract: bool) -> None:
    name = f"quadfdi-test-{os.getpid()}-{id(tmp_path)}"
    address, env_value = ((b"\0" + name.encode(), "@" + name) if abstract
                          else (str(tmp_path / "notify"), str(tmp_path / "notify")))
    with _receiver(address) as rx:
        notifier = Notifier({"NOTIFY_SOCKET": env_value, "WATCHDOG_USEC": "2000000"})
        assert notifier.enabled and notifier.watchdog_s == 1.0
        notifier.ready("listening")
        assert rx.recv(4096) == b"READY=1\nSTATUS=listening"
        notifier.ping(10.0)
        notifier.ping(10.5)  # within half the interval: no second ping
        notifier.ping(11.0)
        notifier.stopping()
        assert [rx.recv(4096) for _ in range(3)] == [b"WATCHDOG=1", b"WATCHDOG=1", b"STOPPING=1"]
        notifier.close()


def test_without_systemd_everything_is_a_no_op_and_other_pids_watchdog_is_ignored() -> None:
    off = Notifier({})
    assert not off.enabled and not off.send("READY=1") and off.watchdog_s is None
    other = Notifier({"NOTIFY_SOCKET": "/nonexistent/socket", "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"})
    assert other.watchdog_s is None
    assert not other.send("READY=1")  # the socket is not there: reported, not raised
    mine = Notifier({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(os.getpid())})
    assert mine.watchdog_s == 0.5


def test_daemon_is_ready_only_once_bound_and_says_stopping(tmp_path: Path) -> None:
    with _receiver(str(tmp_path / "notify")) as rx:
        stop, bound = threading.Event(), threading.Event()
        notifier = Notifier({"NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "400000"})
        cfg = DaemonConfig.defaults(listen="udpin:127.0.0.1:0")
        worker = threading.Thread(target=run_daemon, kwargs={"cfg": cfg, "stop": stop, "notifier": notifier,
                                                             "on_ready": lambda _l: bound.set()})
        worker.start()
        try:
            first = rx.recv(4096)
            assert bound.is_set() and first.startswith(b"READY=1\nSTATUS=listening on udpin:127.0.0.1:")
            assert rx.recv(4096) == b"WATCHDOG=1"
        finally:
            stop.set()
            worker.join(timeout=10)
        rest = []
        while True:
            try:
                rest.append(rx.recv(4096))
            except TimeoutError:
                break
            if rest[-1] == b"STOPPING=1":
                break
        assert rest[-1] == b"STOPPING=1" and not worker.is_alive()


def test_status_line_shows_vehicles_rate_faults_and_a_stopped_log() -> None:
    monitor = Monitor(Bundle.load())
    assert status_line(monitor, 0.0, None) == "0 vehicles, 0 ticks/s, active faults: none"
    broken = McapLog("/dev/full")
    broken.mavlink(1.0, mavlink_message())
    broken.close()
    assert broken.error is not None
    assert status_line(monitor, 12.4, broken).endswith("12 ticks/s, active faults: none; MCAP log stopped (disk?)")


def mavlink_message():
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    (msg,) = mavlink.MAVLink(None).parse_buffer(mavlink.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0).pack(mav))
    return msg
