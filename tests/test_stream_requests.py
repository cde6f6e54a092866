"""Stream requests: the daemon asks each vehicle's autopilot for what the detector needs with
MAV_CMD_SET_MESSAGE_INTERVAL, one request at a time, checks the ACKs, retries, asks again after a
reboot or when a stream stops, says a refusal once; against a scripted vehicle that answers like
ArduPilot (accepts most, refuses ALTITUDE), on a fake clock and then live on loopback."""

from __future__ import annotations

import io
import socket
import threading
import time
from collections.abc import Callable

import pytest
from flights import decoded, heartbeat
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.core.profile import AltitudeSource, ImuSource, InputSource, VehicleProfile
from quadfdi.daemon.config import DaemonConfig
from quadfdi.daemon.service import run_daemon
from quadfdi.daemon.streams import (
    ACK_TIMEOUT_S,
    GPS_RATE_HZ,
    MAX_TRIES,
    SILENT_S,
    WINDOW_S,
    StreamRequester,
    wanted_streams,
)
from quadfdi.models.residuals import BASE_FEATURES, FEATURES

ATTITUDE, SERVO, ALTITUDE, IMU = (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
                                  mavlink.MAVLINK_MSG_ID_ALTITUDE, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU)
WANTED = wanted_streams(VehicleProfile(inputs=InputSource.SERVO_OUTPUT_RAW), 10.0)
REFUSED_LINE = "sys 1 refused streams: ALTITUDE (UNSUPPORTED)"


class ScriptedArduPilot:
    """A vehicle's autopilot (component 1) as ArduPilot answers: HEARTBEAT (ARDUPILOTMEGA, QUADROTOR) and
    SYSTEM_TIME every `heartbeat_s`, a COMMAND_ACK for each SET_MESSAGE_INTERVAL addressed to it
    (UNSUPPORTED for the `refuse` ids, none at all without `answer`), then each accepted stream at its
    interval (but the `mute` ids, accepted and never sent), fake values; `reboot` restarts time_boot_ms
    and turns every stream off."""

    def __init__(self, sysid: int = 1, refuse: tuple[int, ...] = (ALTITUDE,), answer: bool = True,
                 heartbeat_s: float = 1.0, mute: tuple[int, ...] = ()) -> None:
        self.sysid, self.refuse, self.answer, self.heartbeat_s = sysid, refuse, answer, heartbeat_s
        self.mute = mute
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        self.parser = mavlink.MAVLink(None)
        self.boot: float | None = None
        self.next_heartbeat = -1.0
        self.streams: dict[int, list[float]] = {}  # msgid -> [interval s, next due]
        self.requests: list[mavlink.MAVLink_command_long_message] = []  # every COMMAND_LONG received
        self.silent = False  # sends nothing (the vehicle off the link), its schedule paused

    def reboot(self, now: float) -> None:
        self.boot, self.streams = now, {}

    def receive(self, data: bytes, now: float) -> list[bytes]:
        """The vehicle's answers to what the daemon sent."""
        answers = []
        for msg in self.parser.parse_buffer(data) or ():
            if msg.get_type() != "COMMAND_LONG":
                continue
            self.requests.append(msg)
            if (msg.target_system, msg.target_component) != (self.sysid, 1) or not self.answer or self.silent:
                continue
            msgid, result = int(msg.param1), mavlink.MAV_RESULT_ACCEPTED
            if msg.command != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL or msgid in self.refuse:
                result = mavlink.MAV_RESULT_UNSUPPORTED
            else:
                self.streams[msgid] = [msg.param2 * 1e-6, now]
            answers.append(mavlink.MAVLink_command_ack_message(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()).pack(self.mav))
        return answers

    def step(self, now: float) -> list[bytes]:
        """What the vehicle sends by `now`."""
        if self.boot is None:
            self.boot = now
        if self.silent:
            return []
        ms = int((now - self.boot) * 1000)
        out = []
        if now >= self.next_heartbeat:
            self.next_heartbeat = now + self.heartbeat_s
            out += [mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                      0, 0, mavlink.MAV_STATE_ACTIVE, 3),
                    mavlink.MAVLink_system_time_message(0, ms)]
        for msgid, due in self.streams.items():
            if now >= due[1]:
                due[1] = max(due[1] + due[0], now)
                if msgid not in self.mute:
                    out.append(_fake(msgid, ms))
        return [m.pack(self.mav) for m in out]


def _fake(msgid: int, ms: int):
    """A message of that id with zeros (1500 us servo outputs) and the boot time."""
    cls = mavlink.mavlink_map[msgid]
    values = {name: 1500 if name.startswith("servo") else 0 for name in cls.fieldnames}
    values.update({"time_boot_ms": ms} if "time_boot_ms" in values else {"time_usec": ms * 1000})
    return cls(**values)


