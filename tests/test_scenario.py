"""Scenario files: the issue's example is accepted as written; wrong files get one precise line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from conftest import EXAMPLE_SCENARIO
from quadfdi.sim.controller import Switching
from quadfdi.sim.errors import ScenarioError
from quadfdi.sim.faults import FaultKind
from quadfdi.sim.references import ReferenceKind
from quadfdi.sim.scenario import GyroSampling, PlantKind, Scenario, build_scenario, load_scenario


def test_the_issue_example_is_accepted(example_file: Path) -> None:
    sc = load_scenario(example_file)
    assert sc.duration_s == 120 and sc.rate_hz == 10 and sc.seed == 3 and sc.plant is PlantKind.FULL
    assert sc.switching is Switching.SAT
    assert sc.reference.kind is ReferenceKind.SINES
    assert sc.reference.amplitude == (1.0, 0.5, 0.5, 0.8)
    assert sc.reference.period_s == (40, 55, 35, 60)
    assert sc.reference.offset == (2.0, 0, 0, 0)
    assert (sc.noise_std.z, sc.noise_std.roll, sc.noise_std.gyro) == (0.01, 0.003, 0.0)
    assert (sc.wind.force_std_n, sc.wind.torque_std_nm, sc.wind.corr_time_s) == (0.2, 0.002, 2.0)
    (fault,) = sc.faults
    assert (fault.sensor, fault.kind, fault.onset_s, fault.magnitude, fault.end_s) == \
        ("roll", FaultKind.ABRUPT, 40.0, 0.1, None)


def test_round_trip_through_json(example_file: Path) -> None:
    sc = load_scenario(example_file)
    assert Scenario.from_dict(json.loads(json.dumps(sc.to_dict()))) == sc


def test_round_trip_of_the_airframe_telemetry_and_per_axis_imu_noise() -> None:
    data = {"duration_s": 10, "airframe": {"mass_kg": 2.0, "drag_n_s_m": [0.1, 0.2, 0.3]},
            "noise_std": {"gyro": [0.001, 0.002, 0.003], "accel": 0.01},
            "telemetry": {"gyro": "sample", "accel_drag": False, "input_delay_ticks": 2, "sensor_delay_ticks": 1}}
    sc = Scenario.from_dict(data)
    assert (sc.airframe.m, sc.airframe.kx, sc.airframe.kz, sc.airframe.ix) == (2.0, 0.1, 0.3, 8.1e-3)
    assert sc.noise_std.gyro == (0.001, 0.002, 0.003) and sc.noise_std.accel == 0.01
    assert sc.telemetry.gyro is GyroSampling.SAMPLE and sc.telemetry.accel_drag is False
    assert (sc.telemetry.input_delay_ticks, sc.telemetry.sensor_delay_ticks) == (2, 1)
    assert Scenario.from_dict(json.loads(json.dumps(sc.to_dict()))) == sc


def test_omitted_noise_and_wind_default_to_zero() -> None:
    sc = Scenario.from_dict({"duration_s": 10})
    assert sc.reference.kind is ReferenceKind.PAPER
    assert all(v == 0.0 for v in vars(sc.noise_std).values())
    assert sc.wind.force_std_n == 0.0 and sc.wind.torque_std_nm == 0.0 and sc.faults == ()
    assert sc.telemetry.gyro is GyroSampling.MEAN and sc.telemetry.accel_drag is True
    assert sc.telemetry.input_delay_ticks == sc.telemetry.sensor_delay_ticks == 0


def _bad(mutate) -> dict:
    data = json.loads(EXAMPLE_SCENARIO)
    mutate(data)
    return data


BAD_FILES = [
    (lambda d: d.pop("duration_s"), "duration_s: missing"),
    (lambda d: d.update(duration_s=0), "duration_s: must be > 0, got 0"),
    (lambda d: d.update(duration_s="long"), "duration_s: must be a number, got a string"),
    (lambda d: d.update(rate_hz=5), "rate_hz: must be >= 10, got 5"),
    (lambda d: d.update(rate_hz=500), "rate_hz: must be <= 100, got 500"),
    (lambda d: d.update(seed=-1), "seed: must be a non-negative integer, got -1"),
    (lambda d: d.update(plant="fancy"), "plant: must be one of 'full', 'simplified', got 'fancy'"),
    (lambda d: d.update(switching="tanh"), "switching: must be one of 'sat', 'sign', got 'tanh'"),
    (lambda d: d.update(colour="red"), "colour: unknown field"),
    (lambda d: d["reference"].update(kind="circle"), "reference.kind: must be one of"),
    (lambda d: d["reference"].pop("period_s"), "reference.period_s: missing (kind 'sines' needs it)"),
    (lambda d: d["reference"].update(amplitude=[1, 2]), "reference.amplitude: must be a list of 4 numbers"),
    (lambda d: d["reference"].update(period_s=[40, 0, 35, 60]), "reference.period_s[1]: must be > 0, got 0"),
    (lambda d: d["reference"].update(bandwidth_hz=[1, 1, 1, 1]),
     "reference.bandwidth_hz: does not apply to kind 'sines'"),
    (lambda d: d.update(reference={"kind": "steps", "steps": [[0, 1, 0, 0, 0], [-1, 1, 0, 0, 0]]}),
     "reference.steps[1][0]: step times must not decrease"),
    (lambda d: d["noise_std"].update(roll=-0.1), "noise_std.roll: must be >= 0, got -0.1"),
    (lambda d: d["noise_std"].update(baro=0.1), "noise_std.baro: unknown field"),
    (lambda d: d["wind"].update(corr_time_s=0), "wind.corr_time_s: must be > 0, got 0"),
    (lambda d: d.update(faults={}), "faults: must be a list, got an object"),
    (lambda d: d["faults"][0].update(sensor="rol"), "faults[0].sensor: must be one of z, roll"),
    (lambda d: d["faults"][0].update(kind="explode"), "faults[0].kind: must be one of"),
    (lambda d: d["faults"][0].update(onset_s=-1), "faults[0].onset_s: must be >= 0, got -1"),
    (lambda d: d["faults"][0].update(onset_s=500), "faults[0].onset_s: must be <= 120, got 500"),
    (lambda d: d["faults"][0].update(end_s=30), "faults[0].end_s: must be > 40, got 30"),
    (lambda d: d["faults"][0].pop("magnitude"), "faults[0].magnitude: missing"),
    (lambda d: d["faults"][0].update(kind="loss"), "faults[0].kind: 'loss' is for motor1..motor4"),
    (lambda d: d["faults"][0].update(sensor="motor2"), "faults[0].kind: motor faults are kind 'loss'"),
    (lambda d: d["faults"][0].update(kind="intermittent"),
     "faults[0].period_s: missing (kind 'intermittent' needs it)"),
    (lambda d: d["faults"][0].update(period_s=2), "faults[0].period_s: does not apply to kind 'abrupt'"),
    (lambda d: d["faults"].append({"sensor": "motor1", "kind": "loss", "onset_s": 1, "magnitude": 1.5}),
     "faults[1].magnitude: must be <= 1, got 1.5"),
    (lambda d: d["faults"][0].update(magnitude=float("nan")), "faults[0].magnitude: must be finite"),
    (lambda d: d.update(airframe={"mass_kg": -1}), "airframe.mass_kg: must be > 0, got -1"),
    (lambda d: d.update(airframe={"arm_m": 0}), "airframe.arm_m: must be > 0, got 0"),
    (lambda d: d.update(airframe={"inertia_kg_m2": [0.01, 0.01]}),
     "airframe.inertia_kg_m2: must be a list of 3 numbers (x, y, z body axes)"),
    (lambda d: d.update(airframe={"inertia_kg_m2": [0.01, "big", 0.02]}),
     "airframe.inertia_kg_m2[1]: must be a number, got a string"),
    (lambda d: d.update(airframe={"drag_n_s_m": [0.1, -0.1, 0]}), "airframe.drag_n_s_m[1]: must be >= 0, got -0.1"),
    (lambda d: d.update(airframe={"wingspan_m": 1}), "airframe.wingspan_m: unknown field"),
    (lambda d: d.update(airframe={"mass_kg": 9}),
     "airframe: the rotors cannot lift it: 4 thrust_coeff max_rotor_speed^2 = 77.8 N <= mass g = 88.3 N"),
    (lambda d: d["noise_std"].update(gyro=[0.1, 0.1]), "noise_std.gyro: must be a number or a list of 3 numbers"),
    (lambda d: d["noise_std"].update(accel=[0, -1, 0]), "noise_std.accel[1]: must be >= 0, got -1"),
    (lambda d: d.update(telemetry={"gyro": "median"}), "telemetry.gyro: must be one of 'mean', 'sample', got 'median'"),
    (lambda d: d.update(telemetry={"accel_drag": "yes"}), "telemetry.accel_drag: must be true or false, got 'yes'"),
    (lambda d: d.update(telemetry={"input_delay_ticks": 1.5}),
     "telemetry.input_delay_ticks: must be an integer from 0 to 10, got 1.5"),
    (lambda d: d.update(telemetry={"sensor_delay_ticks": -1}),
     "telemetry.sensor_delay_ticks: must be an integer from 0 to 10, got -1"),
    (lambda d: d.update(telemetry={"lag": 1}), "telemetry.lag: unknown field"),
]


@pytest.mark.parametrize("mutate,message", BAD_FILES, ids=[m for _, m in BAD_FILES])
def test_bad_files_are_rejected_with_the_field_and_problem(tmp_path: Path, mutate, message: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(_bad(mutate)))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    text = str(info.value)
    assert text.startswith(f"{path}: ") and message in text and "\n" not in text


def test_not_json_and_not_an_object(tmp_path: Path) -> None:
    path = tmp_path / "broken.json"
    path.write_text('{"duration_s": 10,,}')
    with pytest.raises(ScenarioError, match=r"broken.json: not valid JSON: line 1 column 19: Expecting property name"):
        load_scenario(path)
    path.write_text("[1, 2]")
    with pytest.raises(ScenarioError, match=r"top level: must be a JSON object, got a list"):
        load_scenario(path)
    with pytest.raises(ScenarioError, match=r"missing.json: cannot read"):
        load_scenario(tmp_path / "missing.json")


def test_command_line_values_lay_over_the_file(example_file: Path) -> None:
    sc = build_scenario(example_file, duration=60, noise={"gyro": 0.01},
                        faults=[{"sensor": "z", "kind": "drift", "onset_s": 5, "magnitude": 0.01}])
    assert sc.duration_s == 60 and sc.noise_std.gyro == 0.01 and sc.noise_std.z == 0.01
    assert [f.sensor for f in sc.faults] == ["roll", "z"]
    assert build_scenario(reference="hover").reference.kind is ReferenceKind.HOVER
