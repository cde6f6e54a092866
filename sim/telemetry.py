"""A flown scenario as the MAVLink 2 stream a flight controller would send (common dialect).

Per sample, in this order (ATTITUDE last, so that it completes the sample):
    ALTITUDE            altitude_relative = altitude_monotonic = altitude_local = measured Z (m, up)
    GLOBAL_POSITION_INT relative_alt = measured Z in mm; lat/lon/vx/vy/vz from the true NED motion
    HIGHRES_IMU         specific force (FRD, m/s^2) and gyro (rad/s), interval means (the gyro an instantaneous
                        sample if the scenario says so); pressure_alt = Z
    ACTUATOR_CONTROL_TARGET group 0: controls[0..3] = U_phi, U_theta, U_psi (N m), U_z (N)
    SERVO_OUTPUT_RAW    servo1..4 = 1000 + 1000 * Omega_i / Omega_max (us), motors 1..4
    ATTITUDE            measured roll, pitch, yaw (wrapped to [-pi, pi)) and gyro rates
and HEARTBEAT (MAV_TYPE_QUADROTOR) and SYS_STATUS at the first sample and then once per second.

ACTUATOR_CONTROL_TARGET in SI units is this project's convention, not PX4's normalised [-1, 1];
the values are the MEAN of the inputs applied over the sample interval (instantaneous samples of
a switching controller alias). The scenario's `telemetry` block may report the inputs and the
measured angles and altitude whole samples late (see sim/run.py). time_boot_ms is the flight time.
Nothing in the stream is ground truth: that goes to the `.truth.json` file beside a tlog.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from .run import FlightLog

COMPONENT_ID = 1
#: Where the simulated flight takes off (lat, lon in degrees; ground altitude AMSL in m).
HOME = (47.397742, 8.545594, 488.0)
#: HIGHRES_IMU fields this stream fills: acc x/y/z, gyro x/y/z, pressure_alt.
IMU_FIELDS_UPDATED = 0b111111 | 2048
_EARTH_RADIUS_M = 6378137.0
_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)


@dataclass(frozen=True)
class Packet:
    """One encoded MAVLink message and the flight time it belongs to."""

    t: float
    name: str
    data: bytes


class _Capture:
    """pymavlink's MAVLink.send writes to a file (and numbers the packets); keep the bytes."""

    def __init__(self) -> None:
        self.data = b""

    def write(self, data: bytes) -> None:
        self.data = data


def wrap_angle(a: float) -> float:
    """Angle in [-pi, pi), as ATTITUDE reports yaw."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def pwm(omega: float, omega_max: float) -> int:
    """SERVO_OUTPUT_RAW value for a rotor speed: linear, 1000 us stopped to 2000 us at Omega_max."""
    return int(round(1000.0 + 1000.0 * min(max(omega / omega_max, 0.0), 1.0)))


def flight_packets(log: FlightLog, sysid: int = 1) -> Iterator[Packet]:
    """Every packet of the flight's stream in sending order (see the module docstring)."""
    omega_max = log.scenario.airframe.omega_max
    mav = mavlink.MAVLink(_Capture(), srcSystem=sysid, srcComponent=COMPONENT_ID)
    lat0 = math.radians(HOME[0])
    last_second = -1
    for k in range(log.n):
        t = float(log.t[k])
        ms = int(round(t * 1000.0))
        us = ms * 1000
        if ms // 1000 != last_second:
            last_second = ms // 1000
            yield _pack(mav, t, mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC,
                mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED, 0,
                mavlink.MAV_STATE_ACTIVE, 3))
            yield _pack(mav, t, mavlink.MAVLink_sys_status_message(
                _SENSORS, _SENSORS, _SENSORS, 0, 16000, -1, -1, 0, 0, 0, 0, 0, 0))
        z, roll, pitch, yaw = (float(v) for v in log.y_meas[k])
        yaw = wrap_angle(yaw)
        p, q, r = (float(v) for v in log.gyro[k])
        north, east, _ = log.pos_ned[k]
        vn, ve, vd = log.vel_ned[k]
        u_z, u_phi, u_theta, u_psi = (float(v) for v in log.u[k])
        yield _pack(mav, t, mavlink.MAVLink_altitude_message(
            us, z, HOME[2] + z, z, z, -1000.0, -1.0))
        yield _pack(mav, t, mavlink.MAVLink_global_position_int_message(
            ms, int(round((HOME[0] + math.degrees(north / _EARTH_RADIUS_M)) * 1e7)),
            int(round((HOME[1] + math.degrees(east / (_EARTH_RADIUS_M * math.cos(lat0)))) * 1e7)),
            int(round((HOME[2] + z) * 1000.0)), int(round(z * 1000.0)),
            _cm(vn), _cm(ve), _cm(vd), int(round(math.degrees(yaw) * 100.0)) % 36000))
        ax, ay, az = (float(v) for v in log.accel[k])
        yield _pack(mav, t, mavlink.MAVLink_highres_imu_message(
            us, ax, ay, az, p, q, r, 0.0, 0.0, 0.0, 0.0, 0.0, z, 0.0, IMU_FIELDS_UPDATED))
        yield _pack(mav, t, mavlink.MAVLink_actuator_control_target_message(
            us, 0, [u_phi, u_theta, u_psi, u_z, 0.0, 0.0, 0.0, 0.0]))
        yield _pack(mav, t, mavlink.MAVLink_servo_output_raw_message(
            us % (1 << 32), 0, *(pwm(float(w), omega_max) for w in log.omega[k]), 0, 0, 0, 0))
        yield _pack(mav, t, mavlink.MAVLink_attitude_message(ms, roll, pitch, yaw, p, q, r))


def _cm(v: float) -> int:
    return int(np.clip(round(v * 100.0), -32768, 32767))


def _pack(mav: mavlink.MAVLink, t: float, msg: mavlink.MAVLink_message) -> Packet:
    mav.send(msg)
    return Packet(t, msg.get_type(), mav.file.data)
