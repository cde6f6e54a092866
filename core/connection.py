"""pymavlink connection strings (udpin:HOST:PORT, udpout:, tcp:, tcpin:, a serial device, a log file),
opened with their port checked first and one clear line for whatever pymavlink would raise.

pymavlink takes a port beyond 65535 until the first send (OverflowError from sendto) and retries a
tcp: one for seconds, printing as it goes; checking the port first refuses it before anything runs.
"""

from __future__ import annotations

from typing import Any

from .errors import QuadfdiError

#: The lowest port of each HOST:PORT kind: 0 (any free port) only where the socket is bound here.
LOWEST_PORT = {"udp": 0, "udpin": 0, "udpout": 1, "udpbcast": 1, "tcp": 1, "tcpin": 0}


class ConnectionStringError(QuadfdiError, ValueError):
    """A connection string that cannot be opened."""


def port_problem(url: str) -> str | None:
    """Why the port of a udp*: or tcp*: connection string is unusable (missing, not a number, out of
    range: `expected udpin:HOST:PORT, PORT 0-65535`), or None when it is fine or the string takes no
    port. The one rule for ports, of our UDP link's strings and pymavlink's alike."""
    kind, sep, rest = url.partition(":")
    if not sep or kind not in LOWEST_PORT:
        return None
    port = rest.rpartition(":")[2]
    lowest = LOWEST_PORT[kind]
    if not port.isdigit() or not lowest <= int(port) <= 65535:
        return f"expected {kind}:HOST:PORT, PORT {lowest}-65535"
    return None


def check_port(url: str, error: type[QuadfdiError] = ConnectionStringError) -> None:
    """Refuse (`error`, one line: `cannot open 'URL': ...`) a connection string whose port is unusable."""
    problem = port_problem(url)
    if problem is not None:
        raise error(f"cannot open {url!r}: {problem}")


def open_mavlink(url: str, error: type[QuadfdiError] = ConnectionStringError, **options: Any) -> Any:
    """pymavlink's mavlink_connection(url, **options), its port checked first; `error` (one line)
    for a string it cannot open, whatever pymavlink raises."""
    from pymavlink import mavutil

    check_port(url, error)
    try:
        return mavutil.mavlink_connection(url, **options)
    except ImportError:  # pymavlink takes any string it does not recognise for a serial port, which needs pyserial
        raise error(f"cannot open {url!r}: not a udpin:/udpout:/tcp:/tcpin: address or an existing log "
                    "file (serial ports need pyserial, which is not installed)") from None
    except Exception as exc:  # noqa: BLE001 - pymavlink raises many kinds for a bad connection string
        raise error(f"cannot open {url!r}: {_reason(exc)}") from None


def _reason(exc: Exception) -> str:
    """The operating system's word for an OSError (`Address already in use`), else the message."""
    return (exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)) or type(exc).__name__
