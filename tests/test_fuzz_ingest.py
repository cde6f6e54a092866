"""Fuzzing the ingest path (datagram -> parser -> Monitor -> MCAP) with hypothesis, bounded in time:
arbitrary bytes and mutated real packets never raise and never raise a fault."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.daemon.alerter import Alerter
from quadfdi.daemon.mcap_log import McapLog
from quadfdi.daemon.monitor import Monitor
from quadfdi.daemon.sources import Message
from quadfdi.daemon.udp import UdpLink
from quadfdi.models.bundle import Bundle
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import QUICK_REFERENCES, Scenario
from quadfdi.sim.telemetry import flight_packets

PACKETS = [p.data for p in flight_packets(simulate(Scenario.from_dict(
    {"duration_s": 3.0, "rate_hz": 10, "reference": QUICK_REFERENCES["hover"]})))]
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                         HealthCheck.too_slow])


@pytest.fixture(scope="module")
def ingest(tmp_path_factory: pytest.TempPathFactory):
    """One link (no traffic: its decoder is fed directly), Monitor, alerter and MCAP for all examples."""
    link = UdpLink("udpin:127.0.0.1:0")
    sent: list[bytes] = []
    monitor = Monitor(Bundle.load(), alerter=Alerter(lambda data, sysid: sent.append(data)),
                      log=McapLog(Path(tmp_path_factory.mktemp("fuzz")) / "fuzz.mcap"))

    def feed(datagram: bytes) -> None:
        for msg in link._decode(datagram, ("127.0.0.1", 1)):
            item = Message(1.0, msg)
            monitor.handle(item)
        monitor.housekeeping(1.0)

    yield feed, monitor
    monitor.close()
    link.close()


@FUZZ
@given(st.binary(max_size=2048))
def test_arbitrary_datagrams(ingest, data: bytes) -> None:
    feed, monitor = ingest
    feed(data)
    assert not any(v.events for v in monitor.pipeline.vehicles.values())


@FUZZ
@given(st.lists(st.tuples(st.integers(0, len(PACKETS) - 1), st.integers(0, 279), st.integers(0, 255)),
                min_size=1, max_size=30))
def test_mutated_real_packets(ingest, edits: list[tuple[int, int, int]]) -> None:
    feed, monitor = ingest
    for index, position, value in edits:
        packet = bytearray(PACKETS[index])
        packet[position % len(packet)] = value
        feed(bytes(packet))
    assert not any(v.events for v in monitor.pipeline.vehicles.values())


ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=32)


@FUZZ
@given(st.integers(1, 255), st.integers(0, 2**32 - 1), st.lists(ANY_FLOAT, min_size=11, max_size=11))
def test_well_formed_packets_with_any_values(ingest, sysid: int, ms: int, v: list[float]) -> None:
    feed, monitor = ingest
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    for msg in (mavlink.MAVLink_attitude_message(ms, *v[:6]),
                mavlink.MAVLink_altitude_message(ms * 1000, *v[6:11], 0.0),
                mavlink.MAVLink_actuator_control_target_message(ms * 1000, 0, v[:8]),
                mavlink.MAVLink_highres_imu_message(ms * 1000, *v[:9], *v[:4], 0x83F)):
        feed(msg.pack(mav))
    assert not any(v.events for v in monitor.pipeline.vehicles.values())
