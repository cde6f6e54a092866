"""The decision stage: persistence, latching, clearing and the event schema."""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pytest

from quadfdi.core.errors import QuadfdiError
from quadfdi.core.names import CLASSES
from quadfdi.models.decision import ClearOn, Decider, DecisionRule, Event, EventKind, RuleError

DT = 0.1
NONE = np.array([0.96, 0.01, 0.01, 0.01, 0.01])


#: Short clearing and no hold-off: the windows these tests step through by hand.
SHORT = DecisionRule(clear_k=20, clear_n=20, holdoff=0, z_k_of=5, z_n_window=6, z_p_detect=0.9, clear_on=ClearOn.QUIET)
#: z under the same threshold and persistence as the angles (the default; most tests use class z).
SAME = DecisionRule(z_k_of=5, z_n_window=6, z_p_detect=0.9)


def fault(cls: int, p: float) -> np.ndarray:
    """A probability row with ``p`` on class ``cls`` and the rest spread over the others."""
    row = np.full(5, (1.0 - p) / 4)
    row[cls] = p
    return row


def feed(decider: Decider, rows, t0: float = 0.0, step=None) -> list[tuple[int, Event]]:
    """Feed rows at 10 Hz, each with the same step measures `step`; return (tick index, event) for every event."""
    out = []
    for i, row in enumerate(rows):
        out.extend((i, e) for e in decider.update(t0 + i * DT, row, step))
    return out


#: Step measures (z, roll, pitch, yaw) of a +0.1 rad roll step, and of its step back.
ROLL_UP, ROLL_BACK = [0.0, 0.1, 0.0, 0.0], [0.0, -0.1, 0.0, 0.0]


def test_four_of_six_does_not_fire():
    rows = [fault(1, 0.95), NONE, fault(1, 0.95), fault(1, 0.95), NONE, fault(1, 0.95)]
    assert feed(Decider(SAME, sysid=1), rows) == []


def test_five_of_six_fires_once_at_the_fifth_evidence_tick():
    ps = [0.91, 0.95, None, 0.93, 0.99, 0.97]
    rows = [NONE if p is None else fault(2, p) for p in ps]
    events = feed(Decider(SAME, sysid=3), rows)
    assert len(events) == 1
    i, e = events[0]
    assert i == 5
    assert e == Event(t=0.5, sysid=3, event=EventKind.FAULT_DETECTED, fault="roll", confidence=e.confidence)
    assert e.confidence == pytest.approx(np.mean([0.91, 0.95, 0.93, 0.99, 0.97]))


def test_below_threshold_probability_is_not_evidence():
    rows = [fault(1, 0.95)] * 4 + [fault(1, 0.89)] * 10
    assert feed(Decider(SAME), rows) == []


def test_z_can_have_its_own_threshold():
    rows = [fault(1, 0.75)] * 5
    low_z = DecisionRule(z_p_detect=0.7)
    assert [(i, e.fault) for i, e in feed(Decider(low_z), rows)] == [(4, "z")]
    assert feed(Decider(low_z), [fault(2, 0.75)] * 5) == []  # an angle still needs p_detect
    assert feed(Decider(DecisionRule()), rows) == []  # default: z as the angles, 0.9


def test_short_blip_never_fires():
    rows = [NONE] * 10 + [fault(3, 0.99)] * 4 + [NONE] * 10 + [fault(3, 0.99)] * 4 + [NONE] * 10
    assert feed(Decider(SAME), rows) == []


def test_latched_fault_is_not_declared_again():
    d = Decider(SAME)
    events = feed(d, [fault(4, 0.99)] * 50)
    assert [(i, e.event, e.fault) for i, e in events] == [(4, EventKind.FAULT_DETECTED, "yaw")]
    assert d.active == {"yaw"}


def test_fault_clears_after_clear_window():
    d = Decider(DecisionRule(clear_k=20, clear_n=20, z_k_of=5, z_n_window=6, clear_on=ClearOn.QUIET))
    events = feed(d, [fault(1, 0.99)] * 5 + [fault(1, 0.15)] * 19)
    assert [e.event for _, e in events] == [EventKind.FAULT_DETECTED]  # 19 clearing ticks: still latched
    assert d.active == {"z"}
    cleared = d.update(10.0, fault(1, 0.15))
    assert len(cleared) == 1
    e = cleared[0]
    assert (e.event, e.fault, e.t) == (EventKind.FAULT_CLEARED, "z", 10.0)
    assert e.confidence == pytest.approx(0.85)
    assert d.active == frozenset()


