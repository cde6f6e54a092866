"""IMU lag tolerance: each kinematic residual taken at the IMU lag that explains it best.

A vehicle's attitude and altitude can reach the model a tick or two after the IMU sample they were estimated
with (an estimator's delay, a telemetry pipeline's), and an instantaneous gyro sample sits half a tick off an
interval's mean. The kinematic residuals then pulse at every set-point change (the late angle against the
prompt rates), which no classifier tells from a sensor fault: on `heldout-shift` those pulses were most of the
false alarms (docs/RESULTS.md, section 3). A model with `imu_lags` (ticks, fractions interpolated between
ticks) computes its features with the gyro and accelerometer delayed by each lag and takes, per kinematic
feature and tick, the one closest to healthy: a sensor fault moves the residual at every lag, a lag mismatch
only at the wrong ones. The other features are those at the first lag. A model trained from a vehicle's logs takes the
one lag that fits the vehicle (`fit_imu_lag`), where it is not 0.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .flight import Flight
from .residuals import FEATURES, ModelArrays, ResidualGenerator, clean_run, flight_features
from .tick import Tick

#: The lags a lag-tolerant model searches (ticks): the delays of 0-2 samples sim.domain draws, each for an
#: interval-mean gyro and (half a tick more) for an instantaneous one.
IMU_LAGS: tuple[float, ...] = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5)
#: Residual features taken at the lag of the smallest magnitude.
_SMALLEST = np.array([i for i, f in enumerate(FEATURES) if f.startswith(("gyro", "accel", "stepscan"))], np.int64)
#: Noise levels (log10 RMS of the one-step kinematic innovation) taken at the lag of the smallest value.
_QUIETEST = np.array([i for i, f in enumerate(FEATURES) if f.startswith("noise")], np.int64)


def check_lags(lags: tuple[float, ...]) -> tuple[float, ...]:
    """`lags` as floats; ValueError unless there is one at least and they are finite, >= 0 and ascending."""
    out = tuple(float(v) for v in lags)
    ascending = all(b > a for a, b in zip(out[:-1], out[1:], strict=True))
    if not out or not all(np.isfinite(out)) or out[0] < 0 or not ascending:
        raise ValueError(f"IMU lags must be one or more ascending values >= 0, not {list(lags)}")
    return out


def fit_imu_lag(stretches: list[Flight], lags: tuple[float, ...] = IMU_LAGS) -> float:
    """The lag of `lags` (ticks) at which the IMU's Euler rates best explain the attitude's tick-to-tick change on
    healthy stretches (least sum of squared one-step innovations): a vehicle's own, for `train --from-logs`."""
    runs = [clean_run(s) for s in stretches]
    dts = [float(np.median(np.diff(s.t))) if s.n > 1 else 0.0 for s in stretches]

    def energy(lag: float) -> float:
        total = 0.0
        for s, run, dt in zip(stretches, runs, dts, strict=True):
            e = np.diff(s.y[:, 1:], axis=0) - dt * delayed(s.gyro, run, lag)[1:]
            total += float(np.sum(e[run[1:] >= 2] ** 2))
        return total
    return float(min(lags, key=energy))


def delayed(rows: np.ndarray, run: np.ndarray, lag: float) -> np.ndarray:
    """(N, k) `rows` `lag` ticks late, linear between ticks, never reaching back before a tick's clean run."""
    whole, frac = int(lag), lag - int(lag)
    k = np.arange(rows.shape[0])
    back = np.maximum(run - 1, 0)
    out = rows[k - np.minimum(whole, back)]
    if frac:
        out = (1.0 - frac) * out + frac * rows[k - np.minimum(whole + 1, back)]
    return out


