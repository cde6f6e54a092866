"""The soak benchmark, short: 10 vehicles x 50 Hz with 5 % loss through the real daemon process."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

SOAK = Path(__file__).resolve().parents[1] / "bench" / "soak.py"


@pytest.mark.slow
def test_short_soak_loses_nothing_and_memory_stays_flat() -> None:
    spec = importlib.util.spec_from_file_location("soak", SOAK)
    soak = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(soak)
    r = soak.soak(vehicles=10, seconds=25.0, loss=0.05, sample_s=2.0)
    assert r["exit_code"] == 0
    assert 0.03 < r["dropped_on_purpose"] / r["packets_offered"] < 0.07
    assert r["received"] == r["sent"] > 10 * 50 * 5 * 20  # ~6 messages per 50 Hz sample per vehicle
    assert r["in_mcap"] == r["received"]
    assert r["rss_growth_second_half_kib"] < 5 * 1024
