"""Shared fixtures: scenario builders and the path to other people's real logs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from quadfdi.sim.scenario import Scenario

#: The flight description quoted in the simulator issue, verbatim.
EXAMPLE_SCENARIO = """\
{ "duration_s": 120, "rate_hz": 10, "seed": 3, "plant": "full",
  "reference": {"kind": "sines", "amplitude": [1.0, 0.5, 0.5, 0.8],
                "period_s": [40, 55, 35, 60], "phase": [0, 1.0, 2.0, 0.5], "offset": [2.0, 0, 0, 0]},
  "noise_std": {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003},
  "wind": {"force_std_n": 0.2, "torque_std_nm": 0.002, "corr_time_s": 2.0},
  "faults": [{"sensor": "roll", "kind": "abrupt", "onset_s": 40.0, "magnitude": 0.1}] }
"""


@pytest.fixture
def example_file(tmp_path: Path) -> Path:
    path = tmp_path / "flight.json"
    path.write_text(EXAMPLE_SCENARIO)
    return path


def scenario(**fields) -> Scenario:
    """A noise-free, calm 30 s sines flight at 10 Hz with `fields` laid over it."""
    base = {"duration_s": 30.0, "rate_hz": 10, "seed": 1,
            "reference": json.loads(EXAMPLE_SCENARIO)["reference"]}
    base.update(fields)
    return Scenario.from_dict(base)


def two_free_ports() -> int:
    """A port p such that p and p + 1 are both free on loopback (the demo uses both)."""
    import socket

    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
            a.bind(("127.0.0.1", 0))
            port = a.getsockname()[1]
            if port < 65535:
                try:
                    b.bind(("127.0.0.1", port + 1))
                except OSError:
                    continue
                return port
    raise RuntimeError("no two consecutive free UDP ports")


@pytest.fixture
def ungated_default(tmp_path: Path) -> Path:
    """The committed default without its flight gate (models/flight_gate.py): the model that recorded the old
    logs under tests/data, whose events come in the first seconds a gate holds back."""
    import shutil

    from quadfdi.models.bundle import DEFAULT_DIR

    folder = tmp_path / "ungated-default"
    shutil.copytree(DEFAULT_DIR, folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    del manifest["flight_gate"]
    (folder / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return folder


@pytest.fixture(scope="session")
def calm_model():
    """A Hammerstein-Wiener model, quickly fitted on a calm simulated minute, packed for the residual kernels."""
    from quadfdi.models.flight import Flight
    from quadfdi.models.hammerstein_wiener import HammersteinWiener
    from quadfdi.models.residuals import ModelArrays
    from quadfdi.sim.run import simulate

    calm = Flight.from_log(simulate(scenario(duration_s=60.0, reference={"kind": "paper"})))
    return ModelArrays.of(HammersteinWiener(max_nfev=3).fit([calm]))
