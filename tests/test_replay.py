"""`quadfdi replay`: events as JSON lines from a recorded flight; clear refusals; real logs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from quadfdi.daemon.cli import main
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import Scenario
from quadfdi.sim.stream import write_tlog

REAL_LOGS = Path(__file__).resolve().parents[1].parent / "shared" / "reallogs"
EXAMPLE = {"duration_s": 50, "rate_hz": 10, "seed": 3, "reference": {
    "kind": "sines", "amplitude": [1.0, 0.5, 0.5, 0.8], "period_s": [40, 55, 35, 60], "phase": [0, 1.0, 2.0, 0.5],
    "offset": [2.0, 0, 0, 0]}, "noise_std": {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003},
    "wind": {"force_std_n": 0.2, "torque_std_nm": 0.002, "corr_time_s": 2.0}}


def tlog(tmp_path: Path, faults: list) -> Path:
    path = tmp_path / "flight.tlog"
    write_tlog(simulate(Scenario.from_dict({**EXAMPLE, "faults": faults})), path)
    return path


def run(*args: str):
    return CliRunner().invoke(main, ["replay", *args], catch_exceptions=False)


def test_a_roll_fault_comes_out_as_one_json_event_line(tmp_path: Path):
    result = run(str(tlog(tmp_path, [{"sensor": "roll", "kind": "abrupt", "onset_s": 30.0, "magnitude": 0.1}])),
                 "--mcap", str(tmp_path / "logs") + "/")
    assert result.exit_code == 0, result.output
    events = [json.loads(line) for line in result.stdout.splitlines()]
    assert [(e["event"], e["fault"], e["sysid"]) for e in events] == [("fault_detected", "roll", 1)]
    assert set(events[0]) == {"t", "sysid", "event", "fault", "confidence"}
    assert 30.0 <= events[0]["t"] <= 31.0 and 0.9 <= events[0]["confidence"] <= 1.0
    assert "faults found" in result.stderr and "roll at" in result.stderr
    (mcap,) = (tmp_path / "logs").glob("quadfdi-*.mcap")
    again = run(str(mcap))
    assert again.exit_code == 0 and again.stdout == result.stdout


def test_events_file_and_json_summary(tmp_path: Path):
    out = tmp_path / "events.jsonl"
    result = run(str(tlog(tmp_path, [])), "--events", str(out), "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["faults_found"] == [] and summary["vehicles"]["1"]["ticks"] == 500
    assert summary["vehicles"]["1"]["not_applicable"] is None
    assert out.read_text() == ""


def test_a_scenario_file_is_flown_in_process_and_replays_like_its_tlog(tmp_path: Path, example_file: Path):
    flown = run(str(example_file))
    assert flown.exit_code == 0, flown.output
    write_tlog(simulate(Scenario.from_dict(json.loads(example_file.read_text()))), tmp_path / "same.tlog")
    from_tlog = run(str(tmp_path / "same.tlog"))
    assert flown.stdout == from_tlog.stdout and '"fault":"roll"' in flown.stdout


@pytest.mark.parametrize("content", [b"", b"hello, not a log\n", bytes(range(256)) * 10])
def test_unreadable_files_exit_2_with_one_line(tmp_path: Path, content: bytes):
    path = tmp_path / "bad.tlog"
    path.write_bytes(content)
    result = run(str(path))
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert result.stderr.count("quadfdi: error:") == 1 and "bad.tlog" in result.stderr


def test_a_corrupt_model_is_refused(tmp_path: Path):
    model = tmp_path / "model"
    model.mkdir()
    (model / "manifest.json").write_text("{}")
    result = run(str(tlog(tmp_path, [])), "--model", str(model))
    assert result.exit_code == 2 and "model format" in result.stderr


def _real_logs() -> list[Path]:
    return sorted(REAL_LOGS.glob("*.tlog")) if REAL_LOGS.is_dir() else []


@pytest.mark.skipif(not _real_logs(), reason=f"real logs not found at {REAL_LOGS}")
@pytest.mark.parametrize("path", _real_logs(), ids=lambda p: p.name)
def test_every_real_log_replays_without_a_fault_and_says_why(path: Path, tmp_path: Path):
    result = run(str(path), "--events", str(tmp_path / "e.jsonl"), "--json", "--mcap", str(tmp_path / "run.mcap"))
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["faults_found"] == []
    assert "model does not apply" in result.stderr or "nothing to check" in result.stderr
    # the replay's MCAP holds every message of the log, byte for byte: replaying it says the same
    again = run(str(tmp_path / "run.mcap"), "--events", str(tmp_path / "e2.jsonl"), "--json")
    assert again.exit_code == 0, again.output
    assert json.loads(again.stdout)["vehicles"] == summary["vehicles"]
    assert json.loads(again.stdout)["messages"] == summary["messages"]
