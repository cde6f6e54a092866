"""A vehicle the model cannot watch is reported, live: STATUSTEXT NOTICE `FDI: not monitoring sys 1:
no control inputs`, repeated every repeat_s while it lasts, `FDI: monitoring sys 1` once it ends, the
full reason once on stderr and in systemd STATUS=; replay logs the same notices in /fdi/alerts."""

from __future__ import annotations

import io
import json
import socket
import threading
import time
from pathlib import Path

import pytest
from flights import START_S, heartbeat, messages, statustexts
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.daemon.alerter import Alerter
from quadfdi.daemon.config import DaemonConfig
from quadfdi.daemon.mcap_log import McapLog, read_mcap
from quadfdi.daemon.monitor import Monitor, replay
from quadfdi.daemon.service import run_daemon, status_line
from quadfdi.daemon.sources import MemorySource, Message
from quadfdi.models.bundle import Bundle
from quadfdi.sim.run import FlightLog, simulate
from quadfdi.sim.scenario import QUICK_REFERENCES, Scenario

NOT_MONITORING = (1, mavlink.MAV_SEVERITY_NOTICE, "FDI: not monitoring sys 1: no control inputs")
MONITORING = (1, mavlink.MAV_SEVERITY_NOTICE, "FDI: monitoring sys 1")


@pytest.fixture(scope="module")
def flight() -> FlightLog:
    """50 s without a fault, with the example's sensor noise."""
    return simulate(Scenario.from_dict({"duration_s": 50.0, "rate_hz": 10, "seed": 7,
                                        "reference": QUICK_REFERENCES["sines"],
                                        "noise_std": {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003}}))


def _drop(kind: str, before_s: float = float("inf")):
    """An edit that drops the messages of one type sent before flight time `before_s`."""
    return lambda t, msg: () if msg.get_type() == kind and t < before_s else (msg,)


def _live(received: list[Message], repeat_s: float = 30.0, **options) -> tuple[Monitor, list[tuple[float, tuple]]]:
    """The received messages through a Monitor with an alerter, timed by their receive time as a daemon
    would (housekeeping after each); the STATUSTEXTs it sent, with their flight times."""
    sent: list[tuple[float, bytes]] = []
    clock = [0.0]
    mon = Monitor(Bundle.load(), alerter=Alerter(lambda data, sysid: sent.append((clock[0], data)),
                                                 repeat_s=repeat_s), **options)
    for item in received:
        clock[0] = item.t_recv - START_S
        mon.handle(item, now=item.t_recv)
        mon.housekeeping(item.t_recv)
    return mon, [(t, text) for t, data in sent for text in statustexts([data])]


def test_no_control_inputs_is_said_and_repeated_while_it_lasts_and_raises_nothing(flight: FlightLog) -> None:
    changes: list = []
    mon, said = _live(messages(flight, _drop("ACTUATOR_CONTROL_TARGET")), repeat_s=10.0,
                      on_monitoring=lambda sysid, reason: changes.append((sysid, reason)))
    assert [text for _, text in said] == [NOT_MONITORING] * 5  # said at 5 s, then every 10 s to the end
    times = [t for t, _ in said]
    assert 5.0 <= times[0] <= 6.0 and all(9.9 <= b - a <= 10.2 for a, b in zip(times, times[1:], strict=False))
    assert changes == [(1, "no control inputs (ACTUATOR_CONTROL_TARGET) at the tick rate")]
    assert mon.pipeline.vehicles[1].events == [] and mon.watch.not_monitoring() == {1: changes[0][1]}


def test_a_vehicle_that_starts_sending_inputs_becomes_monitored(flight: FlightLog) -> None:
    mon, said = _live(messages(flight, _drop("ACTUATOR_CONTROL_TARGET", before_s=30.0)), repeat_s=10.0)
    assert [text for _, text in said] == [NOT_MONITORING] * 4 + [MONITORING]  # no repeat after the clearing
    assert 37.0 <= said[-1][0] <= 39.0  # inputs from 30 s, then the classifier's 7.2 s warm-up
    assert mon.watch.not_monitoring() == {} and mon.pipeline.vehicles[1].classified > 0


