"""Model directories: round trip, and refusal of tampered, mismatched or foreign files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import scenario
from quadfdi.models.bundle import Bundle, code_digest
from quadfdi.models.classifier import MLP
from quadfdi.models.errors import ModelFileError
from quadfdi.models.flight import Flight
from quadfdi.models.hammerstein_wiener import HammersteinWiener
from quadfdi.models.residuals import FEATURES
from quadfdi.sim.run import simulate


@pytest.fixture(scope="module")
def bundle() -> Bundle:
    flight = Flight.from_log(simulate(scenario(duration_s=40.0)))
    hw = HammersteinWiener(max_nfev=0).fit([flight])
    rng = np.random.default_rng(0)
    n = len(FEATURES)
    mlp = MLP.from_weights([(rng.normal(size=(8, n)), rng.normal(size=8)), (rng.normal(size=(5, 8)), np.zeros(5))])
    return Bundle(hw, mlp, FEATURES, rng.normal(size=n), rng.uniform(0.5, 2, n), info={"training_seed": 3})


@pytest.fixture
def saved(bundle: Bundle, tmp_path: Path) -> Path:
    return bundle.save(tmp_path / "model")


def test_round_trip_gives_identical_predictions(bundle: Bundle, saved: Path):
    loaded = Bundle.load(saved)
    x = np.random.default_rng(1).normal(size=(50, len(FEATURES)))
    np.testing.assert_array_equal(loaded.mlp.predict_proba(loaded.scale(x)), bundle.mlp.predict_proba(bundle.scale(x)))
    assert loaded.info["training_seed"] == 3 and loaded.rule == bundle.rule


def test_a_tampered_file_is_refused(saved: Path):
    data = bytearray((saved / "mlp.npz").read_bytes())
    data[-40] ^= 0xFF
    (saved / "mlp.npz").write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="mlp.npz: SHA-256 differs"):
        Bundle.load(saved)


def test_another_format_version_is_refused(saved: Path):
    manifest = json.loads((saved / "manifest.json").read_text())
    manifest["format"] = "quadfdi-model-0"
    (saved / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelFileError, match="model format 'quadfdi-model-0'"):
        Bundle.load(saved)


@pytest.mark.parametrize("damage", ["missing_manifest", "garbage_manifest", "missing_hw", "not_a_dir"])
def test_broken_directories_are_refused_with_one_line(saved: Path, damage: str):
    target = saved
    if damage == "missing_manifest":
        (saved / "manifest.json").unlink()
    elif damage == "garbage_manifest":
        (saved / "manifest.json").write_bytes(b"\x00\xff not json")
    elif damage == "missing_hw":
        (saved / "hw.npz").unlink()
    else:
        target = saved / "manifest.json"
    with pytest.raises(ModelFileError) as err:
        Bundle.load(target)
    assert "\n" not in str(err.value)


def test_a_classifier_of_the_wrong_width_is_refused(bundle: Bundle, tmp_path: Path):
    narrow = Bundle(bundle.hw, bundle.mlp, FEATURES, bundle.mean, bundle.std)
    folder = narrow.save(tmp_path / "m")
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["features"] = list(FEATURES[:4])
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelFileError, match="normalisation does not match|takes 32 inputs"):
        Bundle.load(folder)


def test_a_model_trained_with_other_feature_code_is_refused(saved: Path):
    manifest = json.loads((saved / "manifest.json").read_text())
    manifest["feature_code"] = "0" * 16
    (saved / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelFileError, match="other feature code"):
        Bundle.load(saved)


def test_the_feature_code_ignores_imports_and_comments_but_not_code() -> None:
    base = code_digest("import math\n\ndef f(x):\n    return x + 1\n")
    assert code_digest("from os import path  # moved\n\ndef f(x):\n    import numpy\n    return x + 1\n") == base
    assert code_digest("def f(x):\n    return x + 2\n") != base
