"""The HW model identified from ArduPilot SITL logs, beside our simulator, and the barometer against the EKF.

Reproduces the tables of docs/RESULTS.md ("ArduPilot: identification"):

1. Our simulator (`quadfdi identify --sim-paper`: the residual RMS on its noisy, windy validation flight)
   beside ArduPilot (`identify_logs` on ../shared/sitl-logs/healthy, the split of `quadfdi identify`:
   h03, h06, h09 validate), per channel: the 0.3 s-ahead residual RMS and %Fit on the validation flights,
   for each altitude source (HIGHRES_IMU.pressure_alt: the primary barometer, against its first calibrated
   reading; SCALED_PRESSURE against its first reading: barometer 1; GLOBAL_POSITION_INT.relative_alt: the EKF).
2. Per altitude source (the barometer, the EKF), on the z-fault flights (truth files give the onset and end;
   used here only): how far the z residuals (Z_FEATURES) stand out after onset against the healthy spread (p99.9 of
   |residual| on the healthy validation flights' modelled ticks): the peak ratio within 30 s after onset,
   and the share of those ticks above the healthy p99.9. The source is chosen on f12, f14, f19 (noise,
   glitch, drift) and reported on f13, f18, f21, f24 (noise, glitch, freeze, drift).
3. Per log (healthy and faults), the share of ticks at 10 Hz that the thrust gate leaves modelled, and its
   modelled seconds beside the airborne seconds of the truth file (for comparison only).

    python bench/ardupilot_identify.py [--logs ../shared/sitl-logs] [--json OUT.json] [--plot docs/img]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from quadfdi.core.names import OUTPUTS
from quadfdi.core.profile import AltitudeSource
from quadfdi.daemon.sources import controlled_flights
from quadfdi.daemon.survey import survey
from quadfdi.models.flight import Flight
from quadfdi.models.hammerstein_wiener import HammersteinWiener
from quadfdi.models.identify import RATE_HZ, decimate, identify_logs, identify_sim_paper, modelled, validation_logs
from quadfdi.models.residuals import FEATURES, ModelArrays, flight_features
from quadfdi.models.thrust_gate import full_thrust

ALTITUDES = (AltitudeSource.HIGHRES_IMU, AltitudeSource.SCALED_PRESSURE, AltitudeSource.GLOBAL_POSITION_INT)
CHOOSE, REPORT = ("f12", "f14", "f19"), ("f13", "f18", "f21", "f24")
WINDOW_S = 30.0
#: The z residuals compared: the two HW horizons, the accelerometer windows (z against the doubly integrated
#: accelerometer) and the altitude step scan (a t statistic).
Z_FEATURES = ("hw0.3_z", "hw1_z", "accel1_z", "accel2_z", "stepscan_z")
#: The altitude sources of the fault table: the barometer against the EKF.
FAULT_ALTITUDES = (AltitudeSource.HIGHRES_IMU, AltitudeSource.GLOBAL_POSITION_INT)


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _flight(path: Path, profile) -> Flight:
    """The log's one vehicle at the model rate (whole: ground ticks included)."""
    (flight,) = controlled_flights(path, profile=profile).values()
    return decimate(flight, RATE_HZ)


