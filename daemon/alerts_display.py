"""`quadfdi alerts`: a terminal ground-station display of MAVLink STATUSTEXT alerts.

Every STATUSTEXT from any system and component becomes one line (wall time, sender, severity, text),
coloured by severity; FDI alerts ("FDI: ...") are tagged, and the active faults per vehicle are
printed as a panel line whenever they change. MAVLink 2 chunked STATUSTEXT is reassembled per
(sysid, compid, id); a message whose chunks stop arriving is printed after a timeout, marked
incomplete. HEARTBEATs are counted per system, with a line when one first appears, falls silent and
comes back. `AlertBoard` is the pure core (messages in, lines out); `run_alerts` is the socket loop.
"""

from __future__ import annotations

import os
import re
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, TextIO

import click

from quadfdi.core.connection import open_mavlink
from quadfdi.core.errors import QuadfdiError

from .alerter import Severity

#: click.style arguments by severity: red for EMERGENCY..ERROR, then yellow, cyan, default, dim.
SEVERITY_STYLES: dict[int, dict[str, Any]] = {
    0: {"fg": "red"}, 1: {"fg": "red"}, 2: {"fg": "red"}, 3: {"fg": "red"},
    4: {"fg": "yellow"}, 5: {"fg": "cyan"}, 6: {}, 7: {"dim": True},
}
#: Bytes of text one STATUSTEXT carries; a chunk with fewer ends a chunked message.
CHUNK_LEN = 50
#: Seconds after its latest chunk that an unfinished chunked message is printed, marked incomplete.
CHUNK_TIMEOUT_S = 2.0
#: Seconds without a HEARTBEAT after which a system is reported silent.
HEARTBEAT_TIMEOUT_S = 5.0
FDI_PREFIX = "FDI:"
#: Stands in for a chunk that never arrived in the text of an incomplete message.
_GAP = b"[...]"
#: Panel order of the daemon's sensors: that of quadfdi.sim.faults.SENSORS (not imported: it pulls in numba).
_SENSOR_ORDER = ("z", "roll", "pitch", "yaw")
_FAULT = re.compile(r"FDI:\s*(\w+) sensor fault\b")
_OK = re.compile(r"FDI:\s*(\w+) sensor OK\b")


class ListenError(QuadfdiError):
    """The --listen connection string cannot be opened."""


@dataclass(frozen=True)
class Alert:
    """One whole STATUSTEXT message: when its (first) chunk arrived, s since the epoch, and from whom."""

    t: float
    sysid: int
    compid: int
    severity: int
    text: str
    incomplete: bool = False

    @property
    def is_fdi(self) -> bool:
        """Whether the FDI daemon sent it (its wording starts with "FDI:")."""
        return self.text.startswith(FDI_PREFIX)


@dataclass
class _Partial:
    """The chunks received so far of one chunked STATUSTEXT."""

    severity: int
    t_first: float
    t_last: float
    parts: dict[int, bytes] = field(default_factory=dict)
    last_seq: int | None = None

    @property
    def complete(self) -> bool:
        return self.last_seq is not None and all(i in self.parts for i in range(self.last_seq + 1))

    def alert(self, sysid: int, compid: int, incomplete: bool) -> Alert:
        end = self.last_seq if self.last_seq is not None else max(self.parts)
        text = b"".join(self.parts.get(i, _GAP) for i in range(end + 1))
        return Alert(self.t_first, sysid, compid, self.severity, text.decode("utf-8", "replace"), incomplete)


def severity_name(severity: int) -> str:
    """EMERGENCY..DEBUG for MAV_SEVERITY 0-7, SEV<n> for anything else."""
    try:
        return Severity(severity).name
    except ValueError:
        return f"SEV{severity}"


def _text_bytes(msg: Any) -> bytes:
    """The text field up to its first NUL, as bytes. Recent pymavlink decodes `text` as ASCII (any other
    byte becomes U+FFFD) but keeps the raw field in `_text_raw`, which is needed to decode UTF-8 across
    chunk boundaries; older versions give bytes in `text`."""
    raw = msg.text
    if isinstance(raw, str):
        kept = getattr(msg, "_text_raw", None)
        raw = bytes(kept) if isinstance(kept, bytes | bytearray) else raw.encode("utf-8")
    return bytes(raw).split(b"\x00", 1)[0]


def _printable(text: str) -> str:
    """Text with control characters escaped, so that a sender can neither break lines nor drive the terminal."""
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text)


