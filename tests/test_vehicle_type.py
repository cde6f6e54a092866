"""The model is for quadrotors: a vehicle whose autopilot's HEARTBEAT names another MAV_TYPE gets no
classification, so no fault, and the reason "vehicle type SUBMARINE"; HEARTBEATs of ground stations,
companion computers and cameras (MAV_AUTOPILOT_INVALID) say nothing about the vehicle."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from flights import REAL_LOGS, heartbeat, messages, write
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.daemon.cli import main
from quadfdi.daemon.demo import demo_scenario
from quadfdi.daemon.mcap_log import read_mcap
from quadfdi.daemon.monitor import replay
from quadfdi.daemon.sources import MemorySource
from quadfdi.models.bundle import Bundle
from quadfdi.sim.run import FlightLog, simulate

ARDUSUB = REAL_LOGS / "ardusub_small.tlog"


@pytest.fixture(scope="module")
def flight() -> FlightLog:
    return simulate(demo_scenario(26.0))  # roll +0.1 at 20 s; HEARTBEAT MAV_TYPE_QUADROTOR every second


def _as_type(mav_type: int):
    return lambda t, msg: (heartbeat(mav_type, msg.autopilot),) if msg.get_type() == "HEARTBEAT" else (msg,)


def _replay_cli(path: Path, tmp_path: Path):
    result = CliRunner().invoke(main, ["replay", str(path), "--json", "--events", str(tmp_path / "e.jsonl"),
                                       "--mcap", str(tmp_path / "r.mcap")], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result, json.loads(result.stdout)


def test_the_model_is_for_quadrotors_only() -> None:
    from quadfdi.models.pipeline import VEHICLE_TYPES, vehicle_type_name

    assert VEHICLE_TYPES == {mavlink.MAV_TYPE_QUADROTOR}
    assert (vehicle_type_name(12), vehicle_type_name(2), vehicle_type_name(250)) == ("SUBMARINE", "QUADROTOR", "250")


def test_a_simulated_flight_sent_as_a_submarine_raises_no_fault_and_says_why(flight: FlightLog,
                                                                            tmp_path: Path) -> None:
    path = write(messages(flight, _as_type(mavlink.MAV_TYPE_SUBMARINE)), tmp_path / "sub.tlog")
    result, summary = _replay_cli(path, tmp_path)
    assert summary["faults_found"] == [] and (tmp_path / "e.jsonl").read_text() == ""
    assert summary["vehicles"]["1"]["not_applicable"] == "vehicle type SUBMARINE"
    assert summary["vehicles"]["1"]["classified"] == 0
    assert "sysid 1: model does not apply: vehicle type SUBMARINE" in result.stderr
    alerts = [json.loads(m.data)["message"] for c, m in read_mcap(tmp_path / "r.mcap") if c.topic == "/fdi/alerts"]
    assert alerts == ["FDI: not monitoring sys 1: type SUBMARINE"]


@pytest.mark.parametrize("mav_type", [mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_TYPE_FIXED_WING])
def test_other_airframes_are_refused_too(flight: FlightLog, mav_type: int) -> None:
    summary = replay(Bundle.load(), MemorySource(messages(flight, _as_type(mav_type))))
    assert summary.faults_found() == []
    assert summary.vehicles[1]["not_applicable"] == f"vehicle type {mavlink.enums['MAV_TYPE'][mav_type].name[9:]}"


def test_heartbeats_that_are_not_the_autopilots_say_nothing_about_the_vehicle(flight: FlightLog) -> None:
    others = (heartbeat(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, sysid=255, compid=190),
              heartbeat(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, compid=191),  # us
              heartbeat(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_INVALID, compid=194),
              heartbeat(mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID, compid=100),
              # a gimbal of the vehicle's own that names an autopilot, from its own component
              heartbeat(mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_AUTOPILOT_GENERIC, compid=154))
    summary = replay(Bundle.load(), MemorySource(messages(
        flight, lambda t, msg: (msg, *others) if msg.get_type() == "HEARTBEAT" else (msg,))))
    assert [(s, f) for s, f, _ in summary.faults_found()] == [(1, "roll")]
    assert summary.vehicles[1]["not_applicable"] is None and set(summary.vehicles) == {1}


def test_a_vehicle_that_sends_no_heartbeat_is_watched_as_before(flight: FlightLog) -> None:
    summary = replay(Bundle.load(), MemorySource(messages(
        flight, lambda t, msg: () if msg.get_type() == "HEARTBEAT" else (msg,))))
    assert [(s, f) for s, f, _ in summary.faults_found()] == [(1, "roll")]


@pytest.mark.skipif(not ARDUSUB.is_file(), reason=f"real log not found: {ARDUSUB}")
def test_the_real_ardusub_dive_is_a_submarine(tmp_path: Path) -> None:
    result, summary = _replay_cli(ARDUSUB, tmp_path)
    assert summary["faults_found"] == [] and summary["vehicles"]["1"]["not_applicable"] == "vehicle type SUBMARINE"
    assert "sysid 1: model does not apply: vehicle type SUBMARINE" in result.stderr
    records = [(c.topic, json.loads(m.data)) for c, m in read_mcap(tmp_path / "r.mcap")
               if c.topic in ("/fdi/alerts", "/fdi/state")]
    assert [r["message"] for topic, r in records if topic == "/fdi/alerts"] == [
        "FDI: not monitoring sys 1: type SUBMARINE"]
    reasons = [r["reason"] for topic, r in records if topic == "/fdi/state"]
    # the first tick comes before the autopilot's first HEARTBEAT: until that, the vehicle is judged on its data
    assert reasons[0].startswith("no control inputs") and set(reasons[1:]) == {"vehicle type SUBMARINE"}


def _as_autopilot(autopilot: int):
    return lambda t, msg: (heartbeat(msg.type, autopilot),) if msg.get_type() == "HEARTBEAT" else (msg,)


def test_a_vehicle_on_another_autopilot_than_the_models_is_not_classified(flight: FlightLog, tmp_path: Path) -> None:
    """The default model was made from this project's simulator (HEARTBEAT autopilot GENERIC): the very same
    flight sent as an ArduPilot vehicle is not classified, so the simulator's model cannot raise false faults on
    an ArduPilot copter whose telemetry happens to fit its messages."""
    path = write(messages(flight, _as_autopilot(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)), tmp_path / "ap.tlog")
    result, summary = _replay_cli(path, tmp_path)
    assert summary["faults_found"] == [] and summary["vehicles"]["1"]["classified"] == 0
    assert summary["vehicles"]["1"]["not_applicable"].startswith(
        "autopilot ARDUPILOTMEGA: the model was made for this project's simulator")
    alerts = [json.loads(m.data)["message"] for c, m in read_mcap(tmp_path / "r.mcap") if c.topic == "/fdi/alerts"]
    assert alerts == ["FDI: not monitoring sys 1: autopilot ARDUPILOTMEGA"]
    generic = write(messages(flight, _as_autopilot(mavlink.MAV_AUTOPILOT_GENERIC)), tmp_path / "generic.tlog")
    assert [f["fault"] for f in _replay_cli(generic, tmp_path)[1]["faults_found"]] == ["roll"]
