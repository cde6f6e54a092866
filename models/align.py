"""The telemetry aligner: decoded pymavlink messages of one or more vehicles in, model ticks out.

Each vehicle (MAVLink sysid) has its own state. ATTITUDE completes a tick, timed by its
time_boot_ms; the latest altitude, control inputs and specific force are held to it, and the latest
compass reading and GPS altitude with their ages (a compass is often read slower than its message is
sent: a reading is new when it differs from the last; each is timed by the tick before it arrived). A held value
is stale, and the tick carries NaN for it, once more than `stale_s` has passed since the first tick
it was held to. Ages are thus measured on the vehicle's ATTITUDE clock, so the other messages' own
timestamps (whose clocks and widths differ by autopilot and message) are never needed.

Robustness: BAD_DATA and unused message types are ignored; a message with a NaN, infinite or
absurd value contributes nothing; a duplicated or out-of-order ATTITUDE is dropped; a gap longer
than `gap_s`, an estimator reset the autopilot announces (the profile's estimator_resets) or a
reboot (time_boot_ms back by more than `reboot_s`, or back to within `boot_s` of zero) makes the
next tick a reset tick, and a reboot also forgets everything held before it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from quadfdi.core.profile import AltitudeSource, InputSource, VehicleProfile

from .tick import Tick

_NAN3 = (math.nan,) * 3
_NAN4 = (math.nan,) * 4
_TWO_PI = 2.0 * math.pi
_G = 9.80665  # m/s^2 per g, as MAVLink's mG units use it
# Magnitudes beyond these are corrupt data, not flight: the message is dropped.
_MAX_ANGLE = 7.0  # rad (ATTITUDE angles are within [-pi, pi], some autopilots send yaw in [0, 2 pi))
_MAX_RATE = 1000.0  # rad/s
_MAX_ALT = 1.0e5  # m
_MAX_ACCEL = 1.0e4  # m/s^2
_MAX_INPUT = 1.0e6  # N, N m
# SERVO_OUTPUT_RAW values outside this range (0 = output disabled, 65535 = unused) are not motor commands.
_PWM_MIN, _PWM_MAX = 800, 2200
# IMU messages: (preference, scale of xacc/yacc/zacc to m/s^2). Once a better one has been seen from a vehicle,
# worse ones are ignored (autopilots often send several, from different sensors). SCALED_IMU is in mG; RAW_IMU's
# scale is the profile's raw_imu_scale (raw counts are sensor-specific; ArduPilot sends mG, the default).
_IMU = {"RAW_IMU": (0, _G * 1e-3), "SCALED_IMU": (1, _G * 1e-3), "HIGHRES_IMU": (2, 1.0)}


_ALTITUDE_FIELDS = {
    AltitudeSource.ALTITUDE: ("ALTITUDE", lambda m: m.altitude_relative),
    AltitudeSource.GLOBAL_POSITION_INT: ("GLOBAL_POSITION_INT", lambda m: m.relative_alt * 1e-3),
    AltitudeSource.LOCAL_POSITION_NED: ("LOCAL_POSITION_NED", lambda m: -m.z),
    AltitudeSource.VFR_HUD: ("VFR_HUD", lambda m: m.alt),
    AltitudeSource.HIGHRES_IMU: ("HIGHRES_IMU", lambda m: m.pressure_alt),  # m; see _barometer_altitude
    AltitudeSource.SCALED_PRESSURE: ("SCALED_PRESSURE", lambda m: m.press_abs),  # hPa; see _pressure_altitude
}
#: servo1_raw .. servo16_raw, by 1-based channel.
_SERVO_FIELDS = {n: f"servo{n}_raw" for n in range(1, 17)}


@dataclass
class VehicleStats:
    """What happened to one vehicle's stream, for a replay summary and for checking the model applies."""

    ticks: int = 0  # ticks emitted
    resets: int = 0  # ticks with reset=True (first tick, gaps and reboots)
    gaps: int = 0  # ATTITUDE silent for more than gap_s
    reboots: int = 0  # time_boot_ms restarted
    duplicates: int = 0  # ATTITUDE repeating the last time_boot_ms, dropped
    out_of_order: int = 0  # ATTITUDE older than the last one, dropped
    invalid: int = 0  # messages dropped for NaN, infinite or absurd values
    estimator_resets: int = 0  # STATUSTEXTs by which the autopilot said its estimator reset (profile.estimator_resets)
    inputs: int = 0  # control-input messages accepted (of the configured InputSource)
    input_first_t: float = math.nan  # tick time at the first input timed since the last reboot, s
    input_last_t: float = math.nan  # tick time at the latest input, s
    inputs_timed: int = 0  # inputs from input_first_t to input_last_t, inclusive

    @property
    def has_inputs(self) -> bool:
        """Whether any control input was ever seen (without them the model does not apply)."""
        return self.inputs > 0

    @property
    def input_rate_hz(self) -> float:
        """Observed control-input rate (messages/s), NaN until inputs span two distinct tick times."""
        span = self.input_last_t - self.input_first_t
        return (self.inputs_timed - 1) / span if span > 0.0 else math.nan


