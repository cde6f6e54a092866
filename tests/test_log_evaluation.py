"""`quadfdi evaluate --logs DIR`: the scoring of recorded flights against truth files (synthetic events, exact
figures), ArduPilot's own detection read from a tlog (checked against the SITL truth files' `ardupilot`
section), the CLI's errors, and end to end over a folder of one simulated and one SITL flight."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from click.testing import CliRunner
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from conftest import EXAMPLE_SCENARIO
from quadfdi.daemon.cli import main
from quadfdi.daemon.log_evaluation import AUTOPILOT_MESSAGES, read_truth
from quadfdi.daemon.sources import open_source
from quadfdi.models.errors import DataError
from quadfdi.models.log_evaluation import (
    NOISE_FLOORS,
    TRUTH_SCHEMA,
    Detection,
    FlightTruth,
    LogEvaluationReport,
    NoiseFloor,
    ardupilot_detection,
    parse_floor,
    score_flight,
)
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import Scenario
from quadfdi.sim.stream import write_tlog

SITL_LOGS = Path(__file__).resolve().parents[1].parent / "shared" / "sitl-logs"
needs_sitl = pytest.mark.skipif(not (SITL_LOGS / "faults").is_dir(),
                                reason=f"the ArduPilot SITL logs are not at {SITL_LOGS}")


def run(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def truth(name: str, cls: str | None = None, onset: float = 100.0, end: float | None = None,
          takeoff: float = 40.0, touchdown: float = 160.0, log_s: float = 170.0, measured: dict | None = None,
          visible: bool | None = True, mapping: str = "m", boot_us: int = 0, unix_us: int = 1_700_000_000_000_000,
          kind: str = "abrupt", exceeds: dict | None = None) -> dict:
    """A minimal truth document of the SITL schema; times in t_s (s since the first packet)."""
    def ms(t_s: float) -> int:
        return round((t_s * 1e6 + boot_us) / 1000)
    fault = None
    if cls is not None:
        fault = {"class": cls, "kind": kind, "mapping": mapping, "size": {"value": 1.5, "unit": "m (uniform +-)"},
                 "onset": {"time_boot_ms": ms(onset), "t_s": onset},
                 "end": None if end is None else {"time_boot_ms": ms(end), "t_s": end},
                 "measured_error": {k: {"max_abs_minus_baseline": v, "first_exceeds_s": (exceeds or {}).get(k)}
                                    for k, v in (measured or {}).items()},
                 "effect": None if cls == "other" else {"visible_in_estimate": visible}}
    return {"schema": TRUTH_SCHEMA, "name": name,
            "tlog_info": {"first_packet_boot_us": boot_us, "first_packet_unix_us": unix_us, "duration_s": log_s},
            "flight": {"takeoff_ms": ms(takeoff), "touchdown_ms": ms(touchdown)}, "fault": fault}


def flight(data: dict) -> FlightTruth:
    return FlightTruth.from_dict(data)


# -- the truth file and its clock ----------------------------------------------------------------

def test_truth_times_are_seconds_since_the_first_packet() -> None:
    t = flight(truth("f1", "roll", onset=100.0, end=130.0, takeoff=40.0, touchdown=160.0, boot_us=2000))
    assert (t.cls, t.onset_s, t.end_s, t.size) == ("roll", 100.0, 130.0, "1.5 m")
    assert t.takeoff_s == pytest.approx(40.0) and t.touchdown_s == pytest.approx(160.0)
    assert t.t_s(100.002) == pytest.approx(100.0)  # an event's t is time_boot_ms / 1000
    assert t.window_end() == 140.0 and t.window_end(grace_s=50.0) == 170.0  # clearing + grace, within the log
    assert flight(truth("f2", "roll", end=None)).window_end() == 170.0


def test_a_document_of_another_schema_is_refused_with_its_name() -> None:
    with pytest.raises(DataError, match=r"x\.truth\.json: not a truth file of schema quadfdi-sitl-truth/1"):
        FlightTruth.from_dict({"sysid": 1, "faults": []}, "x.truth.json")  # what `quadfdi sim` writes
    damaged = truth("f1", "roll")
    del damaged["flight"]["takeoff_ms"]
    with pytest.raises(DataError, match="lacks or has a bad 'takeoff_ms'"):
        FlightTruth.from_dict(damaged, "f1.truth.json")


# -- scoring one flight --------------------------------------------------------------------------

def test_the_first_detection_after_onset_isolates_with_its_delay() -> None:
    t = flight(truth("f1", "roll", onset=100.0, measured={"roll_err_deg": 2.5}))
    score = score_flight(t, [Detection("roll", 101.5), Detection("z", 103.0)])
    assert (score.isolated, score.delay_s, score.wrong_class, score.false_alarms) == (True, 1.5, 1, 0)
    assert (score.measured, score.above_floor, score.fault_free_s) == (2.5, True, 60.0)
    assert score.ours() == "roll +1.5 s"


def test_another_class_first_is_wrong_and_a_detection_before_onset_a_false_alarm() -> None:
    t = flight(truth("f1", "pitch", onset=100.0, measured={"pitch_err_deg": 0.8}))
    score = score_flight(t, [Detection("yaw", 90.0), Detection("z", 100.0), Detection("pitch", 102.0)])
    assert (score.isolated, score.delay_s, score.wrong_class, score.false_alarms) == (False, None, 1, 1)
    assert score.above_floor is False  # 0.8 deg is under the 1 deg floor
    assert score.ours() == "z +0.0 s (wrong); 1 before onset"


def test_a_detection_after_the_clearing_and_grace_belongs_to_no_fault() -> None:
    t = flight(truth("f1", "z", onset=100.0, end=130.0))
    late = score_flight(t, [Detection("z", 140.5)])
    assert (late.isolated, late.first, late.claimed, late.false_alarms) == (False, None, False, 0)
    assert score_flight(t, [Detection("z", 139.0)]).delay_s == 39.0


def test_a_healthy_flight_counts_every_detection_over_its_airborne_time() -> None:
    score = score_flight(flight(truth("h1", takeoff=40.0, touchdown=220.0)), [Detection("z", 50), Detection("yaw", 60)])
    assert (score.false_alarms, score.fault_free_s, score.isolated, score.ardupilot) == (2, 180.0, False, None)
    assert score.ours() == "2 false alarms"


def test_a_noise_floor_is_a_parameter_per_class() -> None:
    t = flight(truth("f1", "z", measured={"alt_err_m": 0.2, "baro1_alt_err_m": 1.4}))
    assert score_flight(t, []).above_floor is False  # the EKF altitude error is under 0.5 m
    baro = {**NOISE_FLOORS, "z": NoiseFloor("baro1_alt_err_m", 0.5)}
    assert score_flight(t, [], floors=baro).above_floor is True
    assert parse_floor("z=baro1_alt_err_m:0.5") == ("z", NoiseFloor("baro1_alt_err_m", 0.5))
    for bad in ("z=0.5", "x=alt_err_m:1", "z=alt_err_m:nan", "roll"):
        with pytest.raises(DataError, match="expected CLASS=SIGNAL:VALUE"):
            parse_floor(bad)


def test_the_delay_is_also_measured_from_when_the_error_reached_the_floor() -> None:
    # the truth records when the error first exceeded fixed thresholds; a floor between two of them takes the lower
    t = flight(truth("f1", "yaw", onset=100.0, measured={"yaw_err_deg": 12.0},
                     exceeds={"yaw_err_deg": {"2": 4.0, "5": 9.0, "10": None}}))
    assert t.reached_s(NoiseFloor("yaw_err_deg", 3.0)) == 4.0 and t.reached_s(NoiseFloor("yaw_err_deg", 5.0)) == 9.0
    assert t.reached_s(NoiseFloor("yaw_err_deg", 1.0)) is None and t.reached_s(NoiseFloor("other", 3.0)) is None
    score = score_flight(t, [Detection("yaw", 106.5)])
    assert (score.delay_s, score.reached_s, score.after_floor_s) == (6.5, 4.0, 2.5)
    early = score_flight(t, [Detection("yaw", 101.0)])
    assert early.after_floor_s == -3.0  # found before the estimate's error reached the floor
    assert score_flight(t, [Detection("z", 101.0)]).after_floor_s is None


def test_the_default_floors_are_the_truth_files_visibility_thresholds() -> None:
    assert {c: (f.signal, f.floor) for c, f in NOISE_FLOORS.items()} == {
        "z": ("alt_err_m", 0.5), "roll": ("roll_err_deg", 1.0), "pitch": ("pitch_err_deg", 1.0),
        "yaw": ("yaw_err_deg", 3.0)}


# -- the report over flights ---------------------------------------------------------------------

def _report() -> LogEvaluationReport:
    flights = [
        (truth("f1", "roll", onset=100, measured={"roll_err_deg": 2.0}, mapping="acc_trim"), [Detection("roll", 101)]),
        (truth("f2", "roll", onset=100, measured={"roll_err_deg": 1.5}, mapping="gyro_bias", kind="drift",
               exceeds={"roll_err_deg": {"1": 2.5, "2": None}}), [Detection("roll", 104)]),
        (truth("f3", "roll", onset=100, measured={"roll_err_deg": 0.5}, mapping="gyro_bias", visible=False), []),
        (truth("f4", "z", onset=70, takeoff=40, measured={"alt_err_m": 4.0}), [Detection("yaw", 60),
                                                                               Detection("z", 72)]),
        (truth("f5", "other", onset=100), [Detection("z", 110)]),
        (truth("f6", "other", onset=100), []),
        (truth("h1", takeoff=0, touchdown=3600), [Detection("z", 10)]),
        (truth("h2", takeoff=0, touchdown=3600), []),
    ]
    scores = [score_flight(flight(t), d) for t, d in flights]
    scores.append(score_flight(flight(truth("h3")), [], not_applicable="autopilot ARDUPILOTMEGA: not this model's"))
    return LogEvaluationReport(scores, "mymodel")


def test_the_summary_gives_the_suites_figures_over_the_flights_the_model_applies_to() -> None:
    s = _report().summary
    assert (s["flights"], s["scored"]) == (9, 8)
    assert s["not_applicable"] == {"h3": "autopilot ARDUPILOTMEGA: not this model's"}
    iso = s["isolation"]
    after = {"median": 1.5, "flights": 1}  # f2 found 4 s after onset, 1.5 s after its error reached 1 deg
    assert (iso["flights"], iso["isolated"], iso["rate"], iso["delay_s"]) == (
        4, 3, 0.75, {"median": 2.0, "max": 4.0, "after_floor": after})
    assert iso["above_floor"] == {"flights": 3, "isolated": 3, "rate": 1.0,
                                  "delay_s": {"median": 2.0, "max": 4.0, "after_floor": after}}
    assert s["isolation_by_class"]["roll"]["rate"] == round(2 / 3, 4)
    assert s["isolation_by_class"]["roll"]["above_floor"]["rate"] == 1.0
    assert list(s["isolation_by_mapping"]) == ["z/m", "roll/acc_trim", "roll/gyro_bias"]
    assert s["isolation_by_mapping"]["roll/gyro_bias"]["rate"] == 0.5
    assert {k: v["rate"] for k, v in s["isolation_by_kind"].items()} == {"abrupt": round(2 / 3, 4), "drift": 1.0}
    fa = s["false_alarms"]
    assert fa["healthy"] == {"alarms": 1, "hours": 2.0, "per_hour": 0.5}
    # before onset: 60 s of each of f1-f3, f5, f6 and 30 s of f4 = 330 s, one alarm (f4's yaw)
    assert fa["before_onset"] == {"alarms": 1, "hours": round(330 / 3600, 3), "per_hour": round(3600 / 330, 3)}
    assert fa["total"]["alarms"] == 2 and fa["total"]["per_hour"] == round(2 / (2 + 330 / 3600), 3)
    assert s["other"] == {"flights": 2, "claimed_after_onset": 0.5, "claimed_before_onset": 0.0}
    assert s["wrong_class_alarms"] == 0  # f4's yaw came before the onset: a false alarm, not a wrong class
    assert s["noise_floor"]["roll"] == {"signal": "roll_err_deg", "floor": 1.0}


def test_the_table_says_which_flights_the_model_does_not_apply_to_and_the_floor() -> None:
    report = _report()
    text = report.table()
    assert "model does not apply to flight h3: autopilot ARDUPILOTMEGA" in text
    assert "noise floor: z alt_err_m > 0.5, roll roll_err_deg > 1" in text
    assert "z/roll/pitch/yaw" in text and "3/4 75.0 %" in text and "3/3 100.0 %" in text
    rows = {line.split()[0]: line for line in text.splitlines() if line[:2] in ("f3", "h3", "f4")}
    assert "0.50 (below)" in rows["f3"] and rows["f3"].rstrip().endswith("no")
    assert "n/a (model does not apply)" in rows["h3"]
    assert "z +2.0 s; 1 before onset" in rows["f4"]
    md = report.markdown().splitlines()
    assert md[2].startswith("| flight | class |") and md[3].startswith("| --- |")
    assert len(md) == 4 + 9 and md[4].startswith("| f1 | roll | acc_trim | 1.5 m | 100.0 | 2.00 | - | roll +1.0 s |")
    assert md[5].startswith("| f2 | roll | gyro_bias | 1.5 m | 100.0 | 1.50 | +2.5 s | roll +4.0 s |")
    rows = json.loads(report.to_json())["rows"]
    assert [r["name"] for r in rows] == ["f1", "f2", "f3", "f4", "f5", "f6", "h1", "h2", "h3"]


# -- ArduPilot's own detection -------------------------------------------------------------------

def _ekf(flags: int, velocity: float = 0.0, compass: float = 0.0) -> object:
    return mavlink.MAVLink_ekf_status_report_message(flags, velocity, 0.0, 0.0, compass, 0.0, 0.0)


def test_ardupilot_detection_takes_the_first_of_each_kind_after_onset() -> None:
    t = flight(truth("f1", "yaw", onset=100.0, end=130.0, takeoff=40.0, touchdown=135.0))
    text = mavlink.MAVLink_statustext_message
    seen = [(50.0, text(mavlink.MAV_SEVERITY_WARNING, b"before onset")), (90.0, _ekf(1, velocity=0.9)),
            (99.0, _ekf(1 | 2)), (101.0, text(mavlink.MAV_SEVERITY_INFO, b"only info")), (102.0, _ekf(1 | 2)),
            (103.0, _ekf(1 | 2 | 32768, compass=0.5)), (104.0, _ekf(1, velocity=0.6)),
            (110.0, text(mavlink.MAV_SEVERITY_CRITICAL, b"EKF3 lane switch 1"))]
    found = ardupilot_detection(seen, t)
    assert found.statustext == (10.0, "EKF3 lane switch 1") and found.announced
    assert found.variances == {"compass": 3.0, "velocity": 4.0} and found.variance == (3.0, "compass")
    assert found.flags == (3.0, "+GPS_GLITCHING")
    assert found.text() == '"EKF3 lane switch 1" +10.0 s; compass ratio +3.0 s; flags +GPS_GLITCHING +3.0 s'
    on_the_ground = ardupilot_detection([(150.0, text(mavlink.MAV_SEVERITY_WARNING, b"PreArm: Check mag field"))], t)
    assert on_the_ground.statustext == (50.0, "PreArm: Check mag field") and not on_the_ground.announced
    assert ardupilot_detection([], t).text() == "nothing"


@needs_sitl
@pytest.mark.parametrize("name", ["f04", "f02", "f21", "f01"])
def test_ardupilot_detection_from_a_sitl_tlog_matches_its_truth_file(name: str) -> None:
    """The tlog's own STATUSTEXT and EKF_STATUS_REPORT give what the truth file's `ardupilot` section
    recorded from the same flight (its times are the tlog's to within ~20 ms)."""
    path = SITL_LOGS / "faults" / f"{name}.truth.json"
    t, recorded = read_truth(path), json.loads(path.read_text())["ardupilot"]
    read = list(open_source(path.with_name(f"{name}.tlog")))
    kept = [(m.t_recv - t.unix_s, m.msg) for m in read if m.msg.get_type() in AUTOPILOT_MESSAGES]
    found = ardupilot_detection(kept, t)
    # our events' clock (ATTITUDE time_boot_ms) and the autopilot's (tlog time) agree on t_s to within 20 ms
    offsets = [t.t_s(m.msg.time_boot_ms * 1e-3) - (m.t_recv - t.unix_s) for m in read if m.msg.get_type() == "ATTITUDE"]
    assert len(offsets) > 1000 and max(map(abs, offsets)) < 0.02
    texts = [s for s in recorded["statustext"] if s["severity"] <= 4 and s["after_onset"]]
    if texts:
        assert found.statustext[1] == texts[0]["text"]
        assert found.statustext[0] == pytest.approx(texts[0]["t_s"] - t.onset_s, abs=0.05)
    else:
        assert found.statustext is None
    first = {k.removesuffix("_variance"): v["first_above_0p5_s"] for k, v in recorded["ekf_variances"].items()
             if v["first_above_0p5_s"] is not None}
    assert found.variances.keys() == first.keys() and found.variances
    for key, delay in first.items():
        assert found.variances[key] == pytest.approx(delay, abs=0.05)
    changes = [c for c in recorded["ekf_status_flag_changes"] if c["after_onset"]]
    if changes:
        c = changes[0]
        assert found.flags[0] == pytest.approx(c["t_s"] - t.onset_s, abs=0.05)
        assert found.flags[1] == " ".join(p for p in ("+" + "/".join(c["set"]) if c["set"] else "",
                                                      "-" + "/".join(c["cleared"]) if c["cleared"] else "") if p)
    else:
        assert found.flags is None


# -- the command ---------------------------------------------------------------------------------

def test_exactly_one_of_suite_and_logs(tmp_path: Path) -> None:
    for args in ((), ("--suite", "quick", "--logs", str(tmp_path))):
        result = run("evaluate", *args)
        assert result.exit_code == 2
        assert "quadfdi: error: give exactly one of --suite (simulated flights) and --logs" in result.stderr
    for option, value in (("--markdown", str(tmp_path / "t.md")), ("--profile", "vehicle.toml"),
                          ("--floor", "z=alt_err_m:1")):
        result = run("evaluate", "--suite", "quick", option, value)
        assert result.exit_code == 2 and f"{option} goes with --logs, not --suite" in result.stderr


def test_a_missing_folder_or_one_without_truth_files_is_one_line_and_exit_2(tmp_path: Path) -> None:
    result = run("evaluate", "--logs", str(tmp_path / "nowhere"))
    assert result.exit_code == 2 and "does not exist" in result.stderr
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "a.tlog").write_bytes(b"")
    result = run("evaluate", "--logs", str(tmp_path))
    assert result.exit_code == 2
    assert f"evaluate: skipped {tmp_path / 'sub' / 'a.tlog'}: no truth file a.truth.json beside it" in result.stderr
    assert result.stderr.strip().splitlines()[-1] == (
        f"quadfdi: error: {tmp_path}: no tlog with a truth file (NAME.tlog beside NAME.truth.json) to score")
    result = run("evaluate", "--logs", str(tmp_path), "--floor", "z=0.5")
    assert result.exit_code == 2 and "noise floor 'z=0.5': expected CLASS=SIGNAL:VALUE" in result.stderr
    result = run("evaluate", "--logs", str(tmp_path), "--profile", str(tmp_path / "vehicle.toml"))
    assert result.exit_code == 2 and len(result.stderr.strip().splitlines()) == 1
    assert result.stderr.startswith("quadfdi: error: ") and "vehicle.toml" in result.stderr


