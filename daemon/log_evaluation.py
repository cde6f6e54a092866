"""`quadfdi evaluate --logs DIR`: every tlog with a truth file replayed as `quadfdi replay` does it
(models.detector.resolve, then daemon.monitor.replay), and scored by models/log_evaluation.py.

One pass per log: the replay's messages are tapped for ArduPilot's own STATUSTEXT and EKF_STATUS_REPORT,
so the autopilot's reactions come from the same read of the tlog as ours.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

from quadfdi.models.decision import EventKind
from quadfdi.models.detector import Detector, resolve
from quadfdi.models.errors import DataError
from quadfdi.models.log_evaluation import (
    GRACE_S,
    NOISE_FLOORS,
    TRUTH_SUFFIX,
    Detection,
    FlightScore,
    FlightTruth,
    LogEvaluationReport,
    NoiseFloor,
    ardupilot_detection,
    score_flight,
)
from quadfdi.models.pipeline import OUT_OF_CALIBRATION

from .monitor import replay
from .sources import Message, open_source

#: The messages of ArduPilot's own fault reactions, kept while replaying.
AUTOPILOT_MESSAGES = ("STATUSTEXT", "EKF_STATUS_REPORT")
Say = Callable[[str], None]


def scorable_logs(folder: Path, note: Say) -> list[tuple[Path, Path]]:
    """(tlog, truth file) of every *.tlog under `folder` (recursively, sorted) that has `NAME.truth.json`
    beside it; the others are noted and skipped. DataError when the folder holds none."""
    if not folder.is_dir():
        raise DataError(f"{folder}: not a folder of logs")
    found = []
    for tlog in sorted(folder.rglob("*.tlog")):
        truth = tlog.with_name(tlog.stem + TRUTH_SUFFIX)
        if truth.is_file():
            found.append((tlog, truth))
        else:
            note(f"skipped {tlog}: no truth file {truth.name} beside it")
    if not found:
        raise DataError(f"{folder}: no tlog with a truth file (NAME.tlog beside NAME{TRUTH_SUFFIX}) to score")
    return found


def read_truth(path: Path) -> FlightTruth:
    """A truth file; DataError (one line, naming it) when it is unreadable or not one."""
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise DataError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not JSON ({exc})") from None
    return FlightTruth.from_dict(data, str(path))


def score_log(detector: Detector, tlog: Path, truth: FlightTruth, floors: Mapping[str, NoiseFloor],
              grace_s: float = GRACE_S, say: Say | None = None) -> FlightScore:
    """Replay one tlog through the detector as `quadfdi replay` does and score it against its truth; what was
    wrong with a damaged file that was read anyway goes to `say`."""
    source = open_source(tlog)
    kept: list[Message] = []

    def tapped() -> Iterator[Message]:  # the autopilot's own messages, kept from the replay's one read
        for item in source:
            if item.msg.get_type() in AUTOPILOT_MESSAGES:
                kept.append(item)
            yield item

    events: list[Any] = []
    summary = replay(detector.bundle, tapped(), on_event=events.append, aligner=detector.aligner())
    for note in getattr(source, "damage", ()) if say is not None else ():
        say(note.message)
    detections = [Detection(e.fault, truth.t_s(e.t)) for e in events if e.event is EventKind.FAULT_DETECTED]
    reasons = sorted({v["not_applicable"] for v in summary.vehicles.values()})
    for reason in [r for r in reasons if r is not None and r.startswith(OUT_OF_CALIBRATION)]:
        # the model applied: it stopped raising sensor faults for part of the flight (a long fault spreads
        # the residuals too); what it raised is scored
        if say is not None:
            say(f"{truth.name}: {reason} for most of the flight; scored on what was raised")
        reasons[reasons.index(reason)] = None
    not_applicable = ("no vehicle sent ATTITUDE" if not summary.vehicles
                      else "; ".join(reasons) if None not in reasons else None)
    ardupilot = None
    if truth.onset_s is not None:
        ardupilot = ardupilot_detection(((m.t_recv - truth.unix_s, m.msg) for m in kept), truth, grace_s)
    return score_flight(truth, detections, ardupilot, not_applicable, floors, grace_s)


def evaluate_logs(folder: Path, model: str | Path | None = None, profile: str | Path | None = None,
                  floors: Mapping[str, NoiseFloor] | None = None, progress: Say | None = None,
                  grace_s: float = GRACE_S) -> LogEvaluationReport:
    """Score the model (default: the committed one) on every tlog with a truth file under `folder`."""
    say = progress or (lambda _message: None)
    floors = {**NOISE_FLOORS, **(floors or {})}
    detector = resolve(model, profile)  # a bad model or profile is refused before any replay
    logs = scorable_logs(folder, say)
    truths = [read_truth(truth) for _tlog, truth in logs]  # every truth file checked before the first replay
    start = time.perf_counter()
    scores = []
    for i, ((tlog, _path), truth) in enumerate(zip(logs, truths, strict=True)):
        began = time.perf_counter()
        scores.append(score_log(detector, tlog, truth, floors, grace_s, say))
        score = scores[-1]
        ours = score.ours() if score.not_applicable is None else f"model does not apply: {score.not_applicable}"
        say(f"{truth.name} ({i + 1}/{len(logs)}) {time.perf_counter() - began:.1f} s: ours {ours}")
    return LogEvaluationReport(scores, detector.model, floors, grace_s, time.perf_counter() - start)
