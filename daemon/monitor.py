"""The one loop body that live and replay share: a message in; MCAP, pipeline, alerts and events out.

    Source -> Monitor.handle -> McapLog (every message, raw and as JSON)
                             -> Pipeline.feed (per vehicle), which returns what the message produced:
                                  events -> Alerter (STATUSTEXT) + event lines
                                  per tick -> /fdi/residuals, /fdi/classification, NAMED_VALUE_FLOAT
                                              residuals, /fdi/state at 1 Hz, the Watch's verdicts

`quadfdi daemon` calls `handle` for what a UDP link receives (and `housekeeping` between packets);
`quadfdi replay` calls it for every message of a file, with no alerter. Same object, same order of
work, so a replay of the daemon's MCAP gives the live run's events exactly.

A vehicle the model cannot watch (`daemon/watch.py` judges it) is said to be so: STATUSTEXT NOTICE
`FDI: not monitoring sys 1: no control inputs`, repeated while it lasts (replay only logs it), then
`FDI: monitoring sys 1` once it can be watched again.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Any, TextIO

import numpy as np

from quadfdi.models.align import Aligner
from quadfdi.models.bundle import Bundle
from quadfdi.models.decision import Event
from quadfdi.models.pipeline import ON_GROUND, Pipeline, Reason, TickResult, VehicleState
from quadfdi.models.replay import ReplaySummary
from quadfdi.models.tick import Tick

from .alerter import Alert, Alerter, Severity, alert_text
from .mcap_log import McapLog, RotatingLog
from .sources import Message
from .watch import Verdict, Watch

#: A replay's progress bar is redrawn this often (s), once the replay has taken that long.
PROGRESS_S = 0.5
#: /fdi/state is written once per this many seconds of vehicle time per vehicle (and on events).
STATE_PERIOD_S = 1.0
STALE_TEXT = "FDI: inputs stale"
#: The alerter's repeat key of the not-monitoring notice.
NOT_MONITORING = "not monitoring"
#: Called with (sysid, reason) when a vehicle stops being monitored, (sysid, None) when it starts again.
MonitoringHook = Callable[[int, Reason | None], Any]


def vehicle_time(msg: Any) -> float | None:
    """The sender's clock (s since boot) where the message carries one."""
    ms = getattr(msg, "time_boot_ms", None)
    if isinstance(ms, int):
        return ms * 1e-3
    us = getattr(msg, "time_usec", None)
    return us * 1e-6 if isinstance(us, int) and us < 10**12 else None  # boot time, not Unix time


