"""Is the vehicle still the one the model was calibrated on? The live residual spread against training.

Per output, one kinematic residual (CALIBRATION_FEATURES) measures how well the vehicle's sensors agree with
each other when healthy. A model records the largest median |value| over any WINDOW_S of its healthy
training flights (the flight regime that spread them most); live, the median over the last WINDOW_S of
classified ticks is compared with it. Once any output's ratio reaches OUT_RATIO the
vehicle is out of calibration: the model says so ("out of calibration: roll residual spread 3.2x training")
and raises no sensor fault, since a vehicle noisier than its training would otherwise be called faulty on
every channel it is noisier on; below BACK_RATIO on every output it is back. A median over half a minute is
moved by a fault only after it has lasted about half that long, seconds after the fault itself was raised.
The watch forgets nothing at a restart (a landing, a gap): a vehicle is noisy in every flight. It judges
from MIN_S of ticks on; what the first MIN_S of a run raise is not guarded. Once it has judged, it takes no
ticks while a sensor fault is raised and keeps its verdict (`CalibrationWatch.update`): that spread is the
fault's, not the vehicle's.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from quadfdi.core.names import OUTPUTS

from .residuals import FEATURES

if TYPE_CHECKING:  # (the bundle validates a model's flight gate, which takes this module's residual kinds)
    from .bundle import Bundle

#: The residual per output (z, roll, pitch, yaw) whose spread is watched: the accelerometer and gyro windows of
#: about 2-3 s, what a fault in that output must stand out from (the shortest windows' spread is float32
#: rounding on a quiet vehicle, too small a unit to compare two flights by).
CALIBRATION_FEATURES = ("accel2_z", "gyro3raw_roll", "gyro3raw_pitch", "gyro3raw_yaw")
_INDEX = np.array([FEATURES.index(f) for f in CALIBRATION_FEATURES], np.int64)
WINDOW_S = 30.0
#: The watch judges once it holds this much (its window's median over what it holds): the first seconds
#: after a start are classified before it can say anything.
MIN_S = 10.0
OUT_RATIO, BACK_RATIO = 3.0, 2.0


def recorded_medians(bundle: Bundle) -> tuple[float, ...] | None:
    """The healthy spread of each calibration feature that the model recorded (`train --from-logs` does); None
    (not watched) for a model without a classifier or without them, as the committed default."""
    recorded = bundle.info.get("calibration_median")
    if bundle.mlp is None or not isinstance(recorded, dict):
        return None
    return _positive([recorded.get(f) for f in CALIBRATION_FEATURES])


def recorded_gates(bundle: Bundle) -> tuple[float, ...] | None:
    """The evidence gate per output that the model recorded; None (not gated) without a classifier or them."""
    recorded = bundle.info.get("evidence_gate")
    if bundle.mlp is None or not isinstance(recorded, list) or len(recorded) != len(OUTPUTS):
        return None
    return _positive(recorded)


def _positive(values: list) -> tuple[float, ...] | None:
    """The values as floats when every one is a positive number, else None."""
    if not all(isinstance(v, int | float) and not isinstance(v, bool) and v > 0 for v in values):
        return None
    return tuple(float(v) for v in values)


def healthy_medians(stretches: Sequence[np.ndarray], rate_hz: float) -> dict[str, float]:
    """Per calibration feature (by name, as a model records them: medians of other features are no
    calibration), the largest median |value| over any WINDOW_S of the healthy stretches' raw feature rows:
    the spread of the hardest flying the vehicle was trained on, so that flying as hard again is no change."""
    n = max(10, round(WINDOW_S * rate_hz))
    worst = np.zeros(len(CALIBRATION_FEATURES))
    for raw in stretches:
        cols = np.abs(raw[:, _INDEX])
        cols = cols[np.all(np.isfinite(cols), axis=1)]
        for start in range(0, max(1, cols.shape[0] - n + 1), 10):
            window = cols[start:start + n]
            if window.shape[0]:
                worst = np.maximum(worst, np.median(window, axis=0))
    return {f: float(v) for f, v in zip(CALIBRATION_FEATURES, worst, strict=True)}


class CalibrationWatch:
    """One vehicle's live spread against training; `update` with each classified tick's raw features."""

    __slots__ = ("medians", "ring", "filled", "at", "ratios", "out", "least")

    def __init__(self, medians: Sequence[float], rate_hz: float) -> None:
        self.medians = np.maximum(np.asarray(medians, float), 1e-9)
        self.ring = np.zeros((max(10, round(WINDOW_S * rate_hz)), len(OUTPUTS)))
        self.least = max(10, round(MIN_S * rate_hz))
        self.filled, self.at = 0, 0
        self.ratios: np.ndarray | None = None
        self.out = False

    def update(self, raw: np.ndarray, faulted: bool = False) -> bool:
        """Take one tick's raw features; whether the vehicle is out of calibration now. While a sensor fault is
        raised (`faulted`) a watch that has judged takes no ticks and keeps its verdict: a fault the autopilot
        flies spreads the residuals too, and is no other vehicle (judged on them, a vehicle flying a false tilt
        was out of calibration when the sensor stepped back, and its fault never cleared). One that has not
        judged yet goes on filling: a vehicle far noisier than training may raise a fault in its first seconds."""
        if faulted and self.ratios is not None:
            return self.out
        self.ring[self.at] = np.abs(raw[_INDEX])
        self.at = (self.at + 1) % self.ring.shape[0]
        self.filled = min(self.filled + 1, self.ring.shape[0])
        if self.filled < self.least or self.at % 10:  # judged every 10th tick
            return self.out
        self.ratios = np.median(self.ring[:self.filled], axis=0) / self.medians
        worst = float(np.max(self.ratios))
        self.out = worst >= OUT_RATIO if not self.out else worst >= BACK_RATIO
        return self.out

    def describe(self) -> tuple[str, str]:
        """(text, short) of the worst output's ratio, e.g. ("roll residual spread 3.2x training", "roll 3.2x")."""
        ratios = self.ratios if self.ratios is not None else np.zeros(len(OUTPUTS))
        j = int(np.argmax(ratios))
        return f"{OUTPUTS[j]} residual spread {ratios[j]:.1f}x training", f"{OUTPUTS[j]} {ratios[j]:.1f}x"


