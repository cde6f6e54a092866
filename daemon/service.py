"""`quadfdi daemon`: the live loop. A link (`daemon/link.py`) feeds the Monitor; alerts go back out.

The loop waits at most `POLL_S` for packets, so HEARTBEATs and alert repeats keep their timing
when the vehicle goes quiet, and a stop request (SIGTERM, Ctrl-C, a test's Event) is seen within
that time. Whatever happens to one message (a bug our tests missed, hostile values) is counted
and reported once per kind on stderr; it never stops the daemon or loses what was logged.
"""

from __future__ import annotations

import contextlib
import gc
import os
import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from quadfdi.models.decision import Event
from quadfdi.models.detector import metadata_of
from quadfdi.models.detector import resolve as resolve_detector

from .alerter import Alerter
from .config import DaemonConfig
from .link import Link, open_link
from .mcap_log import McapLog, RotatingLog, open_text_for_writing
from .monitor import Monitor
from .sd_notify import Notifier
from .signing import Signer, load_key
from .streams import StreamRequester, wanted_streams
from .udp import UdpSender

POLL_S = 0.2
#: systemd STATUS= is refreshed this often (s).
STATUS_S = 5.0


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
               err: TextIO | None = None, on_ready: Callable[[Link], None] | None = None,
               notifier: Notifier | None = None, link: Link | None = None,
               stats: DaemonStats | None = None) -> DaemonStats:
    """Load the model, bind the link, then monitor until `stop` is set (or Ctrl-C). An already open
    `link` is used instead of opening cfg.listen (and left open: its opener closes it). Under systemd
    (`notifier`, default from the environment) READY=1 follows the model load, kernel compilation
    and bind; the loop pings the watchdog and keeps STATUS= current; STOPPING=1 on the way out."""
    stop = stop or threading.Event()
    notifier = notifier or Notifier()
    out, err = out or sys.stdout, err or sys.stderr
    detector = resolve_detector(cfg.model, cfg.profile, cfg.profile_options(), residuals_only=True)
    bundle = detector.bundle
    for line in detector.notices():
        _say(err, line)
    signer = None
    if cfg.signing_key is not None:
        signer = Signer(load_key(cfg.signing_key), cfg.state_dir or _systemd_state_dir())
    stats = stats or DaemonStats()  # (the caller's, filled as the run goes: what a second Ctrl-C leaves)
    with contextlib.ExitStack() as resources:  # whatever was opened is closed, however we leave
        # the sockets first: a taken port or a bad --alerts leaves no file behind
        if link is None:
            link = open_link(cfg.listen, signer, cfg.require_signed)
            resources.callback(link.close)
        senders = [UdpSender(url) for url in cfg.alerts]
        for sender in senders:
            resources.callback(sender.close)
        events_out = out
        if cfg.events is not None:
            events_out = resources.enter_context(open_text_for_writing(cfg.events, append=True))

        def send(data: bytes, sysid: int) -> None:
            if cfg.reply:
                link.send(data, sysid)
            for sender in senders:
                sender.send(data, sysid)

        def on_event(event: Event) -> None:
            stats.events.append(event)
            events_out.write(event.to_json() + "\n")
            events_out.flush()

        log = _open_log(cfg, err, metadata_of(detector))
        stats.mcap = None if log is None else str(log.path)
        aligner = detector.aligner()
        alerter = Alerter(send, repeat_s=cfg.repeat_s, residual_hz=cfg.residual_hz, signer=signer)

        def on_monitoring(sysid: int, reason: str | None) -> None:
            _say(err, f"monitoring sys {sysid}" if reason is None
                 else f"not monitoring sys {sysid}: model does not apply: {reason}")

        monitor = Monitor(bundle, log=log, alerter=alerter, on_event=on_event, aligner=aligner,
                          on_monitoring=on_monitoring)
        resources.callback(_finish, stats, monitor, link, alerter, signer, notifier)
        streams = None if not cfg.request_streams else StreamRequester(wanted_streams(
            detector.profile, bundle.hw.rate_hz, bundle.features), alerter.encoder)
        monitor.pipeline.warm_up()
        # everything loaded so far (numba, pymavlink, the model) lives as long as the daemon: keep it
        # out of the garbage collector's full passes, which otherwise stall the loop for ~0.1 s
        gc.freeze()
        if on_ready is not None:
            on_ready(link)
        notifier.ready(f"listening on {link.describe()}")
        _loop(cfg, stop, link, monitor, notifier, signer, log, stats, err, streams)
    return stats


