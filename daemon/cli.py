"""The `quadfdi` command: one click group; each subcommand is a thin layer over the library.

Every subcommand ends the same way, here in the group: an error a user can cause (QuadfdiError, or a
bad option) is one line `quadfdi: error: ...` and exit code 2; Ctrl-C is one line saying what was
written (`replay: interrupted after 12345 messages; wrote run.mcap, events.jsonl`) and exit code 130.
The commands that write files as they go (sim, demo, daemon, replay) take the first Ctrl-C as a
request to stop at their next step, so that their files are finished; a second one stops at once.
"""

from __future__ import annotations

import contextlib
import json
import signal
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import click

from quadfdi.core.errors import (
    OutputError,
    QuadfdiError,
    check_folder_writable,
    check_not_an_input,
    check_writable,
    unwritable,
)
from quadfdi.core.names import SENSORS
from quadfdi.sim.faults import MOTORS, FaultKind
from quadfdi.sim.scenario import QUICK_REFERENCES, build_scenario
from quadfdi.sim.stream import FlightSummary, fly
from quadfdi.sim.tlog import truth_path

from .alerts_display import alerts
from .demo import run_demo
from .plot import plot


@dataclass
class _Run:
    """What the running subcommand has written and how far it got: the line Ctrl-C ends it with."""

    files: list[str] = field(default_factory=list)
    progress: str = ""

    def wrote(self, *paths: object) -> None:
        """Note files being written (None: not one), each once, in order."""
        for path in paths:
            if path is not None and str(path) not in self.files:
                self.files.append(str(path))

    def interrupted(self, command: str) -> str:
        """`COMMAND: interrupted PROGRESS; wrote A, B` (or `nothing written`)."""
        done = f" {self.progress}" if self.progress else ""
        wrote = f"wrote {', '.join(self.files)}" if self.files else "nothing written"
        return f"{command}: interrupted{done}; {wrote}"


def _run() -> _Run:
    """The record of the running subcommand (see `_Run`)."""
    return click.get_current_context().find_root().ensure_object(_Run)


class _Group(click.Group):
    """Ends every subcommand the same way: QuadfdiError and usage errors as one line `quadfdi: error:
    ...` and exit code 2, Ctrl-C as one line saying what was written and exit code 130."""

    def invoke(self, ctx: click.Context) -> Any:
        run = ctx.ensure_object(_Run)
        try:
            return super().invoke(ctx)
        except QuadfdiError as exc:
            _fail(str(exc))
        except click.exceptions.NoArgsIsHelpError:
            raise  # `quadfdi config` alone: click prints the group's help, as for `quadfdi` alone
        except click.UsageError as exc:
            where = f" (see '{exc.ctx.command_path} --help')" if exc.ctx is not None else ""
            _fail(exc.format_message() + where)
        except Exception as exc:
            if not _caused_by_ctrl_c(exc):
                raise
            self._interrupted(ctx, run)
        except KeyboardInterrupt:
            self._interrupted(ctx, run)

    @staticmethod
    def _interrupted(ctx: click.Context, run: _Run) -> None:
        click.echo(run.interrupted(ctx.invoked_subcommand or ctx.info_name or "quadfdi"), err=True)
        sys.exit(130)


def _caused_by_ctrl_c(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt is behind `exc`: compiled code (numba, torch) interrupted by Ctrl-C
    reports it as another error (SystemError: '... returned a result with an exception set')."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def _fail(message: str) -> None:
    click.echo(f"quadfdi: error: {message}", err=True)
    sys.exit(2)


@contextlib.contextmanager
def _ctrl_c_stops(stop: threading.Event) -> Iterator[threading.Event]:
    """While inside, the first Ctrl-C only sets `stop` (and the event yielded), so that the command ends
    at its next step with its files finished; a second Ctrl-C interrupts at once. (Signal handlers
    belong to the main thread: called from another one, Ctrl-C is left as it is.)"""
    pressed = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield pressed
        return

    def handler(_signum: int, _frame: Any) -> None:
        if pressed.is_set():
            raise KeyboardInterrupt
        pressed.set()
        stop.set()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield pressed
    finally:
        signal.signal(signal.SIGINT, previous)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="quadfdi")