def test_clearing_needs_the_whole_clear_window():
    # One tick with p(c) above p_clear in the middle restarts a 20-of-20 clearing count.
    rows = [fault(1, 0.99)] * 5 + [NONE] * 10 + [fault(1, 0.5)] + [NONE] * 19
    d = Decider(SHORT)
    assert [e.event for _, e in feed(d, rows)] == [EventKind.FAULT_DETECTED]
    assert [e.event for e in d.update(100.0, NONE)] == [EventKind.FAULT_CLEARED]


def test_fault_can_be_declared_again_after_clearing():
    rows = [fault(2, 0.99)] * 5 + [NONE] * 20 + [fault(2, 0.99)] * 5
    kinds = [(i, e.event) for i, e in feed(Decider(SHORT), rows)]
    assert kinds == [(4, EventKind.FAULT_DETECTED), (24, EventKind.FAULT_CLEARED), (29, EventKind.FAULT_DETECTED)]


def test_two_faults_latch_independently():
    d = Decider(SHORT)
    # z first; later the classifier moves to roll while z is still latched (p(z) stays above p_clear).
    rows = [fault(1, 0.99)] * 5 + [np.array([0.0, 0.01, 0.99, 0.0, 0.0])] * 5
    events = feed(d, rows)
    assert [(i, e.event, e.fault) for i, e in events] == [
        (4, EventKind.FAULT_DETECTED, "z"),
        (9, EventKind.FAULT_DETECTED, "roll"),
    ]
    assert d.active == {"z", "roll"}
    # Each latched fault clears on its own evidence: p(roll) drops to 0 while p(z) stays at 0.5 > p_clear.
    events = feed(d, [np.array([0.0, 0.5, 0.0, 0.5, 0.0])] * 20, t0=2.0)
    assert [(i, e.event, e.fault) for i, e in events] == [(19, EventKind.FAULT_CLEARED, "roll")]
    assert d.active == {"z"}


def test_no_evidence_ticks_do_not_accumulate():
    d = Decider(SAME)
    rows = [fault(1, 0.99)] * 4 + [None] * 3 + [fault(1, 0.99)]
    assert feed(d, rows) == []  # the None ticks pushed the early evidence out of the 6-tick window


def test_nan_probabilities_count_as_no_evidence():
    rows = [fault(1, 0.99)] * 4 + [np.full(5, np.nan)] + [fault(1, 0.99)]
    events = feed(Decider(SAME), rows)
    assert [(i, e.event) for i, e in events] == [(5, EventKind.FAULT_DETECTED)]
    assert events[0][1].confidence == pytest.approx(0.99)


def test_no_evidence_ticks_do_not_clear():
    d = Decider(SAME)
    feed(d, [fault(1, 0.99)] * 5)
    assert feed(d, [None] * 100, t0=1.0) == []
    assert d.active == {"z"}


def test_reset_forgets_window_but_keeps_latched_faults():
    d = Decider(SHORT)
    feed(d, [fault(3, 0.99)] * 4)
    d.reset()
    assert feed(d, [fault(3, 0.99)], t0=5.0) == []  # evidence before the reset no longer counts
    feed(d, [fault(1, 0.99)] * 5, t0=6.0)
    feed(d, [NONE] * 19, t0=7.0)
    d.reset()
    assert d.active == {"z"}
    assert feed(d, [NONE], t0=9.0) == []  # clearing count restarted too
    assert [e.event for _, e in feed(d, [NONE] * 19, t0=9.1)] == [EventKind.FAULT_CLEARED]


def test_event_json_schema_is_exact():
    e = Event(t=12.34567, sysid=7, event=EventKind.FAULT_DETECTED, fault="pitch", confidence=0.987654)
    line = e.to_json()
    assert "\n" not in line
    expected = {"t": 12.346, "sysid": 7, "event": "fault_detected", "fault": "pitch", "confidence": 0.988}
    assert json.loads(line) == expected
    assert list(json.loads(line)) == ["t", "sysid", "event", "fault", "confidence"]


def test_event_kind_accepts_its_string():
    e = Event(t=1.0, sysid=1, event="fault_cleared", fault="z", confidence=0.5)
    assert e.event is EventKind.FAULT_CLEARED


