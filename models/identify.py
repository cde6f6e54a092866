"""Identification runs: fit the Hammerstein-Wiener model and report how well it fits, beside the paper.

`identify_sim_paper` reproduces the paper's protocol on the simulator: 600 s of the `paper`
reference at 10 Hz in calm air without noise, the first half to estimate, the second to validate.
Free-run %Fit is the paper's figure (Table 1). Two figures the paper does not give are added: the
%Fit of the shortest-horizon prediction (W s ahead) that the residuals use, and the RMS of those
residuals on a noisy, windy, fault-free flight (what a fault must stand out from).

`identify_flights` runs the same protocol on recorded flights.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from quadfdi.core.names import OUTPUTS
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import QUICK_REFERENCES, Scenario

from .errors import DataError
from .flight import Flight
from .hammerstein_wiener import HammersteinWiener, check_identifiable, fit_percent
from .residuals import HW_HORIZONS, ModelArrays, flight_features, horizon_prediction

#: The paper's Table 1: free-run %Fit (estimation, validation) per output.
PAPER_FIT: dict[str, tuple[float, float]] = {
    "z": (91.15, 90.53), "roll": (90.88, 90.08), "pitch": (92.61, 92.36), "yaw": (95.84, 96.27)}
PAPER_DURATION_S = 600.0
#: The shortest residual horizon, s.
HORIZON_S = HW_HORIZONS[0].ahead_s
#: The noisy, windy, fault-free flight on which the residual RMS of a simulated identification is measured.
NOISY_VALIDATION = {
    "rate_hz": 10, "seed": 2, "reference": QUICK_REFERENCES["sines"],
    "noise_std": {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003},
    "wind": {"force_std_n": 0.2, "torque_std_nm": 0.002, "corr_time_s": 2.0},
}
MODEL_FILE, REPORT_FILE = "hw.npz", "identify.json"
#: Free-run validation fits below this (%) get a line saying what they mean.
FREE_RUN_NOTE_PERCENT = 50.0

Progress = Callable[[str], None]


def _per_output(values: np.ndarray) -> dict[str, float]:
    return {name: float(v) for name, v in zip(OUTPUTS, values, strict=True)}


@dataclass
class IdentifyReport:
    """Fits (%), residual RMS (m for z, rad for the angles) and the fitted model."""

    fit_estimation: dict[str, float]
    fit_validation: dict[str, float]
    fit_horizon_validation: dict[str, float]
    residual_rms: dict[str, float]
    horizon_s: float
    seconds: float
    model: HammersteinWiener

    def to_dict(self) -> dict[str, Any]:
        """The report's JSON object (the model is saved beside it, not in it)."""
        return {
            "fit": {"estimation": dict(self.fit_estimation), "validation": dict(self.fit_validation)},
            "fit_horizon": {"validation": dict(self.fit_horizon_validation)},
            "residual_rms": dict(self.residual_rms),
            "horizon_s": self.horizon_s,
            "seconds": self.seconds,
        }

    def to_json(self, indent: int | None = 2) -> str:
        """`to_dict` as JSON text."""
        return json.dumps(self.to_dict(), indent=indent)

    def table(self) -> str:
        """What detection uses first (the W s-ahead fit and its residual RMS), then the free-run fits
        beside the paper's Table 1, and what a poor free-run fit means."""
        w = f"{self.horizon_s:g} s"
        head = ("output", "residual RMS", f"val @{w}", "free run est", "free run val", "paper est", "paper val")
        rows = [head]
        for name in OUTPUTS:
            unit = "m" if name == "z" else "rad"
            paper_est, paper_val = PAPER_FIT[name]
            rows.append((name, f"{self.residual_rms[name]:.3g} {unit}", f"{self.fit_horizon_validation[name]:.2f}",
                         f"{self.fit_estimation[name]:.2f}", f"{self.fit_validation[name]:.2f}",
                         f"{paper_est:.2f}", f"{paper_val:.2f}"))
        widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
        lines = [f"Detection uses the {w}-ahead prediction: its residual RMS is what a fault must stand out from, "
                 f"its %Fit (validation) how much of the output it explains. Free run (the paper's Table 1) "
                 f"simulates the outputs from the inputs alone."]
        lines += ["  ".join(c.ljust(widths[i]) if i == 0 else c.rjust(widths[i]) for i, c in enumerate(r))
                  for r in rows]
        poor = [name for name in OUTPUTS if self.fit_validation[name] < FREE_RUN_NOTE_PERCENT]
        if poor:
            lines.append(f"Free-run fit below {FREE_RUN_NOTE_PERCENT:g} % ({', '.join(poor)}; below 0 % the free run "
                         "is further from the measurement than its mean is): expected in wind or noise, where no "
                         "model run from the inputs alone stays on track for minutes; the paper measured it in calm "
                         "air without noise. It says nothing about detection; the columns before it do.")
        lines.append(f"wall time {self.seconds:.1f} s")
        return "\n".join(lines)

    def save(self, out_dir: str | Path) -> tuple[Path, Path]:
        """Write hw.npz (the model) and identify.json (this report) into out_dir (created if needed)."""
        out = Path(out_dir)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DataError(f"{out}: cannot create the output folder: {exc.strerror or exc}") from None
        model_path, report_path = out / MODEL_FILE, out / REPORT_FILE
        try:
            self.model.save(model_path)
            report_path.write_text(self.to_json() + "\n", encoding="utf-8")
        except OSError as exc:
            raise DataError(f"{out}: cannot write the model and report: {exc.strerror or exc}") from None
        return model_path, report_path