def main() -> None:
    """Sensor fault detection and isolation for MAVLink quadrotors.

    A software-in-the-loop quadrotor (paper eq. 4, sliding-mode control) streams real MAVLink; a
    Hammerstein-Wiener model and an MLP name the faulty sensor; the daemon alerts ground stations.
    """


main.add_command(alerts)
main.add_command(plot)


def _parse_fault(text: str) -> dict[str, Any]:
    parts = text.split(":")
    if not 4 <= len(parts) <= 6:
        raise click.BadParameter(f"{text!r}: expected SENSOR:KIND:ONSET:MAGNITUDE[:END[:PERIOD]]")
    sensor, kind, *numbers = parts
    try:
        values = [float(v) if v else None for v in numbers]
    except ValueError:
        raise click.BadParameter(f"{text!r}: ONSET, MAGNITUDE, END and PERIOD must be numbers") from None
    fault: dict[str, Any] = {"sensor": sensor, "kind": kind, "onset_s": values[0], "magnitude": values[1]}
    if len(values) > 2 and values[2] is not None:
        fault["end_s"] = values[2]
    if len(values) > 3 and values[3] is not None:
        fault["period_s"] = values[3]
    return fault


def _parse_noise(text: str) -> tuple[str, float]:
    key, sep, value = text.partition("=")
    try:
        if sep:
            return key, float(value)
    except ValueError:
        pass
    raise click.BadParameter(f"{text!r}: expected KEY=STD, e.g. roll=0.003")


@main.command()
@click.argument("scenario", required=False, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--reference", type=click.Choice(sorted(QUICK_REFERENCES)),
              help="Reference family; replaces the file's reference by this family's built-in example.")
@click.option("--duration", type=float, help="Flight length, s (default 120 without a file).")
@click.option("--rate", type=float, help="Telemetry rate, Hz, 10-100 (default 10).")
@click.option("--seed", type=int, help="Seed of noise, wind and random references (default 0).")
@click.option("--plant", type=click.Choice(["full", "simplified"]),
              help="Paper eq. (4) with drag and gyro term, or eq. (5) without (default full).")
@click.option("--switching", type=click.Choice(["sat", "sign"]),
              help="Boundary-layer sat(sigma/eps) (default) or the paper's literal sign(sigma).")
@click.option("--noise", "noise", multiple=True, metavar="KEY=STD",
              help="Measurement noise std; KEY is z, roll, pitch, yaw, gyro or accel. Repeatable.")
@click.option("--wind", metavar="FORCE_N,TORQUE_NM[,CORR_S]",
              help="Gust force std (N), torque std (N m) and correlation time (s, default 2).")
@click.option("--fault", "faults", multiple=True, metavar="SENSOR:KIND:ONSET:MAG[:END[:PERIOD]]",
              help=f"Add a fault. SENSOR: {', '.join(SENSORS + MOTORS)}; KIND: "
                   f"{', '.join(k.value for k in FaultKind)}. Repeatable.")
@click.option("--sysid", type=click.IntRange(1, 255), default=1, show_default=True,
              help="MAVLink system id of the simulated vehicle.")
@click.option("--tlog", type=click.Path(dir_okay=False, path_type=Path),
              help="Write the stream to this .tlog (plus OUT.truth.json with the faults).")
@click.option("--udp", metavar="URL",
              help="Stream live to a pymavlink connection, e.g. udpout:127.0.0.1:14550.")
