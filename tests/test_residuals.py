"""Residual features: streaming equals batch, healthy residuals are small, faults show up."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import scenario
from quadfdi.models.flight import Flight
from quadfdi.models.hammerstein_wiener import HammersteinWiener
from quadfdi.models.residuals import (
    BASE_FEATURES,
    FEATURES,
    LONG_FEATURES,
    SCAN_MAX_STEPS,
    STEP_TOL_M,
    ModelArrays,
    ResidualGenerator,
    flight_features,
    history_needed,
    step_scan,
)
from quadfdi.models.tick import Tick
from quadfdi.sim.run import simulate

NOISE = {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003}
WIND = {"force_std_n": 0.2, "torque_std_nm": 0.002, "corr_time_s": 2.0}


@pytest.fixture(scope="module")
def model() -> ModelArrays:
    calm = Flight.from_log(simulate(scenario(duration_s=120.0, reference={"kind": "paper"})))
    return ModelArrays.of(HammersteinWiener(max_nfev=3).fit([calm]))


def col(name: str) -> int:
    return FEATURES.index(name)


def test_streaming_gives_the_batch_features_exactly(model):
    flight = Flight.from_log(simulate(scenario(duration_s=20.0, noise_std=NOISE, wind=WIND)))
    batch = flight_features(model, flight)
    gen = ResidualGenerator(model)
    stream = []
    for k in range(flight.n):
        out = gen.update(Tick(1, flight.t[k], flight.y[k], flight.gyro[k], flight.accel[k], flight.u[k],
                              bool(flight.reset[k])))
        stream.append(np.full(len(FEATURES), np.nan) if out is None else out)
    stream = np.array(stream)
    assert np.array_equal(np.isnan(stream), np.isnan(batch))
    assert np.nanmax(np.abs(stream - batch)) == 0.0
    base, long = [col(f) for f in BASE_FEATURES], [col(f) for f in LONG_FEATURES]
    need, need_long = history_needed(10.0), history_needed(10.0, FEATURES)
    assert need_long > need
    assert np.isnan(batch[need - 2]).all() and np.isfinite(batch[need - 1, base]).all()
    assert np.isnan(batch[need_long - 2, long]).all() and np.isfinite(batch[need_long - 1]).all()


def test_healthy_noisy_windy_residuals_meet_the_issue_bars(model):
    flight = Flight.from_log(simulate(scenario(duration_s=120.0, seed=4, noise_std=NOISE, wind=WIND)))
    rms = np.sqrt(np.nanmean(flight_features(model, flight)[:, :4] ** 2, axis=0))
    print("shortest-horizon residual RMS z, roll, pitch, yaw:", rms.round(4))
    assert rms[0] <= 0.035 and np.all(rms[1:] <= 0.02)


def test_an_abrupt_roll_offset_shows_in_the_gyro_residual_and_nowhere_else(model):
    faults = [{"sensor": "roll", "kind": "abrupt", "onset_s": 15.0, "magnitude": 0.1}]
    flight = Flight.from_log(simulate(scenario(duration_s=25.0, faults=faults)))
    feats = flight_features(model, flight)
    after = slice(151, 154)  # 0.2-0.4 s after the onset (tick 149 is t = 15.0 s)
    assert np.all(np.abs(feats[after, col("gyro0.5_roll")] - 0.1) < 0.02)
    assert np.all(np.abs(feats[after, col("gyro0.5_pitch")]) < 0.005)
    assert np.all(np.abs(feats[139:149, col("gyro0.5_roll")]) < 0.005)


def test_a_stuck_sensor_repeats_its_value(model):
    faults = [{"sensor": "yaw", "kind": "stuck", "onset_s": 10.0, "magnitude": 0.0}]
    flight = Flight.from_log(simulate(scenario(duration_s=15.0, noise_std=NOISE, faults=faults)))
    feats = flight_features(model, flight)
    assert feats[125, col("stuck_yaw")] == 1.0
    assert feats[125, col("stuck_roll")] == 0.0


def test_missing_inputs_stop_the_features_until_history_rebuilds(model):
    flight = Flight.from_log(simulate(scenario(duration_s=22.0)))
    flight.u[100] = np.nan
    feats = flight_features(model, flight)
    need, need_long = history_needed(10.0), history_needed(10.0, FEATURES)
    assert np.isnan(feats[100:100 + need]).all()
    assert np.isfinite(feats[100 + need, [col(f) for f in BASE_FEATURES]]).all()
    assert np.isfinite(feats[100 + need_long]).all()


def _t_by_lstsq(d: np.ndarray, j: int, priors: dict[int, float], sigma: float) -> float:
    """The step scan's t statistic at onset j from an explicit least-squares fit: level, rate,
    acceleration bias, a step at each impulsive tick i with its prior row sigma / prior_std[i]."""
    n = d.size
    i = np.arange(n)
    cols = [np.ones(n), i / n, 0.5 * (i + 1) * (i + 2) / n**2, *((i >= at).astype(float) for at in priors)]
    basis = np.column_stack([*cols, (i >= j).astype(float)])
    prior_rows = np.zeros((len(priors), basis.shape[1]))
    for row, std in enumerate(priors.values()):
        prior_rows[row, 3 + row] = sigma / std
    a, b = np.vstack([basis, prior_rows]), np.concatenate([d, np.zeros(len(priors))])
    coef, res, *_ = np.linalg.lstsq(a, b, rcond=None)
    cov = np.linalg.inv(a.T @ a) * float(res[0]) / (a.shape[0] - a.shape[1])
    return float(coef[-1] / np.sqrt(cov[-1, -1]))


def _moved(up: np.ndarray, dt: float) -> np.ndarray:
    """Position from zero initial values by the scan's double integration of the acceleration."""
    out, prev, prev2 = np.zeros(up.size), 0.0, 0.0
    for k in range(1, up.size):
        out[k] = 2.0 * prev - prev2 + 0.5 * dt * dt * (up[k] + up[k - 1])
        prev2, prev = prev, out[k]
    return out