class _Held:
    """A value held to the ticks that follow it, with the time of the first tick it was held to."""

    __slots__ = ("value", "since")

    def __init__(self) -> None:
        self.value: Any = None
        self.since = math.nan

    def set(self, value: Any) -> None:
        self.value = value
        self.since = math.nan

    def held_over(self, t: float, stale_s: float) -> bool:
        """At tick time t the value is still used although none arrived since the last tick (a lost
        message); once stale it is missing instead."""
        return self.value is not None and self.since == self.since and t - self.since <= stale_s

    def take(self, t: float, stale_s: float, missing: Any) -> Any:
        """The value at tick time t, or `missing` when there is none or it is stale."""
        if self.value is None:
            return missing
        if self.since != self.since:  # NaN: first tick since it arrived
            self.since = t
        return missing if t - self.since > stale_s else self.value

    def forget_old(self) -> None:
        """Drop the value if it was already held to a tick (keep one that arrived since the last)."""
        if self.since == self.since:
            self.value = None


class _Vehicle:
    """Per-sysid state."""

    __slots__ = ("alt", "u", "accel", "imu_rank", "last_ms", "last_t", "yaw", "reset", "stats", "p0", "mag", "mag_t",
                 "gps", "gps_us", "gps_t")

    def __init__(self) -> None:
        self.alt = _Held()
        self.u = _Held()
        self.accel = _Held()
        self.imu_rank = -1
        self.last_ms = -1  # time_boot_ms of the last tick; -1 before the first
        self.last_t = math.nan  # its time, s: the vehicle's clock
        self.yaw = math.nan  # last unwrapped yaw; NaN restarts the unwrapping
        self.reset = True
        self.stats = VehicleStats()
        self.p0 = math.nan  # the ground reference of a barometric altitude: the first reading since boot
        self.mag: tuple[float, float, float] | None = None  # the latest compass reading unlike the one before
        self.mag_t = math.nan  # the tick time before it arrived (its age is measured on the ATTITUDE clock)
        self.gps: float | None = None  # the latest GPS altitude of a 3D fix (m above mean sea level)
        self.gps_us = -1  # its GPS_RAW_INT.time_usec: a repeat of it is no new reading
        self.gps_t = math.nan  # the tick time before it arrived

    def reboot(self) -> None:
        """Start the vehicle afresh, keeping only what arrived since the last tick (the new boot's first sample)."""
        self.alt.forget_old()
        self.u.forget_old()
        self.accel.forget_old()
        self.imu_rank = -1
        self.yaw = math.nan
        self.reset = True
        self.p0 = math.nan
        self.mag, self.mag_t = None, math.nan
        self.gps, self.gps_us, self.gps_t = None, -1, math.nan
        s = self.stats
        s.reboots += 1
        s.input_first_t = s.input_last_t = math.nan
        s.inputs_timed = 0


