"""Identification runs: fit the Hammerstein-Wiener model and report how well it fits, beside the paper.

`identify_sim_paper` reproduces the paper's protocol on the simulator: 600 s of the `paper`
reference at 10 Hz in calm air without noise, the first half to estimate, the second to validate.
Free-run %Fit is the paper's figure (Table 1). Two figures the paper does not give are added: the
%Fit of the shortest-horizon prediction (W s ahead) that the residuals use, and the RMS of those
residuals on a noisy, windy, fault-free flight (what a fault must stand out from).

`identify_logs` runs it on recorded logs: each log's flights are decimated to the model rate as the
detection pipeline decimates them, cut to the stretches the model can describe (the vehicle under
thrust: models.thrust_gate), and split by whole logs (`validation_logs`: every third log validates); one log
alone is split in halves. Each output keeps the equation-error or the simulation-error fit, whichever
predicts its shortest-horizon residual better on the estimation flights (`_choose_blocks`).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quadfdi.core.names import OUTPUTS
from quadfdi.core.profile import VehicleProfile, save
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import QUICK_REFERENCES, Scenario

from .errors import DataError
from .flight import Flight
from .hammerstein_wiener import HammersteinWiener, check_identifiable, fit_percent
from .pipeline import decimated
from .residuals import HW_HORIZONS, ModelArrays, flight_features, horizon_prediction
from .thrust_gate import THRUST_ON_FRACTION, ThrustGate, full_thrust
from .tick import Tick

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
MODEL_FILE, REPORT_FILE, PROFILE_FILE = "hw.npz", "identify.json", "profile.json"
#: The rate recorded flights are identified at (the committed model's): faster streams are decimated to it.
RATE_HZ = 10.0
#: The split of several logs: the log at position i (0-based, in the order given) validates when
#: i % VALIDATE_EVERY == VALIDATE_EVERY - 1 (the 3rd, 6th, ...); with two logs the second validates.
VALIDATE_EVERY = 3
SPLIT_RULE = ("one log: the first half of each flight estimates, the second validates; two logs: the first "
              "estimates, the second validates; more: every third log (the 3rd, 6th, ... as given) validates, "
              "the others estimate")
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
    fit_kind: dict[str, str] = field(default_factory=dict)  # per output: which fit was kept
    split: dict[str, Any] = field(default_factory=dict)  # the split rule and the logs on each side
    ticks: list[dict[str, Any]] = field(default_factory=list)  # per log: ticks at the model rate, modelled
    profile: VehicleProfile = field(default_factory=VehicleProfile)

    def to_dict(self) -> dict[str, Any]:
        """The report's JSON object (the model and the profile are saved beside it, not in it)."""
        return {
            "fit": {"estimation": dict(self.fit_estimation), "validation": dict(self.fit_validation)},
            "fit_horizon": {"validation": dict(self.fit_horizon_validation)},
            "residual_rms": dict(self.residual_rms),
            "horizon_s": self.horizon_s,
            "seconds": self.seconds,
            "rate_hz": self.model.rate_hz,
            "fit_kind": dict(self.fit_kind),
            "split": dict(self.split),
            "ticks": list(self.ticks),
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
        """Write hw.npz (the model), identify.json (this report) and profile.json (the vehicle profile the
        flights were read with) into out_dir (created if needed)."""
        out = Path(out_dir)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DataError(f"{out}: cannot create the output folder: {exc.strerror or exc}") from None
        model_path, report_path = out / MODEL_FILE, out / REPORT_FILE
        try:
            self.model.save(model_path)
            report_path.write_text(self.to_json() + "\n", encoding="utf-8")
            save(self.profile, out / PROFILE_FILE)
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


def _choose_blocks(est: list[Flight], max_nfev: int) -> tuple[HammersteinWiener, dict[str, str]]:
    """For recorded flights: fit the equation-error start and (max_nfev > 0) the simulation-error refinement,
    and keep per output the block whose shortest-horizon residual RMS on the estimation flights is lower. The refinement
    fits the free run, which in a closed loop (an autopilot holding the attitude) can leave a block that
    predicts 0.3 s ahead worse than its start, or is unstable; detection uses the 0.3 s prediction."""
    start = HammersteinWiener(max_nfev=0).fit(est)
    if max_nfev == 0:
        return start, dict.fromkeys(OUTPUTS, "equation-error")
    refined = HammersteinWiener(max_nfev=max_nfev).fit(est)
    rms_start, rms_refined = residual_rms(start, est), residual_rms(refined, est)
    kinds = {name: "simulation-error" if rms_refined[name] <= rms_start[name] else "equation-error"
             for name in OUTPUTS}
    blocks = [(refined if kinds[name] == "simulation-error" else start).blocks[j] for j, name in enumerate(OUTPUTS)]
    return HammersteinWiener(max_nfev=max_nfev, blocks=blocks, rate_hz=refined.rate_hz), kinds


def _run(est: list[Flight], val: list[Flight], noisy: list[Flight] | None, max_nfev: int,
         progress: Progress | None, started: float, choose: bool = False) -> IdentifyReport:
    """Fit (the paper's simulation-error fit, or with `choose` the better block per output: `_choose_blocks`)
    and measure the fits on `est` and `val` and the residual RMS on `noisy` (else `val`)."""
    say = progress or (lambda _msg: None)
    n_est = sum(f.n for f in est)
    say(f"fitting Hammerstein-Wiener model on {n_est} ticks (max_nfev={max_nfev})")
    if choose:
        model, kinds = _choose_blocks(est, max_nfev)
    else:
        model = HammersteinWiener(max_nfev=max_nfev).fit(est)
        kinds = dict.fromkeys(OUTPUTS, "simulation-error" if max_nfev else "equation-error")
    say("free-run %Fit on estimation and validation")
    fit_est, fit_val = free_run_fit(model, est), free_run_fit(model, val)
    say(f"{HORIZON_S:g} s horizon %Fit on validation")
    fit_h = horizon_fit(model, val)
    say(f"residual RMS on {'the noisy, windy validation flight' if noisy is not None else 'validation'}")
    rms = residual_rms(model, noisy if noisy is not None else val)
    return IdentifyReport(fit_est, fit_val, fit_h, rms, HORIZON_S, time.monotonic() - started, model, kinds)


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
    report = _run([clean.slice(0, half)], [clean.slice(half, clean.n)], [noisy], max_nfev, progress, started)
    report.split = {"rule": "the paper's: the first half of the calm flight estimates, the second validates; "
                            "residual RMS on a noisy, windy flight", "estimation": ["paper[:half]"],
                    "validation": ["paper[half:]"]}
    return report


def decimate(flight: Flight, rate_hz: float) -> Flight:
    """The flight at `rate_hz` as the detection pipeline takes it (models.pipeline.decimated: a tick once
    0.9 periods have passed since the last one taken, and at every reset, with the means of the inputs,
    gyro and accelerometer over the ticks since then); a slower flight is unchanged."""
    if flight.n < 2 or flight.rate_hz < 1.1 * rate_hz:
        return flight
    ticks = (Tick(0, float(t), y, g, a, u, bool(r), compass=c, gps=h)
             for t, y, g, a, u, r, c, h in zip(flight.t, flight.y, flight.gyro, flight.accel, flight.u, flight.reset,
                                               flight.compass, flight.gps, strict=True))
    return Flight.from_ticks(decimated(ticks, 1.0 / rate_hz))


def modelled(flight: Flight, full: float, fraction: float = THRUST_ON_FRACTION) -> np.ndarray:
    """Per tick, whether the model describes it (the vehicle under thrust: models.thrust_gate), with `full`
    the thrust of all motors at full and `fraction` of it the threshold (0: every tick)."""
    gate = ThrustGate(full, fraction)
    return np.array([gate.update(t, u_z) for t, u_z in zip(flight.t, flight.u[:, 0], strict=True)], bool)


def modelled_stretches(flight: Flight, full: float, fraction: float = THRUST_ON_FRACTION) -> list[Flight]:
    """The flight's stretches of modelled ticks with every output and input, each its own flight (the HW
    model needs no IMU)."""
    ok = modelled(flight, full, fraction) & np.all(np.isfinite(flight.y), axis=1) \
        & np.all(np.isfinite(flight.u), axis=1)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    return [flight.slice(lo, hi) for lo, hi in zip(edges[::2], edges[1::2], strict=True) if hi - lo >= 3]


def validation_logs(n: int) -> list[bool]:
    """Per log, whether it validates (SPLIT_RULE); with one log, none does (its flights are halved)."""
    if n == 2:
        return [False, True]
    return [i % VALIDATE_EVERY == VALIDATE_EVERY - 1 for i in range(n)]


def identify_logs(logs: list[tuple[str, list[Flight]]], profile: VehicleProfile | None = None,
                  rate_hz: float = RATE_HZ, max_nfev: int = 60, progress: Progress | None = None) -> IdentifyReport:
    """Identify from recorded fault-free logs, each (name, its vehicles' flights): decimated to `rate_hz`,
    cut to the modelled stretches, split by whole logs (SPLIT_RULE); the fits and the residual RMS are
    measured on the validation logs' modelled stretches. `profile` is what the logs were read with
    (its motors' full thrust sets the thrust gate) and goes into the model directory."""
    started = time.monotonic()
    profile = profile or VehicleProfile()
    full = full_thrust(profile)
    say = progress or (lambda _msg: None)
    if not logs:
        raise DataError("no flights to identify from")
    parts, ticks = [], []
    for name, flights in logs:
        flights = [decimate(f, rate_hz) for f in flights]
        stretches = [s for f in flights for s in modelled_stretches(f, full, profile.airborne_thrust)]
        total, kept = sum(f.n for f in flights), sum(s.n for s in stretches)
        ticks.append({"log": name, "ticks": total, "modelled": kept,
                      "fraction": round(kept / total, 4) if total else 0.0})
        say(f"{name}: {kept} of {total} ticks at {rate_hz:g} Hz modelled (under thrust)")
        parts.append(stretches)
    if not any(parts):
        raise DataError("no tick under thrust: the vehicle never flew in these logs (the model describes the "
                        "vehicle in the air, see models/thrust_gate.py)")
    if len(logs) == 1:
        est, val = split_half(parts[0])
        names_est = names_val = [logs[0][0]]
    else:
        side = validation_logs(len(logs))
        est = [f for p, v in zip(parts, side, strict=True) if not v for f in p]
        val = [f for p, v in zip(parts, side, strict=True) if v for f in p]
        names_est = [n for (n, _), v in zip(logs, side, strict=True) if not v]
        names_val = [n for (n, _), v in zip(logs, side, strict=True) if v]
    est, val = _one_clock(est), _one_clock(val)
    for what, part in (("estimation", est), ("validation", val)):
        try:
            check_identifiable(Flight.concat(part))
        except DataError as exc:
            raise DataError(f"{what} flights: {exc}") from None
    report = _run(est, val, None, max_nfev, progress, started, choose=True)
    report.split = {"rule": SPLIT_RULE, "estimation": names_est, "validation": names_val}
    report.ticks, report.profile = ticks, profile
    return report


def identify_flights(flights: list[Flight], max_nfev: int = 60, progress: Progress | None = None) -> IdentifyReport:
    """`identify_logs` on one log's flights: the first half of each estimates, the second validates."""
    return identify_logs([("flights", flights)], max_nfev=max_nfev, progress=progress)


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
        out.append(Flight(t, f.y, f.gyro, f.accel, f.u, f.reset, f.compass, f.gps))
        end = float(t[-1])
    return out

