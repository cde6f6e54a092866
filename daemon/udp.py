"""The live link: MAVLink over UDP, as a Source of timestamped messages that can also send back.

`udpin:HOST:PORT` binds there and answers each vehicle at the address its packets came from (so
several vehicles on one port each get their own alerts); `udpout:HOST:PORT` sends to a fixed peer
(a vehicle or router that waits for a ground station) and reads its answers.

Whatever arrives is untrusted: datagrams of any size (including empty and 64 KiB), garbage,
truncated or badly checksummed packets and unknown message ids are counted and dropped, never
raised. A datagram holds whole packets (MAVLink over UDP): each is framed by its header's length
and decoded whole, so a torn or garbage tail cannot swallow the next datagram's packets. Each
sender address has its own decoder (and so its own signing state).
"""

from __future__ import annotations

import select
import socket
import time
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.core.connection import port_problem
from quadfdi.core.errors import QuadfdiError

from .signing import Signer
from .sources import Message, decode_packet, packet_length

MAX_DATAGRAM = 65535
#: At most this many datagrams per `receive` call, so HEARTBEATs and the watchdog keep their timing.
MAX_BATCH = 2000
_MARKERS = (0xFD, 0xFE)  # MAVLink 2 and 1 start bytes
#: Socket receive buffer asked for (bytes); the kernel may cap it (net.core.rmem_max).
RECEIVE_BUFFER = 8 << 20
#: Parsers kept for this many sender addresses (least recently heard dropped first), so a flood
#: of spoofed source addresses cannot grow memory without bound.
MAX_PEERS = 1024


#: Connection-string schemes our own UDP link serves (the others go to pymavlink).
UDP_SCHEMES = ("udp", "udpin", "udpout")


class LinkError(QuadfdiError, ValueError):
    """A connection string that cannot be used, or a socket that cannot be bound."""


def is_udp(url: str) -> bool:
    """Whether a connection string is one for our UDP link."""
    return url.split(":", 1)[0] in UDP_SCHEMES


@dataclass(frozen=True)
class Endpoint:
    """A parsed `udpin:` / `udpout:` connection string."""

    mode: str  # "udpin" or "udpout"
    host: str
    port: int

    @classmethod
    def parse(cls, url: str) -> Endpoint:
        """`udpin:HOST:PORT` or `udpout:HOST:PORT` (`udp:` is pymavlink's alias of udpin; udpin port 0
        binds any free port)."""
        mode, _, rest = url.partition(":")
        host, _, port = rest.rpartition(":")
        mode = {"udp": "udpin"}.get(mode, mode)
        if mode not in ("udpin", "udpout") or not host:
            raise LinkError(f"{url!r}: expected udpin:HOST:PORT or udpout:HOST:PORT")
        problem = port_problem(url)  # the one rule for ports, as every other connection string has it
        if problem is not None:
            raise LinkError(f"{url!r}: {problem}")
        return cls(mode, host.strip("[]"), int(port))

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


@dataclass
class LinkStats:
    """What arrived and what was dropped."""

    datagrams: int = 0
    bytes: int = 0
    messages: int = 0
    bad: int = 0  # packets that failed to decode (bad CRC, truncated, unknown message id, garbage)
    empty: int = 0
    unsigned: int = 0  # refused for a missing, bad or replayed signature (with --require-signed)
    send_errors: int = 0