@click.option("--speed", type=float, default=1.0, show_default=True,
              help="With --udp: run this many times faster than real time.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def sim(scenario: Path | None, reference: str | None, duration: float | None, rate: float | None,
        seed: int | None, plant: str | None, switching: str | None, noise: tuple[str, ...],
        wind: str | None, faults: tuple[str, ...], sysid: int, tlog: Path | None, udp: str | None,
        speed: float, as_json: bool) -> None:
    """Fly a scenario (a JSON file, or flags alone) and emit its MAVLink telemetry.

    Without --tlog or --udp it only flies and prints the summary. With --tlog the file is written
    as fast as the CPU goes; with --udp packets are paced by the wall clock (and --tlog records
    what was sent). Ctrl-C stops a live stream cleanly.

    \b
    Examples:
      quadfdi sim --reference paper --duration 600 --tlog paper.tlog
      quadfdi sim flight.json --udp udpout:127.0.0.1:14550 --speed 5
      quadfdi sim --reference sines --fault roll:abrupt:40:0.1 --noise z=0.01 --tlog f.tlog
    """
    if speed <= 0:
        raise click.BadParameter(f"must be > 0, got {speed:g}", param_hint="--speed")
    wind_values = None
    if wind is not None:
        try:
            wind_values = [float(v) for v in wind.split(",")]
        except ValueError:
            raise click.BadParameter(f"{wind!r}: expected numbers FORCE_N,TORQUE_NM[,CORR_S]",
                                     param_hint="--wind") from None
        if len(wind_values) not in (2, 3):
            raise click.BadParameter(f"{wind!r}: expected FORCE_N,TORQUE_NM[,CORR_S]", param_hint="--wind")
    try:
        noise_pairs = dict(_parse_noise(n) for n in noise)
        fault_dicts = [_parse_fault(f) for f in faults]
    except click.BadParameter as exc:
        raise click.BadParameter(exc.message, param_hint="--noise/--fault") from None
    sc = build_scenario(scenario, reference=reference, duration=duration, rate=rate, seed=seed,
                        plant=plant, switching=switching, noise=noise_pairs, wind=wind_values,
                        faults=fault_dicts)
    if tlog is not None:
        check_not_an_input(tlog, scenario)
        check_not_an_input(truth_path(tlog), scenario)
    stop = threading.Event()
    with _ctrl_c_stops(stop) as pressed:
        summary = fly(sc, sysid=sysid, tlog=tlog, udp=udp, speed=speed,
                      progress=None if as_json else sys.stderr, stop=stop)
    if as_json:
        click.echo(json.dumps(summary.to_dict(), indent=2))
    else:
        _print_summary(summary)
    if summary.interrupted or pressed.is_set():
        run = _run()
        run.wrote(summary.tlog, summary.truth)
        run.progress = f"at t = {summary.flight_s:.1f} s after {summary.packets} packets"
        raise KeyboardInterrupt  # the group says what was written and exits 130


def _print_summary(s: FlightSummary) -> None:
    rows = [("flight", f"{s.flight_s:.1f} s at {s.rate_hz:g} Hz ({s.samples} samples)"),
            ("wall time", f"{s.wall_s:.2f} s ({s.realtime_factor:.0f}x real time)")]
    if s.packets:
        rows.append(("packets", f"{s.packets}" + (f" -> {s.tlog}" if s.tlog else "")))
    if s.truth:
        rows.append(("truth", s.truth))
    rows.append(("tracking RMSE", "  ".join(f"{k} {v:.4f}" for k, v in s.tracking_rmse.items()) + "  (m, rad)"))
    for f in s.faults:
        rows.append(("fault", f"{f['sensor']} {f['kind']} {f['magnitude']:g} from {f['onset_s']:g} s"
                     + (f" to {f['end_s']:g} s" if f.get("end_s") is not None else "")))
    if s.interrupted:
        rows.append(("stopped", "by Ctrl-C"))
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        click.echo(f"{key:<{width}}  {value}")


@main.command()
@click.option("--speed", type=float, default=1.0, show_default=True,
              help="Run this many times faster than real time.")
