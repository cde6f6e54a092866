"""The flight's own evidence gate (models/flight_gate.py): warm-up, the running maximum and what it leaves out,
latched classes, restarts, the window, and the manifest's record."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from quadfdi.models.bundle import DEFAULT_DIR, Bundle
from quadfdi.models.errors import ModelFileError
from quadfdi.models.flight_gate import DEFAULT_FLIGHT_GATE, FlightGate, FlightGateSpec, recorded_flight_gate
from quadfdi.models.pipeline import Pipeline

FEATURES = ("hw0.3_roll", "gyro0.5_roll", "gyro3_roll", "accel0.2_z", "stepscan_z", "gyro0.5_pitch", "gyro0.5_yaw")
ROLL = np.array([0.02, 0.02, 0.9, 0.02, 0.02])  # (none, z, roll, pitch, yaw): the classifier says roll
SPEC = FlightGateSpec((0.8, 1.5, 1.5, 1.5), exclude_s=1.0, warmup_s=1.0, window_s=10.0)  # at 10 Hz: 10, 10, 100


def _scaled(roll: float, hw: float = 0.0) -> np.ndarray:
    """A scaled feature row with the roll gyro residuals at `roll` and the HW roll residual at `hw`."""
    row = np.full(len(FEATURES), 0.1)
    row[0], row[1], row[2] = hw, roll, -roll
    return row


def _roll_counts(gate: FlightGate, roll: float, n: int = 1, latched: frozenset[str] = frozenset()) -> list[bool]:
    """Feed n ticks of that roll residual; per tick whether roll was left as evidence."""
    return [bool(gate.apply(ROLL, _scaled(roll), latched)[2] > 0) for _ in range(n)]


def test_nothing_counts_until_the_flight_has_been_seen_then_what_it_showed_does_not() -> None:
    gate = FlightGate(SPEC, FEATURES, 10.0)
    assert _roll_counts(gate, 5.0, 20) == [False] * 20  # exclude + warm-up: 20 ticks
    assert _roll_counts(gate, 5.0) == [False]  # 5 has been seen: under 1.5 x 5
    assert _roll_counts(gate, 7.4) == [False] and _roll_counts(gate, 7.6) == [True]  # beyond 1.5 x 5
    out = gate.apply(ROLL, _scaled(1.0), frozenset())
    # roll, pitch and yaw go to none; z stays: its factor 0.8 lets its own maximum through
    assert out.tolist() == pytest.approx([0.96, 0.02, 0.0, 0.0, 0.0])


def test_a_step_is_not_held_against_itself_until_exclude_s_has_passed() -> None:
    gate = FlightGate(SPEC, FEATURES, 10.0)
    _roll_counts(gate, 1.0, 30)
    # the step's first tick joins the maximum after 10 more ticks: its eleventh is the first held against it
    assert _roll_counts(gate, 4.0, 12) == [True] * 11 + [False]


def test_the_hw_residual_alone_does_not_pass_the_gate() -> None:
    gate = FlightGate(SPEC, FEATURES, 10.0)
    _roll_counts(gate, 1.0, 30)
    assert gate.apply(ROLL, _scaled(1.0, hw=50.0), frozenset())[2] == 0.0


def test_a_latched_class_is_not_gated_so_its_return_step_can_clear_it() -> None:
    gate = FlightGate(SPEC, FEATURES, 10.0)
    assert _roll_counts(gate, 1.0, 3, latched=frozenset({"roll"})) == [True] * 3
    assert gate.apply(ROLL, _scaled(1.0), frozenset({"pitch"}))[2] == 0.0  # in warm-up, and pitch is not roll


def test_a_restart_warms_up_again_and_keeps_what_the_flight_showed() -> None:
    gate = FlightGate(SPEC, FEATURES, 10.0)
    _roll_counts(gate, 4.0, 30)
    gate.restart()
    assert _roll_counts(gate, 0.1, 20) == [False] * 20
    assert _roll_counts(gate, 5.0) == [False] and _roll_counts(gate, 6.1) == [True]  # 4.0 from before the restart
    gate.restart()
    assert _roll_counts(gate, 100.0, 20) == [False] * 20


def test_the_maximum_forgets_what_is_older_than_its_window() -> None:
    gate = FlightGate(SPEC, FEATURES, 10.0)
    _roll_counts(gate, 4.0, 20)
    _roll_counts(gate, 0.5, 95)
    assert _roll_counts(gate, 2.0) == [False]  # 4.0 still within the last 100 ticks taken in
    _roll_counts(gate, 0.5, 20)
    assert _roll_counts(gate, 3.1) == [True]  # 4.0 is out of the window: 2.0 is the maximum now


def test_an_output_without_kinematic_residuals_is_only_held_by_the_warm_up() -> None:
    gate = FlightGate(SPEC, ("hw0.3_roll", "hw0.3_z"), 10.0)
    assert [bool(gate.apply(ROLL, np.zeros(2), frozenset())[2] > 0) for _ in range(21)] == [False] * 20 + [True]


def test_the_manifest_form_round_trips() -> None:
    assert FlightGateSpec.from_dict(json.loads(json.dumps(SPEC.to_dict()))) == SPEC
    assert recorded_flight_gate({}) is None
    # what a record leaves out takes the default
    assert FlightGateSpec.from_dict({"factors": SPEC.to_dict()["factors"]}) == FlightGateSpec(SPEC.factors)
    assert recorded_flight_gate({"flight_gate": DEFAULT_FLIGHT_GATE.to_dict()}) == DEFAULT_FLIGHT_GATE


@pytest.mark.parametrize("change, says", [
    ({"factors": {"z": 1.0, "roll": 1.0, "pitch": 1.0}}, "flight_gate.factors: must give one factor for each"),
    ({"factors": {"z": -1.0, "roll": 1.0, "pitch": 1.0, "yaw": 1.0}}, "flight_gate.factors.z: must be a number >= 0"),
    ({"factors": {"z": True, "roll": 1.0, "pitch": 1.0, "yaw": 1.0}}, "flight_gate.factors.z: must be a number"),
    ({"exclude_s": "3"}, "flight_gate.exclude_s: must be a number >= 0, not '3'"),
    ({"window_s": 2.0}, "flight_gate.window_s: must exceed exclude_s (3 s)"),
    ({"spread": 1.0}, "flight_gate: must be an object of factors"),
])
def test_a_bad_record_is_a_one_line_model_error(tmp_path: Path, change: dict, says: str) -> None:
    folder = tmp_path / "model"
    shutil.copytree(DEFAULT_DIR, folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["flight_gate"] = {**manifest["flight_gate"], **change}
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelFileError, match="manifest.json: " + says.replace("(", r"\(").replace(")", r"\)")):
        Bundle.load(folder)


def test_the_committed_default_carries_the_default_gate_and_each_vehicle_gets_its_own() -> None:
    bundle = Bundle.load()
    assert recorded_flight_gate(bundle.info) == DEFAULT_FLIGHT_GATE
    pipeline = Pipeline(bundle)
    one, two = pipeline._vehicle(1), pipeline._vehicle(2)
    assert isinstance(one.flight_gate, FlightGate) and one.flight_gate is not two.flight_gate
    del bundle.info["flight_gate"]
    assert Pipeline(bundle)._vehicle(1).flight_gate is None
