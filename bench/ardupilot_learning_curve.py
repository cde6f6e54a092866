"""How many minutes of a vehicle's healthy flight `train --from-logs` needs: the learning curve on the
ArduPilot SITL logs (../shared/sitl-logs).

Models are trained on the first 1, 2, 4 and 8 of h01-h08 (about 5, 10, 20 and 35 minutes of 50 Hz log) and
each is scored with `evaluate --logs` on the 32 fault flights and the two healthy flights left out (h09, h10):
isolation of the z/roll/pitch/yaw faults above the noise floor (z: the barometer the profile reads, > 0.5 m;
roll/pitch > 1 deg, yaw > 3 deg of estimate error), median delay, false alarms per fault-free hour, and the
share of "other" faults called a sensor fault. Prints a table; takes about 30 minutes (two classifier fits a model).

    python bench/ardupilot_learning_curve.py [--logs ../shared/sitl-logs] [--sizes 1,2,4,8]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from quadfdi.daemon.log_evaluation import evaluate_logs
from quadfdi.daemon.sources import controlled_flights
from quadfdi.daemon.survey import survey
from quadfdi.models.log_evaluation import parse_floor
from quadfdi.models.log_training import train_from_logs

ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "sitl-logs"
FLOOR = "z=baro1_alt_err_m:0.5"


def _held_out(logs: Path, into: Path) -> Path:
    """A folder of links to the fault flights and the two healthy flights no model trains on."""
    for path in [*sorted((logs / "faults").glob("f*")), *sorted((logs / "healthy").glob("h09*")),
                 *sorted((logs / "healthy").glob("h10*"))]:
        (into / path.name).symlink_to(path.resolve())
    return into


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=Path, default=ROOT)
    parser.add_argument("--sizes", default="1,2,4,8", help="numbers of healthy logs (of h01-h08) to train on")
    args = parser.parse_args()
    healthy = sorted((args.logs / "healthy").glob("h0[1-8].tlog"))
    profile = survey(healthy[:1]).profile
    read = [(str(p), list(controlled_flights(p, profile=profile).values())) for p in healthy]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "evalset").mkdir()
        evalset = _held_out(args.logs, Path(tmp) / "evalset")
        for n in (int(x) for x in args.sizes.split(",")):
            start = time.perf_counter()
            report = train_from_logs(read[:n], profile)
            seconds = time.perf_counter() - start
            model = Path(tmp) / f"model{n}"
            report.train.bundle.save(model)
            log_minutes = sum(f.t[-1] - f.t[0] for _, flights in read[:n] for f in flights) / 60.0
            scored = evaluate_logs(evalset, model, floors=dict([parse_floor(FLOOR)])).summary
            iso, fa = scored["isolation"], scored["false_alarms"]
            rows.append((n, log_minutes, sum(report.minutes.values()), seconds, iso, fa, scored["other"]))
    print(f"{'logs':>4} {'log min':>7} {'air min':>7} {'train s':>7}  {'isolated above floor':>20}  "
          f"{'median delay s':>14}  {'FA/h healthy':>12}  {'FA/h all':>8}  {'other called':>12}")
    for n, log_min, air_min, seconds, iso, fa, other in rows:
        above = iso["above_floor"]
        median = above["delay_s"]["median"]
        print(f"{n:>4} {log_min:>7.1f} {air_min:>7.1f} {seconds:>7.0f}  "
              f"{above['isolated']:>3}/{above['flights']:<3} {100 * (above['rate'] or 0):>5.1f} %     "
              f"{'-' if median is None else f'{median:.2f}':>14}  {fa['healthy']['per_hour']!s:>12}  "
              f"{fa['total']['per_hour']!s:>8}  {other['claimed_after_onset']!s:>12}")

if __name__ == "__main__":
    main()
