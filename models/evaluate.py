"""`quadfdi evaluate`: fly a suite, run every flight through the SAME pipeline replay uses, score.

Each flight is simulated, encoded as the MAVLink stream the simulator sends (sim.telemetry),
decoded by pymavlink and fed message by message to models.pipeline.Pipeline, so the evaluation
measures what a user gets from `quadfdi replay` on that flight's tlog. Scoring against the truth:

- a fault flight is isolated when a `fault_detected` for the faulty sensor comes at or after the
  onset with no wrong-sensor detection between the onset and it; its delay is event t - onset;
- a detection on a fault-free flight, or before the onset, is a false alarm; false alarms per hour
  are counted over the fault-free flights;
- a `fault_cleared` for the faulty sensor while its fault is still in force is a false clear (the
  sensor announced OK while it is not).
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from quadfdi.core.names import SENSORS
from quadfdi.sim.faults import FaultKind
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import load_scenario
from quadfdi.sim.telemetry import flight_packets

from .dataset import HELDOUT_SEED, SHIFT_SEED, FlightSpec, heldout_suite, long_suite
from .decision import EventKind
from .detector import Detector, resolve
from .errors import DataError
from .pipeline import Pipeline
from .pool import flight_pool

#: Built-in suites: name -> the function that draws its flights. `heldout-fresh` is `heldout` drawn
#: again from seeds nobody looked at during development; `heldout-imu` adds gyro and accelerometer
#: noise (the example has none); `heldout-shift` draws every flight's noise per channel, IMU noise,
#: wind, airframe, gyro and accelerometer model and delays independently (sim.domain), on seeds of
#: its own that no choice was made on, and `shift-dev` draws the same on other seeds, for making those choices on;
#: `long` holds 30-minute flights at 10, 20 and 50 Hz whose
#: offset faults stay to the end.
SUITES: dict[str, Callable[[], list[FlightSpec]]] = {
    "heldout": functools.partial(heldout_suite, (FaultKind.ABRUPT,), 7, 10.0, seed=HELDOUT_SEED),
    "heldout-fresh": functools.partial(heldout_suite, (FaultKind.ABRUPT,), 7, 10.0, seed=HELDOUT_SEED + 500_000),
    "heldout-imu": functools.partial(heldout_suite, (FaultKind.ABRUPT,), 7, 10.0, seed=HELDOUT_SEED + 700_000,
                                     imu_noise=True),
    "heldout-shift": functools.partial(heldout_suite, (FaultKind.ABRUPT,), 7, 10.0, seed=SHIFT_SEED, randomise=True),
    "shift-dev": functools.partial(heldout_suite, (FaultKind.ABRUPT,), 7, 10.0, seed=SHIFT_SEED + 500_000,
                                   randomise=True),
    "heldout-kinds": functools.partial(heldout_suite, (FaultKind.DRIFT, FaultKind.STUCK, FaultKind.NOISE,
                                                       FaultKind.SCALE), 2, 0.0, seed=HELDOUT_SEED),
    "long": long_suite,
    "quick": functools.partial(heldout_suite, (FaultKind.ABRUPT,), 1, 0.5, seed=HELDOUT_SEED),
}
Progress = Callable[[str], None]


@dataclass(frozen=True)
class FlightResult:
    """The score of one flight."""

    sensor: str | None
    kind: str | None
    size: float
    onset_s: float
    duration_s: float
    isolated: bool
    delay_s: float | None
    wrong_sensor_alarms: int
    false_alarms: int
    false_clears: int = 0
    alarm_sensors: tuple[str, ...] = ()  # the sensor each false alarm named (fault-free flight; before onset)


def suite_specs(suite: str) -> list[FlightSpec]:
    """A built-in suite by name, or every scenario file (*.json) of a directory."""
    if suite in SUITES:
        return SUITES[suite]()
    folder = Path(suite)
    if not folder.is_dir():
        raise DataError(f"suite {suite!r}: not a built-in suite ({', '.join(SUITES)}) nor a directory")
    files = sorted(folder.glob("*.json"))
    if not files:
        raise DataError(f"suite {suite!r}: the directory holds no scenario files (*.json)")
    specs = []
    for path in files:
        scenario = load_scenario(path)
        faults = [f for f in scenario.faults if f.sensor in SENSORS]
        first = min(faults, key=lambda f: f.onset_s) if faults else None
        specs.append(FlightSpec(scenario, first.sensor if first else None, first.kind if first else None,
                                first.magnitude if first else 0.0, first.onset_s if first else 0.0))
    return specs


def run_flight(detector: Detector, spec: FlightSpec) -> FlightResult:
    """Fly one spec through the MAVLink stream and the detector's pipeline, and score it."""
    log = simulate(spec.scenario)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    pipeline = Pipeline(detector.bundle, detector.aligner())
    events = []
    for packet in flight_packets(log):
        for msg in parser.parse_buffer(packet.data) or ():
            events.extend(pipeline.feed(msg).events)
    detections = [e for e in events if e.event is EventKind.FAULT_DETECTED]
    if spec.sensor is None:
        return FlightResult(None, None, 0.0, 0.0, spec.scenario.duration_s, False, None, 0, len(detections),
                            alarm_sensors=tuple(e.fault for e in detections))
    fault = next(f for f in spec.scenario.faults if f.sensor == spec.sensor)
    end = spec.scenario.duration_s if fault.end_s is None else fault.end_s
    false_clears = sum(e.event is EventKind.FAULT_CLEARED and e.fault == spec.sensor and spec.onset_s <= e.t < end
                       for e in events)
    before = [e for e in detections if e.t < spec.onset_s]
    after = [e for e in detections if e.t >= spec.onset_s]
    isolated, delay = False, None
    if after and after[0].fault == spec.sensor:
        isolated, delay = True, after[0].t - spec.onset_s
    wrong = sum(e.fault != spec.sensor for e in after)
    return FlightResult(spec.sensor, str(spec.kind), spec.size, spec.onset_s, spec.scenario.duration_s,
                        isolated, delay, wrong, len(before), false_clears, tuple(e.fault for e in before))


