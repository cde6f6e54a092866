"""End to end over real UDP on loopback: simulator -> daemon -> a pymavlink ground station.

The ground station must receive the CRITICAL STATUSTEXT naming the faulty sensor, from the
vehicle's sysid and component 191, within the models issue's detection delay; the same flight
replayed from the simulator's tlog and from the daemon's MCAP must give the live run's events.
"""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

from pymavlink import mavutil

from quadfdi.daemon.config import DaemonConfig
from quadfdi.daemon.demo import demo_scenario
from quadfdi.daemon.monitor import replay
from quadfdi.daemon.service import run_daemon
from quadfdi.daemon.sources import McapSource, TlogSource
from quadfdi.models.bundle import Bundle
from quadfdi.sim.run import simulate
from quadfdi.sim.stream import stream_live

SPEED = 10.0
#: The models issue's bar: p90 detection delay <= 1 s of flight time.
MAX_DELAY_S = 1.0


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ground_station(url: str, stop: threading.Event, got: list, ready: threading.Event) -> None:
    conn = mavutil.mavlink_connection(url)
    ready.set()
    try:
        while not stop.is_set():
            msg = conn.recv_match(blocking=True, timeout=0.1)
            if msg is not None and msg.get_type() in ("STATUSTEXT", "HEARTBEAT", "NAMED_VALUE_FLOAT"):
                got.append((time.monotonic(), msg))
    finally:
        conn.close()


def test_live_alert_reaches_a_ground_station_and_replays_match(tmp_path: Path) -> None:
    daemon_port, gcs_port = _free_port(), _free_port()
    scenario = demo_scenario(26.0)  # roll +0.1 at 20 s
    onset = scenario.faults[0].onset_s
    cfg = DaemonConfig.defaults(listen=f"udpin:127.0.0.1:{daemon_port}", alerts=[f"udpout:127.0.0.1:{gcs_port}"],
                                reply=False, mcap=str(tmp_path / "live.mcap"), events=str(tmp_path / "live.jsonl"))
    stop_daemon, stop_gcs, ready, gcs_ready = threading.Event(), threading.Event(), threading.Event(), threading.Event()
    got: list = []
    result: dict = {}
    gcs = threading.Thread(target=_ground_station, args=(f"udpin:127.0.0.1:{gcs_port}", stop_gcs, got, gcs_ready))
    gcs.start()
    worker = threading.Thread(target=lambda: result.setdefault(
        "stats", run_daemon(cfg, stop=stop_daemon, on_ready=lambda _l: ready.set())))
    worker.start()
    sent_at: dict[float, float] = {}
    try:
        assert ready.wait(60) and gcs_ready.wait(10)
        log = simulate(scenario)
        flown = stream_live(log, f"udpout:127.0.0.1:{daemon_port}", speed=SPEED, tlog_path=tmp_path / "flight.tlog",
                    on_sample=lambda t: sent_at.setdefault(round(t, 1), time.monotonic()))
        time.sleep(0.5)
    finally:
        stop_daemon.set()
        worker.join(timeout=10)
        stop_gcs.set()
        gcs.join(timeout=5)
    assert not worker.is_alive() and not gcs.is_alive()
    stats = result["stats"]
    assert not stats.errors
    assert stats.messages == flown.packets  # loopback: nothing lost

    texts = [(t, m) for t, m in got if m.get_type() == "STATUSTEXT"]
    critical = [(t, m) for t, m in texts if m.severity == mavutil.mavlink.MAV_SEVERITY_CRITICAL]
    assert critical, [m.text for _, m in texts]
    t_wall, first = critical[0]
    assert first.text.startswith("FDI: roll sensor fault (p=")
    assert (first.get_srcSystem(), first.get_srcComponent()) == (1, 191)
    # delivered within the detection delay (flight time, scaled by the replay speed) plus slack
    assert t_wall - sent_at[onset] <= MAX_DELAY_S / SPEED + 0.5
    beats = [m for _, m in got if m.get_type() == "HEARTBEAT"]
    assert beats and all(m.type == mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER for m in beats)
    assert {m.name for _, m in got if m.get_type() == "NAMED_VALUE_FLOAT"} == {"rz", "rroll", "rpitch", "ryaw"}

    live = [e.to_dict() for e in stats.events]
    assert live[0]["event"] == "fault_detected" and live[0]["fault"] == "roll"
    assert 0.0 <= live[0]["t"] - onset <= MAX_DELAY_S
    assert (tmp_path / "live.jsonl").read_text().count("\n") == len(live)
    bundle = Bundle.load()
    from_tlog = replay(bundle, TlogSource(tmp_path / "flight.tlog"))
    from_mcap = replay(bundle, McapSource(tmp_path / "live.mcap"))
    assert [e for v in from_tlog.vehicles.values() for e in v["events"]] == live
    assert [e for v in from_mcap.vehicles.values() for e in v["events"]] == live
    assert from_mcap.messages == stats.messages
