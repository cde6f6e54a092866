"""The settings a daemon ran with travel in its MCAP: `quadfdi replay RUN.mcap` rebuilds the very pipeline
the live run had, so a non-default setting gives the live events again without being repeated."""

from __future__ import annotations

import json
import socket
import threading
from pathlib import Path

from click.testing import CliRunner

from quadfdi.core.profile import Frame, InputSource
from quadfdi.daemon.cli import main
from quadfdi.daemon.config import DaemonConfig
from quadfdi.daemon.demo import demo_scenario
from quadfdi.daemon.mcap_log import CLASSIFICATION_TOPIC, mcap_metadata, read_mcap
from quadfdi.daemon.service import run_daemon
from quadfdi.models.detector import recorded_settings
from quadfdi.sim.run import simulate
from quadfdi.sim.stream import stream_live

#: Not the defaults: motor PWM read as a quad X (this simulator flies a plus: the inputs come out wrong, which
#: changes every tick's class probabilities, though the roll fault is still found), shorter gap and stale limits.
SETTINGS = {"inputs": "servo_output_raw", "frame": "x", "gap_s": 0.5, "stale_s": 0.3}


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _replay(source: Path, mcap: Path, *flags: str) -> tuple[list[dict], list[bytes]]:
    """The events of a CLI replay and the per-tick class probabilities it logged."""
    done = CliRunner().invoke(main, ["replay", str(source), "--mcap", str(mcap), *flags], catch_exceptions=False)
    assert done.exit_code == 0, done.output
    return [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")], _probabilities(mcap)


def _probabilities(mcap: Path) -> list[bytes]:
    return [bytes(m.data) for _, m in read_mcap(mcap, topics=(CLASSIFICATION_TOPIC,))]


def test_a_non_default_setting_survives_daemon_mcap_replay(tmp_path: Path) -> None:
    port = _free_port()
    cfg = DaemonConfig.defaults(listen=f"udpin:127.0.0.1:{port}", reply=False, mcap=str(tmp_path / "live.mcap"),
                                events=str(tmp_path / "live.jsonl"), **SETTINGS)
    stop, ready, result = threading.Event(), threading.Event(), {}
    worker = threading.Thread(target=lambda: result.setdefault(
        "stats", run_daemon(cfg, stop=stop, on_ready=lambda _link: ready.set())))
    worker.start()
    try:
        assert ready.wait(60)
        stream_live(simulate(demo_scenario(26.0)), f"udpout:127.0.0.1:{port}", speed=10.0,
                    tlog_path=tmp_path / "flight.tlog")
    finally:
        stop.set()
        worker.join(timeout=10)
    assert not worker.is_alive()
    live = [e.to_dict() for e in result["stats"].events]

    recorded = recorded_settings(mcap_metadata(tmp_path / "live.mcap"))
    profile = recorded["profile"]
    assert (profile["inputs"], profile["frame"], profile["gap_s"], profile["stale_s"]) == (
        InputSource.SERVO_OUTPUT_RAW, Frame.X, 0.5, 0.3)
    ticks = _probabilities(tmp_path / "live.mcap")
    assert live and len(ticks) > 100
    # the settings come from the MCAP: the same events, and every tick classified alike
    assert _replay(tmp_path / "live.mcap", tmp_path / "a.mcap") == (live, ticks)
    flags = [f"--{k.replace('_', '-')}={v}" for k, v in SETTINGS.items()]
    assert _replay(tmp_path / "flight.tlog", tmp_path / "b.mcap", *flags) == (live, ticks)  # given as flags
    assert recorded_settings(mcap_metadata(tmp_path / "b.mcap")) == recorded  # and recorded again
    _, default = _replay(tmp_path / "flight.tlog", tmp_path / "c.mcap")  # the defaults: the settings matter
    assert len(default) == len(ticks) and default != ticks
