"""Each fault kind changes the measured signal as specified, from its onset to its end."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import scenario
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import Scenario

ONSET, END = 10.0, 20.0
CHANNEL = {"z": 0, "roll": 1, "pitch": 2, "yaw": 3}


def _fly(sensor: str, kind: str, magnitude: float, **extra) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    fault = {"sensor": sensor, "kind": kind, "onset_s": ONSET, "end_s": END, "magnitude": magnitude, **extra}
    log = simulate(scenario(faults=[fault]))
    i = CHANNEL[sensor]
    return log.t, log.y_meas[:, i], log.y_true[:, i]


def _windows(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return t < ONSET - 1e-9, (t >= ONSET - 1e-9) & (t < END - 1e-9), t >= END - 1e-9


@pytest.mark.parametrize("sensor", list(CHANNEL))
def test_abrupt_is_an_offset(sensor: str) -> None:
    t, meas, true = _fly(sensor, "abrupt", 0.1)
    before, during, after = _windows(t)
    np.testing.assert_allclose(meas[before | after] - true[before | after], 0.0, atol=1e-12)
    np.testing.assert_allclose(meas[during] - true[during], 0.1, atol=1e-12)


def test_drift_is_a_ramp_from_onset() -> None:
    t, meas, true = _fly("pitch", "drift", 0.02)
    before, during, after = _windows(t)
    np.testing.assert_allclose(meas[during] - true[during], 0.02 * (t[during] - ONSET), atol=1e-9)
    np.testing.assert_allclose(meas[before | after] - true[before | after], 0.0, atol=1e-12)


def test_stuck_holds_the_reading_at_onset() -> None:
    t, meas, true = _fly("yaw", "stuck", 0.0)
    before, during, after = _windows(t)
    np.testing.assert_allclose(meas[during], true[during][0], atol=1e-12)
    assert np.ptp(true[during]) > 0.05  # the true yaw moved meanwhile
    np.testing.assert_allclose(meas[before | after], true[before | after], atol=1e-12)


def test_noise_adds_gaussian_noise_of_the_given_std() -> None:
    fault = {"sensor": "z", "kind": "noise", "onset_s": 10.0, "magnitude": 0.05}
    log = simulate(scenario(duration_s=300, faults=[fault]))
    err = log.y_meas[:, 0] - log.y_true[:, 0]
    during = log.t >= 10.0
    np.testing.assert_allclose(err[~during], 0.0, atol=1e-12)
    assert np.std(err[during]) == pytest.approx(0.05, rel=0.05)
    assert abs(np.mean(err[during])) < 0.005


def test_scale_is_a_gain() -> None:
    t, meas, true = _fly("z", "scale", 0.1)
    before, during, after = _windows(t)
    np.testing.assert_allclose(meas[during], 1.1 * true[during], rtol=1e-12)
    np.testing.assert_allclose(meas[before | after], true[before | after], atol=1e-12)


def test_intermittent_toggles_with_its_period_at_half_duty() -> None:
    t, meas, true = _fly("roll", "intermittent", 0.08, period_s=2.0)
    before, during, after = _windows(t)
    on = ((t - ONSET) % 2.0) < 1.0 - 1e-9
    err = meas - true
    np.testing.assert_allclose(err[during & on], 0.08, atol=1e-12)
    np.testing.assert_allclose(err[during & ~on], 0.0, atol=1e-12)
    assert (during & on).sum() == (during & ~on).sum()  # 50 % duty
    np.testing.assert_allclose(err[before | after], 0.0, atol=1e-12)


def test_overlapping_faults_apply_in_order_and_stuck_wins() -> None:
    faults = [{"sensor": "roll", "kind": "abrupt", "onset_s": 5.0, "magnitude": 0.1},
              {"sensor": "roll", "kind": "drift", "onset_s": 10.0, "magnitude": 0.01},
              {"sensor": "roll", "kind": "stuck", "onset_s": 20.0, "magnitude": 0.0}]
    log = simulate(scenario(faults=faults))
    err = log.y_meas[:, 1] - log.y_true[:, 1]
    mid = (log.t >= 10.0) & (log.t < 20.0 - 1e-9)
    np.testing.assert_allclose(err[mid], 0.1 + 0.01 * (log.t[mid] - 10.0), atol=1e-9)
    held = log.y_meas[log.t >= 20.0 - 1e-9, 1]
    np.testing.assert_allclose(held, held[0], atol=1e-12)


def test_sensor_faults_leave_gyro_and_accelerometer_alone() -> None:
    clean = simulate(scenario())
    faulty = simulate(scenario(faults=[{"sensor": "roll", "kind": "abrupt", "onset_s": 10.0, "magnitude": 0.1}]))
    before = clean.t < 10.0
    np.testing.assert_array_equal(clean.gyro[before], faulty.gyro[before])
    np.testing.assert_allclose(faulty.gyro, faulty.rates_true, atol=0)  # no gyro noise configured
    # The autopilot follows the faulty reading: the true roll moves off by the fault.
    late = faulty.t > 15.0
    assert np.mean(faulty.ref[late, 1] - faulty.y_true[late, 1]) == pytest.approx(0.1, abs=0.01)


def test_motor_loss_makes_the_autopilot_command_more_thrust() -> None:
    loss = {"sensor": "motor1", "kind": "loss", "onset_s": 10.0, "magnitude": 0.3}
    hover = {"kind": "hover", "offset": [2.0, 0, 0, 0]}
    log = simulate(scenario(reference=hover, faults=[loss]))
    before = log.u[(log.t > 5) & (log.t < 10), 0].mean()
    after = log.u[log.t > 25, 0].mean()
    assert after > before * 1.05
    late = log.y_true[log.t > 25]
    assert np.abs(late[:, 0] - 2.0).max() < 0.02  # still holds altitude
    # Motor 1 is the front one: the nose drops until the sliding-mode error balances the lost torque
    # (the law has no integral action, so a steady offset remains).
    assert -0.15 < late[:, 2].mean() < -0.02 and np.ptp(late[:, 2]) < 1e-3


def test_noise_fault_does_not_change_the_rest_of_the_flight() -> None:
    """Each random purpose has its own stream: a noise fault leaves wind and sensor noise alone."""
    base = {"duration_s": 30.0, "seed": 5, "noise_std": {"z": 0.01, "roll": 0.003},
            "wind": {"force_std_n": 0.2, "torque_std_nm": 0.002}}
    a = simulate(Scenario.from_dict(base))
    b = simulate(Scenario.from_dict({**base, "faults": [
        {"sensor": "pitch", "kind": "noise", "onset_s": 0.0, "magnitude": 0.01}]}))
    others = [0, 1, 3]
    noise_a = a.y_meas[:, others] - a.y_true[:, others]
    noise_b = b.y_meas[:, others] - b.y_true[:, others]
    np.testing.assert_allclose(noise_a, noise_b, atol=1e-12)
    assert np.std(noise_a[:, 0]) == pytest.approx(0.01, rel=0.1)
    assert not np.allclose(a.y_meas[:, 2], b.y_meas[:, 2], atol=1e-3)
