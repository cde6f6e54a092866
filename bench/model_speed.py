"""Model-stage speed: per-tick streaming cost, and the wall time of identification and training.

Rows (per tick, best of --repeat over a 600 s noisy, windy flight at 10 Hz, compiled first):
    features      the model's residual generator's update (HW + kinematic residuals, streaming; a lag-tolerant
                  model's, models/imu_lag.py, runs one generator per IMU lag)
    MLP           Bundle.scale + MLP.predict_proba_one
    flight gate   FlightGate.apply (models/flight_gate.py), where the model records one
    decider       Decider.update
    pipeline      Pipeline.feed for every decoded message of the tick (aligner included)
then `identify --sim-paper` and, with --train, a full `quadfdi train` on ONE worker process
(the issue's one-core budget: identify <= 120 s, train <= 15 min, features + MLP <= 50 us).

    python bench/model_speed.py [--model DIR] [--repeat 3] [--train]
"""

from __future__ import annotations

import argparse
import time

from pymavlink.dialects.v20 import common as mavlink

from quadfdi.models.bundle import Bundle
from quadfdi.models.dataset import Family, make_flight
from quadfdi.models.decision import Decider
from quadfdi.models.flight import Flight
from quadfdi.models.flight_gate import FlightGate, recorded_flight_gate
from quadfdi.models.identify import identify_sim_paper
from quadfdi.models.pipeline import STEP_FEATURES, Pipeline
from quadfdi.models.residuals import FEATURES
from quadfdi.models.tick import Tick
from quadfdi.models.training import train
from quadfdi.sim.run import simulate
from quadfdi.sim.telemetry import flight_packets


def per_tick(repeat: int, n: int, fn) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", help="model directory (default: the committed default)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--train", action="store_true", help="also time a full training run (minutes)")
    args = ap.parse_args()
    bundle = Bundle.load(args.model)
    log = simulate(make_flight(42, Family.SINES, 600.0, None, None, 0.0).scenario)
    flight = Flight.from_log(log)
    ticks = [Tick(1, flight.t[k], flight.y[k], flight.gyro[k], flight.accel[k], flight.u[k], k == 0)
             for k in range(flight.n)]
    pipeline0 = Pipeline(bundle)
    feats = []

    def features() -> None:
        gen = pipeline0.residual_generator()
        feats.clear()
        feats.extend(f for f in map(gen.update, ticks) if f is not None)

    features()
    name = "features (HW + kinematic residuals)" if bundle.imu_lags == (0.0,) else \
        f"features (at {len(bundle.imu_lags)} IMU lags)"
    rows = [(name, per_tick(args.repeat, flight.n, features))]
    scaled = [bundle.scale(f) for f in feats]
    rows.append(("MLP (scale + predict_proba_one)", per_tick(args.repeat, len(feats), lambda: [
        bundle.mlp.predict_proba_one(x) for x in scaled])))
    probas = [bundle.mlp.predict_proba_one(x) for x in scaled]
    spec = recorded_flight_gate(bundle.info)
    if spec is not None:
        rows.append(("flight gate", per_tick(args.repeat, len(probas), lambda: [
            g.apply(p, x, frozenset()) for g in [FlightGate(spec, bundle.features, bundle.hw.rate_hz)]
            for p, x in zip(probas, scaled, strict=True)])))
    steps = [f[[FEATURES.index(name) for name in STEP_FEATURES]] for f in feats]  # as the pipeline passes them
    rows.append(("decider", per_tick(args.repeat, len(probas), lambda: [
        d.update(t.t, p, s) for d in [Decider(bundle.rule)] for t, p, s in zip(ticks, probas, steps, strict=False)])))
    parser = mavlink.MAVLink(None)
    msgs = [m for p in flight_packets(log) for m in parser.parse_buffer(p.data) or ()]
    rows.append(("pipeline, all messages of a tick",
                 per_tick(args.repeat, flight.n, lambda: Pipeline(bundle).run(msgs))))
    print(f"{'per tick (600 s at 10 Hz)':<38} {'us':>8}")
    for name, us in rows:
        print(f"{name:<38} {us:>8.1f}")
    print(f"{'features + MLP':<38} {rows[0][1] + rows[1][1]:>8.1f}   (issue budget 50 us)")
    t0 = time.perf_counter()
    identify_sim_paper()
    print(f"\n{'identify --sim-paper':<38} {time.perf_counter() - t0:>8.1f} s  (budget 120 s)")
    if args.train:
        t0 = time.perf_counter()
        train(workers=1)
        print(f"{'train (defaults, one worker)':<38} {time.perf_counter() - t0:>8.1f} s  (budget 900 s)")


if __name__ == "__main__":
    main()
