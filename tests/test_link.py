"""The daemon's links share one small protocol, and run_daemon takes any of them already open: over a
MemoryLink (messages queued in, packets sent kept) a simulated fault flight gets its STATUSTEXT, no socket."""

from __future__ import annotations

import io
import threading
import time
from pathlib import Path

from flights import messages, statustexts

from quadfdi.daemon.config import DaemonConfig
from quadfdi.daemon.demo import demo_scenario
from quadfdi.daemon.link import Link, MemoryLink, open_link
from quadfdi.daemon.mavutil_link import MavutilLink
from quadfdi.daemon.service import run_daemon
from quadfdi.daemon.udp import UdpLink
from quadfdi.sim.run import simulate


def test_every_link_is_a_link() -> None:
    udp = open_link("udpin:127.0.0.1:0")
    try:
        assert isinstance(udp, UdpLink) and isinstance(udp, Link)
    finally:
        udp.close()
    assert isinstance(MemoryLink(), Link)
    assert all(hasattr(MavutilLink, name) for name in ("receive", "send", "describe", "close"))


def test_a_memory_link_hands_out_what_was_put_in_and_keeps_what_was_sent() -> None:
    link = MemoryLink(name="test")
    started = time.monotonic()
    assert link.receive(0.05) == [] and time.monotonic() - started >= 0.04  # waited for a message
    (item,) = messages(simulate(demo_scenario(0.1)))[:1]
    link.put([item] * 2500)
    assert len(link.receive(1.0)) == 2000 and link.pending == 500  # bounded batches, as the UDP link
    assert len(link.receive(1.0)) == 500 and link.stats.messages == 2500
    link.send(b"\xfd", 3)
    assert link.sent == [(b"\xfd", 3)] and link.describe() == "memory:test"


def test_run_daemon_over_a_memory_link_sends_the_fault_alert_back(tmp_path: Path) -> None:
    received = messages(simulate(demo_scenario(26.0)))  # roll +0.1 at 20 s
    link = MemoryLink(received)
    cfg = DaemonConfig.defaults(listen="udpin:127.0.0.1:9", mcap=str(tmp_path / "run.mcap"))  # listen unused
    stop, out, err, result = threading.Event(), io.StringIO(), io.StringIO(), {}
    worker = threading.Thread(target=lambda: result.setdefault(
        "stats", run_daemon(cfg, stop=stop, out=out, err=err, link=link)))
    worker.start()
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not any(
                severity == 2 for _, severity, _ in statustexts(data for data, _ in link.sent)):
            time.sleep(0.05)
    finally:
        stop.set()
        worker.join(timeout=10)
    assert not worker.is_alive()
    stats = result["stats"]
    assert not stats.errors and stats.messages == len(received) and link.pending == 0
    (event,) = stats.events
    assert (event.sysid, event.fault) == (1, "roll")
    alerts = [(sysid, severity, text) for sysid, severity, text in statustexts(data for data, _ in link.sent)]
    assert alerts == [(1, 2, f"FDI: roll sensor fault (p={event.confidence:.2f})")]
    assert {sysid for _, sysid in link.sent} == {1}
    assert out.getvalue() == event.to_json() + "\n"
    assert stats.link["messages"] == len(received) and stats.mcap == str(tmp_path / "run.mcap")


def test_without_reply_nothing_goes_back_over_the_memory_link() -> None:
    link = MemoryLink(messages(simulate(demo_scenario(3.0))))
    stop = threading.Event()
    worker = threading.Thread(target=lambda: run_daemon(DaemonConfig.defaults(reply=False), stop=stop, link=link,
                                                        out=io.StringIO(), err=io.StringIO()))
    worker.start()
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and link.pending:
            time.sleep(0.05)
        time.sleep(0.3)  # a loop turn of housekeeping (our HEARTBEAT would go out now)
    finally:
        stop.set()
        worker.join(timeout=10)
    assert not worker.is_alive() and link.pending == 0 and link.sent == []
