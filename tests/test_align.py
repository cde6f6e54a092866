"""The aligner turns the simulator's decoded MAVLink stream back into the flight's samples, robustly."""

from __future__ import annotations

import copy
import math
from dataclasses import replace

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from conftest import scenario
from quadfdi.core.profile import AltitudeSource, Frame, InputSource, ThrustCurve, VehicleProfile
from quadfdi.models.align import Aligner
from quadfdi.sim.plant import QuadParams
from quadfdi.sim.run import FlightLog, simulate
from quadfdi.sim.telemetry import flight_packets, wrap_angle

# Float32 fields carry ~7 significant digits; values here are below ~20 (yaw reaches 3.5 rad unwrapped).
F32 = {"rtol": 1e-6, "atol": 1e-6}


def _decode(log: FlightLog, sysid: int = 1) -> list:
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    return [m for p in flight_packets(log, sysid=sysid) for m in mav.parse_buffer(p.data) or []]


def _encode(msg, sysid: int = 1):
    """A message built here, as it decodes off the wire from `sysid`."""
    mav = mavlink.MAVLink(None, srcSystem=sysid)
    return mav.parse_buffer(msg.pack(mav))[0]


def _samples(msgs: list) -> list[list]:
    """The stream cut into samples, each ending with its ATTITUDE."""
    out, cur = [], []
    for m in msgs:
        cur.append(m)
        if m.get_type() == "ATTITUDE":
            out.append(cur)
            cur = []
    return out


def _flat(samples: list[list]) -> list:
    return [m for s in samples for m in s]


def _without(msgs: list, *types: str) -> list:
    return [m for m in msgs if m.get_type() not in types]


def _with(msg, **fields):
    """A copy of a decoded message with some fields changed (the fixture's messages are shared)."""
    msg = copy.copy(msg)
    for name, value in fields.items():
        setattr(msg, name, value)
    return msg


def _run(msgs: list, aligner: Aligner | None = None) -> tuple[Aligner, list]:
    aligner = aligner or Aligner()
    return aligner, [t for m in msgs for t in aligner.feed(m)]


def _col(ticks: list, name: str) -> np.ndarray:
    return np.array([getattr(t, name) for t in ticks])


@pytest.fixture(scope="module")
def flight() -> tuple[FlightLog, list]:
    """6 s at 10 Hz with noise; yaw swings to 3.5 rad, so the wrapped ATTITUDE yaw crosses +-pi."""
    log = simulate(scenario(duration_s=6, noise_std={"z": 0.01, "roll": 0.003, "yaw": 0.003, "accel": 0.05},
                            reference={"kind": "sines", "amplitude": [1, 0.5, 0.5, 3.5], "period_s": [10, 8, 9, 12],
                                       "offset": [2, 0, 0, 0]}))
    assert log.y_meas[:, 3].max() > math.pi
    return log, _decode(log)


def test_one_tick_per_sample_at_attitude_time(flight) -> None:
    log, msgs = flight
    _, ticks = _run(msgs)
    assert len(ticks) == log.n
    assert {t.sysid for t in ticks} == {1}
    np.testing.assert_allclose(_col(ticks, "t"), log.t, atol=5e-4)  # time_boot_ms resolution


def test_outputs_are_the_measured_ones_with_yaw_unwrapped(flight) -> None:
    log, msgs = flight
    _, ticks = _run(msgs)
    np.testing.assert_allclose(_col(ticks, "y"), log.y_meas, **F32)


def test_gyro_comes_from_attitude_rates(flight) -> None:
    log, msgs = flight
    _, ticks = _run(msgs)
    np.testing.assert_allclose(_col(ticks, "gyro"), log.gyro, **F32)


def test_inputs_from_actuator_control_target(flight) -> None:
    log, msgs = flight
    _, ticks = _run(msgs)
    np.testing.assert_allclose(_col(ticks, "u"), log.u, **F32)


def test_accel_from_highres_imu(flight) -> None:
    log, msgs = flight
    _, ticks = _run(msgs)
    np.testing.assert_allclose(_col(ticks, "accel"), log.accel, **F32)


