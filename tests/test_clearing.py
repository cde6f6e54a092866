"""A fault clears when the sensor steps back, not when its step has merely left the residual windows."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.models.bundle import Bundle
from quadfdi.models.pipeline import Pipeline
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import QUICK_REFERENCES, Scenario
from quadfdi.sim.telemetry import flight_packets


def _events(sensor: str, end_s: float | None, bundle: Bundle | None = None) -> list[tuple[float, str, str]]:
    fault = {"sensor": sensor, "kind": "abrupt", "onset_s": 20.0, "magnitude": 0.1}
    if end_s is not None:
        fault["end_s"] = end_s
    scenario = Scenario.from_dict({"duration_s": 70.0, "rate_hz": 10, "seed": 5, "reference": QUICK_REFERENCES["sines"],
                                   "noise_std": {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003},
                                   "wind": {"force_std_n": 0.2, "torque_std_nm": 0.002, "corr_time_s": 2.0},
                                   "faults": [fault]})
    pipeline, parser, events = Pipeline(bundle or Bundle.load()), mavlink.MAVLink(None), []
    for packet in flight_packets(simulate(scenario)):
        for msg in parser.parse_buffer(packet.data) or ():
            events += pipeline.feed(msg).events
    return [(e.t, e.event.value, e.fault) for e in events]


@pytest.mark.parametrize("sensor", ["roll", "yaw", "z"])
def test_an_offset_that_goes_away_is_cleared_when_it_goes(sensor: str) -> None:
    events = _events(sensor, end_s=45.0)
    assert [(kind, fault) for _, kind, fault in events] == [("fault_detected", sensor), ("fault_cleared", sensor)]
    assert 20.0 <= events[0][0] <= 21.0 and 45.0 <= events[1][0] <= 46.0


def test_an_offset_that_stays_is_never_announced_as_ok() -> None:
    assert [(kind, fault) for _, kind, fault in _events("roll", end_s=None)] == [("fault_detected", "roll")]


def test_a_watched_model_clears_the_fault_the_vehicle_flew() -> None:
    # A calibration watch (what a `train --from-logs` model records) on the default, with the spread of the
    # default's own fault-free training flights (bench/stamp_calibration.py). The roll offset makes the autopilot
    # fly a false tilt, which spreads the altitude residual to ~4x; judged on those ticks, the vehicle was
    # "out of calibration" when the sensor stepped back, and the fault was never cleared.
    bundle = Bundle.load()
    bundle.info["calibration_median"] = {"accel2_z": 0.0419, "gyro3raw_roll": 0.00199, "gyro3raw_pitch": 0.00182,
                                         "gyro3raw_yaw": 0.00201}
    events = _events("roll", end_s=45.0, bundle=bundle)
    assert [(kind, fault) for _, kind, fault in events] == [("fault_detected", "roll"), ("fault_cleared", "roll")]
    assert 45.0 <= events[1][0] <= 46.0
