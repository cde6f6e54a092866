"""Scoring a model on recorded fault flights with truth files (`quadfdi evaluate --logs DIR`).

A truth file (`NAME.truth.json` beside `NAME.tlog`, schema `quadfdi-sitl-truth/1`, see
../shared/sitl-logs/README.md) says what was injected and when, on its clock `t_s` = seconds since the
first packet of the tlog. This module is the pure part: the truth read into a FlightTruth, the detections
and ArduPilot's own reactions (read from the tlog by the caller) scored into a FlightScore, and the
figures of the simulator suites (models/evaluate.py) over all flights. The replay itself is the daemon's
(daemon/log_evaluation.py), so that this package never imports the daemon.

Scoring, per flight:

- a fault flight of class z/roll/pitch/yaw is isolated when the first detection in its fault window
  (onset to end + GRACE_S, or to the end of the log) names its class; its delay is that time - onset; a
  detection of another class in the window is a wrong-class alarm;
- a detection before the onset is a false alarm; the fault-free time is the airborne time (takeoff to
  touchdown) of the healthy flights and takeoff to onset of the fault flights (the model does not apply
  on the ground, so an alarm can only come in the air); a detection after a fault flight's window is not
  scored;
- an "other" flight (GPS glitch, motor loss, gust) counts as claimed a sensor fault when a detection
  comes in its fault window;
- the headline isolation rate is also given over the flights whose measured error is above the class's
  noise floor (NOISE_FLOORS, default the truth files' visibility thresholds);
- beside the delay from onset, the delay from the moment the error first reached the floor (the truth's
  `first_exceeds_s` at the largest of its thresholds not above the floor, so never later than the floor):
  a gyro bias of 0.7 deg/s takes 1.5 s to put 1 deg into the estimate, which no detector can see sooner.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from quadfdi.core.names import SENSORS

from .errors import DataError

TRUTH_SCHEMA = "quadfdi-sitl-truth/1"
#: A truth file's name beside its tlog NAME.tlog.
TRUTH_SUFFIX = ".truth.json"
#: A detection up to this long after a fault was cleared still belongs to it (s).
GRACE_S = 10.0
#: STATUSTEXT severities that announce a problem: MAV_SEVERITY_WARNING (4) or worse (lower).
ANNOUNCING_SEVERITY = 4
#: An EKF_STATUS_REPORT test ratio at or above this counts as ArduPilot seeing the fault (ArduPilot's
#: GCS shows the EKF orange at 0.5).
VARIANCE_LIMIT = 0.5
#: The EKF_STATUS_REPORT test ratios read (field name without `_variance`).
VARIANCES = ("velocity", "pos_horiz", "pos_vert", "compass", "terrain_alt")
#: EKF_STATUS_REPORT.flags bits (ardupilotmega EKF_STATUS_FLAGS), named as in the truth files.
EKF_FLAGS = {1: "ATTITUDE", 2: "VELOCITY_HORIZ", 4: "VELOCITY_VERT", 8: "POS_HORIZ_REL", 16: "POS_HORIZ_ABS",
             32: "POS_VERT_ABS", 64: "POS_VERT_AGL", 128: "CONST_POS_MODE", 256: "PRED_POS_HORIZ_REL",
             512: "PRED_POS_HORIZ_ABS", 1024: "UNINITIALIZED", 32768: "GPS_GLITCHING"}


@dataclass(frozen=True)
class NoiseFloor:
    """A flight of a class counts toward the headline rate when its truth's measured error `signal`
    (max |error - median before onset| after onset) is above `floor`."""

    signal: str
    floor: float

    def text(self) -> str:
        """`alt_err_m > 0.5`."""
        return f"{self.signal} > {self.floor:g}"


#: Default floors: the truth files' `effect` thresholds of "visible in the estimate" (EKF altitude 0.5 m,
#: roll/pitch 1 deg, heading 3 deg; 3-6x the healthy p95). The raw baro (baro1_alt_err_m, 0.5 m) or
#: compass (compass_heading_err_deg, 5 deg) can be chosen instead (`--floor z=baro1_alt_err_m:0.5`).
NOISE_FLOORS: dict[str, NoiseFloor] = {"z": NoiseFloor("alt_err_m", 0.5), "roll": NoiseFloor("roll_err_deg", 1.0),
                                       "pitch": NoiseFloor("pitch_err_deg", 1.0),
                                       "yaw": NoiseFloor("yaw_err_deg", 3.0)}


def parse_floor(text: str) -> tuple[str, NoiseFloor]:
    """`CLASS=SIGNAL:VALUE` (e.g. `z=baro1_alt_err_m:0.5`) as (class, floor); DataError when malformed."""
    cls, _, rest = text.partition("=")
    signal, _, value = rest.rpartition(":")
    try:
        floor = float(value)
    except ValueError:
        floor = math.nan
    if cls not in SENSORS or not signal or not math.isfinite(floor):
        raise DataError(f"noise floor {text!r}: expected CLASS=SIGNAL:VALUE with CLASS one of "
                        f"{', '.join(SENSORS)}, e.g. z=baro1_alt_err_m:0.5")
    return cls, NoiseFloor(signal, floor)


@dataclass(frozen=True)
class FlightTruth:
    """What a truth file says about one flight, on its clock t_s (s since the tlog's first packet)."""

    name: str
    cls: str | None  # z/roll/pitch/yaw/other; None: a healthy flight
    kind: str | None  # abrupt/drift/stuck/noise
    mapping: str | None
    size: str
    onset_s: float | None
    end_s: float | None  # the fault cleared; None: active to the end of the log
    takeoff_s: float
    touchdown_s: float
    log_s: float
    boot_s: float  # the autopilot boot time of the tlog's first packet (s)
    unix_s: float  # the tlog timestamp of its first packet (s since 1970)
    measured: dict[str, float] = field(default_factory=dict)  # signal -> max |error - baseline| after onset
    visible: bool | None = None  # visible in the estimate (None: no such judgement, e.g. "other")
    # signal -> {threshold: s after onset the error first exceeded it (None: never)}
    first_exceeds: dict[str, dict[float, float | None]] = field(default_factory=dict)

    def reached_s(self, floor: NoiseFloor) -> float | None:
        """When (s after onset) the floor's signal first exceeded the largest recorded threshold at or under the
        floor; None without one."""
        marks = {t: v for t, v in self.first_exceeds.get(floor.signal, {}).items() if t <= floor.floor}
        return None if not marks else marks[max(marks)]

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "truth file") -> FlightTruth:
        """Read a `quadfdi-sitl-truth/1` document; DataError naming `where` and the key when it is not one."""
        if not isinstance(data, Mapping) or data.get("schema") != TRUTH_SCHEMA:
            found = data.get("schema") if isinstance(data, Mapping) else type(data).__name__
            raise DataError(f"{where}: not a truth file of schema {TRUTH_SCHEMA} (schema {found!r})")
        try:
            info, flight, fault = data["tlog_info"], data["flight"], data["fault"]
            boot_s = info["first_packet_boot_us"] * 1e-6
            log_s = float(info["duration_s"])
            touchdown = flight.get("touchdown_ms")
            touchdown = log_s if touchdown is None else touchdown * 1e-3 - boot_s
            truth = cls(str(data["name"]), None, None, None, "-", None, None, flight["takeoff_ms"] * 1e-3 - boot_s,
                        touchdown, log_s, boot_s, info["first_packet_unix_us"] * 1e-6)
            if fault is None:
                return truth
            effect = fault.get("effect") or {}
            end = fault.get("end")
            return replace(truth, cls=str(fault["class"]), kind=fault.get("kind"), mapping=str(fault["mapping"]),
                           size=_size_text(fault["size"]), onset_s=float(fault["onset"]["t_s"]),
                           end_s=None if end is None else float(end["t_s"]),
                           measured={k: float(v["max_abs_minus_baseline"])
                                     for k, v in (fault.get("measured_error") or {}).items()},
                           visible=effect.get("visible_in_estimate"),
                           first_exceeds={k: {float(t): None if s is None else float(s)
                                              for t, s in (v.get("first_exceeds_s") or {}).items()}
                                          for k, v in (fault.get("measured_error") or {}).items()})
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(f"{where}: truth file lacks or has a bad {exc}") from None

    def t_s(self, boot_t: float) -> float:
        """An autopilot boot time (s; an event's `t`, from time_boot_ms) on the truth's clock."""
        return boot_t - self.boot_s

    def window_end(self, grace_s: float = GRACE_S) -> float:
        """Where the fault window ends: the clearing + grace, or the end of the log."""
        return self.log_s if self.end_s is None else min(self.end_s + grace_s, self.log_s)


