"""Stream requests: the daemon asks each vehicle's autopilot for the messages the detector needs.

A ground station's default stream rates are 1-4 Hz (ArduPilot's SRn_ parameters), below the model's
tick rate, so live the daemon asks for what it needs with MAV_CMD_SET_MESSAGE_INTERVAL (COMMAND_LONG
511: param1 = message id, param2 = interval in us), sent to the vehicle's sysid, component 1, as the
alerter speaks (the vehicle's sysid, component 191, signed when the daemon signs). The rules:

- a vehicle is asked once its autopilot is heard (a HEARTBEAT from component 1 with an autopilot
  other than MAV_AUTOPILOT_INVALID), after WINDOW_S of listening: only for the streams that arrive
  slower than wanted, so a faster stream (or one a ground station set up) is never slowed down;
- one request at a time per vehicle (a COMMAND_ACK names only the command), each waiting for its
  ACK up to ACK_TIMEOUT_S and sent again (confirmation + 1) up to MAX_TRIES times without one;
- asked again, from the start, after a reboot (time_boot_ms of ATTITUDE or SYSTEM_TIME going back)
  or when the HEARTBEAT returns after SILENT_S of silence; a stream that stops (no message for
  STOP_PERIODS of its periods while the vehicle is still heard) is asked for again, up to MAX_REASKS
  times until it flows;
- what was refused (MAV_RESULT other than ACCEPTED), never answered, or accepted but not sent is
  said once per vehicle: `sys 1 refused streams: ALTITUDE (UNSUPPORTED)`; the same line is not
  said again after a reboot or a retry, a different one is.

`quadfdi daemon --no-request-streams` (config `request_streams = false`, QUADFDI_REQUEST_STREAMS=0)
turns this off, for a vehicle shared with a ground station that should be left alone. The requester
is pure: `observe` takes every received message, `due(now)` returns the packets to send and the
lines to say; `now` is monotonic seconds, so its timing is deterministic and testable.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.core.profile import VehicleProfile
from quadfdi.models.residuals import GPS_FEATURES

ACK_TIMEOUT_S = 1.0
MAX_TRIES = 3
#: Listen this long (s) to a newly heard (or rebooted) vehicle before asking for what it lacks.
WINDOW_S = 2.0
#: A stream arriving slower than this share of its wanted rate is asked for.
SHORT = 0.8
#: A stream silent for this many of its periods (and at least MIN_STOP_S) has stopped.
STOP_PERIODS = 5
MIN_STOP_S = 1.0
#: The vehicle is still heard when any message of its autopilot came within this time (s, more than
#: a HEARTBEAT period); after a longer silence its streams get time to resume.
HEARD_S = 1.5
#: A HEARTBEAT after this much silence (s) starts again from the beginning (a reboot, a link back).
SILENT_S = 3.0
#: time_boot_ms going back by more than this (ms) is a reboot (not a packet out of order).
REBOOT_BACK_MS = 1000
#: A stream that stops is asked for again at most this many times before it flows again.
MAX_REASKS = 3
#: The rate the GPS altitude is asked for where the model uses it (Hz; receivers give 5-10, ArduPilot's ground
#: station streams 1-2).
GPS_RATE_HZ = 5.0
#: The messages that carry the autopilot's boot clock.
_BOOT_CLOCKS = ("ATTITUDE", "SYSTEM_TIME")
_RETRY_RESULTS = (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_IN_PROGRESS)


def wanted_streams(profile: VehicleProfile, rate_hz: float, features: tuple[str, ...] = ()) -> dict[str, float]:
    """The messages the detector needs, at the model's tick rate (Hz): the ticks (ATTITUDE), and the
    profile's control inputs, altitude and IMU (whose compass a model from logs may read); and GPS_RAW_INT
    at GPS_RATE_HZ where the model's `features` compare the altitude with the GPS's."""
    wanted = dict.fromkeys(("ATTITUDE", profile.inputs_message, profile.altitude_message, profile.imu_message),
                           float(rate_hz))
    if any(f in GPS_FEATURES for f in features):
        wanted["GPS_RAW_INT"] = GPS_RATE_HZ
    return wanted


@dataclass(frozen=True)
class Due:
    """What the requester wants done now: packets to send, each with the sysid it is for, and lines to say."""

    packets: list[tuple[bytes, int]] = field(default_factory=list)
    said: list[str] = field(default_factory=list)


@dataclass
class _Stream:
    last: float = -math.inf  # when its latest message came (s)
    count: int = 0  # messages since the listening window started
    given_up: bool = False  # refused, never answered, or accepted and not sent: left alone until a reboot
    reasks: int = 0  # asked again since it last flowed


@dataclass
class _Request:
    name: str
    sent: float
    tries: int
    result: str = "no answer"  # what to say if it is given up


@dataclass
class _Vehicle:
    streams: dict[str, _Stream]
    heartbeat: float
    heard: float
    window: float | None  # when the listening window started; None once it was judged
    boot_ms: int | None = None
    queue: list[str] = field(default_factory=list)
    request: _Request | None = None
    problems: dict[str, str] = field(default_factory=dict)  # this round's refusals, to be said
    said: str | None = None

    def restart(self, now: float) -> None:
        """From the beginning: listen, then ask for what is short (after a reboot, all of it)."""
        self.window, self.queue, self.request, self.problems = now, [], None, {}
        for stream in self.streams.values():
            stream.count, stream.given_up, stream.reasks = 0, False, 0


class StreamRequester:
    """Asks each vehicle's autopilot for the `wanted` streams (message name -> rate, Hz). `encoder(sysid)`
    is the MAVLink encoder the daemon speaks through for that vehicle (the alerter's: one sequence and
    one signing stream per sysid/component)."""

    def __init__(self, wanted: Mapping[str, float], encoder: Callable[[int], mavlink.MAVLink]) -> None:
        for name, rate in wanted.items():
            if not hasattr(mavlink, f"MAVLINK_MSG_ID_{name}") or not 0.0 < rate <= 1e6:
                raise ValueError(f"cannot request {name} at {rate} Hz")
        self.wanted = dict(wanted)
        self.encoder = encoder
        self._vehicles: dict[int, _Vehicle] = {}

    def observe(self, msg: Any, now: float) -> None:
        """Take one received message (anything: only the autopilots' are looked at)."""
        if msg.get_srcComponent() != mavlink.MAV_COMP_ID_AUTOPILOT1:
            return
        kind, sysid = msg.get_type(), msg.get_srcSystem()
        vehicle = self._vehicles.get(sysid)
        if kind == "HEARTBEAT":
            if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return
            if vehicle is None:
                vehicle = self._vehicles[sysid] = _Vehicle({name: _Stream() for name in self.wanted}, now, now, now)
            elif now - vehicle.heartbeat > SILENT_S:
                vehicle.restart(now)
            vehicle.heartbeat = now
        if vehicle is None:
            return
        if now - vehicle.heard > HEARD_S:  # the whole vehicle was silent: its streams get time to resume
            for stream in vehicle.streams.values():
                stream.last = max(stream.last, now)
        vehicle.heard = now
        if kind in _BOOT_CLOCKS:
            self._clock(vehicle, msg.time_boot_ms, now)
        stream = vehicle.streams.get(kind)
        if stream is not None:
            stream.last = now
            stream.count += 1
            stream.reasks = 0
        if kind == "COMMAND_ACK":
            self._ack(vehicle, msg, sysid)

    def _clock(self, vehicle: _Vehicle, ms: int, now: float) -> None:
        if vehicle.boot_ms is not None and ms < vehicle.boot_ms - REBOOT_BACK_MS:
            vehicle.restart(now)
        vehicle.boot_ms = ms

    def _ack(self, vehicle: _Vehicle, msg: Any, sysid: int) -> None:
        """The answer to the request in flight, if this ACK is one for us (not a ground station's)."""
        request = vehicle.request
        if (request is None or msg.command != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
                or msg.target_system not in (0, sysid)
                or msg.target_component not in (0, self.encoder(sysid).srcComponent)):
            return
        if msg.result == mavlink.MAV_RESULT_ACCEPTED:
            vehicle.request = None
            vehicle.streams[request.name].last = max(vehicle.streams[request.name].last, request.sent)
        elif msg.result in _RETRY_RESULTS:
            request.result = _result_name(msg.result)  # asked again when the wait is over
        else:
            vehicle.request = None
            self._give_up(vehicle, request.name, _result_name(msg.result))

    def _give_up(self, vehicle: _Vehicle, name: str, why: str) -> None:
        vehicle.streams[name].given_up = True
        vehicle.problems[name] = why

    def due(self, now: float) -> Due:
        """The requests (and retries) to send now, and what to say."""
        due = Due()
        for sysid, vehicle in self._vehicles.items():
            self._judge(vehicle, now)
            request = vehicle.request
            if request is not None and now - request.sent >= ACK_TIMEOUT_S:
                if request.tries < MAX_TRIES:
                    request.sent, request.tries = now, request.tries + 1
                    due.packets.append((self._packet(sysid, request), sysid))
                    continue
                vehicle.request = None
                self._give_up(vehicle, request.name, request.result)
            if vehicle.request is None and vehicle.queue:
                vehicle.request = _Request(vehicle.queue.pop(0), now, 1)
                due.packets.append((self._packet(sysid, vehicle.request), sysid))
            elif vehicle.request is None and vehicle.problems:
                line = f"sys {sysid} refused streams: " + ", ".join(
                    f"{name} ({why})" for name, why in sorted(vehicle.problems.items()))
                vehicle.problems = {}
                if line != vehicle.said:
                    vehicle.said = line
                    due.said.append(line)
        return due

    def _judge(self, vehicle: _Vehicle, now: float) -> None:
        """Queue what the vehicle lacks: at the end of the listening window every short stream, later
        the ones that stopped while the vehicle is still heard (its other messages came on after)."""
        if vehicle.window is not None:
            if now - vehicle.window < WINDOW_S:
                return
            elapsed, vehicle.window = now - vehicle.window, None
            vehicle.queue = [name for name, rate in self.wanted.items()
                             if vehicle.streams[name].count < SHORT * rate * elapsed]
            return
        if now - vehicle.heard > HEARD_S:
            return
        for name, rate in self.wanted.items():
            stream = vehicle.streams[name]
            if (stream.given_up or name in vehicle.queue or (vehicle.request and vehicle.request.name == name)
                    or vehicle.heard - stream.last <= max(STOP_PERIODS / rate, MIN_STOP_S)):
                continue
            if stream.reasks >= MAX_REASKS:
                self._give_up(vehicle, name, "accepted, not sent")
                continue
            stream.reasks += 1
            stream.last = now  # it gets as long again to come before it is asked for once more
            vehicle.queue.append(name)

    def _packet(self, sysid: int, request: _Request) -> bytes:
        """COMMAND_LONG SET_MESSAGE_INTERVAL for the request, to the vehicle's autopilot."""
        rate = self.wanted[request.name]
        return mavlink.MAVLink_command_long_message(
            sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, request.tries - 1,
            float(getattr(mavlink, f"MAVLINK_MSG_ID_{request.name}")), round(1e6 / rate), 0, 0, 0, 0, 0,
        ).pack(self.encoder(sysid))


def _result_name(result: int) -> str:
    """`UNSUPPORTED` for MAV_RESULT_UNSUPPORTED (the number for a value MAV_RESULT does not have)."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return str(result) if entry is None else entry.name.removeprefix("MAV_RESULT_")
