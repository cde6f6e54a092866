"""Simulated flights as the messages a daemon would receive, with some dropped or others added: for
tests of what the Monitor says about what it is sent."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.daemon.sources import Message
from quadfdi.sim.run import FlightLog
from quadfdi.sim.telemetry import flight_packets
from quadfdi.sim.tlog import TlogWriter

#: Receive time of flight time 0 (a Unix time, as a tlog has).
START_S = 1.7e9
#: Where other people's real logs are (`../shared/reallogs/` beside the checkout).
REAL_LOGS = Path(__file__).resolve().parents[1].parent / "shared" / "reallogs"


def decoded(msg: Any, sysid: int = 1, compid: int = 1) -> Any:
    """A pymavlink message object as received from (sysid, compid)."""
    sender = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    (out,) = mavlink.MAVLink(None).parse_buffer(msg.pack(sender))
    return out


def heartbeat(mav_type: int, autopilot: int = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, sysid: int = 1,
              compid: int = 1) -> Any:
    """A received HEARTBEAT of that type and autopilot."""
    return decoded(mavlink.MAVLink_heartbeat_message(mav_type, autopilot, 0, 0, mavlink.MAV_STATE_ACTIVE, 3),
                   sysid, compid)


def messages(log: FlightLog, edit: Callable[[float, Any], Iterable[Any]] = lambda t, msg: (msg,)) -> list[Message]:
    """The flight's telemetry, received at START_S + flight time; `edit(t, msg)` gives what is received
    instead of each message (nothing: it is dropped)."""
    parser = mavlink.MAVLink(None)
    return [Message(START_S + packet.t, out) for packet in flight_packets(log)
            for msg in parser.parse_buffer(packet.data) or () for out in edit(packet.t, msg)]


def write(received: Iterable[Message], path: Path) -> Path:
    """The messages as a tlog."""
    with TlogWriter(path) as tlog:
        for item in received:
            tlog.write(int(round(item.t_recv * 1e6)), bytes(item.msg.get_msgbuf()))
    return path


def statustexts(sent: Iterable[bytes]) -> list[tuple[int, int, str]]:
    """(sysid, severity, text) of every STATUSTEXT among packets an Alerter sent."""
    parser = mavlink.MAVLink(None)
    return [(m.get_srcSystem(), m.severity, m.text) for data in sent for m in parser.parse_buffer(data) or ()
            if m.get_type() == "STATUSTEXT"]
