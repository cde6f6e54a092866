"""`quadfdi demo`: simulator -> daemon -> alert display on loopback; the display shows the alerts, each
daemon event comes after its alert line, and a taken port or a failed thread ends the demo with one line."""

from __future__ import annotations

import io
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

import quadfdi.daemon.alerts_display as display
import quadfdi.daemon.service as service
from conftest import two_free_ports
from quadfdi.daemon.cli import main
from quadfdi.daemon.demo import EventsAfterAlerts, run_demo
from quadfdi.daemon.sources import McapSource, TlogSource
from quadfdi.sim.tlog import truth_path

QUADFDI = str(Path(sys.executable).with_name("quadfdi"))
ROLL_ALERT = "CRITICAL   [FDI] FDI: roll sensor fault (p="
ROLL_EVENT = 'daemon event: {"t":20.'


def _index(lines: list[str], start: str) -> int:
    return next(i for i, line in enumerate(lines) if start in line)


def test_demo_shows_the_roll_alert_and_writes_logs(tmp_path: Path) -> None:
    port = two_free_ports()
    out = io.StringIO()
    done = run_demo(speed=10.0, duration=26.0, port=port, tlog=tmp_path / "demo.tlog", mcap=tmp_path / "demo.mcap",
                    out=out)
    flown, stats = done.flown, done.stats
    text = out.getvalue()
    assert "roll abrupt +0.1 at 20 s" in text
    shown = [line for line in text.splitlines() if "[FDI]" in line and "sensor fault" in line]
    assert len(shown) == 1 and "sys 1 comp 191" in shown[0] and "CRITICAL" in shown[0], text
    assert "FDI: roll sensor fault (p=" in shown[0]
    assert "active faults: sys 1: roll" in text
    events = [line for line in text.splitlines() if line.startswith("daemon event: ")]
    assert len(events) == len(stats.events) == 1 and '"fault":"roll"' in events[0]
    lines = text.splitlines()
    assert _index(lines, ROLL_ALERT) < _index(lines, "active faults: sys 1: roll") < _index(lines, ROLL_EVENT)
    assert 20.0 <= stats.events[0].t <= 21.0
    assert not flown.interrupted and stats.messages == flown.packets
    assert done.files == (tmp_path / "demo.tlog", truth_path(tmp_path / "demo.tlog"), tmp_path / "demo.mcap")
    assert sum(1 for _ in TlogSource(tmp_path / "demo.tlog")) == flown.packets
    assert sum(1 for _ in McapSource(tmp_path / "demo.mcap")) == stats.messages


def test_the_event_line_follows_its_alert_line_when_the_display_is_slow(tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """The display prints its FDI lines 0.3 s late: the event the daemon has at once still comes after."""
    write = display._write

    def slow(out, lines: list[str]) -> None:
        if any("[FDI]" in line for line in lines):
            time.sleep(0.3)
        write(out, lines)

    monkeypatch.setattr(display, "_write", slow)
    out = io.StringIO()
    started = time.monotonic()
    run_demo(speed=10.0, duration=22.0, port=two_free_ports(), tlog=tmp_path / "d.tlog", mcap=tmp_path / "d.mcap",
             out=out)
    lines = out.getvalue().splitlines()
    assert _index(lines, ROLL_ALERT) < _index(lines, ROLL_EVENT), out.getvalue()
    assert time.monotonic() - started < 30.0


def _demo(tmp_path: Path, *args: str):
    return CliRunner().invoke(main, ["demo", "--duration", "30", "--speed", "10", "--port", str(two_free_ports()),
                                     "--tlog", str(tmp_path / "d.tlog"), "--mcap", str(tmp_path / "d.mcap"), *args])


def test_a_daemon_failing_mid_run_ends_the_demo_with_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*_args: object) -> None:
        raise RuntimeError("the loop broke")

    monkeypatch.setattr(service, "_loop", broken)
    result = _demo(tmp_path)
    assert result.exit_code == 2, result.output
    assert result.stderr == "quadfdi: error: the daemon stopped: RuntimeError: the loop broke\n"
    assert (tmp_path / "d.mcap").read_bytes().endswith(b"\x89MCAP0\r\n")  # the daemon's log finished all the same


def test_a_display_failing_mid_run_ends_the_demo_with_one_line(tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(self: display.AlertBoard, msg: object, t_recv: float) -> list[str]:
        raise RuntimeError("the board broke")

    monkeypatch.setattr(display.AlertBoard, "feed", broken)
    result = _demo(tmp_path)
    assert result.exit_code == 2, result.output
    assert result.stderr == "quadfdi: error: the alert display stopped: RuntimeError: the board broke\n"
    assert truth_path(tmp_path / "d.tlog").exists()  # what was sent is kept, with its truth


def _port_before_a_taken_one() -> tuple[int, socket.socket]:
    """A free port p whose next one, p + 1, is held by the socket returned."""
    for _ in range(50):
        taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1] - 1
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("127.0.0.1", port))
                return port, taken
            except OSError:
                taken.close()
    raise RuntimeError("no free port before a taken one")


def test_a_taken_display_port_stops_the_demo_before_it_starts(tmp_path: Path) -> None:
    port, taken = _port_before_a_taken_one()
    try:
        proc = subprocess.run([QUADFDI, "demo", "--port", str(port), "--duration", "4", "--speed", "4",
                               "--tlog", str(tmp_path / "d.tlog"), "--mcap", str(tmp_path / "d.mcap")],
                              capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    finally:
        taken.close()
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.splitlines() == [
        f"quadfdi: error: alert display: cannot open 'udpin:127.0.0.1:{port + 1}': Address already in use "
        "(choose another --port: the demo uses PORT and PORT + 1)"]
    assert list(tmp_path.iterdir()) == []  # nothing started, nothing written


def test_events_after_alerts_orders_and_never_loses_a_line() -> None:
    out = io.StringIO()
    lines = EventsAfterAlerts(out, wait_s=0.2)
    event = '{"t":20.4,"sysid":1,"event":"fault_detected","fault":"roll","confidence":0.998}\n'
    lines.daemon.write(event)
    assert out.getvalue() == ""  # held until its alert shows
    lines.display.write("12:00:00.000  sys 2 comp 191  CRITICAL   [FDI] FDI: roll sensor fault (p=1.00)\n")
    assert "daemon event" not in out.getvalue()  # another vehicle's alert
    lines.display.write("12:00:00.100  sys 1 comp 191  CRITICAL   [FDI] FDI: roll sensor fault (p=1.00)\n")
    assert out.getvalue().endswith("(p=1.00)\ndaemon event: " + event)
    # the alert line first, then its event: printed at once
    lines.display.write("12:00:01.000  sys 1 comp 191  NOTICE     [FDI] FDI: roll sensor OK\n")
    cleared = '{"t":30.0,"sysid":1,"event":"fault_cleared","fault":"roll","confidence":0.9}\n'
    lines.daemon.write(cleared)
    assert out.getvalue().endswith("sensor OK\ndaemon event: " + cleared)
    # an alert that never shows: the event is printed after the wait, and what is left at close
    lines.daemon.write(event.replace("roll", "yaw"))
    deadline = time.monotonic() + 5.0
    while '"fault":"yaw"' not in out.getvalue() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert out.getvalue().endswith("daemon event: " + event.replace("roll", "yaw"))
    lines.daemon.write(event.replace("roll", "pitch"))
    lines.close()
    assert out.getvalue().endswith("daemon event: " + event.replace("roll", "pitch"))
    lines.daemon.write("not an event\n")  # not one of the daemon's events: printed as it comes
    assert out.getvalue().endswith("daemon event: not an event\n")
