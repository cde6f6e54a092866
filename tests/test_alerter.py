"""STATUSTEXT wording and severity, repeat timing, HEARTBEAT identity and residual rate limiting."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.daemon.alerter import COMPONENT_ID, Alerter, Severity
from quadfdi.models.decision import Event, EventKind


def _collect():
    sent: list = []
    parser = mavlink.MAVLink(None)

    def send(data: bytes, sysid: int) -> None:
        for msg in parser.parse_buffer(data) or ():
            sent.append((sysid, msg))
    return sent, send


def _detected(t: float = 20.4, sysid: int = 3, fault: str = "roll", p: float = 0.973) -> Event:
    return Event(t, sysid, EventKind.FAULT_DETECTED, fault, p)


def test_detection_and_clearing_texts_severities_and_sender() -> None:
    sent, send = _collect()
    alerter = Alerter(send)
    alerter.event(_detected(), now=0.0)
    alerter.event(Event(40.0, 3, EventKind.FAULT_CLEARED, "roll", 0.9), now=5.0)
    (s1, m1), (s2, m2) = sent
    assert (m1.severity, m1.text) == (Severity.CRITICAL, "FDI: roll sensor fault (p=0.97)")
    assert (m2.severity, m2.text) == (Severity.NOTICE, "FDI: roll sensor OK")
    assert s1 == s2 == 3
    assert all((m.get_srcSystem(), m.get_srcComponent()) == (3, COMPONENT_ID) for _, m in sent)
    assert all(len(m.text) <= 50 for _, m in sent)


def test_active_fault_repeats_every_repeat_s_never_more_often_and_stops_when_cleared() -> None:
    sent, send = _collect()
    alerter = Alerter(send, repeat_s=30.0)
    alerter.event(_detected(), now=100.0)
    times = []
    for k in range(1, 1001):  # 100 s in 0.1 s steps
        now = 100.0 + 0.1 * k
        n = len(sent)
        alerter.housekeeping(now)
        times += [now] * sum(1 for _, m in sent[n:] if m.get_type() == "STATUSTEXT")
        if k == 800:
            alerter.event(Event(80.0, 3, EventKind.FAULT_CLEARED, "roll", 0.9), now=now)
    assert [round(t, 1) for t in times] == [130.0, 160.0]
    texts = [m.text for _, m in sent if m.get_type() == "STATUSTEXT"]
    assert texts == ["FDI: roll sensor fault (p=0.97)"] * 3 + ["FDI: roll sensor OK"]


def test_heartbeat_once_per_second_per_vehicle_as_onboard_controller() -> None:
    sent, send = _collect()
    alerter = Alerter(send)
    alerter.seen(1, 0.0)
    alerter.seen(2, 0.5)
    for k in range(30):  # 0 to 2.9 s
        alerter.housekeeping(0.1 * k)
        alerter.seen(1, 0.1 * k)
    beats = [(s, m) for s, m in sent if m.get_type() == "HEARTBEAT"]
    assert sum(s == 1 for s, _ in beats) == 3 and sum(s == 2 for s, _ in beats) == 3
    for k in range(30, 100):  # vehicle 2 stays silent: our HEARTBEAT for it stops 5 s after its last tick
        alerter.housekeeping(0.1 * k)
        alerter.seen(1, 0.1 * k)
    senders = [s for s, m in sent if m.get_type() == "HEARTBEAT"]
    assert senders.count(1) == 10 and senders.count(2) == 6
    assert all(m.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER and m.autopilot == mavlink.MAV_AUTOPILOT_INVALID
               for _, m in beats)


def test_residuals_are_rate_limited_and_zero_turns_them_off() -> None:
    sent, send = _collect()
    alerter = Alerter(send, residual_hz=2.0)
    for k in range(20):  # 0 to 1.9 s at 10 Hz
        alerter.residuals(1, 0.1 * k, [0.01, 0.002, -0.003, math.nan], now=0.1 * k)
    names = [m.name for _, m in sent]
    assert names.count("rz") == 4 and names.count("rroll") == 4 and "ryaw" not in names  # NaN not sent
    assert sent[0][1].time_boot_ms == 0 and abs(sent[0][1].value - 0.01) < 1e-7
    off_sent, off_send = _collect()
    off = Alerter(off_send, residual_hz=0.0)
    off.residuals(1, 0.0, [0.0] * 4, now=0.0)
    assert off_sent == []