@pytest.mark.parametrize(
    "kwargs",
    [
        {"fault": "none"},
        {"fault": "altitude"},
        {"confidence": 1.5},
        {"confidence": float("nan")},
        {"event": "fault_maybe"},
    ],
)
def test_invalid_event_rejected(kwargs):
    fields = {"t": 1.0, "sysid": 1, "event": "fault_detected", "fault": "z", "confidence": 0.9} | kwargs
    with pytest.raises(ValueError):
        Event(**fields)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"k_of": 0},
        {"k_of": 7, "n_window": 6},
        {"n_window": 0},
        {"k_of": 2.5},
        {"k_of": True},
        {"p_detect": 0.0},
        {"p_detect": 1.2},
        {"p_detect": float("nan")},
        {"p_clear": 0.0},
        {"p_clear": 0.95, "p_detect": 0.9},
        {"clear_k": 21, "clear_n": 20},
        {"clear_n": 0},
        {"attitude_masks_z": 1},
        {"return_fraction": 0.0},
        {"return_fraction": 1.5},
    ],
)
def test_invalid_rule_rejected(kwargs):
    with pytest.raises(RuleError) as exc:
        DecisionRule(**kwargs)
    assert isinstance(exc.value, QuadfdiError) and isinstance(exc.value, ValueError)
    assert "\n" not in str(exc.value)


def test_wrong_probability_length_rejected():
    with pytest.raises(ValueError, match="5 entries"):
        Decider(SAME).update(0.0, np.ones(4) / 4)


def test_custom_rule_two_of_three():
    rule = DecisionRule(p_detect=0.8, k_of=2, n_window=3, z_k_of=2, z_n_window=3, z_p_detect=0.8, p_clear=0.3,
                        clear_k=2, clear_n=3,
                        clear_on=ClearOn.QUIET)
    rows = [fault(1, 0.85), NONE, fault(1, 0.9), NONE, fault(1, 0.1), NONE]
    events = feed(Decider(rule, sysid=2), rows)
    assert [(i, e.event) for i, e in events] == [(2, EventKind.FAULT_DETECTED), (4, EventKind.FAULT_CLEARED)]
    assert events[0][1].confidence == pytest.approx(0.875)


def test_holdoff_delays_a_second_sensor_but_not_for_ever():
    rule = DecisionRule(holdoff=10, z_k_of=5, z_n_window=6)
    rows = [fault(1, 0.99)] * 5 + [np.array([0.0, 0.01, 0.99, 0.0, 0.0])] * 12
    events = [(i, e.fault) for i, e in feed(Decider(rule), rows)]
    assert events == [(4, "z"), (15, "roll")]  # roll had 5 of 6 at tick 9, declared once 10 ticks passed


def test_holdoff_must_be_a_non_negative_integer():
    with pytest.raises(RuleError, match="holdoff"):
        DecisionRule(holdoff=-1)


def test_a_second_fault_needs_stronger_evidence_while_one_is_latched():
    rows = [fault(1, 0.99)] * 5 + [np.array([0.0, 0.05, 0.95, 0.0, 0.0])] * 10
    assert [(i, e.fault) for i, e in feed(Decider(SHORT), rows)] == [(4, "z")]  # 0.95 < p_second


def test_a_latched_roll_or_pitch_fault_masks_z_but_not_yaw():
    strong_z = np.array([0.0, 0.999, 0.001, 0.0, 0.0])
    rule = DecisionRule(holdoff=0)

    def declared(rule: DecisionRule, rows) -> list[str]:
        return [e.fault for _, e in feed(Decider(rule), rows) if e.event is EventKind.FAULT_DETECTED]

    for attitude in (2, 3):
        rows = [fault(attitude, 0.99)] * 5 + [strong_z] * 20
        assert declared(rule, rows) == [CLASSES[attitude]]
        assert declared(DecisionRule(holdoff=0, attitude_masks_z=False), rows) == [CLASSES[attitude], "z"]
    assert declared(rule, [fault(4, 0.99)] * 5 + [strong_z] * 20) == ["yaw", "z"]


def test_z_can_have_its_own_longer_persistence():
    rows = [fault(1, 0.99)] * 7 + [NONE] + [fault(1, 0.99)] * 2
    rule = DecisionRule(z_k_of=8, z_n_window=10)
    assert [(i, e.fault) for i, e in feed(Decider(rule), rows)] == [(8, "z")]  # the 8th of the last 9
    assert [(i, e.fault) for i, e in feed(Decider(), rows)] == [(4, "z")]  # default: 5 of 6, as the angles
    assert [(i, e.fault) for i, e in feed(Decider(), [fault(2, 0.99)] * 5)] == [(4, "roll")]


def test_an_offset_fault_stays_latched_through_silence_and_clears_on_the_return_step():
    d = Decider(DecisionRule())
    step = [fault(2, 0.99)] * 30  # 3 s of evidence: the step inside the residual windows
    events = feed(d, step, step=ROLL_UP) + feed(d, [NONE] * 300, t0=3.0)  # then 30 s of silence: the offset stays
    assert [(i, e.event) for i, e in events] == [(4, EventKind.FAULT_DETECTED)] and d.active == {"roll"}
    back = feed(d, [fault(2, 0.97)] * 30, t0=40.0, step=ROLL_BACK)  # the sensor steps back: a fresh burst
    assert [(i, e.event, e.fault) for i, e in back] == [(4, EventKind.FAULT_CLEARED, "roll")]  # and no re-detection
    assert back[0][1].confidence == pytest.approx(0.97) and d.active == frozenset()
    again = feed(d, [NONE] * 50 + [fault(2, 0.99)] * 6, t0=50.0)  # a new step after the hold-off: a new fault
    assert [(i, e.event) for i, e in again] == [(54, EventKind.FAULT_DETECTED)]


