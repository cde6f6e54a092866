"""The daemon's UDP link: hostile datagrams are counted, never raised; replies go to each vehicle."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.daemon.udp import Endpoint, LinkError, UdpLink, UdpSender


def _packet(sysid: int, ms: int = 1000) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return mavlink.MAVLink_attitude_message(ms, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(mav)


def _receive_all(link: UdpLink, n: int, timeout: float = 2.0) -> list:
    got, deadline = [], time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        got += link.receive(0.05)
    return got


@pytest.mark.parametrize("url", ["tcp:1.2.3.4:5", "udpin:127.0.0.1", "udpout:127.0.0.1:0", "udpin:host:99999", "x"])
def test_bad_connection_strings_are_one_line_errors(url: str) -> None:
    with pytest.raises(LinkError, match=r"^'.*': expected udp(in|out):HOST:PORT"):
        Endpoint.parse(url)


def test_port_in_use_is_a_clear_error() -> None:
    with UdpLink("udpin:127.0.0.1:0") as first:
        port = first.address[1]
        with pytest.raises(LinkError, match=f"udpin:127.0.0.1:{port}: cannot open"):
            UdpLink(f"udpin:127.0.0.1:{port}")
    with pytest.raises(LinkError, match="expected udpout"):
        UdpSender("udpin:127.0.0.1:1")


def test_hostile_datagrams_are_counted_and_good_packets_still_decode() -> None:
    with UdpLink("udpin:127.0.0.1:0") as link, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        good = _packet(1)
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        for data in (b"", bytes(range(256)) * 4, bytes(bad_crc), good[:7], b"\xfd" * 65000, good):
            tx.sendto(data, link.address)
        got = _receive_all(link, 1)
        time.sleep(0.1)
        got += link.receive(0.05)
        assert [m.msg.get_type() for m in got] == ["ATTITUDE"]
        assert bytes(got[0].msg.get_msgbuf()) == good and got[0].origin[1] == tx.getsockname()[1]
        assert link.stats.datagrams == 6 and link.stats.empty == 1 and link.stats.bad >= 1


def test_replies_go_to_the_address_each_vehicle_sends_from() -> None:
    with UdpLink("udpin:127.0.0.1:0") as link, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        a.sendto(_packet(1), link.address)
        b.sendto(_packet(2), link.address)
        assert {m.msg.get_srcSystem() for m in _receive_all(link, 2)} == {1, 2}
        link.send(b"to-one", 1)
        link.send(b"to-two", 2)
        link.send(b"nobody", 3)  # never heard from: dropped silently
        a.settimeout(2)
        b.settimeout(2)
        assert a.recv(100) == b"to-one" and b.recv(100) == b"to-two"


def test_udpout_sends_to_its_peer_and_reads_the_answers() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as vehicle:
        vehicle.bind(("127.0.0.1", 0))
        vehicle.settimeout(2)
        with UdpLink(f"udpout:127.0.0.1:{vehicle.getsockname()[1]}") as link:
            link.send(b"hello")
            data, addr = vehicle.recvfrom(100)
            assert data == b"hello"
            vehicle.sendto(_packet(7), addr)
            assert [m.msg.get_srcSystem() for m in _receive_all(link, 1)] == [7]
