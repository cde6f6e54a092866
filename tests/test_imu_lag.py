"""IMU lag tolerance (models/imu_lag.py): late angles against a prompt gyro read as no fault, a sensor fault
still does, and the streaming generator gives the batch numbers."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from conftest import scenario
from quadfdi.models.bundle import DEFAULT_DIR, Bundle
from quadfdi.models.errors import ModelFileError
from quadfdi.models.flight import Flight
from quadfdi.models.imu_lag import IMU_LAGS, LagTolerantGenerator, check_lags, fit_imu_lag, lag_tolerant_features
from quadfdi.models.pipeline import Pipeline
from quadfdi.models.residuals import BASE_FEATURES, FEATURES, flight_features
from quadfdi.models.tick import Tick
from quadfdi.sim.run import simulate

STEPS = {"kind": "steps", "steps": [[0, 2, 0, 0, 0], [8, 2.5, 0.25, -0.2, 0.8], [16, 1.5, -0.25, 0.2, -0.5],
                                    [24, 2.0, 0.1, 0.25, 0.3]]}
GYRO = [FEATURES.index(f) for f in FEATURES if f.startswith("gyro")]


def _flight(delay: int, gyro: str = "mean", faults: list | None = None) -> Flight:
    return Flight.from_log(simulate(scenario(duration_s=32.0, reference=STEPS, faults=faults or [], telemetry={
        "gyro": gyro, "sensor_delay_ticks": delay})))


@pytest.fixture(scope="module")
def late() -> Flight:
    """Set-point steps flown with the angles and altitude two ticks late."""
    return _flight(2)


def test_late_angles_pulse_at_every_step_at_lag_0_and_not_at_their_lag(calm_model, late) -> None:
    plain = np.nanmax(np.abs(flight_features(calm_model, late)[:, GYRO]))
    tolerant = np.nanmax(np.abs(lag_tolerant_features(calm_model, late, IMU_LAGS)[:, GYRO]))
    prompt = np.nanmax(np.abs(flight_features(calm_model, _flight(0))[:, GYRO]))
    assert plain > 100 * prompt
    assert tolerant == pytest.approx(prompt, rel=1e-6)  # as small as a flight whose telemetry is not late


def test_an_instantaneous_gyro_sample_is_taken_half_a_tick_late(calm_model) -> None:
    sample = _flight(1, "sample")
    plain = np.nanmax(np.abs(flight_features(calm_model, sample)[:, GYRO]))
    tolerant = np.nanmax(np.abs(lag_tolerant_features(calm_model, sample, IMU_LAGS)[:, GYRO]))
    assert tolerant < plain / 8  # (linear between ticks: not the interval mean exactly)


def test_a_roll_offset_moves_the_residual_at_every_lag(calm_model) -> None:
    fault = [{"sensor": "roll", "kind": "abrupt", "onset_s": 20.0, "magnitude": 0.05}]
    healthy = lag_tolerant_features(calm_model, _flight(1), IMU_LAGS)
    flight = _flight(1, faults=fault)
    col = FEATURES.index("gyro0.5_roll")
    tolerant = np.abs(lag_tolerant_features(calm_model, flight, IMU_LAGS)[:, col])
    plain = np.abs(flight_features(calm_model, flight)[:, col])
    after = (flight.t > 20.0) & (flight.t < 21.1)  # (the 0.5 s window's bias term takes the offset in after that)
    assert np.nanmax(np.abs(healthy[:, col])) < 0.001
    assert tolerant[after].max() > 0.04 and tolerant[after].max() > 0.7 * plain[after].max()


def test_lag_zero_alone_is_the_plain_features(calm_model, late) -> None:
    assert np.array_equal(lag_tolerant_features(calm_model, late), flight_features(calm_model, late), equal_nan=True)


def test_streaming_gives_the_batch_features_exactly(calm_model, late) -> None:
    broken = Flight(late.t, late.y.copy(), late.gyro.copy(), late.accel.copy(), late.u, late.reset.copy())
    broken.gyro[150] = np.nan  # a bad tick, a reset and a tick without the IMU's specific force
    broken.reset[220] = True
    broken.accel[260] = np.nan
    batch = lag_tolerant_features(calm_model, broken, IMU_LAGS)
    gen = LagTolerantGenerator(calm_model, BASE_FEATURES, IMU_LAGS)
    stream = np.full_like(batch, np.nan)
    for k in range(broken.n):
        out = gen.update(Tick(1, broken.t[k], broken.y[k], broken.gyro[k], broken.accel[k], broken.u[k],
                              bool(broken.reset[k])))
        if out is not None:
            stream[k] = out
    given = np.isfinite(stream[:, 0])
    assert given.sum() > 100 and not given[150] and not given[221]
    assert np.array_equal(stream[given], batch[given], equal_nan=True)


@pytest.mark.parametrize("lags", [(), (0.5, 0.0), (0.0, 0.0), (-1.0, 0.0), (0.0, float("nan"))])
def test_lags_must_be_ascending_and_not_negative(lags) -> None:
    with pytest.raises(ValueError, match="IMU lags"):
        check_lags(lags)


def _default_with(tmp_path, lags) -> Path:
    folder = tmp_path / "model"
    shutil.copytree(DEFAULT_DIR, folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    (folder / "manifest.json").write_text(json.dumps({**manifest, "imu_lags": lags}))
    return folder


def test_a_model_that_records_its_lags_runs_the_lag_tolerant_generator(tmp_path) -> None:
    bundle = Bundle.load(_default_with(tmp_path, list(IMU_LAGS)))
    assert bundle.imu_lags == IMU_LAGS
    assert isinstance(Pipeline(bundle)._vehicle(1).residuals, LagTolerantGenerator)
    assert not isinstance(Pipeline(Bundle.load())._vehicle(1).residuals, LagTolerantGenerator)


@pytest.mark.parametrize("lags", [[1.0, 0.0], "x", 3, [], [-0.5]])
def test_a_model_with_malformed_lags_is_refused(tmp_path, lags) -> None:
    with pytest.raises(ModelFileError, match="imu_lags"):
        Bundle.load(_default_with(tmp_path, lags))


@pytest.mark.parametrize(("delay", "gyro", "lag"), [(0, "mean", 0.0), (2, "mean", 2.0), (1, "sample", 1.5)])
def test_a_vehicles_imu_lag_is_fitted_from_its_healthy_flights(delay, gyro, lag) -> None:
    assert fit_imu_lag([_flight(delay, gyro)]) == lag
