"""The live link for every other pymavlink connection string (tcp:, tcpin:, a serial device, ...):
pymavlink's own I/O behind the same `receive` / `send` / `close` as the UDP link.

UDP has its own link (`daemon/udp.py`: per-vehicle replies, hostile-datagram accounting, faster
framing); this one serves the connections where pymavlink's reconnecting and serial handling are
what a user wants. Whatever arrives is still untrusted: pymavlink's BAD_DATA is counted, never raised.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

from quadfdi.core.connection import open_mavlink

from .signing import Signer
from .sources import Message
from .udp import LinkError, LinkStats

#: At most this many messages are taken per `receive` call, so housekeeping keeps its timing.
MAX_BATCH = 1000


class MavutilLink:
    """A pymavlink connection as the daemon's link."""

    def __init__(self, url: str, signer: Signer | None = None, require_signed: bool = False) -> None:
        self.conn: Any = open_mavlink(url, LinkError, autoreconnect=True)
        if signer is not None:
            signer.verify(self.conn.mav, require_signed)
        self.endpoint = url
        self.stats = LinkStats()

    def describe(self) -> str:
        """Where the link listens or connects, for humans."""
        return self.endpoint

    def receive(self, timeout: float) -> list[Message]:
        """Every message that arrives within `timeout` s (returns early once something arrived)."""
        out: list[Message] = []
        try:
            msg = self.conn.recv_match(blocking=True, timeout=max(timeout, 0.001))
            while msg is not None and len(out) < MAX_BATCH:
                if msg.get_type() == "BAD_DATA":
                    if "signature" in str(getattr(msg, "reason", "")).lower():
                        self.stats.unsigned += 1
                    else:
                        self.stats.bad += 1
                else:
                    self.stats.messages += 1
                    out.append(Message(time.time(), msg))
                msg = self.conn.recv_msg()
        except (OSError, ValueError):  # a serial device unplugged, a peer gone: count, wait, retry
            self.stats.bad += 1
            if not out:
                time.sleep(min(timeout, 0.2))
        return out

    def send(self, data: bytes, sysid: int | None = None) -> None:
        """To the other end of the connection; errors are counted, never raised."""
        try:
            self.conn.write(data)
        except (OSError, ValueError):
            self.stats.send_errors += 1

    def __iter__(self) -> Iterator[Message]:
        while True:
            yield from self.receive(0.5)

    def close(self) -> None:
        self.conn.close()