def test_only_the_first_tick_resets(flight) -> None:
    _, msgs = flight
    aligner, ticks = _run(msgs)
    assert [t.reset for t in ticks] == [True] + [False] * (len(ticks) - 1)
    assert aligner.stats(1).resets == 1


def test_servo_output_raw_inversion_within_pwm_quantisation(flight) -> None:
    """PWM rounds Omega to within delta = 0.5 us * Omega_max / 1000 us, so each F_i = b Omega_i^2 is within
    b delta (2 Omega_i + delta) and tau_i within d delta (2 Omega_i + delta); the inputs sum those bounds.
    The reference is the mixer applied to the interval-mean speeds that the PWM encodes: log.u is the interval
    mean of b Omega^2, which exceeds b (mean Omega)^2 by the within-interval variance of the switching controller."""
    log, msgs = flight
    p = QuadParams()
    _, ticks = _run(msgs, Aligner(VehicleProfile(inputs=InputSource.SERVO_OUTPUT_RAW)))
    w = log.omega
    f, tau = p.b * w**2, p.d * w**2
    expected = np.column_stack([f.sum(1), p.arm * (f[:, 2] - f[:, 3]), p.arm * (f[:, 0] - f[:, 1]),
                                tau[:, 0] + tau[:, 1] - tau[:, 2] - tau[:, 3]])
    delta = 0.5e-3 * p.omega_max
    spread = delta * (2 * w + delta)
    tol = np.column_stack([p.b * spread.sum(1), p.arm * p.b * (spread[:, 2] + spread[:, 3]),
                           p.arm * p.b * (spread[:, 0] + spread[:, 1]), p.d * spread.sum(1)])
    u = _col(ticks, "u")
    assert np.all(np.abs(u - expected) <= tol * (1 + 1e-9))
    assert np.all(np.abs(u[:, 0] - log.u[:, 0]) < 0.05 * log.u[:, 0])  # and close to the applied thrust


def test_duplicate_attitude_gives_no_second_tick(flight) -> None:
    log, msgs = flight
    doubled = [x for m in msgs for x in ([m, copy.copy(m)] if m.get_type() == "ATTITUDE" else [m])]
    aligner, ticks = _run(doubled)
    assert len(ticks) == log.n
    assert aligner.stats(1).duplicates == log.n


def test_out_of_order_attitude_is_dropped(flight) -> None:
    log, msgs = flight
    samples = _samples(msgs)
    samples[12] = samples[12] + [samples[10][-1]]  # sample 10's ATTITUDE arrives again, two samples late
    aligner, ticks = _run(_flat(samples))
    assert len(ticks) == log.n
    np.testing.assert_allclose(_col(ticks, "t"), log.t, atol=5e-4)
    assert aligner.stats(1).out_of_order == 1


def test_gap_resets_the_next_tick(flight) -> None:
    log, msgs = flight
    samples = _samples(msgs)
    del samples[20:35]  # 1.5 s of silence
    aligner, ticks = _run(_flat(samples))
    assert [i for i, t in enumerate(ticks) if t.reset] == [0, 20]
    assert ticks[20].t == pytest.approx(log.t[35], abs=5e-4)
    assert np.all(np.isfinite(ticks[20].u))  # inputs that arrived just before the tick are fresh
    assert aligner.stats(1).gaps == 1


@pytest.mark.parametrize("n_before", [60, 30], ids=["back-more-than-reboot_s", "back-to-near-zero"])
def test_reboot_resets_the_vehicle(flight, n_before: int) -> None:
    log, msgs = flight
    samples = _samples(msgs)
    aligner, ticks = _run(_flat(samples[:n_before] + samples))
    assert len(ticks) == n_before + log.n
    assert [i for i, t in enumerate(ticks) if t.reset] == [0, n_before]
    after = ticks[n_before:]
    np.testing.assert_allclose(_col(after, "y"), log.y_meas, **F32)  # yaw unwrapping restarted
    np.testing.assert_allclose(_col(after, "u"), log.u, **F32)
    assert aligner.stats(1).reboots == 1