def _stamp(t: float) -> str:
    return time.strftime("%H:%M:%S", time.localtime(t)) + f".{int(t * 1000) % 1000:03d}"


class AlertBoard:
    """The display's state: fed decoded pymavlink messages with their receive time, returns the lines to print.

    Not thread-safe: one thread feeds it. Times are wall-clock seconds (time.time()), used both for the
    printed time and for the chunk and heartbeat timeouts, which `flush` applies.
    """

    def __init__(self, color: bool = False, chunk_timeout: float = CHUNK_TIMEOUT_S,
                 heartbeat_timeout: float = HEARTBEAT_TIMEOUT_S) -> None:
        self.color = color
        self.chunk_timeout = chunk_timeout
        self.heartbeat_timeout = heartbeat_timeout
        self._pending: dict[tuple[int, int, int], _Partial] = {}
        self._faults: dict[int, set[str]] = {}
        self._panel_shown = ""
        self._heartbeats: dict[int, int] = {}
        self._last_heartbeat: dict[int, float] = {}
        self._silent: set[int] = set()

    @property
    def active_faults(self) -> dict[int, frozenset[str]]:
        """Active faults by sysid, for every system that has sent an FDI alert (empty set: none active)."""
        return {sysid: frozenset(faults) for sysid, faults in self._faults.items()}

    @property
    def heartbeats(self) -> dict[int, int]:
        """HEARTBEATs received by sysid."""
        return dict(self._heartbeats)

    def panel(self) -> str:
        """The active-faults line, e.g. `active faults: sys 1: roll, yaw | sys 2: none`."""
        def order(sensor: str) -> tuple[int, str]:
            return (_SENSOR_ORDER.index(sensor) if sensor in _SENSOR_ORDER else len(_SENSOR_ORDER), sensor)

        vehicles = [f"sys {sysid}: " + (", ".join(sorted(faults, key=order)) or "none")
                    for sysid, faults in sorted(self._faults.items())]
        return "active faults: " + (" | ".join(vehicles) or "none")

    def feed(self, msg: Any, t_recv: float) -> list[str]:
        """The lines one received message adds (STATUSTEXT and HEARTBEAT; any other message adds none)."""
        kind = msg.get_type()
        if kind == "STATUSTEXT":
            return self._statustext(msg, t_recv)
        if kind == "HEARTBEAT":
            return self._heartbeat(msg, t_recv)
        return []

    def flush(self, now: float) -> list[str]:
        """The lines due by time `now`: chunked messages silent for chunk_timeout (marked incomplete) and
        systems whose HEARTBEATs stopped. Call it regularly, also when nothing arrives."""
        due = [key for key, part in self._pending.items() if now - part.t_last >= self.chunk_timeout]
        lines = self._emit_pending(due)
        for sysid, last in sorted(self._last_heartbeat.items()):
            if sysid not in self._silent and now - last >= self.heartbeat_timeout:
                self._silent.add(sysid)
                lines.append(self._style(f"{_stamp(now)}  sys {sysid}  HEARTBEAT lost "
                                         f"(none for {self.heartbeat_timeout:g} s)", fg="yellow"))
        return lines

    def drain(self) -> list[str]:
        """Every chunked message still unfinished, marked incomplete: what to print on exit so nothing is lost."""
        return self._emit_pending(list(self._pending))

    def _emit_pending(self, keys: list[tuple[int, int, int]]) -> list[str]:
        lines: list[str] = []
        for key in sorted(keys, key=lambda k: self._pending[k].t_first):
            sysid, compid, _ = key
            lines += self._show(self._pending.pop(key).alert(sysid, compid, incomplete=True))
        return lines

    def _statustext(self, msg: Any, t_recv: float) -> list[str]:
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        raw = _text_bytes(msg)
        # The instance attribute only: STATUSTEXT messages also have a class attribute `id` (the message id, 253),
        # which a dialect without the MAVLink 2 extension fields would otherwise return here.
        chunk_id = vars(msg).get("id", 0)
        if not chunk_id:
            return self._show(Alert(t_recv, sysid, compid, msg.severity, raw.decode("utf-8", "replace")))
        key, seq, lines = (sysid, compid, chunk_id), msg.chunk_seq, []
        part = self._pending.get(key)
        if part is not None and part.parts.get(seq, raw) != raw:  # id reused before the earlier message finished
            lines += self._emit_pending([key])
            part = None
        if part is None:
            part = self._pending[key] = _Partial(msg.severity, t_recv, t_recv)
        part.parts[seq] = raw
        part.t_last = t_recv
        if len(raw) < CHUNK_LEN:
            part.last_seq = seq
        if part.complete:
            lines += self._show(self._pending.pop(key).alert(sysid, compid, incomplete=False))
        return lines

    def _heartbeat(self, msg: Any, t_recv: float) -> list[str]:
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        first = sysid not in self._heartbeats
        self._heartbeats[sysid] = self._heartbeats.get(sysid, 0) + 1
        self._last_heartbeat[sysid] = t_recv
        if first or sysid in self._silent:
            self._silent.discard(sysid)
            return [f"{_stamp(t_recv)}  sys {sysid} comp {compid}  HEARTBEAT {'first' if first else 'back'}"]
        return []

    def _show(self, alert: Alert) -> list[str]:
        """The alert's line and, for an FDI alert that changes the active faults, the panel line."""
        tag = "[FDI] " if alert.is_fdi else ""
        end = " [incomplete]" if alert.incomplete else ""
        line = (f"{_stamp(alert.t)}  sys {alert.sysid} comp {alert.compid}  {severity_name(alert.severity):<9}  "
                f"{tag}{_printable(alert.text)}{end}")
        lines = [self._style(line, bold=alert.is_fdi or None, **SEVERITY_STYLES.get(alert.severity, {}))]
        if alert.is_fdi:
            faults = self._faults.setdefault(alert.sysid, set())
            if m := _FAULT.match(alert.text):
                faults.add(m.group(1))
            elif m := _OK.match(alert.text):
                faults.discard(m.group(1))
            panel = self.panel()
            if panel != self._panel_shown:
                self._panel_shown = panel
                lines.append(self._style(panel, fg="red" if any(self._faults.values()) else None, bold=True))
        return lines

    def _style(self, text: str, **style: Any) -> str:
        style = {key: value for key, value in style.items() if value is not None}
        return click.style(text, **style) if self.color and style else text