def combine(per_lag: list[np.ndarray]) -> np.ndarray:
    """Features (..., N_FEATURES) from each lag's (lag 0 first): the kinematic ones at their best lag."""
    out = per_lag[0].copy()
    if len(per_lag) == 1:
        return out
    stack = np.stack(per_lag)
    res = stack[..., _SMALLEST]
    pick = np.argmin(np.where(np.isnan(res), np.inf, np.abs(res)), axis=0)
    out[..., _SMALLEST] = np.take_along_axis(res, pick[None], 0)[0]
    noise = stack[..., _QUIETEST]
    pick = np.argmin(np.where(np.isnan(noise), np.inf, noise), axis=0)
    out[..., _QUIETEST] = np.take_along_axis(noise, pick[None], 0)[0]
    return out


def lag_tolerant_features(model: ModelArrays, flight: Flight, lags: tuple[float, ...] = (0.0,),
                          compass_lag_s: float = 0.0, gps_lag_s: float = 0.0) -> np.ndarray:
    """flight_features, the kinematic ones at the best of `lags` (ticks; (0,): flight_features itself; one lag: the
    features with the IMU that much late)."""
    run = clean_run(flight)
    late = [flight if lag == 0.0 else
            replace(flight, gyro=delayed(flight.gyro, run, lag), accel=delayed(flight.accel, run, lag)) for lag in lags]
    return combine([flight_features(model, f, compass_lag_s, gps_lag_s) for f in late])


class LagTolerantGenerator:
    """ResidualGenerator's streaming counterpart of lag_tolerant_features: one generator per lag, each fed the
    ticks with their IMU delayed by it (the same numbers as the batch function)."""

    def __init__(self, model: ModelArrays, features: tuple[str, ...], lags: tuple[float, ...],
                 compass_lag_s: float = 0.0, gps_lag_s: float = 0.0) -> None:
        self.lags = check_lags(lags)
        self._gens = [ResidualGenerator(model, features, compass_lag_s, gps_lag_s) for _ in self.lags]
        self._depth = int(max(self.lags)) + 2
        self._gyro: list[np.ndarray] = []
        self._accel: list[np.ndarray] = []  # the IMU of the clean run's newest ticks (at most _depth)

    @property
    def need(self) -> int:
        """Ticks of clean history before the features are defined."""
        return self._gens[0].need

    @need.setter
    def need(self, value: int) -> None:
        for g in self._gens:
            g.need = value

    @property
    def run(self) -> int:
        """Ticks of clean history up to the last one (0: the next starts afresh); every lag's generator counts
        the same, as each takes the same ticks."""
        return self._gens[0].run

    @run.setter
    def run(self, value: int) -> None:
        for g in self._gens:
            g.run = value

    def update(self, tick: Tick) -> np.ndarray | None:
        """The raw feature vector at this tick, or None while there is not enough clean history."""
        # (a tick ResidualGenerator refuses goes to every lag as it is: a delayed gyro must not make it clean)
        clean = bool(np.all(np.isfinite(tick.y)) and np.all(np.isfinite(tick.gyro)) and np.all(np.isfinite(tick.u)))
        if not clean or tick.reset or self.run == 0:
            self._gyro.clear()
            self._accel.clear()
        if clean:
            self._gyro = [*self._gyro[1 - self._depth:], tick.gyro]
            self._accel = [*self._accel[1 - self._depth:], tick.accel]
        out = []
        for lag, gen in zip(self.lags, self._gens, strict=True):
            shifted = tick if lag == 0.0 or not clean else replace(
                tick, gyro=self._at(self._gyro, lag), accel=self._at(self._accel, lag))
            out.append(gen.update(shifted))
        if out[0] is None:
            return None
        return combine(out)

    def _at(self, history: list[np.ndarray], lag: float) -> np.ndarray:
        """The value `lag` ticks before the newest of the clean run's, as `delayed` takes it (the history holds the
        run's newest ticks, more than the largest lag reaches back)."""
        whole, frac = int(lag), lag - int(lag)
        last = back = len(history) - 1
        out = history[last - min(whole, back)]
        if frac:
            out = (1.0 - frac) * out + frac * history[last - min(whole + 1, back)]
        return out
