"""The daemon's link to its vehicles: one small protocol, what opens one from a connection string, and
an in-memory one.

`run_daemon` takes any Link: our UDP link (`daemon/udp.py`) for udpin:/udpout:/udp:, pymavlink's
(`daemon/mavutil_link.py`) for every other connection string, or a MemoryLink that a test (or another
program in the same process) fills with messages and reads the packets sent back from.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Iterable
from typing import Protocol, runtime_checkable

from .mavutil_link import MavutilLink
from .signing import Signer
from .sources import Message
from .udp import MAX_BATCH, LinkStats, UdpLink, is_udp


@runtime_checkable
class Link(Protocol):
    """Where messages come from and alerts go back: what the daemon's loop needs of a connection."""

    stats: LinkStats

    def receive(self, timeout: float) -> list[Message]:
        """Every message that arrives within `timeout` s (returns early once something arrived)."""
        ...

    def send(self, data: bytes, sysid: int | None = None) -> None:
        """One packed packet towards vehicle `sysid` (errors are counted in `stats`, never raised)."""
        ...

    def describe(self) -> str:
        """Where the link listens or connects, for humans."""
        ...

    def close(self) -> None:
        """Release the connection."""
        ...


def open_link(url: str, signer: Signer | None = None, require_signed: bool = False) -> Link:
    """The link for a connection string: our UDP link for udpin:/udpout:/udp:, pymavlink's for the rest."""
    if is_udp(url):
        return UdpLink(url, signer, require_signed)
    return MavutilLink(url, signer, require_signed)


class MemoryLink:
    """A Link in memory: messages put in are received (at most MAX_BATCH per `receive`, as the UDP link),
    the packets sent are kept in `sent` as (data, sysid)."""

    def __init__(self, messages: Iterable[Message] = (), name: str = "memory") -> None:
        self.name = name
        self.stats = LinkStats()
        self.sent: list[tuple[bytes, int | None]] = []
        self._queue: deque[Message] = deque(messages)
        self._arrived = threading.Condition()

    def put(self, messages: Iterable[Message]) -> None:
        """Queue messages to be received (from any thread)."""
        with self._arrived:
            self._queue.extend(messages)
            self._arrived.notify_all()

    @property
    def pending(self) -> int:
        """Messages queued and not yet received."""
        return len(self._queue)

    def receive(self, timeout: float) -> list[Message]:
        """The queued messages (up to MAX_BATCH), waiting up to `timeout` s for one when none is queued."""
        with self._arrived:
            if not self._queue:
                self._arrived.wait(max(0.0, timeout))
            out = [self._queue.popleft() for _ in range(min(MAX_BATCH, len(self._queue)))]
        self.stats.messages += len(out)
        return out

    def send(self, data: bytes, sysid: int | None = None) -> None:
        """Keep the packet."""
        self.sent.append((data, sysid))

    def describe(self) -> str:
        """`memory:NAME`."""
        return f"memory:{self.name}"

    def close(self) -> None:
        """Nothing to release."""
