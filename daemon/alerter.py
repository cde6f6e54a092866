"""What the daemon says to ground stations: STATUSTEXT alerts, its own HEARTBEAT and residual graphs.

Everything is sent as the vehicle's system id with component id 191 (MAV_COMP_ID_ONBOARD_COMPUTER),
with a 1 Hz HEARTBEAT of type MAV_TYPE_ONBOARD_CONTROLLER / MAV_AUTOPILOT_INVALID per vehicle, so
that a ground station attributes the alerts to the vehicle and does not mistake us for an autopilot.

- fault_detected: STATUSTEXT CRITICAL `FDI: roll sensor fault (p=0.97)`, repeated every `repeat_s`
  (never more often) while the fault stays active;
- fault_cleared: STATUSTEXT NOTICE `FDI: roll sensor OK`;
- any other alert can be repeated the same way while what it says lasts (the Monitor's
  `FDI: not monitoring sys 1: ...`);
- residuals: NAMED_VALUE_FLOAT `rz`, `rroll`, `rpitch`, `ryaw` at `residual_hz` (0 = off).

The alerter keeps no clock of its own: every call takes `now` (s, monotonic in live use, the log's
receive time in replay), so its timing is deterministic and testable.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import IntEnum

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.models.decision import Event, EventKind

from .signing import Signer

COMPONENT_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
HEARTBEAT_S = 1.0
SILENT_S = 5.0
MAX_TEXT = 50
RESIDUAL_NAMES = (b"rz", b"rroll", b"rpitch", b"ryaw")

#: Sends one packed packet meant for vehicle `sysid` to every ground station that should see it.
Send = Callable[[bytes, int], None]


class Severity(IntEnum):
    """MAV_SEVERITY: 0 is the most severe."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


@dataclass(frozen=True)
class Alert:
    """One STATUSTEXT that was sent: to whom, how severe, what it said, and when (s)."""

    sysid: int
    severity: Severity
    text: str
    now: float


def alert_text(event: Event) -> tuple[Severity, str]:
    """The STATUSTEXT severity and wording of an event (at most 50 characters)."""
    if event.event is EventKind.FAULT_DETECTED:
        return Severity.CRITICAL, f"FDI: {event.fault} sensor fault (p={event.confidence:.2f})"
    return Severity.NOTICE, f"FDI: {event.fault} sensor OK"


class Alerter:
    """Turns events into STATUSTEXT, repeats active faults, and keeps each vehicle's HEARTBEAT."""

    def __init__(self, send: Send, *, repeat_s: float = 30.0, residual_hz: float = 2.0,
                 signer: Signer | None = None) -> None:
        self.send = send
        self.signer = signer
        self.repeat_s = repeat_s
        self.residual_period = math.inf if residual_hz <= 0 else 1.0 / residual_hz
        self._encoders: dict[int, mavlink.MAVLink] = {}
        self._heartbeat: dict[int, float] = {}  # sysid -> when our last HEARTBEAT for it went out
        self._seen: dict[int, float] = {}  # sysid -> when it was last seen
        self._residuals: dict[int, float] = {}
        # (sysid, key) -> (severity, text, last sent) of the alerts being repeated; an active fault's key is its name
        self._repeating: dict[tuple[int, str], tuple[Severity, str, float]] = {}
        self.sent: dict[str, int] = {"STATUSTEXT": 0, "HEARTBEAT": 0, "NAMED_VALUE_FLOAT": 0}

    def encoder(self, sysid: int) -> mavlink.MAVLink:
        """The MAVLink 2 encoder that speaks as component 191 of vehicle `sysid` (one sequence each)."""
        mav = self._encoders.get(sysid)
        if mav is None:
            mav = self._encoders[sysid] = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=COMPONENT_ID)
            if self.signer is not None:
                self.signer.sign(mav)
        return mav

    def _emit(self, sysid: int, msg) -> None:
        self.send(msg.pack(self.encoder(sysid)), sysid)
        self.sent[msg.get_type()] += 1

    def say(self, sysid: int, severity: Severity, text: str, now: float, *, repeat: str | None = None) -> Alert:
        """Send one STATUSTEXT (truncated to 50 characters) as vehicle `sysid`. With a `repeat` key it
        is sent again every `repeat_s` until `forget(sysid, repeat)` or another alert under that key."""
        text = text[:MAX_TEXT]
        self._emit(sysid, mavlink.MAVLink_statustext_message(int(severity), text.encode("ascii", "replace")))
        if repeat is not None:
            self._repeating[(sysid, repeat)] = (severity, text, now)
        return Alert(sysid, severity, text, now)

    def forget(self, sysid: int, key: str) -> None:
        """Stop repeating vehicle `sysid`'s alert under `key` (if any)."""
        self._repeating.pop((sysid, key), None)

    def event(self, event: Event, now: float) -> Alert:
        """Announce a detection or a clearing; detections are repeated until cleared."""
        severity, text = alert_text(event)
        if event.event is EventKind.FAULT_DETECTED:
            return self.say(event.sysid, severity, text, now, repeat=event.fault)
        self.forget(event.sysid, event.fault)
        return self.say(event.sysid, severity, text, now)

    def seen(self, sysid: int, now: float) -> None:
        """A vehicle is on the link (it ticked, or its autopilot's HEARTBEAT came): it gets our HEARTBEAT
        while it keeps sending (up to SILENT_S after it was last seen, so a vanished vehicle does not look
        alive through us)."""
        self._heartbeat.setdefault(sysid, now - HEARTBEAT_S)
        self._seen[sysid] = now

    def housekeeping(self, now: float) -> list[Alert]:
        """Due HEARTBEATs and repeats (of active faults, and of other alerts said with a repeat key); the
        repeated alerts."""
        for sysid, last in self._heartbeat.items():
            if now - last >= HEARTBEAT_S and now - self._seen[sysid] <= SILENT_S:
                self._heartbeat[sysid] = now
                self._emit(sysid, mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                    mavlink.MAV_STATE_ACTIVE, 3))
        repeated = []
        for (sysid, key), (severity, text, last) in list(self._repeating.items()):
            if now - last >= self.repeat_s and now - self._seen.get(sysid, now) <= SILENT_S:
                repeated.append(self.say(sysid, severity, text, now, repeat=key))
        return repeated

    def residuals(self, sysid: int, t: float, r: Sequence[float], now: float) -> None:
        """NAMED_VALUE_FLOAT residuals of a vehicle, at most `residual_hz` times per second."""
        if self.residual_period == math.inf or now - self._residuals.get(sysid, -math.inf) < self.residual_period:
            return
        self._residuals[sysid] = now
        boot_ms = max(0, min(int(t * 1000.0), 2**32 - 1))
        for name, value in zip(RESIDUAL_NAMES, r, strict=True):
            if math.isfinite(value):
                self._emit(sysid, mavlink.MAVLink_named_value_float_message(boot_ms, name, float(value)))