@click.option("--duration", type=float, default=60.0, show_default=True, help="Flight length, s.")
@click.option("--port", type=click.IntRange(1024, 65534), default=14550, show_default=True,
              help="Loopback UDP port the simulator streams to (the alert display listens on the next one).")
@click.option("--tlog", type=click.Path(dir_okay=False, path_type=Path), default=Path("demo.tlog"),
              show_default=True, help="Where the simulator records the stream it sends.")
@click.option("--mcap", type=click.Path(path_type=Path), default=Path("demo.mcap"), show_default=True,
              help="The daemon's MCAP log (a file, or a directory for a timestamped file).")
def demo(speed: float, duration: float, port: int, tlog: Path, mcap: Path) -> None:
    """Live demo on loopback: the simulator flies with a roll fault at 20 s and a yaw fault at 40 s,
    the daemon detects them and sends STATUSTEXT alerts to the alert display (port + 1), which prints
    them. Ends by itself after the flight; `quadfdi replay demo.mcap` then gives the same events."""
    if speed <= 0:
        raise click.BadParameter(f"must be > 0, got {speed:g}", param_hint="--speed")
    started = time.monotonic()
    stop = threading.Event()
    with _ctrl_c_stops(stop) as pressed:
        done = run_demo(speed=speed, duration=duration, port=port, tlog=tlog, mcap=mcap, out=sys.stdout,
                        color=sys.stdout.isatty(), stop=stop)
    flown, stats = done.flown, done.stats
    if flown.interrupted or pressed.is_set():
        run = _run()
        run.wrote(*done.files)
        run.progress = f"at t = {flown.flight_s:.1f} s after {flown.packets} packets"
        raise KeyboardInterrupt  # the group says what was written and exits 130
    click.echo(f"demo done in {time.monotonic() - started:.1f} s: {flown.packets} packets sent (tlog {tlog}), "
               f"{stats.messages} received by the daemon, {len(stats.events)} events, MCAP {stats.mcap}")


@main.command()
@click.argument("data", nargs=-1, type=click.Path(path_type=Path))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for the model (hw.npz), the report (identify.json) and the vehicle profile "
                   "(profile.json); created if needed.")
@click.option("--json", "as_json", is_flag=True, help="Print only the JSON report on stdout.")
@click.option("--sim-paper", is_flag=True,
              help="Identify from the paper's protocol on the simulator instead of DATA "
                   "(600 s paper reference at 10 Hz, calm, no noise; halves for estimation and validation).")
@click.option("--profile", "profile_path", type=click.Path(dir_okay=False, path_type=Path),
              help="The vehicle profile (TOML or JSON) to read DATA with; default: the one the logs propose.")
@click.option("--max-nfev", type=click.IntRange(min=0), default=60, show_default=True,
              help="Simulation-error evaluations per parameter (0: equation-error fit only).")
