"""Sensor and actuator faults: what a scenario declares and how it changes the measurements.

Sensor faults act on the four measured outputs (z, roll, pitch, yaw), not on the gyro or the
accelerometer. Overlapping faults on one sensor apply in the order listed; a `stuck` fault wins
over everything (a frozen sensor repeats its reading at onset). Actuator `loss` faults remove a
fraction of a motor's thrust and torque without the autopilot knowing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from quadfdi.core.jit import kernel
from quadfdi.core.names import SENSORS

from .noise import STREAM_FAULT0, normal

MOTORS = ("motor1", "motor2", "motor3", "motor4")


class FaultKind(StrEnum):
    """What a fault does (magnitude in the unit of the sensor: m or rad)."""

    ABRUPT = "abrupt"  # offset = magnitude
    DRIFT = "drift"  # ramp of magnitude per second from onset
    STUCK = "stuck"  # holds the reading at onset
    NOISE = "noise"  # extra Gaussian noise, std = magnitude
    SCALE = "scale"  # gain 1 + magnitude
    INTERMITTENT = "intermittent"  # offset = magnitude, on for the first half of every period_s
    LOSS = "loss"  # actuators only: fraction of thrust lost


SENSOR_KINDS = tuple(k for k in FaultKind if k is not FaultKind.LOSS)
_CODE = {k: i for i, k in enumerate(FaultKind)}


@dataclass(frozen=True)
class Fault:
    """One fault: on `sensor` (z, roll, pitch, yaw, motor1..motor4) from onset_s until end_s."""

    sensor: str
    kind: FaultKind
    onset_s: float
    magnitude: float
    end_s: float | None = None
    period_s: float | None = None

    def active(self, t: np.ndarray) -> np.ndarray:
        """Where the fault is in force at flight times t."""
        t = np.asarray(t)
        end = math.inf if self.end_s is None else self.end_s
        return (t >= self.onset_s) & (t < end)

    def to_dict(self) -> dict:
        """The scenario-file form of this fault (None fields left out)."""
        d = {"sensor": self.sensor, "kind": self.kind.value, "onset_s": self.onset_s,
             "magnitude": self.magnitude}
        if self.end_s is not None:
            d["end_s"] = self.end_s
        if self.period_s is not None:
            d["period_s"] = self.period_s
        return d


def fault_table(faults: tuple[Fault, ...]) -> np.ndarray:
    """Rows [channel, kind code, onset, end, magnitude, period] for the compiled loop; channels
    0-3 are the sensors, 4-7 the motors."""
    names = SENSORS + MOTORS
    rows = [
        [names.index(f.sensor), _CODE[f.kind], f.onset_s, math.inf if f.end_s is None else f.end_s,
         f.magnitude, f.period_s or 0.0]
        for f in faults
    ]
    return np.array(rows, dtype=np.float64).reshape(len(rows), 6)


_ABRUPT, _DRIFT, _STUCK, _NOISE, _SCALE, _INTERMITTENT, _LOSS = range(7)


@kernel
def apply_sensor_faults(t, table, held, captured, rng, out):
    """Change the measured outputs `out` in place by the faults in force at time t."""
    for f in range(table.shape[0]):
        ch = int(table[f, 0])
        if ch >= 4 or t < table[f, 2] or t >= table[f, 3]:
            continue
        kind = int(table[f, 1])
        mag = table[f, 4]
        if kind == _ABRUPT:
            out[ch] += mag
        elif kind == _DRIFT:
            out[ch] += mag * (t - table[f, 2])
        elif kind == _NOISE:
            out[ch] += mag * normal(rng, STREAM_FAULT0 + f)
        elif kind == _SCALE:
            out[ch] *= 1.0 + mag
        elif kind == _INTERMITTENT:
            period = table[f, 5]
            if (t - table[f, 2]) % period < 0.5 * period:
                out[ch] += mag
    for f in range(table.shape[0]):
        ch = int(table[f, 0])
        if ch >= 4 or int(table[f, 1]) != _STUCK or t < table[f, 2] or t >= table[f, 3]:
            continue
        if not captured[f]:
            held[f] = out[ch]
            captured[f] = True
        out[ch] = held[f]


@kernel
def motor_loss(t, table, out):
    """Fraction of thrust lost by each motor at time t (losses in force compound)."""
    for i in range(4):
        out[i] = 0.0
    for f in range(table.shape[0]):
        ch = int(table[f, 0])
        if ch < 4 or t < table[f, 2] or t >= table[f, 3]:
            continue
        out[ch - 4] = 1.0 - (1.0 - out[ch - 4]) * (1.0 - table[f, 4])