#: A class's evidence counts only on ticks where its output's largest residual (scaled) is beyond this percentile
#: of that largest residual over healthy ticks: the decision threshold in the vehicle's own units, per output.
#: (Gating each residual by its own percentile instead let more through: on the ArduPilot SITL logs it kept
#: all four false alarms of the ungated model, this gate none.)
EVIDENCE_PERCENTILE = 99.9
#: The residuals a gate takes: the kinematic ones (an output against another sensor: gyro, accelerometer, step
#: scan, compass, GPS), which see a sensor's fault whatever the vehicle does. The HW residual alone moving is the
#: vehicle or its model (a manoeuvre beyond the healthy logs, a gust, a lost propeller), no sensor: on the second
#: airframe, both false alarms of suite seed 5200000 were yaw named in a hard yaw step with only the HW yaw
#: residual beyond the gate. A model records the kinds its gates were computed on (`evidence_kinds`); one without
#: the record was gated with the HW residual too (LEGACY_EVIDENCE_KINDS) and keeps that.
EVIDENCE_KINDS = ("gyro", "accel", "stepscan", "compass", "gps")
LEGACY_EVIDENCE_KINDS = ("hw", *EVIDENCE_KINDS)


def channel_columns(features: Sequence[str], kinds: Sequence[str] = EVIDENCE_KINDS) -> list[np.ndarray]:
    """Per output (z, roll, pitch, yaw), the positions in `features` of its residuals of those kinds."""
    return [np.array([i for i, f in enumerate(features) if f.endswith(f"_{o}") and f.startswith(tuple(kinds))],
                     np.int64) for o in OUTPUTS]


def evidence_gates(scaled: np.ndarray, features: Sequence[str]) -> tuple[float, ...]:
    """Per output, the EVIDENCE_PERCENTILE of the largest |scaled residual| (EVIDENCE_KINDS) of that output over
    healthy rows."""
    return tuple(float(np.percentile(np.abs(scaled[:, cols]).max(axis=1), EVIDENCE_PERCENTILE)) if cols.size
                 else 0.0 for cols in channel_columns(features))


def recorded_evidence_kinds(bundle: Bundle) -> tuple[str, ...]:
    """The residual kinds the model's gates were computed on (LEGACY_EVIDENCE_KINDS where it recorded none)."""
    kinds = bundle.info.get("evidence_kinds")
    if isinstance(kinds, list) and kinds and all(isinstance(k, str) for k in kinds):
        return tuple(kinds)
    return LEGACY_EVIDENCE_KINDS


def gate(proba: np.ndarray, scaled: np.ndarray, columns: list[np.ndarray], gates: Sequence[float]) -> np.ndarray:
    """The class probabilities with each sensor class whose output's residuals are all within its gate moved to
    the healthy class: a classifier's guess is no evidence where nothing stands out of the vehicle's noise."""
    out = proba.copy()
    for j, (cols, g) in enumerate(zip(columns, gates, strict=True)):
        if cols.size and np.max(np.abs(scaled[cols])) < g:
            out[0] += out[j + 1]
            out[j + 1] = 0.0
    return out
