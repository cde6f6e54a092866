"""`quadfdi demo`: the whole product on loopback. The simulator flies a faulty flight in real time
to the daemon, which sends its STATUSTEXT alerts to the alert display; the daemon writes an MCAP and
the simulator a tlog, and the demo ends by itself after the flight.

    simulator --udp 127.0.0.1:PORT--> daemon --alerts udp 127.0.0.1:PORT+1--> alert display

The outputs and both ports are checked before the simulator starts: the display's port is opened
first, then the daemon must be listening. A failure of the daemon or the display thread, then or
later, ends the demo with that one-line error (a DemoError), never a traceback or a hang.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from quadfdi.core.errors import QuadfdiError, check_writable
from quadfdi.models.decision import Event
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import QUICK_REFERENCES, Scenario
from quadfdi.sim.stream import StreamResult, stream_live
from quadfdi.sim.tlog import truth_path

from .alerter import alert_text
from .alerts_display import ListenError, open_connection, show_alerts
from .config import DaemonConfig
from .mcap_log import check_mcap_target
from .service import DaemonStats, run_daemon
from .udp import LinkError

#: How long after the last packet the daemon and the display keep running (late alerts).
LINGER_S = 1.0
READY_TIMEOUT_S = 60.0
#: How long a daemon event line waits for the display's line of its alert before it is printed anyway.
EVENT_WAIT_S = 1.0
_POLL_S = 0.05
_OTHER_PORT = "(choose another --port: the demo uses PORT and PORT + 1)"


class DemoError(QuadfdiError):
    """The demo cannot start (a port taken, an output unwritable) or one of its threads failed."""


@dataclass(frozen=True)
class DemoRun:
    """What one demo did: what the simulator sent (`flown.interrupted`: stopped early), what the
    daemon received and found, and the files written."""

    flown: StreamResult
    stats: DaemonStats
    files: tuple[Path, ...]


def demo_scenario(duration: float) -> Scenario:
    """A noisy, windy sines flight with a roll fault at 20 s and a yaw fault at 40 s."""
    return Scenario.from_dict({
        "duration_s": duration, "rate_hz": 10, "seed": 7, "reference": QUICK_REFERENCES["sines"],
        "noise_std": {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003},
        "wind": {"force_std_n": 0.2, "torque_std_nm": 0.002, "corr_time_s": 2.0},
        "faults": [f for f in ({"sensor": "roll", "kind": "abrupt", "onset_s": 20.0, "magnitude": 0.1},
                               {"sensor": "yaw", "kind": "abrupt", "onset_s": 40.0, "magnitude": -0.15})
                   if f["onset_s"] < duration],
    }, source="demo")


def run_demo(speed: float, duration: float, port: int, tlog: Path, mcap: Path | str, out: TextIO,
             color: bool = False, stop: threading.Event | None = None) -> DemoRun:
    """Fly the demo scenario live through the daemon to the alert display; both print to `out`, each
    daemon event after the display's line of its alert. `stop` (set by Ctrl-C in the CLI) ends it
    early, the files finished."""
    if not 1 <= port < 65535:
        raise DemoError(f"--port {port}: the demo needs ports PORT and PORT + 1, so PORT must be 1-65534")
    check_writable(tlog)
    check_mcap_target(mcap)
    stop = stop or threading.Event()
    scenario = demo_scenario(duration)
    display_url = f"udpin:127.0.0.1:{port + 1}"
    try:
        conn = open_connection(display_url)
    except ListenError as exc:
        raise DemoError(f"alert display: {exc} {_OTHER_PORT}") from None
    out.write(f"demo: simulator -> daemon udp 127.0.0.1:{port} -> alert display udp 127.0.0.1:{port + 1}; "
              "faults: " + ", ".join(f"{f.sensor} {f.kind.value} {f.magnitude:+g} at {f.onset_s:g} s"
                                     for f in scenario.faults) + "\n")
    lines = EventsAfterAlerts(out)
    stop_display, stop_daemon, ready = threading.Event(), threading.Event(), threading.Event()
    display = _Worker("alert display", show_alerts, conn, display_url, lines.display, stop_display, color)
    cfg = DaemonConfig.defaults(listen=f"udpin:127.0.0.1:{port}", alerts=[f"udpout:127.0.0.1:{port + 1}"],
                                reply=False, mcap=str(mcap))
    daemon = _Worker("daemon", run_daemon, cfg, stop=stop_daemon, out=lines.daemon,
                     on_ready=lambda _link: ready.set())
    workers = (display, daemon)
    flown, files = StreamResult(0, 0.0, interrupted=True), ()
    try:
        for worker in workers:
            worker.start()
        if _ready(ready, workers, stop, port):
            files = (tlog, truth_path(tlog))
            flown = stream_live(simulate(scenario), f"udpout:127.0.0.1:{port}", speed=speed, tlog_path=tlog,
                                on_sample=lambda _t: _check(workers), stop=stop)
            stop.wait(LINGER_S)
    finally:
        stop_daemon.set()
        daemon.join(timeout=10.0)
        stop_display.set()
        display.join(timeout=5.0)
        lines.close()
    _check(workers)
    stats = daemon.result if isinstance(daemon.result, DaemonStats) else DaemonStats()
    return DemoRun(flown, stats, files + ((Path(stats.mcap),) if stats.mcap else ()))


def _ready(ready: threading.Event, workers: tuple[_Worker, ...], stop: threading.Event, port: int) -> bool:
    """Wait until the daemon listens: True, or False when `stop` came first; DemoError if a worker failed
    (a taken daemon port among them) or the daemon took longer than READY_TIMEOUT_S."""
    deadline = time.monotonic() + READY_TIMEOUT_S
    while not ready.wait(_POLL_S):
        for worker in workers:
            if isinstance(worker.error, LinkError):  # the daemon's port is taken
                raise DemoError(f"{worker.failure()} {_OTHER_PORT}")
        _check(workers)
        if stop.is_set():
            return False
        if time.monotonic() > deadline:
            raise DemoError(f"the daemon did not start listening on port {port} within {READY_TIMEOUT_S:g} s")
    return True


def _check(workers: tuple[_Worker, ...]) -> None:
    """Raise the error that ended a worker thread (DemoError, one line), if one did."""
    for worker in workers:
        if worker.error is not None:
            raise worker.failure()


class _Worker(threading.Thread):
    """A demo thread that keeps its result, or the exception that ended it, for the demo to end with
    (as one line) instead of a thread traceback."""

    def __init__(self, name: str, target: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        super().__init__(name=name, daemon=True)
        self._call = lambda: target(*args, **kwargs)
        self.result: Any = None
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self.result = self._call()
        except BaseException as exc:  # noqa: BLE001 - whatever ends the thread ends the demo, as one line
            self.error = exc

    def failure(self) -> DemoError:
        """The error that ended the thread as a one-line DemoError naming the thread."""
        if isinstance(self.error, QuadfdiError):
            return DemoError(f"{self.name}: {self.error}")
        return DemoError(f"the {self.name} stopped: {type(self.error).__name__}: {self.error}")


class EventsAfterAlerts:
    """The demo's output, written by two threads in a fixed order. The alert display's lines go out as
    they come (`display`); each daemon event line (`daemon`, a JSON event) goes out right after the
    display's line of the alert the event caused, whose STATUSTEXT reaches the display over UDP a
    moment after the event, or after `wait_s` when that line never comes, so that nothing is lost."""

    def __init__(self, out: TextIO, wait_s: float = EVENT_WAIT_S, prefix: str = "daemon event: ") -> None:
        self.out, self.wait_s, self.prefix = out, wait_s, prefix
        self.display, self.daemon = _Sink(self._display_text, out), _Sink(self._event_text, out)
        self._lock = threading.Lock()
        self._pending: list[tuple[tuple[int, str] | None, str, float]] = []  # (alert, event line, deadline)
        self._shown: list[tuple[str, float]] = []  # FDI alert lines no event has claimed yet, and when
        self._timers: list[threading.Timer] = []

    def _display_text(self, text: str) -> None:
        with self._lock:
            self.out.write(text)
            now = time.monotonic()
            self._shown += [(line, now) for line in text.splitlines() if "[FDI]" in line]
            self._release(now)

    def _event_text(self, text: str) -> None:
        with self._lock:
            now = time.monotonic()
            for line in text.splitlines(keepends=True):
                self._pending.append((_alert_of(line), self.prefix + line, now + self.wait_s))
            self._release(now)
            if self._pending:
                timer = threading.Timer(self.wait_s, self._expire)
                timer.daemon = True
                self._timers.append(timer)
                timer.start()

    def _expire(self) -> None:
        with self._lock:
            self._release(time.monotonic())

    def _release(self, now: float) -> None:
        """Write each pending event whose alert line was shown (claiming that line) or whose wait is over."""
        self._shown = [(line, t) for line, t in self._shown if now - t <= self.wait_s]
        waiting = []
        for alert, line, deadline in self._pending:
            shown = next((i for i, (text, _) in enumerate(self._shown) if _shows(text, alert)), None)
            if shown is not None:
                del self._shown[shown]
            if shown is not None or alert is None or now >= deadline:
                self.out.write(line)
            else:
                waiting.append((alert, line, deadline))
        self._pending = waiting
        self.out.flush()

    def close(self) -> None:
        """Write every event line still waiting (the demo is over; nothing is lost)."""
        with self._lock:
            for timer in self._timers:
                timer.cancel()
            self._release(float("inf"))


def _alert_of(line: str) -> tuple[int, str] | None:
    """(sysid, the start of the alert text) of a daemon event line, or None for a line that is not one."""
    try:
        event = Event(**json.loads(line))
    except (ValueError, TypeError, QuadfdiError):
        return None
    return event.sysid, alert_text(event)[1].split(" (p=")[0]


def _shows(display_line: str, alert: tuple[int, str] | None) -> bool:
    """Whether a display line is that of the alert (sysid, text)."""
    return alert is not None and f"sys {alert[0]} comp " in display_line and f"[FDI] {alert[1]}" in display_line


class _Sink:
    """A text sink (write, flush) that hands whatever is written to `write`."""

    def __init__(self, write: Callable[[str], None], out: TextIO) -> None:
        self._write, self._out = write, out

    def write(self, text: str) -> int:
        self._write(text)
        return len(text)

    def flush(self) -> None:
        self._out.flush()
