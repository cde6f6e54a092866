"""`quadfdi demo`: the whole product on loopback. The simulator flies a faulty flight in real time
to the daemon, which sends its STATUSTEXT alerts to the alert display; the daemon writes an MCAP and
the simulator a tlog, and the demo ends by itself after the flight.

    simulator --udp 127.0.0.1:PORT--> daemon --alerts udp 127.0.0.1:PORT+1--> alert display
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import TextIO

from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import QUICK_REFERENCES, Scenario
from quadfdi.sim.stream import StreamResult, stream_live

from .alerts_display import run_alerts
from .config import DaemonConfig
from .service import DaemonStats, run_daemon

#: How long after the last packet the daemon and the display keep running (late alerts).
LINGER_S = 1.0
READY_TIMEOUT_S = 60.0


def demo_scenario(duration: float) -> Scenario:
    """A noisy, windy sines flight with a roll fault at 20 s and a yaw fault at 40 s."""
    return Scenario.from_dict({
        "duration_s": duration, "rate_hz": 10, "seed": 7, "reference": QUICK_REFERENCES["sines"],
        "noise_std": {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003},
        "wind": {"force_std_n": 0.2, "torque_std_nm": 0.002, "corr_time_s": 2.0},
        "faults": [f for f in ({"sensor": "roll", "kind": "abrupt", "onset_s": 20.0, "magnitude": 0.1},
                               {"sensor": "yaw", "kind": "abrupt", "onset_s": 40.0, "magnitude": -0.15})
                   if f["onset_s"] < duration],
    }, source="demo")


def run_demo(speed: float, duration: float, port: int, tlog: Path, mcap: Path | str, out: TextIO,
             color: bool = False) -> tuple[StreamResult, DaemonStats]:
    """Fly the demo scenario live through the daemon to the alert display; both print to `out`."""
    scenario = demo_scenario(duration)
    out.write(f"demo: simulator -> daemon udp 127.0.0.1:{port} -> alert display udp 127.0.0.1:{port + 1}; "
              "faults: " + ", ".join(f"{f.sensor} {f.kind.value} {f.magnitude:+g} at {f.onset_s:g} s"
                                     for f in scenario.faults) + "\n")
    stop_display, stop_daemon, ready = threading.Event(), threading.Event(), threading.Event()
    display = threading.Thread(target=run_alerts, args=(f"udpin:127.0.0.1:{port + 1}", out, stop_display, color),
                               daemon=True)
    display.start()
    cfg = DaemonConfig.defaults(listen=f"udpin:127.0.0.1:{port}", alerts=[f"udpout:127.0.0.1:{port + 1}"],
                                reply=False, mcap=str(mcap))
    result: dict[str, DaemonStats] = {}

    def daemon() -> None:
        result["stats"] = run_daemon(cfg, stop=stop_daemon, out=_Prefixed(out, "daemon event: "),
                                     on_ready=lambda _link: ready.set())

    worker = threading.Thread(target=daemon, daemon=True)
    worker.start()
    try:
        if not ready.wait(READY_TIMEOUT_S):
            raise RuntimeError("the daemon did not start")
        flown = stream_live(simulate(scenario), f"udpout:127.0.0.1:{port}", speed=speed, tlog_path=tlog)
        time.sleep(LINGER_S)
    finally:
        stop_daemon.set()
        worker.join(timeout=10.0)
        stop_display.set()
        display.join(timeout=5.0)
    return flown, result.get("stats", DaemonStats())


class _Prefixed:
    """A text sink that prefixes each line (the daemon's JSON events among the display's lines)."""

    def __init__(self, out: TextIO, prefix: str) -> None:
        self.out, self.prefix = out, prefix

    def write(self, text: str) -> int:
        return self.out.write("".join(self.prefix + line for line in text.splitlines(keepends=True)))

    def flush(self) -> None:
        self.out.flush()
