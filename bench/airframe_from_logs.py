"""A second airframe known only from its healthy flights: `train --from-logs` on them, then a held-out suite
flown on that airframe (issue 12: 2.5 kg, arm 0.35 m, inertia x3; sim/domain.py HEAVY_AIRFRAME).

The healthy "logs" are simulated flights of that airframe (the example's noise and wind, the training
families' references), taken as the telemetry carries them (Flight.from_log: float32), which is what
reading their tlogs gives; the classifier never sees a simulated fault. The held-out suite has seeds of its
own: abrupt faults of every sensor, size (0.05-0.2) and sign, and fault-free flights for the false alarms.
Prints the suite's table (isolation by size, delay, false alarms per hour), once per `--suite-seed` (the
same model on other draws of the suite: choose on one, report on another).

    python bench/airframe_from_logs.py [--logs 8] [--per-cell 2] [--free-hours 2] [--suite-seed N ...] [--save DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from quadfdi.core.profile import VehicleProfile
from quadfdi.models.dataset import TRAIN_FAMILIES, heldout_suite, make_flight
from quadfdi.models.detector import resolve
from quadfdi.models.evaluate import EvaluationReport, run_flight
from quadfdi.models.flight import Flight
from quadfdi.models.log_training import train_from_logs
from quadfdi.sim.domain import HEAVY_AIRFRAME
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import Scenario

HEALTHY_SEED, SUITE_SEED = 5_100_000, 5_200_000
LOG_S = 270.0


def _on_airframe(scenario: Scenario) -> Scenario:
    return Scenario.from_dict({**scenario.to_dict(), "airframe": HEAVY_AIRFRAME}, source="heavy airframe flight")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=8, help="healthy flights of LOG_S s to train on")
    parser.add_argument("--per-cell", type=int, default=2)
    parser.add_argument("--free-hours", type=float, default=2.0)
    parser.add_argument("--suite-seed", type=int, action="append",
                        help=f"the held-out suite's seed, repeatable (default {SUITE_SEED})")
    parser.add_argument("--save", type=Path, help="keep the trained model in this directory (replay, evaluate)")
    args = parser.parse_args()
    start = time.perf_counter()
    logs = []
    for i in range(args.logs):
        spec = make_flight(HEALTHY_SEED + i, TRAIN_FAMILIES[i % len(TRAIN_FAMILIES)], LOG_S, None, None, 0.0)
        logs.append((f"healthy{i}", [Flight.from_log(simulate(_on_airframe(spec.scenario)))]))
    report = train_from_logs(logs, VehicleProfile(), progress=print)
    trained = time.perf_counter() - start
    print(f"trained on {args.logs} x {LOG_S:g} s of healthy flight in {trained:.0f} s; "
          f"tick accuracy {report.train.accuracy}")
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.save or Path(tmp) / "model"
        report.train.bundle.save(folder)
        detector = resolve(str(folder))
        for seed in args.suite_seed or [SUITE_SEED]:
            begun = time.perf_counter()
            suite = [replace(s, scenario=_on_airframe(s.scenario)) for s in
                     heldout_suite(per_cell=args.per_cell, free_hours=args.free_hours, seed=seed)]
            results = [run_flight(detector, s) for s in suite]
            print(f"\nsuite seed {seed}:")
            print(EvaluationReport(results, time.perf_counter() - begun).table())


if __name__ == "__main__":
    main()
