"""The daemon's options, resolved in one place with one documented precedence:

    command-line flag  >  environment QUADFDI_<OPTION>  >  config file (TOML)  >  default

The config file is `--config FILE`, else /etc/quadfdi/quadfdi.toml when it exists. Its keys are the
option names below (top level or in a `[daemon]` table). Environment variables are the option
names upper-cased (QUADFDI_LISTEN, QUADFDI_REPEAT_S, ...); list options take commas there. Every
value is checked the same way whichever layer it came from, and a bad one is one line naming the
option, the layer and what is wrong. What the daemon would refuse of the values together (`validate`:
connection strings, options that need another) is checked here too, by `resolve` and `check_file`
alike; only what needs I/O (reading the model and the signing key, opening the log files, binding
the link, resolving host names) is left to start-up.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

from quadfdi.core.connection import port_problem
from quadfdi.core.errors import QuadfdiError
from quadfdi.core.profile import PROFILE_OPTIONS, AltitudeSource, Frame, InputSource, ProfileError
from quadfdi.core.profile import load as load_profile

from .udp import Endpoint, LinkError, alert_endpoint, is_udp

DEFAULT_CONFIG = Path("/etc/quadfdi/quadfdi.toml")
ENV_PREFIX = "QUADFDI_"


class ConfigError(QuadfdiError, ValueError):
    """An option value that is unknown, of the wrong type or out of range."""


class Origin(StrEnum):
    """Where an effective option value came from."""

    FLAG = "flag"
    ENV = "env"
    FILE = "file"
    DEFAULT = "default"


@dataclass(frozen=True)
class Option:
    """One option: its default, how a text or TOML value becomes the typed value, and help."""

    name: str
    default: Any
    convert: Callable[[Any], Any]
    help: str


def _text(v: Any) -> str:
    if not isinstance(v, str) or not v:
        raise ValueError("must be a non-empty string")
    return v


def _path_text(v: Any) -> str | None:
    """A path kept as typed: a trailing `/` means "a directory" to the MCAP log."""
    if v is None or v == "":
        return None
    if not isinstance(v, str | Path):
        raise ValueError("must be a path")
    return str(v)


def _path(v: Any) -> Path | None:
    text = _path_text(v)
    return None if text is None else Path(text)


def _texts(v: Any) -> tuple[str, ...]:
    if isinstance(v, str):
        v = [p.strip() for p in v.split(",") if p.strip()]
    if not isinstance(v, list | tuple) or not all(isinstance(p, str) and p for p in v):
        raise ValueError("must be a list of strings")
    return tuple(v)


def _number(lo: float, hi: float) -> Callable[[Any], float]:
    def convert(v: Any) -> float:
        if isinstance(v, str):
            v = float(v)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or not lo <= v <= hi:
            raise ValueError(f"must be a number in {lo:g}..{hi:g}")
        return float(v)
    return convert


def _optional(convert: Callable[[Any], Any]) -> Callable[[Any], Any]:
    return lambda v: None if v is None or v == "" else convert(v)


def _flag(v: Any) -> bool:
    if isinstance(v, str) and v.lower() in ("1", "true", "yes", "on", "0", "false", "no", "off"):
        return v.lower() in ("1", "true", "yes", "on")
    if not isinstance(v, bool):
        raise ValueError("must be true or false")
    return v


def _choice(enum: type[StrEnum]) -> Callable[[Any], StrEnum]:
    def convert(v: Any) -> StrEnum:
        try:
            return enum(v)
        except ValueError:
            raise ValueError(f"must be one of {', '.join(e.value for e in enum)}") from None
    return convert


OPTIONS: tuple[Option, ...] = (
    Option("listen", "udpin:0.0.0.0:14550", _text,
           "Where telemetry arrives: udpin:HOST:PORT (0.0.0.0:14550 is the MAVLink convention: every "
           "interface; use 127.0.0.1 to accept only this machine), udpout:HOST:PORT, or any other pymavlink "
           "connection string (tcp:HOST:PORT, a serial device /dev/ttyACM0,57600)."),
    Option("alerts", (), _texts, "Extra ground stations for alerts, udpout:HOST:PORT each."),
    Option("reply", True, _flag, "Also send alerts back to where each vehicle's telemetry came from (stream "
           "requests go to the vehicle either way; --no-request-streams stops them)."),
    Option("request_streams", True, _flag, "Ask each vehicle's autopilot (MAV_CMD_SET_MESSAGE_INTERVAL) for the "
           "messages the detector needs at the model's rate, where they arrive slower; off: leave the vehicle's "
           "streams as they are (one shared with a ground station)."),
    Option("mcap", None, _path_text, "MCAP log: a file, or a directory for one timestamped file per run."),
    Option("mcap_max_mb", None, _optional(_number(1.0, 1e6)), "Start a new MCAP file after this many MB "
           "(needs --mcap DIR/)."),
    Option("mcap_max_h", None, _optional(_number(0.01, 8760.0)), "Start a new MCAP file after this many hours "
           "(needs --mcap DIR/)."),
    Option("model", None, _path, "Model directory (none: the committed default model)."),
    Option("events", None, _path, "Write events as JSON lines to this file instead of stdout."),
    Option("repeat_s", 30.0, _number(1.0, 86400.0), "Repeat an active fault's alert every this many s."),
    Option("residual_hz", 2.0, _number(0.0, 50.0), "NAMED_VALUE_FLOAT residual rate, Hz (0 = off)."),
    Option("profile", None, _path, "Vehicle profile file (TOML or JSON; `quadfdi profile LOG --out FILE` proposes "
           "one). Default: the model directory's profile, else this project's simulator."),
    Option("altitude", None, _optional(_choice(AltitudeSource)),
           "Which message gives the altitude (default: the profile's)."),
    Option("inputs", None, _optional(_choice(InputSource)),
           "Which message gives the control inputs (servo_output_raw: motor PWM through the thrust curve and the "
           "frame's mixer; default: the profile's)."),
    Option("frame", None, _optional(_choice(Frame)), "Motor layout of servo_output_raw inputs: plus (this project's "
           "simulator), ardupilot-plus, x or h (ArduPilot's QUAD frame types 0, 1, 3); default: the profile's."),
    Option("signing_key", None, _path, "MAVLink 2 signing key file (32 raw bytes, or a passphrase hashed with "
           "SHA-256 as MAVProxy does): everything sent is signed (incoming packets are filtered only with "
           "--require-signed)."),
    Option("require_signed", False, _flag, "Drop (count, never process) unsigned or badly signed packets."),
    Option("state_dir", None, _path, "Where the signing timestamp is kept (default: $STATE_DIRECTORY under systemd)."),
    Option("gap_s", None, _optional(_number(0.05, 3600.0)),
           "A telemetry gap longer than this (s) resets the model state (default: the profile's, 1)."),
    Option("stale_s", None, _optional(_number(0.05, 3600.0)),
           "Altitude, inputs or IMU older than this (s) count as missing (default: the profile's, 1)."),
)
BY_NAME = {o.name: o for o in OPTIONS}


@dataclass(frozen=True)
class DaemonConfig:
    """The effective options of one daemon run."""

    listen: str
    alerts: tuple[str, ...]
    reply: bool
    request_streams: bool
    mcap: str | None
    mcap_max_mb: float | None
    mcap_max_h: float | None
    model: Path | None
    events: Path | None
    repeat_s: float
    residual_hz: float
    profile: Path | None
    altitude: AltitudeSource | None
    inputs: InputSource | None
    frame: Frame | None
    signing_key: Path | None
    require_signed: bool
    state_dir: Path | None
    gap_s: float | None
    stale_s: float | None

    def profile_options(self) -> dict[str, Any]:
        """The vehicle-profile fields these options set (None: the profile's own)."""
        return {name: getattr(self, name) for name in PROFILE_OPTIONS}

    @classmethod
    def defaults(cls, **changes: Any) -> DaemonConfig:
        """Every option at its default except `changes` (checked like any other layer)."""
        unknown = set(changes) - set(BY_NAME)
        if unknown:
            raise ConfigError(f"unknown option(s): {', '.join(sorted(unknown))}")
        cfg = cls(**{o.name: o.convert(changes[o.name]) if o.name in changes else o.default for o in OPTIONS})
        problems = validate(cfg)
        if problems:
            raise ConfigError(_one_line([text for _, text in problems]))
        return cfg


def validate(cfg: DaemonConfig) -> list[tuple[str, str]]:
    """(option, problem) for everything of these values together that the daemon would refuse at
    start-up and that needs no I/O to find."""
    problems = []
    if is_udp(cfg.listen):
        problems += _link_problems("listen", cfg.listen, Endpoint.parse)
    elif (problem := port_problem(cfg.listen)) is not None:  # tcp:, tcpin: (pymavlink's links) have ports too
        problems.append(("listen", f"listen = {cfg.listen!r}: {problem}"))
    for url in cfg.alerts:
        problems += _link_problems("alerts", url, alert_endpoint)
    if cfg.mcap_max_mb is not None or cfg.mcap_max_h is not None:
        mcap = cfg.mcap
        if mcap is None or not (mcap.endswith("/") or Path(mcap).is_dir()):
            problems.append(("mcap_max_mb" if cfg.mcap_max_mb is not None else "mcap_max_h",
                             "mcap_max_mb / mcap_max_h rotate files in a directory: give mcap as DIR/"))
    if cfg.require_signed and cfg.signing_key is None:
        problems.append(("require_signed", "require_signed needs a signing_key (--signing-key FILE)"))
    return problems


def _link_problems(name: str, url: str, parse: Callable[[str], Endpoint]) -> list[tuple[str, str]]:
    try:
        parse(url)
    except LinkError as exc:
        return [(name, f"{name} = {exc}")]  # the message starts with the value
    return []


def _one_line(problems: list[str]) -> str:
    """The first problem, and how many more there are."""
    return problems[0] + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else "")