def test_reboot_forgets_values_held_before_it(flight) -> None:
    log, msgs = flight
    samples = _samples(msgs)
    restart = [_without(s, "ACTUATOR_CONTROL_TARGET", "ALTITUDE", "HIGHRES_IMU") for s in samples[:3]]
    _, ticks = _run(_flat(samples + restart))
    assert len(ticks) == log.n + 3
    for t in ticks[log.n:]:
        assert np.all(np.isnan(t.u)) and np.isnan(t.y[0]) and np.all(np.isnan(t.accel))


def test_vehicles_are_independent(flight) -> None:
    log1, msgs1 = flight
    log2 = simulate(scenario(duration_s=3, rate_hz=20, seed=2, reference={"kind": "paper"}))
    s1, s2 = _samples(msgs1), _samples(_decode(log2, sysid=2))
    interleaved = [m for k in range(max(len(s1), len(s2))) for s in (s2, s1) if k < len(s) for m in s[k]]
    aligner, ticks = _run(interleaved)
    assert aligner.vehicles() == [1, 2]
    for sysid, log in ((1, log1), (2, log2)):
        mine = [t for t in ticks if t.sysid == sysid]
        np.testing.assert_allclose(_col(mine, "y"), log.y_meas, **F32)
        np.testing.assert_allclose(_col(mine, "u"), log.u, **F32)
        assert [t.reset for t in mine] == [True] + [False] * (log.n - 1)
        assert aligner.stats(sysid).ticks == log.n


def test_stale_inputs_give_nan(flight) -> None:
    log, msgs = flight
    samples = _samples(msgs)
    samples[11:] = [_without(s, "ACTUATOR_CONTROL_TARGET") for s in samples[11:]]
    _, ticks = _run(_flat(samples))
    u = _col(ticks, "u")
    np.testing.assert_allclose(u[10:20], np.tile(log.u[10], (10, 1)), **F32)  # held up to 1 s (20 is the edge)
    assert np.all(np.isnan(u[21:]))
    assert np.all(np.isfinite(_col(ticks, "y")))


def test_missing_altitude_gives_nan_z(flight) -> None:
    _, msgs = flight
    _, ticks = _run(_without(msgs, "ALTITUDE"))
    y = _col(ticks, "y")
    assert np.all(np.isnan(y[:, 0])) and np.all(np.isfinite(y[:, 1:]))


def test_missing_imu_gives_nan_accel(flight) -> None:
    _, msgs = flight
    _, ticks = _run(_without(msgs, "HIGHRES_IMU"))
    assert np.all(np.isnan(_col(ticks, "accel")))


def test_missing_inputs_are_reported(flight) -> None:
    _, msgs = flight
    aligner, ticks = _run(_without(msgs, "ACTUATOR_CONTROL_TARGET"))
    assert np.all(np.isnan(_col(ticks, "u")))
    stats = aligner.stats(1)
    assert not stats.has_inputs and math.isnan(stats.input_rate_hz)


def test_input_rate_is_observed(flight) -> None:
    _, msgs = flight
    aligner, _ = _run(msgs)
    stats = aligner.stats(1)
    assert stats.has_inputs and stats.inputs == 60
    assert stats.input_rate_hz == pytest.approx(10.0)


@pytest.mark.parametrize(("field", "value"), [("roll", math.nan), ("yaw", math.inf), ("pitchspeed", 1e30)])
def test_invalid_attitude_gives_no_tick(flight, field: str, value: float) -> None:
    log, msgs = flight
    samples = _samples(msgs)
    samples[5][-1] = _with(samples[5][-1], **{field: value})
    aligner, ticks = _run(_flat(samples))
    assert len(ticks) == log.n - 1
    assert aligner.stats(1).invalid == 1


def test_invalid_values_keep_the_previous_ones(flight) -> None:
    log, msgs = flight
    samples = _samples(msgs)
    samples[5] = [_with(m, altitude_relative=math.nan) if m.get_type() == "ALTITUDE"
                  else _with(m, controls=[1e30] * 8) if m.get_type() == "ACTUATOR_CONTROL_TARGET"
                  else _with(m, xacc=math.inf) if m.get_type() == "HIGHRES_IMU" else m for m in samples[5]]
    aligner, ticks = _run(_flat(samples))
    np.testing.assert_allclose(ticks[5].y[0], log.y_meas[4, 0], **F32)
    np.testing.assert_allclose(ticks[5].u, log.u[4], **F32)
    np.testing.assert_allclose(ticks[5].accel, log.accel[4], **F32)
    assert aligner.stats(1).invalid == 3