def open_connection(url: str) -> Any:
    """A pymavlink connection for any mavlink_connection string (udpin:, udpout:, tcp:, a log file...);
    a string it cannot open (a taken or out-of-range port among them) is a one-line ListenError."""
    return open_mavlink(url, ListenError)


def _write(out: TextIO, lines: list[str]) -> None:
    if lines:
        out.write("".join(line + "\n" for line in lines))
        out.flush()


def show_alerts(conn: Any, url: str, out: TextIO, stop: threading.Event | None = None, color: bool = False) -> None:
    """Print the alerts arriving on the open connection `conn` (opened from `url`) to `out` until `stop`
    is set or Ctrl-C, then the unfinished chunked messages, also on Ctrl-C, which is then raised
    again (the CLI says so and exits 130); the connection is closed however the loop ends."""
    board = AlertBoard(color=color)
    try:
        _write(out, [f"listening on {url} (Ctrl-C to stop)"])
        while stop is None or not stop.is_set():
            msg = conn.recv_match(blocking=True, timeout=0.2)
            now = time.time()
            _write(out, (board.feed(msg, now) if msg is not None else []) + board.flush(now))
    except KeyboardInterrupt:
        _write(out, board.drain())
        raise
    finally:
        conn.close()
    _write(out, board.drain())


def run_alerts(url: str, out: TextIO, stop: threading.Event | None = None, color: bool = False) -> None:
    """Open `url` and show its alerts (see `show_alerts`). Raises ListenError if `url` cannot be opened."""
    show_alerts(open_connection(url), url, out, stop, color)


@click.command("alerts")
@click.option("--listen", default="udpin:0.0.0.0:14551", show_default=True,
              help="pymavlink connection string to receive on (udpin:HOST:PORT, udpout:, tcp:HOST:PORT, ...).")
@click.option("--color/--no-color", default=None, help="Colour by severity (default: only when stdout is a terminal).")
def alerts(listen: str, color: bool | None) -> None:
    """Show every STATUSTEXT received and the active FDI faults per vehicle, until Ctrl-C.

    Ctrl-C ends it with exit 130, like every quadfdi command; the reader of a pipe going away (e.g.
    `| head`) with exit 0. A connection string that cannot be opened (a taken port, say) is one line,
    exit 2.
    """
    try:
        run_alerts(listen, sys.stdout, color=sys.stdout.isatty() if color is None else color)
    except ListenError as exc:
        raise ListenError(f"--listen: {exc}") from None
    except BrokenPipeError:
        # Point stdout at /dev/null so that the interpreter's final flush does not fail again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
