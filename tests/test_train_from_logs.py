"""`quadfdi train --from-logs`: a detector for the vehicle in the logs, from its healthy flights alone."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from conftest import scenario
from quadfdi.core.profile import Autopilot
from quadfdi.daemon.cli import main
from quadfdi.models.bundle import Bundle
from quadfdi.models.calibration import CALIBRATION_FEATURES, EVIDENCE_KINDS
from quadfdi.models.residuals import COMPASS_FEATURES, FEATURES, GPS_FEATURES
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import QUICK_REFERENCES
from quadfdi.sim.stream import write_tlog

NOISE = {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003}


@pytest.fixture(scope="module")
def healthy_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Three healthy 120 s flights of this project's simulator, as tlogs."""
    folder = tmp_path_factory.mktemp("healthy")
    paths = []
    for seed in range(3):
        path = folder / f"h{seed}.tlog"
        write_tlog(simulate(scenario(duration_s=120.0, seed=seed, noise_std=NOISE,
                                     reference=QUICK_REFERENCES["paper"])), path)
        paths.append(path)
    return paths


@pytest.mark.slow
def test_a_model_from_healthy_logs_is_calibrated_to_them_and_replays(healthy_logs: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "model"
    result = CliRunner().invoke(main, ["train", "--from-logs", *map(str, healthy_logs), "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["split"] == {"estimation": [str(p) for p in healthy_logs[:2]], "validation": [str(healthy_logs[2])]}
    assert summary["tick_accuracy"]["validation"] > 0.5
    bundle = Bundle.load(out)
    # the simulator sends no compass and no GPS: a model of its logs has every feature but theirs
    assert bundle.features == tuple(f for f in FEATURES if f not in COMPASS_FEATURES + GPS_FEATURES)
    assert bundle.profile.autopilot is Autopilot.QUADFDI and manifest_lag(out) == 0.0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["kind"] == "from logs"
    assert set(manifest["calibration_median"]) == set(CALIBRATION_FEATURES)
    assert len(manifest["evidence_gate"]) == 4 and all(g > 0 for g in manifest["evidence_gate"])
    assert manifest["evidence_kinds"] == list(EVIDENCE_KINDS)  # the gates are over the kinematic residuals
    # the classifier was fitted with each weight decay, and the one of the lower validation loss kept
    losses = manifest["validation_loss"]
    assert len(losses) == 2 and f"{manifest['weight_decay']:g}" == min(losses, key=losses.get)
    replayed = CliRunner().invoke(main, ["replay", str(healthy_logs[2]), "--model", str(out), "--json",
                                         "--events", str(tmp_path / "events.jsonl")])
    assert replayed.exit_code == 0, replayed.output
    vehicle = json.loads(replayed.stdout)["vehicles"]["1"]
    assert vehicle["not_applicable"] is None and vehicle["classified"] > 0.8 * vehicle["ticks"]


@pytest.mark.parametrize(("args", "message"), [
    (["--from-logs"], "--from-logs needs the healthy logs"),
    (["--from-logs", "x.tlog", "--paper"], "--paper, --baseline, --lag-tolerant and --hw are for the simulator"),
    (["--from-logs", "x.tlog", "--lag-tolerant"], "--lag-tolerant and --hw are for the simulator"),
    (["x.tlog"], "LOGS and --profile are for --from-logs"),
    (["--paper", "--lag-tolerant"], "--lag-tolerant is for the product's classifier"),
])
def test_train_options_that_do_not_go_together_are_one_line_usage_errors(args: list[str], message: str,
                                                                         tmp_path: Path) -> None:
    result = CliRunner().invoke(main, ["train", *args, "--out", str(tmp_path / "m")])
    assert result.exit_code == 2 and message in result.stderr and "Traceback" not in result.output


def test_a_log_that_is_not_a_log_is_a_one_line_error(tmp_path: Path) -> None:
    bad = tmp_path / "notes.tlog"
    bad.write_text("not a telemetry log\n")
    result = CliRunner().invoke(main, ["train", "--from-logs", str(bad), "--out", str(tmp_path / "m")])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert len(result.stderr.strip().splitlines()[-1]) > 0 and str(bad) in result.stderr


def manifest_lag(model: Path) -> float:
    """The compass lag the model was trained with."""
    return json.loads((model / "manifest.json").read_text())["compass_lag_s"]
