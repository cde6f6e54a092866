"""The `quadfdi` command line: help, the sim command's outputs, and clear errors for bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from conftest import EXAMPLE_SCENARIO
from quadfdi.daemon.cli import main

GOLDEN = Path(__file__).parent / "data" / "sim_cli_golden.json"


def run(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


@pytest.mark.parametrize("command", [[], ["sim"], ["demo"]])
def test_help_describes_every_option(command: list[str]) -> None:
    result = run(*command, "--help")
    assert result.exit_code == 0
    cmd = main if not command else main.commands[command[0]]
    for param in cmd.params:
        if param.param_type_name != "option":
            continue
        assert param.help, f"{param.opts} has no help text"
        for opt in param.opts:
            assert opt in result.output, opt


def golden_summary(tmp: Path) -> dict:
    """What the golden file pins: `quadfdi sim` on the issue's example, as counts that do not
    depend on floating-point details of the machine (regenerate with tests/data/regenerate.py)."""
    from collections import Counter

    from pymavlink import mavutil

    scenario = tmp / "flight.json"
    scenario.write_text(EXAMPLE_SCENARIO)
    tlog = tmp / "flight.tlog"
    result = run("sim", str(scenario), "--tlog", str(tlog), "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    conn = mavutil.mavlink_connection(str(tlog))
    counts: Counter = Counter()
    while (msg := conn.recv_match()) is not None:
        counts[msg.get_type()] += 1
    conn.close()
    return {"samples": summary["samples"], "packets": summary["packets"], "flight_s": summary["flight_s"],
            "faults": summary["faults"], "message_counts": dict(sorted(counts.items())),
            "truth": json.loads(Path(summary["truth"]).read_text())["faults"]}


def test_evaluate_help_names_every_built_in_suite() -> None:
    from quadfdi.models.evaluate import SUITES

    text = " ".join(run("evaluate", "--help").output.replace("-\n", "-").split())
    text = text.replace("- ", "-")  # click wraps a long line after a hyphen
    missing = [name for name in SUITES if name not in text]
    assert not missing, f"evaluate --help does not name {missing}"


def test_sim_tlog_matches_the_golden_counts(tmp_path: Path) -> None:
    assert golden_summary(tmp_path) == json.loads(GOLDEN.read_text())


def test_sim_summary_json_fields(tmp_path: Path) -> None:
    result = run("sim", "--reference", "hover", "--duration", "10", "--rate", "50", "--seed", "4",
                 "--noise", "z=0.01", "--wind", "0.2,0.002", "--fault", "yaw:drift:2:0.01:8", "--json")
    assert result.exit_code == 0, result.output
    s = json.loads(result.output)
    assert s["samples"] == 500 and s["rate_hz"] == 50 and s["packets"] == 0 and s["tlog"] is None
    assert s["faults"] == [{"sensor": "yaw", "kind": "drift", "onset_s": 2.0, "magnitude": 0.01, "end_s": 8.0}]
    assert set(s["tracking_rmse"]) == {"z", "roll", "pitch", "yaw"}
    assert s["realtime_factor"] > 0


def test_sim_table_output(tmp_path: Path) -> None:
    result = run("sim", "--duration", "5", "--fault", "roll:abrupt:1:0.1", "--tlog", str(tmp_path / "a.tlog"))
    assert result.exit_code == 0
    assert "tracking RMSE" in result.output and "fault          roll abrupt 0.1 from 1 s" in result.output
    assert (tmp_path / "a.truth.json").exists()


BAD_USAGE = [
    (["sim", "--speed", "0", "--udp", "udpout:127.0.0.1:9"], "--speed"),
    (["sim", "--fault", "roll:abrupt:1"], "expected SENSOR:KIND:ONSET:MAGNITUDE"),
    (["sim", "--fault", "roll:abrupt:soon:1"], "must be numbers"),
    (["sim", "--noise", "roll"], "expected KEY=STD"),
    (["sim", "--wind", "0.2"], "expected FORCE_N,TORQUE_NM"),
    (["sim", "--rate", "7"], "rate_hz: must be >= 10, got 7"),
    (["sim", "--fault", "elevator:abrupt:1:0.1"], "faults[0].sensor: must be one of"),
    (["sim", "--sysid", "0"], "--sysid"),
    (["sim", "--reference", "circle"], "--reference"),
]


@pytest.mark.parametrize("args,message", BAD_USAGE, ids=[m for _, m in BAD_USAGE])
def test_bad_options_exit_2_naming_the_problem(args: list[str], message: str) -> None:
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2
    assert message in result.output


def test_bad_scenario_file_is_one_line_exit_2(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text(EXAMPLE_SCENARIO.replace('"onset_s": 40.0', '"onset_s": -4'))
    result = CliRunner().invoke(main, ["sim", str(path)])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert lines == [f"quadfdi: error: {path}: faults[0].onset_s: must be >= 0, got -4"]