def _size_text(size: Mapping[str, Any]) -> str:
    """`-0.095 rad`, `139.1 mGauss` (the unit up to its explanation in brackets)."""
    unit = str(size.get("unit", "")).split(" (")[0]
    return f"{size['value']:g} {unit}".strip()


@dataclass(frozen=True)
class Detection:
    """A fault_detected event on the truth's clock."""

    sensor: str
    t_s: float


@dataclass(frozen=True)
class ArduPilotDetection:
    """ArduPilot's own reactions after a fault's onset, as delays (s after onset), read from its tlog."""

    statustext: tuple[float, str] | None  # first STATUSTEXT WARNING or worse: (delay, text)
    variances: dict[str, float]  # EKF test ratio name -> delay of its first value >= VARIANCE_LIMIT
    flags: tuple[float, str] | None  # first EKF flags change: (delay, "+GPS_GLITCHING -POS_HORIZ_REL")
    announced: bool  # a STATUSTEXT WARNING or worse while airborne in the fault window

    @property
    def variance(self) -> tuple[float, str] | None:
        """The first EKF test ratio at or above the limit: (delay, name)."""
        return min(((d, k) for k, d in self.variances.items()), default=None)

    def text(self) -> str:
        """One cell: `"EKF3 lane switch 1" +0.0 s; pos_horiz ratio +0.2 s; flags +GPS_GLITCHING +1.3 s`, or
        `nothing`."""
        parts = []
        if self.statustext is not None:
            parts.append(f'"{self.statustext[1]}" +{self.statustext[0]:.1f} s')
        if self.variance is not None:
            parts.append(f"{self.variance[1]} ratio +{self.variance[0]:.1f} s")
        if self.flags is not None:
            parts.append(f"flags {self.flags[1]} +{self.flags[0]:.1f} s")
        if not parts:
            return "nothing"
        return "; ".join(parts) + ("" if self.announced else " (not announced while flying)")


