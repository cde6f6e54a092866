"""The one detector configuration: the profile's precedence (option > --profile > a replayed run's settings >
the model's profile.json > the simulator's) and the model a replayed run's settings bring."""

from __future__ import annotations

from pathlib import Path

import pytest

from quadfdi.core.profile import Frame, ProfileError, VehicleProfile, save, to_dict
from quadfdi.models.bundle import DEFAULT_DIR
from quadfdi.models.detector import SETTINGS_FORMAT, recorded_settings, resolve


def _recorded(model: str = "default", **profile: object) -> dict:
    return {"format": SETTINGS_FORMAT, "model": model, "profile": to_dict(VehicleProfile(**profile))}


def test_the_profile_precedence(tmp_path: Path) -> None:
    given = save(VehicleProfile(gap_s=3.0, stale_s=0.7), tmp_path / "v.toml")
    assert resolve().profile == VehicleProfile()  # the default model has no profile.json: the simulator's
    assert resolve(recorded=_recorded(gap_s=2.0)).profile.gap_s == 2.0
    assert resolve(profile_file=given, recorded=_recorded(gap_s=2.0)).profile.gap_s == 3.0
    both = resolve(profile_file=given, options={"gap_s": 4.0, "frame": None}, recorded=_recorded(gap_s=2.0))
    assert (both.profile.gap_s, both.profile.stale_s, both.profile.frame) == (4.0, 0.7, Frame.PLUS)
    with pytest.raises(ProfileError, match="not a profile option: colour"):
        resolve(options={"colour": "red"})


def test_a_replayed_runs_model_is_used_where_it_is_still_at_hand(tmp_path: Path) -> None:
    assert resolve(recorded=_recorded(str(DEFAULT_DIR))).model == str(DEFAULT_DIR)
    assert resolve(recorded=_recorded(str(tmp_path / "gone"))).model == "default"
    assert resolve(recorded=_recorded()).model == "default"
    other = resolve(recorded={**_recorded(str(tmp_path / "gone")), "model_digest": "0" * 16})
    assert other.differences(other.settings() | {"model_digest": "0" * 16, "model": "elsewhere/"}) == [
        "recorded with model elsewhere/, replayed with default: events may differ"]


def test_a_replay_with_other_settings_than_the_recorded_says_which() -> None:
    recorded = _recorded(gap_s=2.0)
    assert resolve(recorded=recorded).differences(recorded) == []
    changed = resolve(options={"gap_s": 3.0, "frame": "x"}, recorded=recorded)
    assert changed.differences(recorded) == [
        "replayed with other settings than the live run's (frame, motors, gap_s): events may differ"]


@pytest.mark.parametrize(("metadata", "message"), [
    ({"quadfdi.detector": {"settings": "{"}}, "not valid JSON"),
    ({"quadfdi.detector": {"settings": '{"format": "quadfdi-detector/1", "model": 5, "profile": {}}'}},
     "damaged: model is 5"),
    ({"quadfdi.detector": {"settings": '{"format": "quadfdi-detector/1", "model": "m", "profile": []}'}},
     "damaged: profile is"),
    ({"quadfdi.detector": {"settings": '{"format": "quadfdi-detector/9"}'}}, "of another format"),
])
def test_bad_recorded_settings_are_one_line(metadata: dict, message: str) -> None:
    with pytest.raises(ProfileError, match=message):
        recorded_settings(metadata)
    assert recorded_settings({}) is None
