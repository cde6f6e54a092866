"""A simulated flight written to a .tlog reads back through pymavlink with the expected messages."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from conftest import scenario
from quadfdi.sim.plant import QuadParams
from quadfdi.sim.run import simulate
from quadfdi.sim.stream import write_tlog
from quadfdi.sim.telemetry import pwm, wrap_angle

START = 1_700_000_000.0
PER_SAMPLE = ("ALTITUDE", "GLOBAL_POSITION_INT", "HIGHRES_IMU", "ACTUATOR_CONTROL_TARGET", "SERVO_OUTPUT_RAW",
              "ATTITUDE")


def _read(path: Path) -> list:
    conn = mavutil.mavlink_connection(str(path))
    messages = []
    while (msg := conn.recv_match()) is not None:
        messages.append(msg)
    conn.close()
    return messages


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> tuple:
    path = tmp_path_factory.mktemp("tlog") / "flight.tlog"
    log = simulate(scenario(duration_s=20, rate_hz=50, seed=2,
                            noise_std={"z": 0.01, "roll": 0.003, "gyro": 0.001, "accel": 0.05},
                            reference={"kind": "sines", "amplitude": [1, 0.5, 0.5, 3.5], "period_s": [10, 8, 9, 12],
                                       "offset": [2, 0, 0, 0]},
                            faults=[{"sensor": "pitch", "kind": "abrupt", "onset_s": 12.0, "magnitude": -0.1}]))
    result = write_tlog(log, path, sysid=7, start_unix_s=START)
    return log, path, result, _read(path)


def test_message_types_and_counts(flight) -> None:
    log, _, result, messages = flight
    counts = Counter(m.get_type() for m in messages)
    assert log.n == 1000
    assert {name: counts[name] for name in PER_SAMPLE} == {name: 1000 for name in PER_SAMPLE}
    assert counts["HEARTBEAT"] == counts["SYS_STATUS"] == 21  # first sample, then every second
    assert sum(counts.values()) == result.packets == 6 * 1000 + 2 * 21
    assert all(m.get_srcSystem() == 7 and m.get_srcComponent() == 1 for m in messages)
    heartbeat = next(m for m in messages if m.get_type() == "HEARTBEAT")
    assert heartbeat.type == mavutil.mavlink.MAV_TYPE_QUADROTOR


def test_mavlink2_with_consecutive_sequence_numbers(flight) -> None:
    _, _, _, messages = flight
    seq = np.array([m.get_seq() for m in messages])
    assert np.all(np.diff(seq) % 256 == 1)
    assert all(m.get_msgbuf()[0] == 0xFD for m in messages)  # MAVLink 2 magic


def test_rates_and_timestamps(flight) -> None:
    log, _, _, messages = flight
    att = [m for m in messages if m.get_type() == "ATTITUDE"]
    boot_ms = np.array([m.time_boot_ms for m in att])
    np.testing.assert_array_equal(boot_ms, np.arange(1, 1001) * 20)
    stamps = np.array([m._timestamp for m in att])  # the tlog's own record time
    np.testing.assert_allclose(stamps - START, log.t, atol=1e-5)
    hb = np.array([m._timestamp for m in messages if m.get_type() == "HEARTBEAT"]) - START
    np.testing.assert_allclose(hb, np.r_[0.02, np.arange(1.0, 21.0)], atol=1e-5)


def test_values_match_the_flight(flight) -> None:
    log, _, _, messages = flight
    by_type: dict[str, list] = {}
    for m in messages:
        by_type.setdefault(m.get_type(), []).append(m)
    f32 = np.float32
    att = by_type["ATTITUDE"]
    np.testing.assert_array_equal([m.roll for m in att], log.y_meas[:, 1].astype(f32))
    np.testing.assert_array_equal([m.pitch for m in att], log.y_meas[:, 2].astype(f32))
    wrapped = np.array([wrap_angle(v) for v in log.y_meas[:, 3]])
    assert np.abs(log.y_meas[:, 3]).max() > np.pi  # the yaw really crosses the seam
    np.testing.assert_allclose([m.yaw for m in att], wrapped, atol=1e-6)
    np.testing.assert_array_equal([m.rollspeed for m in att], log.gyro[:, 0].astype(f32))
    alt = by_type["ALTITUDE"]
    np.testing.assert_array_equal([m.altitude_relative for m in alt], log.y_meas[:, 0].astype(f32))
    np.testing.assert_array_equal([m.altitude_monotonic for m in alt], log.y_meas[:, 0].astype(f32))
    gpi = by_type["GLOBAL_POSITION_INT"]
    np.testing.assert_array_equal([m.relative_alt for m in gpi], np.round(log.y_meas[:, 0] * 1000).astype(int))
    act = by_type["ACTUATOR_CONTROL_TARGET"]
    assert all(m.group_mlx == 0 for m in act)
    controls = np.array([m.controls[:4] for m in act])
    np.testing.assert_array_equal(controls, log.u[:, [1, 2, 3, 0]].astype(f32))  # U_phi, U_theta, U_psi, U_z
    imu = by_type["HIGHRES_IMU"]
    np.testing.assert_array_equal([[m.xacc, m.yacc, m.zacc] for m in imu], log.accel.astype(f32))
    np.testing.assert_array_equal([m.xgyro for m in imu], log.gyro[:, 0].astype(f32))
    np.testing.assert_array_equal([m.pressure_alt for m in imu], log.y_meas[:, 0].astype(f32))
    assert all(m.fields_updated == 0b100000111111 for m in imu)
    assert np.mean([m.zacc for m in imu]) == pytest.approx(-QuadParams().g / 0.85, rel=0.2)
    servo = by_type["SERVO_OUTPUT_RAW"]
    omega_max = QuadParams().omega_max
    np.testing.assert_array_equal([m.servo1_raw for m in servo], [pwm(w, omega_max) for w in log.omega[:, 0]])
    assert all(1000 < m.servo3_raw < 2000 for m in servo)


def test_truth_file_lists_the_faults_and_scenario(flight) -> None:
    log, path, _, _ = flight
    truth = json.loads(path.with_name("flight.truth.json").read_text())
    assert truth["sysid"] == 7
    assert truth["faults"] == [{"sensor": "pitch", "kind": "abrupt", "magnitude": -0.1, "onset_s": 12.0,
                                "end_s": 20.0}]
    assert truth["scenario"] == log.scenario.to_dict()


def test_the_stream_carries_no_ground_truth(flight) -> None:
    log, _, _, messages = flight
    names = {m.get_type() for m in messages}
    assert names == set(PER_SAMPLE) | {"HEARTBEAT", "SYS_STATUS"}
    roll = np.array([m.roll for m in messages if m.get_type() == "ATTITUDE"])
    assert not np.allclose(roll, log.y_true[:, 1].astype(np.float32))  # measured, noisy values