def _with_before_attitude(msgs: list, make) -> list:
    """The stream with make(k) inserted before the k-th ATTITUDE."""
    return _flat(s[:-1] + [_encode(make(k)), s[-1]] for k, s in enumerate(_samples(msgs)))


@pytest.mark.parametrize("source", list(AltitudeSource))
def test_altitude_sources(flight, source: AltitudeSource) -> None:
    log, msgs = flight
    z = log.y_meas[:, 0]
    if source is AltitudeSource.LOCAL_POSITION_NED:
        msgs = _with_before_attitude(msgs, lambda k: mavlink.MAVLink_local_position_ned_message(
            int(log.t[k] * 1000), 0.0, 0.0, -z[k], 0.0, 0.0, 0.0))
    elif source is AltitudeSource.VFR_HUD:
        msgs = _with_before_attitude(msgs, lambda k: mavlink.MAVLink_vfr_hud_message(0.0, 0.0, 0, 50, z[k], 0.0))
    elif source is AltitudeSource.SCALED_PRESSURE:  # the standard atmosphere from 200 m AMSL; z above the first
        msgs = _with_before_attitude(msgs, lambda k: mavlink.MAVLink_scaled_pressure_message(
            int(log.t[k] * 1000), 1013.25 * (1.0 - (200.0 + z[k]) / 44330.77) ** (1 / 0.190263), 0.0, 2000))
        z = z - z[0]
    elif source is AltitudeSource.HIGHRES_IMU:  # the simulator's pressure_alt is Z: z above the first reading
        z = z - z[0]
    others = [s.name for s in AltitudeSource if s is not source and s is not AltitudeSource.HIGHRES_IMU]
    _, ticks = _run(_without(msgs, *others), Aligner(VehicleProfile(altitude=source)))
    tol = {"atol": 5e-4} if source is AltitudeSource.GLOBAL_POSITION_INT else F32  # relative_alt is in mm
    if source is AltitudeSource.SCALED_PRESSURE:
        tol = {"atol": 0.01}  # press_abs is a float32 of hPa: ~1 mm at 1000 hPa
    np.testing.assert_allclose(_col(ticks, "y")[:, 0], z, **tol)


def test_scaled_imu_is_converted_from_mg(flight) -> None:
    log, msgs = flight
    mg = np.round(log.accel / 9.80665 * 1000.0).astype(int)
    stream = _with_before_attitude(_without(msgs, "HIGHRES_IMU"), lambda k: mavlink.MAVLink_scaled_imu_message(
        int(log.t[k] * 1000), *(int(v) for v in mg[k]), 0, 0, 0, 0, 0, 0))
    _, ticks = _run(stream)
    np.testing.assert_allclose(_col(ticks, "accel"), mg * 9.80665e-3, rtol=1e-12)


def test_highres_imu_is_preferred_to_scaled_imu(flight) -> None:
    log, msgs = flight
    stream = _with_before_attitude(msgs, lambda k: mavlink.MAVLink_scaled_imu_message(
        int(log.t[k] * 1000), 0, 0, -1000, 0, 0, 0, 0, 0, 0))
    _, ticks = _run(stream)
    np.testing.assert_allclose(_col(ticks, "accel"), log.accel, **F32)


def test_bad_data_and_unused_types_are_ignored(flight) -> None:
    _, msgs = flight
    aligner = Aligner()
    assert aligner.feed(mavlink.MAVLink_bad_data(b"\xfd\x00", "invalid MAVLink prefix")) == []
    for m in msgs:
        if m.get_type() in ("HEARTBEAT", "SYS_STATUS"):
            assert aligner.feed(m) == []
    assert aligner.vehicles() == []


