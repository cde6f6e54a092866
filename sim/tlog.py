"""Telemetry logs (.tlog) as ground stations write them: records of an 8-byte big-endian
microsecond UNIX timestamp followed by one raw MAVLink packet. pymavlink and mavlogdump read them."""

from __future__ import annotations

import json
import struct
from pathlib import Path
from types import TracebackType

from quadfdi.core.errors import OutputError, unwritable

from .run import FlightLog

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Appends timestamped packets to a .tlog; use as a context manager so the file is closed.
    A path that cannot be written is an OutputError (one line)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise OutputError(unwritable(self.path, exc)) from None
        self.packets = 0

    def write(self, unix_us: int, packet: bytes) -> None:
        """Record one packet received (or sent) at unix_us microseconds since the epoch; a full disk
        (or any other write error) is an OutputError naming the file."""
        try:
            self._file.write(_STAMP.pack(unix_us) + packet)
        except OSError as exc:
            raise OutputError(unwritable(self.path, exc)) from None
        self.packets += 1

    def close(self) -> None:
        """Flush and close the file (a failed last flush, e.g. a full disk, is an OutputError)."""
        try:
            self._file.close()
        except OSError as exc:
            raise OutputError(unwritable(self.path, exc)) from None

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def truth_path(tlog: str | Path) -> Path:
    """Where the ground truth of a simulated tlog goes: out.tlog -> out.truth.json."""
    tlog = Path(tlog)
    return tlog.with_name(tlog.stem + ".truth.json") if tlog.suffix == ".tlog" else \
        tlog.with_name(tlog.name + ".truth.json")


def write_truth(path: str | Path, log: FlightLog, sysid: int, flight_end_s: float | None = None) -> None:
    """The scenario and, per fault, sensor, kind, magnitude, onset and end in flight time (the end
    of the flight where the fault never ends); flight_end_s < duration when streaming was stopped."""
    scenario = log.scenario
    end_of_flight = scenario.duration_s if flight_end_s is None else flight_end_s
    faults = [
        {"sensor": f.sensor, "kind": f.kind.value, "magnitude": f.magnitude, "onset_s": f.onset_s,
         "end_s": min(f.end_s if f.end_s is not None else end_of_flight, end_of_flight),
         **({"period_s": f.period_s} if f.period_s is not None else {})}
        for f in scenario.faults if f.onset_s <= end_of_flight
    ]
    truth = {"sysid": sysid, "flight_end_s": end_of_flight, "scenario": scenario.to_dict(), "faults": faults}
    try:
        Path(path).write_text(json.dumps(truth, indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise OutputError(unwritable(path, exc)) from None