def _encoder(sysid: int) -> mavlink.MAVLink:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=191)


class Bench:
    """A requester and a scripted vehicle on a fake clock, every packet passed both ways each `dt`."""

    def __init__(self, vehicle: ScriptedArduPilot | None = None, wanted: dict[str, float] | None = None) -> None:
        self.vehicle = vehicle or ScriptedArduPilot()
        encoders: dict[int, mavlink.MAVLink] = {}
        self.requester = StreamRequester(wanted or WANTED, lambda s: encoders.setdefault(s, _encoder(s)))
        self.parser = mavlink.MAVLink(None)
        self.now = 0.0
        self.said: list[str] = []
        self.sent: list[tuple[float, mavlink.MAVLink_command_long_message]] = []

    def run(self, seconds: float, dt: float = 0.01, extra: Callable[[float], list] = lambda now: []) -> None:
        for _ in range(round(seconds / dt)):
            self.now += dt
            for data in self.vehicle.step(self.now):
                self._observe(data)
            for msg in extra(self.now):
                self.requester.observe(msg, self.now)
            due = self.requester.due(self.now)
            self.said += due.said
            for data, sysid in due.packets:
                assert sysid == self.vehicle.sysid
                self.sent += [(self.now, m) for m in self.parser.parse_buffer(data) or ()]
                for answer in self.vehicle.receive(data, self.now):
                    self._observe(answer)

    def _observe(self, data: bytes) -> None:
        for msg in self.parser.parse_buffer(data) or ():
            self.requester.observe(msg, self.now)

    def asked(self) -> list[int]:
        """The message ids asked for, in order (retries included)."""
        return [int(m.param1) for _, m in self.sent]


def test_asks_for_the_missing_streams_at_the_model_rate_one_at_a_time_as_the_daemon() -> None:
    bench = Bench()
    bench.run(WINDOW_S - 0.1)
    assert bench.sent == []  # listening first
    bench.run(3.0)
    assert bench.asked() == [ATTITUDE, SERVO, ALTITUDE, IMU]
    for _, msg in bench.sent:
        assert (msg.get_srcSystem(), msg.get_srcComponent(), msg.target_system, msg.target_component) == (1, 191, 1, 1)
        assert (msg.command, msg.param2, msg.confirmation) == (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 100_000, 0)
    # one at a time: each request went out once the previous one's ACK was in (a 10 ms step later)
    times = [t for t, _ in bench.sent]
    assert all(0.0 < b - a < 0.05 for a, b in zip(times, times[1:], strict=False))
    assert bench.said == [REFUSED_LINE]
    bench.run(10.0)  # the streams flow: nothing more is asked or said
    assert len(bench.sent) == 4 and bench.said == [REFUSED_LINE]
    assert set(bench.vehicle.streams) == {ATTITUDE, SERVO, IMU}


def test_wanted_streams_are_the_ticks_inputs_altitude_and_imu() -> None:
    profile = VehicleProfile(altitude=AltitudeSource.GLOBAL_POSITION_INT)
    assert wanted_streams(profile, 10.0) == {
        "ATTITUDE": 10.0, "ACTUATOR_CONTROL_TARGET": 10.0, "GLOBAL_POSITION_INT": 10.0, "HIGHRES_IMU": 10.0}
    assert wanted_streams(VehicleProfile(imu=ImuSource.SCALED_IMU, altitude=AltitudeSource.HIGHRES_IMU), 20.0) == {
        "ATTITUDE": 20.0, "ACTUATOR_CONTROL_TARGET": 20.0, "HIGHRES_IMU": 20.0, "SCALED_IMU": 20.0}
    with pytest.raises(ValueError, match="NOT_A_MESSAGE"):
        StreamRequester({"NOT_A_MESSAGE": 10.0}, _encoder)


def test_a_model_that_reads_the_gps_altitude_asks_for_it_too() -> None:
    profile = VehicleProfile(altitude=AltitudeSource.HIGHRES_IMU)
    assert "GPS_RAW_INT" not in wanted_streams(profile, 10.0, BASE_FEATURES)
    assert wanted_streams(profile, 10.0, FEATURES) == {"ATTITUDE": 10.0, "ACTUATOR_CONTROL_TARGET": 10.0,
                                                       "HIGHRES_IMU": 10.0, "GPS_RAW_INT": GPS_RATE_HZ}