def read_file(path: Path) -> dict[str, Any]:
    """The option table of a TOML config file (top level or `[daemon]`)."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"config {path}: cannot read: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config {path}: not valid TOML: {exc}") from None
    table = data.get("daemon", data)
    if not isinstance(table, dict):
        raise ConfigError(f"config {path}: [daemon] must be a table")
    return {k: v for k, v in table.items() if k != "daemon"}


def check_file(path: Path) -> list[str]:
    """Every problem of a config file, one line each (empty: the file is valid): each value's, what
    the daemon would refuse of the file's values over the defaults (`validate`), and a vehicle
    profile file that cannot be read."""
    try:
        values, problems = _file_values(path, read_file(path))
    except ConfigError as exc:
        return [str(exc)]
    cfg = DaemonConfig(**{o.name: values.get(o.name, o.default) for o in OPTIONS})
    problems += [f"config {path}: {text}" for _, text in validate(cfg)]
    if cfg.profile is not None:  # the vehicle profile it names is read as the daemon would read it
        try:
            load_profile(cfg.profile)
        except ProfileError as exc:
            problems.append(f"config {path}: profile: {exc}")
    return problems


def _file_values(path: Path, table: Mapping[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """A config file's option values, converted, and the problem of each key that is unknown or bad."""
    values, problems = {}, []
    for key, value in table.items():
        option = BY_NAME.get(key)
        if option is None:
            problems.append(f"config {path}: unknown option {key!r}")
            continue
        try:
            values[key] = option.convert(value)
        except (ValueError, TypeError) as exc:
            problems.append(f"config {path}: {key} = {value!r}: {exc}")
    return values, problems


