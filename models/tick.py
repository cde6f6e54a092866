"""The value that flows from the telemetry aligner into the detector: one model tick.

A tick is timed by ATTITUDE's time_boot_ms and carries the latest altitude, control inputs and
IMU held to that instant (and the latest compass reading and GPS altitude, with their ages).
Channel orders follow quadfdi.sim.plant: outputs (z, roll, pitch, yaw), inputs (u_z, u_phi,
u_theta, u_psi).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Tick:
    """One aligned sample of one vehicle."""

    sysid: int
    t: float  # flight time, s, from ATTITUDE.time_boot_ms
    y: np.ndarray  # (4,) measured z (m, up), roll, pitch, yaw (rad; yaw unwrapped, continuous)
    gyro: np.ndarray  # (3,) Euler angle rates roll', pitch', yaw' (rad/s; body rates converted where the profile says)
    accel: np.ndarray  # (3,) specific force, FRD body (m/s^2); NaN where the vehicle sends no IMU
    u: np.ndarray  # (4,) u_z (N), u_phi, u_theta, u_psi (N m); NaN where no control stream
    reset: bool = False  # first tick after a start, gap or reboot: model state must restart here
    held: bool = False  # the altitude, inputs or IMU did not arrive since the previous tick (lost): held over
    #: (4,) the latest compass reading, body FRD (any unit: only its direction is used), and its age at this tick
    #: (s, on the ATTITUDE clock: since the tick before it arrived); None or NaN where the vehicle sends none.
    compass: np.ndarray | None = None
    #: (2,) the latest GPS altitude (m above mean sea level, a 3D fix's) and its age at this tick (s, as the compass's);
    #: None where the vehicle sends none.
    gps: np.ndarray | None = None
