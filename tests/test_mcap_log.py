"""The daemon's MCAP log: what it writes (channels, schemas, ROS 1 and JSON messages, times, compression), that a
file cut short by SIGKILL or a torn tail reads back up to its last whole chunk, and that disk errors stop the log,
not the caller."""

from __future__ import annotations

import io
import json
import math
import os
import re
import select
import signal
import struct
import subprocess
import sys
import time
from collections import Counter
from datetime import datetime
from pathlib import Path
from typing import Any

import pytest
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, MessageIndex
from mcap.stream_reader import StreamReader
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.core.errors import OutputError
from quadfdi.daemon.mavlink_ros1 import ros1_layout
from quadfdi.daemon.mcap_log import (
    ALERTS_TOPIC,
    CLASSIFICATION_TOPIC,
    RAW_TOPIC,
    RESIDUALS_TOPIC,
    STATE_TOPIC,
    LogLevel,
    McapLog,
    RotatingLog,
    log_level,
    mcap_topics,
    read_mcap,
    resolve_mcap_path,
)
from quadfdi.daemon.sources import McapSource, open_source
from quadfdi.models.errors import DataError

START = 1_765_000_000.0
NAN = float("nan")


def _received(build) -> list[Any]:
    """Messages as a link receives them: packed by a vehicle (sysid 1), parsed back (so get_msgbuf works)."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink.MAVLink(None)
    return [parser.parse_buffer(msg.pack(mav, force_mavlink1=msg.get_type() == "HEARTBEAT"))[0]
            for msg in build(mav)]


def _flight(mav: mavlink.MAVLink) -> list[Any]:
    return [
        mav.heartbeat_encode(2, 3, 0, 0, 4),  # packed as MAVLink 1 by _received
        mav.attitude_encode(1000, 0.1, -0.2, NAN, 0.01, float("inf"), 0.0),
        mav.servo_output_raw_encode(1_000_000, 0, *range(1100, 1108)),
        mav.statustext_encode(4, b"low battery \xff", 0, 0),
        mav.attitude_encode(1100, 0.11, -0.19, 0.5, 0.0, 0.0, 0.0),
        mav.param_value_encode(b"ATC_RAT_RLL_P", 0.135, 9, 800, 12),
        mav.hil_actuator_controls_encode(5, [0.5] * 16, 1, 7),
    ]


#: vehicle time of each message in _flight (None: no clock in the message)
VEHICLE_T = [None, 1.0, 1.0, None, 1.1, None, None]


def _write_flight(path: Path, **options) -> tuple[McapLog, list[Any]]:
    msgs = _received(_flight)
    log = McapLog(path, **options)
    for i, (msg, tv) in enumerate(zip(msgs, VEHICLE_T, strict=True)):
        log.mavlink(START + 0.01 * i, msg, tv)
    log.residuals(START + 0.1, 1.1, 1, [0.01, NAN, -0.002, 0.0])
    log.classification(START + 0.1, 1.1, 1, [0.9, 0.01, 0.05, 0.03, 0.01])
    log.state(START + 0.1, 1.1, 1, [], 11, "never enough clean history to classify")
    log.state(START + 0.2, 1.2, 1, ["roll"], 12, None)
    log.alert(START + 0.2, 1.2, 4, "FDI: roll sensor fault", 1)
    return log, msgs


_JSON_TYPES = {"integer": int, "number": (int, float), "string": str, "array": list, "object": dict}


def _conforms(value: Any, schema: dict[str, Any]) -> bool:
    """A small check of the JSON Schema subset the log writes; null stands for a missing number or string."""
    if "oneOf" in schema:
        return any(value == alt["const"] for alt in schema["oneOf"])
    kind = schema["type"]
    if value is None:
        return kind in ("number", "string")
    if not isinstance(value, _JSON_TYPES[kind]) or isinstance(value, bool):
        return False
    if kind == "array":
        n = len(value)
        return schema.get("minItems", 0) <= n <= schema.get("maxItems", n) and all(
            _conforms(v, schema["items"]) for v in value)
    if kind == "object":
        props = schema["properties"]
        return set(value) <= set(props) and set(schema.get("required", ())) <= set(value) and all(
            _conforms(v, props[k]) for k, v in value.items())
    return True


_ROS1_PRIMITIVES = {"uint8": "B", "int8": "b", "uint16": "H", "int16": "h", "uint32": "I", "int32": "i",
                    "uint64": "Q", "int64": "q", "float32": "f", "float64": "d"}


def _ros1_decode(schema: str, data: bytes) -> dict[str, Any]:
    """A ROS 1 message decoded by its ros1msg schema as any ROS 1 reader does (only the primitives, fixed
    arrays and strings the log writes); the whole of `data` must be used."""
    out: dict[str, Any] = {}
    at = 0
    for line in schema.splitlines():
        declared, name = line.split("#", 1)[0].split()
        kind, _, length = declared.partition("[")
        if kind == "string":
            (n,) = struct.unpack_from("<I", data, at)
            out[name] = data[at + 4:at + 4 + n].decode("utf-8", errors="replace")
            at += 4 + n
            continue
        count = int(length.rstrip("]")) if length else 1
        fmt = f"<{count}{_ROS1_PRIMITIVES[kind]}"
        values = list(struct.unpack_from(fmt, data, at))
        out[name] = values if length else values[0]
        at += struct.calcsize(fmt)
    assert at == len(data), f"{len(data) - at} bytes left over"
    return out


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    return a == b


def test_every_dialect_message_has_a_ros1_layout_of_its_payload_size() -> None:
    for cls in mavlink.mavlink_map.values():
        layout = ros1_layout(cls)
        assert layout.size == cls.unpacker.size, cls.msgname
        names = [line.split("#")[0].split()[1] for line in layout.schema.splitlines()]
        assert names == ["sysid", "compid", *cls.ordered_fieldnames], cls.msgname


def test_round_trip_channels_schemas_json_and_times(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    log, msgs = _write_flight(path)
    assert log.messages_written == 2 * len(msgs) + 5
    log.close()
    assert log.error is None and log.messages_flushed == log.messages_written

    with open(path, "rb") as fh:
        got = list(make_reader(fh).iter_messages(log_time_order=False))
    assert Counter(ch.topic for _, ch, _ in got) == {
        RAW_TOPIC: 7, "/mavlink/ATTITUDE": 2, "/mavlink/HEARTBEAT": 1, "/mavlink/SERVO_OUTPUT_RAW": 1,
        "/mavlink/STATUSTEXT": 1, "/mavlink/PARAM_VALUE": 1, "/mavlink/HIL_ACTUATOR_CONTROLS": 1,
        RESIDUALS_TOPIC: 1, CLASSIFICATION_TOPIC: 1, STATE_TOPIC: 2, ALERTS_TOPIC: 1}

    raw = [(ch, m) for _, ch, m in got if ch.topic == RAW_TOPIC]
    assert [m.data for _, m in raw] == [bytes(msg.get_msgbuf()) for msg in msgs]
    assert raw[0][0].message_encoding == "mavlink" and raw[0][0].schema_id == 0
    # log time = receive time, publish time = vehicle time where known, else the receive time
    assert [m.log_time for _, m in raw] == [round((START + 0.01 * i) * 1e9) for i in range(len(msgs))]
    assert [m.publish_time for _, m in raw] == [
        m.log_time if tv is None else round(tv * 1e9) for (_, m), tv in zip(raw, VEHICLE_T, strict=True)]

    decoded: dict[str, list[dict]] = {}
    mavlink_bodies = []
    for schema, channel, message in got:
        if channel.topic == RAW_TOPIC:
            continue
        assert schema is not None
        if channel.topic.startswith("/mavlink/"):  # ROS 1, every field of the MAVLink message typed
            assert (schema.encoding, channel.message_encoding) == ("ros1msg", "ros1")
            assert schema.name == "mavlink/" + channel.topic.removeprefix("/mavlink/")
            body = _ros1_decode(schema.data.decode(), message.data)
            mavlink_bodies.append(body)
        else:
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            body = json.loads(message.data)  # strict JSON: no NaN / Infinity tokens
            assert _conforms(body, json.loads(schema.data)), (channel.topic, body)
        decoded.setdefault(channel.topic, []).append(body)
    for msg, body in zip(msgs, mavlink_bodies, strict=True):  # file order: as received
        assert (body["sysid"], body["compid"]) == (1, 1) and set(body) == {"sysid", "compid", *msg.fieldnames}
        for name in msg.fieldnames:
            value = getattr(msg, name)
            value = value.decode("utf-8", errors="replace") if isinstance(value, bytes) else value
            assert _same(value, body[name]), (msg.get_type(), name, value, body[name])

    att = decoded["/mavlink/ATTITUDE"][0]
    assert (att["sysid"], att["compid"], att["time_boot_ms"]) == (1, 1, 1000)
    assert math.isnan(att["yaw"]) and att["pitchspeed"] == math.inf and att["roll"] == pytest.approx(0.1)
    assert decoded["/mavlink/ATTITUDE"][1]["yawspeed"] == 0.0  # MAVLink 2 cut the zeros: padded back
    assert decoded["/mavlink/HEARTBEAT"][0]["mavlink_version"] == 3  # a MAVLink 1 packet
    assert decoded["/mavlink/STATUSTEXT"][0]["text"] == "low battery \ufffd"
    assert decoded["/mavlink/PARAM_VALUE"][0]["param_id"] == "ATC_RAT_RLL_P"
    assert decoded["/mavlink/SERVO_OUTPUT_RAW"][0]["servo8_raw"] == 1107
    assert decoded["/mavlink/HIL_ACTUATOR_CONTROLS"][0]["controls"] == [0.5] * 16
    assert decoded[RESIDUALS_TOPIC] == [{"t": 1.1, "sysid": 1, "z": 0.01, "roll": None, "pitch": -0.002, "yaw": 0.0}]
    assert decoded[CLASSIFICATION_TOPIC] == [
        {"t": 1.1, "sysid": 1, "none": 0.9, "z": 0.01, "roll": 0.05, "pitch": 0.03, "yaw": 0.01}]
    assert decoded[STATE_TOPIC] == [
        {"t": 1.1, "sysid": 1, "active": [], "ticks": 11, "reason": "never enough clean history to classify"},
        {"t": 1.2, "sysid": 1, "active": ["roll"], "ticks": 12, "reason": None}]
    sec, nsec = divmod(round((START + 0.2) * 1e9), 10**9)
    assert decoded[ALERTS_TOPIC] == [{"timestamp": {"sec": sec, "nsec": nsec}, "level": LogLevel.WARNING,
                                      "message": "FDI: roll sensor fault", "name": "quadfdi sysid 1",
                                      "file": "", "line": 0}]
    alert = next((s, m) for s, ch, m in got if ch.topic == ALERTS_TOPIC)
    assert alert[0].name == "foxglove.Log" and alert[1].publish_time == round(1.2 * 1e9)

    # and McapSource gives back the received messages
    source = open_source(path)
    assert isinstance(source, McapSource)
    back = list(source)
    assert [m.msg.get_type() for m in back] == [msg.get_type() for msg in msgs]
    assert [m.msg.get_msgbuf() for m in back] == [msg.get_msgbuf() for msg in msgs]
    assert back[-1].t_recv == pytest.approx(START + 0.06, abs=1e-6)


def test_close_leaves_a_summary_and_context_manager_closes(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with McapLog(path) as log:
        log.alert(START, 1.0, 2, "critical", 3)
        log.alert(START + 1, 2.0, 6, "info", 3)
    log.close()  # a second close does nothing
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == log.messages_written == 2
        assert len(summary.chunk_indexes) == 1 and summary.chunk_indexes[0].compression == "zstd"
        levels = [json.loads(m.data)["level"] for _, _, m in reader.iter_messages()]
    assert levels == [LogLevel.FATAL, LogLevel.INFO]
    assert mcap_topics(path) == [ALERTS_TOPIC]


def test_mavlink_severity_to_foxglove_level() -> None:
    assert [log_level(s) for s in range(9)] == [LogLevel.FATAL] * 3 + [
        LogLevel.ERROR, LogLevel.WARNING, LogLevel.INFO, LogLevel.INFO, LogLevel.DEBUG, LogLevel.UNKNOWN]


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_chunks_are_compressed_and_small(tmp_path: Path, compression: str) -> None:
    path = tmp_path / "run.mcap"
    with McapLog(path, chunk_size=4096, compression=compression) as log:
        for i in range(300):
            log.residuals(START + i * 0.01, i * 0.01, 1, [0.1, 0.2, 0.3, 0.4])
    with open(path, "rb") as fh:
        chunks = [r for r in StreamReader(fh, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) > 3 and {c.compression for c in chunks} == {compression}
    assert all(c.uncompressed_size < 4096 + 200 for c in chunks)
    assert sum(len(c.data) for c in chunks) < sum(c.uncompressed_size for c in chunks) / 2
    assert len(list(read_mcap(path))) == 300


def test_chunk_is_flushed_on_the_timer(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    now = [0.0]
    log = McapLog(path, flush_s=1.0, clock=lambda: now[0])
    msg = _received(lambda mav: [mav.attitude_encode(10, 0.1, 0.2, 0.3, 0, 0, 0)])[0]
    for _ in range(3):
        log.mavlink(START, msg, 0.01)
    assert log.messages_flushed == 0 and list(read_mcap(path)) == []  # header only: readable, nothing yet
    now[0] = 1.0
    log.mavlink(START + 1, msg, 1.01)  # the first write a second after the last chunk closes the chunk
    assert log.messages_flushed == log.messages_written == 8
    assert len(list(McapSource(path))) == 4
    log.mavlink(START + 1.5, msg, 1.51)
    now[0] = 1.5
    log.flush_if_due()  # not due: the last chunk closed 0.5 s ago
    assert log.messages_flushed == 8
    now[0] = 2.0
    log.flush_if_due()  # an idle link still gets its last messages onto the disk
    assert log.messages_flushed == 10 and len(list(McapSource(path))) == 5
    log.close()
    assert len(list(McapSource(path))) == 5


def test_torn_file_reads_up_to_its_last_whole_record(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    log = McapLog(path, chunk_size=2048)
    msgs = _received(lambda mav: [mav.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 0) for i in range(200)])
    for i, msg in enumerate(msgs):
        log.mavlink(START + i * 0.01, msg, i * 1e-3)
    log.close()
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    counts = []
    for end in [*range(40, len(data), 97), len(data)]:
        cut.write_bytes(data[:end])
        got = [m.msg.time_boot_ms for m in McapSource(cut)]
        assert got == list(range(len(got)))  # always a prefix of what was written
        counts.append(len(got))
    assert counts == sorted(counts) and counts[0] == 0 and counts[-1] == 200
    assert len(set(counts)) > 5  # several chunks became readable one after another
    cut.write_bytes(data[: len(data) // 2])
    assert mcap_topics(cut) == ["/mavlink/ATTITUDE", RAW_TOPIC]  # no summary: found by a scan
    assert isinstance(open_source(cut), McapSource)
    # damage at the start is still an error, naming the file
    cut.write_bytes(data[:12])
    with pytest.raises(DataError, match=r"cut\.mcap: corrupt MCAP file: no header"):
        list(McapSource(cut))


_WRITER = """
import sys, time
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from quadfdi.daemon.mcap_log import McapLog

mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
parser = mavlink.MAVLink(None)
log = McapLog(sys.argv[1], chunk_size=8192, flush_s=0.2)
flushed = i = 0
while True:
    msg = parser.parse_buffer(mav.attitude_encode(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(mav))[0]
    log.mavlink(time.time(), msg, i * 1e-3)
    log.residuals(time.time(), i * 1e-3, 1, [0.0, 0.1, 0.2, 0.3])
    i += 1
    if log.messages_flushed != flushed:
        flushed = log.messages_flushed
        print(flushed, flush=True)
"""


def test_sigkill_loses_at_most_the_open_chunk(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    printed: list[int] = []
    try:
        deadline = time.monotonic() + 10.0
        while len(printed) < 5 and time.monotonic() < deadline and proc.poll() is None:
            if select.select([proc.stdout], [], [], 0.1)[0]:
                printed.append(int(proc.stdout.readline()))
        assert len(printed) >= 5, f"writer flushed {len(printed)} chunks in 10 s (exit {proc.poll()})"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=5)
        printed += [int(line) for line in proc.stdout.read().split()]
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=5)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    everything = list(read_mcap(path))
    assert len(everything) >= printed[-1]  # every message reported flushed before the kill is there
    got = [m.msg.time_boot_ms for m in McapSource(path)]
    assert len(got) >= printed[-1] // 3 > 0 and got == list(range(len(got)))


def test_directory_mode_names_one_file_per_run(tmp_path: Path) -> None:
    now = datetime(2026, 12, 14, 12, 34, 56)
    assert resolve_mcap_path(tmp_path, now) == tmp_path / "quadfdi-20261214-123456.mcap"
    (tmp_path / "quadfdi-20261214-123456.mcap").touch()
    assert resolve_mcap_path(tmp_path, now) == tmp_path / "quadfdi-20261214-123456-2.mcap"
    assert resolve_mcap_path(f"{tmp_path}/new/", now) == tmp_path / "new" / "quadfdi-20261214-123456.mcap"
    assert resolve_mcap_path(tmp_path / "flight.mcap", now) == tmp_path / "flight.mcap"

    runs = [McapLog(f"{tmp_path}/logs/") for _ in range(3)]  # a folder made on demand; same second, new names
    for log in runs:
        log.alert(START, 1.0, 6, "hello", 1)
        log.close()
    names = [log.path.name for log in runs]
    assert len(set(names)) == 3 and all(log.path.parent == tmp_path / "logs" for log in runs)
    assert all(re.fullmatch(r"quadfdi-\d{8}-\d{6}(-\d+)?\.mcap", name) for name in names)
    assert sorted(os.listdir(tmp_path / "logs")) == sorted(names)
    assert all(len(list(read_mcap(log.path))) == 1 for log in runs)


@pytest.mark.parametrize(("where", "reason"), [
    ("notes.txt/run.mcap", "notes.txt is not a folder"), ("a/b/run.mcap", "no folder"),
    ("a/b/", "no folder"), ("notes.txt/", "notes.txt is not a folder")])
def test_a_path_that_cannot_be_written_is_refused_creating_nothing(tmp_path: Path, where: str, reason: str) -> None:
    (tmp_path / "notes.txt").write_text("a file, not a folder")
    with pytest.raises(OutputError, match=reason) as refused:
        McapLog(f"{tmp_path}/{where}")
    assert str(refused.value).startswith(f"MCAP log {tmp_path}/") and "\n" not in str(refused.value)
    assert sorted(os.listdir(tmp_path)) == ["notes.txt"]  # no folder made, no file


def test_a_missing_log_folder_is_created_but_not_its_parent(tmp_path: Path) -> None:
    with McapLog(f"{tmp_path}/logs/") as log:
        log.state(START, 0.01, 1, [], 0, None)
    assert log.created == tmp_path / "logs" and log.path.parent == tmp_path / "logs"
    with McapLog(f"{tmp_path}/logs/") as again:  # the folder is there now: nothing to create
        pass
    assert again.created is None and McapLog(tmp_path / "run.mcap").created is None
    with pytest.raises(OutputError, match=f"no folder {tmp_path}/none"):
        RotatingLog(tmp_path / "none" / "logs", max_s=60.0)


def test_a_rotation_that_cannot_create_its_file_stops_the_log_once(tmp_path: Path) -> None:
    now, reported = [0.0], []
    (tmp_path / "disk").mkdir()
    log = RotatingLog(tmp_path / "disk" / "logs", max_s=60.0, clock=lambda: now[0], on_error=reported.append)
    log.alert(START, 1.0, 6, "first", 1)
    (tmp_path / "disk").rename(tmp_path / "gone")  # the disk goes away under the daemon
    now[0] = 61.0
    for _ in range(3):
        log.alert(START, 62.0, 6, "second", 1)
        log.flush_if_due()
    log.close()
    assert len(reported) == 1 and "cannot write" in reported[0] and log.error == reported[0]
    assert log.files == [tmp_path / "disk" / "logs" / log.files[0].name] and not (tmp_path / "disk").exists()
    kept = [json.loads(m.data)["message"] for _, m in read_mcap(tmp_path / "gone" / "logs" / log.files[0].name)]
    assert kept == ["first", "second"]  # written before the rotation was due; the first file is whole


def test_disk_full_stops_the_log_not_the_caller(tmp_path: Path) -> None:
    reported: list[str] = []
    full = McapLog(Path("/dev/full"), on_error=reported.append)  # the header's flush fails at once
    full.alert(START, 1.0, 6, "x", 1)
    assert "No space left" in (full.error or "") and len(reported) == 1

    path = tmp_path / "run.mcap"
    log = McapLog(path, chunk_size=1024, on_error=reported.append)
    msg = _received(lambda mav: [mav.attitude_encode(10, 0.1, 0.2, 0.3, 0, 0, 0)])[0]
    for _ in range(20):
        log.mavlink(START, msg, 0.01)
    flushed = log.messages_flushed
    assert flushed > 0
    with open("/dev/full", "wb") as dev_full:  # the disk fills up under the running log
        os.dup2(dev_full.fileno(), log._fh.fileno())
    for _ in range(50):
        log.mavlink(START, msg, 0.01)
    log.close()
    assert "No space left" in (log.error or "") and len(reported) == 2
    written = log.messages_written
    log.mavlink(START, msg, 0.01)
    assert log.messages_written == written  # stopped for good
    assert len(list(read_mcap(path))) == flushed  # what reached the file before still reads


def test_rotation_by_size_and_by_time(tmp_path: Path) -> None:
    now = [0.0]
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink.MAVLink(None)
    packets = [parser.parse_buffer(mavlink.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav))[0]
               for i in range(3000)]
    by_size = RotatingLog(tmp_path / "size", max_bytes=50_000, chunk_size=8 * 1024, clock=lambda: now[0])
    for i, msg in enumerate(packets):
        by_size.mavlink(float(i), msg)
    by_size.close()
    assert len(by_size.files) >= 3 and all(p.exists() for p in by_size.files)
    read = [bytes(m.data) for p in by_size.files for ch, m in read_mcap(p) if ch.topic == "/mavlink/raw"]
    assert read == [bytes(m.get_msgbuf()) for m in packets]  # nothing lost at the seams
    by_time = RotatingLog(tmp_path / "time", max_s=60.0, clock=lambda: now[0])
    for i, msg in enumerate(packets[:300]):
        now[0] = i * 1.0  # 300 s
        by_time.mavlink(float(i), msg)
    by_time.close()
    assert len(by_time.files) == 5


def test_a_symlink_at_the_log_path_is_not_followed(tmp_path: Path) -> None:
    target = tmp_path / "precious.txt"
    target.write_text("keep me")
    (tmp_path / "run.mcap").symlink_to(target)
    with pytest.raises(OutputError, match="run.mcap: cannot write: is a symbolic link, which is not followed"):
        McapLog(tmp_path / "run.mcap")
    assert target.read_text() == "keep me"


def test_indexes_statistics_and_summary_are_those_of_the_records(tmp_path: Path) -> None:
    """What a seeking reader (Foxglove, `mcap` tools) relies on: each message index entry points at a message of
    its channel and log time, the chunk indexes at the chunks, the statistics count what is there."""
    path = tmp_path / "run.mcap"
    log, msgs = _write_flight(path, chunk_size=300)  # several chunks
    log.close()
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        in_order = [m.log_time for _, _, m in reader.iter_messages(log_time_order=True)]
    data = path.read_bytes()
    with open(path, "rb") as fh:
        chunks = [r for r in StreamReader(fh, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) == len(summary.chunk_indexes) > 3
    counts: Counter[int] = Counter()
    for chunk, index in zip(chunks, summary.chunk_indexes, strict=True):
        assert data[index.chunk_start_offset] == 0x06 and index.compressed_size == len(chunk.data)
        inner = zstandard.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        times = []
        for channel, offset in index.message_index_offsets.items():
            opcode, length = struct.unpack_from("<BQ", data, offset)
            entries = MessageIndex.read(ReadDataStream(io.BytesIO(data[offset + 9:offset + 9 + length]))).records
            assert opcode == 0x07 and entries
            for log_time, at in entries:  # a Message record of that channel and log time
                assert struct.unpack_from("<BQHIQ", inner, at)[::2] == (0x05, channel, log_time)
            times += [t for t, _ in entries]
            counts[channel] += len(entries)
        assert (index.message_start_time, index.message_end_time) == (min(times), max(times))
    stats = summary.statistics
    assert stats.message_count == log.messages_written == sum(counts.values()) == len(in_order)
    assert dict(stats.channel_message_counts) == dict(counts) and stats.chunk_count == len(chunks)
    assert (stats.channel_count, stats.schema_count) == (len(summary.channels), len(summary.schemas)) == (11, 10)
    assert (stats.message_start_time, stats.message_end_time) == (min(in_order), max(in_order))


def test_a_log_of_the_old_json_layout_still_replays_to_its_own_events(tmp_path: Path, ungated_default: Path) -> None:
    """tests/data/old-json-layout.mcap was written by the code before issue 13 (/mavlink/<MSG> as JSON; see
    tests/test_plot.py): `quadfdi replay` of it with the model it ran (the default before its flight gate) gives
    the event its run logged."""
    from click.testing import CliRunner

    from quadfdi.daemon.cli import main

    old = Path(__file__).parent / "data" / "old-json-layout.mcap"
    logged = [json.loads(m.data)["message"] for c, m in read_mcap(old) if c.topic == ALERTS_TOPIC]
    result = CliRunner().invoke(main, ["replay", str(old), "--model", str(ungated_default), "--events",
                                       str(tmp_path / "e.jsonl"), "--json"])
    assert result.exit_code == 0, result.output
    (event,) = [json.loads(line) for line in (tmp_path / "e.jsonl").read_text().splitlines()]
    assert (event["event"], event["fault"], event["t"]) == ("fault_detected", "roll", 9.4)
    assert len(logged) == 1 and logged[0].startswith("FDI: roll sensor fault")


def test_a_disk_error_at_an_idle_flush_stops_the_log_not_the_caller(tmp_path: Path) -> None:
    """The daemon's timer flush (`flush_if_due`, between packets) once let the OSError out to its loop."""
    now, reported = [0.0], []
    log = McapLog(tmp_path / "idle.mcap", clock=lambda: now[0], on_error=reported.append)
    log.mavlink(START, _received(lambda mav: [mav.attitude_encode(10, 0.1, 0.2, 0.3, 0, 0, 0)])[0], 0.01)
    with open("/dev/full", "wb") as dev_full:
        os.dup2(dev_full.fileno(), log._fh.fileno())
    now[0] = 2.0
    log.flush_if_due()
    log.flush_if_due()
    assert "No space left" in (log.error or "") and reported == [log.error]
    log.close()