def identify(data: tuple[Path, ...], out_dir: Path, as_json: bool, sim_paper: bool, profile_path: Path | None,
             max_nfev: int) -> None:
    """Identify the Hammerstein-Wiener model from fault-free flights (tlog or MCAP files) or with
    --sim-paper, and report the %Fit beside the paper's Table 1.

    Each log is read with the vehicle profile (--profile, else the one its HEARTBEAT and parameters
    propose; this project's simulator's logs need none), decimated to 10 Hz, and cut to the ticks under
    thrust (the collective thrust above 2.5 % of full for 2 s; on the ground the model does not apply).
    Split: one log: the first half of each flight estimates, the second validates; two logs: the second
    validates; more: every third log (the 3rd, 6th, ... in the order given) validates, the others
    estimate. Each output keeps the fit (equation-error or simulation-error) whose 0.3 s-ahead residual
    is smaller on the estimation flights. Data that cannot identify a model (too short, too slow, no
    control inputs at the tick rate) is refused.

    \b
    Examples:
      quadfdi identify --sim-paper --out model/
      quadfdi identify flight1.tlog flight2.mcap --out model/ --json
      quadfdi identify h*.tlog --profile copter.toml --out model/
    """
    import numpy as np

    from quadfdi.core.profile import load
    from quadfdi.models.errors import DataError
    from quadfdi.models.identify import identify_logs, identify_sim_paper

    from .sources import controlled_flights, logs_profile

    if bool(data) == sim_paper:
        raise click.UsageError("give DATA files or --sim-paper (one of the two)")
    if sim_paper and profile_path is not None:
        raise click.UsageError("--profile reads DATA: --sim-paper flies this project's simulator")
    check_folder_writable(out_dir)  # before the work, not after it
    progress = _progress("identify")
    if sim_paper:
        report = identify_sim_paper(max_nfev=max_nfev, progress=progress)
    else:
        profile = load(profile_path) if profile_path is not None else logs_profile(data)  # the survey's seam
        progress("profile: guessed per log (this project's simulator)" if profile is None else
                 f"profile: {profile.autopilot}, {profile.frame}, inputs {profile.inputs_message}, "
                 f"altitude {profile.altitude_message}")
        logs = []
        for path in data:
            progress(f"reading {path}")
            flights = controlled_flights(path, on_damage=lambda note: progress(note.message), profile=profile)
            for sysid, flight in flights.items():
                span = float(np.sum(np.diff(flight.t)[~flight.reset[1:]])) if flight.n > 1 else 0.0
                progress(f"{path}: sysid {sysid}: {flight.n} ticks, {span:.1f} s at {flight.rate_hz:.1f} Hz")
            logs.append((str(path), list(flights.values())))
        try:
            report = identify_logs(logs, profile=profile, max_nfev=max_nfev, progress=progress)
        except DataError as exc:
            where = str(data[0]) if len(data) == 1 else f"the {len(data)} files together"
            raise DataError(f"{where}: {exc}") from None
    model_path, report_path = report.save(out_dir)
    progress(f"wrote {model_path}, {report_path} and the profile ({report.seconds:.1f} s)")
    progress(f"{out_dir} holds the Hammerstein-Wiener model, not yet a detector: `quadfdi train --hw {out_dir} "
             "--out MODEL` trains the classifier on it (with this project's simulated flights)")
    click.echo(report.to_json() if as_json else report.table())


def _progress(prefix: str):
    """A progress callback printing `PREFIX: message` on stderr; the latest message is also what a Ctrl-C
    line says the command got through."""
    run = _run()

    def say(message: str) -> None:
        run.progress = f"({message})"
        click.echo(f"{prefix}: {message}", err=True)
    return say


@contextlib.contextmanager
def _writing_into(folder: Path) -> Iterator[None]:
    """Turns an OSError while writing into `folder` into a one-line OutputError."""
    try:
        yield
    except OSError as exc:
        raise OutputError(unwritable(exc.filename or folder, exc)) from None


@main.command()
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Model directory to write (created if needed).")
@click.option("--seed", type=int, default=7, show_default=True, help="Seed of every generated flight and of training.")
@click.option("--fault-flights", type=click.IntRange(min=8), default=960, show_default=True,
              help="Training flights with a sensor fault (90 s each; every kind, sensor and sign).")
@click.option("--free-flights", type=click.IntRange(min=2), default=240, show_default=True,
              help="Fault-free training flights (90 s each).")
@click.option("--baseline", is_flag=True,
              help="The paper's classifier: 4 inputs (the HW residuals at the shortest horizon), 10 tanh units.")
@click.option("--paper", is_flag=True,
              help="Only reproduce the paper's dataset (5 runs x 100 s, +0.1 abrupt faults, random row split) "
                   "and report its accuracy; writes nothing to --out but the report.")
