"""`quadfdi identify` writes a step towards a detector, and `quadfdi train --hw` completes it."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from conftest import scenario
from quadfdi.daemon.cli import main
from quadfdi.daemon.mcap_log import CLASSIFICATION_TOPIC, RESIDUALS_TOPIC, read_mcap
from quadfdi.models.bundle import Bundle
from quadfdi.models.errors import ModelFileError
from quadfdi.models.flight import Flight
from quadfdi.models.identify import identify_flights
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import QUICK_REFERENCES
from quadfdi.sim.stream import write_tlog


@pytest.fixture(scope="module")
def identified(tmp_path_factory: pytest.TempPathFactory) -> Path:
    flight = Flight.from_log(simulate(scenario(duration_s=200, seed=1, reference=QUICK_REFERENCES["paper"])))
    out = tmp_path_factory.mktemp("ident") / "hw"
    identify_flights([flight], max_nfev=2).save(out)
    return out


def test_an_identify_folder_used_as_a_model_names_the_command_that_completes_it(identified: Path) -> None:
    with pytest.raises(ModelFileError, match=r"from `quadfdi identify`, not yet a detector .*"
                                             rf"`quadfdi train --hw {identified} --out MODEL`"):
        Bundle.load(identified)
    result = CliRunner().invoke(main, ["evaluate", "--suite", "quick", "--model", str(identified)])
    assert result.exit_code == 2 and "not yet a detector" in result.stderr and "Traceback" not in result.output


def test_replay_with_an_identify_folder_gives_residuals_and_no_classes(identified: Path, tmp_path: Path) -> None:
    """Before a classifier is trained for a vehicle, its identified model already runs: residuals, no faults."""
    tlog = tmp_path / "flight.tlog"
    write_tlog(simulate(scenario(duration_s=60, seed=5)), tlog)
    mcap = tmp_path / "run.mcap"
    result = CliRunner().invoke(main, ["replay", str(tlog), "--model", str(identified), "--events", str(tmp_path / "e"),
                                       "--mcap", str(mcap), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)["vehicles"]["1"]
    assert summary["classified"] >= 0.85 * summary["ticks"] and summary["events"] == []  # (after the warm-up)
    assert summary["not_applicable"] is None
    assert "residuals only, no fault can be raised" in result.stderr
    topics = Counter(channel.topic for channel, _ in read_mcap(mcap))
    assert topics[RESIDUALS_TOPIC] == summary["classified"] and topics[CLASSIFICATION_TOPIC] == 0


@pytest.mark.slow
def test_train_with_an_identified_model_gives_a_detector_on_that_model(identified: Path, tmp_path: Path) -> None:
    out = tmp_path / "model"
    result = CliRunner().invoke(main, ["train", "--hw", str(identified), "--out", str(out), "--fault-flights", "8",
                                       "--free-flights", "2", "--json"])
    assert result.exit_code == 0, result.output
    assert "using the given Hammerstein-Wiener model" in result.stderr
    bundle = Bundle.load(out)
    assert bundle.info["hw_model"] == "given"
    assert (out / "hw.npz").read_bytes() == (identified / "hw.npz").read_bytes()


def test_train_refuses_a_missing_or_foreign_hw_model(tmp_path: Path) -> None:
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not an npz")
    for path, fragment in ((tmp_path / "nowhere", "no such file"), (junk, "not a Hammerstein-Wiener .npz file")):
        result = CliRunner().invoke(main, ["train", "--hw", str(path), "--out", str(tmp_path / "m")])
        assert result.exit_code == 2 and fragment in result.stderr and "Traceback" not in result.output
        assert not (tmp_path / "m").exists()


def test_a_residuals_only_model_starts_its_residuals_once_their_own_window_is_full(identified: Path) -> None:
    """Without a classifier only the 0.3 s HW residuals are used: they come from the tick their 1.3 s window is
    full, not after the 7 s every feature needs, and equal the full generator's wherever both are defined."""
    from quadfdi.models.pipeline import Pipeline
    from quadfdi.models.residuals import ResidualGenerator
    from quadfdi.sim.telemetry import flight_packets

    bundle = Bundle.load(identified, residuals_only=True)
    quick, full = Pipeline(bundle), Pipeline(bundle)
    full.residual_generator = lambda: ResidualGenerator(full.model)  # every feature's warm-up
    parser = mavlink.MAVLink(None)
    got: dict[str, dict[float, object]] = {"quick": {}, "full": {}}
    for packet in flight_packets(simulate(scenario(duration_s=20, seed=5))):
        for msg in parser.parse_buffer(packet.data) or ():
            for name, pipeline in (("quick", quick), ("full", full)):
                for tick in pipeline.feed(msg).ticks:
                    if tick.residual is not None:
                        got[name][tick.tick.t] = tick.residual
    first_quick, first_full = min(got["quick"]), min(got["full"])
    assert first_quick <= 1.6 and first_full >= 7.0
    assert all(np.array_equal(got["quick"][t], r) for t, r in got["full"].items())