def _z_residuals(model: HammersteinWiener, flight: Flight, full: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, len(Z_FEATURES)) z residuals of a flight, NaN where not modelled, and the modelled mask."""
    feats = flight_features(ModelArrays.of(model), flight)
    res = feats[:, [FEATURES.index(f) for f in Z_FEATURES]]
    gate = modelled(flight, full)
    res[~gate] = np.nan
    return res, gate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=Path, default=Path(__file__).resolve().parents[1].parent / "shared" / "sitl-logs")
    ap.add_argument("--json", type=Path, help="also write the figures as JSON here")
    ap.add_argument("--plot", type=Path, help="write the z-residual PNG into this folder")
    args = ap.parse_args()
    healthy = sorted((args.logs / "healthy").glob("h*.tlog"))
    faults = sorted((args.logs / "faults").glob("f*.tlog"))
    truth = {p.stem: json.loads(p.with_suffix(".truth.json").read_text())["fault"] for p in faults}
    z_faults = [p for p in faults if truth[p.stem]["class"] == "z"]
    base = survey(healthy).profile
    full = full_thrust(base)
    result: dict = {"validation_logs": [p.stem for p, v in zip(healthy, validation_logs(len(healthy)), strict=True)
                                        if v]}

    _say("our simulator: identify --sim-paper")
    sim = identify_sim_paper()
    result["sim"] = {"residual_rms": sim.residual_rms, "fit_horizon": sim.fit_horizon_validation}

    result["ardupilot"], models, spread = {}, {}, {}
    for alt in ALTITUDES:
        profile = base.with_changes(altitude=alt)
        _say(f"ArduPilot, altitude {alt.value}: identify on {len(healthy)} healthy logs")
        flights = {p: _flight(p, profile) for p in healthy}
        report = identify_logs([(p.stem, [flights[p]]) for p in healthy], profile=profile)
        models[alt] = report.model
        result["ardupilot"][alt.value] = {"residual_rms": report.residual_rms,
                                          "fit_horizon": report.fit_horizon_validation, "fit_kind": report.fit_kind,
                                          "ticks": report.ticks}
        val = [p for p in healthy if p.stem in result["validation_logs"]]
        res = np.vstack([_z_residuals(report.model, flights[p], full)[0] for p in val])
        spread[alt] = np.nanpercentile(np.abs(res), 99.9, axis=0)

    result["z_faults"] = {}
    traces = {}
    for path in z_faults:
        fault = truth[path.stem]
        onset = fault["onset"]["time_boot_ms"] * 1e-3
        end = onset + WINDOW_S if fault["end"] is None else min(onset + WINDOW_S, fault["end"]["time_boot_ms"] * 1e-3)
        row = {"mapping": fault["mapping"], "size": fault["size"], "role": "choose" if path.stem in CHOOSE else
               "report" if path.stem in REPORT else "-"}
        for alt in FAULT_ALTITUDES:
            flight = _flight(path, base.with_changes(altitude=alt))
            res, gate = _z_residuals(models[alt], flight, full)
            after = (flight.t >= onset) & (flight.t < end)
            window = np.abs(res[after])
            seen = np.isfinite(window).any()
            peak = np.nanmax(window, axis=0) / spread[alt] if seen else [math.nan] * len(Z_FEATURES)
            above = np.nanmean(window > spread[alt], axis=0) if seen else [math.nan] * len(Z_FEATURES)
            row[alt.value] = {f: {"peak_over_p999": float(pk), "share_above_p999": float(ab)}
                              for f, pk, ab in zip(Z_FEATURES, peak, above, strict=True)}
            row[alt.value]["modelled_after_onset"] = float(np.mean(gate[after])) if after.any() else math.nan
            traces[path.stem, alt] = (flight.t - onset, res[:, 0])
        result["z_faults"][path.stem] = row

    result["modelled"] = {}
    for path in healthy + faults:
        flight = _flight(path, base)
        gate = modelled(flight, full)
        airborne = json.loads(path.with_suffix(".truth.json").read_text())["flight"]["airborne_s"]  # evaluation only
        result["modelled"][path.stem] = {"fraction": round(float(np.mean(gate)), 4),
                                         "modelled_s": round(float(np.sum(gate)) / RATE_HZ, 1),
                                         "airborne_s": airborne}
    _print(result, spread)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    if args.plot:
        _plot(traces, spread, truth, args.plot)


def _print(result: dict, spread: dict) -> None:
    print("## 0.3 s residual RMS and %Fit on the validation flights (" + ", ".join(result["validation_logs"]) + ")")
    print("| source | " + " | ".join(f"{o} RMS | {o} fit" for o in OUTPUTS) + " |")
    print("|---" * (1 + 2 * len(OUTPUTS)) + "|")
    sim = result["sim"]
    rows = [("our simulator (--sim-paper)", sim)] + [(f"ArduPilot, z from {k}", v)
                                                     for k, v in result["ardupilot"].items()]
    for name, r in rows:
        cells = []
        for o in OUTPUTS:
            ratio = r["residual_rms"][o] / sim["residual_rms"][o]
            cells.append(f"{r['residual_rms'][o]:.4f} ({ratio:.2f}x)")
            cells.append(f"{r['fit_horizon'][o]:.2f}")
        print(f"| {name} | " + " | ".join(cells) + " |")
    print()
    print("healthy p99.9 of |z residual| (validation flights; stepscan_z is a t statistic): " + "; ".join(
        f"{alt.value} " + ", ".join(f"{f} {s:.3f}" for f, s in zip(Z_FEATURES, spread[alt], strict=True))
        for alt in spread))
    print()
    print("## z faults: peak |residual| / healthy p99.9 within 30 s after onset (share of ticks above)")
    alts = [alt.value for alt in FAULT_ALTITUDES]
    short = {"highres_imu": "baro", "global_position_int": "EKF"}
    print("| flight | role | mapping | " + " | ".join(f"{short[a]} {f}" for a in alts for f in Z_FEATURES) + " |")
    print("|---" * (3 + len(alts) * len(Z_FEATURES)) + "|")
    for name, row in result["z_faults"].items():
        cells = [f"{row[a][f]['peak_over_p999']:.1f} ({100 * row[a][f]['share_above_p999']:.0f} %)"
                 for a in alts for f in Z_FEATURES]
        size = f"{row['size']['value']:g} {row['size']['unit']}"
        print(f"| {name} | {row['role']} | {row['mapping']} {size} | " + " | ".join(cells) + " |")
    print()
    print("## share of ticks (10 Hz) modelled per log, and modelled seconds / airborne seconds (truth file)")
    print(", ".join(f"{k} {100 * v['fraction']:.1f} % ({v['modelled_s']:.0f}/{v['airborne_s']:.0f} s)"
                    for k, v in result["modelled"].items()))


_LABELS = {AltitudeSource.HIGHRES_IMU: "barometer (HIGHRES_IMU.pressure_alt)",
           AltitudeSource.GLOBAL_POSITION_INT: "EKF (GLOBAL_POSITION_INT.relative_alt)"}


def _plot(traces: dict, spread: dict, truth: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({name for name, _ in traces})
    fig, axes = plt.subplots(len(names), 1, figsize=(10, 2.2 * len(names)), sharex=True)
    for ax, name in zip(np.atleast_1d(axes), names, strict=True):
        for alt in FAULT_ALTITUDES:
            t, r = traces[name, alt]
            ax.plot(t, r, lw=0.8, label=f"{_LABELS[alt]} (healthy p99.9 {spread[alt][0]:.3f} m)")
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set_xlim(-30, 40)
        ax.set_ylabel("hw0.3_z (m)")
        size = truth[name]["size"]
        ax.set_title(f"{name}: {truth[name]['mapping']} {size['value']:g} {size['unit']} (onset at 0; cleared at 30 s "
                     f"in {'this' if truth[name]['end'] else 'no'} flight)", fontsize=9)
        ax.legend(fontsize=7, loc="upper left")
    np.atleast_1d(axes)[-1].set_xlabel("s after onset")
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "ardupilot_z_residuals.png", dpi=90)
    _say(f"wrote {out / 'ardupilot_z_residuals.png'}")


if __name__ == "__main__":
    main()