def ardupilot_detection(messages: Iterable[tuple[float, Any]], truth: FlightTruth,
                        grace_s: float = GRACE_S) -> ArduPilotDetection:
    """ArduPilot's reactions to a fault flight's fault from its STATUSTEXT and EKF_STATUS_REPORT messages,
    given as (t_s, message) in log order (t_s on the truth's clock; other messages are ignored)."""
    onset = truth.onset_s if truth.onset_s is not None else math.inf
    airborne_end = min(truth.window_end(grace_s), truth.touchdown_s)
    statustext, flags, previous = None, None, None
    variances: dict[str, float] = {}
    announced = False
    for t, msg in messages:
        kind = msg.get_type()
        if kind == "STATUSTEXT" and msg.severity <= ANNOUNCING_SEVERITY and t >= onset:
            text = msg.text.rstrip("\x00") if isinstance(msg.text, str) else str(msg.text)
            statustext = statustext or (t - onset, text)
            announced = announced or max(onset, truth.takeoff_s) <= t <= airborne_end
        elif kind == "EKF_STATUS_REPORT":
            if t >= onset:
                for name in VARIANCES:
                    if name not in variances and getattr(msg, f"{name}_variance", 0.0) >= VARIANCE_LIMIT:
                        variances[name] = t - onset
                if flags is None and previous is not None and msg.flags != previous:
                    flags = (t - onset, _flag_change(previous, msg.flags))
            previous = msg.flags
    return ArduPilotDetection(statustext, variances, flags, announced)


def _flag_change(before: int, after: int) -> str:
    """`+GPS_GLITCHING -POS_HORIZ_REL/POS_HORIZ_ABS`: the EKF flags set and cleared."""
    def names(bits: int) -> str:
        return "/".join(name for bit, name in EKF_FLAGS.items() if bits & bit)
    parts = [f"+{names(after & ~before)}" if after & ~before else "", f"-{names(before & ~after)}" if before & ~after
             else ""]
    return " ".join(p for p in parts if p)