def test_heartbeats_but_no_attitude_for_five_seconds(flight: FlightLog) -> None:
    mon, said = _live(messages(flight, _drop("ATTITUDE", before_s=8.0)))
    no_attitude = (1, mavlink.MAV_SEVERITY_NOTICE, "FDI: not monitoring sys 1: no ATTITUDE")
    assert [text for _, text in said] == [no_attitude, MONITORING]
    assert 5.0 <= said[0][0] <= 6.1  # the first HEARTBEAT came at 0.1 s, they come once a second
    assert 15.0 <= said[1][0] <= 17.0  # ATTITUDE from 8 s, then the warm-up


def test_a_vehicle_of_another_type_is_said_at_its_first_heartbeat(flight: FlightLog) -> None:
    edit = lambda t, msg: (heartbeat(mavlink.MAV_TYPE_SUBMARINE),) if msg.get_type() == "HEARTBEAT" else (msg,)  # noqa: E731
    mon, said = _live(messages(flight, edit), repeat_s=20.0)
    text = (1, mavlink.MAV_SEVERITY_NOTICE, "FDI: not monitoring sys 1: type SUBMARINE")
    assert said == [(pytest.approx(0.1), text), (pytest.approx(20.1), text), (pytest.approx(40.1), text)]
    assert mon.pipeline.vehicles[1].events == []


