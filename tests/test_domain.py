"""The conditions real vehicles differ in: the telemetry's sensor model and timing, per-axis IMU
noise, and the randomiser that draws them (with noise, wind and the airframe) for training."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import scenario
from quadfdi.core.names import OUTPUTS
from quadfdi.sim.domain import IMU_NOISE_DENSITY, randomised_scenario
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import GyroSampling, Scenario

NOISE = {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003}
WIND = {"force_std_n": 0.2, "torque_std_nm": 0.002, "corr_time_s": 2.0}
#: A hard reference for the randomised airframes: fast changes on every axis.
BRISK = {"kind": "random", "amplitude": [2.0, 0.5, 0.5, 1.5], "bandwidth_hz": [0.3, 1.0, 1.0, 0.5],
         "offset": [2.0, 0.0, 0.0, 0.0]}


def test_gyro_as_interval_mean_or_instantaneous_sample() -> None:
    """phi' = p in this plant, so the mean of p over a sample interval is the backward difference of
    roll and the sample at t_k is (to O(T^2)) the central difference; noise-free flight."""
    mean = simulate(scenario())
    sample = simulate(scenario(telemetry={"gyro": "sample"}))
    assert np.array_equal(mean.y_true, sample.y_true)  # the same flight, reported differently
    backward = np.diff(mean.y_true[:, 1:], axis=0) * 10.0
    central = (mean.y_true[2:, 1:] - mean.y_true[:-2, 1:]) * 5.0
    assert np.abs(mean.gyro[1:] - backward).max() < 5e-5
    assert np.abs(sample.gyro[1:-1] - central).max() < 5e-5
    assert np.abs(sample.gyro[1:] - backward).max() > 10 * np.abs(sample.gyro[1:-1] - central).max()
    assert np.array_equal(sample.gyro, sample.rates_true)


def test_accelerometer_with_or_without_the_drag() -> None:
    """Without wind, a drag-free accelerometer feels the thrust alone: nothing along body x and y,
    -U_z / m along z. With the drag (today), the horizontal motion shows on x and y."""
    fields = {"duration_s": 30, "airframe": {"drag_n_s_m": [0.3, 0.3, 0.3]}}
    felt = simulate(scenario(**fields))
    free = simulate(scenario(**fields, telemetry={"accel_drag": False}))
    assert np.abs(free.accel[:, :2]).max() < 1e-9
    np.testing.assert_allclose(free.accel[:, 2], -free.u[:, 0] / 1.0, rtol=1e-9)
    assert np.abs(felt.accel[:, :2]).max() > 0.05


def test_input_and_sensor_delays_shift_the_reported_streams_behind_the_plant() -> None:
    base = simulate(scenario(noise_std=NOISE, wind=WIND))
    late = simulate(scenario(noise_std=NOISE, wind=WIND, telemetry={"input_delay_ticks": 2, "sensor_delay_ticks": 1}))
    for name in ("y_true", "gyro", "accel", "pos_ned"):  # the plant and the IMU are not delayed
        assert np.array_equal(getattr(base, name), getattr(late, name)), name
    for name in ("u", "omega"):
        assert np.array_equal(getattr(late, name)[2:], getattr(base, name)[:-2]), name
        assert np.array_equal(getattr(late, name)[:2], getattr(base, name)[[0, 0]]), name
    assert np.array_equal(late.y_meas[1:], base.y_meas[:-1]) and np.array_equal(late.y_meas[0], base.y_meas[0])


def test_imu_noise_per_axis() -> None:
    log = simulate(scenario(duration_s=60, noise_std={"gyro": [0.01, 0.0, 0.002], "accel": [0.0, 0.05, 0.0]}))
    gyro_std = np.std(log.gyro - log.rates_true, axis=0)
    np.testing.assert_allclose(gyro_std, [0.01, 0.0, 0.002], rtol=0.1, atol=1e-12)
    assert np.all(np.isfinite(log.accel))
    # One number is the same noise on every axis, bit for bit.
    one = simulate(scenario(noise_std={"gyro": 0.002, "accel": 0.01}))
    three = simulate(scenario(noise_std={"gyro": [0.002] * 3, "accel": [0.01] * 3}))
    assert np.array_equal(one.gyro, three.gyro) and np.array_equal(one.accel, three.accel)


def _base(seed: int, reference: dict | None = None, rate_hz: float = 10.0, faults: tuple = ()) -> Scenario:
    return Scenario.from_dict({"duration_s": 60.0, "rate_hz": rate_hz, "seed": seed,
                               "reference": reference or {"kind": "paper"}, "noise_std": NOISE, "wind": WIND,
                               "faults": list(faults)})


def test_randomised_scenarios_are_deterministic_for_a_seed() -> None:
    base = _base(5, faults=[{"sensor": "yaw", "kind": "drift", "onset_s": 30, "magnitude": 0.01}])
    a = randomised_scenario(np.random.default_rng(7), base)
    assert a == randomised_scenario(np.random.default_rng(7), base)
    assert a != randomised_scenario(np.random.default_rng(8), base)
    assert np.array_equal(simulate(a).y_meas, simulate(randomised_scenario(np.random.default_rng(7), base)).y_meas)
    # The flight itself is the base's.
    assert (a.duration_s, a.rate_hz, a.seed, a.reference, a.faults) == \
        (base.duration_s, base.rate_hz, base.seed, base.reference, base.faults)


def test_randomised_conditions_stay_in_their_documented_ranges_and_each_varies() -> None:
    base = _base(1, rate_hz=40.0)
    draws = [randomised_scenario(np.random.default_rng(seed), base) for seed in range(300)]
    mass = np.array([d.airframe.m for d in draws])
    assert 0.8 <= mass.min() < 0.9 and 2.4 < mass.max() <= 2.5
    thrust_to_weight = np.array([4 * d.airframe.b * d.airframe.omega_max ** 2 / d.airframe.hover_thrust
                                 for d in draws])
    assert 6.5 <= thrust_to_weight.min() and thrust_to_weight.max() <= 10.0
    arm = np.array([d.airframe.arm / mass[i] ** (1 / 3) for i, d in enumerate(draws)])
    assert 0.24 * 0.9 <= arm.min() and arm.max() <= 0.24 * 1.1
    for name, example in NOISE.items():
        values = np.array([getattr(d.noise_std, name) for d in draws])
        assert 0.0 <= values.min() < 0.1 * example and 2.9 * example < values.max() <= 3.0 * example, name
    for name, density in IMU_NOISE_DENSITY.items():
        values = np.array([getattr(d.noise_std, name) for d in draws])  # per axis, drawn independently
        top = 3.0 * density * math.sqrt(40.0)
        assert values.min() >= 0.0 and 0.95 * top < values.max() <= top, name
        assert np.std(values[:, 0] - values[:, 1]) > 0.2 * top, name
    wind = np.array([d.wind.force_std_n for d in draws])
    assert wind.min() < 0.02 and 0.38 < wind.max() <= 0.4
    assert {d.telemetry.gyro for d in draws} == set(GyroSampling)
    assert {d.telemetry.accel_drag for d in draws} == {True, False}
    for name in ("input_delay_ticks", "sensor_delay_ticks"):
        assert {getattr(d.telemetry, name) for d in draws} == {0, 1, 2}, name
    # Drawn independently: heavier frames are not the late ones.
    late = np.array([d.telemetry.input_delay_ticks for d in draws])
    assert abs(np.corrcoef(mass, late)[0, 1]) < 0.2


@pytest.mark.parametrize("seed", range(20))
def test_every_randomised_draw_flies_60_s_without_diverging(seed: int) -> None:
    """The paper's reference (tilts to 67 degrees) on even seeds, a brisk random one on odd seeds."""
    sc = randomised_scenario(np.random.default_rng(seed), _base(seed, BRISK if seed % 2 else None))
    log = simulate(sc)
    assert np.all(np.isfinite(log.y_true)) and np.all(np.isfinite(log.u))
    rmse = log.tracking_rmse()
    bound = {"z": 0.05, "roll": 0.01, "pitch": 0.01, "yaw": 0.01}
    for name in OUTPUTS:
        assert rmse[name] < bound[name], (name, rmse, sc.airframe, sc.telemetry)
