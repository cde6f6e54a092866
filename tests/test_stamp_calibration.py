"""bench/stamp_calibration.py gives a model `quadfdi train` trained the calibration of a `train --from-logs` one
(the evidence gates and the watch's medians) from its own fault-free training flights, flown again and checked
against its data hash, without touching its weights; the pipeline then applies them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from quadfdi.models.bundle import Bundle
from quadfdi.models.calibration import CALIBRATION_FEATURES, EVIDENCE_KINDS, recorded_gates, recorded_medians
from quadfdi.models.flight_gate import DEFAULT_FLIGHT_GATE, recorded_flight_gate
from quadfdi.models.pipeline import Pipeline
from quadfdi.models.training import train

SCRIPT = Path(__file__).resolve().parents[1] / "bench" / "stamp_calibration.py"


def _stamp(folder: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), "--model", str(folder), *args], capture_output=True,
                          text=True, timeout=600)


@pytest.mark.slow
def test_a_simulator_model_is_stamped_from_its_own_training_flights(tmp_path: Path) -> None:
    model = train(n_fault=8, n_free=2, hw=Bundle.load(None).hw, workers=1).bundle.save(tmp_path / "m")
    weights = {name: (model / name).read_bytes() for name in ("hw.npz", "mlp.npz", "norm.npz")}
    before = Bundle.load(model)
    assert recorded_gates(before) is None and recorded_medians(before) is None
    assert recorded_flight_gate(before.info) == DEFAULT_FLIGHT_GATE  # as every model `quadfdi train` writes
    run = _stamp(model, "--verify")
    assert run.returncode == 0, run.stderr
    assert "data_hash matches" in run.stdout
    stamped = Bundle.load(model)  # (the file hashes still hold)
    assert {name: (model / name).read_bytes() for name in weights} == weights and stamped.digest != before.digest
    gates, medians = recorded_gates(stamped), recorded_medians(stamped)
    assert gates is not None and all(2.0 < g < 50.0 for g in gates)  # a rare healthy residual, in scaled units
    assert medians is not None and list(stamped.info["calibration_median"]) == list(CALIBRATION_FEATURES)
    pipeline = Pipeline(stamped)
    assert pipeline._gates == gates and pipeline._medians == medians

    watch_only = tmp_path / "w"
    before.save(watch_only)
    assert _stamp(watch_only, "--only", "watch").returncode == 0
    manifest = json.loads((watch_only / "manifest.json").read_text())
    assert manifest["calibration_median"] == stamped.info["calibration_median"] and "evidence_gate" not in manifest
    assert "evidence_kinds" not in manifest and stamped.info["evidence_kinds"] == list(EVIDENCE_KINDS)


def test_a_model_trained_elsewhere_is_refused(tmp_path: Path) -> None:
    bundle = Bundle.load(None)
    bundle.info["kind"] = "from logs"
    run = _stamp(bundle.save(tmp_path / "m"))
    assert run.returncode == 2 and "not a model `quadfdi train` trained on the simulator" in run.stderr


def test_a_folder_that_is_no_model_is_a_one_line_usage_error(tmp_path: Path) -> None:
    run = _stamp(tmp_path / "missing")
    assert run.returncode == 2 and "not a model directory" in run.stderr and "Traceback" not in run.stderr
