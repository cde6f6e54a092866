"""The default model through the one pipeline: each fault class isolated, a healthy flight quiet."""

from __future__ import annotations

import pytest

from quadfdi.models.dataset import Family, make_flight
from quadfdi.models.detector import Detector, resolve
from quadfdi.models.evaluate import run_flight
from quadfdi.sim.faults import FaultKind


@pytest.fixture(scope="module")
def detector() -> Detector:
    return resolve()


@pytest.mark.parametrize("sensor", ["z", "roll", "pitch", "yaw"])
def test_an_abrupt_fault_of_each_class_is_isolated(detector: Detector, sensor: str):
    spec = make_flight(4242, Family.SINES, 45.0, sensor, FaultKind.ABRUPT, 0.1, onset=25.0)
    result = run_flight(detector, spec)
    assert result.isolated, result
    assert result.false_alarms == 0 and result.wrong_sensor_alarms == 0
    assert result.delay_s is not None and result.delay_s <= 1.0


def test_a_fault_free_flight_raises_nothing(detector: Detector):
    spec = make_flight(4243, Family.STEPS, 300.0, None, None, 0.0)
    assert run_flight(detector, spec).false_alarms == 0
