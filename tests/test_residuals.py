"""Residual features: streaming equals batch, healthy residuals are small, faults show up."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import scenario
from quadfdi.models.flight import Flight
from quadfdi.models.hammerstein_wiener import HammersteinWiener
from quadfdi.models.residuals import FEATURES, ModelArrays, ResidualGenerator, flight_features, history_needed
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
    assert np.isnan(batch[history_needed(10.0) - 2]).all() and np.isfinite(batch[history_needed(10.0) - 1]).all()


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
    flight = Flight.from_log(simulate(scenario(duration_s=20.0)))
    flight.u[100] = np.nan
    feats = flight_features(model, flight)
    need = history_needed(10.0)
    assert np.isnan(feats[100:100 + need]).all()
    assert np.isfinite(feats[100 + need]).all()
