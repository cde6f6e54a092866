"""Generated suites: training and held-out never share a reference family or a seed; labels."""

from __future__ import annotations

import numpy as np

from quadfdi.models.dataset import HELDOUT_FAMILIES, TRAIN_FAMILIES, heldout_suite, labels, make_flight, training_suite
from quadfdi.models.evaluate import SUITES, suite_specs
from quadfdi.models.flight import Flight
from quadfdi.sim.faults import FaultKind
from quadfdi.sim.run import simulate


def test_the_heldout_suite_is_big_enough_and_disjoint_from_training():
    held = heldout_suite()
    train = training_suite(60, 20)
    faulty = [s for s in held if s.sensor is not None]
    free_hours = sum(s.scenario.duration_s for s in held if s.sensor is None) / 3600
    assert len(faulty) >= 200 and free_hours >= 10
    assert {s.sensor for s in faulty} == {"z", "roll", "pitch", "yaw"}
    assert {abs(s.size) for s in faulty} == {0.05, 0.1, 0.15, 0.2} and {np.sign(s.size) for s in faulty} == {-1, 1}
    assert {s.scenario.reference.kind.value for s in held} == set(HELDOUT_FAMILIES)
    assert {s.scenario.reference.kind.value for s in train} <= set(TRAIN_FAMILIES)
    assert not {s.scenario.seed for s in held} & {s.scenario.seed for s in train}
    assert held[0].scenario.noise_std.z == 0.01 and held[0].scenario.wind.force_std_n == 0.2


def test_suites_are_reproducible_from_their_seed():
    assert training_suite(8, 2) == training_suite(8, 2)


def test_labels_wait_for_a_fault_to_be_visible():
    spec = make_flight(5, TRAIN_FAMILIES[0], 30.0, "pitch", FaultKind.DRIFT, 0.1, onset=10.0)
    log = simulate(spec.scenario)
    y, w = labels(spec, Flight.from_log(log), log.y_true)
    t = log.t
    assert np.all(y[t < 10.0] == 0) and np.all(y[t >= 10.0] == 3)
    # drift of 0.01 rad/s reaches the 0.03 visibility after 3 s
    assert np.all(w[(t >= 10.0) & (t < 12.9)] == 0) and np.all(w[t >= 13.1] == 1) and np.all(w[t < 10.0] == 1)


def test_the_imu_noise_suite_differs_from_heldout_only_by_its_imu_noise_and_seeds():
    held, imu = suite_specs("heldout"), suite_specs("heldout-imu")
    assert len(held) == len(imu)
    assert all(s.scenario.noise_std.accel == 0.0 and s.scenario.noise_std.gyro == 0.0 for s in held)
    assert all(s.scenario.noise_std.accel > 0.0 for s in imu) and max(s.scenario.noise_std.accel for s in imu) <= 0.01
    assert [(s.sensor, s.size) for s in held] == [(s.sensor, s.size) for s in imu]
    seeds = {name: {s.scenario.seed for s in suite_specs(name)} for name in SUITES if name != "quick"}
    assert not seeds["heldout-imu"] & (seeds["heldout"] | seeds["heldout-fresh"])
