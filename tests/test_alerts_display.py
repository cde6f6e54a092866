"""`quadfdi alerts`: the AlertBoard core (severities, FDI panel, chunk reassembly), the UDP loop and the command."""

from __future__ import annotations

import io
import re
import selectors
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from click.testing import CliRunner
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.daemon.alerts_display import (
    CHUNK_LEN,
    AlertBoard,
    ListenError,
    run_alerts,
    severity_name,
)
from quadfdi.daemon.cli import main

T0 = 1_700_000_000.25
LINE = re.compile(r"^\d\d:\d\d:\d\d\.\d{3}  sys (\d+) comp (\d+)  (\S+) +(.*)$")
ROOT = Path(__file__).resolve().parents[1]


def packet(text: bytes, severity: int = 6, sysid: int = 1, compid: int = 191, chunk_id: int = 0,
           seq: int = 0) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return mav.statustext_encode(severity, text, id=chunk_id, chunk_seq=seq).pack(mav)


def decoded(data: bytes):
    (msg,) = mavlink.MAVLink(None).parse_buffer(data)
    return msg


def statustext(text: str | bytes, severity: int = 6, sysid: int = 1, compid: int = 191, chunk_id: int = 0,
               seq: int = 0):
    """A STATUSTEXT as pymavlink decodes it off the wire."""
    raw = text.encode() if isinstance(text, str) else text
    return decoded(packet(raw, severity, sysid, compid, chunk_id, seq))