@dataclass(frozen=True)
class FlightScore:
    """The score of one recorded flight (times in s on the truth's clock)."""

    name: str
    cls: str | None
    kind: str | None
    mapping: str | None
    size: str
    onset_s: float | None
    visible: bool | None
    measured: float | None  # the class's noise-floor signal (None: not a z/roll/pitch/yaw flight, or not measured)
    above_floor: bool | None
    first: Detection | None  # the first detection in the fault window
    isolated: bool
    delay_s: float | None
    wrong_class: int  # detections of another class in the fault window
    false_alarms: int  # detections in the fault-free time (healthy flight; before onset)
    fault_free_s: float
    claimed: bool  # any detection in the fault window
    not_applicable: str | None  # why the model does not apply to the flight (then it is not scored)
    ardupilot: ArduPilotDetection | None
    reached_s: float | None = None  # s after onset its error first reached the floor (FlightTruth.reached_s)

    @property
    def after_floor_s(self) -> float | None:
        """The delay from the moment the error reached the floor (negative: found before it did)."""
        return None if self.delay_s is None or self.reached_s is None else self.delay_s - self.reached_s

    @property
    def sensor_fault(self) -> bool:
        """A fault of one of the four classes the model isolates."""
        return self.cls in SENSORS

    def ours(self) -> str:
        """One cell: `roll +1.2 s`, `z +3.0 s (wrong)`, `-`, a healthy flight's alarm count, or `n/a`."""
        if self.not_applicable is not None:
            return "n/a (model does not apply)"
        if self.cls is None:
            return f"{self.false_alarms} false alarm{'s' * (self.false_alarms != 1)}" if self.false_alarms else "-"
        found = "-" if self.first is None else (f"{self.first.sensor} +{self.first.t_s - self.onset_s:.1f} s"
                                                + ("" if self.isolated or self.cls == "other" else " (wrong)"))
        return found + (f"; {self.false_alarms} before onset" if self.false_alarms else "")

    def to_dict(self) -> dict[str, Any]:
        """The row as JSON-able data."""
        row = asdict(self)
        row["ardupilot"] = None if self.ardupilot is None else {**asdict(self.ardupilot),
                                                                "text": self.ardupilot.text()}
        return row


def score_flight(truth: FlightTruth, detections: Sequence[Detection], ardupilot: ArduPilotDetection | None = None,
                 not_applicable: str | None = None, floors: Mapping[str, NoiseFloor] | None = None,
                 grace_s: float = GRACE_S) -> FlightScore:
    """Score one flight's detections (in time order, on the truth's clock) against its truth."""
    floors = NOISE_FLOORS if floors is None else floors
    floor = floors.get(truth.cls or "")
    measured = None if floor is None else truth.measured.get(floor.signal)
    above = None if measured is None else measured > floor.floor
    if truth.onset_s is None:
        return FlightScore(truth.name, None, None, None, truth.size, None, None, None, None, None, False, None, 0,
                           len(detections), truth.touchdown_s - truth.takeoff_s, False, not_applicable, None)
    onset, end = truth.onset_s, truth.window_end(grace_s)
    window = [d for d in detections if onset <= d.t_s < end]
    first = window[0] if window else None
    isolated = first is not None and first.sensor == truth.cls
    return FlightScore(truth.name, truth.cls, truth.kind, truth.mapping, truth.size, onset, truth.visible, measured,
                       above, first,
                       isolated, first.t_s - onset if isolated else None,
                       sum(d.sensor != truth.cls for d in window) if truth.cls in SENSORS else 0,
                       sum(d.t_s < onset for d in detections), max(0.0, onset - truth.takeoff_s), bool(window),
                       not_applicable, ardupilot, None if floor is None else truth.reached_s(floor))


def _rate(rows: Sequence[FlightScore]) -> float | None:
    return round(sum(r.isolated for r in rows) / len(rows), 4) if rows else None


def _delays(rows: Sequence[FlightScore]) -> dict[str, Any]:
    delays = np.array([r.delay_s for r in rows if r.delay_s is not None])
    after = np.array([r.after_floor_s for r in rows if r.after_floor_s is not None])
    return {"median": round(float(np.median(delays)), 3) if delays.size else None,
            "max": round(float(delays.max()), 3) if delays.size else None,
            "after_floor": {"median": round(float(np.median(after)), 3) if after.size else None,
                            "flights": int(after.size)}}


