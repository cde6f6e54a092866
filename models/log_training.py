"""`quadfdi train --from-logs`: a detector for the vehicle in the logs, from its healthy flights alone.

1. Identify the Hammerstein-Wiener model on the logs (models.identify.identify_logs: 10 Hz, the ticks
   under thrust, split by whole logs).
2. Calibrate to the vehicle: its healthy spread per output (`Calibration`, from the estimation logs'
   kinematic residuals) sizes the injected faults, and the classifier's inputs are scaled by each
   feature's healthy spread on those logs, so a noisier channel is not a faulty one. The model records
   the healthy spread the live one is watched against, and per output the evidence gate (the 99.9th
   percentile of its largest scaled residual on the validation logs' healthy ticks): a class counts as
   evidence only where its output stands out of that (models.calibration).
3. Augment: every modelled stretch of every log is featurised as it is (healthy) and in copies with one
   injected fault each (models.augment), the same kernels the live pipeline runs. Where the logs carry a
   compass, or a GPS altitude, on most ticks, its features are used, with the vehicle's compass or GPS lag
   fitted first (`fit_lag`); so is the IMU's lag behind the attitude (models.imu_lag.fit_imu_lag: where it is not
   0, every kinematic residual takes the rates that much late).
4. Train the MLP (models.training.fit_classifier) with the same split by whole logs as the
   identification: the validation logs' rows never train. All of its L-BFGS iterations run and the
   weights of the lowest validation loss are kept: that loss plateaus and bumps for tens of iterations
   (stopping 50 after the best stopped a slow airframe's training on such a bump, at its 27th iteration,
   with its altitude steps given p(z) 0.5; run on, its best came at the 241st, with p(z) 0.94).
   It is trained with each of WEIGHT_DECAYS (the L2 penalty on its weights) and the one of the lowest
   validation loss is kept: every augmented copy of a log shares its healthy background, and a few logs
   are learnt by heart with the simulator's 1e-4 (ArduPilot SITL: the validation loss rose from 0.486 at
   the 25th iteration to 0.81 at the 300th; with 1e-3 it stays at 0.465-0.49), while 1e-3 blurs the small
   altitude steps of a slow airframe (its z faults at 0.1 m isolated 38 % instead of 94 %).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from quadfdi.core.profile import VehicleProfile

from .augment import Calibration, draw, inject, labels
from .calibration import CALIBRATION_FEATURES, EVIDENCE_KINDS, evidence_gates, healthy_medians
from .errors import DataError
from .flight import Flight
from .identify import RATE_HZ, decimate, identify_logs, modelled_stretches, split_half, validation_logs
from .imu_lag import fit_imu_lag, lag_tolerant_features
from .residuals import (
    ACCEL_HORIZONS,
    ANGLES,
    COMPASS_FEATURES,
    FEATURES,
    GPS_FEATURES,
    GYRO_HORIZONS,
    ModelArrays,
    compass_offsets,
    height_offsets,
    history_needed,
)
from .thrust_gate import full_thrust
from .training import TrainReport, fit_classifier, training_rows

Progress = Callable[[str], None]
#: A vehicle's spread per output, which sizes the injected faults: the 99th percentile of |value| over its
#: healthy ticks of the calibration features (models.calibration: the 2-3 s kinematic windows).
CALIBRATION_PERCENTILE = 99.0
#: Per output, its shortest kinematic window (the 0.2 s accelerometer, the 0.5 s gyro): where an offset step
#: stands out first, so its spread sizes the injected steps (models.augment.Calibration.unit).
STEP_SPREAD_FEATURES = (ACCEL_HORIZONS[0].name("accel", "z"), *(GYRO_HORIZONS[0].name("gyro", o) for o in ANGLES))
#: The compass residual whose healthy spread sizes the injected compass faults.
COMPASS_SPREAD_FEATURE = COMPASS_FEATURES[1]
#: The L2 penalties on the classifier's weights tried (the simulator's default training uses 1e-4).
WEIGHT_DECAYS = (1e-4, 1e-3)
#: Augmented copies per minute of modelled flight (each with one fault at a random onset).
COPIES_PER_MINUTE = 20
#: The least scale of each feature kind (m, rad): what float32 telemetry resolves, not a vehicle's spread
#: (which sets the scale above it; the simulator's SCALE_FLOOR would hide a quiet vehicle's faults).
SCALE_FLOOR = {"gyro": 1e-4, "accel": 1e-3, "hw": 1e-3, "stuck": 0.1, "compass": 1e-3, "gps": 1e-2}
#: The compass (GPS) features are used where at least this share of the modelled ticks carry a reading.
READING_SHARE = 0.9
#: The compass and GPS lags tried (s): how long before its age says a reading was taken.
COMPASS_LAGS, GPS_LAGS = np.arange(0.0, 0.305, 0.01), np.arange(0.0, 0.505, 0.02)


@dataclass
class LogTrainReport:
    """What `train --from-logs` did and measured (the manifest carries it too)."""

    train: TrainReport
    calibration: Calibration
    minutes: dict[str, float] = field(default_factory=dict)  # of modelled flight per log
    split: dict[str, list[str]] = field(default_factory=dict)
    flights: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary."""
        return {"seconds": round(self.seconds, 1), "minutes_modelled": self.minutes, "split": self.split,
                "calibration_spread": self.calibration.to_dict(), "flights": self.flights,
                "tick_accuracy": self.train.accuracy}


