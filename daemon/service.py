"""`quadfdi daemon`: the live loop. A UDP link feeds the Monitor; alerts go back out.

The loop waits at most `POLL_S` for packets, so HEARTBEATs and alert repeats keep their timing
when the vehicle goes quiet, and a stop request (SIGTERM, Ctrl-C, a test's Event) is seen within
that time. Whatever happens to one message (a bug our tests missed, hostile values) is counted
and reported once per kind on stderr; it never stops the daemon or loses what was logged.
"""

from __future__ import annotations

import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TextIO

from quadfdi.models.align import Aligner
from quadfdi.models.bundle import Bundle
from quadfdi.models.decision import Event

from .alerter import Alerter
from .config import DaemonConfig
from .mcap_log import McapLog
from .monitor import Monitor
from .udp import UdpLink, UdpSender

POLL_S = 0.2


@dataclass
class DaemonStats:
    """What one daemon run did (returned when it stops)."""

    messages: int = 0
    events: list[Event] = field(default_factory=list)
    errors: dict[str, int] = field(default_factory=dict)
    link: dict[str, int] = field(default_factory=dict)
    alerts_sent: dict[str, int] = field(default_factory=dict)
    mcap: str | None = None


def run_daemon(cfg: DaemonConfig, *, stop: threading.Event | None = None, out: TextIO | None = None,
               err: TextIO | None = None, on_ready: Callable[[UdpLink], None] | None = None) -> DaemonStats:
    """Load the model, bind the link, then monitor until `stop` is set (or Ctrl-C)."""
    stop = stop or threading.Event()
    out, err = out or sys.stdout, err or sys.stderr
    bundle = Bundle.load(cfg.model)
    link = UdpLink(cfg.listen)
    senders = [UdpSender(url) for url in cfg.alerts]

    def send(data: bytes, sysid: int) -> None:
        if cfg.reply:
            link.send(data, sysid)
        for sender in senders:
            sender.send(data, sysid)

    stats = DaemonStats()
    log = None
    if cfg.mcap is not None:
        log = McapLog(cfg.mcap, on_error=lambda reason: _say(err, f"MCAP log stopped: {reason}; "
                                                                   "detection and alerts go on"))
        stats.mcap = str(log.path)
    events_out = open(cfg.events, "a", encoding="utf-8") if cfg.events is not None else out  # noqa: SIM115

    def on_event(event: Event) -> None:
        stats.events.append(event)
        events_out.write(event.to_json() + "\n")
        events_out.flush()

    aligner = Aligner(altitude=cfg.altitude, inputs=cfg.inputs, gap_s=cfg.gap_s, stale_s=cfg.stale_s)
    alerter = Alerter(send, repeat_s=cfg.repeat_s, residual_hz=cfg.residual_hz)
    monitor = Monitor(bundle, log=log, alerter=alerter, on_event=on_event, aligner=aligner)
    monitor.pipeline.warm_up()
    if on_ready is not None:
        on_ready(link)
    try:
        while not stop.is_set():
            for item in link.receive(POLL_S):
                try:
                    monitor.handle(item, time.monotonic())
                except Exception as exc:  # noqa: BLE001 - the daemon must outlive any one message
                    _report(stats, exc, err)
            try:
                monitor.housekeeping(time.monotonic())
            except Exception as exc:  # noqa: BLE001
                _report(stats, exc, err)
    finally:
        monitor.close()
        link.close()
        for sender in senders:
            sender.close()
        if events_out is not out:
            events_out.close()
        stats.messages = monitor.messages
        stats.link = vars(link.stats).copy()
        stats.alerts_sent = dict(alerter.sent)
    return stats


def _say(err: TextIO, line: str) -> None:
    err.write(f"quadfdi daemon: {line}\n")
    err.flush()


def _report(stats: DaemonStats, exc: Exception, err: TextIO) -> None:
    """Count an error; print its first occurrence (with where it happened) on stderr."""
    kind = type(exc).__name__
    stats.errors[kind] = stats.errors.get(kind, 0) + 1
    if stats.errors[kind] == 1:
        where = traceback.extract_tb(exc.__traceback__)[-1]
        _say(err, f"error handling a message ({kind}: {exc} at {where.filename}:{where.lineno}); "
                  "continuing, further ones of this kind are only counted")
