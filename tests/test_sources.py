"""Message sources: tlog and MCAP files read back to the messages that were written; anything that is
not a MAVLink log is refused with a one-line DataError naming the file; alignment gives one Flight per vehicle."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from conftest import scenario
from quadfdi.daemon.sources import (
    MCAP_TOPIC,
    McapSource,
    MemorySource,
    Message,
    Source,
    TlogSource,
    controlled_flights,
    flights_from_source,
    open_source,
)
from quadfdi.models.align import Aligner
from quadfdi.models.errors import DataError
from quadfdi.models.flight import Flight
from quadfdi.sim.run import FlightLog, simulate
from quadfdi.sim.stream import write_tlog
from quadfdi.sim.telemetry import flight_packets

START = 1_700_000_000.0


@pytest.fixture(scope="module")
def log() -> FlightLog:
    return simulate(scenario(duration_s=20, seed=2, noise_std={"z": 0.01, "roll": 0.003}))


@pytest.fixture(scope="module")
def tlog(log: FlightLog, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("sources") / "flight.tlog"
    write_tlog(log, path, sysid=7, start_unix_s=START)
    return path


def _fields(msg) -> dict:
    d = msg.to_dict()
    d.pop("mavpackettype")
    return {k: (list(v) if isinstance(v, list | tuple) else v) for k, v in d.items()}


def _decoded(log: FlightLog, sysid: int = 1) -> list[tuple[float, object]]:
    mav = mavlink.MAVLink(None)
    return [(p.t, m) for p in flight_packets(log, sysid=sysid) for m in mav.parse_buffer(p.data) or []]


def test_tlog_round_trip_gives_the_written_messages(log: FlightLog, tlog: Path) -> None:
    expected = _decoded(log, sysid=7)
    got = list(TlogSource(tlog))
    assert len(got) == len(expected) == 6 * 200 + 2 * 21
    for item, (t, msg) in zip(got, expected, strict=True):
        assert isinstance(item, Message)
        assert item.msg.get_type() == msg.get_type()
        assert item.msg.get_srcSystem() == 7
        assert _fields(item.msg) == _fields(msg)
        assert item.t_recv == pytest.approx(START + t, abs=2e-6)
    # and pymavlink's own tlog reader sees the same messages
    conn = mavutil.mavlink_connection(str(tlog))
    theirs = Counter()
    while (m := conn.recv_match()) is not None:
        theirs[m.get_type()] += 1
    conn.close()
    assert Counter(item.msg.get_type() for item in got) == theirs


def test_tlog_source_reads_again_and_is_a_source(tlog: Path) -> None:
    source = TlogSource(tlog)
    assert isinstance(source, Source)
    assert len(list(source)) == len(list(source))


def test_tlog_skips_garbage_and_a_torn_tail(tlog: Path, tmp_path: Path) -> None:
    data = tlog.read_bytes()
    clean = list(TlogSource(tlog))
    # garbage before the first record, in the middle (at a record boundary) and a torn last record
    first = 8 + 12 + clean[0].msg.get_header().mlen
    rng = np.random.default_rng(0)
    junk = bytes(rng.integers(0, 256, 50, dtype=np.uint8)).replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00")
    damaged = tmp_path / "damaged.tlog"
    damaged.write_bytes(junk + data[:first] + junk + data[first:-5])
    got = list(TlogSource(damaged))
    assert [m.msg.get_type() for m in got] == [m.msg.get_type() for m in clean[:-1]]
    # a corrupted CRC loses that one message only
    flipped = bytearray(data)
    flipped[first - 1] ^= 0xFF
    (tmp_path / "crc.tlog").write_bytes(bytes(flipped))
    assert len(list(TlogSource(tmp_path / "crc.tlog"))) == len(clean) - 1


def _write_mcap(path: Path, packets: list[tuple[int, bytes]], topic: str = MCAP_TOPIC) -> None:
    with open(path, "wb") as fh:
        writer = Writer(fh)
        writer.start(profile="", library="quadfdi-test")
        channel = writer.register_channel(topic=topic, message_encoding="mavlink", schema_id=0)
        other = writer.register_channel(topic="/other", message_encoding="json", schema_id=0)
        for i, (ns, data) in enumerate(packets):
            writer.add_message(channel, log_time=ns, data=data, publish_time=ns, sequence=i)
            writer.add_message(other, log_time=ns, data=b'{"not": "mavlink"}', publish_time=ns)
        writer.finish()


def test_mcap_source_reads_raw_packets(log: FlightLog, tmp_path: Path) -> None:
    short = FlightLog(**{**log.__dict__, **{k: v[:20] for k, v in log.__dict__.items() if isinstance(v, np.ndarray)}})
    packets = list(flight_packets(short, sysid=3))
    path = tmp_path / "flight.mcap"
    _write_mcap(path, [(int(START * 1e9) + int(round(p.t * 1e9)), p.data) for p in packets])
    source = open_source(path)
    assert isinstance(source, McapSource)
    got = list(source)
    expected = _decoded(short, sysid=3)
    assert [m.msg.get_type() for m in got] == [m.get_type() for _, m in expected] == [p.name for p in packets]
    assert all(_fields(a.msg) == _fields(b) for a, (_, b) in zip(got, expected, strict=True))
    assert got[-1].t_recv == pytest.approx(START + packets[-1].t, abs=1e-6)
    flights = flights_from_source(source)
    assert list(flights) == [3] and flights[3].n == 20


def test_mcap_without_the_raw_channel_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "other.mcap"
    _write_mcap(path, [(1, b"\x00")], topic="/camera")
    with pytest.raises(DataError, match=rf"other\.mcap: .*{MCAP_TOPIC}"):
        open_source(path)


def _refused(path: Path) -> str:
    with pytest.raises(DataError) as info:
        open_source(path)
    message = str(info.value)
    assert message.startswith(str(path)) and "\n" not in message
    return message


def test_open_source_refuses_what_is_not_a_mavlink_log(tmp_path: Path) -> None:
    assert "no such file" in _refused(tmp_path / "missing.tlog")
    random = tmp_path / "random.tlog"
    random.write_bytes(np.random.default_rng(1).integers(0, 256, 100_000, dtype=np.uint8).tobytes())
    assert "not a MAVLink log" in _refused(random)
    text = tmp_path / "notes.txt"
    text.write_text("time,roll,pitch\n" * 1000)
    assert "not a MAVLink log (text" in _refused(text)
    (tmp_path / "empty.tlog").write_bytes(b"")
    assert "empty" in _refused(tmp_path / "empty.tlog")
    (tmp_path / "fake.mcap").write_bytes(b"not an mcap file at all")
    assert "not an MCAP file" in _refused(tmp_path / "fake.mcap")
    truncated = tmp_path / "torn.mcap"
    truncated.write_bytes(b"\x89MCAP0\r\n" + os.urandom(100))
    assert "MCAP" in _refused(truncated)
    assert "folder" in _refused(tmp_path)


def test_open_source_chooses_by_content(tlog: Path, tmp_path: Path) -> None:
    assert isinstance(open_source(tlog), TlogSource)
    renamed = tmp_path / "flight.log"
    renamed.write_bytes(tlog.read_bytes())
    assert isinstance(open_source(renamed), TlogSource)


def test_flights_from_source_gives_one_flight_per_vehicle(log: FlightLog) -> None:
    one, two = _decoded(log, sysid=1), _decoded(log, sysid=2)
    interleaved = [Message(START + t, m) for pair in zip(one, two, strict=True) for t, m in pair]
    flights = flights_from_source(MemorySource(interleaved), Aligner())
    assert sorted(flights) == [1, 2]
    expected = Flight.from_log(log)
    for flight in flights.values():
        assert flight.n == log.n
        np.testing.assert_allclose(flight.y, expected.y, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(flight.u, expected.u, rtol=1e-6, atol=1e-6)
    assert flights_from_source(MemorySource([])) == {}


def _tlog_without(log: FlightLog, path: Path, *names: str) -> Path:
    with open(path, "wb") as fh:
        for p in flight_packets(log):
            if p.name not in names:
                fh.write(int((START + p.t) * 1e6).to_bytes(8, "big") + p.data)
    return path


def test_controlled_flights_falls_back_to_servo_outputs(log: FlightLog, tlog: Path, tmp_path: Path) -> None:
    direct = controlled_flights(tlog)[7]
    servo = controlled_flights(_tlog_without(log, tmp_path / "servo.tlog", "ACTUATOR_CONTROL_TARGET"))[1]
    assert direct.n == servo.n == log.n
    np.testing.assert_allclose(direct.u, Flight.from_log(log).u, rtol=1e-6, atol=1e-6)
    # PWM is whole microseconds: the mixer inverse recovers the inputs only roughly
    assert np.all(np.isfinite(servo.u))
    np.testing.assert_allclose(servo.u[:, 0], direct.u[:, 0], rtol=0.05)


def test_controlled_flights_refuses_a_file_without_inputs(log: FlightLog, tmp_path: Path) -> None:
    path = _tlog_without(log, tmp_path / "no_inputs.tlog", "ACTUATOR_CONTROL_TARGET", "SERVO_OUTPUT_RAW")
    with pytest.raises(DataError, match=r"no_inputs\.tlog: no vehicle with control inputs "
                                        r"\(ACTUATOR_CONTROL_TARGET/SERVO_OUTPUT_RAW\) at the tick rate"):
        controlled_flights(path)
