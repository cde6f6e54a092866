"""The compass: carried by the aligner with its age, turned into a heading residual, injected as a fault."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from conftest import scenario
from quadfdi.models.align import Aligner
from quadfdi.models.augment import Injection, Kind, inject, turn_compass
from quadfdi.models.flight import Flight
from quadfdi.models.log_training import COMPASS_LAGS, fit_lag
from quadfdi.models.residuals import (
    COMPASS_FEATURES,
    FEATURES,
    ResidualGenerator,
    compass_offset,
    compass_offsets,
    flight_features,
)
from quadfdi.models.tick import Tick
from quadfdi.sim.run import simulate

#: An earth field (NED, any unit) with a declination of 0.2 rad and a steep inclination, as at mid latitudes.
DECLINATION = 0.2
EARTH = np.array([0.22 * math.cos(DECLINATION), 0.22 * math.sin(DECLINATION), 0.48])


def body_field(y: np.ndarray) -> np.ndarray:
    """(N, 3) the earth field in the body frame of attitudes y[:, 1:4] (ZYX Euler angles)."""
    out = np.empty((len(y), 3))
    for k, (_, roll, pitch, yaw) in enumerate(y):
        cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw),
                                  math.sin(yaw))
        rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        out[k] = (rz @ ry @ rx).T @ EARTH
    return out


@pytest.fixture(scope="module")
def turning() -> Flight:
    """40 s of a vehicle turning (yaw swings of 3 rad), with a compass read `LAG` s before each tick."""
    f = Flight.from_log(simulate(scenario(duration_s=40.0, noise_std={"z": 0.01},
                                          reference={"kind": "sines", "amplitude": [1, 0.2, 0.2, 3.0],
                                                     "period_s": [10, 7, 9, 11], "offset": [2, 0, 0, 0]})))
    earlier = np.column_stack([f.y[:, 0], *(np.interp(f.t - LAG, f.t, f.y[:, j]) for j in (1, 2, 3))])
    f.compass = np.column_stack([body_field(earlier), np.zeros(f.n)])
    return f


LAG = 0.07


def _wrap(x: np.ndarray) -> np.ndarray:
    return (x + np.pi) % (2 * np.pi) - np.pi


def test_the_offset_is_the_declination_at_any_attitude() -> None:
    rng = np.random.default_rng(3)
    y = np.column_stack([np.zeros(50), rng.uniform(-0.6, 0.6, (50, 2)), rng.uniform(-4, 4, 50)])
    field = body_field(y)
    offsets = [compass_offset(y[k], np.zeros(3), np.append(field[k], 0.0), 0.0) for k in range(50)]
    assert np.abs(_wrap(np.array(offsets) - DECLINATION)).max() < 1e-12
    assert math.isnan(compass_offset(y[0], np.zeros(3), np.full(4, np.nan), 0.0))


def test_a_reading_taken_earlier_is_compared_with_the_attitude_then() -> None:
    """A reading 0.1 s old while turning: the attitude is taken back along the rates (a lag adds to its age)."""
    then = np.array([0.0, 0.1, -0.05, 1.0])
    rates = np.array([0.3, -0.2, 1.0])
    now = then + 0.1 * np.append(0.0, rates)
    reading = np.append(body_field(then[None])[0], 0.1)
    assert compass_offset(now, rates, reading, 0.0) == pytest.approx(DECLINATION, abs=1e-9)
    assert compass_offset(now, rates, reading - [0, 0, 0, 0.04], 0.04) == pytest.approx(DECLINATION, abs=1e-9)
    yawing = np.array([0.0, 0.0, 0.0, 1.0])
    assert compass_offset(yawing + [0, 0, 0, 0.1], np.zeros(3), np.append(body_field(yawing[None])[0], 0.1), 0.0) \
        == pytest.approx(DECLINATION + 0.1)  # not taken back: off by what the vehicle turned since


def _ardupilot_stream() -> list:
    """ATTITUDE at 10 Hz with HIGHRES_IMU between, its compass read at 5 Hz (repeated in between)."""
    mav = mavlink.MAVLink(None, srcSystem=1)
    out = []
    for k in range(30):
        mag = (100.0 + (k // 2), -50.0, 300.0) if k < 20 else (0.0, 0.0, 0.0)
        for msg in (mavlink.MAVLink_highres_imu_message(k * 100_000, 0.0, 0.0, -9.81, 0, 0, 0, *mag, 1000.0, 0, 0,
                                                        0, 0x1FFF),
                    mavlink.MAVLink_attitude_message(1000 + k * 100, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0)):
            out.append(mav.parse_buffer(msg.pack(mav))[0])
    return out


def test_the_aligner_carries_the_latest_new_reading_with_its_age() -> None:
    aligner = Aligner()
    ticks = [t for m in _ardupilot_stream() for t in aligner.feed(m)]
    # before the first tick a reading has no time on the ATTITUDE clock (and its repeat is no new reading)
    assert ticks[0].compass is None and ticks[1].compass is None
    assert np.allclose(ticks[2].compass, [101.0, -50.0, 300.0, 0.1])  # new before tick 2: since tick 1
    assert np.allclose(ticks[3].compass, [101.0, -50.0, 300.0, 0.2])  # repeated: older
    # an all-zero compass is none: the last reading is held until it is stale (stale_s 1 s), then missing
    assert ticks[21].compass is not None and ticks[29].compass is None


def test_a_compass_fault_turns_its_heading_by_all_and_the_yaw_by_its_share(calm_model, turning) -> None:
    fault = Injection(3, Kind.ABRUPT, onset_s=20.0, magnitude=0.2, share=0.3, tau_s=2.0)
    faulty = inject(turning, fault, np.random.default_rng(0))
    on = turning.t >= 20.0
    # the estimate converges on its share through the lag; the compass carries all of it at once
    # (the lag runs from the tick before the onset: it holds the step over the onset's own interval)
    share = 0.06 * (1.0 - np.exp(-(turning.t[on] - turning.t[~on][-1]) / 2.0))
    assert np.allclose(faulty.y[on, 3] - turning.y[on, 3], share) and np.array_equal(faulty.y[~on], turning.y[~on])
    moved = _wrap(compass_offsets(calm_model, faulty) - compass_offsets(calm_model, turning))
    assert np.allclose(moved[on], share - 0.2, atol=1e-9) and np.allclose(moved[~on], 0.0, atol=1e-12)
    assert np.allclose(np.linalg.norm(faulty.compass[:, :3], axis=1), np.linalg.norm(turning.compass[:, :3], axis=1))


def test_turning_the_compass_by_zero_changes_nothing(turning) -> None:
    assert np.allclose(turn_compass(turning.compass, turning.y, np.zeros(turning.n)), turning.compass, atol=1e-12)


def test_the_vehicles_compass_lag_is_found(calm_model, turning) -> None:
    lag = fit_lag(lambda f, x: compass_offsets(calm_model, f, x), [turning], COMPASS_LAGS, 2 * np.pi)
    assert lag == pytest.approx(LAG, abs=0.011)


def test_the_compass_residual_shows_a_compass_step_and_stays_near_zero_before(calm_model, turning) -> None:
    faulty = inject(turning, Injection(3, Kind.ABRUPT, onset_s=25.0, magnitude=0.3, share=0.0),
                    np.random.default_rng(0))
    col = FEATURES.index(COMPASS_FEATURES[0])
    healthy = flight_features(calm_model, turning, LAG)[:, col]
    after = flight_features(calm_model, faulty, LAG)[:, col]
    assert np.nanmax(np.abs(healthy)) < 0.01
    k = np.flatnonzero(turning.t >= 25.3)[0]
    assert after[k] == pytest.approx(-0.3, abs=0.01)


def test_streaming_gives_the_batch_compass_features_exactly(calm_model, turning) -> None:
    batch = flight_features(calm_model, turning, LAG)
    gen = ResidualGenerator(calm_model, FEATURES, LAG)
    stream = []
    for k in range(turning.n):
        out = gen.update(Tick(1, turning.t[k], turning.y[k], turning.gyro[k], turning.accel[k], turning.u[k],
                              bool(turning.reset[k]), compass=turning.compass[k]))
        stream.append(np.full(len(FEATURES), np.nan) if out is None else out)
    stream = np.array(stream)[gen.need - 1:]  # (it gives them once all are defined: the batch has some before)
    cols = [FEATURES.index(f) for f in COMPASS_FEATURES]
    assert np.isfinite(stream).all() and np.abs(stream[:, cols]).max() > 0.0
    assert np.array_equal(stream, batch[gen.need - 1:])
