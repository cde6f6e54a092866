"""The default model under noise unlike the example's (issue 12's "Why"): fault-free 120 s `sines`
flights in calm air, as `quadfdi sim --reference sines --duration 120 --noise ...` flies them.
Equal angle noise of 0.003 or 0.006 rad raises no alarm; the three other cases raised 19 with the
committed default, trained on the example's noise, until its flight gate (models/flight_gate.py), which
holds each class to what the flight itself has shown: none now."""

from __future__ import annotations

import pytest

from quadfdi.models.dataset import FlightSpec
from quadfdi.models.detector import resolve
from quadfdi.models.evaluate import run_flight
from quadfdi.sim.scenario import build_scenario

CASES = [
    pytest.param({"z": 0.01, "roll": 0.003, "pitch": 0.0, "yaw": 0.0}, id="roll 0.003, pitch and yaw noiseless"),
    pytest.param({"z": 0.01, "roll": 0.001, "pitch": 0.001, "yaw": 0.001}, id="angles 0.001"),
    pytest.param({"z": 0.03, "roll": 0.003, "pitch": 0.003, "yaw": 0.003}, id="altitude 0.03"),
    pytest.param({"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003}, id="equal angles 0.003"),
    pytest.param({"z": 0.01, "roll": 0.006, "pitch": 0.006, "yaw": 0.006}, id="equal angles 0.006"),
]


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("noise", CASES)
def test_the_default_model_under_other_noise_raises_no_alarm(noise: dict[str, float], seed: int) -> None:
    scenario = build_scenario(reference="sines", duration=120.0, seed=seed, noise=noise)
    result = run_flight(resolve(None), FlightSpec(scenario, None, None, 0.0, 0.0))
    assert result.false_alarms == 0
