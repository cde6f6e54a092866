"""Plots for docs/RESULTS.md: the residuals and class probabilities around a fault of each class.

For each sensor, a held-out `sines` flight with the example's noise and wind and an abrupt +0.1
fault at 30 s goes through the default model; the figure shows the shortest-horizon HW residual,
the 0.5 s gyro residual of an angle or the altitude's step scan (t statistic), and the
classifier's probability of the faulty class, with the onset, the detection and the clearing marked.

    pip install matplotlib   # only these plots need it
    python bench/plot_residuals.py [--model DIR] [--out docs/img]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from quadfdi.core.names import CLASSES  # noqa: E402
from quadfdi.models.bundle import Bundle  # noqa: E402
from quadfdi.models.dataset import Family, make_flight  # noqa: E402
from quadfdi.models.decision import Decider, EventKind  # noqa: E402
from quadfdi.models.flight import Flight  # noqa: E402
from quadfdi.models.residuals import FEATURES, ModelArrays, flight_features  # noqa: E402
from quadfdi.sim.faults import FaultKind  # noqa: E402
from quadfdi.sim.run import simulate  # noqa: E402

ONSET = 30.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model")
    ap.add_argument("--out", default="docs/img")
    args = ap.parse_args()
    bundle = Bundle.load(args.model)
    model = ModelArrays.of(bundle.hw)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(3, 4, figsize=(16, 8), sharex=True)
    for col, sensor in enumerate(("z", "roll", "pitch", "yaw")):
        spec = make_flight(9000 + col, Family.SINES, 45.0, sensor, FaultKind.ABRUPT, 0.1, onset=ONSET)
        flight = Flight.from_log(simulate(spec.scenario))
        feats = flight_features(model, flight)
        proba = np.full((flight.n, len(CLASSES)), np.nan)
        ok = np.all(np.isfinite(feats), axis=1)
        proba[ok] = bundle.mlp.predict_proba(bundle.scale(feats[ok]))
        decider = Decider(bundle.rule)
        found = [e for k in range(flight.n) for e in decider.update(flight.t[k], proba[k] if ok[k] else None)]
        kin, kin_label = ("stepscan_z", "altitude step scan (t)") if sensor == "z" else \
            (f"gyro0.5_{sensor}", "gyro residual 0.5 s (rad)")
        unit = "m" if sensor == "z" else "rad"
        rows = [(feats[:, FEATURES.index(f"hw0.3_{sensor}")], f"HW residual 0.3 s ({unit})"),
                (feats[:, FEATURES.index(kin)], kin_label),
                (proba[:, CLASSES.index(sensor)], f"p({sensor})")]
        for row, (values, label) in enumerate(rows):
            ax = axes[row, col]
            ax.plot(flight.t, values, lw=0.8)
            ax.axvline(ONSET, color="k", ls="--", lw=0.8)
            for e in found:
                detected = e.event is EventKind.FAULT_DETECTED
                ax.axvline(e.t, color="r" if detected else "g", ls="-" if detected else ":", lw=0.8)
            ax.set_ylabel(label, fontsize=8)
            if row == 0:
                ax.set_title(f"{sensor} sensor: abrupt +0.1 at {ONSET:g} s", fontsize=10)
        axes[2, col].set_xlabel("flight time (s)")
        axes[2, col].set_ylim(-0.05, 1.05)
    fig.suptitle("held-out sines flights, example noise and wind; black: onset, red: fault_detected, "
                 "green: fault_cleared", fontsize=11)
    fig.tight_layout()
    path = out / "residuals_by_class.png"
    fig.savefig(path, dpi=90)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
