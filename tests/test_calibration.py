"""A vehicle whose healthy residuals spread wider than its training is out of calibration: the model says so
and raises no sensor fault, instead of calling every noisier channel faulty."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import scenario
from quadfdi.models.bundle import Bundle
from quadfdi.models.calibration import (
    CALIBRATION_FEATURES,
    EVIDENCE_KINDS,
    LEGACY_EVIDENCE_KINDS,
    MIN_S,
    CalibrationWatch,
    channel_columns,
    evidence_gates,
    gate,
    healthy_medians,
    recorded_evidence_kinds,
    recorded_medians,
)
from quadfdi.models.flight import Flight
from quadfdi.models.pipeline import Pipeline
from quadfdi.models.residuals import FEATURES, N_FEATURES, history_needed
from quadfdi.models.tick import Tick
from quadfdi.sim.run import simulate

RATE = 10.0
MEDIANS = (0.1, 0.005, 0.005, 0.02)


def _rows(rng: np.random.Generator, n: int, scale: tuple[float, ...]) -> np.ndarray:
    raw = np.zeros((n, N_FEATURES))
    for j, f in enumerate(CALIBRATION_FEATURES):
        raw[:, FEATURES.index(f)] = rng.standard_normal(n) * MEDIANS[j] / 0.6745 * scale[j]
    return raw


def test_the_watch_trips_on_a_wider_spread_and_comes_back() -> None:
    rng = np.random.default_rng(1)
    watch = CalibrationWatch(MEDIANS, RATE)
    window = 300  # WINDOW_S at RATE
    assert not any(watch.update(r) for r in _rows(rng, 2 * window, (1, 1, 1, 1)))
    assert np.all(np.abs(watch.ratios - 1.0) < 0.2)
    states = [watch.update(r) for r in _rows(rng, 2 * window, (1, 4, 1, 1))]
    assert not states[0] and states[-1]
    text, short = watch.describe()
    assert text.startswith("roll residual spread ") and text.endswith("x training") and short.startswith("roll ")
    assert 3.0 <= float(short.split()[1].rstrip("x")) <= 5.0
    states = [watch.update(r) for r in _rows(rng, 2 * window, (1, 1, 1, 1))]
    assert states[0] and not states[-1]


def test_medians_come_from_healthy_rows_or_the_classifier_scaling() -> None:
    rng = np.random.default_rng(2)
    calm, hard = _rows(rng, 20000, (1, 1, 1, 1)), _rows(rng, 600, (1, 2, 1, 1))  # a minute of harder rolling
    medians = healthy_medians([calm, hard], RATE)
    assert list(medians) == list(CALIBRATION_FEATURES)
    ratio = np.array(list(medians.values())) / [MEDIANS[0], 2 * MEDIANS[1], *MEDIANS[2:]]
    assert np.all((ratio > 1.0) & (ratio < 1.4))  # the largest of ~2000 windows' medians: ~1.2x the median
    default = Bundle.load(None)
    assert recorded_medians(default) is None  # the committed default records none: not watched
    default.info["calibration_median"] = dict(zip(CALIBRATION_FEATURES, MEDIANS, strict=True))
    assert recorded_medians(default) == MEDIANS
    default.info["calibration_median"] = {**default.info["calibration_median"], "gyro3raw_roll": "x"}
    assert recorded_medians(default) is None
    default.info["calibration_median"] = {"gyro0.5_roll": 0.1}  # medians of other features: not calibrated
    assert recorded_medians(default) is None


def test_a_vehicle_far_noisier_than_training_is_out_of_calibration_not_faulty() -> None:
    """The default model, given calibration medians, on a flight with 15x the example's angle noise (without
    the watch it raised pitch at 9.4 s and roll at 22.2 s): the watch trips once it can judge (10 s of
    classified ticks, 17 s into the flight; the pitch alarm at 9.4 s comes before that, the caveat of
    MIN_S), and nothing is raised after."""
    noise = {"z": 0.01, "roll": 0.045, "pitch": 0.045, "yaw": 0.045}
    flight = Flight.from_log(simulate(scenario(duration_s=90.0, noise_std=noise)))
    bundle = Bundle.load(None)  # with the medians its own scaling implies (a normal variable's median |x|)
    bundle.info["calibration_median"] = {f: 0.6745 * float(bundle.std[bundle.features.index(f)])
                                         for f in CALIBRATION_FEATURES}
    pipeline = Pipeline(bundle)
    out_since, events = None, []
    for k in range(flight.n):
        taken = pipeline.tick(Tick(1, float(flight.t[k]), flight.y[k], flight.gyro[k], flight.accel[k], flight.u[k],
                                   bool(flight.reset[k])))
        state = pipeline.vehicles[1]
        if out_since is None and state.calibration.out:
            out_since = flight.t[k]
        if taken is not None and out_since is not None:
            events += [e for e in taken.events if e.event.value == "fault_detected"]
    assert out_since is not None and out_since <= history_needed(RATE) / RATE + MIN_S + 1.0  # classified ticks
    reason = pipeline.applicability(pipeline.vehicles[1])
    assert reason.startswith("out of calibration: ") and len(reason.short) <= 50
    assert not events


def test_channel_columns_are_each_outputs_kinematic_residuals() -> None:
    cols = channel_columns(FEATURES)
    names = [[FEATURES[i] for i in c] for c in cols]
    assert "accel0.2_z" in names[0] and "stepscan_z" in names[0] and "gps3_z" in names[0]
    assert "hw0.3_z" not in names[0]  # the HW residual alone is the vehicle or its model, not a sensor
    assert "noise_z" not in names[0] and "activity_z" not in names[0] and "gyro0.5_roll" not in names[0]
    assert set(names[1]) == {f for f in FEATURES if f.endswith("_roll") and f.startswith("gyro")}
    assert "compass0.5_yaw" in names[3]
    legacy = [[FEATURES[i] for i in c] for c in channel_columns(FEATURES, LEGACY_EVIDENCE_KINDS)]
    assert set(legacy[1]) == {f for f in FEATURES if f.endswith("_roll") and f.startswith(("hw", "gyro"))}


def test_a_model_without_the_record_of_its_gates_kinds_keeps_the_hw_residual_in_them() -> None:
    bundle = Bundle.load(None)
    bundle.info["evidence_gate"] = [4.0, 7.0, 8.0, 17.0]
    assert recorded_evidence_kinds(bundle) == LEGACY_EVIDENCE_KINDS
    hw_roll = bundle.features.index("hw0.3_roll")
    assert any(hw_roll in c for c in Pipeline(bundle)._columns)
    bundle.info["evidence_kinds"] = list(EVIDENCE_KINDS)
    assert recorded_evidence_kinds(bundle) == EVIDENCE_KINDS
    assert not any(hw_roll in c for c in Pipeline(bundle)._columns)


def test_a_class_whose_residuals_stay_in_the_noise_is_no_evidence() -> None:
    features = ("accel0.2_z", "gyro0.5_roll", "gyro0.5_pitch", "gyro0.5_yaw")
    cols = channel_columns(features)
    rng = np.random.default_rng(3)
    healthy = rng.standard_normal((100_000, 4))
    gates = evidence_gates(healthy, features)
    assert np.allclose(gates, 3.29, atol=0.1)  # the 99.9th percentile of |N(0, 1)|
    proba = np.array([0.05, 0.05, 0.8, 0.05, 0.05])
    quiet = gate(proba, np.array([0.5, 1.0, 2.0, 0.1]), cols, gates)
    assert quiet[0] == pytest.approx(1.0) and not quiet[1:].any()  # nothing stands out: all healthy
    loud = gate(proba, np.array([4.0, 5.0, 2.0, 0.1]), cols, gates)  # z and roll stand out
    assert loud[1] == 0.05 and loud[2] == 0.8 and loud[3] == loud[4] == 0.0 and loud[0] == pytest.approx(0.15)


def test_the_pipeline_gates_only_a_model_that_recorded_gates() -> None:
    bundle = Bundle.load(None)
    assert Pipeline(bundle)._gates is None
    bundle.info["evidence_gate"] = [4.0, 7.0, 8.0, 17.0]
    assert Pipeline(bundle)._gates == (4.0, 7.0, 8.0, 17.0)
    bundle.info["evidence_gate"] = [4.0, 7.0]  # not one per output: not taken
    assert Pipeline(bundle)._gates is None
