"""`quadfdi train`: identify the HW model, generate seeded training flights, train the classifier.

1. Identify the Hammerstein-Wiener model on calm fault-free flights (the paper's 600 s flight and
   two `random` ones), by simulation error.
2. Fly the training suite (models.dataset: every sensor fault kind, sizes 0.05-0.2 of both signs,
   random onsets, the example's noise and wind scaled; for a fraction `randomise` of the flights
   the noise per channel, IMU noise, wind, airframe, gyro and accelerometer model and delays are
   drawn at random by sim.domain instead; 0: as the models before issue 12 were trained) and
   compute every tick's features with the same kernels the live pipeline runs.
3. Split 70/15/15 by FLIGHT (never by row), scale features by their fault-free mean and std on the
   training split, and train the MLP with full-batch L-BFGS (the paper's scaled conjugate gradient
   is not in torch; L-BFGS is the closest full-batch quasi-Newton method), keeping the weights that
   do best on the validation split.
"""

from __future__ import annotations

import hashlib
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from quadfdi.core.names import CLASSES
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import QUICK_REFERENCES, Scenario

from .bundle import Bundle
from .classifier import MLP
from .dataset import FlightSpec, labels, training_suite
from .flight import Flight
from .flight_gate import DEFAULT_FLIGHT_GATE
from .hammerstein_wiener import HammersteinWiener, fit_percent
from .imu_lag import check_lags, lag_tolerant_features
from .pool import flight_pool
from .residuals import ACCEL_HORIZONS, BASE_FEATURES, FEATURES, ModelArrays

#: Classifier inputs of the product's default model and of the paper's baseline.
DEFAULT_FEATURES = BASE_FEATURES
_DEFAULT = [FEATURES.index(f) for f in DEFAULT_FEATURES]
BASELINE_FEATURES = FEATURES[:4]
_ACCEL = [FEATURES.index(h.name("accel", "z")) for h in ACCEL_HORIZONS]
_SCAN = FEATURES.index("stepscan_z")
#: |stepscan_z| below this is within its fault-free spread (about its 99th percentile).
SCAN_QUIET_T = 4.0
Progress = Callable[[str], None]
#: The fraction of training flights whose conditions sim.domain draws (the rest: the example's, scaled) by
#: default: 0, as the committed default model is trained; with the 37 features, randomised training
#: (0.5 or 1) lost small faults on `heldout-fresh` (docs/RESULTS.md, section 3), so it is an option.
RANDOMISE = 0.0
#: The classifier trains on every 3rd tick: neighbouring ticks share most of their history windows,
#: so this keeps the information at a third of the L-BFGS cost.
TICK_STRIDE = 3
#: Lower bound of the scale of each residual kind (m or rad): below it the simulator's healthy
#: spread is smaller than what hard manoeuvres and unmodelled effects leave, and a classifier
#: tuned to the tiny spread cries wolf in flights harder than its training.
SCALE_FLOOR = {"gyro": 0.004, "accel": 0.008, "hw": 0.01, "stuck": 0.1}


@dataclass
class TrainReport:
    """What a training run measured (also written into the manifest)."""

    bundle: Bundle
    seconds: float
    accuracy: dict[str, float]
    flights: dict[str, int]


def identification_flights(seed: int) -> list[Flight]:
    """Calm, noise-free, fault-free flights the HW model is identified on."""
    scenarios = [Scenario.from_dict({"duration_s": 600, "rate_hz": 10, "seed": seed,
                                     "reference": QUICK_REFERENCES["paper"]})]
    for i in range(2):
        scenarios.append(Scenario.from_dict({"duration_s": 300, "rate_hz": 10, "seed": seed + 1 + i, "reference": {
            "kind": "random", "amplitude": [1.0, 0.45, 0.45, 1.0], "bandwidth_hz": [0.1, 0.15, 0.15, 0.1],
            "offset": [2.0, 0, 0, 0]}}))
    return [Flight.from_log(simulate(s)) for s in scenarios]