class UdpLink:
    """A UDP socket speaking MAVLink: `receive` yields decoded messages, `send` answers a vehicle."""

    def __init__(self, url: str, signer: Signer | None = None, require_signed: bool = False) -> None:
        self.endpoint = Endpoint.parse(url)
        self.signer, self.require_signed = signer, require_signed
        family = socket.AF_INET6 if ":" in self.endpoint.host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.stats = LinkStats()
        self._parsers: OrderedDict[tuple, mavlink.MAVLink] = OrderedDict()
        self._routes: dict[int, tuple] = {}  # sysid -> address its packets came from
        self.peer: tuple | None = None
        try:
            if self.endpoint.mode == "udpin":
                self.sock.bind((self.endpoint.host, self.endpoint.port))
            else:
                self.peer = socket.getaddrinfo(self.endpoint.host, self.endpoint.port, family, socket.SOCK_DGRAM)[0][4]
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"{self.endpoint}: cannot open: {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        try:  # room for bursts (a flood, 64 KiB datagrams) while a tick is being computed
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
        except OSError:
            pass  # the kernel's default buffer then

    @property
    def address(self) -> tuple:
        """The local (host, port) the socket is bound to."""
        return self.sock.getsockname()

    def describe(self) -> str:
        """`udpin:HOST:PORT` with the port actually bound, or `udpout:HOST:PORT`."""
        if self.endpoint.mode == "udpout":
            return str(self.endpoint)
        host, port = self.address[:2]
        return f"udpin:{host}:{port}"

    def _parser(self, addr: tuple) -> mavlink.MAVLink:
        mav = self._parsers.get(addr)
        if mav is None:
            mav = self._parsers[addr] = mavlink.MAVLink(None)
            mav.robust_parsing = True
            if self.signer is not None:
                self.signer.verify(mav, self.require_signed)
            if len(self._parsers) > MAX_PEERS:
                self._parsers.popitem(last=False)
        else:
            self._parsers.move_to_end(addr)
        return mav

    def _decode(self, data: bytes, addr: tuple) -> list:
        """The messages of one datagram: packets framed by their header's length and decoded whole;
        anything else (garbage, a torn tail, a bad CRC or signature, an unknown id) is counted."""
        mav = self._parser(addr)
        good, i, n = [], 0, len(data)
        while i < n:
            if data[i] not in _MARKERS:
                while i < n and data[i] not in _MARKERS:
                    i += 1
                self.stats.bad += 1  # one run of garbage
                continue
            length = packet_length(data, i) if n - i >= 3 else 0
            if length == 0 or i + length > n:
                self.stats.bad += 1  # a torn packet: the rest of the datagram is unusable
                break
            try:
                msg = decode_packet(mav, data[i:i + length])
            except mavlink.MAVError as exc:
                if "signature" in str(exc).lower():
                    self.stats.unsigned += 1
                    i += length
                else:
                    self.stats.bad += 1
                    i += 1  # resynchronise on the next start marker
                continue
            except Exception:  # noqa: BLE001 - pymavlink raises assorted errors on hostile input
                self.stats.bad += 1
                i += 1
                continue
            if msg.get_type().startswith("UNKNOWN_"):
                self.stats.bad += 1
            else:
                good.append(msg)
            i += length
        return good

    def receive(self, timeout: float) -> list[Message]:
        """Every message that arrives within `timeout` s (returns early once something arrived)."""
        try:
            ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout))
        except (OSError, ValueError):  # closed meanwhile
            return []
        out: list[Message] = []
        for _ in range(MAX_BATCH if ready else 0):  # bounded: a flood must not starve housekeeping
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                break
            except OSError:  # e.g. ICMP port unreachable reported on a udpout socket
                break
            now = time.time()
            self.stats.datagrams += 1
            self.stats.bytes += len(data)
            if not data:
                self.stats.empty += 1
                continue
            for msg in self._decode(data, addr):
                self._routes[msg.get_srcSystem()] = addr
                self.stats.messages += 1
                out.append(Message(now, msg, addr))
        return out

    def send(self, data: bytes, sysid: int | None = None) -> None:
        """To the peer (udpout) or to where vehicle `sysid`'s packets came from (udpin); send errors
        are counted, never raised (a ground station going away must not stop detection)."""
        addr = self.peer if self.peer is not None else self._routes.get(sysid) if sysid is not None else None
        if addr is None:
            return
        try:
            self.sock.sendto(data, addr)
        except OSError:
            self.stats.send_errors += 1

    def __iter__(self) -> Iterator[Message]:
        while self.sock.fileno() >= 0:
            yield from self.receive(0.5)

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> UdpLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def alert_endpoint(url: str) -> Endpoint:
    """Where `--alerts URL` sends; LinkError unless it is udpout:HOST:PORT."""
    if url.split(":", 1)[0] != "udpout":
        raise LinkError(f"{url!r}: alerts go out to a ground station: expected udpout:HOST:PORT")
    return Endpoint.parse(url)


class UdpSender:
    """An extra ground station (`--alerts udpout:HOST:PORT`): alerts only, nothing is read."""

    def __init__(self, url: str) -> None:
        alert_endpoint(url)
        self.link = UdpLink(url)

    def send(self, data: bytes, sysid: int | None = None) -> None:
        self.link.send(data, sysid)

    def close(self) -> None:
        self.link.close()
