"""How far the altitude step scan (`stepscan_z`) separates faults from fault-free flight.

Prints, per group of flights, the largest |t| of the scan: over each fault-free flight, and over
the 6 s after each fault's onset; and how many flights it is blind in (0: too many impulsive
intervals) for more than half their ticks. Groups: the fault-free flights of `heldout` (no IMU noise) and
of the training suite (half of them with IMU noise), and `heldout`'s abrupt faults by sensor and
size (an angle fault reaches the scan through the accelerometer's vertical).

    python bench/step_scan.py [--model DIR]
"""

from __future__ import annotations

import argparse
from multiprocessing import Pool

import numpy as np

from quadfdi.models.bundle import Bundle
from quadfdi.models.dataset import FlightSpec, training_suite
from quadfdi.models.evaluate import suite_specs
from quadfdi.models.flight import Flight
from quadfdi.models.residuals import FEATURES, ModelArrays, flight_features
from quadfdi.sim.run import simulate

SCAN = FEATURES.index("stepscan_z")
_model: ModelArrays | None = None


def _peak(spec: FlightSpec) -> tuple[float, bool]:
    """Largest |stepscan_z| over a fault-free flight, or over the 6 s after a fault's onset, and
    whether the scan is blind on more than half the flight's ticks."""
    flight = Flight.from_log(simulate(spec.scenario))
    scan = np.abs(flight_features(_model, flight)[:, SCAN])
    defined = scan[np.isfinite(scan)]
    blind = bool(np.mean(defined == 0.0) > 0.5)
    if spec.sensor is not None:
        k = int(np.searchsorted(flight.t, spec.onset_s))
        scan = scan[k:k + 60]
    return float(np.nanmax(scan)), blind


def _init(model_dir: str | None) -> None:
    global _model
    _model = ModelArrays.of(Bundle.load(model_dir).hw)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model")
    args = ap.parse_args()
    held = suite_specs("heldout")
    groups: dict[str, list[FlightSpec]] = {
        "heldout fault-free (10 h)": [s for s in held if s.sensor is None],
        "training fault-free (6 h)": [s for s in training_suite(960, 240, seed=7 * 1000 + 1_000_000)
                                      if s.sensor is None],
    }
    for sensor in ("z", "roll", "pitch", "yaw"):
        for size in (0.05, 0.1, 0.2):
            groups[f"heldout {sensor} abrupt {size:g}"] = [s for s in held if s.sensor == sensor
                                                           and abs(s.size) == size]
    print(f"{'flights':34s} {'n':>4s} {'min':>6s} {'median':>7s} {'max':>6s} {'blind':>6s}"
          "   (largest |t| per flight; flights blind over half the time)")
    with Pool(2, initializer=_init, initargs=(args.model,)) as pool:
        for name, specs in groups.items():
            rows = pool.map(_peak, specs, chunksize=4)
            peaks = np.array([peak for peak, _ in rows])
            blind = sum(b for _, b in rows)
            print(f"{name:34s} {peaks.size:4d} {peaks.min():6.1f} {np.median(peaks):7.1f} {peaks.max():6.1f} "
                  f"{blind:6d}", flush=True)


if __name__ == "__main__":
    main()