def test_yaw_unwrapping_follows_the_shortest_turn() -> None:
    aligner = Aligner()
    yaws = [3.0, -3.0, 3.1, -3.1, -2.0]  # across +-pi forwards, back, forwards again, then an ordinary turn
    ticks = [t for k, yaw in enumerate(yaws) for t in aligner.feed(_encode(mavlink.MAVLink_attitude_message(
        100 * (k + 1), 0.0, 0.0, yaw, 0.0, 0.0, 0.0)))]
    unwrapped = _col(ticks, "y")[:, 3]
    np.testing.assert_allclose(np.vectorize(wrap_angle)(unwrapped), np.vectorize(wrap_angle)(yaws), atol=1e-6)
    np.testing.assert_allclose(np.diff(unwrapped), [2 * math.pi - 6.0, 6.1 - 2 * math.pi, 2 * math.pi - 6.2, 1.1],
                               atol=1e-6)


@pytest.mark.parametrize(("pwm", "signs"), [
    ((1500, 1600, 1600, 1500), (1, 0, 0)),  # left motors (2 rear-left, 3 front-left) faster: roll right
    ((1600, 1500, 1600, 1500), (0, 1, 0)),  # front motors (1, 3) faster: pitch up
    ((1600, 1600, 1500, 1500), (0, 0, 1)),  # counter-clockwise motors (1, 2) faster: yaw right
])
def test_servo_output_raw_of_an_ardupilot_quad_x(pwm: tuple, signs: tuple) -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    aligner = Aligner(VehicleProfile.of_frame(Frame.X, inputs=InputSource.SERVO_OUTPUT_RAW))
    parser = mavlink.MAVLink(None)
    for msg in (mavlink.MAVLink_servo_output_raw_message(100_000, 0, *pwm, 0, 0, 0, 0),
                mavlink.MAVLink_attitude_message(100, 0, 0, 0, 0, 0, 0)):
        (decoded,) = parser.parse_buffer(msg.pack(mav))
        ticks = aligner.feed(decoded)
    (tick,) = ticks
    p = QuadParams()
    omega = [(x - 1000) * 1e-3 * p.omega_max for x in pwm]
    assert tick.u[0] == pytest.approx(p.b * sum(o * o for o in omega))
    assert [int(np.sign(round(v, 9))) for v in tick.u[1:]] == list(signs)


def _servo_tick(profile: VehicleProfile, pwm: tuple) -> object:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    aligner, parser = Aligner(profile), mavlink.MAVLink(None)
    for msg in (mavlink.MAVLink_servo_output_raw_message(100_000, 0, *pwm, 0, 0, 0, 0),
                mavlink.MAVLink_attitude_message(100, 0, 0, 0, 0, 0, 0)):
        (decoded,) = parser.parse_buffer(msg.pack(mav))
        ticks = aligner.feed(decoded)
    (tick,) = ticks
    return tick


@pytest.mark.parametrize(("pwm", "signs"), [
    ((1500, 1600, 1500, 1500), (1, 0, 1)),  # motor 2 (left, counter-clockwise) faster: roll right, yaw right
    ((1500, 1500, 1600, 1500), (0, 1, -1)),  # motor 3 (front, clockwise) faster: pitch up, yaw left
    ((1600, 1600, 1500, 1500), (0, 0, 1)),  # counter-clockwise motors (1 right, 2 left) faster: yaw right
])
def test_servo_output_raw_of_an_ardupilot_quad_plus(pwm: tuple, signs: tuple) -> None:
    tick = _servo_tick(VehicleProfile.of_frame(Frame.ARDUPILOT_PLUS, inputs=InputSource.SERVO_OUTPUT_RAW), pwm)
    assert [int(np.sign(round(v, 9))) for v in tick.u[1:]] == list(signs)


