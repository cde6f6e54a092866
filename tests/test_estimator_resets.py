"""An estimator reset the autopilot announces (ArduPilot's in-flight yaw alignment, a lane switch) restarts the
model's history: the angle jump that follows is the estimator's, not a sensor fault."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from quadfdi.core.profile import ARDUPILOT_RESETS, Autopilot, ProfileError, VehicleProfile, dumps, from_dict
from quadfdi.models.align import Aligner


def _decoded(msg, component: int = mavlink.MAV_COMP_ID_AUTOPILOT1):
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=component)
    return mav.parse_buffer(msg.pack(mav))[0]


def _attitude(ms: int):
    return _decoded(mavlink.MAVLink_attitude_message(ms, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0))


def _text(text: str, component: int = mavlink.MAV_COMP_ID_AUTOPILOT1):
    return _decoded(mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, text.encode()), component)


def _resets(profile: VehicleProfile, messages: list) -> list[bool]:
    aligner = Aligner(profile)
    return [tick.reset for m in messages for tick in aligner.feed(m)]


ARDUPILOT = VehicleProfile(autopilot=Autopilot.ARDUPILOT, estimator_resets=ARDUPILOT_RESETS)


def test_an_announced_yaw_alignment_restarts_the_history() -> None:
    stream = [_attitude(1000), _attitude(1020), _text("EKF3 IMU0 MAG0 in-flight yaw alignment complete"),
              _attitude(1040), _attitude(1060)]
    assert _resets(ARDUPILOT, stream) == [True, False, True, False]
    aligner = Aligner(ARDUPILOT)
    for m in stream:
        aligner.feed(m)
    assert aligner.stats(1).estimator_resets == 1


def test_other_texts_other_components_and_profiles_without_phrases_change_nothing() -> None:
    quiet = [_attitude(1000), _text("Mission: 2 WP"), _attitude(1020),
             _text("EKF3 lane switch 1", component=mavlink.MAV_COMP_ID_ONBOARD_COMPUTER), _attitude(1040)]
    assert _resets(ARDUPILOT, quiet) == [True, False, False]
    announced = [_attitude(1000), _text("EKF3 lane switch 1"), _attitude(1020)]
    assert _resets(VehicleProfile(), announced) == [True, False]


def test_the_phrases_travel_in_the_profile_file() -> None:
    again = from_dict(json.loads(dumps(ARDUPILOT)))
    assert again.estimator_resets == ARDUPILOT_RESETS
    assert "estimator_resets = [" in dumps(ARDUPILOT, toml=True)
    with pytest.raises(ProfileError, match="estimator_resets must be a list"):
        from_dict({"estimator_resets": "yaw reset"})
    with pytest.raises(ProfileError, match="estimator_resets must be a list"):
        from_dict({"estimator_resets": ["", "x"]})


H01 = Path(__file__).resolve().parents[1].parent / "shared" / "sitl-logs" / "healthy" / "h01.tlog"


@pytest.mark.skipif(not H01.is_file(), reason=f"ArduPilot SITL log not found at {H01}")
def test_an_ardupilot_survey_proposes_the_ekf_phrases() -> None:
    from quadfdi.daemon.survey import survey

    assert survey([H01]).profile.estimator_resets == ARDUPILOT_RESETS
