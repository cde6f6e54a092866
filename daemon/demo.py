"""`quadfdi demo`: the simulator streams a faulty flight over loopback UDP; a MAVLink listener
feeds what arrives to the detection pipeline (the default model) and prints, once per flight
second, what it receives and, as they happen, the faults it finds. (The full daemon, with
STATUSTEXT alerts and MCAP logging, replaces this listener in a later issue.)"""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import TextIO

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from quadfdi.models.bundle import Bundle
from quadfdi.models.decision import Event, EventKind
from quadfdi.models.pipeline import Pipeline
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import QUICK_REFERENCES, Scenario
from quadfdi.sim.stream import StreamResult, stream_live
from quadfdi.sim.telemetry import flight_packets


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


def describe(event: Event) -> str:
    """The line the demo prints for an event (the daemon's STATUSTEXT wording)."""
    if event.event is EventKind.FAULT_DETECTED:
        return f"FDI: {event.fault} sensor fault (p={event.confidence:.2f})"
    return f"FDI: {event.fault} sensor OK"


def _listen(url: str, stop: threading.Event, out: TextIO, pipeline: Pipeline) -> None:
    conn = mavutil.mavlink_connection(url)
    last_second = -1
    latest: dict[str, object] = {}
    try:
        while not stop.is_set():
            msg = conn.recv_match(blocking=True, timeout=0.2)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            for event in pipeline.feed(msg):
                out.write(f"t={event.t:6.1f}s  sys {event.sysid}  >>> {describe(event)}\n")
                out.flush()
            latest[msg.get_type()] = msg
            if msg.get_type() == "ATTITUDE" and msg.time_boot_ms // 1000 != last_second and "ALTITUDE" in latest:
                last_second = msg.time_boot_ms // 1000
                alt = latest["ALTITUDE"].altitude_relative
                controls = getattr(latest.get("ACTUATOR_CONTROL_TARGET"), "controls", [math.nan] * 4)
                out.write(f"t={msg.time_boot_ms / 1000:6.1f}s  sys {msg.get_srcSystem()}  z={alt:6.3f} m  "
                          f"roll={msg.roll:+.3f} pitch={msg.pitch:+.3f} yaw={msg.yaw:+.3f} rad  "
                          f"U_z={controls[3]:5.2f} N\n")
                out.flush()
    finally:
        conn.close()


def _warm_up(bundle: Bundle) -> None:
    """Run a short flight through a throwaway pipeline, so that compiling its kernels (seconds on a
    fresh checkout) happens before the stream starts rather than while packets pile up."""
    parser = mavlink.MAVLink(None)
    scenario = Scenario.from_dict({"duration_s": 12.0, "rate_hz": 10, "reference": QUICK_REFERENCES["hover"]})
    Pipeline(bundle).run(m for p in flight_packets(simulate(scenario)) for m in parser.parse_buffer(p.data) or ())


def run_demo(speed: float, duration: float, port: int, tlog: Path, out: TextIO) -> StreamResult:
    """Fly the demo scenario live to 127.0.0.1:port, printing what the listener receives."""
    scenario = demo_scenario(duration)
    out.write(f"simulator -> udp 127.0.0.1:{port}; faults: "
              + ", ".join(f"{f.sensor} {f.kind.value} {f.magnitude:+g} at {f.onset_s:g} s" for f in scenario.faults)
              + "\n")
    stop = threading.Event()
    bundle = Bundle.load()
    _warm_up(bundle)
    pipeline = Pipeline(bundle)
    listener = threading.Thread(target=_listen, args=(f"udpin:127.0.0.1:{port}", stop, out, pipeline), daemon=True)
    listener.start()
    try:
        return stream_live(simulate(scenario), f"udpout:127.0.0.1:{port}", speed=speed, tlog_path=tlog)
    finally:
        stop.set()
        listener.join(timeout=2.0)
