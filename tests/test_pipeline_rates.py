"""A stream faster than the model's 10 Hz is decimated with its interval means averaged: a 50 Hz
flight is classified like the same flight at 10 Hz (no false alarm, the same fault found)."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.daemon.demo import demo_scenario
from quadfdi.models.bundle import Bundle
from quadfdi.models.pipeline import Pipeline
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import Scenario
from quadfdi.sim.telemetry import flight_packets


def _events(rate_hz: int, ticks: list | None = None) -> list[tuple[str, str]]:
    base = demo_scenario(30.0)
    scenario = Scenario.from_dict({"duration_s": 30.0, "rate_hz": rate_hz, "seed": 7,
                                   "reference": {"kind": "sines", "amplitude": [1.0, 0.5, 0.5, 0.8],
                                                 "period_s": [40, 55, 35, 60], "phase": [0, 1.0, 2.0, 0.5],
                                                 "offset": [2.0, 0, 0, 0]},
                                   "noise_std": {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003},
                                   "faults": [{"sensor": f.sensor, "kind": f.kind.value, "onset_s": f.onset_s,
                                               "magnitude": f.magnitude} for f in base.faults]})
    pipeline = Pipeline(Bundle.load())
    parser = mavlink.MAVLink(None)
    events = []
    for packet in flight_packets(simulate(scenario)):
        for msg in parser.parse_buffer(packet.data) or ():
            fed = pipeline.feed(msg)
            events += fed.events
            if ticks is not None:
                ticks += [taken.tick for taken in fed.ticks]
    return [(e.event.value, e.fault) for e in events]


def test_fifty_hertz_is_classified_like_ten_hertz() -> None:
    ticks: list = []
    assert _events(50, ticks) == _events(10) == [("fault_detected", "roll")]
    # the model's ticks carry 100 ms means of the inputs, not the last 20 ms sample
    assert np.allclose(np.diff([t.t for t in ticks]), 0.1)


def test_altitude_at_half_the_tick_rate_does_not_apply_and_raises_nothing() -> None:
    scenario = Scenario.from_dict({"duration_s": 30.0, "rate_hz": 10, "seed": 7,
                                   "reference": {"kind": "hover", "offset": [2.0, 0, 0, 0]},
                                   "noise_std": {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003}})
    pipeline, parser, events, n = Pipeline(Bundle.load()), mavlink.MAVLink(None), [], 0
    for packet in flight_packets(simulate(scenario)):
        for msg in parser.parse_buffer(packet.data) or ():
            if msg.get_type() == "ALTITUDE":
                n += 1
                if n % 2:
                    continue  # the vehicle sends ALTITUDE at 5 Hz
            events += pipeline.feed(msg).events
    state = pipeline.vehicles[1]
    assert events == [] and state.classified == 0
    assert state.applicability(10.0).startswith("altitude, control inputs or IMU arrive slower")