@click.option("--hw", "hw_path", type=click.Path(path_type=Path),
              help="Use this Hammerstein-Wiener model (the --out folder of `quadfdi identify`, or its hw.npz) "
                   "instead of identifying one on calm simulated flights.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def train(out_dir: Path, seed: int, fault_flights: int, free_flights: int, baseline: bool, paper: bool,
          hw_path: Path | None, as_json: bool) -> None:
    """Identify the HW model, fly seeded training flights, train the MLP classifier (L-BFGS; the
    paper's scaled conjugate gradient is not in torch) with a 70/15/15 split by flight, and write
    the model directory.

    \b
    Examples:
      quadfdi train --out mymodel/
      quadfdi train --out baseline/ --baseline
      quadfdi train --out paper/ --paper --json
      quadfdi identify flight.tlog --out hw/ && quadfdi train --hw hw/ --out mymodel/
    """
    from quadfdi.models.hammerstein_wiener import HammersteinWiener
    from quadfdi.models.identify import MODEL_FILE
    from quadfdi.models.training import train as run_training
    from quadfdi.models.training import train_paper

    check_folder_writable(out_dir)  # before the work, not after it
    say = _progress("train")
    if paper and hw_path is not None:
        raise click.UsageError("--paper identifies its own model: give --paper or --hw, not both")
    hw = None
    if hw_path is not None:
        hw = HammersteinWiener.load(hw_path / MODEL_FILE if hw_path.is_dir() else hw_path)
    if paper:
        report = train_paper(seed, say)
        with _writing_into(out_dir):
            out_dir.mkdir(parents=True, exist_ok=True)
            (out_dir / "paper.json").write_text(json.dumps(report, indent=2) + "\n")
        click.echo(json.dumps(report) if as_json else
                   f"paper protocol: {report['rows']} rows, random row split; accuracy "
                   + ", ".join(f"{k} {100 * v:.1f} %" for k, v in report["accuracy"].items()))
        return
    result = run_training(seed=seed, n_fault=fault_flights, n_free=free_flights, baseline=baseline, progress=say,
                          hw=hw)
    with _writing_into(out_dir):
        result.bundle.save(out_dir)
    say(f"wrote {out_dir} in {result.seconds:.0f} s")
    summary = {"out": str(out_dir), "seconds": round(result.seconds, 1), "flights": result.flights,
               "tick_accuracy": result.accuracy, "features": len(result.bundle.features)}
    click.echo(json.dumps(summary) if as_json else
               "tick accuracy by flight split: "
               + ", ".join(f"{k} {100 * v:.1f} %" for k, v in result.accuracy.items()))


@main.command()
@click.option("--suite", required=True, metavar="NAME_OR_DIR",
              help="Built-in seeded suite (heldout, heldout-fresh, heldout-imu, heldout-kinds, long, quick) "
                   "or a folder of scenario files.")
