"""One JSON file describes one flight: duration, rate, seed, plant, airframe, reference, noise, wind,
the telemetry's sensor model and timing, faults.

`load_scenario` validates everything up front and raises ScenarioError with one line naming the
field and the problem (e.g. ``flight.json: faults[0].onset_s: must be >= 0, got -1``).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from enum import Enum, StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from quadfdi.core.names import SENSORS

from .controller import Switching
from .errors import ScenarioError
from .faults import MOTORS, Fault, FaultKind
from .plant import QuadParams
from .references import Reference, ReferenceKind, Vec4


class PlantKind(StrEnum):
    """Which equations of motion to fly."""

    FULL = "full"  # paper eq. (4): drag and gyroscopic term
    SIMPLIFIED = "simplified"  # paper eq. (5): neither


class GyroSampling(StrEnum):
    """What a telemetry sample's gyro rates are."""

    MEAN = "mean"  # the mean over the sample interval, as a delta-angle integrator reports it
    SAMPLE = "sample"  # the instantaneous rate at the sample time


MIN_RATE_HZ, MAX_RATE_HZ = 10.0, 100.0
MAX_DURATION_S = 24 * 3600.0
#: Longest input or sensor delay of the telemetry, in samples.
MAX_DELAY_TICKS = 10

#: The scenario file's `airframe` keys and the QuadParams fields each fills (a list for several).
AIRFRAME_KEYS: dict[str, tuple[str, ...]] = {
    "mass_kg": ("m",),
    "inertia_kg_m2": ("ix", "iy", "iz"),
    "arm_m": ("arm",),
    "thrust_coeff_n_s2": ("b",),
    "torque_coeff_n_m_s2": ("d",),
    "rotor_inertia_kg_m2": ("jt",),
    "max_rotor_speed_rad_s": ("omega_max",),
    "drag_n_s_m": ("kx", "ky", "kz"),
    "rot_drag_n_m_s": ("kphi", "ktheta", "kpsi"),
}
#: Keys that may be 0 (no rotor inertia, no drag); every other airframe value must be > 0.
_AIRFRAME_MAY_BE_ZERO = ("rotor_inertia_kg_m2", "drag_n_s_m", "rot_drag_n_m_s")

#: Three numbers (x, y, z body axes) or one for all three.
Axes = float | tuple[float, float, float]


@dataclass(frozen=True)
class NoiseStd:
    """Standard deviation of white measurement noise per sensor (m, rad, rad/s, m/s^2); the gyro and
    accelerometer take one value for all three axes or one per axis."""

    z: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    gyro: Axes = 0.0
    accel: Axes = 0.0

    def as_array(self) -> np.ndarray:
        """[z, roll, pitch, yaw, gyro x, y, z, accel x, y, z] for the compiled loop."""
        return np.array([self.z, self.roll, self.pitch, self.yaw, *_three(self.gyro), *_three(self.accel)])


def _three(value: Axes) -> tuple[float, float, float]:
    return value if isinstance(value, tuple) else (value, value, value)


@dataclass(frozen=True)
class TelemetryModel:
    """How the reported stream differs from the plant: gyro sampling, whether the accelerometer
    feels the translational drag, and whole-sample delays of the inputs (ACTUATOR_CONTROL_TARGET,
    SERVO_OUTPUT_RAW) and of the measured outputs (ATTITUDE angles, altitude) behind the plant."""

    gyro: GyroSampling = GyroSampling.MEAN
    accel_drag: bool = True
    input_delay_ticks: int = 0
    sensor_delay_ticks: int = 0


@dataclass(frozen=True)
class Wind:
    """Gauss-Markov gusts: force (world, N) and torque (body, N m) std and correlation time."""

    force_std_n: float = 0.0
    torque_std_nm: float = 0.0
    corr_time_s: float = 2.0