class Aligner:
    """Turns a stream of decoded MAVLink messages into Ticks; call `feed` for every message."""

    def __init__(self, profile: VehicleProfile | None = None, reboot_s: float = 5.0, boot_s: float = 1.0) -> None:
        """`profile` says which messages give the altitude and inputs, and how motor PWM becomes inputs;
        `reboot_s` and `boot_s` (s) tell a reboot from an out-of-order ATTITUDE."""
        profile = profile or VehicleProfile()
        if not all(x > 0.0 for x in (profile.stale_s, profile.gap_s, reboot_s, boot_s)):
            raise ValueError("stale_s, gap_s, reboot_s and boot_s must be > 0")
        self.profile = profile
        self._body_rates = profile.body_rates
        self.stale_s, self.gap_s = profile.stale_s, profile.gap_s
        self._reboot_ms, self._boot_ms = reboot_s * 1000.0, boot_s * 1000.0
        self._vehicles: dict[int, _Vehicle] = {}
        alt_type, alt_read = _ALTITUDE_FIELDS[profile.altitude]
        #: The messages configured for the altitude and the control inputs (for saying what is missing).
        self.altitude_message, self.inputs_message = alt_type, profile.inputs_message
        if profile.altitude is AltitudeSource.SCALED_PRESSURE:
            altitude = self._pressure_altitude
        elif profile.altitude is AltitudeSource.HIGHRES_IMU:
            altitude = self._barometer_altitude
        else:
            altitude = self._altitude_handler(alt_read)
        handlers: dict[str, list[Callable[[_Vehicle, Any], Any]]] = {"ATTITUDE": [self._attitude]}
        for name in _IMU:
            handlers.setdefault(name, []).append(self._imu)
        handlers.setdefault(alt_type, []).append(altitude)
        handlers.setdefault("GPS_RAW_INT", []).append(self._gps)
        if profile.estimator_resets:
            handlers["STATUSTEXT"] = [self._statustext]
        if profile.inputs is InputSource.ACTUATOR_CONTROL_TARGET:
            handlers.setdefault("ACTUATOR_CONTROL_TARGET", []).append(self._actuator_control_target)
        else:
            self._mixer = self._servo_mixer(profile)
            handlers.setdefault("SERVO_OUTPUT_RAW", []).append(self._servo_output_raw)
        self._handlers = {name: fns[0] if len(fns) == 1 else _both(*fns) for name, fns in handlers.items()}

    def feed(self, msg: Any) -> list[Tick]:
        """Take one decoded message; return the ticks it completes (none, or one on a valid ATTITUDE).

        Never raises on field values: a message with NaN, infinite or absurd ones is counted and dropped."""
        handler = self._handlers.get(msg.get_type())
        if handler is None:
            return []
        sysid = msg.get_srcSystem()
        vehicle = self._vehicles.get(sysid)
        if vehicle is None:
            vehicle = self._vehicles[sysid] = _Vehicle()
        tick = handler(vehicle, msg)
        return [] if tick is None else [Tick(sysid, *tick)]

    def vehicles(self) -> list[int]:
        """The sysids seen so far (of vehicles that sent any message the aligner uses), ascending."""
        return sorted(self._vehicles)

    def stats(self, sysid: int) -> VehicleStats:
        """A snapshot of one vehicle's counters; KeyError for a sysid never seen."""
        return replace(self._vehicles[sysid].stats)

    # Handlers: (vehicle, msg) -> None, or the Tick fields after sysid when the message completes a tick.

    def _attitude(self, v: _Vehicle, m: Any) -> tuple | None:
        roll, pitch, yaw = m.roll, m.pitch, m.yaw
        p, q, r = m.rollspeed, m.pitchspeed, m.yawspeed
        if not (-_MAX_ANGLE <= roll <= _MAX_ANGLE and -_MAX_ANGLE <= pitch <= _MAX_ANGLE
                and -_MAX_ANGLE <= yaw <= _MAX_ANGLE and -_MAX_RATE <= p <= _MAX_RATE
                and -_MAX_RATE <= q <= _MAX_RATE and -_MAX_RATE <= r <= _MAX_RATE):
            v.stats.invalid += 1
            return None
        ms = m.time_boot_ms
        s = v.stats
        if v.last_ms >= 0:
            back = v.last_ms - ms
            if back == 0:
                s.duplicates += 1
                return None
            if back > 0:
                if back <= self._reboot_ms and not (ms < self._boot_ms and back > self._boot_ms):
                    s.out_of_order += 1
                    return None
                v.reboot()
            elif (ms - v.last_ms) > self.gap_s * 1000.0:
                s.gaps += 1
                v.reset = True
        if self._body_rates:
            p, q, r = euler_rates(roll, pitch, p, q, r)
        t = ms * 1e-3
        v.last_ms, v.last_t = ms, t
        prev = v.yaw
        if prev == prev:
            yaw = prev + ((yaw - prev + math.pi) % _TWO_PI - math.pi)
        v.yaw = yaw
        stale = self.stale_s
        reset, v.reset = v.reset, False
        s.ticks += 1
        s.resets += reset
        held = v.alt.held_over(t, stale) or v.u.held_over(t, stale) or v.accel.held_over(t, stale)
        return (
            t,
            np.array((v.alt.take(t, stale, math.nan), roll, pitch, yaw)),
            np.array((p, q, r)),
            np.array(v.accel.take(t, stale, _NAN3)),
            np.array(v.u.take(t, stale, _NAN4)),
            reset,
            held,
            None if v.mag is None or not t - v.mag_t <= stale else np.array((*v.mag, t - v.mag_t)),
            None if v.gps is None or not t - v.gps_t <= stale else np.array((v.gps, t - v.gps_t)),
        )

    @staticmethod
    def _altitude_handler(read: Callable[[Any], float]) -> Callable[[_Vehicle, Any], None]:
        """A handler holding the altitude that `read(msg)` returns (m, up)."""

        def handle(v: _Vehicle, m: Any) -> None:
            z = read(m)
            if -_MAX_ALT <= z <= _MAX_ALT:
                v.alt.set(z)
            else:
                v.stats.invalid += 1

        return handle

    def _imu(self, v: _Vehicle, m: Any) -> None:
        rank, scale = _IMU[m.get_type()]
        if rank == 0:
            scale = self.profile.raw_imu_scale
        if rank < v.imu_rank:
            return
        ax, ay, az = m.xacc * scale, m.yacc * scale, m.zacc * scale
        if -_MAX_ACCEL <= ax <= _MAX_ACCEL and -_MAX_ACCEL <= ay <= _MAX_ACCEL and -_MAX_ACCEL <= az <= _MAX_ACCEL:
            v.imu_rank = rank
            v.accel.set((ax, ay, az))
        else:
            v.stats.invalid += 1
            return
        mag = (m.xmag, m.ymag, m.zmag)
        # a compass is often read slower than the IMU message is sent: a new reading is one that differs from the
        # last, timed by the tick before it (all zero: no compass; non-finite: corrupt, dropped)
        if mag != v.mag and mag != (0, 0, 0) and all(math.isfinite(x) for x in mag):
            v.mag, v.mag_t = mag, v.last_t

    @staticmethod
    def _gps(v: _Vehicle, m: Any) -> None:
        """GPS_RAW_INT.alt (mm above mean sea level) of a 3D fix or better, an independent height; a reading is new
        when its time_usec is."""
        if m.fix_type < 3 or m.time_usec == v.gps_us:
            return
        alt = m.alt * 1e-3
        if not -_MAX_ALT <= alt <= _MAX_ALT:
            v.stats.invalid += 1
            return
        v.gps, v.gps_us, v.gps_t = alt, m.time_usec, v.last_t

    def _statustext(self, v: _Vehicle, m: Any) -> None:
        """The autopilot saying its estimator reset (the profile's estimator_resets): the next tick restarts
        the model's history, as after a gap."""
        if m.get_srcComponent() != mavlink.MAV_COMP_ID_AUTOPILOT1:
            return
        text = m.text.lower() if isinstance(m.text, str) else ""
        if any(phrase in text for phrase in self.profile.estimator_resets):
            v.reset = True
            v.stats.estimator_resets += 1

    def _actuator_control_target(self, v: _Vehicle, m: Any) -> None:
        """Group 0 in this project's SI convention: controls[0..3] = U_phi, U_theta, U_psi, U_z."""
        if m.group_mlx != 0:
            return
        c = m.controls
        self._input(v, (c[3], c[0], c[1], c[2]))

    @staticmethod
    def _servo_mixer(profile: VehicleProfile) -> Callable[[Any], tuple | None]:
        """PWM -> inputs: each motor's thrust from the profile's thrust curve, U_z = sum of thrusts,
        U_phi, U_theta = arm_m sum roll_i/pitch_i T_i, U_psi = yaw_m sum yaw_i T_i (see core.profile)."""
        c = profile.thrust
        per_us = 1.0 / ((c.pwm_max - c.pwm_min) * (c.spin_max - c.spin_min))
        start = c.pwm_min + c.spin_min * (c.pwm_max - c.pwm_min)  # PWM at a = 0
        lin, sq, max_n = 1.0 - c.expo, c.expo, c.max_n
        fields = tuple(_SERVO_FIELDS[m.output] for m in profile.motors)
        roll = tuple(profile.arm_m * m.roll for m in profile.motors)
        pitch = tuple(profile.arm_m * m.pitch for m in profile.motors)
        yaw = tuple(profile.yaw_m * m.yaw for m in profile.motors)

        def mix(m: Any) -> tuple | None:
            pwms = [getattr(m, name) for name in fields]
            if not all(_PWM_MIN <= x <= _PWM_MAX for x in pwms):
                return None
            thrust = []
            for x in pwms:
                a = min(max((x - start) * per_us, 0.0), 1.0)
                thrust.append(max_n * (lin * a + sq * a * a))
            t1, t2, t3, t4 = thrust
            return (t1 + t2 + t3 + t4, roll[0] * t1 + roll[1] * t2 + roll[2] * t3 + roll[3] * t4,
                    pitch[0] * t1 + pitch[1] * t2 + pitch[2] * t3 + pitch[3] * t4,
                    yaw[0] * t1 + yaw[1] * t2 + yaw[2] * t3 + yaw[3] * t4)

        return mix

    def _servo_output_raw(self, v: _Vehicle, m: Any) -> None:
        """Motor PWM (port 0: channels 1-16) -> inputs through the profile's thrust curve and mixer."""
        if m.port != 0:
            return
        u = self._mixer(m)
        if u is None:
            v.stats.invalid += 1
            return
        self._input(v, u)

    @staticmethod
    def _barometer_altitude(v: _Vehicle, m: Any) -> None:
        """HIGHRES_IMU.pressure_alt (m; ArduPilot sends it above sea level) -> altitude above the vehicle's
        first calibrated reading since boot, as the other sources are relative to home: a site's elevation
        is no input."""
        z = m.pressure_alt
        if not -_MAX_ALT <= z <= _MAX_ALT:
            v.stats.invalid += 1
            return
        if v.p0 != v.p0:
            if z == 0.0:  # ArduPilot sends exactly 0 until the barometer is calibrated (~20 s after boot): ground
                v.alt.set(0.0)
                return
            v.p0 = z
        v.alt.set(z - v.p0)

    def _pressure_altitude(self, v: _Vehicle, m: Any) -> None:
        """SCALED_PRESSURE.press_abs (hPa) -> altitude above the vehicle's first reading since boot (the
        international standard atmosphere's barometric formula)."""
        p = m.press_abs
        if not 1.0 <= p <= 1200.0:
            v.stats.invalid += 1
            return
        if v.p0 != v.p0:
            v.p0 = p
        v.alt.set(44330.77 * (1.0 - (p / v.p0) ** 0.190263))

    @staticmethod
    def _input(v: _Vehicle, u: tuple) -> None:
        if not all(-_MAX_INPUT <= x <= _MAX_INPUT for x in u):
            v.stats.invalid += 1
            return
        v.u.set(u)
        s = v.stats
        s.inputs += 1
        if v.last_t == v.last_t:
            if s.inputs_timed == 0:
                s.input_first_t = v.last_t
            s.input_last_t = v.last_t
            s.inputs_timed += 1


def euler_rates(roll: float, pitch: float, p: float, q: float, r: float) -> tuple[float, float, float]:
    """The Euler angle rates (roll', pitch', yaw') of body rates p, q, r at that attitude (ZYX angles): what
    the model's ticks carry, so that a real autopilot's gyro integrates to its own angles in turns at any tilt."""
    s, c = math.sin(roll), math.cos(roll)
    cos_pitch = max(math.cos(pitch), 1e-3)
    turn = q * s + r * c
    return p + math.tan(pitch) * turn, q * c - r * s, turn / cos_pitch


def _both(*handlers: Callable[[_Vehicle, Any], Any]) -> Callable[[_Vehicle, Any], Any]:
    """One handler running several on the same message (HIGHRES_IMU as IMU and barometer); none completes a tick."""

    def handle(v: _Vehicle, m: Any) -> None:
        for handler in handlers:
            handler(v, m)

    return handle