@click.option("--model", "model_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Model directory (default: the committed default model).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def evaluate(suite: str, model_dir: Path | None, as_json: bool) -> None:
    """Fly a suite through the same pipeline replay uses and score it against the truth:
    isolation rate (by size, sensor, kind), detection delay, false alarms per fault-free hour.

    \b
    Examples:
      quadfdi evaluate --suite heldout --json
      quadfdi evaluate --suite my_scenarios/ --model mymodel/
    """
    from quadfdi.models.evaluate import evaluate as run_evaluation

    report = run_evaluation(suite, None if model_dir is None else str(model_dir), _progress("evaluate"))
    click.echo(report.to_json() if as_json else report.table())


#: How each daemon option is spelled as a flag (the help and defaults come from daemon.config).
_FLAG_KWARGS: dict[str, dict[str, Any]] = {
    "listen": {"metavar": "URL"}, "alerts": {"multiple": True, "metavar": "udpout:HOST:PORT"},
    "reply": {}, "mcap": {"metavar": "PATH"},
    "mcap_max_mb": {"type": float}, "mcap_max_h": {"type": float}, "model": {"metavar": "DIR"},
    "events": {"metavar": "FILE"}, "repeat_s": {"type": float}, "residual_hz": {"type": float},
    "altitude": {"metavar": "SOURCE"}, "inputs": {"metavar": "SOURCE"}, "frame": {"metavar": "LAYOUT"},
    "signing_key": {"metavar": "FILE"},
    "require_signed": {}, "state_dir": {"metavar": "DIR"}, "gap_s": {"type": float},
    "stale_s": {"type": float},
}


def _daemon_options(func):
    """The daemon's options as flags; an absent flag falls through to env, config file and default."""
    from .config import OPTIONS

    for option in reversed(OPTIONS):
        name = "--" + option.name.replace("_", "-")
        decls = [f"{name}/--no-{name[2:]}" if isinstance(option.default, bool) else name, option.name]
        func = click.option(*decls, help=f"{option.help} [default: {_default_text(option.default)}]",
                            default=None, **_FLAG_KWARGS[option.name])(func)
    return click.option("--config", "config_path", type=click.Path(dir_okay=False, path_type=Path),
                        help="TOML config file (default: /etc/quadfdi/quadfdi.toml when present).")(func)


def _default_text(value: Any) -> str:
    return "none" if value in (None, ()) else str(value).lower() if isinstance(value, bool) else str(value)


@main.command()
@_daemon_options
def daemon(config_path: Path | None, **flags: Any) -> None:
    """Monitor live MAVLink telemetry: detect and isolate sensor faults, alert ground stations with
    STATUSTEXT, log everything to MCAP, print events as JSON lines.

    Options come from flags, then environment QUADFDI_<OPTION>, then the config file, then defaults
    (`quadfdi config show` prints the result). SIGTERM and Ctrl-C stop it cleanly, finishing the MCAP.

    \b
    Examples:
      quadfdi daemon --listen udpin:0.0.0.0:14550 --alerts udpout:192.168.1.10:14550
      quadfdi daemon --listen udpin:127.0.0.1:14550 --mcap /var/log/quadfdi/ --events events.jsonl
    """
    from .config import resolve
    from .mcap_log import check_mcap_target
    from .service import run_daemon

    cfg, _ = resolve(flags, config_path)
    if cfg.events is not None:  # both outputs checked before either is created
        check_writable(cfg.events)
    if cfg.mcap is not None:
        check_mcap_target(cfg.mcap)
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())

    def ready(link: Any) -> None:
        click.echo(f"daemon: model loaded, listening on {link.describe()}"
                   + (f", alerts also to {', '.join(cfg.alerts)}" if cfg.alerts else ""), err=True)

    try:
        with _ctrl_c_stops(stop) as pressed:
            stats = run_daemon(cfg, stop=stop, on_ready=ready)
    finally:
        signal.signal(signal.SIGTERM, previous)
    done = f"after {stats.messages} messages, {len(stats.events)} events"
    if pressed.is_set():
        run = _run()
        run.wrote(stats.mcap, cfg.events)
        run.progress = done
        raise KeyboardInterrupt  # the group says what was written and exits 130
    click.echo(f"daemon: stopped {done}" + (f", MCAP {stats.mcap}" if stats.mcap else ""), err=True)


@main.group()
def config() -> None:
    """Show the daemon's effective configuration, or check a config file."""


@config.command("show")
@_daemon_options
def config_show(config_path: Path | None, **flags: Any) -> None:
    """Print the effective configuration and where each value came from (flag, env, file, default)."""
    from .config import resolve, show

    click.echo(show(*resolve(flags, config_path)))


@config.command("check")
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
def config_check(file: Path) -> None:
    """Validate a config file: one line per problem (unknown key, wrong type, out of range), exit 2."""
    from .config import check_file

    problems = check_file(file)
    for line in problems:
        click.echo(line, err=True)
    if problems:
        sys.exit(2)
    click.echo(f"{file}: ok")