def test_streams_already_at_the_rate_are_left_alone() -> None:
    """A faster stream (or one a ground station set up) is never slowed down by our request."""
    vehicle = ScriptedArduPilot()
    vehicle.streams = {ATTITUDE: [0.02, 0.0], SERVO: [0.1, 0.0], IMU: [0.1, 0.0]}  # ALTITUDE missing
    bench = Bench(vehicle)
    bench.run(10.0)
    assert bench.asked() == [ALTITUDE] and bench.said == [REFUSED_LINE]


def test_no_answer_is_asked_again_then_given_up_and_said() -> None:
    bench = Bench(ScriptedArduPilot(answer=False), wanted={"ATTITUDE": 10.0, "ALTITUDE": 10.0})
    bench.run(WINDOW_S + 2 * MAX_TRIES * ACK_TIMEOUT_S + 1.0)
    assert bench.asked() == [ATTITUDE] * MAX_TRIES + [ALTITUDE] * MAX_TRIES
    assert [m.confirmation for _, m in bench.sent] == list(range(MAX_TRIES)) * 2
    times = [t for t, _ in bench.sent]
    assert all(b - a == pytest.approx(ACK_TIMEOUT_S, abs=0.02) for a, b in zip(times, times[1:], strict=False))
    assert bench.said == ["sys 1 refused streams: ALTITUDE (no answer), ATTITUDE (no answer)"]
    bench.run(10.0)
    assert len(bench.sent) == 2 * MAX_TRIES and len(bench.said) == 1  # given up: no flood, said once


def test_acks_for_someone_else_or_another_command_are_not_ours() -> None:
    """A ground station's SET_MESSAGE_INTERVAL is ACKed to it (sys 255, component 190): not an answer to us."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    foreign = [mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_DENIED,
                                                   0, 0, 255, 190),
               mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_RESULT_DENIED,
                                                   0, 0, 1, 191)]
    parser = mavlink.MAVLink(None)
    acks = [parser.parse_buffer(m.pack(mav))[0] for m in foreign]
    bench = Bench(ScriptedArduPilot(answer=False), wanted={"ATTITUDE": 10.0})
    bench.run(WINDOW_S + 0.5, extra=lambda now: acks)
    assert bench.asked() == [ATTITUDE] and bench.said == []  # still waiting for its own answer
    bench.run(MAX_TRIES * ACK_TIMEOUT_S)
    assert bench.said == ["sys 1 refused streams: ATTITUDE (no answer)"]


def test_a_reboot_is_asked_again_and_the_same_refusal_not_said_again() -> None:
    bench = Bench()
    bench.run(5.0)
    assert len(bench.sent) == 4
    bench.vehicle.reboot(bench.now)  # time_boot_ms starts again, every stream off
    bench.run(5.0)
    assert bench.asked() == [ATTITUDE, SERVO, ALTITUDE, IMU] * 2
    assert bench.said == [REFUSED_LINE]  # refused again: not said again
    assert set(bench.vehicle.streams) == {ATTITUDE, SERVO, IMU}


def test_a_heartbeat_back_after_silence_with_the_streams_off_is_asked_again() -> None:
    bench = Bench()
    bench.run(5.0)
    bench.vehicle.silent, bench.vehicle.streams = True, {}  # its clock goes on: no time going back to see
    bench.run(4.0)
    assert len(bench.sent) == 4  # a vehicle that is not heard is not asked
    bench.vehicle.silent = False
    bench.run(5.0)
    assert bench.asked() == [ATTITUDE, SERVO, ALTITUDE, IMU] * 2


@pytest.mark.parametrize("silent_s", [0.5, 1.8, 4.0])
def test_a_link_dropout_whose_streams_come_back_asks_for_none_of_them(silent_s: float) -> None:
    """Streams that resume with the vehicle are not asked for; after a silence that may have been a
    reboot (the HEARTBEAT gone for longer than SILENT_S) the refused one is asked again, not said again."""
    bench = Bench()
    bench.run(5.0)
    bench.vehicle.silent = True
    bench.run(silent_s)
    bench.vehicle.silent = False
    bench.run(5.0)
    assert bench.asked()[4:] == ([ALTITUDE] if silent_s > SILENT_S else []) and bench.said == [REFUSED_LINE]


def test_a_stream_that_stops_while_the_vehicle_is_heard_is_asked_for_again() -> None:
    bench = Bench()
    bench.run(5.0)
    del bench.vehicle.streams[SERVO]  # e.g. a ground station set its rate to 0
    bench.run(0.9)
    assert len(bench.sent) == 4  # five periods, at least 1 s, before it counts as stopped
    bench.run(0.5)
    assert bench.asked()[4:] == [SERVO] and SERVO in bench.vehicle.streams
    bench.run(10.0)
    assert len(bench.sent) == 5 and bench.said == [REFUSED_LINE]


def test_a_stream_accepted_but_never_sent_is_given_up_and_said() -> None:
    bench = Bench(ScriptedArduPilot(refuse=(), mute=(ALTITUDE,)), wanted={"ATTITUDE": 10.0, "ALTITUDE": 10.0})
    bench.run(20.0)
    assert bench.asked() == [ATTITUDE, ALTITUDE, ALTITUDE, ALTITUDE, ALTITUDE]  # asked, then 3 more times
    assert bench.said == ["sys 1 refused streams: ALTITUDE (accepted, not sent)"]


def test_only_an_autopilot_is_asked() -> None:
    """Our own HEARTBEAT (MAV_AUTOPILOT_INVALID), a ground station's, a gimbal's: none is a vehicle to ask."""
    requester = StreamRequester(WANTED, _encoder)
    others = [heartbeat(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, compid=1),
              heartbeat(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, sysid=255, compid=190),
              heartbeat(mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, compid=154),
              decoded(mavlink.MAVLink_attitude_message(5, 0, 0, 0, 0, 0, 0))]
    for k in range(100):
        for msg in others:
            requester.observe(msg, k * 0.1)
        assert requester.due(k * 0.1).packets == []


# Live: the real daemon on loopback, the scripted vehicle in a thread.

def _fly(cfg_changes: dict, script: Callable[[ScriptedArduPilot, io.StringIO, float], bool],
         limit_s: float = 30.0) -> tuple[ScriptedArduPilot, str]:
    """Run the daemon (listening on loopback) and the scripted vehicle sending to it until `script(vehicle,
    stderr, elapsed)` says done (or `limit_s`); the vehicle and the daemon's stderr."""
    cfg = DaemonConfig.defaults(listen="udpin:127.0.0.1:0", inputs="servo_output_raw", residual_hz=0, **cfg_changes)
    stop, ready, err = threading.Event(), threading.Event(), io.StringIO()
    address: list = []
    daemon = threading.Thread(target=run_daemon, kwargs={
        "cfg": cfg, "stop": stop, "err": err, "out": io.StringIO(),
        "on_ready": lambda link: (address.append(link.address), ready.set())})
    vehicle = ScriptedArduPilot(heartbeat_s=0.5)
    daemon.start()
    try:
        assert ready.wait(60)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind(("127.0.0.1", 0))
            sock.settimeout(0.005)
            start = time.monotonic()
            while (now := time.monotonic()) - start < limit_s and not script(vehicle, err, now - start):
                for data in vehicle.step(now):
                    sock.sendto(data, address[0])
                try:
                    for answer in vehicle.receive(sock.recv(65535), time.monotonic()):
                        sock.sendto(answer, address[0])
                except TimeoutError:
                    pass
    finally:
        stop.set()
        daemon.join(timeout=20)
    assert not daemon.is_alive()
    return vehicle, err.getvalue()