def test_heartbeats_flipping_the_vehicle_type_cannot_flood_the_ground_station(flight: FlightLog) -> None:
    """Five HEARTBEATs a second, alternating SUBMARINE and HEXAROTOR (each a new reason): judged at most
    once a second."""
    types = (mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_TYPE_HEXAROTOR)

    def edit(t: float, msg):
        if msg.get_type() != "ATTITUDE" or round(t * 10) % 2:
            return (msg,)
        return msg, heartbeat(types[round(t * 10) // 2 % 2])

    _, said = _live(messages(flight, _drop("HEARTBEAT")), repeat_s=1000.0)
    assert said == []  # the premise: without HEARTBEATs nothing is said
    _, said = _live(messages(flight, lambda t, msg: [out for m in _drop("HEARTBEAT")(t, msg) for out in edit(t, m)]),
                    repeat_s=1000.0)
    assert 2 <= len(said) <= 51, len(said)  # 50 s of flight: one judgement a second at most (250 flips)


def test_replay_logs_the_notices_live_sends(flight: FlightLog, tmp_path: Path) -> None:
    received = messages(flight, _drop("ACTUATOR_CONTROL_TARGET", before_s=30.0))
    _live(received, repeat_s=1e6, log=McapLog(tmp_path / "live.mcap"))[0].close()
    summary = replay(Bundle.load(), MemorySource(received), log=McapLog(tmp_path / "replay.mcap"))

    def records(path: Path, topic: str) -> list[tuple[int, int, dict]]:
        return [(m.log_time, m.publish_time, json.loads(m.data)) for c, m in read_mcap(path) if c.topic == topic]

    live = records(tmp_path / "live.mcap", "/fdi/alerts")
    assert [r["message"] for _, _, r in live] == [NOT_MONITORING[2], MONITORING[2]]
    assert records(tmp_path / "replay.mcap", "/fdi/alerts") == live
    states = records(tmp_path / "replay.mcap", "/fdi/state")
    assert states == records(tmp_path / "live.mcap", "/fdi/state")
    # /fdi/state carries the full reason while the vehicle is not monitored, none once it is
    during = [r["reason"] for _, t, r in states if 6e9 <= t < 37e9]
    assert set(during) == {"no control inputs (ACTUATOR_CONTROL_TARGET) at the tick rate"}
    assert states[-1][2]["reason"] is None
    # over the whole flight the inputs were missing 60 % of the time: the summary says so
    assert summary.vehicles[1]["not_applicable"] == "no control inputs (ACTUATOR_CONTROL_TARGET) at the tick rate"


def test_status_line_names_the_vehicles_not_monitored(flight: FlightLog) -> None:
    mon, _ = _live(messages(flight, _drop("ACTUATOR_CONTROL_TARGET")))
    assert status_line(mon, 10.0, None) == ("1 vehicles, 10 ticks/s, active faults: none; "
                                            "not monitoring: sys 1 (no control inputs)")


def test_the_daemon_says_it_once_on_stderr_and_to_the_ground_station(flight: FlightLog) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        gcs.bind(("127.0.0.1", 0))
        gcs.settimeout(0.2)
        cfg = DaemonConfig.defaults(listen="udpin:127.0.0.1:0", reply=False, inputs="servo_output_raw",
                                    alerts=[f"udpout:127.0.0.1:{gcs.getsockname()[1]}"])
        stop, ready, err = threading.Event(), threading.Event(), io.StringIO()
        address: list = []
        worker = threading.Thread(target=run_daemon, kwargs={
            "cfg": cfg, "stop": stop, "err": err, "out": io.StringIO(),
            "on_ready": lambda link: (address.append(link.address), ready.set())})
        worker.start()
        got: list[bytes] = []
        try:
            assert ready.wait(60)
            for item in messages(flight, _drop("SERVO_OUTPUT_RAW")):
                tx.sendto(bytes(item.msg.get_msgbuf()), address[0])
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline and not any("not monitoring" in t for _, _, t in statustexts(got)):
                try:
                    got.append(gcs.recv(65535))
                except TimeoutError:
                    pass
        finally:
            stop.set()
            worker.join(timeout=20)
    assert not worker.is_alive()
    parser = mavlink.MAVLink(None)
    texts = [(m.get_srcSystem(), m.get_srcComponent(), m.severity, m.text) for data in got
             for m in parser.parse_buffer(data) or () if m.get_type() == "STATUSTEXT"]
    assert (1, 191, mavlink.MAV_SEVERITY_NOTICE, "FDI: not monitoring sys 1: no control inputs") in texts
    lines = [line for line in err.getvalue().splitlines() if "monitoring" in line]
    assert lines == ["quadfdi daemon: not monitoring sys 1: model does not apply: "
                     "no control inputs (SERVO_OUTPUT_RAW) at the tick rate"]


def test_a_vehicle_on_the_ground_is_said_once_and_monitored_after_takeoff(flight: FlightLog) -> None:
    """Under a profile with a ground thrust (ArduPilot's, from `quadfdi profile`), a vehicle whose motors idle is
    on the ground: a normal state, said once at INFO and not repeated like a failure; in the air it is watched."""
    from quadfdi.core.profile import VehicleProfile
    from quadfdi.models.align import Aligner

    def idle_until_20_s(t: float, msg):
        if msg.get_type() == "ACTUATOR_CONTROL_TARGET" and t < 20.0:
            msg.controls = [0.0] * 8  # no thrust, no moments: the motors idle
        return (msg,)

    profile = VehicleProfile(airborne_thrust=0.025)
    mon, said = _live(messages(flight, idle_until_20_s), repeat_s=5.0, aligner=Aligner(profile))
    on_ground = (1, mavlink.MAV_SEVERITY_INFO, "FDI: not monitoring sys 1: on the ground")
    assert [text for _, text in said] == [on_ground, MONITORING]
    assert 5.0 <= said[0][0] <= 6.1 and 28.0 <= said[1][0] <= 31.0  # 2 s settling and the warm-up after 20 s
    assert mon.pipeline.vehicles[1].on_ground >= 200 and mon.pipeline.vehicles[1].events == []
