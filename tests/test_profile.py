"""The vehicle profile: saved and read back as TOML or JSON, every bad value one line naming it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from quadfdi.core.profile import (
    AltitudeSource,
    Autopilot,
    Frame,
    InputSource,
    ProfileError,
    ThrustCurve,
    VehicleProfile,
    from_dict,
    load,
    motors_of,
    save,
    to_dict,
)

ARDUPILOT = VehicleProfile.of_frame(Frame.X, autopilot=Autopilot.ARDUPILOT, altitude=AltitudeSource.HIGHRES_IMU,
                                    inputs=InputSource.SERVO_OUTPUT_RAW, arm_m=1.0, yaw_m=1.0, gap_s=2.0,
                                    thrust=ThrustCurve(1100, 1900, 0.15, 0.95, 0.65, 1.0))


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_a_profile_reads_back_as_it_was_saved(tmp_path: Path, suffix: str) -> None:
    path = save(ARDUPILOT, tmp_path / f"vehicle{suffix}")
    assert load(path) == ARDUPILOT
    assert load(save(VehicleProfile(), tmp_path / f"default{suffix}")) == VehicleProfile()


def test_the_ardupilot_frames_follow_ap_motors_matrix() -> None:
    """QUAD/PLUS: motor 1 right, 2 left (counter-clockwise), 3 front, 4 back; QUAD/X: 1 front right, 2 back left
    (counter-clockwise), 3 front left, 4 back right."""
    plus = {m.output: (m.roll, m.pitch, m.yaw) for m in motors_of(Frame.ARDUPILOT_PLUS)}
    assert plus == {1: (-1.0, 0.0, 1.0), 2: (1.0, 0.0, 1.0), 3: (0.0, 1.0, -1.0), 4: (0.0, -1.0, -1.0)}
    x = {m.output: (round(m.roll, 3), round(m.pitch, 3), m.yaw) for m in motors_of(Frame.X)}
    assert x == {1: (-0.707, 0.707, 1.0), 2: (0.707, -0.707, 1.0), 3: (0.707, 0.707, -1.0), 4: (-0.707, -0.707, -1.0)}


def test_changing_the_frame_brings_its_motors() -> None:
    assert VehicleProfile().with_changes(frame="x").motors == motors_of(Frame.X)
    assert VehicleProfile().with_changes(frame=None, gap_s=3.0) == VehicleProfile(gap_s=3.0)
    wired = VehicleProfile.of_frame(Frame.X).with_changes(motors=motors_of(Frame.X, {1: 5, 2: 6, 3: 7, 4: 8}))
    assert [m.output for m in wired.with_changes(frame="h").motors] == [5, 6, 7, 8]  # the servo channels stay


@pytest.mark.parametrize(("change", "message"), [
    ({"altitude": "baro"}, "altitude must be one of altitude, global_position_int"),
    ({"colour": "red"}, "unknown key 'colour'"),
    ({"gap_s": 0}, "gap_s must be a number from 0.05 to 3600, got 0"),
    ({"gap_s": "1"}, "gap_s must be a number"),
    ({"thrust": {"pwm_min": 2000, "pwm_max": 1000}}, "thrust.pwm_min 2000 and pwm_max 1000"),
    ({"thrust": {"expo": 1.5}}, "thrust.expo 1.5: need 0 to 1"),
    ({"thrust": {"volts": 12}}, "unknown key thrust.volts"),
    ({"motors": [{"output": 1, "roll": 0, "pitch": 0, "yaw": 1}]}, "motors must list 4 motors"),
    ({"motors": [{"output": 1, "roll": 0, "pitch": 0, "yaw": 1}] * 4}, "drive the same servo channel twice"),
    ({"motors": [{"output": 17, "roll": 0, "pitch": 0, "yaw": 1}] * 4}, "servo channel 1-16, got 17"),
    ({"format": "quadfdi-profile/9"}, "format 'quadfdi-profile/9'"),
])
def test_a_bad_profile_is_one_line_naming_the_key(tmp_path: Path, change: dict, message: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({**to_dict(VehicleProfile()), **change}))
    with pytest.raises(ProfileError) as info:
        load(path)
    assert message in str(info.value) and str(path) in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(("name", "content", "message"), [
    ("missing.toml", None, "no such file"),
    ("broken.toml", "autopilot = ", "not valid TOML"),
    ("broken.json", "{", "not valid JSON"),
    ("list.json", "[1]", "expected a table of settings"),
])
def test_an_unreadable_profile_file_is_one_line(tmp_path: Path, name: str, content: str | None, message: str) -> None:
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    with pytest.raises(ProfileError, match=message):
        load(path)


def test_a_partial_profile_takes_the_defaults_for_the_rest() -> None:
    assert from_dict({"frame": "x", "gap_s": 2}) == VehicleProfile.of_frame(Frame.X, gap_s=2.0)
