"""Simulator speed: simulated seconds per wall second on one core.

Rows: the 600 s paper flight (eq. 26) at 10 Hz and at 50 Hz, flown alone, then flown and encoded
to a .tlog (pymavlink packing included); last, a batch of flights one after another, reported as
flights per second. Compilation is done (and cached) before timing.

    python bench/sim_speed.py [--batch 100] [--batch-duration 600] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from quadfdi.sim.run import internal_steps, simulate
from quadfdi.sim.scenario import Scenario
from quadfdi.sim.stream import write_tlog


def paper(rate: float, duration: float = 600.0, seed: int = 0) -> Scenario:
    return Scenario.from_dict({"duration_s": duration, "rate_hz": rate, "seed": seed, "reference": {"kind": "paper"},
                               "noise_std": {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003},
                               "wind": {"force_std_n": 0.2, "torque_std_nm": 0.002}})


def best_of(repeat: int, fn) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=100, help="flights in the batch row (default 100)")
    ap.add_argument("--batch-duration", type=float, default=600.0, help="length of each batch flight, s")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs per row")
    args = ap.parse_args()
    simulate(paper(10, 1.0))  # compile (or load the cache) outside the timings
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for rate in (10, 50):
            sc = paper(rate)
            wall = best_of(args.repeat, lambda sc=sc: simulate(sc))
            rows.append((f"paper 600 s @ {rate} Hz, simulate", internal_steps(rate) * rate * 600, wall))
            wall = best_of(args.repeat, lambda sc=sc: write_tlog(simulate(sc), Path(tmp) / "bench.tlog"))
            rows.append((f"paper 600 s @ {rate} Hz, simulate + tlog", internal_steps(rate) * rate * 600, wall))
        flights = [paper(10, args.batch_duration, seed=i) for i in range(args.batch)]
        t0 = time.perf_counter()
        for sc in flights:
            simulate(sc)
        batch_wall = time.perf_counter() - t0
    total = args.batch * args.batch_duration
    rows.append((f"batch of {args.batch} x {args.batch_duration:g} s @ 10 Hz", internal_steps(10) * 10 * total,
                 batch_wall))
    print(f"cpu: {os.cpu_count()} cores visible, one used; RK4 step {1000 / (internal_steps(10) * 10):.0f} ms")
    print(f"{'case':<42} {'RK4 steps/s':>12} {'wall s':>9} {'x real time':>12}")
    for name, steps, wall in rows:
        simulated = total if name.startswith("batch") else 600.0
        print(f"{name:<42} {steps / wall:>12.3g} {wall:>9.3f} {simulated / wall:>12.0f}")
    print(f"batch: {args.batch / batch_wall:.2f} flights/s")


if __name__ == "__main__":
    main()
