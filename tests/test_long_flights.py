"""A latched offset stays latched for as long as it lasts: minutes into one, a burst of the
classifier's evidence that is no step back of the sensor must not announce it OK (and so must not
lift the attitude mask that keeps false altitude faults away)."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.models.bundle import Bundle
from quadfdi.models.pipeline import Pipeline
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import build_scenario
from quadfdi.sim.telemetry import flight_packets

EXAMPLE_NOISE = {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003}


def _events(rate: float, duration: float, fault: str) -> list[tuple[float, str, str]]:
    """`quadfdi sim --reference sines --rate R --duration D --seed 0 --noise ... --fault F`, replayed."""
    sensor, kind, onset, magnitude = fault.split(":")
    scenario = build_scenario(None, reference="sines", duration=duration, rate=rate, seed=0, plant=None,
                              switching=None, noise=EXAMPLE_NOISE, wind=None,
                              faults=[{"sensor": sensor, "kind": kind, "onset_s": float(onset),
                                       "magnitude": float(magnitude)}])
    pipeline, parser, events = Pipeline(Bundle.load()), mavlink.MAVLink(None), []
    for packet in flight_packets(simulate(scenario)):
        for msg in parser.parse_buffer(packet.data) or ():
            events += pipeline.feed(msg).events
    return [(e.t, e.event.value, e.fault) for e in events]


@pytest.mark.slow
def test_a_pitch_offset_stays_latched_for_twenty_minutes_at_10_hz() -> None:
    # the case: cleared at 1705.4 s while the offset persisted, then a phantom z at 1787.5 s
    events = _events(10, 1800, "pitch:abrupt:600:0.1")
    assert [(kind, fault) for _, kind, fault in events] == [("fault_detected", "pitch")], events
    assert 600.0 <= events[0][0] <= 601.0