@dataclass(frozen=True)
class Scenario:
    """A validated flight description."""

    duration_s: float
    rate_hz: float = 10.0
    seed: int = 0
    plant: PlantKind = PlantKind.FULL
    switching: Switching = Switching.SAT
    airframe: QuadParams = field(default_factory=QuadParams)
    reference: Reference = field(default_factory=lambda: Reference(ReferenceKind.PAPER))
    noise_std: NoiseStd = field(default_factory=NoiseStd)
    wind: Wind = field(default_factory=Wind)
    telemetry: TelemetryModel = field(default_factory=TelemetryModel)
    faults: tuple[Fault, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """The JSON form, which `from_dict` reads back to an equal Scenario."""
        ref = self.reference
        r: dict[str, Any] = {"kind": ref.kind.value}
        for key in _REFERENCE_KEYS[ref.kind]:
            value = getattr(ref, key)
            r[key] = [list(row) for row in value] if key == "steps" else list(value)
        airframe = {}
        for key, names in AIRFRAME_KEYS.items():
            values = [getattr(self.airframe, name) for name in names]
            airframe[key] = values if len(values) > 1 else values[0]
        noise = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self.noise_std).items()}
        return {
            "duration_s": self.duration_s, "rate_hz": self.rate_hz, "seed": self.seed,
            "plant": self.plant.value, "switching": self.switching.value, "airframe": airframe, "reference": r,
            "noise_std": noise, "wind": asdict(self.wind),
            "telemetry": {**asdict(self.telemetry), "gyro": self.telemetry.gyro.value},
            "faults": [f.to_dict() for f in self.faults],
        }

    @classmethod
    def from_dict(cls, data: Any, source: str = "scenario") -> Scenario:
        """Validate a parsed JSON object; ScenarioError names the first bad field."""
        return _Parser(source).scenario(data)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:  # a PNG, a .tlog given by mistake
        raise ScenarioError(f"{path}: not a scenario file (not UTF-8 text: byte 0x{exc.object[exc.start]:02x} "
                            f"at offset {exc.start}; expected JSON)") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{path}: not valid JSON: line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    return Scenario.from_dict(data, source=str(path))


_REFERENCE_KEYS: dict[ReferenceKind, tuple[str, ...]] = {
    ReferenceKind.PAPER: ("offset",),
    ReferenceKind.SINES: ("amplitude", "period_s", "phase", "offset"),
    ReferenceKind.HOVER: ("offset",),
    ReferenceKind.RANDOM: ("amplitude", "bandwidth_hz", "offset"),
    ReferenceKind.STEPS: ("steps",),
}
_REQUIRED_REFERENCE_KEYS = {
    ReferenceKind.SINES: ("amplitude", "period_s"),
    ReferenceKind.RANDOM: ("amplitude", "bandwidth_hz"),
    ReferenceKind.STEPS: ("steps",),
}


