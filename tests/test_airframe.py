"""The scenario's airframe block: today's vehicle by default, and a heavier one flown by a
controller built from the airframe it flies."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from conftest import scenario
from quadfdi.core.names import OUTPUTS
from quadfdi.sim.domain import HEAVY_AIRFRAME
from quadfdi.sim.plant import QuadParams
from quadfdi.sim.run import simulate
from quadfdi.sim.scenario import Scenario
from quadfdi.sim.telemetry import flight_packets

NOISE = {"z": 0.01, "roll": 0.003, "pitch": 0.003, "yaw": 0.003}
WIND = {"force_std_n": 0.2, "torque_std_nm": 0.002, "corr_time_s": 2.0}
#: Tracking-error bounds with the example's noise and wind (as tests/test_controller.py's).
NOISY_RMSE_BOUND = {"z": 0.01, "roll": 0.005, "pitch": 0.005, "yaw": 0.005}
TODAY = {"mass_kg": 1.0, "inertia_kg_m2": [8.1e-3, 8.1e-3, 14.2e-3], "arm_m": 0.24, "thrust_coeff_n_s2": 5.4e-5,
         "torque_coeff_n_m_s2": 1.1e-6, "rotor_inertia_kg_m2": 104e-6, "max_rotor_speed_rad_s": 600.0,
         "drag_n_s_m": [0.01, 0.01, 0.01], "rot_drag_n_m_s": [1.2e-3, 1.2e-3, 1.2e-3]}


def test_the_default_airframe_is_todays_vehicle() -> None:
    sc = Scenario.from_dict({"duration_s": 10})
    assert sc.airframe == QuadParams()
    assert sc.to_dict()["airframe"] == TODAY


def test_todays_values_written_out_fly_bit_for_bit_as_the_default() -> None:
    plain = simulate(scenario(noise_std={**NOISE, "gyro": 0.001, "accel": 0.01}, wind=WIND))
    written = simulate(scenario(noise_std={**NOISE, "gyro": 0.001, "accel": 0.01}, wind=WIND, airframe=TODAY))
    for name in ("y_true", "y_meas", "gyro", "accel", "u", "omega"):
        assert np.array_equal(getattr(plain, name), getattr(written, name)), name


@pytest.mark.parametrize("reference", [None, {"kind": "paper"}], ids=["sines", "paper"])
def test_a_heavier_airframe_tracks_its_reference_for_120_s(reference) -> None:
    extra = {"reference": reference} if reference else {}
    log = simulate(scenario(duration_s=120, seed=3, noise_std=NOISE, wind=WIND, airframe=HEAVY_AIRFRAME, **extra))
    rmse = log.tracking_rmse()
    print("2.5 kg airframe, tracking RMSE:", {k: f"{v:.2e}" for k, v in rmse.items()})
    for name in OUTPUTS:
        assert rmse[name] < NOISY_RMSE_BOUND[name], name
    assert np.ptp(log.ref, axis=0).min() > 0.9  # the reference really moves
    assert np.mean(log.u[:, 0]) > 2.4 * QuadParams().g  # and it is the 2.5 kg vehicle that flew it


def test_the_controller_is_built_from_the_airframe_it_flies() -> None:
    """Hover thrust is the heavier vehicle's m g, and the law still puts a step on the sliding surface
    e' = -lambda e (the gains act on accelerations; the input gains are its inertia)."""
    heavy = QuadParams(m=2.5, ix=0.0243, iy=0.0243, iz=0.0426)
    hover = simulate(scenario(reference={"kind": "hover", "offset": [3.0, 0.0, 0.0, 0.5]}, duration_s=30,
                              airframe=HEAVY_AIRFRAME))
    np.testing.assert_allclose(hover.y_true, np.tile([3.0, 0.0, 0.0, 0.5], (hover.n, 1)), atol=1e-9)
    np.testing.assert_allclose(hover.u[:, 0], heavy.hover_thrust, rtol=1e-9)
    step = simulate(scenario(reference={"kind": "steps", "steps": [[0, 2, 0, 0, 0], [5, 2, 0.3, 0, 0]]},
                             duration_s=15, airframe=HEAVY_AIRFRAME))
    e = step.ref[:, 1] - step.y_true[:, 1]
    after = (step.t > 6.5) & (step.t < 10.0)
    assert np.polyfit(step.t[after], np.log(e[after]), 1)[0] == pytest.approx(-1.5, rel=0.05)
    # The torque that made the step is the heavier inertia's: U_phi / I_x is the same acceleration.
    today = simulate(scenario(reference={"kind": "steps", "steps": [[0, 2, 0, 0, 0], [5, 2, 0.3, 0, 0]]},
                              duration_s=15))
    np.testing.assert_allclose(step.u[:, 1] / heavy.ix, today.u[:, 1] / QuadParams().ix, atol=1e-6)


def test_servo_outputs_scale_with_the_airframes_rotor_speed_limit() -> None:
    log = simulate(scenario(duration_s=2, airframe={"max_rotor_speed_rad_s": 800.0}))
    mav = mavlink.MAVLink(None)
    messages = [m for p in flight_packets(log) for m in mav.parse_buffer(p.data) or []]
    servos = [m for m in messages if m.get_type() == "SERVO_OUTPUT_RAW"]
    np.testing.assert_allclose([m.servo1_raw for m in servos], 1000 + 1000 * log.omega[:, 0] / 800.0, atol=0.5)
