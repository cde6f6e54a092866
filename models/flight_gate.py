"""The flight's own evidence gate: a sensor class counts only where its residuals stand out of this flight.

A classifier trained on one vehicle's noise reads another vehicle's larger kinematic residuals (an instantaneous
gyro sample, a sensor delay, other noise) as faults, and a fixed gate cannot know the vehicle it runs on. So, per
output (z, roll, pitch, yaw), the gate keeps the running maximum of its largest scaled kinematic residual
(EVIDENCE_KINDS: gyro, accelerometer, step scan, compass, GPS) over the classified ticks of the last WINDOW_S,
leaving out the latest `exclude_s` (so that a fault's own onset does not raise the gate against itself). On a tick
where an output's largest residual is under its factor times that maximum, its class is no evidence: it has
been seen in this flight before, with nothing declared. A fault makes a step larger than the flight has flown;
a vehicle's own spread does not, once it has been seen. The first `exclude_s + warmup_s` of classified ticks after
each start are no evidence for any class: nothing of the flight has been seen yet.

The gate applies to classes that are not latched: a latched fault's return step (about its onset's size, which
the maximum has taken in by then) still clears it. What a latched fault spreads is taken in too: a fault is no
vehicle, but a fault that was not declared within `exclude_s` is not one the gate can tell from one.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields

import numpy as np

from quadfdi.core.names import CLASSES, OUTPUTS

from .calibration import EVIDENCE_KINDS, channel_columns
from .errors import ModelFileError

#: How far back the running maximum reaches: long enough to have seen the flight's manoeuvres, short enough that
#: a spread the vehicle no longer shows (a gust, a fault taken in) stops raising the gate.
WINDOW_S = 300.0


@dataclass(frozen=True, slots=True)
class FlightGateSpec:
    """The gate's settings, as a model's manifest records them (`flight_gate`)."""

    factors: tuple[float, float, float, float]  # per output (z, roll, pitch, yaw): the multiple of the maximum
    exclude_s: float = 3.0  # the latest seconds not yet taken into the maximum
    warmup_s: float = 3.0  # seconds of maximum needed after a start before any class counts
    window_s: float = WINDOW_S

    def to_dict(self) -> dict:
        """The manifest's form: factors by output name."""
        d = asdict(self)
        d["factors"] = dict(zip(OUTPUTS, self.factors, strict=True))
        return d

    @classmethod
    def from_dict(cls, d: object) -> FlightGateSpec:
        """The settings from their manifest form; ModelFileError naming what is wrong."""
        if not isinstance(d, Mapping) or set(d) - {"factors", "exclude_s", "warmup_s", "window_s"}:
            raise ModelFileError("flight_gate: must be an object of factors, exclude_s, warmup_s and window_s")
        factors = d.get("factors")
        if not isinstance(factors, Mapping) or set(factors) != set(OUTPUTS):
            raise ModelFileError(f"flight_gate.factors: must give one factor for each of {', '.join(OUTPUTS)}")
        values = {f.name: d.get(f.name, f.default) for f in fields(cls) if f.name != "factors"}
        for name, v in (*((f"factors.{o}", factors[o]) for o in OUTPUTS), *values.items()):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ModelFileError(f"flight_gate.{name}: must be a number >= 0, not {v!r}")
        if values["window_s"] <= values["exclude_s"]:
            raise ModelFileError(f"flight_gate.window_s: must exceed exclude_s ({values['exclude_s']:g} s)")
        return cls(tuple(float(factors[o]) for o in OUTPUTS), *(float(v) for v in values.values()))


#: The gate of the models `quadfdi train` writes (and of the committed default), chosen on the suites `shift-dev`
#: (conditions unlike the example) and `heldout` (the example's), docs/RESULTS.md 3: z counts from 0.8x its
#: maximum (a 5 cm altimeter step stands barely out of the example's own altitude spread), the angles from 1.5x
#: (what an instantaneous gyro sample makes them wander by, seen once, comes again).
DEFAULT_FLIGHT_GATE = FlightGateSpec((0.8, 1.5, 1.5, 1.5))


def recorded_flight_gate(info: Mapping) -> FlightGateSpec | None:
    """The flight gate a model's manifest records; None (no flight gate) where it records none."""
    recorded = info.get("flight_gate")
    return None if recorded is None else FlightGateSpec.from_dict(recorded)


class FlightGate:
    """One vehicle's running maxima; `apply` to each classified tick's probabilities, in order."""

    __slots__ = ("factors", "columns", "exclude", "need", "window", "pending", "maxima", "tick", "run")

    def __init__(self, spec: FlightGateSpec, features: Sequence[str], rate_hz: float) -> None:
        self.factors = spec.factors
        self.columns = channel_columns(features, EVIDENCE_KINDS)
        self.exclude = max(0, round(spec.exclude_s * rate_hz))
        self.need = self.exclude + max(1, round(spec.warmup_s * rate_hz))
        self.window = max(1, round(spec.window_s * rate_hz))
        self.pending: deque[list[float]] = deque()  # the latest `exclude` ticks' largest residuals
        # per output: (tick, value) pairs of decreasing value, the sliding window's maximum first
        self.maxima: list[deque[tuple[int, float]]] = [deque() for _ in OUTPUTS]
        self.tick = 0  # ticks taken into the maxima
        self.run = 0  # classified ticks since the latest start

    def restart(self) -> None:
        """After a gap or a landing: the warm-up again (what the flight showed before is kept)."""
        self.pending.clear()
        self.run = 0

    def apply(self, proba: np.ndarray, scaled: np.ndarray, latched: frozenset[str]) -> np.ndarray:
        """The tick's class probabilities with each class that is no evidence moved to the healthy class; then
        the tick is taken in."""
        largest = [float(np.max(np.abs(scaled[c]))) if c.size else math.inf for c in self.columns]
        out = proba.copy()
        warm = self.run >= self.need
        for j, maxima in enumerate(self.maxima):
            if CLASSES[j + 1] in latched:
                continue
            if not warm or (maxima and largest[j] < self.factors[j] * maxima[0][1]):
                out[0] += out[j + 1]
                out[j + 1] = 0.0
        self.run += 1
        self.pending.append(largest)
        while len(self.pending) > self.exclude:
            self._take(self.pending.popleft())
        return out

    def _take(self, largest: list[float]) -> None:
        """One tick's largest residuals into the sliding maxima."""
        self.tick += 1
        for maxima, v in zip(self.maxima, largest, strict=True):
            while maxima and maxima[-1][1] <= v:
                maxima.pop()
            maxima.append((self.tick, v))
            if maxima[0][0] <= self.tick - self.window:
                maxima.popleft()
