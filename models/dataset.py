"""Seeded flight suites for training and for the held-out evaluation, and per-tick labels.

Training and evaluation never share a reference family or a seed:

    training : `paper`, `random` and `hover` references, seeds from TRAIN_SEED
    held-out : `sines` and `steps` references with randomised shapes, seeds from HELDOUT_SEED
    shifted  : the held-out families under randomised conditions, seeds from SHIFT_SEED

Every flight draws its own noise and wind (the simulator issue's example levels, scaled), fault
sensor, kind, sign, size and onset from its seed, so a suite is reproducible from its name alone.
A randomised flight (`randomised`; the training suite's `randomise` fraction, `heldout-shift`'s every
flight) has its conditions redrawn by `sim.domain.randomised_scenario` (noise per channel, IMU
noise, wind, airframe, gyro and accelerometer model, delays) from a stream of its own seed, so a
detector learns, or is scored on, vehicles other than the one example.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from quadfdi.core.names import CLASSES, SENSORS
from quadfdi.sim.domain import randomised_scenario
from quadfdi.sim.faults import FaultKind
from quadfdi.sim.scenario import QUICK_REFERENCES, Scenario

from .flight import Flight

TRAIN_SEED = 1_000_000
HELDOUT_SEED = 2_000_000
LONG_SEED = 3_000_000
#: Seeds of `heldout-shift`, fixed before any result on it was seen and never used for a choice.
SHIFT_SEED = 4_000_000
#: The long suite: flights of this length (s) at each of these telemetry rates (Hz).
LONG_DURATION_S, LONG_RATES = 1800.0, (10, 20, 50)
#: The simulator issue's example: noise (m, rad) and wind (N, N m, s).
EXAMPLE_NOISE = {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003}
EXAMPLE_WIND = {"force_std_n": 0.2, "torque_std_nm": 0.002, "corr_time_s": 2.0}
SIZES = (0.05, 0.1, 0.15, 0.2)
#: Sensor fault kinds and their magnitude per unit of "size" (drift: per second over ~10 s).
KIND_SCALE = {FaultKind.ABRUPT: 1.0, FaultKind.DRIFT: 0.1, FaultKind.STUCK: 1.0, FaultKind.NOISE: 0.5,
              FaultKind.SCALE: 1.0, FaultKind.INTERMITTENT: 1.0}
#: Ticks right after an onset whose features have not responded yet are left out of training.
SETTLE_S = 0.3
#: A drift, stuck or scale fault is taught once it has made this much error (m or rad).
VISIBLE = 0.03
#: An offset step is only visible while it is inside the residuals' windows (<= 7 s); later ticks of
#: an abrupt or intermittent fault look healthy and would teach the classifier to guess.
STEP_VISIBLE_S = 6.0


class Family(StrEnum):
    """Which reference a generated flight tracks."""

    PAPER = "paper"
    RANDOM = "random"
    HOVER = "hover"
    SINES = "sines"
    STEPS = "steps"


TRAIN_FAMILIES = (Family.PAPER, Family.RANDOM, Family.HOVER)
HELDOUT_FAMILIES = (Family.SINES, Family.STEPS)


@dataclass(frozen=True)
class FlightSpec:
    """One generated flight: its scenario and the fault it carries (sensor None: fault-free)."""

    scenario: Scenario
    sensor: str | None
    kind: FaultKind | None
    size: float
    onset_s: float


def reference(family: Family, rng: np.random.Generator, duration: float) -> dict:
    """A randomised reference of the family (paper and hover are fixed shapes)."""
    if family is Family.PAPER:
        return QUICK_REFERENCES["paper"]
    if family is Family.HOVER:
        return {"kind": "hover", "offset": [float(rng.uniform(1, 3)), 0.0, 0.0, float(rng.uniform(-1, 1))]}
    if family is Family.RANDOM:
        return {"kind": "random", "amplitude": [float(rng.uniform(0.3, 2.0)), *rng.uniform(0.1, 0.5, 2).tolist(),
                                                float(rng.uniform(0.2, 1.5))],
                # a third smooth, a third brisk, a third aggressive (hard manoeuvres: fast rate changes)
                "bandwidth_hz": (rng.uniform(0.03, 0.12, 4) * float(rng.choice([1.0, 4.0, 10.0]))).tolist(),
                "offset": [2.0, 0.0, 0.0, 0.0]}
    if family is Family.SINES:
        return {"kind": "sines",
                "amplitude": [float(rng.uniform(0.3, 1.0)), *rng.uniform(0.1, 0.5, 2).tolist(),
                              float(rng.uniform(0.2, 0.8))],
                "period_s": rng.uniform(20, 60, 4).tolist(), "phase": rng.uniform(0, 2 * np.pi, 4).tolist(),
                "offset": [2.0, 0.0, 0.0, 0.0]}
    times = np.concatenate([[0.0], np.cumsum(rng.uniform(5, 15, 64))])
    times = times[times < duration]
    rows = [[float(t), float(rng.uniform(1, 3)), float(rng.uniform(-0.3, 0.3)), float(rng.uniform(-0.3, 0.3)),
             float(rng.uniform(-1, 1))] for t in times]
    rows[0][1:] = [2.0, 0.0, 0.0, 0.0]
    return {"kind": "steps", "steps": rows}


def make_flight(seed: int, family: Family, duration: float, sensor: str | None, kind: FaultKind | None,
                size: float, *, noise_scale: float = 1.0, wind_scale: float = 1.0, imu_noise: bool = False,
                onset: float | None = None, rate_hz: float = 10.0) -> FlightSpec:
    """A flight of the family with at most one sensor fault of signed `size` at a random onset."""
    rng = np.random.default_rng(seed)
    onset = float(rng.uniform(0.2 * duration, 0.8 * duration)) if onset is None else onset
    data: dict = {"duration_s": duration, "rate_hz": rate_hz, "seed": seed,
                  "reference": reference(family, rng, duration),
                  "noise_std": {k: v * noise_scale for k, v in EXAMPLE_NOISE.items()},
                  "wind": {**EXAMPLE_WIND, "force_std_n": EXAMPLE_WIND["force_std_n"] * wind_scale,
                           "torque_std_nm": EXAMPLE_WIND["torque_std_nm"] * wind_scale}}
    if imu_noise:
        # interval means of a MEMS IMU at 10 Hz: ~200 ug/sqrt(Hz) and ~0.005 deg/s/sqrt(Hz) give
        # about 0.005 m/s^2 and 0.0005 rad/s; up to twice that
        data["noise_std"].update(gyro=float(rng.uniform(0, 0.001)), accel=float(rng.uniform(0, 0.01)))
    if sensor is not None and kind is not None:
        magnitude = size * KIND_SCALE[kind]
        if kind in (FaultKind.NOISE,):
            magnitude = abs(magnitude)
        fault = {"sensor": sensor, "kind": kind.value, "onset_s": onset, "magnitude": magnitude}
        if kind is FaultKind.INTERMITTENT:
            fault["period_s"] = float(rng.uniform(2, 8))
        data["faults"] = [fault]
    return FlightSpec(Scenario.from_dict(data, source=f"generated flight {seed}"), sensor, kind, size, onset)


def randomised(spec: FlightSpec) -> FlightSpec:
    """The flight with its conditions redrawn by `randomised_scenario` around the example's, from a
    stream of the flight's own seed (apart from the one its reference and fault were drawn from)."""
    rng = np.random.default_rng([spec.scenario.seed, 1])
    return FlightSpec(randomised_scenario(rng, spec.scenario), spec.sensor, spec.kind, spec.size, spec.onset_s)


