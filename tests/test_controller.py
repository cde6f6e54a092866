"""The closed loop: hover, tracking of the paper's reference, and the two switching laws."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import scenario
from quadfdi.core.names import OUTPUTS
from quadfdi.sim.plant import QuadParams
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import Scenario

#: Tracking-error bounds (RMS of reference - truth; m for z, rad for the angles).
PAPER_RMSE_BOUND = {"z": 0.005, "roll": 0.002, "pitch": 0.002, "yaw": 0.002}
NOISY_RMSE_BOUND = {"z": 0.01, "roll": 0.005, "pitch": 0.005, "yaw": 0.005}


def test_hover_holds_in_closed_loop() -> None:
    log = simulate(scenario(reference={"kind": "hover", "offset": [3.0, 0.0, 0.0, 0.5]}, duration_s=60))
    np.testing.assert_allclose(log.y_true, np.tile([3.0, 0.0, 0.0, 0.5], (log.n, 1)), atol=1e-9)
    np.testing.assert_allclose(log.u[:, 0], QuadParams().hover_thrust, rtol=1e-9)


@pytest.mark.parametrize("plant", ["full", "simplified"])
def test_tracks_the_paper_reference(plant: str) -> None:
    log = simulate(Scenario.from_dict({"duration_s": 600, "plant": plant, "reference": {"kind": "paper"}}))
    rmse = log.tracking_rmse()
    print(f"paper flight, {plant} plant, tracking RMSE:", {k: f"{v:.2e}" for k, v in rmse.items()})
    for name in OUTPUTS:
        assert rmse[name] < PAPER_RMSE_BOUND[name], name
    # The reference really moves: the test would pass vacuously on a flat one.
    assert np.ptp(log.ref, axis=0).min() > 2.0


def test_tracks_with_noise_and_wind() -> None:
    log = simulate(scenario(duration_s=120, seed=3,
                            noise_std={"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003},
                            wind={"force_std_n": 0.2, "torque_std_nm": 0.002, "corr_time_s": 2.0}))
    rmse = log.tracking_rmse()
    print("sines with noise and wind, tracking RMSE:", {k: f"{v:.2e}" for k, v in rmse.items()})
    for name in OUTPUTS:
        assert rmse[name] < NOISY_RMSE_BOUND[name], name


def test_step_reference_settles_on_the_sliding_surface() -> None:
    """Inside the boundary layer e' = -lambda e: a 0.5 m step decays with time constant 1/1.5 s."""
    log = simulate(scenario(reference={"kind": "steps", "steps": [[0, 2, 0, 0, 0], [5, 2.5, 0, 0, 0]]},
                            duration_s=15))
    e = log.ref[:, 0] - log.y_true[:, 0]
    after = (log.t > 7.0) & (log.t < 10.0)
    slope = np.polyfit(log.t[after], np.log(e[after]), 1)[0]
    assert slope == pytest.approx(-1.5, rel=0.05)
    assert abs(e[-1]) < 1e-3


def test_sign_switching_is_the_literal_law_and_chatters() -> None:
    """sign() commands full +-rho: the per-sample mean of U_z jumps around where sat's is smooth."""
    steps = {"kind": "steps", "steps": [[0, 2, 0, 0, 0], [1, 2.5, 0, 0, 0]]}
    sat = simulate(scenario(reference=steps, duration_s=5, rate_hz=100))
    sign = simulate(scenario(reference=steps, duration_s=5, rate_hz=100, switching="sign"))
    late = sat.t > 3.0
    assert np.std(np.diff(sign.u[late, 0])) > 100 * np.std(np.diff(sat.u[late, 0]))
    assert abs(sign.ref[-1, 0] - sign.y_true[-1, 0]) < 0.05  # it still regulates Z on average