_DETECTOR: Detector | None = None


def _init(folder: str | None) -> None:
    global _DETECTOR
    _DETECTOR = resolve(folder)


def _run(spec: FlightSpec) -> FlightResult:
    assert _DETECTOR is not None
    return run_flight(_DETECTOR, spec)


@dataclass
class EvaluationReport:
    """All flights' results and the summary figures the issue asks for."""

    results: list[FlightResult]
    seconds: float
    summary: dict = field(init=False)

    def __post_init__(self) -> None:
        faulty = [r for r in self.results if r.sensor is not None]
        free = [r for r in self.results if r.sensor is None]
        hours = sum(r.duration_s for r in free) / 3600.0
        delays = np.array([r.delay_s for r in faulty if r.delay_s is not None])

        def rate(rows: list[FlightResult]) -> float | None:
            return round(sum(r.isolated for r in rows) / len(rows), 4) if rows else None

        sizes = sorted({abs(r.size) for r in faulty})
        self.summary = {
            "flights": len(self.results),
            "isolation_rate": rate(faulty),
            "isolation_rate_by_size": {f"{s:g}": rate([r for r in faulty if abs(r.size) == s]) for s in sizes},
            "delay_s": {"median": round(float(np.median(delays)), 3) if delays.size else None,
                        "p90": round(float(np.percentile(delays, 90)), 3) if delays.size else None},
            "false_alarms_per_hour": round(sum(r.false_alarms for r in free) / hours, 3) if hours else None,
            "false_alarms_by_sensor": {c: n for c in SENSORS
                                       if (n := sum(r.alarm_sensors.count(c) for r in free))},
            "fault_free_hours": round(hours, 2),
            "fault_flights": len(faulty),
            "isolation_rate_by_sensor": {s: rate([r for r in faulty if r.sensor == s]) for s in SENSORS
                                         if any(r.sensor == s for r in faulty)},
            "isolation_rate_by_kind": {k: rate([r for r in faulty if r.kind == k])
                                       for k in sorted({r.kind for r in faulty if r.kind})},
            "isolation_rate_by_sensor_and_size": {
                f"{s}@{z:g}": rate([r for r in faulty if r.sensor == s and abs(r.size) == z])
                for s in SENSORS for z in sizes if any(r.sensor == s and abs(r.size) == z for r in faulty)},
            "wrong_sensor_alarms": sum(r.wrong_sensor_alarms for r in faulty),
            "alarms_before_onset": sum(r.false_alarms for r in faulty),
            "false_clears": sum(r.false_clears for r in faulty),
            "seconds": round(self.seconds, 1),
        }

    def to_json(self) -> str:
        """The summary as one JSON object."""
        return json.dumps(self.summary)

    def table(self) -> str:
        """The summary as a plain-text table."""
        s = self.summary
        lines = [f"flights {s['flights']} ({s['fault_flights']} with a fault, {s['fault_free_hours']} h fault-free)",
                 f"isolation rate       {_pct(s['isolation_rate'])}"]
        for key, title in (("isolation_rate_by_size", "  |size| "), ("isolation_rate_by_sensor", "  sensor "),
                           ("isolation_rate_by_kind", "  kind   ")):
            lines += [f"{title}{k:<10} {_pct(v)}" for k, v in s[key].items()]
        delay = s["delay_s"]
        lines += ["delay median / p90   " + ("no detections" if delay["median"] is None
                                             else f"{delay['median']} / {delay['p90']} s"),
                  "false alarms / hour  " + ("no fault-free flights" if s["false_alarms_per_hour"] is None else
                                             f"{s['false_alarms_per_hour']}" + _named(s["false_alarms_by_sensor"])),
                  f"wrong-sensor alarms  {s['wrong_sensor_alarms']}, alarms before onset {s['alarms_before_onset']}",
                  f"false clears         {s['false_clears']} (a faulty sensor announced OK while its fault lasts)",
                  f"wall time            {s['seconds']} s"]
        return "\n".join(lines)


def _named(by_sensor: dict[str, int]) -> str:
    """` (z 2, roll 1)`: which sensors the false alarms named; empty without any."""
    return " (" + ", ".join(f"{c} {n}" for c, n in by_sensor.items()) + ")" if by_sensor else ""


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"


def evaluate(suite: str, model: str | None = None, progress: Progress | None = None,
             workers: int = 0) -> EvaluationReport:
    """Run a suite through the pipeline with the model directory (default model when None)."""
    resolve(model)  # refuse a bad model before flying anything
    specs = suite_specs(suite)
    start = time.perf_counter()
    results = []
    with flight_pool(workers, _init, (model,)) as pool:
        for i, result in enumerate(pool.imap(_run, specs, chunksize=2)):
            results.append(result)
            if progress and ((i + 1) % 20 == 0 or i + 1 == len(specs)):
                progress(f"evaluated {i + 1}/{len(specs)} flights")
    return EvaluationReport(results, time.perf_counter() - start)