def residual_rms(model: HammersteinWiener, flights: list[Flight]) -> dict[str, float]:
    """RMS per output of the shortest-horizon residuals over the ticks where they are defined."""
    arrays = ModelArrays.of(model)
    res = np.vstack([flight_features(arrays, f)[:, :4] for f in flights])
    res = res[np.all(np.isfinite(res), axis=1)]
    if not res.size:
        return dict.fromkeys(OUTPUTS, math.nan)
    return _per_output(np.sqrt(np.mean(res * res, axis=0)))


def horizon_fit(model: HammersteinWiener, flights: list[Flight]) -> dict[str, float]:
    """%Fit of the shortest-horizon prediction (rows without enough history are left out)."""
    arrays = ModelArrays.of(model)
    y = np.vstack([f.y for f in flights])
    y_hat = np.vstack([horizon_prediction(arrays, f) for f in flights])
    return _per_output(fit_percent(y, y_hat))


def free_run_fit(model: HammersteinWiener, flights: list[Flight]) -> dict[str, float]:
    """%Fit of the free-run simulation (each flight run from its own first two measurements)."""
    y = np.vstack([f.y for f in flights])
    y_hat = np.vstack([model.predict(f) for f in flights])
    return _per_output(fit_percent(y, y_hat))


def split_half(flights: list[Flight]) -> tuple[list[Flight], list[Flight]]:
    """The first half of each flight to estimation, the second half to validation."""
    est, val = [], []
    for f in flights:
        half = f.n // 2
        est.append(f.slice(0, half))
        val.append(f.slice(half, f.n))
    return est, val


def _run(est: list[Flight], val: list[Flight], noisy: list[Flight] | None, max_nfev: int,
         progress: Progress | None, started: float) -> IdentifyReport:
    say = progress or (lambda _msg: None)
    n_est = sum(f.n for f in est)
    say(f"fitting Hammerstein-Wiener model on {n_est} ticks (max_nfev={max_nfev})")
    model = HammersteinWiener(max_nfev=max_nfev).fit(est)
    say("free-run %Fit on estimation and validation")
    fit_est, fit_val = free_run_fit(model, est), free_run_fit(model, val)
    say(f"{HORIZON_S:g} s horizon %Fit on validation")
    fit_h = horizon_fit(model, val)
    say(f"residual RMS on {'the noisy, windy validation flight' if noisy is not None else 'validation'}")
    rms = residual_rms(model, noisy if noisy is not None else val)
    return IdentifyReport(fit_est, fit_val, fit_h, rms, HORIZON_S, time.monotonic() - started, model)


def identify_sim_paper(max_nfev: int = 60, duration_s: float = PAPER_DURATION_S,
                       progress: Progress | None = None) -> IdentifyReport:
    """The paper's protocol on the simulator: `duration_s` of the paper reference at 10 Hz, calm and
    noise-free, halves for estimation and validation; residual RMS on a noisy, windy flight as long."""
    started = time.monotonic()
    say = progress or (lambda _msg: None)
    say(f"simulating {duration_s:g} s of the paper reference at 10 Hz (calm, no noise)")
    clean = Flight.from_log(simulate(Scenario.from_dict(
        {"duration_s": duration_s, "rate_hz": 10, "seed": 1, "reference": QUICK_REFERENCES["paper"]})))
    say(f"simulating {duration_s:g} s of the sines reference with noise and wind (fault-free)")
    noisy = Flight.from_log(simulate(Scenario.from_dict({"duration_s": duration_s, **NOISY_VALIDATION})))
    half = clean.n // 2
    return _run([clean.slice(0, half)], [clean.slice(half, clean.n)], [noisy], max_nfev, progress, started)


def identify_flights(flights: list[Flight], max_nfev: int = 60, progress: Progress | None = None) -> IdentifyReport:
    """The same protocol on recorded fault-free flights: the first half of each to estimation, the
    second to validation; the residual RMS is measured on the validation halves."""
    started = time.monotonic()
    if not flights:
        raise DataError("no flights to identify from")
    est, val = (_one_clock(part) for part in split_half(flights))
    check_identifiable(Flight.concat(est))
    check_identifiable(Flight.concat(val))
    return _run(est, val, None, max_nfev, progress, started)


def _one_clock(flights: list[Flight]) -> list[Flight]:
    """The flights on one clock: each reset (a flight's start, a gap, a reboot) follows the tick before it
    by one median tick interval. Recorded flights have clocks of their own (a reboot restarts one), and the
    pooled data's span must be the flight time it holds."""
    out, end = [], 0.0
    for f in flights:
        if not f.n:
            continue
        steps = np.diff(f.t)
        ok = steps[~f.reset[1:] & (steps > 0)]
        dt = float(np.median(ok)) if ok.size else 0.1
        steps[f.reset[1:]] = dt
        t = (end + dt if out else 0.0) + np.concatenate([[0.0], np.cumsum(steps)])
        out.append(Flight(t, f.y, f.gyro, f.accel, f.u, f.reset))
        end = float(t[-1])
    return out

