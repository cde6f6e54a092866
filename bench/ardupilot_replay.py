"""`quadfdi replay` of every ArduPilot SITL log with a model identified from the healthy ones: on how many
ticks the model runs.

Per log: the ticks at the model's rate, those on the ground (too little thrust to fly: not modelled, by the
profile's thrust gate, models/thrust_gate.py), those the model ran on (residuals computed), their share of
the ticks in the air and of all ticks, the events and the reason where the model does not apply. The
model directory is one from `quadfdi identify ../shared/sitl-logs/healthy/*.tlog --out DIR`, made afresh
when none is given.

    python bench/ardupilot_replay.py [--logs ../shared/sitl-logs] [--model DIR] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from quadfdi.daemon.monitor import replay
from quadfdi.daemon.sources import open_source
from quadfdi.models.detector import resolve

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--logs", type=Path, default=ROOT.parent / "shared" / "sitl-logs")
    parser.add_argument("--model", type=Path, help="identify output folder (default: identify afresh)")
    parser.add_argument("--json", type=Path, help="also write the rows as JSON here")
    args = parser.parse_args()
    logs = sorted((args.logs / "healthy").glob("h*.tlog")) + sorted((args.logs / "faults").glob("f*.tlog"))
    if not logs:
        print(f"no logs under {args.logs}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        model = args.model
        if model is None:
            model = Path(tmp) / "model"
            print(f"identifying {model} from {args.logs / 'healthy'} ...", file=sys.stderr)
            subprocess.run([sys.executable, "-m", "quadfdi.daemon.cli", "identify",
                            *map(str, sorted((args.logs / "healthy").glob("h*.tlog"))), "--out", str(model)],
                           check=True, capture_output=True)
        detector = resolve(model, residuals_only=True)
        rows = [_row(detector, path) for path in logs]
    print(f"model {args.model or 'identified afresh'}; profile {detector.profile.autopilot}, "
          f"{detector.profile.frame}, altitude {detector.profile.altitude_message}")
    print(f"{'log':<5} {'ticks':>6} {'ground':>6} {'in air':>6} {'modelled':>8} {'of air':>7} {'of all':>7} "
          f"{'events':>6}  not applicable")
    for r in rows:
        print(f"{r['log']:<5} {r['ticks']:>6} {r['on_ground']:>6} {r['in_air']:>6} {r['modelled']:>8} "
              f"{100 * r['of_air']:>6.1f}% {100 * r['of_all']:>6.1f}% {r['events']:>6}  {r['not_applicable'] or ''}")
    for group in ("h", "f"):
        part = [r for r in rows if r["log"].startswith(group)]
        print(f"{'healthy' if group == 'h' else 'faults'}: of air min {100 * min(r['of_air'] for r in part):.1f} %, "
              f"median {100 * sorted(r['of_air'] for r in part)[len(part) // 2]:.1f} %; of all min "
              f"{100 * min(r['of_all'] for r in part):.1f} %; exit 0 for all: "
              f"{all(r['not_applicable'] is None for r in part)}")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


def _row(detector, path: Path) -> dict:
    summary = replay(detector.bundle, open_source(path), aligner=detector.aligner())
    (v,) = summary.vehicles.values()
    in_air = v["ticks"] - v["on_ground"]
    return {"log": path.stem, "ticks": v["ticks"], "on_ground": v["on_ground"], "in_air": in_air,
            "modelled": v["classified"], "of_air": v["classified"] / in_air if in_air else 0.0,
            "of_all": v["classified"] / v["ticks"] if v["ticks"] else 0.0, "events": len(v["events"]),
            "not_applicable": v["not_applicable"]}


if __name__ == "__main__":
    sys.exit(main())