def calibrate(features: list[np.ndarray], with_compass: bool = False) -> Calibration:
    """The vehicle's healthy spread per output from the featurised healthy stretches (and of its compass residual)."""
    stack = np.concatenate(features) if features else np.zeros((0, len(FEATURES)))

    def spread(names: tuple[str, ...]) -> tuple[float, ...]:
        out = []
        for name in names:
            x = np.abs(stack[:, FEATURES.index(name)])
            x = x[np.isfinite(x)]
            if x.size < 100:
                raise DataError("too little clean flight under thrust to calibrate to the vehicle (need 10 s)")
            out.append(float(np.percentile(x, CALIBRATION_PERCENTILE)))
        return tuple(out)
    return Calibration(spread(CALIBRATION_FEATURES), spread(STEP_SPREAD_FEATURES),
                       spread((COMPASS_SPREAD_FEATURE,))[0] if with_compass else 0.0)


def fit_lag(offsets: Callable[[Flight, float], np.ndarray], stretches: list[Flight], lags: np.ndarray,
            period: float = 0.0) -> float:
    """The lag of `lags` at which a healthy offset (compass: yaw minus heading, wrapped to +-period/2; GPS: altitude
    minus GPS altitude) changes least from tick to tick (the 99th percentile of its change): a reading compared at
    the wrong time moves with every turn or climb."""
    def spread(lag: float) -> float:
        steps = []
        for s in stretches:
            d = np.diff(offsets(s, lag))
            d = d[np.isfinite(d)]
            steps.append(np.abs((d + 0.5 * period) % period - 0.5 * period if period else d))
        x = np.concatenate(steps)
        return float(np.percentile(x, 99.0)) if x.size else np.inf
    return float(min(lags, key=spread))


def _carries(stretches: list[Flight], name: str) -> bool:
    """Whether READING_SHARE of the stretches' ticks carry a reading of `name` (compass, gps)."""
    return sum(int(np.isfinite(getattr(s, name)[:, 0]).sum()) for s in stretches) >= READING_SHARE * sum(
        s.n for s in stretches)


