"""Why the model does not apply to a vehicle (`VehicleState.applicability`): one definition, over the
whole run (a replay's summary) or over the ticks since a tally (the daemon's live view), naming the
messages the aligner was configured with."""

from __future__ import annotations

import pytest
from flights import messages
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.core.profile import AltitudeSource, InputSource, VehicleProfile
from quadfdi.models.align import Aligner
from quadfdi.models.bundle import Bundle
from quadfdi.models.pipeline import VEHICLE_TYPES, Pipeline, Reason, VehicleState, vehicle_type_name
from quadfdi.sim.run import FlightLog, simulate
from quadfdi.sim.scenario import QUICK_REFERENCES, Scenario

#: The longest text the daemon sends a reason in: STATUSTEXT holds 50 characters.
LONGEST = "FDI: not monitoring sys 255: {}"


@pytest.fixture(scope="module")
def flight() -> FlightLog:
    return simulate(Scenario.from_dict({"duration_s": 20.0, "rate_hz": 10, "seed": 7,
                                        "reference": QUICK_REFERENCES["sines"]}))


def _drop(kind: str):
    return lambda t, msg: () if msg.get_type() == kind else (msg,)


@pytest.mark.parametrize(("aligner", "dropped", "reason"), [
    (Aligner(VehicleProfile(inputs=InputSource.SERVO_OUTPUT_RAW)), "SERVO_OUTPUT_RAW",
     "no control inputs (SERVO_OUTPUT_RAW) at the tick rate"),
    (Aligner(), "ACTUATOR_CONTROL_TARGET", "no control inputs (ACTUATOR_CONTROL_TARGET) at the tick rate"),
    (Aligner(VehicleProfile(altitude=AltitudeSource.GLOBAL_POSITION_INT)), "GLOBAL_POSITION_INT",
     "no altitude (GLOBAL_POSITION_INT) at the tick rate"),
    # without the specific force the altitude residuals are meaningless (this flight once raised a false z at 17 s)
    (Aligner(), "HIGHRES_IMU", "no IMU (HIGHRES_IMU, SCALED_IMU or RAW_IMU) at the tick rate"),
])
def test_the_reason_names_the_configured_message(flight: FlightLog, aligner: Aligner, dropped: str,
                                                 reason: str) -> None:
    pipeline = Pipeline(Bundle.load(), aligner)
    events = pipeline.run(item.msg for item in messages(flight, _drop(dropped)))
    assert events == [] and pipeline.applicability(pipeline.vehicles[1]) == reason


def test_the_same_reasons_over_the_ticks_since_a_tally(flight: FlightLog) -> None:
    pipeline = Pipeline(Bundle.load())
    received = messages(flight)
    half = len(received) // 2
    pipeline.run(item.msg for item in received[:half])
    state = pipeline.vehicles[1]
    assert pipeline.applicability(state) is None and state.classified > 0
    since = state.tally()
    assert pipeline.applicability(state, since=since) == "no ATTITUDE ticks"  # nothing since
    pipeline.run(item.msg for item in received[half:] if item.msg.get_type() != "ACTUATOR_CONTROL_TARGET")
    assert pipeline.applicability(state) is None  # over the whole run, inputs came half the time
    assert pipeline.applicability(state, since=since) == "no control inputs (ACTUATOR_CONTROL_TARGET) at the tick rate"


@pytest.mark.parametrize("counts", [
    {}, {"ticks": 10, "no_inputs": 10}, {"ticks": 10, "no_altitude": 10}, {"ticks": 10, "no_imu": 10},
    {"ticks": 10, "held": 10},
    {"ticks": 10, "slow": 10}, {"ticks": 10},
])
def test_every_reason_has_a_short_form_that_fits_a_statustext(counts: dict) -> None:
    state = VehicleState(None, None, **counts)
    reason = state.applicability(10.0, "ACTUATOR_CONTROL_TARGET", "GLOBAL_POSITION_INT")
    assert isinstance(reason, Reason) and len(LONGEST.format(reason.short)) <= 50 and len(reason) > len(reason.short)


def test_every_other_vehicle_type_fits_a_statustext_below_sys_10() -> None:
    for mav_type in mavlink.enums["MAV_TYPE"]:
        reason = VehicleState(None, None, mav_type=mav_type, ticks=10, classified=10).applicability(10.0)
        assert (reason is None) == (mav_type in VEHICLE_TYPES)
        if reason is not None:
            assert reason == f"vehicle type {vehicle_type_name(mav_type)}"
            assert len(f"FDI: not monitoring sys 9: {reason.short}") <= 50  # longer ones are cut by the alerter