class Monitor:
    """Drives one Pipeline and fans what each message produced out to the alerter, an event sink and the MCAP log."""

    def __init__(self, bundle: Bundle, *, log: McapLog | RotatingLog | None = None, alerter: Alerter | None = None,
                 on_event: Callable[[Event], Any] | None = None, aligner: Aligner | None = None,
                 on_monitoring: MonitoringHook | None = None) -> None:
        self.pipeline = Pipeline(bundle, aligner)
        self.watch = Watch(self.pipeline)
        self.log = log
        self.alerter = alerter
        self.on_event = on_event
        self.on_monitoring = on_monitoring
        self.messages = 0
        self._t_recv = 0.0
        self._now = 0.0
        self._state_t: dict[int, float] = {}
        self._stale: set[int] = set()

    def handle(self, item: Message, now: float | None = None) -> list[Event]:
        """One received message; `now` (monotonic s) times the alerter, default the receive time. Its
        events go out first (alerts, then the sink), then the ticks' outputs: an error in one of those is
        raised after the alerts went out."""
        self.messages += 1
        self._t_recv = item.t_recv
        self._now = item.t_recv if now is None else now
        if self.log is not None:
            self.log.mavlink(item.t_recv, item.msg, vehicle_time(item.msg))
        fed = self.pipeline.feed(item.msg)
        if fed.heartbeat is not None:
            self._heartbeat(fed.heartbeat)
        if not fed.ticks:
            return []
        events = fed.events
        for event in events:
            self._announce(event)
        for taken in fed.ticks:
            self._tick_outputs(taken)
        return events

    def housekeeping(self, now: float) -> None:
        """Between messages: our HEARTBEATs, the repeats of active faults, a due MCAP chunk flush."""
        if self.log is not None:
            self.log.flush_if_due()
        if self.alerter is None:
            return
        for alert in self.alerter.housekeeping(now):
            self._log_alert(alert, self._vehicle_t(alert.sysid))

    def _vehicle_t(self, sysid: int) -> float:
        state = self.pipeline.vehicles.get(sysid)
        return self._t_recv if state is None or state.last_t is None else state.last_t

    def _announce(self, event: Event) -> None:
        try:
            if self.alerter is not None:
                self._log_alert(self.alerter.event(event, self._now), event.t)
            elif self.log is not None:
                severity, text = alert_text(event)
                self.log.alert(self._t_recv, event.t, int(severity), text, event.sysid)
            state = self.pipeline.vehicles.get(event.sysid)
            if state is not None:
                self._write_state(state, event.t)
        finally:  # the alert goes out even when the events sink fails (a full disk, a closed pipe)
            if self.on_event is not None:
                self.on_event(event)

    def _say(self, sysid: int, severity: Severity, text: str, t: float, repeat: str | None = None) -> None:
        """Send an alert through the alerter (with a `repeat` key, also remembered for repeats), or, in
        replay, only log what would have been said; vehicle time `t`."""
        if self.alerter is not None:
            self._log_alert(self.alerter.say(sysid, severity, text, self._now, repeat=repeat), t)
        elif self.log is not None:
            self.log.alert(self._t_recv, t, int(severity), text, sysid)

    def _log_alert(self, alert: Alert, t: float) -> None:
        if self.log is not None:
            self.log.alert(self._t_recv, t, int(alert.severity), alert.text, alert.sysid)

    def _tick_outputs(self, taken: TickResult) -> None:
        """A tick's outputs: the input and monitoring judgements, the residual graphs, the MCAP records."""
        state, tick = taken.state, taken.tick
        self._check_inputs(state, tick)
        self._tell(state, tick.t, self.watch.tick(state, tick.t, self._t_recv))
        if self.alerter is not None:
            self.alerter.seen(tick.sysid, self._now)
            if taken.residual is not None:
                self.alerter.residuals(tick.sysid, tick.t, taken.residual, self._now)
        if self.log is None:
            return
        if taken.residual is not None:
            self.log.residuals(self._t_recv, tick.t, tick.sysid, taken.residual)
        if taken.proba is not None:
            self.log.classification(self._t_recv, tick.t, tick.sysid, taken.proba)
        last = self._state_t.get(tick.sysid, -float("inf"))
        if not 0.0 <= tick.t - last < STATE_PERIOD_S:  # due, or the vehicle's clock went back
            self._write_state(state, tick.t)

    def _check_inputs(self, state: VehicleState, tick: Tick) -> None:
        """Once per episode, a WARNING when a vehicle whose inputs were classified stops sending them
        (no class is raised meanwhile: the pipeline has nothing to classify)."""
        fresh = bool(np.all(np.isfinite(tick.u)))
        if fresh:
            self._stale.discard(tick.sysid)
        elif state.classified > 0 and tick.sysid not in self._stale:
            self._stale.add(tick.sysid)
            self._say(tick.sysid, Severity.WARNING, STALE_TEXT, tick.t)

    def _heartbeat(self, state: VehicleState) -> None:
        """The vehicle's autopilot is on the link: it gets our HEARTBEAT, and may be judged."""
        sysid = state.decider.sysid
        if self.alerter is not None:
            self.alerter.seen(sysid, self._now)
        self._tell(state, self._vehicle_t(sysid), self.watch.heartbeat(state, self._t_recv))

    def _tell(self, state: VehicleState, t: float, verdict: Verdict | None) -> None:
        """Say a vehicle's new verdict (if any): a not-monitoring notice is repeated until monitoring starts,
        except that the vehicle is on the ground, a normal state said once (INFO)."""
        if verdict is None:
            return
        sysid, reason = verdict.sysid, verdict.reason
        repeated = reason is not None and reason is not ON_GROUND
        if not repeated and self.alerter is not None:
            self.alerter.forget(sysid, NOT_MONITORING)
        if reason is None:
            self._say(sysid, Severity.NOTICE, f"FDI: monitoring sys {sysid}", t)
        else:
            self._say(sysid, Severity.NOTICE if repeated else Severity.INFO,
                      f"FDI: not monitoring sys {sysid}: {reason.short}", t,
                      repeat=NOT_MONITORING if repeated else None)
        self._write_state(state, t)
        if self.on_monitoring is not None:
            self.on_monitoring(sysid, verdict.reason)

    def _write_state(self, state: VehicleState, t: float) -> None:
        if self.log is None:
            return
        sysid = state.decider.sysid
        self._state_t[sysid] = t
        self.log.state(self._t_recv, t, sysid, sorted(state.decider.active), state.ticks, self.watch.reason(state))

    def summary(self, wall_s: float) -> ReplaySummary:
        """What was seen and found so far, per vehicle."""
        return ReplaySummary.of(self.pipeline, self.messages, wall_s)

    def close(self) -> None:
        """Finish the MCAP log (if any)."""
        if self.log is not None:
            self.log.close()


def replay(bundle: Bundle, source: Iterable[Message], *, on_event: Callable[[Event], Any] | None = None,
           log: McapLog | None = None, progress: TextIO | None = None, aligner: Aligner | None = None
           ) -> ReplaySummary:
    """Every message of a recorded flight through a fresh Monitor, as fast as the CPU goes. With a
    `progress` stream, a bar (for sources that know how far through their file they are) is
    redrawn there every PROGRESS_S while the replay takes longer than that. The summary carries the
    Damage notes of a file source (a file cut short or damaged, read anyway)."""
    monitor = Monitor(bundle, log=log, on_event=on_event, aligner=aligner)
    start = last = time.perf_counter()
    fraction = getattr(source, "fraction", None)
    drawn = False
    try:
        for item in source:
            monitor.handle(item)
            if progress is not None and monitor.messages % 1000 == 0 and time.perf_counter() - last >= PROGRESS_S:
                last = time.perf_counter()
                progress.write("\r" + _bar(fraction() if fraction else None, monitor.messages, last - start))
                progress.flush()
                drawn = True
    finally:
        monitor.close()
    if drawn:
        progress.write("\r" + _bar(1.0 if fraction else None, monitor.messages, time.perf_counter() - start) + "\n")
    summary = monitor.summary(time.perf_counter() - start)
    summary.damage = [note.to_dict() for note in getattr(source, "damage", ())]  # a file source's notes
    return summary


def _bar(fraction: float | None, messages: int, seconds: float, width: int = 30) -> str:
    """`replay: [#######.......]  45 %  123456 messages  3.2 s` (no bar when the share is unknown)."""
    head = "replay: "
    if fraction is not None:
        filled = round(width * fraction)
        head += f"[{'#' * filled}{'.' * (width - filled)}] {100 * fraction:3.0f} %  "
    return head + f"{messages} messages  {seconds:.1f} s"
