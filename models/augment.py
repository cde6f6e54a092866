"""Fault augmentation of recorded healthy flights: sensor faults injected into the altitude and attitude.

A vehicle's own healthy logs carry no faults, so `quadfdi train --from-logs` makes them: every kind of
sensor fault (abrupt, drift, stuck, noise, scale, intermittent) at a random onset into one recorded
output. Sizes are multiples of that vehicle's own healthy spread of the channel (`Calibration`), so a
vehicle with a noisy roll learns roll faults above its roll noise, not above ours. An offset step (abrupt,
intermittent) is sized in the spread of the shortest residual windows where that is the smaller: a step
stands out there first, and a vehicle whose 2-3 s altitude residual is wide (slow airframes) would otherwise
never be taught the steps that its 0.2 s one shows plainly.

Open-loop injection misses the autopilot's reaction to a real fault: an estimator that takes a bad
sensor in its attitude or height estimate moves the estimate over seconds, and the controller then moves
the vehicle. Two kinds model that: LAGGED (an offset reached through a first-order lag of 1-10 s, as an
estimator converges on a biased sensor) and DRIFT. The kinematic residuals (the angle against the
integrated gyro, the altitude against the integrated accelerometer) see the estimate's error whatever
the vehicle does; the HW residual sees the reaction.

Input disturbances (a step on one control input, as a lost propeller or a gust leaves) are added as
healthy examples: the HW residual then moves while the kinematic ones do not, which is no sensor fault.
So are GPS altitude steps where the flight has a GPS altitude: the GPS height residual then moves alone.

A yaw fault on a vehicle whose logs carry a compass is, half the time, the compass's: its heading is turned by
the whole offset and the estimate's yaw by a random share of it (an estimator fusing the compass takes part of
its error, and rejects or absorbs the rest). It is sized in the compass residual's own healthy spread: a compass
is off by tens of degrees where the estimate's yaw, which the 2-3 s spreads measure, is off by a few.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from quadfdi.core.names import CLASSES, OUTPUTS

from .flight import Flight


class Kind(StrEnum):
    """What an injected fault does to the recorded output (magnitude in the output's unit)."""

    ABRUPT = "abrupt"  # offset = magnitude from onset
    LAGGED = "lagged"  # offset = magnitude reached through a first-order lag (tau_s)
    DRIFT = "drift"  # magnitude per second from onset
    STUCK = "stuck"  # the reading at onset, held
    NOISE = "noise"  # extra Gaussian noise, std = magnitude
    SCALE = "scale"  # gain 1 + magnitude / typical value of the output's change
    INTERMITTENT = "intermittent"  # offset = magnitude in the first half of every period_s
    INPUT = "input"  # a control-input step (not a sensor fault: labelled healthy)
    GPS = "gps"  # a GPS altitude step (no sensor the model names: labelled healthy), where the flight has one


#: Magnitudes as multiples of the channel's healthy spread, per kind: (low, high), drawn log-uniform.
#: DRIFT is per second, NOISE the added std.
SIZE_RANGE = {Kind.ABRUPT: (2.0, 30.0), Kind.LAGGED: (2.0, 30.0), Kind.DRIFT: (0.2, 3.0), Kind.STUCK: (1.0, 1.0),
              Kind.NOISE: (1.0, 10.0), Kind.SCALE: (2.0, 30.0), Kind.INTERMITTENT: (2.0, 30.0),
              Kind.INPUT: (0.5, 100.0), Kind.GPS: (2.0, 30.0)}
#: Ticks of the first SETTLE_S after onset, and ticks where the fault has moved the output by less than
#: VISIBLE spreads, are not taught (weight 0): the classifier is not asked to guess.
SETTLE_S, VISIBLE = 0.3, 1.5
#: An offset step is visible to the residuals only while it is inside their windows.
STEP_VISIBLE_S = 6.0


#: The disturbances that are no sensor fault of the model's outputs.
HEALTHY_KINDS = (Kind.INPUT, Kind.GPS)
#: The kinds whose fault is an offset step, sized in `Calibration.unit`.
STEP_KINDS = (Kind.ABRUPT, Kind.INTERMITTENT)
#: The kinds a compass fault may take (an offset of its heading that a share of reaches the yaw estimate).
COMPASS_KINDS = (Kind.ABRUPT, Kind.LAGGED, Kind.DRIFT, Kind.NOISE, Kind.INTERMITTENT)
#: Of the yaw faults of these kinds, the fraction drawn as compass faults (where the flight has a compass).
COMPASS_FRACTION = 0.5


@dataclass(frozen=True)
class Calibration:
    """A vehicle's healthy spread per output (z m, roll/pitch/yaw rad): `spread` of its 2-3 s kinematic residuals,
    what fault sizes are measured in, and `step` of its shortest ones (0.2 s accelerometer, 0.5 s gyro)."""

    spread: tuple[float, float, float, float]
    step: tuple[float, float, float, float]
    compass: float = 0.0  # of its compass residual (rad; COMPASS_SPREAD_FEATURE): a compass fault's unit; 0: none

    def unit(self, output: int, kind: Kind) -> float:
        """What a fault of `kind` on `output` is sized in: an offset step in the smaller of the two spreads."""
        return min(self.spread[output], self.step[output]) if kind in STEP_KINDS else self.spread[output]

    def to_dict(self) -> dict[str, Any]:
        """Per output name, for the model's manifest."""
        out: dict[str, Any] = {name: {o: round(float(s), 6) for o, s in zip(OUTPUTS, values, strict=True)}
                               for name, values in (("spread", self.spread), ("step", self.step))}
        return {**out, "compass": round(self.compass, 6)} if self.compass > 0 else out


@dataclass(frozen=True)
class Injection:
    """One injected fault: `output` index 0-3 (z, roll, pitch, yaw), its kind, onset (s) and magnitude."""

    output: int
    kind: Kind
    onset_s: float
    magnitude: float
    unit: float = 1.0  # the spread it was sized in: below VISIBLE of it, a tick is not taught
    tau_s: float = 0.0  # LAGGED
    period_s: float = 0.0  # INTERMITTENT
    share: float = 1.0  # of the offset, what reaches the yaw estimate; below 1: the compass's fault, its heading
    # turned by all of it

    @property
    def label(self) -> int:
        """The class index it teaches (CLASSES): the sensor, or healthy for an input or GPS disturbance."""
        return 0 if self.kind in HEALTHY_KINDS else CLASSES.index(OUTPUTS[self.output])


def draw(rng: np.random.Generator, flight: Flight, calibration: Calibration, kind: Kind | None = None,
         margin_s: float = 12.0) -> Injection:
    """A random fault of `kind` (any when None) on a random output at a random onset at least `margin_s`
    after the flight's start."""
    gps = np.isfinite(flight.gps[:, 0]).mean() > 0.5 if flight.n else False
    kind = kind or Kind(rng.choice([k.value for k in Kind if gps or k is not Kind.GPS]))
    t0, t1 = float(flight.t[0]), float(flight.t[-1])
    onset = rng.uniform(t0 + margin_s, max(t0 + margin_s, t1 - 5.0))
    output = int(rng.integers(0, 4))
    if kind is Kind.GPS:  # sized as an altitude step would be
        unit = calibration.unit(0, Kind.ABRUPT)
        size = _log_uniform(rng, *SIZE_RANGE[kind]) * unit
        return Injection(0, kind, onset, float(rng.choice([-1.0, 1.0])) * size, unit)
    if kind is Kind.INPUT:
        return Injection(output, kind, onset, float(rng.choice([-1.0, 1.0]) * _log_uniform(rng, *SIZE_RANGE[kind])))
    low, high = SIZE_RANGE[kind]
    unit = calibration.unit(output, kind)
    share = 1.0
    if output == 3 and kind in COMPASS_KINDS and calibration.compass > 0 and rng.random() < COMPASS_FRACTION:
        share, unit = float(rng.uniform(0.0, 1.0)), calibration.compass  # a compass fault, in the compass's spread
    size = _log_uniform(rng, low, high) * unit
    sign = 1.0 if kind in (Kind.NOISE, Kind.STUCK) else float(rng.choice([-1.0, 1.0]))
    return Injection(output, kind, onset, sign * size, unit, tau_s=float(rng.uniform(1.0, 10.0)),
                     period_s=float(rng.uniform(2.0, 10.0)), share=share)


def _log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    return float(np.exp(rng.uniform(np.log(low), np.log(high)))) if high > low else low


def inject(flight: Flight, fault: Injection, rng: np.random.Generator) -> Flight:
    """The flight with the fault in its recorded output (or, for INPUT, its control input; for a compass fault, in
    its compass, and a share of it reached through a first-order lag of tau_s in the yaw)."""
    since = flight.t - fault.onset_s
    on = since >= 0
    y, u = flight.y.copy(), flight.u.copy()
    j = fault.output
    if fault.kind is Kind.INPUT:
        scale = np.nanmedian(np.abs(u[:, 0])) if j == 0 else np.nanstd(u[:, j])
        u[on, j] += fault.magnitude * (scale if np.isfinite(scale) and scale > 0 else 1.0)
        return Flight(flight.t, y, flight.gyro, flight.accel, u, flight.reset, flight.compass, flight.gps)
    if fault.kind is Kind.GPS:
        gps = flight.gps.copy()
        gps[on, 0] += fault.magnitude
        return Flight(flight.t, y, flight.gyro, flight.accel, u, flight.reset, flight.compass, gps)
    y[:, j] = _faulted(y[:, j], fault, since, rng)
    if fault.share == 1.0:
        return Flight(flight.t, y, flight.gyro, flight.accel, u, flight.reset, flight.compass, flight.gps)
    delta = y[:, j] - flight.y[:, j]
    y[:, j] = flight.y[:, j] + fault.share * _lagged(delta, flight.t, fault.tau_s)
    compass = turn_compass(flight.compass, flight.y, delta)
    return Flight(flight.t, y, flight.gyro, flight.accel, u, flight.reset, compass, flight.gps)


def _faulted(col: np.ndarray, fault: Injection, since: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
    """A copy of one recorded output with the fault in it (`rng` draws a NOISE fault's noise)."""
    col = col.copy()
    on = since >= 0
    if fault.kind is Kind.ABRUPT:
        col[on] += fault.magnitude
    elif fault.kind is Kind.LAGGED:
        col[on] += fault.magnitude * (1.0 - np.exp(-since[on] / fault.tau_s))
    elif fault.kind is Kind.DRIFT:
        col[on] += fault.magnitude * since[on]
    elif fault.kind is Kind.STUCK:
        if on.any():
            col[on] = col[np.flatnonzero(on)[0]]
    elif fault.kind is Kind.NOISE and rng is not None:
        col[on] += fault.magnitude * rng.standard_normal(int(on.sum()))
    elif fault.kind is Kind.SCALE:
        base = col[np.flatnonzero(on)[0]] if on.any() else 0.0
        typical = max(float(np.nanstd(col)), 1e-9)
        col[on] = base + (col[on] - base) * (1.0 + fault.magnitude / typical)
    elif fault.kind is Kind.INTERMITTENT:
        col[on & (np.mod(since, fault.period_s) < 0.5 * fault.period_s)] += fault.magnitude
    return col


def _lagged(x: np.ndarray, t: np.ndarray, tau_s: float) -> np.ndarray:
    """x through a first-order lag of time constant tau_s (from rest; none for 0): how an estimator converges on a
    sensor."""
    if tau_s <= 0.0:
        return x.copy()
    out = np.empty_like(x)
    state = 0.0
    for k in range(x.size):
        a = 1.0 - np.exp(-(t[k] - t[k - 1]) / tau_s) if k else 0.0
        state += a * (x[k] - state)
        out[k] = state
    return out


def turn_compass(compass: np.ndarray, y: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Compass readings (N, 4) whose tilt-compensated heading (models.residuals.compass_offset) is turned by
    `delta` (rad) per tick: the field levelled with the attitude's roll and pitch, rotated about the vertical, and
    put back in the body frame."""
    cr, sr, cp, sp = np.cos(y[:, 1]), np.sin(y[:, 1]), np.cos(y[:, 2]), np.sin(y[:, 2])
    mx, my, mz = compass[:, 0], compass[:, 1], compass[:, 2]
    vz = my * sr + mz * cr
    xh, yh, zh = mx * cp + vz * sp, my * cr - mz * sr, -mx * sp + vz * cp
    c, s = np.cos(delta), np.sin(delta)  # heading = -atan2(yh, xh): +delta turns (xh, yh) by -delta
    xh, yh = c * xh + s * yh, -s * xh + c * yh
    vx, vz = xh * cp - zh * sp, xh * sp + zh * cp
    out = compass.copy()
    out[:, 0], out[:, 1], out[:, 2] = vx, yh * cr + vz * sr, -yh * sr + vz * cr
    return out


def labels(flight: Flight, faulty: Flight, fault: Injection) -> tuple[np.ndarray, np.ndarray]:
    """Per tick the class index and a training weight (0 where the fault is not yet, or no longer, visible)."""
    y = np.zeros(flight.n, np.int64)
    w = np.ones(flight.n)
    since = flight.t - fault.onset_s
    on = since >= 0
    y[on] = fault.label
    if fault.kind in HEALTHY_KINDS:
        return y, w
    col = flight.y[:, fault.output]
    # a compass fault's effect is on its heading, which carries all of the offset
    effect = np.abs((_faulted(col, fault, since, None) if fault.share < 1.0 else faulty.y[:, fault.output]) - col)
    if fault.kind is Kind.ABRUPT:
        effect = np.where(since < STEP_VISIBLE_S, effect, 0.0)
    elif fault.kind is Kind.INTERMITTENT:
        effect = np.where(np.mod(since, 0.5 * fault.period_s) < STEP_VISIBLE_S, effect, 0.0)
    elif fault.kind is Kind.NOISE:
        effect = np.full(flight.n, np.inf)
    w[on & ((since < SETTLE_S) | (effect < VISIBLE * fault.unit))] = 0.0
    return y, w