def _isolation(rows: Sequence[FlightScore]) -> dict[str, Any]:
    """Isolation of a group of sensor-fault flights: over all of them, and over those above the floor."""
    above = [r for r in rows if r.above_floor]
    return {"flights": len(rows), "isolated": sum(r.isolated for r in rows), "rate": _rate(rows),
            "delay_s": _delays(rows), "above_floor": {"flights": len(above), "isolated": sum(r.isolated for r in above),
                                                      "rate": _rate(above), "delay_s": _delays(above)}}


def _per_hour(alarms: int, seconds: float) -> dict[str, Any]:
    hours = seconds / 3600.0
    return {"alarms": alarms, "hours": round(hours, 3), "per_hour": round(alarms / hours, 3) if hours else None}


#: What the fault-free time of the false-alarm rate is (said in the report).
FAULT_FREE_TIME = "airborne time: takeoff to touchdown of the healthy flights, takeoff to onset of the fault flights"


@dataclass
class LogEvaluationReport:
    """Every recorded flight's score and the summary figures (those of models/evaluate.py's suites)."""

    flights: list[FlightScore]
    model: str
    floors: dict[str, NoiseFloor] = field(default_factory=lambda: dict(NOISE_FLOORS))
    grace_s: float = GRACE_S
    seconds: float = 0.0
    summary: dict = field(init=False)

    def __post_init__(self) -> None:
        scored = [r for r in self.flights if r.not_applicable is None]
        faulty = [r for r in scored if r.sensor_fault]
        healthy = [r for r in scored if r.cls is None]
        pre = [r for r in scored if r.cls is not None]
        other = [r for r in scored if r.cls == "other"]
        announced = [r for r in self.flights if r.cls is not None and r.ardupilot is not None]

        def share(rows: Sequence[FlightScore], test: Any) -> float | None:
            return round(sum(map(test, rows)) / len(rows), 4) if rows else None

        self.summary = {
            "model": self.model,
            "flights": len(self.flights), "scored": len(scored),
            "not_applicable": {r.name: r.not_applicable for r in self.flights if r.not_applicable is not None},
            "noise_floor": {k: asdict(v) for k, v in self.floors.items()},
            "grace_s": self.grace_s,
            "isolation": _isolation(faulty),
            "isolation_by_class": {c: _isolation([r for r in faulty if r.cls == c]) for c in SENSORS
                                   if any(r.cls == c for r in faulty)},
            "isolation_by_mapping": {f"{c}/{m}": _isolation([r for r in faulty if (r.cls, r.mapping) == (c, m)])
                                     for c, m in sorted({(r.cls, r.mapping) for r in faulty},
                                                        key=lambda cm: (SENSORS.index(cm[0]), cm[1]))},
            "isolation_by_kind": {k: _isolation([r for r in faulty if r.kind == k])
                                  for k in sorted({r.kind for r in faulty if r.kind})},
            "wrong_class_alarms": sum(r.wrong_class for r in faulty),
            "false_alarms": {"healthy": _per_hour(sum(r.false_alarms for r in healthy),
                                                  sum(r.fault_free_s for r in healthy)),
                             "before_onset": _per_hour(sum(r.false_alarms for r in pre),
                                                       sum(r.fault_free_s for r in pre)),
                             "total": _per_hour(sum(r.false_alarms for r in healthy + pre),
                                                sum(r.fault_free_s for r in healthy + pre)),
                             "time": FAULT_FREE_TIME},
            "other": {"flights": len(other), "claimed_after_onset": share(other, lambda r: r.claimed),
                      "claimed_before_onset": share(other, lambda r: r.false_alarms > 0)},
            "ardupilot": {"fault_flights": len(announced), "announced": sum(r.ardupilot.announced for r in announced),
                          "announced_sensor_faults": sum(r.ardupilot.announced for r in announced if r.sensor_fault),
                          "sensor_fault_flights": sum(r.sensor_fault for r in announced),
                          "announced_flights": {r.name: round(r.ardupilot.statustext[0], 3) for r in announced
                                                if r.ardupilot.announced}},
            "seconds": round(self.seconds, 1),
        }

    def to_json(self) -> str:
        """The summary and every flight's row as one JSON object."""
        return json.dumps({**self.summary, "rows": [r.to_dict() for r in self.flights]})

    def table(self) -> str:
        """The summary and one row per flight as plain text."""
        s = self.summary
        lines = [f"model {s['model']}: {s['flights']} flight{'s' * (s['flights'] != 1)}, {s['scored']} scored"
                 + (" (the model applies to none of them)" if s["flights"] and not s["scored"] else "")]
        lines += [f"model does not apply to flight {name}: {reason}" for name, reason in s["not_applicable"].items()]
        floors = ", ".join(f"{c} {f.text()}" for c, f in self.floors.items())
        lines.append(f"noise floor: {floors}")
        lines.append(f"{'isolation':<22} {'all':>16}  {'above floor':>16}  delay median / max (above floor); "
                     "median after the error reached the floor")
        groups = [("z/roll/pitch/yaw", s["isolation"]), *s["isolation_by_class"].items(),
                  *(("  " + k, v) for k, v in s["isolation_by_mapping"].items()),
                  *((f"  kind {k}", v) for k, v in s["isolation_by_kind"].items())]
        lines += [f"{name:<22} {_count(g):>16}  {_count(g['above_floor']):>16}  {_delay(g['above_floor'])}"
                  for name, g in groups]
        fa = s["false_alarms"]
        lines += [f"false alarms / hour    healthy {_fa(fa['healthy'])}, before onset {_fa(fa['before_onset'])}, "
                  f"together {_fa(fa['total'])}",
                  f"  fault-free time: {fa['time']}",
                  f"wrong-class alarms     {s['wrong_class_alarms']}"]
        o = s["other"]
        lines.append(f"'other' flights        {o['flights']}: a sensor fault claimed after onset on "
                     f"{_pct(o['claimed_after_onset'])}, before onset on {_pct(o['claimed_before_onset'])}")
        a = s["ardupilot"]
        lines.append(f"ArduPilot announced    {a['announced']} of {a['fault_flights']} fault flights while flying "
                     f"({a['announced_sensor_faults']} of {a['sensor_fault_flights']} z/roll/pitch/yaw; STATUSTEXT "
                     "WARNING or worse)")
        lines.append("")
        rows = self._rows()
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines += ["  ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)).rstrip() for r in rows]
        lines.append(f"wall time {s['seconds']} s")
        return "\n".join(lines)

    def markdown(self) -> str:
        """The per-flight table as Markdown (for docs/RESULTS.md), with the model and floor it was scored with."""
        floors = ", ".join(f"{c} `{f.text()}`" for c, f in self.floors.items())
        rows = self._rows()
        out = [f"Model `{self.model}`; noise floor {floors}; "
               "ArduPilot = first STATUSTEXT WARNING or worse, EKF test ratio >= 0.5, EKF flags change after onset.",
               "", "| " + " | ".join(rows[0]) + " |", "|" + " --- |" * len(rows[0])]
        out += ["| " + " | ".join(cell.replace("|", "\\|") for cell in r) + " |" for r in rows[1:]]
        return "\n".join(out) + "\n"

    def _rows(self) -> list[list[str]]:
        head = ["flight", "class", "mapping", "size", "onset s", "error (floor)", "floor reached", "ours", "ArduPilot",
                "visible in estimate"]
        rows = [head]
        for r in self.flights:
            floor = self.floors.get(r.cls or "")
            error = "-" if r.measured is None else f"{r.measured:.2f}" + (" (below)" if not r.above_floor else "")
            reached = "-" if r.reached_s is None or not r.above_floor else f"+{r.reached_s:.1f} s"
            rows.append([r.name, r.cls or "healthy", r.mapping or "-", r.size,
                         "-" if r.onset_s is None else f"{r.onset_s:.1f}", error if floor else "-", reached, r.ours(),
                         "-" if r.ardupilot is None else r.ardupilot.text(),
                         "-" if r.visible is None else ("yes" if r.visible else "no")])
        return rows


def _count(group: Mapping[str, Any]) -> str:
    return "-" if group["rate"] is None else f"{group['isolated']}/{group['flights']} {_pct(group['rate'])}"


def _delay(group: Mapping[str, Any]) -> str:
    d = group["delay_s"]
    after = d["after_floor"]["median"]
    return "-" if d["median"] is None else f"{d['median']:.2f} / {d['max']:.2f} s" + (
        "" if after is None else f"; {after:.2f} s")


def _fa(figure: Mapping[str, Any]) -> str:
    if figure["per_hour"] is None:
        return "-"
    return f"{figure['per_hour']:g} ({figure['alarms']} in {figure['hours']:g} h)"


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"
