"""The vehicle profile: what a vehicle sends and how it maps to the model's ticks, as one typed object.

A profile names the autopilot, the message and field that give the altitude, the control inputs
(this project's ACTUATOR_CONTROL_TARGET in SI units, or motor PWM in SERVO_OUTPUT_RAW turned into
thrust by the autopilot's thrust curve and into moments by the frame's mixer), the IMU, and the
gap/stale settings. It is saved as TOML or JSON (by the file's suffix), travels in a model directory
(`profile.json`) and in the daemon's MCAP metadata, so that whoever builds a pipeline builds it the
same way. `quadfdi profile LOG` proposes one from a log.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from enum import StrEnum
from pathlib import Path
from typing import Any

from .errors import QuadfdiError, unreadable

FORMAT = "quadfdi-profile/1"
#: The STATUSTEXT phrases by which ArduPilot's EKF says it reset its yaw or switched its lane (core).
ARDUPILOT_RESETS = ("yaw alignment complete", "yaw aligned", "yaw reset", "lane switch", "primary changed")
#: The profile fields an option (flag, QUADFDI_* variable, config key) may set on any command.
PROFILE_OPTIONS = ("altitude", "inputs", "frame", "gap_s", "stale_s")


class ProfileError(QuadfdiError, ValueError):
    """A vehicle profile that is malformed, out of range or cannot be read."""


class Autopilot(StrEnum):
    """Which flight stack the vehicle runs."""

    QUADFDI = "quadfdi"  # this project's simulator
    ARDUPILOT = "ardupilot"
    PX4 = "px4"
    OTHER = "other"


class AltitudeSource(StrEnum):
    """Which message field gives the measured altitude z (m, positive up)."""

    ALTITUDE = "altitude"  # ALTITUDE.altitude_relative (this project's simulator, PX4)
    GLOBAL_POSITION_INT = "global_position_int"  # relative_alt, mm: the EKF's estimate
    LOCAL_POSITION_NED = "local_position_ned"  # -z (NED is positive down): the EKF's estimate
    VFR_HUD = "vfr_hud"  # alt (AMSL on most autopilots: a constant offset from the others)
    HIGHRES_IMU = "highres_imu"  # pressure_alt: the primary barometer (ArduPilot), against the first reading
    SCALED_PRESSURE = "scaled_pressure"  # press_abs (hPa) against the first reading: barometer 1


class InputSource(StrEnum):
    """Which message gives the control inputs (u_z, u_phi, u_theta, u_psi); a member's name is the message's."""

    ACTUATOR_CONTROL_TARGET = "actuator_control_target"  # group 0, this project's SI convention
    SERVO_OUTPUT_RAW = "servo_output_raw"  # motor PWM, through the thrust curve and the mixer


class ImuSource(StrEnum):
    """Which IMU message the vehicle is asked for (the aligner takes the best one that arrives:
    HIGHRES_IMU over SCALED_IMU over RAW_IMU); a member's name is the message's."""

    HIGHRES_IMU = "highres_imu"  # m/s^2
    SCALED_IMU = "scaled_imu"  # mG
    RAW_IMU = "raw_imu"  # counts, times raw_imu_scale


class Frame(StrEnum):
    """Named quad motor layouts (see `motors_of`): this project's simulator's `plus`; ArduPilot's QUAD
    frame types `ardupilot-plus` (FRAME_CLASS 1, FRAME_TYPE 0), `x` (1) and `h` (3)."""

    PLUS = "plus"
    ARDUPILOT_PLUS = "ardupilot-plus"
    X = "x"
    H = "h"


@dataclass(frozen=True)
class Motor:
    """One motor: the servo output channel (1-based) that drives it and its share of each moment, in
    ArduPilot's convention: roll > 0 on the left (its thrust rolls right), pitch > 0 at the front (it
    pitches up), yaw > 0 for a counter-clockwise rotor (its drag turns the body clockwise: yaw right)."""

    output: int
    roll: float
    pitch: float
    yaw: float


def _ardupilot_motor(number: int, angle_deg: float, yaw: float) -> Motor:
    """A motor as AP_MotorsMatrix::add_motor places it: `angle_deg` clockwise from the nose."""
    a = math.radians(angle_deg)
    return Motor(number, round(math.cos(a + math.pi / 2), 12) + 0.0, round(math.cos(a), 12) + 0.0, yaw)  # no -0.0


_CCW, _CW = 1.0, -1.0
#: Motor tables by frame; ArduPilot's as libraries/AP_Motors/AP_MotorsMatrix.cpp sets up a QUAD.
_FRAMES: dict[Frame, tuple[Motor, ...]] = {
    # this project's simulator (quadfdi.sim.plant): motor 1 front, 2 rear, 3 left, 4 right; 1 and 2 CCW
    Frame.PLUS: (Motor(1, 0.0, 1.0, _CCW), Motor(2, 0.0, -1.0, _CCW), Motor(3, 1.0, 0.0, _CW),
                 Motor(4, -1.0, 0.0, _CW)),
    Frame.ARDUPILOT_PLUS: (_ardupilot_motor(1, 90, _CCW), _ardupilot_motor(2, -90, _CCW),
                           _ardupilot_motor(3, 0, _CW), _ardupilot_motor(4, 180, _CW)),
    Frame.X: (_ardupilot_motor(1, 45, _CCW), _ardupilot_motor(2, -135, _CCW),
              _ardupilot_motor(3, -45, _CW), _ardupilot_motor(4, 135, _CW)),
    Frame.H: (_ardupilot_motor(1, 45, _CW), _ardupilot_motor(2, -135, _CW),
              _ardupilot_motor(3, -45, _CCW), _ardupilot_motor(4, 135, _CCW)),
}
#: ArduPilot's FRAME_TYPE for a QUAD (FRAME_CLASS 1), for the frames above.
ARDUPILOT_QUAD_TYPES = {0: Frame.ARDUPILOT_PLUS, 1: Frame.X, 3: Frame.H}


def motors_of(frame: Frame, outputs: dict[int, int] | None = None) -> tuple[Motor, ...]:
    """The frame's motors; `outputs` maps a motor number to the servo channel driving it where that is
    not the motor's own number (ArduPilot's SERVOn_FUNCTION = 32 + motor)."""
    outputs = outputs or {}
    return tuple(replace(m, output=outputs.get(m.output, m.output)) for m in _FRAMES[Frame(frame)])


@dataclass(frozen=True)
class ThrustCurve:
    """PWM -> one motor's thrust, as ArduPilot's motor library maps thrust to PWM, inverted:
    actuator = (pwm - pwm_min) / (pwm_max - pwm_min), a = (actuator - spin_min) / (spin_max - spin_min)
    clipped to [0, 1], thrust = max_n ((1 - expo) a + expo a^2) (battery compensation ignored).
    The defaults are this project's simulator (thrust b Omega^2 with Omega linear in PWM from 1000 us
    stopped to 2000 us at Omega_max = 600 rad/s): expo 1, max_n = b Omega_max^2."""

    pwm_min: float = 1000.0
    pwm_max: float = 2000.0
    spin_min: float = 0.0
    spin_max: float = 1.0
    expo: float = 1.0
    max_n: float = 5.4e-5 * 600.0**2

    def problem(self) -> str | None:
        """What is out of range, or None."""
        if not 0.0 < self.pwm_min < self.pwm_max <= 3000.0:
            return f"thrust.pwm_min {self.pwm_min:g} and pwm_max {self.pwm_max:g}: need 0 < min < max <= 3000"
        if not 0.0 <= self.spin_min < self.spin_max <= 1.0:
            return f"thrust.spin_min {self.spin_min:g} and spin_max {self.spin_max:g}: need 0 <= min < max <= 1"
        if not 0.0 <= self.expo <= 1.0:
            return f"thrust.expo {self.expo:g}: need 0 to 1"
        if not 0.0 < self.max_n < 1e5:
            return f"thrust.max_n {self.max_n:g}: need > 0"
        return None


@dataclass(frozen=True)
class VehicleProfile:
    """What a vehicle sends and how it becomes model ticks. Inputs in N and N m when the thrust curve's
    max_n and the levers are the vehicle's; with ArduPilot's defaults (max_n 1, levers 1) they are in
    units of one motor's full thrust, which a model identified from that vehicle's logs is fitted in."""

    autopilot: Autopilot = Autopilot.QUADFDI
    altitude: AltitudeSource = AltitudeSource.ALTITUDE
    inputs: InputSource = InputSource.ACTUATOR_CONTROL_TARGET
    imu: ImuSource = ImuSource.HIGHRES_IMU
    frame: Frame = Frame.PLUS
    motors: tuple[Motor, ...] = field(default_factory=lambda: motors_of(Frame.PLUS))
    thrust: ThrustCurve = field(default_factory=ThrustCurve)
    arm_m: float = 0.24  # roll/pitch moment per N of a motor's thrust times its factor, m
    yaw_m: float = 1.1e-6 / 5.4e-5  # yaw moment per N of thrust (rotor drag / thrust coefficient), m
    raw_imu_scale: float = 9.80665e-3  # RAW_IMU xacc/yacc/zacc to m/s^2 (taken as mG)
    #: Below this share of all motors' full thrust the vehicle is taken to be on the ground, where the model
    #: does not describe it (models/thrust_gate.py); 0: always in the air (this project's simulator).
    airborne_thrust: float = 0.0
    gap_s: float = 1.0  # a telemetry gap longer than this restarts the model state
    stale_s: float = 1.0  # altitude, inputs or IMU held longer than this count as missing
    #: Phrases (case-insensitive) of the autopilot's STATUSTEXTs that say its estimator reset an angle or the
    #: height (an in-flight yaw alignment, a lane switch): the model's history restarts there, for the jump that
    #: follows is the estimator's own, not a sensor fault.
    estimator_resets: tuple[str, ...] = ()

    @classmethod
    def of_frame(cls, frame: Frame | str, **changes: Any) -> VehicleProfile:
        """A profile with a named frame's motor table (and any other field changed)."""
        frame = Frame(frame)
        return cls(frame=frame, motors=motors_of(frame), **changes)

    def with_changes(self, **changes: Any) -> VehicleProfile:
        """A copy with fields changed (None values ignored); a new `frame` brings its motor table."""
        changes = {k: v for k, v in changes.items() if v is not None}
        if "frame" in changes and "motors" not in changes:  # the new frame's table, on the same servo channels
            changes["motors"] = motors_of(Frame(changes["frame"]),
                                          {i: m.output for i, m in enumerate(self.motors, 1)})
        return from_dict({**to_dict(self), **{k: _plain(v) for k, v in changes.items()}})

    @property
    def body_rates(self) -> bool:
        """Whether ATTITUDE's rollspeed/pitchspeed/yawspeed are body rates (every real autopilot) rather than
        the Euler angle rates this project's simulator reports (it flies the paper's small-angle kinematics)."""
        return self.autopilot is not Autopilot.QUADFDI

    @property
    def inputs_message(self) -> str:
        """The message the control inputs come from."""
        return self.inputs.name

    @property
    def imu_message(self) -> str:
        """The IMU message the vehicle is asked for."""
        return self.imu.name

    @property
    def altitude_message(self) -> str:
        """The message the altitude comes from."""
        return self.altitude.name