def test_servo_output_raw_through_ardupilots_thrust_curve() -> None:
    """MOT_THST_EXPO 0.65, MOT_SPIN_MIN 0.15, MOT_SPIN_MAX 0.95: 1550 us is half the spin range, a = 0.5, so a
    thrust of 0.35 * 0.5 + 0.65 * 0.25 of max_n; at or below spin_min none."""
    curve = ThrustCurve(pwm_min=1000, pwm_max=2000, spin_min=0.15, spin_max=0.95, expo=0.65, max_n=1.0)
    profile = VehicleProfile.of_frame(Frame.ARDUPILOT_PLUS, inputs=InputSource.SERVO_OUTPUT_RAW, thrust=curve,
                                      arm_m=1.0, yaw_m=1.0)
    assert _servo_tick(profile, (1550, 1550, 1550, 1550)).u == pytest.approx([4 * 0.3375, 0, 0, 0], abs=1e-12)
    assert _servo_tick(profile, (1100, 1150, 1000, 1550)).u[0] == pytest.approx(0.3375)


def test_servo_channels_follow_the_profiles_motor_outputs() -> None:
    """A motor driven by another servo channel (ArduPilot's SERVOn_FUNCTION) is read from that channel."""
    plus = VehicleProfile.of_frame(Frame.ARDUPILOT_PLUS, inputs=InputSource.SERVO_OUTPUT_RAW)
    swapped = plus.with_changes(motors=tuple(replace(m, output=5 - m.output) for m in plus.motors))
    a, b = _servo_tick(plus, (1500, 1600, 1550, 1450)).u, _servo_tick(swapped, (1450, 1550, 1600, 1500)).u
    np.testing.assert_allclose(a, b)


def test_ardupilots_highres_imu_magnetometer_scale_does_not_drop_the_imu(flight) -> None:
    """ArduPilot fills HIGHRES_IMU.xmag/ymag/zmag with milligauss x 1000 (a 0.5 gauss field reads 500000): the
    aligner does not use the magnetometer, so such values must not make the message count as corrupt."""
    log, msgs = flight
    stream = [_with(m, xmag=250_000.0, ymag=-120_000.0, zmag=480_000.0) if m.get_type() == "HIGHRES_IMU" else m
              for m in msgs]
    aligner, ticks = _run(stream, Aligner(VehicleProfile(altitude=AltitudeSource.HIGHRES_IMU)))
    assert aligner.stats(1).invalid == 0
    np.testing.assert_allclose(_col(ticks, "accel"), log.accel, **F32)
    z = log.y_meas[:, 0]
    np.testing.assert_allclose(_col(ticks, "y")[:, 0], z - z[0], atol=1e-5)  # pressure_alt, the barometer


def test_raw_imu_takes_the_profiles_scale(flight) -> None:
    log, msgs = flight
    counts = np.round(log.accel * 100.0).astype(int)  # a sensor whose counts are cm/s^2
    stream = _with_before_attitude(_without(msgs, "HIGHRES_IMU"), lambda k: mavlink.MAVLink_raw_imu_message(
        int(log.t[k] * 1e6), *(int(v) for v in counts[k]), 0, 0, 0, 0, 0, 0))
    _, ticks = _run(stream, Aligner(VehicleProfile(raw_imu_scale=0.01)))
    np.testing.assert_allclose(_col(ticks, "accel"), counts * 0.01, rtol=1e-12)


def test_the_barometer_is_taken_from_its_first_calibrated_reading(flight) -> None:
    """ArduPilot's HIGHRES_IMU.pressure_alt is above sea level, and exactly 0 until its barometer is calibrated:
    z is 0 until then, and above the first calibrated reading after (no step of the site's elevation)."""
    log, msgs = flight
    z = log.y_meas[:, 0]
    imu = [m for m in msgs if m.get_type() == "HIGHRES_IMU"]
    site = 1580.0
    stream = [_with(m, pressure_alt=0.0 if k < 20 else site + m.pressure_alt) for k, m in enumerate(imu)]
    by_id = {id(m): s for m, s in zip(imu, stream, strict=True)}
    _, ticks = _run([by_id.get(id(m), m) for m in msgs], Aligner(VehicleProfile(altitude=AltitudeSource.HIGHRES_IMU)))
    got = _col(ticks, "y")[:, 0]
    np.testing.assert_array_equal(got[:20], 0.0)
    np.testing.assert_allclose(got[20:], z[20:] - z[20], atol=2e-4)  # float32 of 1580 m: ~0.1 mm