def resolve(flags: Mapping[str, Any], config: Path | None = None, env: Mapping[str, str] | None = None
            ) -> tuple[DaemonConfig, dict[str, Origin]]:
    """The effective configuration and where each value came from. `flags` holds the options given
    on the command line (None or absent: not given)."""
    path, values, origins = _layered(OPTIONS, flags, config, env)
    cfg = DaemonConfig(**values)
    problems = [f"{_where(origins[name], name, path)}: {text}" if origins[name] is not Origin.DEFAULT else text
                for name, text in validate(cfg)]
    if problems:
        raise ConfigError(_one_line(problems))
    return cfg, origins


def resolve_detector_options(flags: Mapping[str, Any], config: Path | None = None,
                             env: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The `model`, `profile` and PROFILE_OPTIONS values (None: not set) by the daemon's precedence, for the commands
    that build a detector as the daemon does (replay): the same flags, variables and config file."""
    return _layered([BY_NAME[name] for name in ("model", "profile", *PROFILE_OPTIONS)], flags, config, env)[1]


def _layered(options: Sequence[Option], flags: Mapping[str, Any], config: Path | None,
             env: Mapping[str, str] | None) -> tuple[Path | None, dict[str, Any], dict[str, Origin]]:
    """The config file read (if any) and each option's value and origin, by the precedence above."""
    env = os.environ if env is None else env
    path = config if config is not None else (DEFAULT_CONFIG if DEFAULT_CONFIG.is_file() else None)
    table = {}
    if path is not None:
        table = read_file(path)
        problems = _file_values(path, table)[1]
        if problems:
            raise ConfigError(_one_line(problems))
    values, origins = {}, {}
    for option in options:
        layers = ((Origin.FLAG, flags.get(option.name)), (Origin.ENV, env.get(ENV_PREFIX + option.name.upper())),
                  (Origin.FILE, table.get(option.name)))
        origin, raw = next(((o, v) for o, v in layers if v is not None and v != ()), (Origin.DEFAULT, option.default))
        try:
            values[option.name] = option.convert(raw) if origin is not Origin.DEFAULT else raw
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"{_where(origin, option.name, path)}: {option.name} = {raw!r}: {exc}") from None
        origins[option.name] = origin
    return path, values, origins


def _where(origin: Origin, name: str, path: Path | None) -> str:
    """How a value's layer is named in a message: the flag, the environment variable or the file."""
    return {Origin.FLAG: f"--{name.replace('_', '-')}", Origin.ENV: ENV_PREFIX + name.upper(),
            Origin.FILE: f"config {path}"}[origin]


def show(cfg: DaemonConfig, origins: Mapping[str, Origin]) -> str:
    """The effective configuration as TOML-like lines, each with where it came from."""
    lines = []
    for option in OPTIONS:
        value = getattr(cfg, option.name)
        text = ("[" + ", ".join(f'"{v}"' for v in value) + "]" if isinstance(value, tuple)
                else "true" if value is True else "false" if value is False
                else '""' if value is None else str(value) if isinstance(value, float) else f'"{value}"')
        lines.append(f"{option.name} = {text}".ljust(50) + f"  # {origins[option.name]}")
    return "\n".join(lines)