def _plain(value: Any) -> Any:
    if isinstance(value, tuple) and value and isinstance(value[0], Motor):
        return [asdict(m) for m in value]
    if isinstance(value, ThrustCurve):
        return asdict(value)
    if isinstance(value, tuple):
        return list(value)
    return value


def to_dict(profile: VehicleProfile) -> dict[str, Any]:
    """The profile as JSON-able data (with its format tag)."""
    data: dict[str, Any] = {"format": FORMAT}
    for f in fields(profile):
        data[f.name] = _plain(getattr(profile, f.name))
    return data


_ENUMS = {"autopilot": Autopilot, "altitude": AltitudeSource, "inputs": InputSource, "imu": ImuSource,
          "frame": Frame}
_NUMBERS = {"arm_m": (0.0, 100.0), "yaw_m": (0.0, 100.0), "raw_imu_scale": (0.0, 100.0), "airborne_thrust": (0.0, 0.5),
            "gap_s": (0.05, 3600.0), "stale_s": (0.05, 3600.0)}


def from_dict(data: Any, where: str = "profile") -> VehicleProfile:
    """A profile from data (a loaded JSON/TOML file); ProfileError naming the first bad key."""
    if not isinstance(data, dict):
        raise ProfileError(f"{where}: expected a table of settings, got {type(data).__name__}")
    data = dict(data)
    found = data.pop("format", FORMAT)
    if found != FORMAT:
        raise ProfileError(f"{where}: format {found!r}, this quadfdi reads {FORMAT!r}")
    known = {f.name for f in fields(VehicleProfile)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ProfileError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(known))})")
    values: dict[str, Any] = {}
    for key, enum in _ENUMS.items():
        if key in data:
            try:
                values[key] = enum(data[key])
            except ValueError:
                raise ProfileError(f"{where}: {key} must be one of {', '.join(e.value for e in enum)}, "
                                   f"got {data[key]!r}") from None
    for key, (low, high) in _NUMBERS.items():
        if key in data:
            values[key] = _number(data[key], f"{where}: {key}", low, high)
    if "estimator_resets" in data:
        texts = data["estimator_resets"]
        if not isinstance(texts, list | tuple) or not all(isinstance(x, str) and x.strip() for x in texts):
            raise ProfileError(f"{where}: estimator_resets must be a list of non-empty phrases, got {texts!r}")
        values["estimator_resets"] = tuple(x.strip().lower() for x in texts)
    if "thrust" in data:
        values["thrust"] = _thrust(data["thrust"], where)
    if "motors" in data:
        values["motors"] = _motors(data["motors"], where)
    elif "frame" in values:
        values["motors"] = motors_of(values["frame"])
    return VehicleProfile(**values)


