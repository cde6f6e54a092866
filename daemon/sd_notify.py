"""The systemd notify protocol, spoken without extra dependencies: READY=1, STATUS=, WATCHDOG=1,
STOPPING=1 as datagrams to $NOTIFY_SOCKET (a path, or an abstract name starting with '@').

Outside systemd (no NOTIFY_SOCKET) every call is a no-op. The watchdog interval is $WATCHDOG_USEC
(honoured only when $WATCHDOG_PID is unset or ours, as sd_watchdog_enabled does); we ping at half
of it. A notify socket that went away is never an error: the daemon's job is detection.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping


class Notifier:
    """Sends sd_notify messages; `watchdog_s` is the ping period (None: no watchdog)."""

    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        env = os.environ if env is None else env
        address = env.get("NOTIFY_SOCKET", "")
        self.address: str | bytes | None = None
        if address.startswith("@"):
            self.address = b"\0" + address[1:].encode()
        elif address.startswith("/"):
            self.address = address
        self.watchdog_s: float | None = None
        usec, pid = env.get("WATCHDOG_USEC", ""), env.get("WATCHDOG_PID", "")
        if usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid())):
            self.watchdog_s = int(usec) / 2e6
        self._sock: socket.socket | None = None
        self._last_ping = float("-inf")

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def send(self, *fields: str) -> bool:
        """One notify datagram of `KEY=value` lines; False when it could not be sent."""
        if self.address is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._sock.sendto("\n".join(fields).encode(), self.address)
            return True
        except OSError:
            return False

    def ready(self, status: str) -> None:
        self.send("READY=1", f"STATUS={status}")

    def status(self, status: str) -> None:
        self.send(f"STATUS={status}")

    def ping(self, now: float) -> None:
        """WATCHDOG=1 when half the watchdog interval has passed since the last one (call from the
        main loop: a hung loop stops pinging and systemd restarts it)."""
        if self.watchdog_s is not None and now - self._last_ping >= self.watchdog_s:
            self._last_ping = now
            self.send("WATCHDOG=1")

    def stopping(self) -> None:
        self.send("STOPPING=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