def _sim_fault_flight(folder: Path) -> None:
    """The README's example flight (roll +0.1 rad at 40 s, the default model's kind of vehicle) as a tlog with
    a truth file of the SITL schema, its clock starting at boot."""
    scenario = Scenario.from_dict({**json.loads(EXAMPLE_SCENARIO), "duration_s": 70})
    write_tlog(simulate(scenario), folder / "sim1.tlog", start_unix_s=1000.0)
    (folder / "sim1.truth.json").write_text(json.dumps(truth(
        "sim1", "roll", onset=40.0, takeoff=0.0, touchdown=70.0, log_s=70.0, measured={"roll_err_deg": 5.7},
        boot_us=0, unix_us=1_000_000_000)))


@needs_sitl
def test_evaluate_logs_scores_what_the_model_applies_to_and_names_what_it_does_not(tmp_path: Path) -> None:
    """End to end: a simulated roll fault is isolated (the same path as `quadfdi replay`), the default
    model refuses the ArduPilot flight (said in the table, not scored as a miss), ArduPilot's GPS glitch
    reaction is read from its tlog; --json and --markdown."""
    _sim_fault_flight(tmp_path)
    sitl = tmp_path / "sitl"
    sitl.mkdir()
    for suffix in (".tlog", ".truth.json"):
        (sitl / f"f04{suffix}").symlink_to(SITL_LOGS / "faults" / f"f04{suffix}")
    md = tmp_path / "flights.md"
    result = run("evaluate", "--logs", str(tmp_path), "--json", "--markdown", str(md))
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert (report["flights"], report["scored"]) == (2, 1)
    assert report["not_applicable"]["f04"].startswith("autopilot ARDUPILOTMEGA: the model was made for this project")
    assert report["isolation"]["isolated"] == 1 and report["false_alarms"]["before_onset"]["alarms"] == 0
    sim, f04 = report["rows"]
    assert sim["name"] == "sim1" and sim["isolated"] and 0.0 <= sim["delay_s"] < 2.0
    assert f04["ardupilot"]["announced"] and f04["ardupilot"]["statustext"][1] == "EKF3 lane switch 1"
    assert report["ardupilot"]["announced_flights"] == {"f04": pytest.approx(0.04, abs=0.01)}
    assert "evaluate: sim1 (1/2)" in result.stderr and "evaluate: f04 (2/2)" in result.stderr
    table = md.read_text()
    assert "| sim1 | roll |" in table and "| f04 | other | gps_glitch | 39.1 m | 105.4 |" in table
    assert "n/a (model does not apply)" in table and math.isfinite(sim["delay_s"])
    only_sitl = run("evaluate", "--logs", str(sitl))
    assert only_sitl.exit_code == 0 and only_sitl.stdout.startswith(
        "model default: 1 flight, 0 scored (the model applies to none of them)\n"
        "model does not apply to flight f04: autopilot ARDUPILOTMEGA")


def test_a_damaged_tlog_is_scored_on_what_could_be_read_and_said_so(tmp_path: Path) -> None:
    _sim_fault_flight(tmp_path)
    tlog = tmp_path / "sim1.tlog"
    with open(tlog, "ab") as fh:
        fh.write(tlog.read_bytes()[:12])  # a torn last record
    result = run("evaluate", "--logs", str(tmp_path), "--json")
    assert result.exit_code == 0, result.output
    assert f"evaluate: {tlog} ends mid-record" in result.stderr
    assert json.loads(result.stdout)["rows"][0]["isolated"]