def _number(value: Any, what: str, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not low <= value <= high:
        raise ProfileError(f"{what} must be a number from {low:g} to {high:g}, got {value!r}")
    return float(value)


def _thrust(data: Any, where: str) -> ThrustCurve:
    if not isinstance(data, dict):
        raise ProfileError(f"{where}: thrust must be a table (pwm_min, pwm_max, spin_min, spin_max, expo, max_n)")
    names = {f.name for f in fields(ThrustCurve)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ProfileError(f"{where}: unknown key thrust.{unknown[0]} (known: {', '.join(sorted(names))})")
    curve = ThrustCurve(**{k: _number(v, f"{where}: thrust.{k}", -1e9, 1e9) for k, v in data.items()})
    problem = curve.problem()
    if problem is not None:
        raise ProfileError(f"{where}: {problem}")
    return curve


def _motors(data: Any, where: str) -> tuple[Motor, ...]:
    if not isinstance(data, list) or len(data) != 4:
        raise ProfileError(f"{where}: motors must list 4 motors (output, roll, pitch, yaw), got "
                           f"{len(data) if isinstance(data, list) else type(data).__name__}")
    motors = []
    for i, m in enumerate(data, 1):
        if not isinstance(m, dict) or set(m) != {"output", "roll", "pitch", "yaw"}:
            raise ProfileError(f"{where}: motor {i} must have exactly output, roll, pitch and yaw")
        output = m["output"]
        if isinstance(output, bool) or not isinstance(output, int) or not 1 <= output <= 16:
            raise ProfileError(f"{where}: motor {i} output must be a servo channel 1-16, got {output!r}")
        motors.append(Motor(output, *(_number(m[k], f"{where}: motor {i} {k}", -10.0, 10.0)
                                      for k in ("roll", "pitch", "yaw"))))
    outputs = [m.output for m in motors]
    if len(set(outputs)) != 4:
        raise ProfileError(f"{where}: motors drive the same servo channel twice ({outputs})")
    return tuple(motors)


def load(path: str | Path) -> VehicleProfile:
    """Read a profile file: TOML for a .toml suffix, else JSON."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ProfileError(unreadable(path, exc, "a profile file")) from None
    except UnicodeDecodeError:
        raise ProfileError(f"{path}: not a profile file (not text)") from None
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ProfileError(f"{path}: not valid {'TOML' if path.suffix == '.toml' else 'JSON'} ({exc})") from None
    return from_dict(data, str(path))


def dumps(profile: VehicleProfile, toml: bool = False) -> str:
    """The profile as JSON text, or TOML text."""
    data = to_dict(profile)
    if not toml:
        return json.dumps(data, indent=2) + "\n"
    lines = [f"{k} = {_toml(v)}" for k, v in data.items() if k not in ("thrust", "motors")]
    lines += ["", "[thrust]", *(f"{k} = {_toml(v)}" for k, v in data["thrust"].items())]
    for m in data["motors"]:
        lines += ["", "[[motors]]", *(f"{k} = {_toml(v)}" for k, v in m.items())]
    return "\n".join(lines) + "\n"


def _toml(value: Any) -> str:
    return json.dumps(value if not isinstance(value, float) else float(repr(value)))


def save(profile: VehicleProfile, path: str | Path) -> Path:
    """Write a profile file (TOML for a .toml suffix, else JSON)."""
    path = Path(path)
    path.write_text(dumps(profile, toml=path.suffix == ".toml"))
    return path