def test_a_burst_before_the_evidence_went_quiet_does_not_clear():
    d = Decider(DecisionRule())
    events = feed(d, [fault(2, 0.99)] * 10, step=ROLL_UP) + feed(d, [NONE] * 20, t0=1.0)
    events += feed(d, [fault(2, 0.99)] * 10, t0=3.0, step=ROLL_BACK)  # quiet for 2 s only (< 3 s)
    assert [e.event for _, e in events] == [EventKind.FAULT_DETECTED]
    assert d.active == {"roll"}


@pytest.mark.parametrize("burst", [ROLL_UP, [0.0, -0.04, 0.0, 0.0], [0.0, 0.0, -0.1, 0.0], None])
def test_a_burst_that_is_no_step_back_does_not_clear(burst) -> None:
    """Minutes into a latched offset the classifier may burst again; only a step back (opposite sign, at
    least half the size, on the fault's own sensor) clears it, and a later real one still does."""
    d = Decider(DecisionRule())
    feed(d, [fault(2, 0.99)] * 10, step=ROLL_UP)
    feed(d, [NONE] * 40, t0=1.0)
    assert feed(d, [fault(2, 0.97)] * 20, t0=5.0, step=burst) == [] and d.active == {"roll"}
    feed(d, [NONE] * 40, t0=7.0)
    back = feed(d, [fault(2, 0.97)] * 10, t0=11.0, step=ROLL_BACK)
    assert [(i, e.event) for i, e in back] == [(4, EventKind.FAULT_CLEARED)] and d.active == frozenset()


def test_a_tick_without_evidence_inside_the_return_burst_does_not_hide_the_step_back() -> None:
    """A lost tick (None) in the burst still moves its window on, so the step is read on the right rows."""
    d = Decider(DecisionRule())
    feed(d, [fault(2, 0.99)] * 10, step=ROLL_UP)
    feed(d, [NONE] * 40, t0=1.0)
    back = feed(d, [fault(2, 0.97)] * 2, t0=5.0, step=ROLL_BACK) + feed(d, [None], t0=5.2)
    back += feed(d, [fault(2, 0.97)] * 4, t0=5.3, step=ROLL_BACK)
    assert [e.event for _, e in back] == [EventKind.FAULT_CLEARED] and d.active == frozenset()
    assert back[0][1].confidence == pytest.approx(0.97)


def test_a_detection_without_step_measures_clears_only_the_persistent_way() -> None:
    d = Decider(DecisionRule())
    feed(d, [fault(2, 0.99)] * 10)
    feed(d, [NONE] * 40, t0=1.0)
    assert feed(d, [fault(2, 0.97)] * 20, t0=5.0, step=ROLL_BACK) == [] and d.active == {"roll"}


def test_wrong_step_length_rejected() -> None:
    with pytest.raises(ValueError, match="4 entries"):
        Decider().update(0.0, NONE, [0.0, 0.1])


def test_a_persistent_fault_clears_when_its_evidence_is_gone():
    d = Decider(DecisionRule())
    events = feed(d, [fault(3, 0.99)] * 120 + [NONE] * 100)  # 12 s of evidence (a noise fault), then none
    assert [(i, e.event) for i, e in events] == [(4, EventKind.FAULT_DETECTED), (219, EventKind.FAULT_CLEARED)]


def test_rule_round_trips_through_its_dict():
    rule = DecisionRule(clear_on="quiet", quiet=5)
    assert rule.clear_on is ClearOn.QUIET and DecisionRule(**asdict(rule)) == rule


def test_ticks_without_evidence_are_not_quiet_and_a_reset_needs_fresh_quiet():
    d = Decider(DecisionRule())
    feed(d, [fault(2, 0.95)] * 10, step=ROLL_UP)  # roll detected
    feed(d, [None] * 40, t0=1.0)
    assert feed(d, [fault(2, 0.95)] * 10, t0=5.0, step=ROLL_BACK) == []  # stale inputs are no quiet
    feed(d, [NONE] * 40, t0=6.0)  # quiet: the next burst would be the return step...
    d.reset()  # ...but a gap or reboot comes first
    assert feed(d, [fault(2, 0.95)] * 10, t0=11.0, step=ROLL_BACK) == [] and d.active == {"roll"}
