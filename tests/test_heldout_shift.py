"""Domain randomisation in the suites: the randomised training suite `quadfdi train` flies by
default, and `heldout-shift`, the held-out suite under conditions drawn independently per flight."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from quadfdi.core.errors import QuadfdiError
from quadfdi.daemon.cli import main
from quadfdi.models import training
from quadfdi.models.dataset import EXAMPLE_NOISE, SHIFT_SEED, FlightSpec, heldout_suite, training_suite
from quadfdi.models.evaluate import SUITES, suite_specs
from quadfdi.sim.scenario import GyroSampling


def fingerprint(specs: list[FlightSpec]) -> str:
    return hashlib.sha256(json.dumps([(s.scenario.to_dict(), s.sensor, str(s.kind), s.size, s.onset_s) for s in specs],
                                     sort_keys=True).encode()).hexdigest()[:16]


def assert_conditions_vary_per_flight(specs: list[FlightSpec]) -> None:
    """Every flight its own airframe; each channel's noise drawn on its own over 0-3x the example's;
    both gyro models, both accelerometer models, every delay."""
    assert len({s.scenario.airframe.m for s in specs}) == len(specs)
    noise = np.array([[getattr(s.scenario.noise_std, k) / v for k, v in EXAMPLE_NOISE.items()] for s in specs])
    assert noise.min() >= 0.0 and noise.max() <= 3.0 and noise.min() < 0.2 and noise.max() > 2.8
    assert abs(np.corrcoef(noise[:, 1], noise[:, 3])[0, 1]) < 0.2  # roll's noise is not yaw's
    assert any(s.scenario.noise_std.roll < 0.5 * s.scenario.noise_std.yaw for s in specs)
    telemetry = [s.scenario.telemetry for s in specs]
    assert {t.gyro for t in telemetry} == set(GyroSampling) and {t.accel_drag for t in telemetry} == {True, False}
    assert {t.input_delay_ticks for t in telemetry} == {t.sensor_delay_ticks for t in telemetry} == {0, 1, 2}
    assert all(np.all(np.asarray(s.scenario.noise_std.gyro) > 0) for s in specs[:20])


def test_heldout_shift_holds_every_abrupt_fault_and_ten_fault_free_hours_under_drawn_conditions() -> None:
    specs = suite_specs("heldout-shift")
    faulty = [s for s in specs if s.sensor is not None]
    free_hours = sum(s.scenario.duration_s for s in specs if s.sensor is None) / 3600
    assert len(faulty) == 224 and free_hours >= 10  # 0.5 false alarms per hour is 5 alarms, measurable
    assert {(s.sensor, s.size) for s in faulty} == {(x, sign * size) for x in ("z", "roll", "pitch", "yaw")
                                                   for size in (0.05, 0.1, 0.15, 0.2) for sign in (1, -1)}
    assert {str(s.kind) for s in faulty} == {"abrupt"}
    assert_conditions_vary_per_flight(specs)
    # the same flights as the unrandomised suite on its seeds: only the conditions are redrawn
    plain = heldout_suite(seed=SHIFT_SEED)
    assert [(s.scenario.seed, s.scenario.reference, s.scenario.faults) for s in specs] == \
        [(s.scenario.seed, s.scenario.reference, s.scenario.faults) for s in plain]
    assert fingerprint(specs) == fingerprint(suite_specs("heldout-shift"))


@pytest.mark.parametrize("name", ["heldout-shift", "shift-dev"])
def test_the_shifted_suites_seeds_are_their_own(name) -> None:
    seeds = {name: {s.scenario.seed for s in suite_specs(name)} for name in SUITES}
    others = set().union(*(v for k, v in seeds.items() if k != name))
    train = {s.scenario.seed for s in training_suite(960, 240, seed=7 * 1000 + 1_000_000)}
    assert not seeds[name] & (others | train)


def test_shift_dev_draws_the_conditions_of_heldout_shift_on_other_flights() -> None:
    dev = suite_specs("shift-dev")
    assert len([s for s in dev if s.sensor is not None]) == 224
    assert_conditions_vary_per_flight(dev)


def test_the_randomised_training_suite_draws_each_flights_conditions_and_keeps_its_faults() -> None:
    plain, drawn = training_suite(200, 40), training_suite(200, 40, randomise=1.0)
    assert [(s.scenario.seed, s.sensor, s.kind, s.size, s.onset_s, s.scenario.reference) for s in plain] == \
        [(s.scenario.seed, s.sensor, s.kind, s.size, s.onset_s, s.scenario.reference) for s in drawn]
    assert_conditions_vary_per_flight(drawn)
    assert training_suite(8, 2, randomise=1.0) == training_suite(8, 2, randomise=1.0)


def test_a_fraction_of_the_training_suite_is_randomised_and_the_rest_is_the_plain_suite() -> None:
    plain, half = training_suite(200, 40), training_suite(200, 40, randomise=0.5)
    same = [a == b for a, b in zip(plain, half, strict=True)]
    assert 0.4 < 1 - np.mean(same) < 0.6
    assert_conditions_vary_per_flight([b for b, kept in zip(half, same, strict=True) if not kept])
    assert {s.scenario.airframe for s, kept in zip(half, same, strict=True) if kept} == {plain[0].scenario.airframe}


def test_the_unrandomised_training_suite_is_the_one_before_domain_randomisation() -> None:
    """Fingerprints taken from the code before issue 12: the old models stay reproducible."""
    assert fingerprint(training_suite(8, 2)) == "2a9cdb05c1fbf529"
    assert fingerprint(heldout_suite(per_cell=1, free_hours=0.5)) == "0de0673117237795"


class _Stop(QuadfdiError):
    pass


@pytest.mark.parametrize(("args", "randomise"), [([], None), (["--randomise", "0"], 0.0),
                                                (["--randomise", "0.25"], 0.25)])
def test_train_passes_its_randomised_fraction_on(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, args: list[str],
                                                 randomise: float | None) -> None:
    """No --randomise: the training's default fraction (the committed default model's)."""
    def fake_train(**kwargs: object) -> None:
        raise _Stop(f"randomise={kwargs['randomise']}")

    monkeypatch.setattr(training, "train", fake_train)
    result = CliRunner().invoke(main, ["train", "--out", str(tmp_path / "m"), *args])
    assert result.exit_code == 2 and f"randomise={randomise}" in result.stderr, result.output


def test_the_help_names_the_default_fraction() -> None:
    text = " ".join(CliRunner().invoke(main, ["train", "--help"]).output.split())
    assert training.RANDOMISE == 0.0 and "0 (the default): the training flights of the models before issue 12" in text


def test_a_randomised_fraction_outside_0_1_is_refused(tmp_path: Path) -> None:
    result = CliRunner().invoke(main, ["train", "--out", str(tmp_path / "m"), "--randomise", "1.5"])
    assert result.exit_code == 2 and "--randomise" in result.stderr and not (tmp_path / "m").exists()
