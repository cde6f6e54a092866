"""From per-tick class probabilities to fault events: persistence, latching and clearing.

Rule (`DecisionRule`), per fault class c (``"z"``, ``"roll"``, ``"pitch"``, ``"yaw"``):

* Evidence for c on a tick: c is not latched, c is the most probable class among the classes
  that are not latched (``"none"`` is never latched, so it always competes), and
  ``p(c) >= p_detect`` (for z ``z_p_detect``, by default the same 0.9: since the altitude step
  scan, the classifier's z output is as sharp as the angles'; with 0.7 the held-out development
  suite gave 0.8 false alarms per hour instead of 0.3, for z at 0.05 100 % instead of 92.9 %).
  Excluding latched classes lets a second fault be declared while the first one stays latched:
  the second class's own probability is its evidence.
* Detection: evidence on at least ``k_of`` of the last ``n_window`` ticks (default 5 of 6; z has
  its own ``z_k_of`` of ``z_n_window``, also 5 of 6 by default). The fault is then
  latched and one ``fault_detected`` event is emitted with confidence = mean p(c) over the
  evidence ticks in the window. A latched class collects no further detection evidence, so it
  is never re-declared while latched.
* Hold-off: for ``holdoff`` ticks after any detection (default 70: 7 s at 10 Hz, the longest
  residual window) no OTHER class is declared; its evidence keeps counting, so a real second
  fault is declared as soon as the hold-off ends. A fault's step disturbs the coupled channels'
  residuals while it is inside their windows; this keeps that from naming a second sensor.
* A second fault, while one is latched or within ``second_window`` ticks (default 600: 60 s) of
  the latest detection, needs ``p(c) >= p_second`` (default 0.99) instead of ``p_detect``: one
  sensor's fault disturbs residuals that the others share (an attitude error tilts the
  accelerometer's vertical for as long as it lasts, even after its own evidence has faded and
  it has cleared), and that must not read as a second faulty sensor.
* While a roll or pitch fault is latched, z is not declared (``attitude_masks_z``, default on):
  every altitude residual compares the altimeter with the accelerometer's vertical, which is
  computed with the measured attitude, and a wrong attitude makes it wrong whenever the vehicle
  manoeuvres, for as long as the fault lasts. No residual here can tell an altitude fault then.
* Clearing (``clear_on``, default ``return_step``): an offset fault is visible to the residuals
  only for the few seconds their windows span its step, so silence after it says nothing about
  the sensor. A latched c is therefore cleared by the sensor stepping back: once its evidence has
  been quiet for ``quiet`` ticks (default 30: 3 s), a fresh burst of evidence for c (``k_of`` of
  ``n_window`` at the detection threshold, c the most probable class) is the return step and
  clears it, with confidence = mean p(c) over that burst, provided the burst is a step BACK.
  `update`'s ``step`` row carries, per sensor, a signed kinematic measure of a step (for z the
  altitude step scan's t statistic, for an angle its shortest gyro residual, rad); the return
  burst's extreme must have the sign opposite to the detection burst's and at least
  ``return_fraction`` (default 0.5) of its size. A burst that is no step back only restarts the
  return-burst window and the fault stays latched: a latched attitude offset tilts the
  accelerometer's vertical and confuses the classifier for as long as it lasts, and minutes into
  one a burst of p(c) >= 0.9 with the kinematic residuals at noise level comes sooner or later.
  A detection without a signed step (``step`` absent, or 0 over its burst) clears only the
  persistent way. A fault whose evidence goes on for more
  than ``persistent_after`` ticks after its detection (default 80: longer than any step stays
  visible; a noise, scale or stuck fault) is persistent: its evidence is its presence, and it
  clears when ``p(c) < p_clear`` on ``clear_k`` of the last ``clear_n`` ticks (default 100 of
  100), with confidence = 1 - mean p(c) over those ticks. ``clear_on = quiet`` clears every fault
  that way (the rule before return steps: "no fresh evidence for 10 s", which announced offset
  faults as OK while they persisted). One ``fault_cleared`` event either way; after it, c needs a
  fresh ``k_of`` of ``n_window`` to be declared again, and after a return step not before
  ``holdoff`` ticks have passed (the step back is visible as long as the step was).

`Decider.update` takes ``None`` (or a row holding NaN/inf) for a tick without usable evidence,
e.g. stale inputs: the tick still advances every window but counts neither for detection nor
for clearing. `Decider.reset` (gaps, reboots) forgets every window, detection and clearing
alike, because evidence must come from one continuous stream; latched faults stay latched until
fresh evidence clears them.

Within one tick, clearing is evaluated before detection, and events come in class order.
The per-tick work is a few integer bit operations per class (pure Python, a few microseconds).
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

from quadfdi.core.errors import QuadfdiError
from quadfdi.core.names import CLASSES

FAULTS: tuple[str, ...] = CLASSES[1:]
_N = len(CLASSES)


class RuleError(QuadfdiError, ValueError):
    """A decision rule (thresholds, window lengths) that is out of range."""


class EventKind(StrEnum):
    FAULT_DETECTED = "fault_detected"
    FAULT_CLEARED = "fault_cleared"


@dataclass(frozen=True, slots=True)
class Event:
    """A fault declared or cleared on one vehicle at flight time ``t`` (s)."""

    t: float
    sysid: int
    event: EventKind
    fault: str  # "z", "roll", "pitch" or "yaw"
    confidence: float  # 0..1

    def __post_init__(self) -> None:
        object.__setattr__(self, "event", EventKind(self.event))
        if self.fault not in FAULTS:
            raise RuleError(f"event fault must be one of {FAULTS}, not {self.fault!r}")
        if not 0.0 <= self.confidence <= 1.0:
            raise RuleError(f"event confidence must be in [0, 1], not {self.confidence!r}")
        if not math.isfinite(self.t):
            raise RuleError(f"event time must be finite, not {self.t!r}")

    def to_dict(self) -> dict:
        """The JSON object: keys t (s, ms resolution), sysid, event, fault, confidence (3 decimals)."""
        return {
            "t": round(float(self.t), 3),
            "sysid": int(self.sysid),
            "event": str(self.event),
            "fault": self.fault,
            "confidence": round(float(self.confidence), 3),
        }

    def to_json(self) -> str:
        """One line of JSON with exactly the keys t, sysid, event, fault, confidence."""
        return json.dumps(self.to_dict(), separators=(",", ":"))


class ClearOn(StrEnum):
    """What clears a latched fault (see the module docstring)."""

    RETURN_STEP = "return_step"  # the sensor stepping back; absence of evidence only for persistent faults
    QUIET = "quiet"  # absence of evidence for clear_k of clear_n ticks, whatever the fault


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


@dataclass(frozen=True, slots=True)
class DecisionRule:
    """Persistence and clearing thresholds; see the module docstring for the semantics."""

    p_detect: float = 0.9
    k_of: int = 5
    n_window: int = 6
    z_k_of: int = 5
    z_n_window: int = 6
    z_p_detect: float = 0.9
    p_clear: float = 0.2
    clear_k: int = 100
    clear_n: int = 100
    holdoff: int = 70
    p_second: float = 0.99
    second_window: int = 600
    clear_on: ClearOn = ClearOn.RETURN_STEP
    quiet: int = 30
    persistent_after: int = 80
    attitude_masks_z: bool = True
    return_fraction: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "clear_on", ClearOn(self.clear_on))
        if not isinstance(self.attitude_masks_z, bool):
            raise RuleError(f"decision rule: attitude_masks_z must be true or false, not {self.attitude_masks_z!r}")
        for name in ("holdoff", "second_window", "quiet", "persistent_after"):
            v = getattr(self, name)
            if not _is_int(v) or not 0 <= v <= 100_000:
                raise RuleError(f"decision rule: {name} must be an integer in 0..100000, not {v!r}")
        for name in ("k_of", "n_window", "z_k_of", "z_n_window", "clear_k", "clear_n"):
            v = getattr(self, name)
            if not _is_int(v) or not 1 <= v <= 10_000:
                raise RuleError(f"decision rule: {name} must be an integer in 1..10000, not {v!r}")
        if self.k_of > self.n_window:
            raise RuleError(f"decision rule: k_of ({self.k_of}) exceeds n_window ({self.n_window})")
        if self.z_k_of > self.z_n_window:
            raise RuleError(f"decision rule: z_k_of ({self.z_k_of}) exceeds z_n_window ({self.z_n_window})")
        if self.clear_k > self.clear_n:
            raise RuleError(f"decision rule: clear_k ({self.clear_k}) exceeds clear_n ({self.clear_n})")
        for name in ("p_detect", "z_p_detect", "p_clear", "p_second", "return_fraction"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 < v <= 1.0:
                raise RuleError(f"decision rule: {name} must be in (0, 1], not {v!r}")
        if self.p_second < self.p_detect:
            raise RuleError(f"decision rule: p_second ({self.p_second}) is below p_detect ({self.p_detect})")
        if self.p_clear > min(self.p_detect, self.z_p_detect):
            raise RuleError(
                f"decision rule: p_clear ({self.p_clear}) exceeds p_detect ({self.p_detect}) or z_p_detect "
                f"({self.z_p_detect}); a tick would both detect and clear"
            )


class Decider:
    """Turns one vehicle's stream of class probabilities into `Event` s.

    ``update(t, proba, step)`` per model tick with ``proba`` of shape (5,) in `CLASSES` order, or
    ``None`` for a tick without usable evidence, and ``step`` the signed step measures of the four
    sensors (see the module docstring); returns the events of that tick (usually none).
    """

    __slots__ = ("rule", "sysid", "_rows", "_steps", "_det", "_clr", "_latched", "_det_full", "_clr_full", "_last",
                 "_since", "_k_of", "_age", "_quiet", "_armed", "_ret", "_persistent", "_blocked", "_onset")

    def __init__(self, rule: DecisionRule | None = None, sysid: int = 1):
        self.rule = DecisionRule() if rule is None else rule
        if not isinstance(self.rule, DecisionRule):
            raise TypeError(f"rule must be a DecisionRule, not {type(self.rule).__name__}")
        self.sysid = int(sysid)
        # per class: window mask and count (z, the noisiest channel, has its own)
        self._det_full = [(1 << (self.rule.z_n_window if c == 1 else self.rule.n_window)) - 1 for c in range(_N)]
        self._k_of = [self.rule.z_k_of if c == 1 else self.rule.k_of for c in range(_N)]
        self._clr_full = (1 << self.rule.clear_n) - 1
        self._latched = [False] * _N
        self._rows: deque = deque(maxlen=max(self.rule.n_window, self.rule.z_n_window, self.rule.clear_n))
        self._steps: deque = deque(maxlen=self._rows.maxlen)  # per tick: the step measures, or None
        self._det = [0] * _N  # bit i set: evidence for class c on the tick i ticks ago
        self._clr = [0] * _N  # bit i set: clearing evidence for latched class c i ticks ago
        self._last = 0  # class of the latest detection
        self._since = 1 << 30  # ticks since the latest detection
        # per latched class: ticks since its detection and since its latest evidence tick, whether its
        # evidence has died out since (armed: the next burst is the return step), its return-burst
        # window, and whether its evidence lasted beyond persistent_after (a continuous fault)
        self._age = [0] * _N
        self._quiet = [0] * _N
        self._armed = [False] * _N
        self._ret = [0] * _N
        self._persistent = [False] * _N
        self._blocked = [0] * _N  # ticks during which c cannot be declared (its return step's transient)
        self._onset = [0.0] * _N  # per latched class: the signed step of its detection burst

    @property
    def active(self) -> frozenset[str]:
        """The faults currently latched."""
        return frozenset(CLASSES[c] for c in range(1, _N) if self._latched[c])

    def reset(self) -> None:
        """Forget every window (after a gap or reboot); latched faults stay latched."""
        self._rows.clear()
        self._steps.clear()
        self._det = [0] * _N
        self._clr = [0] * _N
        self._ret = [0] * _N
        self._quiet = [0] * _N  # a return step must come out of quiet seen on this stream
        self._armed = [False] * _N

    def update(self, t: float, proba: Sequence[float] | None,
               step: Sequence[float] | None = None) -> list[Event]:
        """Feed one tick at flight time ``t`` (s), with the sensors' signed step measures ``step``
        ((4,): z, roll, pitch, yaw; None where there are none); return its events, in class order."""
        if step is not None and len(step) != _N - 1:
            raise ValueError(f"step measures must have {_N - 1} entries, got {len(step)}")
        self._steps.append(None if step is None else step.tolist() if hasattr(step, "tolist") else list(step))
        p = None
        if proba is not None:
            p = proba.tolist() if hasattr(proba, "tolist") else list(proba)
            if len(p) != _N:
                raise ValueError(f"class probabilities must have {_N} entries, got {len(p)}")
            if not math.isfinite(sum(p)):
                p = None
        rule = self.rule
        latched = self._latched
        det = self._det
        clr = self._clr
        self._rows.append(p)
        self._since += 1
        events: list[Event] = []

        # Clearing, for latched classes.
        if True in latched:
            full = self._clr_full
            for c in range(1, _N):
                if not latched[c]:
                    continue
                m = ((clr[c] << 1) | (p is not None and p[c] < rule.p_clear)) & full
                clr[c] = m
                event = None
                if rule.clear_on is ClearOn.QUIET or self._persistent[c]:
                    if m.bit_count() >= rule.clear_k:
                        event = Event(t, self.sysid, EventKind.FAULT_CLEARED, CLASSES[c], 1.0 - self._mean_over(c, m))
                if event is None:
                    event = self._return_step(c, t, p)
                    if event is not None:  # the step back disturbs the residuals as long as a step does:
                        self._blocked[c] = rule.holdoff  # no re-declaring c, and the hold-off for the others
                        self._last, self._since = c, 0
                if event is not None:
                    latched[c] = False
                    clr[c] = det[c] = 0
                    events.append(event)

        # Detection, for classes not latched.
        full = self._det_full
        k_of = self._k_of
        best = 0
        if p is not None:
            bp = p[0]
            for c in range(1, _N):
                if not latched[c] and p[c] > bp:
                    best, bp = c, p[c]
            second = True in latched[1:] or self._since <= rule.second_window
            threshold = rule.z_p_detect if best == 1 else rule.p_detect
            if bp < (rule.p_second if second and best != self._last else threshold):
                best = 0
            elif best == 1 and rule.attitude_masks_z and (latched[2] or latched[3]):
                best = 0
        blocked = self._blocked
        for c in range(1, _N):
            if blocked[c]:
                blocked[c] -= 1
                if c == best:
                    best = 0
        for c in range(1, _N):
            if not latched[c]:
                det[c] = ((det[c] << 1) | (c == best)) & full[c]
        if best and (best == self._last or self._since > rule.holdoff):
            m = det[best]
            if m.bit_count() >= k_of[best]:
                self._last, self._since = best, 0
                latched[best] = True
                det[best] = 0
                clr[best] = 0
                self._age[best] = self._quiet[best] = self._ret[best] = 0
                self._armed[best] = self._persistent[best] = False
                self._onset[best] = self._step_over(best, m)
                events.append(Event(t, self.sysid, EventKind.FAULT_DETECTED, CLASSES[best], self._mean_over(best, m)))
        return events

    def _return_step(self, c: int, t: float, p: list | None) -> Event | None:
        """A latched c's evidence on this tick: continuing (maybe making it persistent), or, once it
        has been quiet for `quiet` ticks, a fresh burst (k_of of n_window) that is the sensor stepping
        back (its signed step opposite to the detection's and at least return_fraction of it): the
        fault_cleared event, with confidence = mean p(c) over the burst."""
        rule = self.rule
        self._age[c] += 1
        if p is None:  # no usable evidence either way (stale inputs, a filled-in tick): quiet does not grow,
            self._ret[c] = (self._ret[c] << 1) & self._det_full[c]  # but the burst's window moves on with the rows
            return None
        threshold = rule.z_p_detect if c == 1 else rule.p_detect
        evidence = p[c] >= threshold and p[c] >= max(p[i] for i in range(_N) if i != c)
        if not self._armed[c]:
            if evidence:
                self._quiet[c] = 0
                if self._age[c] > rule.persistent_after:
                    self._persistent[c] = True
            else:
                self._quiet[c] += 1
                self._armed[c] = self._quiet[c] >= rule.quiet and not self._persistent[c]
            return None
        m = ((self._ret[c] << 1) | evidence) & self._det_full[c]
        self._ret[c] = m
        if rule.clear_on is ClearOn.RETURN_STEP and m.bit_count() >= self._k_of[c]:
            onset, back = self._onset[c], self._step_over(c, m)
            if onset * back < 0.0 and abs(back) >= rule.return_fraction * abs(onset):
                return Event(t, self.sysid, EventKind.FAULT_CLEARED, CLASSES[c], self._mean_over(c, m))
            self._ret[c] = 0  # a burst, but no step back: the fault stays latched
        return None

    def _step_over(self, c: int, mask: int) -> float:
        """The signed step measure of class c's sensor with the largest magnitude over the ticks whose
        bit is set in ``mask`` (0.0 where none was given)."""
        steps = self._steps
        best = 0.0
        for i in range(mask.bit_length()):
            row = steps[-1 - i] if mask >> i & 1 else None
            if row is not None and abs(row[c - 1]) > abs(best):
                best = row[c - 1]
        return best

    def _mean_over(self, c: int, mask: int) -> float:
        """Mean p(c) over the ticks whose bit is set in ``mask`` (bit 0 = the latest tick)."""
        rows = self._rows
        vals = [rows[-1 - i][c] for i in range(mask.bit_length()) if mask >> i & 1]
        return min(1.0, max(0.0, sum(vals) / len(vals)))
