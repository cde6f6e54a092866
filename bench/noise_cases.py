"""False alarms under noise unlike the example's: the cases of issue 12's "Why", and a few neighbours.

Each case is a fault-free 120 s `sines` flight in calm air at 10 Hz, as `quadfdi sim --reference
sines --duration 120 --seed S --noise ...` flies it, on seeds 0-3; each is written as a scenario
file and scored by `quadfdi evaluate --suite DIR` (models.evaluate), so any detection is a false
alarm. Prints per case the noise, the false alarms per seed and their total.

    python bench/noise_cases.py [--model DIR] [--write DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from quadfdi.models.evaluate import evaluate
from quadfdi.sim.scenario import build_scenario

SEEDS = (0, 1, 2, 3)
DURATION_S = 120.0
#: name -> measurement noise std (m for z, rad for the angles); the issue's four cases first.
CASES: dict[str, dict[str, float]] = {
    "roll 0.003, pitch and yaw noiseless": {"z": 0.01, "roll": 0.003, "pitch": 0.0, "yaw": 0.0},
    "angles 0.001": {"z": 0.01, "roll": 0.001, "pitch": 0.001, "yaw": 0.001},
    "altitude 0.03": {"z": 0.03, "roll": 0.003, "pitch": 0.003, "yaw": 0.003},
    "equal angles 0.003 (the example)": {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003},
    "equal angles 0.006": {"z": 0.01, "roll": 0.006, "pitch": 0.006, "yaw": 0.006},
    "all four 0.003": {"z": 0.003, "roll": 0.003, "pitch": 0.003, "yaw": 0.003},
    "all four 0.006": {"z": 0.006, "roll": 0.006, "pitch": 0.006, "yaw": 0.006},
    "angles 0.001, altitude noiseless": {"z": 0.0, "roll": 0.001, "pitch": 0.001, "yaw": 0.001},
    "altitude 0.03, angles noiseless": {"z": 0.03, "roll": 0.0, "pitch": 0.0, "yaw": 0.0},
    "none": {"z": 0.0, "roll": 0.0, "pitch": 0.0, "yaw": 0.0},
}


def write_cases(folder: Path) -> dict[str, Path]:
    """One folder of scenario files per case under `folder`; returns case -> folder."""
    out = {}
    for i, (name, noise) in enumerate(CASES.items()):
        case = folder / f"case{i}"
        case.mkdir(parents=True, exist_ok=True)
        for seed in SEEDS:
            scenario = build_scenario(reference="sines", duration=DURATION_S, seed=seed, noise=noise)
            (case / f"seed{seed}.json").write_text(json.dumps(scenario.to_dict(), indent=1) + "\n")
        out[name] = case
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", help="model directory (default: models/default/)")
    ap.add_argument("--write", type=Path, help="keep the scenario files in this folder")
    ap.add_argument("--json", action="store_true", help="one JSON object instead of the table")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folders = write_cases(args.write or Path(tmp))
        rows = {}
        for name, folder in folders.items():
            report = evaluate(str(folder), args.model, workers=1)
            rows[name] = {"noise": CASES[name], "false_alarms_by_seed": [r.false_alarms for r in report.results]}
    if args.json:
        print(json.dumps(rows))
        return
    print(f"{'case':<38} {'noise z / roll / pitch / yaw':<30} false alarms per seed {list(SEEDS)}  total")
    for name, row in rows.items():
        noise = " / ".join(f"{v:g}" for v in row["noise"].values())
        alarms = row["false_alarms_by_seed"]
        print(f"{name:<38} {noise:<30} {str(alarms):<30} {sum(alarms)}")


if __name__ == "__main__":
    main()