def _loop(cfg: DaemonConfig, stop: threading.Event, link: Link, monitor: Monitor, notifier: Notifier,
          signer: Signer | None, log: McapLog | RotatingLog | None, stats: DaemonStats, err: TextIO,
          streams: StreamRequester | None = None) -> None:
    """Receive, handle, keep house, until stopped; no one message or error ends it."""
    status_t, status_ticks = time.monotonic(), 0
    while not stop.is_set():
        try:
            items = link.receive(POLL_S)
        except Exception as exc:  # noqa: BLE001 - a link error is reported, then the loop goes on
            _report(stats, exc, err)
            items = []
        for item in items:
            try:
                if streams is not None:
                    streams.observe(item.msg, time.monotonic())
                monitor.handle(item, time.monotonic())
            except Exception as exc:  # noqa: BLE001 - the daemon must outlive any one message
                _report(stats, exc, err)
        now = time.monotonic()
        try:
            monitor.housekeeping(now)
            if streams is not None:  # the stream requests go to the vehicle only, whatever --no-reply says
                due = streams.due(now)
                for data, sysid in due.packets:
                    link.send(data, sysid)
                for line in due.said:
                    _say(err, line)
        except Exception as exc:  # noqa: BLE001
            _report(stats, exc, err)
        notifier.ping(now)
        if now - status_t >= STATUS_S:
            ticks = sum(v.ticks for v in monitor.pipeline.vehicles.values())
            notifier.status(status_line(monitor, (ticks - status_ticks) / (now - status_t), log))
            status_t, status_ticks = now, ticks
            if signer is not None:
                signer.refresh()


def _finish(stats: DaemonStats, monitor: Monitor, link: Link, alerter: Alerter, signer: Signer | None,
            notifier: Notifier) -> None:
    """On the way out: persist the signing timestamp, tell systemd, finish the MCAP, take the counts."""
    if signer is not None:
        signer.save()
    notifier.stopping()
    notifier.close()
    monitor.close()
    stats.messages = monitor.messages
    stats.link = vars(link.stats).copy()
    stats.alerts_sent = dict(alerter.sent)


def _systemd_state_dir() -> Path | None:
    """The unit's StateDirectory= (systemd passes it as $STATE_DIRECTORY), if any."""
    value = os.environ.get("STATE_DIRECTORY", "")
    return Path(value.split(":")[0]) if value else None


def _open_log(cfg: DaemonConfig, err: TextIO, metadata: tuple[str, dict[str, str]]) -> McapLog | RotatingLog | None:
    """The MCAP log the options ask for (rotating when a size or age limit is set), or None; each file
    starts with `metadata`, the detector's settings."""
    if cfg.mcap is None:
        return None

    def on_error(reason: str) -> None:
        _say(err, f"MCAP log stopped: {reason}; detection and alerts go on")

    if cfg.mcap_max_mb is None and cfg.mcap_max_h is None:
        log: McapLog | RotatingLog = McapLog(cfg.mcap, on_error=on_error, metadata=metadata)
    else:
        log = RotatingLog(cfg.mcap, on_error=on_error, metadata=metadata,
                          max_bytes=None if cfg.mcap_max_mb is None else int(cfg.mcap_max_mb * 1e6),
                          max_s=None if cfg.mcap_max_h is None else cfg.mcap_max_h * 3600.0)
    if log.created is not None:
        _say(err, f"created folder {log.created}")
    return log


def status_line(monitor: Monitor, ticks_per_s: float, log: McapLog | RotatingLog | None) -> str:
    """systemd STATUS=: vehicles seen, ticks/s, active faults, the vehicles not monitored and why, and
    a stopped MCAP log."""
    vehicles = monitor.pipeline.vehicles
    active = [f"{sysid}:{fault}" for sysid, v in sorted(vehicles.items()) for fault in sorted(v.decider.active)]
    line = f"{len(vehicles)} vehicles, {ticks_per_s:.0f} ticks/s, active faults: {' '.join(active) or 'none'}"
    unwatched = sorted(monitor.watch.not_monitoring().items())
    if unwatched:
        line += "; not monitoring: " + ", ".join(f"sys {sysid} ({reason.short})" for sysid, reason in unwatched)
    if log is not None and log.error is not None:
        line += "; MCAP log stopped (disk?)"
    return line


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