@main.command()
@click.argument("flight", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--model", "model_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Model directory (default: the committed default model).")
@click.option("--events", "events_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Write the events as JSON lines here instead of stdout.")
@click.option("--mcap", "mcap_path", metavar="PATH",
              help="Also write an MCAP log of the replay (a file, or a directory ending in /).")
@click.option("--json", "as_json", is_flag=True,
              help="Print the summary as JSON on stdout (the events then need --events).")
def replay(flight: Path, model_dir: Path | None, events_path: Path | None, mcap_path: str | None,
           as_json: bool) -> None:
    """Run the detection pipeline on a recorded flight (.tlog, or .mcap with /mavlink/raw; a scenario
    .json is flown by the simulator in-process) as fast as the CPU goes; events go out as JSON lines,
    a summary goes to stderr.

    \b
    Examples:
      quadfdi replay flight.tlog
      quadfdi replay run.mcap --events events.jsonl --json
    """

    from quadfdi.models.bundle import Bundle

    from .mcap_log import McapLog, check_mcap_target, open_text_for_writing
    from .monitor import replay as run_replay
    from .sources import open_source

    if as_json and events_path is None:
        raise click.UsageError("--json prints the summary on stdout: give --events FILE for the events")
    bundle = Bundle.load(model_dir)
    source = open_source(flight)
    if events_path is not None:  # both outputs checked before either is created
        check_not_an_input(events_path, flight)
        check_writable(events_path)
    if mcap_path is not None:
        check_not_an_input(mcap_path, flight)
        check_mcap_target(mcap_path)
    run = _run()
    log = McapLog(mcap_path) if mcap_path is not None else None
    if log is not None:
        run.wrote(log.path)
        if log.created is not None:
            click.echo(f"replay: created folder {log.created}", err=True)
    out = sys.stdout
    if events_path is not None:
        try:
            out = open_text_for_writing(events_path)
        except OutputError:
            if log is not None:
                log.close()
            raise
        run.wrote(events_path)
    events_name = events_path if events_path is not None else "<stdout>"

    def write_event(event: Any) -> None:  # a full disk or a closed pipe ends the replay with one line
        try:
            out.write(event.to_json() + "\n")
            out.flush()
        except OSError as exc:
            raise OutputError(unwritable(events_name, exc)) from None

    stop = threading.Event()
    try:
        with _ctrl_c_stops(stop) as pressed:
            summary = run_replay(bundle, _UntilStopped(source, stop), on_event=write_event, log=log,
                                 progress=sys.stderr if sys.stderr.isatty() else None)
    finally:  # the MCAP log is finished by the replay itself, whatever happened
        if out is not sys.stdout:
            try:
                out.close()
            except OSError as exc:
                raise OutputError(unwritable(events_name, exc)) from None
    for line in summary.warnings():
        click.echo(f"replay: {line}", err=True)
    if as_json:
        click.echo(json.dumps(summary.to_dict()))
    else:
        click.echo(summary.table(), err=True)
    if log is not None and log.error is not None:
        raise OutputError(log.error)
    if pressed.is_set():
        run.progress = f"after {summary.messages} messages"
        raise KeyboardInterrupt  # the group says what was written and exits 130


class _UntilStopped:
    """A source that ends early, between two messages, once `stop` is set (Ctrl-C); it keeps the
    source's `fraction` (how far through its file it is) for replay's progress bar, and its `damage`
    notes (a file cut short or damaged) for the summary."""

    def __init__(self, source: Iterable[Any], stop: threading.Event) -> None:
        self._source, self._stop = source, stop
        if hasattr(source, "fraction"):
            self.fraction = source.fraction

    @property
    def damage(self) -> list:
        """The wrapped source's damage notes so far (none for a source that has no file)."""
        return getattr(self._source, "damage", [])

    def __iter__(self) -> Iterator[Any]:
        items = iter(self._source)
        try:
            for item in items:
                if self._stop.is_set():
                    return
                yield item
        finally:
            close = getattr(items, "close", None)
            if close is not None:
                close()
