"""Send a flight's telemetry: into a .tlog as fast as the CPU goes, or live over any pymavlink
connection (e.g. udpout:127.0.0.1:14550) paced by the wall clock, optionally recording a tlog."""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TextIO

from pymavlink import mavutil

from .errors import QuadfdiError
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


def write_tlog(log: FlightLog, path: str | Path, sysid: int = 1, start_unix_s: float | None = None) -> StreamResult:
    """Write the whole flight to `path` (timestamps start_unix_s + flight time) and its truth file."""
    start_us = int((time.time() if start_unix_s is None else start_unix_s) * 1e6)
    with TlogWriter(path) as tlog:
        for pkt in flight_packets(log, sysid):
            tlog.write(start_us + int(round(pkt.t * 1e6)), pkt.data)
    write_truth(truth_path(path), log, sysid)
    return StreamResult(tlog.packets, float(log.t[-1]) if log.n else 0.0)


def stream_live(
    log: FlightLog,
    url: str,
    sysid: int = 1,
    speed: float = 1.0,
    tlog_path: str | Path | None = None,
    on_sample: Callable[[float], None] | None = None,
) -> StreamResult:
    """Send each sample's packets when the wall clock reaches its flight time / speed.

    Ctrl-C stops cleanly: the tlog and its truth file then hold exactly what was sent.
    """
    try:
        conn = mavutil.mavlink_connection(url, source_system=sysid)
    except Exception as exc:  # pymavlink raises many kinds for a bad connection string
        raise StreamError(f"cannot open {url!r}: {exc}") from None
    tlog = TlogWriter(tlog_path) if tlog_path is not None else None
    sent, flight_s, interrupted = 0, 0.0, False
    wall0 = time.monotonic()
    unix0 = time.time()
    try:
        for t, group in itertools.groupby(flight_packets(log, sysid), key=lambda p: p.t):
            delay = wall0 + t / speed - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            now_us = int((unix0 + (time.monotonic() - wall0)) * 1e6)
            for pkt in group:
                try:
                    conn.write(pkt.data)
                except OSError as exc:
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
) -> FlightSummary:
    """Simulate, then write a tlog and/or stream live; returns a summary of what happened.

    With `progress` (a terminal), a live stream shows its flight time once per second.
    """
    started = time.perf_counter()
    log = simulate(scenario)
    if udp is not None:
        last = [-1]

        def show(t: float) -> None:
            if progress is not None and int(t) != last[0]:
                last[0] = int(t)
                progress.write(f"\rstreaming to {udp}: t = {t:6.1f} / {scenario.duration_s:g} s")
                progress.flush()

        result = stream_live(log, udp, sysid=sysid, speed=speed, tlog_path=tlog, on_sample=show)
        if progress is not None:
            progress.write("\n")
    elif tlog is not None:
        result = write_tlog(log, tlog, sysid=sysid)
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