def chunks(text: str, sysid: int, chunk_id: int, severity: int = 6) -> list:
    raw = text.encode()
    return [statustext(raw[i:i + CHUNK_LEN], severity, sysid, chunk_id=chunk_id, seq=i // CHUNK_LEN)
            for i in range(0, len(raw), CHUNK_LEN)]


def heartbeat(sysid: int = 1, compid: int = 1):
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return decoded(mav.heartbeat_encode(2, 3, 0, 0, 4).pack(mav))


@dataclass
class FakeStatustext:
    """A STATUSTEXT without pymavlink's raw field, as other pymavlink versions give it (text bytes or str)."""

    text: str | bytes
    severity: int = 6

    def get_type(self) -> str:
        return "STATUSTEXT"

    def get_srcSystem(self) -> int:
        return 4

    def get_srcComponent(self) -> int:
        return 1


def parsed(line: str) -> tuple[int, int, str, str]:
    m = LINE.match(line)
    assert m, line
    return int(m[1]), int(m[2]), m[3], m[4]


# --- core ---------------------------------------------------------------------------------------------------------

SEVERITY_CASES = [(0, "EMERGENCY", "\x1b[31m"), (1, "ALERT", "\x1b[31m"), (2, "CRITICAL", "\x1b[31m"),
                  (3, "ERROR", "\x1b[31m"), (4, "WARNING", "\x1b[33m"), (5, "NOTICE", "\x1b[36m"),
                  (6, "INFO", None), (7, "DEBUG", "\x1b[2m")]


@pytest.mark.parametrize("severity,name,escape", SEVERITY_CASES, ids=[c[1] for c in SEVERITY_CASES])
def test_severity_name_and_colour(severity: int, name: str, escape: str | None) -> None:
    (plain,) = AlertBoard().feed(statustext("Armed", severity), T0)
    assert parsed(plain) == (1, 191, name, "Armed") and "\x1b" not in plain
    (coloured,) = AlertBoard(color=True).feed(statustext("Armed", severity), T0)
    if escape is None:
        assert coloured == plain
    else:
        assert coloured.startswith(escape) and coloured.endswith("\x1b[0m") and plain in coloured


def test_unknown_severity_is_named_by_number() -> None:
    assert severity_name(9) == "SEV9"
    (line,) = AlertBoard(color=True).feed(statustext("odd", 9), T0)
    assert parsed(line)[2:] == ("SEV9", "odd")


def test_fdi_alerts_are_tagged_and_bold_others_not() -> None:
    board = AlertBoard(color=True)
    alert, panel = board.feed(statustext("FDI: roll sensor fault (p=0.97)", 2), T0)
    assert "[FDI] FDI: roll sensor fault (p=0.97)" in alert and "\x1b[1m" in alert and "\x1b[31m" in alert
    assert "active faults: sys 1: roll" in panel
    (other,) = board.feed(statustext("EKF3 IMU0 is using GPS", 6), T0)
    assert parsed(other)[3] == "EKF3 IMU0 is using GPS" and "\x1b" not in other


def test_active_fault_panel_across_two_vehicles() -> None:
    board = AlertBoard()
    lines = board.feed(statustext("FDI: roll sensor fault (p=0.97)", 2, sysid=1), T0)
    assert lines[1:] == ["active faults: sys 1: roll"]
    lines = board.feed(statustext("FDI: yaw sensor fault (p=0.91)", 2, sysid=2), T0 + 1)
    assert lines[1:] == ["active faults: sys 1: roll | sys 2: yaw"]
    assert board.active_faults == {1: {"roll"}, 2: {"yaw"}}
    # A repeated detection and a stale-input warning change nothing: no panel line.
    assert len(board.feed(statustext("FDI: roll sensor fault (p=0.99)", 2, sysid=1), T0 + 2)) == 1
    (stale,) = board.feed(statustext("FDI: inputs stale", 4, sysid=1), T0 + 3)
    assert parsed(stale)[2:] == ("WARNING", "[FDI] FDI: inputs stale")
    lines = board.feed(statustext("FDI: roll sensor OK", 5, sysid=1), T0 + 4)
    assert parsed(lines[0])[2:] == ("NOTICE", "[FDI] FDI: roll sensor OK")
    assert lines[1:] == ["active faults: sys 1: none | sys 2: yaw"]
    assert board.active_faults == {1: set(), 2: {"yaw"}}
    board.feed(statustext("FDI: z sensor fault (p=0.80)", 2, sysid=2), T0 + 5)
    assert board.panel() == "active faults: sys 1: none | sys 2: z, yaw"


def test_chunked_text_is_reassembled_per_sender() -> None:
    long_a = "".join(f"{i:03d}-" for i in range(30))  # 120 chars: 3 chunks
    long_b = "second sender, same chunk id, " * 2 + "end"
    a, b = chunks(long_a, sysid=1, chunk_id=7), chunks(long_b, sysid=2, chunk_id=7, severity=4)
    assert len(a) == 3 and len(b) == 2
    board = AlertBoard()
    out = []
    for msg in (a[0], b[1], a[1], b[0], a[2]):  # interleaved, sender 2 out of order
        out.append(board.feed(msg, T0))
    assert out[:3] == [[], [], []]
    assert [parsed(line) for line in out[3]] == [(2, 191, "WARNING", long_b)]
    assert [parsed(line) for line in out[4]] == [(1, 191, "INFO", long_a)]
    assert board.flush(T0 + 60) == [] and board.drain() == []


def test_incomplete_chunks_are_printed_after_the_timeout() -> None:
    text = "y" * 120
    first, _, last = chunks(text, sysid=1, chunk_id=3)
    board = AlertBoard(chunk_timeout=2.0)
    assert board.feed(first, T0) == [] and board.feed(last, T0 + 0.5) == []
    assert board.flush(T0 + 2.4) == []  # 2 s counts from the latest chunk
    (line,) = board.flush(T0 + 2.6)
    assert parsed(line)[3] == "y" * 50 + "[...]" + "y" * 20 + " [incomplete]"
    assert board.flush(T0 + 60) == []


def test_unfinished_chunks_are_drained_on_exit() -> None:
    board = AlertBoard()
    assert board.feed(chunks("z" * 70, sysid=1, chunk_id=9)[0], T0) == []
    (line,) = board.drain()
    assert parsed(line)[3] == "z" * 50 + " [incomplete]"


def test_reused_chunk_id_flushes_the_earlier_message() -> None:
    board = AlertBoard()
    board.feed(chunks("a" * 70, sysid=1, chunk_id=5)[0], T0)
    board.feed(chunks("a" * 70, sysid=1, chunk_id=5)[0], T0)  # a duplicate packet changes nothing
    (line,) = board.feed(chunks("b" * 70, sysid=1, chunk_id=5)[0], T0 + 1)
    assert parsed(line)[3] == "a" * 50 + " [incomplete]"


def test_utf8_split_across_chunks_is_decoded_whole() -> None:
    text = "x" + "é" * 30  # 61 bytes: the first chunk ends inside an "é"
    assert len(text.encode()) == 61
    board = AlertBoard()
    lines = [line for msg in chunks(text, sysid=1, chunk_id=2) for line in board.feed(msg, T0)]
    assert [parsed(line)[3] for line in lines] == [text]


@pytest.mark.parametrize("text", [b"Armed\x00\x00junk", "Armed"], ids=["bytes", "str"])
def test_text_as_bytes_or_str(text: bytes | str) -> None:
    (line,) = AlertBoard().feed(FakeStatustext(text), T0)
    assert parsed(line) == (4, 1, "INFO", "Armed")


def test_control_characters_are_escaped() -> None:
    (line,) = AlertBoard().feed(statustext("a\nb\x1b[2J"), T0)
    assert "\n" not in line and "\x1b" not in line and parsed(line)[3] == "a\\nb\\x1b[2J"


def test_mavlink1_dialect_without_chunk_fields() -> None:
    mav = mavlink1.MAVLink(None, srcSystem=3, srcComponent=1)
    (msg,) = mavlink1.MAVLink(None).parse_buffer(mav.statustext_encode(4, b"Low battery").pack(mav))
    assert msg.id == mavlink1.MAVLINK_MSG_ID_STATUSTEXT  # the class attribute, not a chunk id
    (line,) = AlertBoard().feed(msg, T0)
    assert parsed(line) == (3, 1, "WARNING", "Low battery")


def test_other_messages_are_ignored() -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    attitude = decoded(mav.attitude_encode(1000, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav))
    board = AlertBoard()
    assert board.feed(attitude, T0) == []
    assert board.feed(mavlink.MAVLink_bad_data(b"\xfe\x00", "bad"), T0) == []
    assert board.active_faults == {} and board.panel() == "active faults: none"


def test_heartbeats_are_counted_and_loss_reported() -> None:
    board = AlertBoard(heartbeat_timeout=5.0)
    assert board.feed(heartbeat(1), T0)[0].endswith("sys 1 comp 1  HEARTBEAT first")
    assert board.feed(heartbeat(1), T0 + 1) == []
    assert board.feed(heartbeat(2), T0 + 2)[0].endswith("sys 2 comp 1  HEARTBEAT first")
    assert board.heartbeats == {1: 2, 2: 1}
    assert board.flush(T0 + 5.5) == []
    (lost,) = board.flush(T0 + 6.5)
    assert lost.endswith("sys 1  HEARTBEAT lost (none for 5 s)")
    assert board.flush(T0 + 6.6) == []
    assert board.feed(heartbeat(1), T0 + 7)[0].endswith("sys 1 comp 1  HEARTBEAT back")


# --- I/O ------------------------------------------------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(predicate, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def test_run_alerts_over_udp() -> None:
    port = _free_port()
    out, stop = io.StringIO(), threading.Event()
    thread = threading.Thread(target=run_alerts, args=(f"udpin:127.0.0.1:{port}", out, stop), daemon=True)
    thread.start()
    try:
        assert _wait_for(lambda: "listening on" in out.getvalue())
        long_text = "".join(f"{i:02d}." for i in range(40))  # 120 chars, 3 chunks
        packets = [packet(b"FDI: roll sensor fault (p=0.97)", 2),
                   packet(b"Battery low", 4, sysid=2, compid=1)]
        packets += [packet(long_text.encode()[i:i + 50], 6, chunk_id=11, seq=i // 50) for i in range(0, 120, 50)]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for data in packets:
                tx.sendto(data, ("127.0.0.1", port))
        assert _wait_for(lambda: long_text in out.getvalue()), out.getvalue()
    finally:
        stop.set()
        thread.join(timeout=5)
    assert not thread.is_alive()
    lines = out.getvalue().splitlines()
    assert lines[0] == f"listening on udpin:127.0.0.1:{port} (Ctrl-C to stop)"
    assert [parsed(line)[2:] for line in lines if LINE.match(line)] == [
        ("CRITICAL", "[FDI] FDI: roll sensor fault (p=0.97)"), ("WARNING", "Battery low"), ("INFO", long_text)]
    assert "active faults: sys 1: roll" in lines
    # The socket is closed: a socket without SO_REUSEADDR can bind the port again.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))


def test_run_alerts_refuses_what_it_cannot_open() -> None:
    with pytest.raises(ListenError, match=r"cannot open 'udpin:127.0.0.1:nope'"):
        run_alerts("udpin:127.0.0.1:nope", io.StringIO())
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        url = f"udpin:127.0.0.1:{taken.getsockname()[1]}"
        with pytest.raises(ListenError, match="Address already in use"):
            run_alerts(url, io.StringIO(), threading.Event())


# --- command --------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("url", ["udpin:14551", "no-such-device", "udpin:127.0.0.1:99999"])
def test_cli_bad_listen_is_one_line_exit_2(url: str) -> None:
    result = CliRunner().invoke(main, ["alerts", "--listen", url])
    assert result.exit_code == 2, result.output
    assert result.stderr.splitlines() == [result.stderr.strip()], result.stderr
    assert result.stderr.startswith(f"quadfdi: error: --listen: cannot open '{url}'")
    assert "Traceback" not in result.output


class Alerts:
    """`alerts` in a child process (so that it gets a real SIGINT and a real pipe), stdout piped back."""

    def __init__(self, port: int, *args: str) -> None:
        code = "from quadfdi.daemon.cli import main; main(prog_name='quadfdi')"
        self.port = port
        self.proc = subprocess.Popen([sys.executable, "-c", code, "alerts", "--listen", f"udpin:127.0.0.1:{port}",
                                      *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        self._selector = selectors.DefaultSelector()
        self._selector.register(self.proc.stdout, selectors.EVENT_READ)

    def readline(self, timeout: float = 10.0) -> str:
        assert self._selector.select(timeout), "no output in time"
        return self.proc.stdout.readline()

    def send(self, data: bytes) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            tx.sendto(data, ("127.0.0.1", self.port))

    def close(self) -> None:
        self._selector.close()
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=5)
        for stream in (self.proc.stdout, self.proc.stderr):
            stream.close()


@pytest.fixture
def child():
    started: list[Alerts] = []
    yield lambda *args: started.append(Alerts(_free_port(), *args)) or started[-1]
    for a in started:
        a.close()


def test_cli_ctrl_c_exits_130_like_every_command(child) -> None:
    a = child("--color")
    assert a.readline().startswith("listening on udpin:127.0.0.1:")
    a.send(packet(b"FDI: pitch sensor fault (p=0.90)", 2))
    line = a.readline()
    assert line.startswith("\x1b[31m") and "[FDI] FDI: pitch sensor fault" in line  # --color, though piped
    a.proc.send_signal(signal.SIGINT)
    assert a.proc.wait(timeout=5) == 130
    assert a.proc.stderr.read() == "alerts: interrupted; nothing written\n"


def test_cli_reader_going_away_exits_quietly(child) -> None:
    a = child()
    assert a.readline().startswith("listening on")
    a._selector.unregister(a.proc.stdout)
    a.proc.stdout.close()
    deadline = time.monotonic() + 5
    while a.proc.poll() is None and time.monotonic() < deadline:
        a.send(packet(b"Armed"))
        time.sleep(0.05)
    assert a.proc.wait(timeout=5) == 0
    assert a.proc.stderr.read() == ""
