"""Fault augmentation puts each kind of sensor fault into a recorded flight, sized by the vehicle's spread,
and labels only the ticks where it shows."""

from __future__ import annotations

import numpy as np
import pytest

from quadfdi.core.names import CLASSES
from quadfdi.models.augment import Calibration, Injection, Kind, draw, inject, labels
from quadfdi.models.flight import Flight

CAL = Calibration((0.1, 0.005, 0.004, 0.02), (0.03, 0.008, 0.002, 0.02))


def _flight(seconds: float = 60.0, rate: float = 10.0) -> Flight:
    t = np.arange(0.0, seconds, 1.0 / rate)
    n = t.size
    y = np.column_stack([5.0 + np.sin(0.1 * t), 0.05 * np.sin(t), 0.02 * np.cos(t), 0.01 * t])
    reset = np.zeros(n, bool)
    reset[0] = True
    return Flight(t, y, np.zeros((n, 3)), np.tile([0.0, 0.0, -9.81], (n, 1)), np.tile([4.0, 0, 0, 0], (n, 1)), reset)


@pytest.mark.parametrize("kind", [k for k in Kind if k is not Kind.GPS])  # (GPS: tests/test_gps_height.py)
def test_each_kind_changes_only_its_channel_after_onset(kind: Kind) -> None:
    flight, rng = _flight(), np.random.default_rng(1)
    fault = Injection(1, kind, 30.0, 0.05, tau_s=2.0, period_s=4.0)
    faulty = inject(flight, fault, rng)
    before = flight.t < 30.0
    assert np.array_equal(faulty.y[before], flight.y[before]) and np.array_equal(faulty.u[before], flight.u[before])
    if kind is Kind.INPUT:
        assert np.array_equal(faulty.y, flight.y) and not np.array_equal(faulty.u[:, 1], flight.u[:, 1])
    else:
        changed = np.flatnonzero(np.any(faulty.y != flight.y, axis=0))
        assert changed.tolist() == [1]
        assert np.array_equal(faulty.u, flight.u)


def test_shapes_of_the_kinds() -> None:
    flight, rng = _flight(), np.random.default_rng(2)
    after = flight.t >= 30.0
    step = inject(flight, Injection(0, Kind.ABRUPT, 30.0, 1.0), rng).y[:, 0] - flight.y[:, 0]
    assert np.allclose(step[after], 1.0)
    lag = inject(flight, Injection(0, Kind.LAGGED, 30.0, 1.0, tau_s=5.0), rng).y[:, 0] - flight.y[:, 0]
    assert lag[np.searchsorted(flight.t, 35.0)] == pytest.approx(1 - np.exp(-1), abs=0.03)
    drift = inject(flight, Injection(0, Kind.DRIFT, 30.0, 0.1), rng).y[:, 0] - flight.y[:, 0]
    assert drift[np.searchsorted(flight.t, 40.0)] == pytest.approx(1.0, abs=0.02)
    stuck = inject(flight, Injection(2, Kind.STUCK, 30.0, 0.0), rng).y[:, 2]
    assert np.ptp(stuck[after]) == 0.0


def test_labels_teach_the_sensor_once_visible() -> None:
    flight, rng = _flight(), np.random.default_rng(3)
    fault = Injection(3, Kind.DRIFT, 30.0, 0.01, unit=0.02)  # yaw: visible once 1.5 x 0.02 rad = after 3 s
    y, w = labels(flight, inject(flight, fault, rng), fault)
    assert set(y[flight.t < 30.0]) == {0} and set(y[flight.t >= 30.0]) == {CLASSES.index("yaw")}
    assert np.all(w[(flight.t >= 30.0) & (flight.t < 32.9)] == 0.0)
    assert np.all(w[flight.t > 33.1] == 1.0) and np.all(w[flight.t < 30.0] == 1.0)
    disturbance = Injection(1, Kind.INPUT, 30.0, 0.2)
    y, w = labels(flight, inject(flight, disturbance, rng), disturbance)
    assert set(y) == {0} and np.all(w == 1.0)


def test_draws_are_sized_by_the_calibration_and_deterministic() -> None:
    flight = _flight(120.0)
    a = [draw(np.random.default_rng(5), flight, CAL) for _ in range(3)]
    b = [draw(np.random.default_rng(5), flight, CAL) for _ in range(3)]
    assert a == b
    rng = np.random.default_rng(6)
    for _ in range(200):
        f = draw(rng, flight, CAL, margin_s=12.0)
        assert 12.0 <= f.onset_s <= 115.0
        if f.kind is Kind.ABRUPT:
            assert f.unit == min(CAL.spread[f.output], CAL.step[f.output])
            assert 2.0 * f.unit <= abs(f.magnitude) <= 30.0 * f.unit
        elif f.kind in (Kind.DRIFT, Kind.LAGGED, Kind.SCALE):
            assert f.unit == CAL.spread[f.output]
    # every kind is drawn but the GPS step, which only a flight with a GPS altitude gets (tests/test_gps_height.py)
    assert {draw(rng, flight, CAL).kind for _ in range(300)} == set(Kind) - {Kind.GPS}


def test_an_offset_step_is_sized_in_the_smaller_spread() -> None:
    # a slow airframe's 2-3 s altitude residual is three times its 0.2 s one: its steps of a few 0.2 s spreads
    # (plainly visible there) must be taught, which sizing by the wide spread alone never did
    rng = np.random.default_rng(3)
    flight = _flight(120.0)
    steps = [draw(rng, flight, CAL, Kind.ABRUPT) for _ in range(400)]
    z = [abs(f.magnitude) for f in steps if f.output == 0]
    assert min(z) < 2.0 * CAL.spread[0] and max(z) <= 30.0 * CAL.step[0]
    roll = [f for f in steps if f.output == 1]  # its short window is the wider: the 2-3 s spread sizes it
    assert all(f.unit == CAL.spread[1] for f in roll)
    drifts = [draw(rng, flight, CAL, Kind.DRIFT) for _ in range(100)]
    assert all(f.unit == CAL.spread[f.output] for f in drifts)
