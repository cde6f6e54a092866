"""Soak: many vehicles at 50 Hz with packet loss for a long time; the daemon must not crash, its
memory must stay flat, and its MCAP must hold every message it received.

The daemon runs as its own process (`quadfdi daemon --mcap`), fed over loopback UDP in real time
by this script: `--vehicles` copies (sysids 1..N) of a fault-free 50 Hz simulator flight, each
packet dropped with probability `--loss`. Resident memory (VmRSS) is sampled every `--sample-s`.

    python bench/soak.py                      # 10 vehicles x 50 Hz, 10 minutes, 5 % loss
    python bench/soak.py --seconds 30         # the short run CI makes (tests/test_soak.py)

Rows: packets sent / dropped on purpose; messages the daemon received (= sent - dropped when
loopback lost nothing); messages in its MCAP (/mavlink/raw, must equal received); RSS at start
(once ready), at the end, and its growth over the second half (flat: a leak grows linearly).
Exit status 1 when any check fails.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from quadfdi.daemon.mcap_log import read_mcap
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import QUICK_REFERENCES, Scenario
from quadfdi.sim.telemetry import flight_packets

QUADFDI = str(Path(sys.executable).parent / "quadfdi")


def rss_kib(pid: int) -> int:
    """Resident set size of a process, KiB (Linux /proc)."""
    match = re.search(r"VmRSS:\s+(\d+)", Path(f"/proc/{pid}/status").read_text())
    return int(match.group(1)) if match else 0


def start_daemon(mcap: Path) -> tuple[subprocess.Popen, int]:
    """`quadfdi daemon` on a free loopback port; returns once it says it is listening."""
    proc = subprocess.Popen([QUADFDI, "daemon", "--listen", "udpin:127.0.0.1:0", "--mcap", str(mcap),
                             "--no-reply", "--events", os.devnull], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True)
    sel = selectors.DefaultSelector()
    sel.register(proc.stderr, selectors.EVENT_READ)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if sel.select(timeout=1.0):
            line = proc.stderr.readline()
            if "listening on udpin:127.0.0.1:" in line:
                return proc, int(line.split("udpin:127.0.0.1:")[1].split()[0].rstrip(","))
    proc.kill()
    raise SystemExit(f"soak: the daemon did not start: {proc.communicate(timeout=10)[1]}")


def soak(vehicles: int, seconds: float, loss: float, sample_s: float, seed: int = 1) -> dict:
    """Run the soak; the figures of the table as a dict (see the module docstring)."""
    scenario = Scenario.from_dict({"duration_s": seconds + 1.0, "rate_hz": 50, "seed": seed,
                                   "reference": QUICK_REFERENCES["sines"],
                                   "noise_std": {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003},
                                   "wind": {"force_std_n": 0.2, "torque_std_nm": 0.002, "corr_time_s": 2.0}})
    log = simulate(scenario)
    streams = [list(flight_packets(log, sysid)) for sysid in range(1, vehicles + 1)]
    # one time-ordered schedule of (t, data) for all vehicles
    schedule = sorted(((p.t, i, p.data) for i, stream in enumerate(streams) for p in stream), key=lambda x: x[:2])
    rng = random.Random(seed)
    with tempfile.TemporaryDirectory() as tmp:
        mcap = Path(tmp) / "soak.mcap"
        proc, port = start_daemon(mcap)
        rss = [(0.0, rss_kib(proc.pid))]
        sent = dropped = 0
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            start = next_sample = time.monotonic()
            for t, _i, data in schedule:
                if t > seconds:
                    break
                delay = start + t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                if rng.random() < loss:
                    dropped += 1
                    continue
                tx.sendto(data, ("127.0.0.1", port))
                sent += 1
                if time.monotonic() >= next_sample:
                    rss.append((time.monotonic() - start, rss_kib(proc.pid)))
                    next_sample += sample_s
            wall = time.monotonic() - start
        time.sleep(1.0)
        rss.append((wall, rss_kib(proc.pid)))
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        match = re.search(r"stopped after (\d+) messages", err)
        received = int(match.group(1)) if match else -1
        in_mcap = sum(1 for ch, _m in read_mcap(mcap) if ch.topic == "/mavlink/raw")
    half = [kib for t, kib in rss if t >= wall / 2]
    return {"vehicles": vehicles, "rate_hz": 50, "seconds": round(wall, 1), "loss": loss,
            "packets_offered": sent + dropped, "dropped_on_purpose": dropped, "sent": sent, "received": received,
            "in_mcap": in_mcap, "exit_code": proc.returncode, "rss_start_kib": rss[0][1], "rss_end_kib": rss[-1][1],
            "rss_growth_second_half_kib": (half[-1] - half[0]) if len(half) > 1 else 0,
            "rss_samples": rss}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=10)
    parser.add_argument("--seconds", type=float, default=600.0)
    parser.add_argument("--loss", type=float, default=0.05)
    parser.add_argument("--sample-s", type=float, default=10.0)
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args()
    r = soak(args.vehicles, args.seconds, args.loss, args.sample_s)
    checks = {"no crash (exit 0 on SIGTERM)": r["exit_code"] == 0,
              "nothing lost on loopback (received = sent)": r["received"] == r["sent"],
              "every received message in the MCAP": r["in_mcap"] == r["received"],
              "memory flat (< 5 MiB growth over the second half)": r["rss_growth_second_half_kib"] < 5 * 1024}
    if args.json:
        print(json.dumps({**r, "checks": checks}))
    else:
        print(f"soak: {r['vehicles']} vehicles x {r['rate_hz']} Hz for {r['seconds']} s, {100 * r['loss']:g} % loss")
        for key in ("packets_offered", "dropped_on_purpose", "sent", "received", "in_mcap", "rss_start_kib",
                    "rss_end_kib", "rss_growth_second_half_kib"):
            print(f"  {key:<28} {r[key]:>12}")
        for name, ok in checks.items():
            print(f"  {'ok  ' if ok else 'FAIL'} {name}")
    sys.exit(0 if all(checks.values()) else 1)


if __name__ == "__main__":
    main()