def train_from_logs(logs: list[tuple[str, list[Flight]]], profile: VehicleProfile, *, seed: int = 7,
                    hidden: int = 32, copies_per_minute: float = COPIES_PER_MINUTE, max_nfev: int = 60,
                    progress: Progress | None = None) -> LogTrainReport:
    """Identify, calibrate, augment and train on recorded healthy logs, each (name, its flights); deterministic
    for a seed."""
    say = progress or (lambda _msg: None)
    start = time.perf_counter()
    ident = identify_logs(logs, profile=profile, rate_hz=RATE_HZ, max_nfev=max_nfev, progress=say)
    arrays = ModelArrays.of(ident.model)
    full = full_thrust(profile)
    margin = history_needed(arrays.rate_hz, FEATURES) / arrays.rate_hz + 2.0
    parts = [[s for f in flights for s in modelled_stretches(decimate(f, RATE_HZ), full, profile.airborne_thrust)
              if s.t[-1] - s.t[0] > margin + 10.0] for _, flights in logs]
    if len(logs) == 1:
        first, second = split_half(parts[0])
        parts, names, side = [first, second], [logs[0][0] + " (first halves)", logs[0][0] + " (second halves)"], \
            [False, True]
    else:
        names, side = [name for name, _ in logs], validation_logs(len(logs))
    if not any(p for p, v in zip(parts, side, strict=True) if not v) or not any(
            p for p, v in zip(parts, side, strict=True) if v):
        raise DataError("too little flight under thrust on the training or the validation logs to train a classifier")
    estimation = [s for p, v in zip(parts, side, strict=True) if not v for s in p]
    with_compass, with_gps = _carries(estimation, "compass"), _carries(estimation, "gps")
    compass_lag = fit_lag(lambda f, x: compass_offsets(arrays, f, x), estimation, COMPASS_LAGS, 2 * np.pi) \
        if with_compass else 0.0
    gps_lag = fit_lag(lambda f, x: height_offsets(arrays, f, x), estimation, GPS_LAGS) if with_gps else 0.0
    imu_lags = (fit_imu_lag(estimation),)
    unused = (() if with_compass else COMPASS_FEATURES) + (() if with_gps else GPS_FEATURES)
    features = tuple(f for f in FEATURES if f not in unused)
    if with_compass:
        say(f"compass: on {READING_SHARE:.0%} of the ticks or more, its lag {compass_lag:.2f} s")
    if with_gps:
        say(f"GPS altitude: on {READING_SHARE:.0%} of the ticks or more, its lag {gps_lag:.2f} s")
    if imu_lags != (0.0,):
        say(f"IMU: the attitude follows its rates {imu_lags[0]:g} ticks late; the kinematic residuals take them so")

    def featurised(s: Flight) -> np.ndarray:
        return lag_tolerant_features(arrays, s, imu_lags, compass_lag, gps_lag)
    healthy = [[featurised(s) for s in p] for p in parts]
    training_healthy = [x for h, v in zip(healthy, side, strict=True) if not v for x in h]
    calibration = calibrate(training_healthy, with_compass)
    spreads = calibration.to_dict()
    say("healthy spread (99th percentile of the 2-3 s kinematic residuals): "
        + ", ".join(f"{k} {v:.3g}" for k, v in spreads["spread"].items())
        + "; of the shortest (offset steps are sized in the smaller): "
        + ", ".join(f"{k} {v:.3g}" for k, v in spreads["step"].items())
        + (f"; compass {calibration.compass:.3g}" if with_compass else ""))
    rng = np.random.default_rng(seed)
    rows, part_of = [], []
    for i, (stretches, feats) in enumerate(zip(parts, healthy, strict=True)):
        for s, x in zip(stretches, feats, strict=True):
            rows.append(training_rows(x, np.zeros(len(x), np.int64), np.ones(len(x))))
            part_of.append(i)
            n_copies = max(1, round(copies_per_minute * (s.t[-1] - s.t[0]) / 60.0))
            for _ in range(n_copies):
                fault = draw(rng, s, calibration, margin_s=margin)
                faulty = inject(s, fault, rng)
                features_of = featurised(faulty)
                rows.append(training_rows(features_of, *labels(s, faulty, fault)))
                part_of.append(i)
        say(f"{names[i]}: {sum(len(r[1]) for r, p in zip(rows, part_of, strict=True) if p == i)} rows "
            f"({'validation' if side[i] else 'training'})")
    part_of = np.array(part_of)
    val_parts = [i for i, v in enumerate(side) if v]
    held = np.isin(part_of, val_parts)
    split = {"train": np.flatnonzero(~held), "validation": np.flatnonzero(held)}
    fits = {}
    for decay in WEIGHT_DECAYS:
        say(f"weight decay {decay:g}:")
        fits[decay] = fit_classifier(ident.model, rows, seed=seed, hidden=hidden, progress=say, split=split,
                                     floor=SCALE_FLOOR, features=features, weight_decay=decay)
    losses = {d: min(v for _, _, v in r.bundle.mlp.history if v is not None) for d, r in fits.items()}
    decay = min(losses, key=losses.get)
    say("lowest validation loss by weight decay: " + ", ".join(f"{d:g} {v:.4f}" for d, v in losses.items())
        + f"; kept {decay:g}")
    report = fits[decay]
    bundle = report.bundle
    bundle.profile = profile
    held_healthy = np.concatenate([x for h, v in zip(healthy, side, strict=True) if v for x in h])
    held_healthy = held_healthy[np.all(np.isfinite(held_healthy[:, bundle.index]), axis=1)]
    gates = evidence_gates(bundle.scale(held_healthy), bundle.features)  # on flights the classifier never saw
    minutes = {name: round(sum(s.t[-1] - s.t[0] for s in p) / 60.0, 2) for name, p in zip(names, parts, strict=True)}
    out = LogTrainReport(report, calibration, minutes,
                         {"estimation": [n for n, v in zip(names, side, strict=True) if not v],
                          "validation": [n for n, v in zip(names, side, strict=True) if v]},
                         {"train": int(split["train"].size), "validation": int(split["validation"].size)},
                         time.perf_counter() - start)
    bundle.info.update(kind="from logs", identify_residual_rms=ident.residual_rms,
                       calibration_median=healthy_medians(training_healthy, arrays.rate_hz),
                       evidence_gate=list(gates), evidence_kinds=list(EVIDENCE_KINDS),
                       compass_lag_s=round(compass_lag, 3), gps_lag_s=round(gps_lag, 3),
                       **({} if imu_lags == (0.0,) else {"imu_lags": list(imu_lags)}),
                       weight_decay=decay, validation_loss={f"{d:g}": round(v, 4) for d, v in losses.items()}, **{
        k: v for k, v in out.to_dict().items() if k != "tick_accuracy"}, train_seconds=round(out.seconds, 1))
    return out
