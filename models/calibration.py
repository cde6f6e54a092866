"""Is the vehicle still the one the model was calibrated on? The live residual spread against training.

Per output, one kinematic residual (CALIBRATION_FEATURES) measures how well the vehicle's sensors agree with
each other when healthy. A model records its median |value| over its healthy training ticks; live, the median
over the last WINDOW_S of classified ticks is compared with it. Once any output's ratio reaches OUT_RATIO the
vehicle is out of calibration: the model says so ("out of calibration: roll residual spread 3.2x training")
and raises no sensor fault, since a vehicle noisier than its training would otherwise be called faulty on
every channel it is noisier on; below BACK_RATIO on every output it is back. A median over half a minute is
moved by a fault only after it has lasted about half that long, seconds after the fault itself was raised.
The watch forgets nothing at a restart (a landing, a gap): a vehicle is noisy in every flight. It judges
from MIN_S of ticks on; what the first MIN_S of a run raise is not guarded.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from quadfdi.core.names import OUTPUTS

from .residuals import FEATURES

#: The residual per output (z, roll, pitch, yaw) whose spread is watched: the accelerometer and gyro windows of
#: about 2-3 s, what a fault in that output must stand out from.
CALIBRATION_FEATURES = ("accel2_z", "gyro3raw_roll", "gyro3raw_pitch", "gyro3raw_yaw")
_INDEX = np.array([FEATURES.index(f) for f in CALIBRATION_FEATURES], np.int64)
WINDOW_S = 30.0
#: The watch judges once it holds this much (its window's median over what it holds): the first seconds
#: after a start are classified before it can say anything.
MIN_S = 10.0
OUT_RATIO, BACK_RATIO = 3.0, 2.0


def healthy_medians(raw: np.ndarray) -> tuple[float, ...]:
    """The median |value| of each calibration feature over healthy raw feature rows (N, N_FEATURES)."""
    cols = np.abs(raw[:, _INDEX])
    return tuple(float(np.nanmedian(cols[:, j])) for j in range(len(OUTPUTS)))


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

    def update(self, raw: np.ndarray) -> bool:
        """Take one tick's raw features; whether the vehicle is out of calibration now."""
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
