"""A real autopilot's ATTITUDE rates are body rates: the aligner turns them into the Euler angle rates the
model integrates (this project's simulator already reports those), so its gyro integrates to its angles."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from quadfdi.core.profile import Autopilot, VehicleProfile
from quadfdi.models.align import Aligner, euler_rates

SITL_LOGS = Path(__file__).resolve().parents[1].parent / "shared" / "sitl-logs"
H03 = SITL_LOGS / "healthy" / "h03.tlog"


def _attitude(roll: float, pitch: float, p: float, q: float, r: float):
    mav = mavlink.MAVLink(None, srcSystem=1)
    msg = mavlink.MAVLink_attitude_message(1000, roll, pitch, 0.3, p, q, r)
    return mav.parse_buffer(msg.pack(mav))[0]


def test_euler_rates_of_a_yawing_tilted_vehicle() -> None:
    roll, pitch, r = 0.2, 0.5, 1.0
    d_roll, d_pitch, d_yaw = euler_rates(roll, pitch, 0.0, 0.0, r)
    assert d_roll == pytest.approx(math.tan(pitch) * math.cos(roll) * r)
    assert d_pitch == pytest.approx(-math.sin(roll) * r)
    assert d_yaw == pytest.approx(math.cos(roll) / math.cos(pitch) * r)
    assert euler_rates(0.0, 0.0, 0.1, 0.2, 0.3) == pytest.approx((0.1, 0.2, 0.3))


def test_the_profile_says_which_rates_arrive() -> None:
    assert not VehicleProfile().body_rates
    assert VehicleProfile(autopilot=Autopilot.ARDUPILOT).body_rates
    msg = _attitude(0.2, 0.5, 0.0, 0.0, 1.0)
    (sim_tick,) = Aligner(VehicleProfile()).feed(msg)
    (ap_tick,) = Aligner(VehicleProfile(autopilot=Autopilot.ARDUPILOT)).feed(msg)
    assert sim_tick.gyro == pytest.approx([0.0, 0.0, 1.0], abs=1e-6)
    assert ap_tick.gyro == pytest.approx(euler_rates(0.2, 0.5, 0.0, 0.0, 1.0), abs=1e-6)


@pytest.mark.skipif(not H03.is_file(), reason=f"ArduPilot SITL log not found at {H03}")
def test_ardupilot_gyro_integrates_to_its_attitude_in_hard_turns() -> None:
    """h03 pitches to 0.5 rad while yawing at 1.2 rad/s; taken as Euler rates, the body rates left 3 s
    windows 0.38 rad (99th percentile) off the roll angle; converted, they integrate to it within 0.02."""
    from quadfdi.daemon.sources import controlled_flights
    from quadfdi.daemon.survey import survey

    profile = survey([H03]).profile
    assert profile.body_rates
    (flight,) = controlled_flights(H03, profile=profile).values()
    air = (flight.t > 60.0) & (flight.t < 240.0)
    t, angles, rates = flight.t[air], flight.y[air, 1:], flight.gyro[air]
    dt = np.diff(t)
    integral = np.vstack([np.zeros(3), np.cumsum(0.5 * (rates[1:] + rates[:-1]) * dt[:, None], axis=0)])
    error = angles - angles[0] - integral
    n = int(round(3.0 / np.median(dt)))
    window = np.abs(error[n:] - error[:-n])
    assert np.percentile(window[:, :2], 99) < 0.02  # roll, pitch
    assert np.percentile(window[:, 2], 99) < 0.05  # yaw: the EKF's heading corrections from the compass