class _Parser:
    """Walks the JSON object, checking each field; every error names the field's path."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, problem: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {where}: {problem}")

    def obj(self, value: Any, where: str, allowed: tuple[str, ...]) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(where or "top level", f"must be a JSON object, got {_kind(value)}")
        for key in value:
            if key not in allowed:
                raise self.fail(_join(where, key), f"unknown field (expected one of: {', '.join(allowed)})")
        return value

    def number(self, value: Any, where: str, lo: float = -math.inf, hi: float = math.inf,
               lo_open: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(where, f"must be a number, got {_kind(value)}")
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(where, "must be finite")
        if value < lo or (lo_open and value == lo):
            raise self.fail(where, f"must be {'>' if lo_open else '>='} {lo:g}, got {value:g}")
        if value > hi:
            raise self.fail(where, f"must be <= {hi:g}, got {value:g}")
        return value

    def choice(self, value: Any, where: str, enum: type[Enum]) -> Any:
        options = [e.value for e in enum]
        if value not in options:
            raise self.fail(where, f"must be one of {', '.join(map(repr, options))}, got {value!r}")
        return enum(value)

    def vec4(self, value: Any, where: str, lo: float = -math.inf, lo_open: bool = False) -> Vec4:
        if not isinstance(value, list) or len(value) != 4:
            raise self.fail(where, "must be a list of 4 numbers (z, roll, pitch, yaw)")
        return tuple(self.number(v, f"{where}[{i}]", lo=lo, lo_open=lo_open) for i, v in enumerate(value))

    def integer(self, value: Any, where: str, lo: int, hi: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise self.fail(where, f"must be an integer from {lo} to {hi}, got {value!r}")
        return value

    def scenario(self, data: Any) -> Scenario:
        d = self.obj(data, "", ("duration_s", "rate_hz", "seed", "plant", "switching", "airframe", "reference",
                                "noise_std", "wind", "telemetry", "faults"))
        if "duration_s" not in d:
            raise self.fail("duration_s", "missing (the flight length in seconds)")
        duration = self.number(d["duration_s"], "duration_s", lo=0.0, hi=MAX_DURATION_S, lo_open=True)
        rate = self.number(d.get("rate_hz", 10.0), "rate_hz", lo=MIN_RATE_HZ, hi=MAX_RATE_HZ)
        seed = d.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise self.fail("seed", f"must be a non-negative integer, got {seed!r}")
        return Scenario(
            duration_s=duration,
            rate_hz=rate,
            seed=seed,
            plant=self.choice(d.get("plant", "full"), "plant", PlantKind),
            switching=self.choice(d.get("switching", "sat"), "switching", Switching),
            airframe=self.airframe(d.get("airframe", {})),
            reference=self.reference(d.get("reference", {"kind": "paper"})),
            noise_std=self.noise(d.get("noise_std", {})),
            wind=self.wind(d.get("wind", {})),
            telemetry=self.telemetry(d.get("telemetry", {})),
            faults=self.faults(d.get("faults", []), duration),
        )

    def airframe(self, value: Any) -> QuadParams:
        d = self.obj(value, "airframe", tuple(AIRFRAME_KEYS))
        args: dict[str, float] = {}
        for key, v in d.items():
            names = AIRFRAME_KEYS[key]
            where = f"airframe.{key}"
            positive = key not in _AIRFRAME_MAY_BE_ZERO
            if len(names) == 1:
                args[names[0]] = self.number(v, where, lo=0.0, lo_open=positive)
                continue
            if not isinstance(v, list) or len(v) != len(names):
                raise self.fail(where, f"must be a list of {len(names)} numbers (x, y, z body axes)")
            args.update({name: self.number(x, f"{where}[{i}]", lo=0.0, lo_open=positive)
                         for i, (name, x) in enumerate(zip(names, v, strict=True))})
        params = replace(QuadParams(), **args)
        lift = 4.0 * params.b * params.omega_max ** 2
        if lift <= params.hover_thrust:
            raise self.fail("airframe", f"the rotors cannot lift it: 4 thrust_coeff max_rotor_speed^2 = {lift:.3g} N "
                                        f"<= mass g = {params.hover_thrust:.3g} N")
        return params

    def reference(self, value: Any) -> Reference:
        all_keys = ("kind",) + tuple(sorted({k for ks in _REFERENCE_KEYS.values() for k in ks}))
        d = self.obj(value, "reference", all_keys)
        if "kind" not in d:
            raise self.fail("reference.kind", "missing")
        kind = self.choice(d["kind"], "reference.kind", ReferenceKind)
        for key in d:
            if key != "kind" and key not in _REFERENCE_KEYS[kind]:
                raise self.fail(f"reference.{key}", f"does not apply to kind {kind.value!r}")
        for key in _REQUIRED_REFERENCE_KEYS.get(kind, ()):
            if key not in d:
                raise self.fail(f"reference.{key}", f"missing (kind {kind.value!r} needs it)")
        args: dict[str, Any] = {}
        for key in ("amplitude", "phase", "offset"):
            if key in d:
                args[key] = self.vec4(d[key], f"reference.{key}")
        for key in ("period_s", "bandwidth_hz"):
            if key in d:
                args[key] = self.vec4(d[key], f"reference.{key}", lo=0.0, lo_open=True)
        if "steps" in d:
            args["steps"] = self.steps(d["steps"])
        return Reference(kind=kind, **args)

    def steps(self, value: Any) -> tuple[tuple[float, ...], ...]:
        if not isinstance(value, list) or not value:
            raise self.fail("reference.steps", "must be a non-empty list of [t, z, roll, pitch, yaw]")
        rows = []
        for i, row in enumerate(value):
            where = f"reference.steps[{i}]"
            if not isinstance(row, list) or len(row) != 5:
                raise self.fail(where, "must be a list of 5 numbers [t, z, roll, pitch, yaw]")
            rows.append(tuple(self.number(v, f"{where}[{j}]") for j, v in enumerate(row)))
            if i and rows[-1][0] < rows[-2][0]:
                raise self.fail(f"{where}[0]", "step times must not decrease")
        return tuple(rows)

    def noise(self, value: Any) -> NoiseStd:
        keys = ("z", "roll", "pitch", "yaw", "gyro", "accel")
        d = self.obj(value, "noise_std", keys)
        args: dict[str, Axes] = {}
        for k, v in d.items():
            if k in ("gyro", "accel") and isinstance(v, list):
                if len(v) != 3:
                    raise self.fail(f"noise_std.{k}", "must be a number or a list of 3 numbers (x, y, z body axes)")
                args[k] = tuple(self.number(x, f"noise_std.{k}[{i}]", lo=0.0) for i, x in enumerate(v))
            else:
                args[k] = self.number(v, f"noise_std.{k}", lo=0.0)
        return NoiseStd(**args)

    def wind(self, value: Any) -> Wind:
        d = self.obj(value, "wind", ("force_std_n", "torque_std_nm", "corr_time_s"))
        args = {k: self.number(v, f"wind.{k}", lo=0.0) for k, v in d.items()}
        if "corr_time_s" in d:
            args["corr_time_s"] = self.number(d["corr_time_s"], "wind.corr_time_s", lo=0.0, lo_open=True)
        return Wind(**args)

    def telemetry(self, value: Any) -> TelemetryModel:
        d = self.obj(value, "telemetry", ("gyro", "accel_drag", "input_delay_ticks", "sensor_delay_ticks"))
        if not isinstance(d.get("accel_drag", True), bool):
            raise self.fail("telemetry.accel_drag", f"must be true or false, got {d['accel_drag']!r}")
        return TelemetryModel(
            gyro=self.choice(d.get("gyro", "mean"), "telemetry.gyro", GyroSampling),
            accel_drag=d.get("accel_drag", True),
            **{k: self.integer(d[k], f"telemetry.{k}", 0, MAX_DELAY_TICKS)
               for k in ("input_delay_ticks", "sensor_delay_ticks") if k in d})

    def faults(self, value: Any, duration: float) -> tuple[Fault, ...]:
        if not isinstance(value, list):
            raise self.fail("faults", f"must be a list, got {_kind(value)}")
        return tuple(self.fault(v, f"faults[{i}]", duration) for i, v in enumerate(value))

    def fault(self, value: Any, where: str, duration: float) -> Fault:
        d = self.obj(value, where, ("sensor", "kind", "onset_s", "end_s", "magnitude", "period_s"))
        for key in ("sensor", "kind", "onset_s", "magnitude"):
            if key not in d:
                raise self.fail(f"{where}.{key}", "missing")
        sensor = d["sensor"]
        if sensor not in SENSORS + MOTORS:
            raise self.fail(f"{where}.sensor", f"must be one of {', '.join(SENSORS + MOTORS)}, got {sensor!r}")
        kind = self.choice(d["kind"], f"{where}.kind", FaultKind)
        if sensor in MOTORS and kind is not FaultKind.LOSS:
            raise self.fail(f"{where}.kind", f"motor faults are kind 'loss', got {kind.value!r}")
        if sensor in SENSORS and kind is FaultKind.LOSS:
            raise self.fail(f"{where}.kind", f"'loss' is for motor1..motor4, not sensor {sensor!r}")
        onset = self.number(d["onset_s"], f"{where}.onset_s", lo=0.0, hi=duration)
        end = None
        if d.get("end_s") is not None:
            end = self.number(d["end_s"], f"{where}.end_s", lo=onset, lo_open=True)
        if kind is FaultKind.LOSS:
            magnitude = self.number(d["magnitude"], f"{where}.magnitude", lo=0.0, hi=1.0)
        elif kind is FaultKind.NOISE:
            magnitude = self.number(d["magnitude"], f"{where}.magnitude", lo=0.0)
        elif kind is FaultKind.SCALE:
            magnitude = self.number(d["magnitude"], f"{where}.magnitude", lo=-1.0, lo_open=True)
        else:
            magnitude = self.number(d["magnitude"], f"{where}.magnitude")
        period = None
        if kind is FaultKind.INTERMITTENT:
            if "period_s" not in d:
                raise self.fail(f"{where}.period_s", "missing (kind 'intermittent' needs it)")
            period = self.number(d["period_s"], f"{where}.period_s", lo=0.0, lo_open=True)
        elif "period_s" in d:
            raise self.fail(f"{where}.period_s", f"does not apply to kind {kind.value!r}")
        return Fault(sensor=sensor, kind=kind, onset_s=onset, magnitude=magnitude, end_s=end, period_s=period)


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _kind(value: Any) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean",
            type(None): "null"}.get(type(value), type(value).__name__)


#: Built-in example reference of each family, for `quadfdi sim --reference KIND` without a file.
QUICK_REFERENCES: dict[str, dict[str, Any]] = {
    "paper": {"kind": "paper"},
    "sines": {"kind": "sines", "amplitude": [1.0, 0.5, 0.5, 0.8], "period_s": [40, 55, 35, 60],
              "phase": [0, 1.0, 2.0, 0.5], "offset": [2.0, 0, 0, 0]},
    "hover": {"kind": "hover", "offset": [2.0, 0, 0, 0]},
    "random": {"kind": "random", "amplitude": [1.0, 0.4, 0.4, 0.8], "bandwidth_hz": [0.05, 0.1, 0.1, 0.05],
               "offset": [2.0, 0, 0, 0]},
    "steps": {"kind": "steps", "steps": [[0, 2.0, 0, 0, 0], [10, 3.0, 0.2, 0, 0], [20, 2.5, -0.2, 0.2, 0],
                                         [30, 2.0, 0, -0.2, 0.5], [40, 2.0, 0, 0, 0]]},
}


def build_scenario(
    path: Path | None = None,
    *,
    reference: str | None = None,
    duration: float | None = None,
    rate: float | None = None,
    seed: int | None = None,
    plant: str | None = None,
    switching: str | None = None,
    noise: dict[str, float] | None = None,
    wind: list[float] | None = None,
    faults: list[dict[str, Any]] | None = None,
) -> Scenario:
    """A scenario from a file (or a 120 s paper flight) with command-line values laid over it:
    given scalars replace the file's, noise entries replace single keys, faults are appended."""
    data: dict[str, Any] = load_scenario(path).to_dict() if path is not None else \
        {"duration_s": 120.0, "reference": QUICK_REFERENCES["paper"]}
    source = str(path) if path is not None else "command line"
    for key, value in (("duration_s", duration), ("rate_hz", rate), ("seed", seed), ("plant", plant),
                       ("switching", switching)):
        if value is not None:
            data[key] = value
    if reference is not None:
        data["reference"] = QUICK_REFERENCES[reference]
    if noise:
        data["noise_std"] = {**data.get("noise_std", {}), **noise}
    if wind is not None:
        data["wind"] = dict(zip(("force_std_n", "torque_std_nm", "corr_time_s"), wind, strict=False))
    if faults:
        data["faults"] = list(data.get("faults", [])) + faults
    return Scenario.from_dict(data, source=source)