def test_the_daemon_asks_a_scripted_ardupilot_and_asks_again_after_its_reboot() -> None:
    phase = {"rebooted_at": None}

    def script(vehicle: ScriptedArduPilot, err: io.StringIO, elapsed: float) -> bool:
        if phase["rebooted_at"] is None and REFUSED_LINE in err.getvalue() and elapsed > 5.0:
            phase["rebooted_at"] = elapsed
            phase["before"] = len(vehicle.requests)
            vehicle.reboot(time.monotonic())
        return len(vehicle.requests) >= 8 and elapsed - (phase["rebooted_at"] or elapsed) > 1.0

    vehicle, err = _fly({}, script)
    asked = [(int(m.param1), m.param2, m.target_system, m.target_component, m.get_srcSystem(), m.get_srcComponent())
             for m in vehicle.requests]
    expected = [(msgid, 100_000, 1, 1, 1, 191) for msgid in (ATTITUDE, SERVO, ALTITUDE, IMU)]
    assert phase.get("before") == 4, err  # all four, then nothing more until the reboot
    assert asked == expected * 2
    assert all(m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL for m in vehicle.requests)
    assert [line for line in err.splitlines() if "streams" in line] == [f"quadfdi daemon: {REFUSED_LINE}"]
    assert set(vehicle.streams) == {ATTITUDE, SERVO, IMU}


def test_with_request_streams_off_the_daemon_sends_no_command() -> None:
    vehicle, err = _fly({"request_streams": False}, lambda vehicle, err, elapsed: elapsed > WINDOW_S + 2.0)
    assert vehicle.requests == [] and "streams" not in err
