"""The GPS altitude: carried by the aligner with its age, compared with the altitude at its own time, and a GPS step
taught as no sensor fault."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from conftest import scenario
from quadfdi.models.align import Aligner
from quadfdi.models.augment import Calibration, Injection, Kind, draw, inject, labels
from quadfdi.models.flight import Flight
from quadfdi.models.log_training import GPS_LAGS, fit_lag
from quadfdi.models.residuals import (
    FEATURES,
    GPS_FEATURES,
    ResidualGenerator,
    flight_features,
    height_offset,
    height_offsets,
)
from quadfdi.models.tick import Tick
from quadfdi.sim.run import simulate

#: The GPS altitude of the flights here: 600 m above sea level where the altimeter reads 0, LAG s late.
SITE_M, LAG = 600.0, 0.24


@pytest.fixture(scope="module")
def climbing() -> Flight:
    """40 s climbing and descending by 3 m, a 5 Hz GPS altitude of it read LAG s before it arrives."""
    f = Flight.from_log(simulate(scenario(duration_s=40.0, noise_std={"z": 0.005},
                                          reference={"kind": "sines", "amplitude": [3, 0.1, 0.1, 0.5],
                                                     "period_s": [8, 7, 9, 11], "offset": [4, 0, 0, 0]})))
    sample = 2 * (np.arange(f.n) // 2)  # a reading every second tick, held for two
    age = f.t - f.t[sample]
    true = np.interp(f.t[sample] - LAG, f.t, f.y[:, 0])
    f.gps = np.column_stack([SITE_M + true, age])
    return f


def test_the_offset_is_the_altitude_at_the_readings_time_minus_it() -> None:
    y = np.zeros((10, 4))
    y[:, 0] = 0.5 * np.arange(10)  # climbing 5 m/s at 10 Hz
    assert height_offset(y, 9, 10, np.array([SITE_M + 3.75, 0.15]), 0.0, 0.1) == pytest.approx(-SITE_M)
    assert height_offset(y, 9, 10, np.array([SITE_M + 3.5, 0.15]), 0.05, 0.1) == pytest.approx(-SITE_M)  # + lag
    assert math.isnan(height_offset(y, 9, 2, np.array([SITE_M, 0.15]), 0.0, 0.1))  # before the clean history
    assert math.isnan(height_offset(y, 9, 10, np.array([math.nan, math.nan]), 0.0, 0.1))


def _stream() -> list:
    """ATTITUDE at 10 Hz and GPS_RAW_INT at 5 Hz (each sent twice), its fix lost from tick 20 on."""
    mav = mavlink.MAVLink(None, srcSystem=1)
    out = []
    for k in range(30):
        gps = mavlink.MAVLink_gps_raw_int_message((k // 2) * 200_000, 3 if k < 20 else 1, 0, 0, 612_345 + k // 2,
                                                  100, 100, 0, 0, 10)
        for msg in (gps, mavlink.MAVLink_attitude_message(1000 + k * 100, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0)):
            out.append(mav.parse_buffer(msg.pack(mav))[0])
    return out


def test_the_aligner_carries_the_latest_3d_fix_altitude_with_its_age() -> None:
    aligner = Aligner()
    ticks = [t for m in _stream() for t in aligner.feed(m)]
    assert ticks[0].gps is None and ticks[1].gps is None  # before the first tick it has no time on the ATTITUDE clock
    assert np.allclose(ticks[2].gps, [612.346, 0.1]) and np.allclose(ticks[3].gps, [612.346, 0.2])  # sent again
    assert np.allclose(ticks[4].gps, [612.347, 0.1])
    # without a 3D fix the last altitude is held until it is stale (stale_s 1 s), then missing
    assert ticks[25].gps is not None and ticks[29].gps is None


def test_the_vehicles_gps_lag_is_found(calm_model, climbing) -> None:
    lag = fit_lag(lambda f, x: height_offsets(calm_model, f, x), [climbing], GPS_LAGS)
    assert lag == pytest.approx(LAG, abs=0.021)
    offsets = height_offsets(calm_model, climbing, lag)
    assert np.nanmax(np.abs(offsets + SITE_M)) < 0.05 < np.nanmax(np.abs(height_offsets(calm_model, climbing) + SITE_M))


def test_a_barometer_drift_shows_in_the_gps_residual(calm_model, climbing) -> None:
    drift = inject(climbing, Injection(0, Kind.DRIFT, onset_s=20.0, magnitude=0.1), np.random.default_rng(0))
    col = FEATURES.index("gps8_z")
    healthy = flight_features(calm_model, climbing, 0.0, LAG)[:, col]
    faulty = flight_features(calm_model, drift, 0.0, LAG)[:, col]
    k = np.flatnonzero(climbing.t >= 30.0)[0]
    assert np.nanmax(np.abs(healthy)) < 0.05 and faulty[k] > 0.6  # 10 s at 0.1 m/s, less the fit window's share


def test_a_gps_step_is_taught_as_no_fault_and_moves_the_gps_residuals_alone(calm_model, climbing) -> None:
    step = Injection(0, Kind.GPS, onset_s=20.0, magnitude=1.0)
    faulty = inject(climbing, step, np.random.default_rng(0))
    assert np.array_equal(faulty.y, climbing.y) and np.allclose(faulty.gps[climbing.t >= 20.0, 0] - 1.0,
                                                                 climbing.gps[climbing.t >= 20.0, 0])
    assert not labels(climbing, faulty, step)[0].any()
    before, after = flight_features(calm_model, climbing, 0.0, LAG), flight_features(calm_model, faulty, 0.0, LAG)
    gps = [FEATURES.index(f) for f in GPS_FEATURES]
    others = [i for i in range(len(FEATURES)) if i not in gps]
    assert np.array_equal(before[:, others], after[:, others], equal_nan=True)
    assert np.nanmax(np.abs(after[:, gps] - before[:, gps])) > 0.9


def test_gps_steps_are_drawn_only_where_the_flight_has_a_gps_altitude(climbing) -> None:
    calibration = Calibration((0.1, 0.01, 0.01, 0.01), (0.02, 0.002, 0.002, 0.002))
    without = Flight(climbing.t, climbing.y, climbing.gyro, climbing.accel, climbing.u, climbing.reset)
    rng = np.random.default_rng(5)
    assert any(draw(rng, climbing, calibration).kind is Kind.GPS for _ in range(200))
    assert not any(draw(rng, without, calibration).kind is Kind.GPS for _ in range(200))


def test_streaming_gives_the_batch_gps_features_exactly(calm_model, climbing) -> None:
    batch = flight_features(calm_model, climbing, 0.0, LAG)
    gen = ResidualGenerator(calm_model, FEATURES, 0.0, LAG)
    stream = []
    for k in range(climbing.n):
        out = gen.update(Tick(1, climbing.t[k], climbing.y[k], climbing.gyro[k], climbing.accel[k], climbing.u[k],
                              bool(climbing.reset[k]), gps=climbing.gps[k]))
        stream.append(np.full(len(FEATURES), np.nan) if out is None else out)
    stream = np.array(stream)[gen.need - 1:]
    cols = [FEATURES.index(f) for f in GPS_FEATURES]
    assert np.isfinite(stream).all() and np.abs(stream[:, cols]).max() > 0.0
    assert np.array_equal(stream, batch[gen.need - 1:])
