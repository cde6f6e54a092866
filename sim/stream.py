"""Send a flight's telemetry: into a .tlog as fast as the CPU goes, or live over any pymavlink
connection (e.g. udpout:127.0.0.1:14550) paced by the wall clock, optionally recording a tlog.

Both stop early, at a sample boundary, when a `stop` event is set (the CLI sets it on Ctrl-C); the
tlog and its truth file then hold exactly the flight up to there.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TextIO

from quadfdi.core.connection import check_port, open_mavlink
from quadfdi.core.errors import QuadfdiError, check_writable

from .run import FlightLog, simulate
from .scenario import Scenario
from .telemetry import flight_packets
from .tlog import TlogWriter, truth_path, write_truth


class StreamError(QuadfdiError):
    """The live output could not be opened or written."""


@dataclass(frozen=True)
class StreamResult:
    """What was sent: packet count, flight time reached, and whether Ctrl-C stopped it early."""

    packets: int
    flight_s: float
    interrupted: bool = False


def write_tlog(log: FlightLog, path: str | Path, sysid: int = 1, start_unix_s: float | None = None,
               stop: threading.Event | None = None) -> StreamResult:
    """Write the flight to `path` (timestamps start_unix_s + flight time) and its truth file: the
    whole flight, or the part before `stop` was set."""
    start_us = int((time.time() if start_unix_s is None else start_unix_s) * 1e6)
    last: float | None = None  # flight time of the latest packet written
    interrupted = False
    with TlogWriter(path) as tlog:
        for pkt in flight_packets(log, sysid):
            if pkt.t != last and stop is not None and stop.is_set():  # before the first packet of a sample
                interrupted = True
                break
            tlog.write(start_us + int(round(pkt.t * 1e6)), pkt.data)
            last = pkt.t
    flight_s = (last or 0.0) if interrupted else float(log.t[-1]) if log.n else 0.0
    write_truth(truth_path(path), log, sysid, flight_end_s=flight_s if interrupted else None)
    return StreamResult(tlog.packets, flight_s, interrupted)


def stream_live(
    log: FlightLog,
    url: str,
    sysid: int = 1,
    speed: float = 1.0,
    tlog_path: str | Path | None = None,
    on_sample: Callable[[float], None] | None = None,
    stop: threading.Event | None = None,
) -> StreamResult:
    """Send each sample's packets when the wall clock reaches its flight time / speed.

    Ctrl-C (KeyboardInterrupt) or `stop` stops cleanly: the tlog and its truth file then hold
    exactly what was sent. A connection that fails before anything was sent leaves no tlog.
    """
    conn = open_mavlink(url, StreamError, source_system=sysid)
    try:
        tlog = TlogWriter(tlog_path) if tlog_path is not None else None
    except QuadfdiError:
        conn.close()
        raise
    sent, flight_s, interrupted, failed = 0, 0.0, False, False
    wall0 = time.monotonic()
    unix0 = time.time()
    try:
        for t, group in itertools.groupby(flight_packets(log, sysid), key=lambda p: p.t):
            delay = wall0 + t / speed - time.monotonic()
            if stop is not None and stop.wait(max(0.0, delay)):
                interrupted = True
                break
            if stop is None and delay > 0:
                time.sleep(delay)
            now_us = int((unix0 + (time.monotonic() - wall0)) * 1e6)
            for pkt in group:
                try:
                    conn.write(pkt.data)
                except OSError as exc:
                    failed = True
                    raise StreamError(f"cannot send to {url!r}: {exc.strerror or exc}") from None
                if tlog is not None:
                    tlog.write(now_us, pkt.data)
                sent += 1
            flight_s = t
            if on_sample is not None:
                on_sample(t)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        conn.close()
        if tlog is not None:
            tlog.close()
            if failed and sent == 0:
                tlog.path.unlink(missing_ok=True)  # refused at the first packet: leave nothing half-written
            else:
                write_truth(truth_path(tlog.path), log, sysid, flight_end_s=flight_s)
    return StreamResult(sent, flight_s, interrupted)


@dataclass(frozen=True)
class FlightSummary:
    """What `fly` did: the flight, the output written, the speed and how well the loop tracked."""

    flight_s: float
    rate_hz: float
    samples: int
    packets: int
    wall_s: float
    realtime_factor: float
    tlog: str | None
    truth: str | None
    tracking_rmse: dict[str, float]
    faults: list[dict[str, Any]]
    interrupted: bool

    def to_dict(self) -> dict[str, Any]:
        """The JSON form printed by `quadfdi sim --json`."""
        return asdict(self)


def fly(
    scenario: Scenario,
    sysid: int = 1,
    tlog: Path | None = None,
    udp: str | None = None,
    speed: float = 1.0,
    progress: TextIO | None = None,
    stop: threading.Event | None = None,
) -> FlightSummary:
    """Simulate, then write a tlog and/or stream live; returns a summary of what happened.

    The outputs are checked before the flight is simulated (a bad port or tlog path is refused at
    once); `stop` set before anything was written ends the run with nothing written. With
    `progress` (a terminal), a live stream shows its flight time once per second.
    """
    if udp is not None:
        check_port(udp, StreamError)
    if tlog is not None:
        check_writable(tlog)
    started = time.perf_counter()
    log = simulate(scenario)
    if stop is not None and stop.is_set():
        result, tlog = StreamResult(0, 0.0, interrupted=True), None
    elif udp is not None:
        last = [-1]

        def show(t: float) -> None:
            if progress is not None and int(t) != last[0]:
                last[0] = int(t)
                progress.write(f"\rstreaming to {udp}: t = {t:6.1f} / {scenario.duration_s:g} s")
                progress.flush()

        result = stream_live(log, udp, sysid=sysid, speed=speed, tlog_path=tlog, on_sample=show, stop=stop)
        if progress is not None:
            progress.write("\n")
    elif tlog is not None:
        result = write_tlog(log, tlog, sysid=sysid, stop=stop)
    else:
        result = StreamResult(0, float(log.t[-1]) if log.n else 0.0)
    wall = time.perf_counter() - started
    return FlightSummary(
        flight_s=result.flight_s, rate_hz=scenario.rate_hz, samples=log.n, packets=result.packets, wall_s=wall,
        realtime_factor=result.flight_s / wall if wall else 0.0,
        tlog=str(tlog) if tlog is not None else None,
        truth=str(truth_path(tlog)) if tlog is not None else None,
        tracking_rmse=log.tracking_rmse(), faults=[f.to_dict() for f in scenario.faults],
        interrupted=result.interrupted,
    )
