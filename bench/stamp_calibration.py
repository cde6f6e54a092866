"""Give a simulator-trained model the calibration a `train --from-logs` model records, without retraining it.

Flies the model's own fault-free training flights again (its manifest's training seed, flight counts and
randomised fraction: `models.training.training_specs`), featurises them with the model's own HW model and
writes into its manifest.json what the live pipeline calibrates by (models/calibration.py): the evidence gate
per output ("evidence_gate", `evidence_gates`) and the healthy medians the calibration watch compares the live
spread with ("calibration_median", `healthy_medians`); `--only` writes one of them. The weights and every
hashed file stay as they are (the file hashes stay valid; the model's digest, the manifest's hash, changes).
With --verify every training flight is flown and the rows' hash must equal the manifest's data_hash: the
flights are then the very ones the model was trained on (hashed over every feature, or over the model's own
only, as when they were all the features there were). docs/RESULTS.md section 3 measured the committed
default so stamped (a copy of it: the default itself is not stamped, see there why).

    python bench/stamp_calibration.py --model DIR [--only gate|watch] [--verify]
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from quadfdi.core.errors import QuadfdiError
from quadfdi.models.bundle import Bundle
from quadfdi.models.calibration import EVIDENCE_KINDS, evidence_gates, healthy_medians
from quadfdi.models.errors import DataError, ModelFileError
from quadfdi.models.residuals import ModelArrays
from quadfdi.models.training import TICK_STRIDE, data_hash, featurise, training_specs

Progress = Callable[[str], None]


def stamp(folder: Path, only: str | None = None, verify: bool = False, say: Progress = print) -> dict:
    """Compute the calibration of the simulator-trained model in `folder` and write it into its manifest."""
    bundle = Bundle.load(folder)
    info = bundle.info
    if info.get("kind") != "default" or bundle.profile is not None:
        raise ModelFileError(f"{folder}: not a model `quadfdi train` trained on the simulator "
                             f"(kind {info.get('kind')!r})")
    n_fault, n_free = info["flights"]["fault"], info["flights"]["fault_free"]
    specs = training_specs(info["training_seed"], n_fault, n_free, info.get("randomised_fraction", 0.0))
    arrays = ModelArrays.of(bundle.hw)
    if verify:
        rows = featurise(arrays, specs, say, imu_lags=bundle.imu_lags)
        own = [(x[:, bundle.index], y, w) for x, y, w in rows]
        if info["data_hash"] not in (data_hash(rows), data_hash(own)):
            raise DataError(f"{folder}: the training flights flown again are not the model's (data_hash differs)")
        say("data_hash matches: these are the model's training flights")
        rows = rows[n_fault:]
    else:
        rows = featurise(arrays, specs[n_fault:], say, imu_lags=bundle.imu_lags)
    healthy = [x for x, _, _ in rows]  # every TICK_STRIDE-th tick of each fault-free flight (training_rows)
    stack = np.concatenate(healthy)
    facts = {"evidence_gate": list(evidence_gates(bundle.scale(stack), bundle.features)),
             "evidence_kinds": list(EVIDENCE_KINDS),
             "calibration_median": healthy_medians(healthy, arrays.rate_hz / TICK_STRIDE)}
    if only is not None:
        kept = {"gate": ("evidence_gate", "evidence_kinds"), "watch": ("calibration_median",)}[only]
        facts = {k: v for k, v in facts.items() if k in kept}
    path = folder / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest.update(facts)
    path.write_text(json.dumps(manifest, indent=2) + "\n")
    return facts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, required=True, help="model directory (`quadfdi train --out`) to stamp")
    ap.add_argument("--only", choices=("gate", "watch"), help="write only the evidence gate or only the medians")
    ap.add_argument("--verify", action="store_true", help="fly every training flight and check the data hash")
    args = ap.parse_args()
    try:
        print(json.dumps(stamp(args.model, args.only, args.verify), indent=2))
    except QuadfdiError as e:  # a wrong folder or model: one line, exit 2
        ap.error(str(e))


if __name__ == "__main__":
    main()
