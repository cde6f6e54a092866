"""Whether the model can watch each vehicle now, as the daemon tells a ground station.

The reasons are the pipeline's (`VehicleState.applicability`); a replay's summary judges them over the
whole file, this judges them live, over the last RECENT_S of each vehicle's own clock, so that a vehicle
that starts sending what the model needs becomes monitored and one that stops is no longer. The
autopilot's HEARTBEATs are judged too: at once for a vehicle of another type, and when no ATTITUDE
has come for NO_ATTITUDE_S. Each call returns the verdict when it changed; the Monitor says it.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from quadfdi.models.pipeline import UNCLASSIFIED, Pipeline, Reason, Tally, VehicleState

#: Whether the model applies is judged over the last RECENT_S of the vehicle's own clock, once per
#: JUDGE_S, from when RECENT_S / 2 of it has been seen (s).
RECENT_S = 10.0
JUDGE_S = 1.0
#: "Nothing classified" (UNCLASSIFIED) is adopted only once it has been found for this long (s of vehicle
#: time): the classifier's warm-up after a gap (7.2 s at 10 Hz) looks like that and is not to be reported.
SETTLE_S = 10.0
#: A vehicle whose autopilot's HEARTBEAT comes but no ATTITUDE for this long (s, receive time) is not monitored.
NO_ATTITUDE_S = 5.0


@dataclass(frozen=True)
class Verdict:
    """A vehicle's new verdict: why the model does not apply to it, or None: it is monitored."""

    sysid: int
    reason: Reason | None


class Watch:
    """The verdict of every vehicle of one Pipeline, from its ticks and its autopilot's HEARTBEATs."""

    def __init__(self, pipeline: Pipeline) -> None:
        self.pipeline = pipeline
        self._verdict: dict[int, Reason | None] = {}  # sysid -> why not monitored; None: monitored; absent: unjudged
        self._settling: dict[int, float] = {}  # sysid -> since when UNCLASSIFIED was found, not yet adopted
        self._marks: dict[int, deque[tuple[float, Tally]]] = {}  # sysid -> (tick time, tally) once per JUDGE_S
        self._heard: dict[int, float] = {}  # sysid -> receive time of its autopilot's first HEARTBEAT
        self._ticked: dict[int, float] = {}  # sysid -> receive time of its latest tick
        self._judged: dict[int, float] = {}  # sysid -> receive time of its latest judgement from a HEARTBEAT

    def not_monitoring(self) -> dict[int, Reason]:
        """The vehicles the model is known not to watch now, and why."""
        return {sysid: reason for sysid, reason in self._verdict.items() if reason is not None}

    def reason(self, state: VehicleState) -> Reason | None:
        """Why the model does not apply to a vehicle now: its verdict, or before it has one, over all it sent."""
        sysid = state.decider.sysid
        return self._verdict[sysid] if sysid in self._verdict else self.pipeline.applicability(state)

    def heartbeat(self, state: VehicleState, t_recv: float) -> Verdict | None:
        """The vehicle's autopilot is on the link (received at `t_recv`, s): judged at once when of another
        type, or when it has sent no ATTITUDE for NO_ATTITUDE_S (over no ticks, the reason is one of them);
        at most once per JUDGE_S, so that HEARTBEATs flipping the type cannot flood the ground station."""
        sysid = state.decider.sysid
        first = self._heard.setdefault(sysid, t_recv)
        if state.type_applies and t_recv - self._ticked.get(sysid, first) < NO_ATTITUDE_S:
            return None
        if t_recv - self._judged.get(sysid, -math.inf) < JUDGE_S:
            return None
        self._judged[sysid] = t_recv
        return self._adopt(sysid, self.pipeline.applicability(state, since=state.tally()))

    def tick(self, state: VehicleState, t: float, t_recv: float) -> Verdict | None:
        """A tick taken at vehicle time `t` (received at `t_recv`): once per JUDGE_S, whether the model
        applies over the last RECENT_S; the verdict changes at once, but to UNCLASSIFIED only once that
        has been found for SETTLE_S."""
        sysid = state.decider.sysid
        self._ticked[sysid] = t_recv
        marks = self._marks.setdefault(sysid, deque())
        if marks and t < marks[-1][0]:  # the clock went back (a reboot): the new boot is judged afresh
            marks.clear()
        if marks and t - marks[-1][0] < JUDGE_S:
            return None
        marks.append((t, state.tally()))
        while t - marks[0][0] > RECENT_S:
            marks.popleft()
        if t - marks[0][0] < RECENT_S / 2:  # a vehicle just started, or is back after RECENT_S without a tick
            self._settling.pop(sysid, None)
            return None
        reason = self.pipeline.applicability(state, since=marks[0][1])
        if reason != UNCLASSIFIED or self._verdict.get(sysid) == UNCLASSIFIED:
            self._settling.pop(sysid, None)
            return self._adopt(sysid, reason)
        if t - self._settling.setdefault(sysid, t) < SETTLE_S:
            return None
        del self._settling[sysid]
        return self._adopt(sysid, reason)

    def _adopt(self, sysid: int, reason: Reason | None) -> Verdict | None:
        """Take a judgement as the vehicle's verdict; the verdict when it is news (a first one only when
        the model does not apply: there is nothing to clear)."""
        unchanged = self._verdict[sysid] == reason if sysid in self._verdict else reason is None
        self._verdict[sysid] = reason
        return None if unchanged else Verdict(sysid, reason)
