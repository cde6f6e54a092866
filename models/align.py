"""The telemetry aligner: decoded pymavlink messages of one or more vehicles in, model ticks out.

Each vehicle (MAVLink sysid) has its own state. ATTITUDE completes a tick, timed by its
time_boot_ms; the latest altitude, control inputs and specific force are held to it. A held value
is stale, and the tick carries NaN for it, once more than `stale_s` has passed since the first tick
it was held to. Ages are thus measured on the vehicle's ATTITUDE clock, so the other messages' own
timestamps (whose clocks and widths differ by autopilot and message) are never needed.

Robustness: BAD_DATA and unused message types are ignored; a message with a NaN, infinite or
absurd value contributes nothing; a duplicated or out-of-order ATTITUDE is dropped; a gap longer
than `gap_s` or a reboot (time_boot_ms back by more than `reboot_s`, or back to within `boot_s` of
zero) makes the next tick a reset tick, and a reboot also forgets everything held before it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Any

import numpy as np

from quadfdi.sim.plant import QuadParams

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
# worse ones are ignored (autopilots often send several, from different sensors). SCALED_IMU is in mG; RAW_IMU is
# taken in the same units, an approximation: raw counts are sensor-specific, though many autopilots send mG.
_IMU = {"RAW_IMU": (0, _G * 1e-3), "SCALED_IMU": (1, _G * 1e-3), "HIGHRES_IMU": (2, 1.0)}


class AltitudeSource(StrEnum):
    """Which message field gives the measured altitude z (m, positive up)."""

    ALTITUDE = "altitude"  # ALTITUDE.altitude_relative
    GLOBAL_POSITION_INT = "global_position_int"  # relative_alt, mm
    LOCAL_POSITION_NED = "local_position_ned"  # -z (NED is positive down)
    VFR_HUD = "vfr_hud"  # alt (AMSL on most autopilots: a constant offset from the others)


_ALTITUDE_FIELDS = {
    AltitudeSource.ALTITUDE: ("ALTITUDE", lambda m: m.altitude_relative),
    AltitudeSource.GLOBAL_POSITION_INT: ("GLOBAL_POSITION_INT", lambda m: m.relative_alt * 1e-3),
    AltitudeSource.LOCAL_POSITION_NED: ("LOCAL_POSITION_NED", lambda m: -m.z),
    AltitudeSource.VFR_HUD: ("VFR_HUD", lambda m: m.alt),
}


class InputSource(StrEnum):
    """Which message gives the control inputs (u_z, u_phi, u_theta, u_psi); a member's name is the message's."""

    ACTUATOR_CONTROL_TARGET = "actuator_control_target"  # group 0, this project's SI convention
    SERVO_OUTPUT_RAW = "servo_output_raw"  # motor PWM, inverted through the frame's mixer


class Frame(StrEnum):
    """The motor layout SERVO_OUTPUT_RAW's servo1..4 follow (for InputSource.SERVO_OUTPUT_RAW).

    PLUS: this project's simulator (quadfdi.sim.plant): motor 1 front, 2 rear, 3 left, 4 right;
          U_phi = l b (O3^2 - O4^2), U_theta = l b (O1^2 - O2^2), U_psi = d (O1^2 + O2^2 - O3^2 - O4^2).
    X:    ArduPilot's QUAD/X: motor 1 front right and 2 rear left spin counter-clockwise, 3 front left
          and 4 rear right clockwise; arms at 45 degrees, so the lever is l / sqrt(2):
          U_phi = l/sqrt(2) b (O2^2 + O3^2 - O1^2 - O4^2) (left side up: roll right),
          U_theta = l/sqrt(2) b (O1^2 + O3^2 - O2^2 - O4^2) (front up: pitch up),
          U_psi = d (O1^2 + O2^2 - O3^2 - O4^2) (counter-clockwise rotors turn the body clockwise:
          yaw right)."""

    PLUS = "plus"
    X = "x"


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

    __slots__ = ("alt", "u", "accel", "imu_rank", "last_ms", "last_t", "yaw", "reset", "stats")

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

    def reboot(self) -> None:
        """Start the vehicle afresh, keeping only what arrived since the last tick (the new boot's first sample)."""
        self.alt.forget_old()
        self.u.forget_old()
        self.accel.forget_old()
        self.imu_rank = -1
        self.yaw = math.nan
        self.reset = True
        s = self.stats
        s.reboots += 1
        s.input_first_t = s.input_last_t = math.nan
        s.inputs_timed = 0


class Aligner:
    """Turns a stream of decoded MAVLink messages into Ticks; call `feed` for every message."""

    def __init__(
        self,
        altitude: AltitudeSource = AltitudeSource.ALTITUDE,
        inputs: InputSource = InputSource.ACTUATOR_CONTROL_TARGET,
        params: QuadParams | None = None,
        frame: Frame = Frame.PLUS,
        stale_s: float = 1.0,
        gap_s: float = 1.0,
        reboot_s: float = 5.0,
        boot_s: float = 1.0,
    ) -> None:
        """`params` is needed for InputSource.SERVO_OUTPUT_RAW (b, d, arm, omega_max); times are in s."""
        if not all(x > 0.0 for x in (stale_s, gap_s, reboot_s, boot_s)):
            raise ValueError("stale_s, gap_s, reboot_s and boot_s must be > 0")
        self.stale_s, self.gap_s = stale_s, gap_s
        self._reboot_ms, self._boot_ms = reboot_s * 1000.0, boot_s * 1000.0
        self._params = params or QuadParams()
        self._frame = Frame(frame)
        self._vehicles: dict[int, _Vehicle] = {}
        alt_type, alt_read = _ALTITUDE_FIELDS[AltitudeSource(altitude)]
        #: The messages configured for the altitude and the control inputs (for saying what is missing).
        self.altitude_message, self.inputs_message = alt_type, InputSource(inputs).name
        self._handlers = {
            "ATTITUDE": self._attitude,
            alt_type: self._altitude_handler(alt_read),
            **dict.fromkeys(_IMU, self._imu),
        }
        if InputSource(inputs) is InputSource.ACTUATOR_CONTROL_TARGET:
            self._handlers["ACTUATOR_CONTROL_TARGET"] = self._actuator_control_target
        else:
            self._handlers["SERVO_OUTPUT_RAW"] = self._servo_output_raw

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

    @staticmethod
    def _imu(v: _Vehicle, m: Any) -> None:
        rank, scale = _IMU[m.get_type()]
        if rank < v.imu_rank:
            return
        ax, ay, az = m.xacc * scale, m.yacc * scale, m.zacc * scale
        if -_MAX_ACCEL <= ax <= _MAX_ACCEL and -_MAX_ACCEL <= ay <= _MAX_ACCEL and -_MAX_ACCEL <= az <= _MAX_ACCEL:
            v.imu_rank = rank
            v.accel.set((ax, ay, az))
        else:
            v.stats.invalid += 1

    def _actuator_control_target(self, v: _Vehicle, m: Any) -> None:
        """Group 0 in this project's SI convention: controls[0..3] = U_phi, U_theta, U_psi, U_z."""
        if m.group_mlx != 0:
            return
        c = m.controls
        self._input(v, (c[3], c[0], c[1], c[2]))

    def _servo_output_raw(self, v: _Vehicle, m: Any) -> None:
        """Motor PWM -> inputs, inverting the frame's mixer (see Frame): Omega_i = (pwm_i - 1000) / 1000 *
        Omega_max, F_i = b Omega_i^2, U_z = sum F_i, and the moments of the motor layout."""
        if m.port != 0:
            return
        pwms = (m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw)
        if not all(_PWM_MIN <= x <= _PWM_MAX for x in pwms):
            v.stats.invalid += 1
            return
        per_us = self._params.omega_max * 1e-3  # rad/s per us above 1000 us
        s1, s2, s3, s4 = ((per_us * min(max(x - 1000, 0), 1000)) ** 2 for x in pwms)  # Omega_i^2
        b, d, arm = self._params.b, self._params.d, self._params.arm
        if self._frame is Frame.PLUS:
            roll, pitch = arm * b * (s3 - s4), arm * b * (s1 - s2)
        else:
            lever = arm * b / math.sqrt(2.0)
            roll, pitch = lever * (s2 + s3 - s1 - s4), lever * (s1 + s3 - s2 - s4)
        self._input(v, (b * (s1 + s2 + s3 + s4), roll, pitch, d * (s1 + s2 - s3 - s4)))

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