def training_suite(n_fault: int, n_free: int, duration: float = 90.0, seed: int = TRAIN_SEED,
                   randomise: float = 0.0) -> list[FlightSpec]:
    """Training flights: every sensor fault kind, both signs, sizes 0.05-0.2, varied noise and wind;
    a fraction `randomise` of them (each flight by a draw of its own seed) has its conditions drawn by
    `randomised` instead (the same seeds, references and fault sensors, kinds, sizes and onsets)."""
    rng = np.random.default_rng(seed)
    kinds = list(KIND_SCALE)
    specs = []
    for i in range(n_fault + n_free):
        family = TRAIN_FAMILIES[int(rng.integers(len(TRAIN_FAMILIES)))]
        faulty = i < n_fault
        sensor = SENSORS[i % 4] if faulty else None
        kind = kinds[(i // 4) % len(kinds)] if faulty else None
        # sizes 0.05-0.2, denser at the small end where the classes are hardest to tell apart
        size = float((0.05 + 0.15 * rng.random() ** 2) * rng.choice([-1, 1]))
        # drawn either way, so that both suites share their references, fault sensors, kinds, sizes and onsets
        noise_scale, wind_scale = float(rng.uniform(0.5, 1.5)), float(rng.uniform(0.0, 1.5))
        imu_noise = bool(rng.random() < 0.5)
        if randomise and np.random.default_rng([seed + 1 + i, 2]).random() < randomise:
            specs.append(randomised(make_flight(seed + 1 + i, family, duration, sensor, kind, size)))
        else:
            specs.append(make_flight(seed + 1 + i, family, duration, sensor, kind, size, noise_scale=noise_scale,
                                     wind_scale=wind_scale, imu_noise=imu_noise))
    return specs


def heldout_suite(kinds: tuple[FaultKind, ...] = (FaultKind.ABRUPT,), per_cell: int = 7, free_hours: float = 10.0,
                  duration: float = 60.0, free_duration: float = 600.0, seed: int = HELDOUT_SEED,
                  imu_noise: bool = False, randomise: bool = False) -> list[FlightSpec]:
    """Held-out flights: for each kind, sensor, size and sign `per_cell` fault flights (7 gives
    4 x 4 x 2 x 7 = 224 per kind), then `free_hours` of fault-free flight; the example's noise and
    wind, with `imu_noise` a random gyro and accelerometer noise as in the old training suite, and
    with `randomise` each flight's conditions drawn by `randomised`."""
    specs = []
    n = 0
    for kind in kinds:
        for sensor in SENSORS:
            for size in SIZES:
                for sign in (1, -1):
                    for _ in range(per_cell):
                        n += 1
                        family = HELDOUT_FAMILIES[n % 2]
                        specs.append(make_flight(seed + n, family, duration, sensor, kind, sign * size,
                                                 imu_noise=imu_noise))
    for i in range(round(free_hours * 3600 / free_duration)):
        specs.append(make_flight(seed + 100_000 + i, HELDOUT_FAMILIES[i % 2], free_duration, None, None, 0.0,
                                 imu_noise=imu_noise))
    return [randomised(s) for s in specs] if randomise else specs


def long_suite(seed: int = LONG_SEED, duration: float = LONG_DURATION_S,
               rates: tuple[float, ...] = LONG_RATES) -> list[FlightSpec]:
    """Long flights whose offset faults stay to the end: at each rate, an abrupt fault on every
    sensor with both signs (sizes cycling through SIZES) at an onset in the first half, then two
    fault-free flights; held-out families, the example's noise and wind. A latched fault must stay
    latched for the whole flight, and nothing else may be declared."""
    specs = []
    n = 0
    for rate in rates:
        for sensor in SENSORS:
            for sign in (1, -1):
                n += 1
                rng = np.random.default_rng([seed, n])  # the onset's own stream, apart from the flight's
                specs.append(make_flight(seed + n, HELDOUT_FAMILIES[n % 2], duration, sensor, FaultKind.ABRUPT,
                                         sign * SIZES[n % len(SIZES)], rate_hz=rate,
                                         onset=float(rng.uniform(0.05, 0.5) * duration)))
        for i in range(2):
            n += 1
            specs.append(make_flight(seed + n, HELDOUT_FAMILIES[i], duration, None, None, 0.0, rate_hz=rate))
    return specs


def labels(spec: FlightSpec, flight: Flight, y_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per tick the true class index (CLASSES) and a training weight: 0 where the fault is in force
    but not yet (or not now) visible, so the classifier is not taught to guess. Visible means: past
    SETTLE_S after onset; for drift, stuck and scale an offset of at least VISIBLE from the truth
    `y_true` (N, 4); for abrupt and intermittent within STEP_VISIBLE_S of a step."""
    y = np.zeros(flight.n, np.int64)
    w = np.ones(flight.n)
    if spec.sensor is None or spec.kind is None:
        return y, w
    j = CLASSES.index(spec.sensor) - 1
    since = flight.t - spec.onset_s
    on = since >= 0
    y[on] = j + 1
    fault = spec.scenario.faults[0]
    truth = y_true[:, j]
    if spec.kind is FaultKind.DRIFT:
        effect = np.abs(fault.magnitude * since)
    elif spec.kind is FaultKind.STUCK:
        at_onset = truth[np.searchsorted(flight.t, spec.onset_s)] if on.any() else 0.0
        effect = np.abs(truth - at_onset)
    elif spec.kind is FaultKind.SCALE:
        effect = np.abs(fault.magnitude * truth)
    elif spec.kind is FaultKind.INTERMITTENT:  # a step at every half period
        effect = np.where(np.mod(since, 0.5 * fault.period_s) < STEP_VISIBLE_S, np.inf, 0.0)
    elif spec.kind is FaultKind.ABRUPT:
        effect = np.where(since < STEP_VISIBLE_S, np.inf, 0.0)
    else:
        effect = np.full(flight.n, np.inf)
    w[on & ((since < SETTLE_S) | (effect < VISIBLE))] = 0.0
    return y, w