def _flight_rows(job: tuple[ModelArrays, FlightSpec, tuple[float, ...]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    model, spec, lags = job
    log = simulate(spec.scenario)
    flight = Flight.from_log(log)
    feats = lag_tolerant_features(model, flight, lags)
    y, w = labels(spec, flight, log.y_true)
    if spec.sensor == "z":  # an altitude fault is not taught where no accelerometer residual sees it
        w[np.all(feats[:, _ACCEL] == 0.0, axis=1) & (np.abs(feats[:, _SCAN]) < SCAN_QUIET_T)] = 0.0
    return training_rows(feats, y, w, _DEFAULT)


def training_rows(feats: np.ndarray, y: np.ndarray, w: np.ndarray, columns: list[int] | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(features, labels, weights) of every TICK_STRIDE-th tick whose features (those of `columns`; all by
    default) are all defined."""
    ok = np.all(np.isfinite(feats if columns is None else feats[:, columns]), axis=1)
    keep = np.flatnonzero(ok)[::TICK_STRIDE]
    return feats[keep].astype(np.float32), y[keep], w[keep]


def featurise(model: ModelArrays, specs: list[FlightSpec], progress: Progress | None = None, workers: int = 0,
              imu_lags: tuple[float, ...] = (0.0,)) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Fly every spec and return its (features, labels, weights; the kinematic ones at the best of `imu_lags`,
    models.imu_lag); parallel over `workers` processes."""
    out = []
    jobs = [(model, s, imu_lags) for s in specs]
    with flight_pool(workers) as pool:
        for i, rows in enumerate(pool.imap(_flight_rows, jobs, chunksize=4)):
            out.append(rows)
            if progress and ((i + 1) % 50 == 0 or i + 1 == len(jobs)):
                progress(f"flown {i + 1}/{len(jobs)} training flights")
    return out


def train(*, seed: int = 7, n_fault: int = 960, n_free: int = 240, baseline: bool = False, hidden: int = 32,
          progress: Progress | None = None, workers: int = 0, hw: HammersteinWiener | None = None,
          randomise: float | None = None, imu_lags: tuple[float, ...] = (0.0,)) -> TrainReport:
    """The whole training run; deterministic for a seed. With `hw` (from `quadfdi identify`) the
    classifier is trained on that Hammerstein-Wiener model instead of one identified here;
    `randomise`: the fraction of training flights flown under randomised conditions (models.dataset.training_suite;
    None: RANDOMISE); `imu_lags`: the IMU lags (ticks) the kinematic residuals are taken at the best of
    (models.imu_lag; (0,): none)."""
    randomise = RANDOMISE if randomise is None else randomise
    say = progress or (lambda _msg: None)
    start = time.perf_counter()
    ident = identification_flights(seed)
    hw_source = "given" if hw is not None else "identified on calm simulated flights"
    if hw is None:
        say("identifying the Hammerstein-Wiener model on calm fault-free flights")
        hw = HammersteinWiener().fit(ident)
    else:
        say("using the given Hammerstein-Wiener model")
    fits = {name: round(float(v), 2) for name, v in
            zip(("z", "roll", "pitch", "yaw"), fit_percent(ident[0].y, hw.predict(ident[0])), strict=True)}
    specs = training_specs(seed, n_fault, n_free, randomise)
    imu_lags = check_lags(imu_lags)
    rows = featurise(ModelArrays.of(hw), specs, say, workers, imu_lags)
    report = fit_classifier(hw, rows, seed=seed, baseline=baseline, hidden=hidden, progress=say)
    report.seconds = time.perf_counter() - start
    report.bundle.info.update(hw_model=hw_source, identification_fit_percent=fits,
                              train_seconds=round(report.seconds, 1),
                              flights={"fault": n_fault, "fault_free": n_free, **report.flights},
                              randomised_fraction=randomise)
    if imu_lags != (0.0,):
        report.bundle.info["imu_lags"] = list(imu_lags)
    if not baseline:  # (the paper's classifier takes the HW residuals alone: there is nothing kinematic to gate)
        report.bundle.info["flight_gate"] = DEFAULT_FLIGHT_GATE.to_dict()
    return report


def training_specs(seed: int, n_fault: int, n_free: int, randomise: float) -> list[FlightSpec]:
    """The training flights of `train` for a seed: the `n_fault` fault flights, then the `n_free` fault-free ones."""
    return training_suite(n_fault, n_free, seed=seed * 1000 + 1_000_000, randomise=randomise)


def fit_classifier(hw: HammersteinWiener, rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]], *, seed: int,
                   baseline: bool = False, hidden: int = 16, progress: Progress | None = None,
                   split: dict[str, np.ndarray] | None = None, floor: dict[str, float] | None = None,
                   features: tuple[str, ...] | None = None, patience: int | None = None,
                   weight_decay: float = 1e-4) -> TrainReport:
    """Split the flights' rows (by default 70/15/15 by flight; `split`: the row sets of "train", "validation"
    and any other named part), scale (each feature by its healthy spread on the training part, at least
    its kind's `floor`, by default SCALE_FLOOR), train the MLP on `features` (by default DEFAULT_FEATURES) and
    measure tick accuracy; `patience`: stop after that many iterations without a better validation loss;
    `weight_decay`: the L2 penalty on the MLP's weights."""
    say = progress or (lambda _msg: None)
    start = time.perf_counter()
    if split is None:
        order = np.random.default_rng(seed).permutation(len(rows))
        n_train, n_val = round(0.7 * len(rows)), round(0.15 * len(rows))
        split = {"train": order[:n_train], "validation": order[n_train:n_train + n_val],
                 "test": order[n_train + n_val:]}
    n_train = len(split["train"])
    floor = SCALE_FLOOR if floor is None else floor

    def stack(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (np.concatenate([rows[i][0] for i in idx]).astype(float), np.concatenate([rows[i][1] for i in idx]),
                np.concatenate([rows[i][2] for i in idx]))

    feats = features or (BASELINE_FEATURES if baseline else DEFAULT_FEATURES)
    index = np.array([FEATURES.index(f) for f in feats])
    x_tr, y_tr, w_tr = stack(split["train"])
    healthy = x_tr[y_tr == 0][:, index]
    floors = np.array([next((v for k, v in floor.items() if f.startswith(k)), 1e-6) for f in feats])
    mean, std = healthy.mean(axis=0), np.maximum(healthy.std(axis=0), floors)
    n_hidden = 10 if baseline else hidden
    bundle = Bundle(hw, MLP(len(feats), n_hidden, feature_names=feats), feats, mean, std)
    x_va, y_va, w_va = stack(split["validation"])
    keep_tr, keep_va = w_tr > 0, w_va > 0
    say(f"training the {len(feats)}-{n_hidden}-5 classifier on {int(keep_tr.sum())} ticks of {n_train} flights "
        "(L-BFGS)")

    def report(it: int, loss: float, val: float | None) -> None:
        if it % 25 == 0:
            say(f"  iteration {it}: loss {loss:.4f}" + (f", validation {val:.4f}" if val is not None else ""))

    bundle.mlp.fit(bundle.scale(x_tr)[keep_tr], y_tr[keep_tr], X_val=bundle.scale(x_va)[keep_va],
                   y_val=y_va[keep_va], seed=seed, optimizer="lbfgs", epochs=300, progress=report, patience=patience,
                   weight_decay=weight_decay)
    accuracy = {}
    for name, idx in split.items():
        x, y, w = stack(idx)
        keep = w > 0
        accuracy[name] = round(bundle.mlp.accuracy(bundle.scale(x)[keep], y[keep]), 4)
    bundle.info = {
        "kind": "baseline (paper 4-10-5 on HW residuals)" if baseline else "default",
        "training_seed": seed, "data_hash": data_hash(rows), "tick_accuracy_by_flight_split": accuracy,
        "classes": list(CLASSES), "versions": {"python": platform.python_version(), "numpy": np.__version__}}
    return TrainReport(bundle, time.perf_counter() - start, accuracy, {k: int(v.size) for k, v in split.items()})


def data_hash(rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> str:
    """SHA-256 of the training rows' features and labels (the manifest's "data_hash": same flights, same hash)."""
    digest = hashlib.sha256()
    for x, y, _ in rows:
        digest.update(x.tobytes())
        digest.update(y.tobytes())
    return digest.hexdigest()


def train_paper(seed: int = 7, progress: Progress | None = None) -> dict:
    """The paper's own protocol, for the side-by-side table: HW model identified on the paper
    flight, 5 runs of 100 s at 10 Hz (fault-free, then +0.1 abrupt on z, roll, pitch, yaw for the
    whole run) = 5005 rows of free-run residuals y - y_hat, a RANDOM ROW split 70/15/15 and the
    4-10-5 tanh MLP. Rows of the same runs land on both sides of the split: this is why the paper
    reports 100 %, and why our honest evaluation splits by flight instead."""
    say = progress or (lambda _msg: None)
    start = time.perf_counter()
    say("identifying the HW model on the paper's flight")
    paper = Flight.from_log(simulate(Scenario.from_dict({"duration_s": 600, "rate_hz": 10, "seed": seed,
                                                         "reference": QUICK_REFERENCES["paper"]})))
    hw = HammersteinWiener().fit([paper.slice(0, paper.n // 2)])
    xs, ys = [], []
    for c, sensor in enumerate((None, "z", "roll", "pitch", "yaw")):
        faults = [] if sensor is None else [{"sensor": sensor, "kind": "abrupt", "onset_s": 0.0, "magnitude": 0.1}]
        run = Flight.from_log(simulate(Scenario.from_dict({"duration_s": 100.1, "rate_hz": 10, "seed": seed,
                                                           "reference": QUICK_REFERENCES["paper"], "faults": faults})))
        xs.append(run.y - hw.predict(run))
        ys.append(np.full(run.n, c))
    x, y = np.concatenate(xs), np.concatenate(ys)
    order = np.random.default_rng(seed).permutation(y.size)
    n_tr, n_va = round(0.7 * y.size), round(0.15 * y.size)
    tr, va, te = order[:n_tr], order[n_tr:n_tr + n_va], order[n_tr + n_va:]
    mean, std = x[tr].mean(axis=0), x[tr].std(axis=0)
    x = (x - mean) / std
    say(f"training the paper's 4-10-5 MLP on {tr.size} of {y.size} rows (random row split)")
    mlp = MLP(4, 10).fit(x[tr], y[tr], X_val=x[va], y_val=y[va], seed=seed, optimizer="lbfgs", epochs=300)
    return {"rows": int(y.size), "accuracy": {"train": round(mlp.accuracy(x[tr], y[tr]), 4),
                                              "validation": round(mlp.accuracy(x[va], y[va]), 4),
                                              "test": round(mlp.accuracy(x[te], y[te]), 4)},
            "split": "random rows of the same 5 runs (the paper's protocol)",
            "seconds": round(time.perf_counter() - start, 1)}
