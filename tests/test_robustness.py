"""Hostile and broken input on the live ingest path: the daemon keeps working, loses nothing it
could decode, and raises no false alarm. Each test runs the real daemon loop on loopback."""

from __future__ import annotations

import io
import json
import math
import random
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import pytest
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.daemon.config import DaemonConfig
from quadfdi.daemon.demo import demo_scenario
from quadfdi.daemon.mcap_log import read_mcap
from quadfdi.daemon.service import DaemonStats, run_daemon
from quadfdi.sim.run import FlightLog, simulate
from quadfdi.sim.scenario import QUICK_REFERENCES, Scenario
from quadfdi.sim.telemetry import flight_packets


@dataclass
class Run:
    stats: DaemonStats
    raw: list[bytes]  # /mavlink/raw of the MCAP, in order
    alerts: list[str]


def _daemon(tmp_path: Path, send: Callable[[socket.socket, tuple], None], **options) -> Run:
    """Run the daemon, let `send(sock, address)` feed it, stop it; what it logged and said."""
    cfg = DaemonConfig.defaults(listen="udpin:127.0.0.1:0", mcap=str(tmp_path / "run.mcap"), reply=False, **options)
    stop, ready = threading.Event(), threading.Event()
    address: list[tuple] = []
    result: dict[str, DaemonStats] = {}

    def on_ready(link) -> None:
        address.append(link.address)
        ready.set()

    worker = threading.Thread(target=lambda: result.setdefault("s", run_daemon(cfg, stop=stop, on_ready=on_ready)))
    worker.start()
    try:
        assert ready.wait(60)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            tx.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
            send(tx, address[0])
        time.sleep(0.5)
    finally:
        stop.set()
        worker.join(timeout=20)
    assert not worker.is_alive()
    raw, alerts = [], []
    for channel, message in read_mcap(tmp_path / "run.mcap"):
        if channel.topic == "/mavlink/raw":
            raw.append(bytes(message.data))
        elif channel.topic == "/fdi/alerts":
            alerts.append(json.loads(message.data)["message"])
    return Run(result["s"], raw, alerts)


def _paced(tx: socket.socket, address: tuple, datagrams: Iterable[bytes], every: int = 40) -> None:
    for i, data in enumerate(datagrams):
        tx.sendto(data, address)
        if i % every == every - 1 or len(data) > 10_000:
            time.sleep(0.002)  # loopback is fast; do not overrun the receive buffer


_FREE: dict[float, FlightLog] = {}


def _free_flight(duration: float = 30.0) -> FlightLog:
    """A noisy, windy fault-free flight (cached per duration)."""
    if duration not in _FREE:
        _FREE[duration] = simulate(Scenario.from_dict({
            "duration_s": duration, "rate_hz": 10, "seed": 11, "reference": QUICK_REFERENCES["sines"],
            "noise_std": {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003},
            "wind": {"force_std_n": 0.2, "torque_std_nm": 0.002, "corr_time_s": 2.0}}))
    return _FREE[duration]


def _over(tx: socket.socket, address: tuple, datagrams: list[bytes], seconds: float) -> None:
    """Send evenly over `seconds` of wall time (a rate the daemon is meant to keep up with)."""
    start = time.monotonic()
    for i, data in enumerate(datagrams):
        tx.sendto(data, address)
        if i % 100 == 99:
            time.sleep(max(0.0, start + seconds * (i + 1) / len(datagrams) - time.monotonic()))


def _packets(log: FlightLog, sysid: int = 1) -> list[bytes]:
    return [p.data for p in flight_packets(log, sysid)]