def test_the_step_scan_is_the_best_least_squares_step():
    n, jmin, dt, at = 60, 10, 0.1, 37
    rng = np.random.default_rng(3)
    y = 2.0 + 0.01 * rng.normal(size=n + 1)
    y[1 + at:] += 0.05  # a step 37 ticks into the window (the window is ticks 1..n)
    basis, e, scratch = np.empty((n + SCAN_MAX_STEPS, 3 + SCAN_MAX_STEPS)), np.empty(n + SCAN_MAX_STEPS), np.empty(n)

    def scan(up: np.ndarray) -> float:
        return step_scan(y + _moved(up, dt), up, n, n, jmin, dt, basis, e, scratch)

    def by_lstsq(up: np.ndarray) -> float:
        d = y[1:]
        sigma = 1.4826 * np.median(np.abs(np.diff(d, 2))) / np.sqrt(6.0)
        bound = 0.125 * dt * dt * np.maximum(np.abs(np.diff(up[1:], prepend=up[0])),
                                             np.abs(np.diff(up[1:], append=up[-1])))
        priors = {i: bound[i] / np.sqrt(3.0) for i in range(1, n) if bound[i] > STEP_TOL_M}
        return max((_t_by_lstsq(d, j, priors, sigma) for j in range(jmin, n)), key=abs)

    flat = np.zeros(n + 1)  # no acceleration: the doubly integrated accelerometer is flat
    assert scan(flat) == pytest.approx(by_lstsq(flat), rel=1e-9)
    assert scan(flat) > 8.0
    # a thrust impulse in the step's interval: the accelerometer cannot vouch for where the vehicle went
    # within it. A 4 mm bound (on each of the three ticks it touches) weakens the 5 cm step but leaves it
    # above what 10 fault-free hours reached (6.3); a 25 cm bound can explain it away.
    small, large = flat.copy(), flat.copy()
    small[1 + at] = 3.0
    large[1 + at] = 200.0
    assert scan(small) == pytest.approx(by_lstsq(small), rel=1e-9)
    assert 6.5 < scan(small) < scan(flat)
    assert abs(scan(large)) < 4.0
    # more impulsive ticks than the scan fits: it reports 0.0 (blind) rather than a guess
    many = flat.copy()
    many[2:2 * (SCAN_MAX_STEPS + 2):2] = 3.0
    assert scan(many) == 0.0


def test_a_small_altitude_step_stands_out_in_the_step_scan_for_seconds(model):
    faults = [{"sensor": "z", "kind": "abrupt", "onset_s": 20.0, "magnitude": 0.05}]
    flight = Flight.from_log(simulate(scenario(duration_s=30.0, seed=5, noise_std=NOISE, wind=WIND, faults=faults)))
    scan = flight_features(model, flight)[:, col("stepscan_z")]
    onset = int(np.searchsorted(flight.t, 20.0))
    print("step scan before / 0.5-4 s after onset:", np.nanmax(np.abs(scan[:onset])).round(1),
          np.abs(scan[onset + 5:onset + 40]).min().round(1))
    assert np.nanmax(np.abs(scan[:onset])) < 5.0
    assert np.all(scan[onset + 5:onset + 40] > 6.0)
