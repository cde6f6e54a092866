"""`quadfdi evaluate`: the scoring arithmetic, scenario-folder suites and the JSON schema."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from conftest import EXAMPLE_SCENARIO
from quadfdi.daemon.cli import main
from quadfdi.models.errors import DataError
from quadfdi.models.evaluate import EvaluationReport, FlightResult, suite_specs

SCHEMA = {"flights", "isolation_rate", "isolation_rate_by_size", "delay_s", "false_alarms_per_hour",
          "fault_free_hours"}


def fault(sensor: str, size: float, isolated: bool, delay: float | None, wrong: int = 0) -> FlightResult:
    return FlightResult(sensor, "abrupt", size, 20.0, 60.0, isolated, delay, wrong, 0)


def test_summary_arithmetic_against_hand_computed_values():
    results = [fault("z", 0.05, False, None), fault("z", -0.05, True, 1.0), fault("roll", 0.1, True, 0.4),
               fault("yaw", -0.1, True, 0.5, wrong=1),
               FlightResult(None, None, 0.0, 0.0, 3600.0, False, None, 0, 1, alarm_sensors=("roll",)),
               FlightResult(None, None, 0.0, 0.0, 3600.0, False, None, 0, 0)]
    report = EvaluationReport(results, 1.0)
    s = report.summary
    assert s["flights"] == 6 and s["fault_flights"] == 4
    assert s["isolation_rate"] == 0.75
    assert s["isolation_rate_by_size"] == {"0.05": 0.5, "0.1": 1.0}
    assert s["delay_s"]["median"] == 0.5  # of 1.0, 0.4, 0.5
    assert s["delay_s"]["p90"] == pytest.approx(0.9)  # numpy's linear percentile of [0.4, 0.5, 1.0]
    assert s["false_alarms_per_hour"] == 0.5 and s["fault_free_hours"] == 2.0
    assert s["false_alarms_by_sensor"] == {"roll": 1}
    assert "false alarms / hour  0.5 (roll 1)" in report.table()
    assert s["wrong_sensor_alarms"] == 1 and s["isolation_rate_by_sensor"]["z"] == 0.5


def test_a_suite_without_fault_free_flights_or_detections_says_so():
    table = EvaluationReport([fault("z", 0.05, False, None)], 1.0).table()
    assert "false alarms / hour  no fault-free flights" in table and "None" not in table
    assert "delay median / p90   no detections" in table


def test_a_fault_announced_ok_while_it_lasts_is_a_false_clear():
    s = EvaluationReport([FlightResult("pitch", "abrupt", 0.1, 600.0, 1800.0, True, 0.5, 0, 0, 1),
                          fault("roll", 0.1, True, 0.4)], 1.0).summary
    assert s["false_clears"] == 1


def test_the_long_suite_holds_half_hour_flights_at_three_rates_with_faults_that_stay():
    specs = suite_specs("long")
    faulty = [s for s in specs if s.sensor is not None]
    assert {s.scenario.duration_s for s in specs} == {1800.0} and {s.scenario.rate_hz for s in specs} == {10, 20, 50}
    assert {(s.sensor, s.scenario.rate_hz) for s in faulty} == {(x, r) for x in ("z", "roll", "pitch", "yaw")
                                                              for r in (10, 20, 50)}
    assert all(f.end_s is None and f.onset_s <= 900.0 for s in faulty for f in s.scenario.faults)
    assert sum(s.scenario.duration_s for s in specs if s.sensor is None) == 3 * 3600.0


def test_a_folder_of_scenario_files_is_a_suite(tmp_path: Path):
    (tmp_path / "a.json").write_text(EXAMPLE_SCENARIO)
    data = json.loads(EXAMPLE_SCENARIO)
    data["faults"] = []
    (tmp_path / "b.json").write_text(json.dumps(data))
    specs = suite_specs(str(tmp_path))
    assert [(s.sensor, s.onset_s, s.size) for s in specs] == [("roll", 40.0, 0.1), (None, 0.0, 0.0)]


def test_unknown_suites_are_refused(tmp_path: Path):
    with pytest.raises(DataError, match="not a built-in suite"):
        suite_specs("nonsense")
    with pytest.raises(DataError, match="no scenario files"):
        suite_specs(str(tmp_path))


def test_cli_json_has_the_issue_schema(tmp_path: Path):
    (tmp_path / "a.json").write_text(EXAMPLE_SCENARIO)
    result = CliRunner().invoke(main, ["evaluate", "--suite", str(tmp_path), "--json"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert SCHEMA <= set(summary) and summary["flights"] == 1
    assert summary["isolation_rate"] == 1.0  # the example's roll fault of 0.1 at 40 s