def test_garbage_between_the_packets_of_a_flight(tmp_path: Path) -> None:
    good = _packets(_free_flight())
    rng = random.Random(1)
    ok = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    bad_crc = bytearray(mavlink.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0).pack(ok))
    bad_crc[-2] ^= 0x55
    v1 = mavlink1.MAVLink(None, srcSystem=7, srcComponent=1)
    unknown = bytearray(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(ok))
    unknown[7:10] = (200_000).to_bytes(3, "little")  # a message id nobody defines
    hostile = [b"", bytes(rng.getrandbits(8) for _ in range(300)), good[5][:9], bytes(bad_crc), bytes(unknown),
               b"\xfd" * 65_507, b"\xfe\xff" + bytes(300),
               mavlink1.MAVLink_attitude_message(5, math.nan, math.inf, -math.inf, 0, 0, 0).pack(v1),
               mavlink.MAVLink_attitude_message(10, 1e30, -1e30, 3.0, 0, 0, 0).pack(mavlink.MAVLink(None, 9, 1)),
               mavlink.MAVLink_altitude_message(0, math.nan, 0, 0, 0, 0, 0).pack(mavlink.MAVLink(None, 9, 1))]
    mixed = []
    for i, data in enumerate(good):
        mixed.append(data)
        if i % 7 == 0:
            mixed.append(hostile[(i // 7) % len(hostile)])
    run = _daemon(tmp_path, lambda tx, a: _paced(tx, a, mixed))
    assert not run.stats.errors and not run.stats.events and not run.alerts
    assert run.stats.link["datagrams"] == len(mixed)
    assert [p for p in run.raw if p in set(good)] == good  # every good packet, in order, byte for byte
    assert run.stats.link["bad"] > 0 and run.stats.link["empty"] > 0


def test_loss_duplicates_reordering_and_a_flood_raise_nothing(tmp_path: Path) -> None:
    good = _packets(_free_flight())
    rng = random.Random(2)
    stream: list[bytes] = []
    for i, data in enumerate(good):
        if (i // 40) % 5 == 0 and rng.random() < 0.2:
            continue  # bursts of 20 % loss
        stream.append(data)
        if rng.random() < 0.05:
            stream.append(data)  # duplicated
    for i in range(0, len(stream) - 1, 23):
        stream[i], stream[i + 1] = stream[i + 1], stream[i]  # reordered neighbours
    run = _daemon(tmp_path, lambda tx, a: _paced(tx, a, stream, every=400))  # ~10x the normal rate
    assert not run.stats.errors and not run.stats.events and not run.alerts
    assert len(run.raw) == run.stats.messages == run.stats.link["messages"]


def test_time_jumps_and_a_reboot_mid_flight(tmp_path: Path) -> None:
    log = _free_flight(40.0)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    jumped = []
    for data in _packets(log):
        msg = mav.parse_buffer(data)[0]
        if msg.get_type() == "ATTITUDE" and 15_000 <= msg.time_boot_ms < 25_000:
            msg.time_boot_ms += 3_600_000  # the clock jumps an hour forward, then back
            data = msg.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1))
        jumped.append(data)
    reboot = _packets(log)  # the same vehicle again from time_boot_ms 0: a reboot
    run = _daemon(tmp_path, lambda tx, a: _paced(tx, a, jumped + reboot))
    assert not run.stats.errors and not run.stats.events and not run.alerts


def test_fifty_vehicles_on_one_port_and_one_that_vanishes(tmp_path: Path) -> None:
    log = _free_flight(20.0)
    per_vehicle = [_packets(log, sysid) for sysid in range(1, 51)]
    per_vehicle[9] = per_vehicle[9][: len(per_vehicle[9]) // 3]  # sysid 10 goes away early
    interleaved = []
    for i in range(max(map(len, per_vehicle))):
        interleaved += [v[i] for v in per_vehicle if i < len(v)]
    # 50 vehicles at 10 Hz is ~3100 messages/s; this sends them 2x faster than real time
    run = _daemon(tmp_path, lambda tx, a: _over(tx, a, interleaved, seconds=10.0), residual_hz=0.0)
    assert not run.stats.errors and not run.stats.events and not run.alerts
    assert run.stats.messages == len(interleaved)


def test_the_fault_is_still_found_after_hostile_input(tmp_path: Path) -> None:
    rng = random.Random(3)
    noise = [bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 400))) for _ in range(300)]
    faulty = _packets(simulate(demo_scenario(26.0)))
    run = _daemon(tmp_path, lambda tx, a: _paced(tx, a, noise + faulty))
    assert [(e.event.value, e.fault) for e in run.stats.events] == [("fault_detected", "roll")]
    assert run.alerts == [f"FDI: roll sensor fault (p={run.stats.events[0].confidence:.2f})"]


@pytest.mark.parametrize("size", [0, 1, 6, 280, 65_507])
def test_single_odd_datagrams(tmp_path: Path, size: int) -> None:
    run = _daemon(tmp_path, lambda tx, a: tx.sendto(struct.pack("B", 0xFD) * size, a))
    assert not run.stats.errors and run.stats.link["datagrams"] == 1 and run.raw == []


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full to simulate a full disk")
def test_a_full_disk_is_reported_once_and_detection_goes_on(tmp_path: Path) -> None:
    cfg = DaemonConfig.defaults(listen="udpin:127.0.0.1:0", mcap="/dev/full", reply=False)
    err, stop, ready, address, out = io.StringIO(), threading.Event(), threading.Event(), [], {}
    worker = threading.Thread(target=lambda: out.setdefault("s", run_daemon(
        cfg, stop=stop, err=err, on_ready=lambda link: (address.append(link.address), ready.set()))))
    worker.start()
    try:
        assert ready.wait(60)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            _paced(tx, address[0], _packets(simulate(demo_scenario(26.0))))
        time.sleep(0.5)
    finally:
        stop.set()
        worker.join(timeout=20)
    lines = [line for line in err.getvalue().splitlines() if "MCAP log stopped" in line]
    assert len(lines) == 1 and "/dev/full" in lines[0] and "detection and alerts go on" in lines[0]
    assert [(e.event.value, e.fault) for e in out["s"].events] == [("fault_detected", "roll")]
    assert out["s"].alerts_sent["STATUSTEXT"] == 1  # the alert still went out


def test_a_flight_sent_as_mavlink_1_is_monitored_like_mavlink_2(tmp_path: Path) -> None:
    parser, v1 = mavlink.MAVLink(None), mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    packets = [parser.parse_buffer(p)[0].pack(v1, force_mavlink1=True) for p in _packets(simulate(demo_scenario(26.0)))]
    assert all(p[0] == 0xFE for p in packets)
    run = _daemon(tmp_path, lambda tx, a: _paced(tx, a, packets))
    assert [(e.event.value, e.fault) for e in run.stats.events] == [("fault_detected", "roll")]
    assert run.raw == packets
