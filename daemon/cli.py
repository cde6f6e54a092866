"""The `quadfdi` command: one click group; each subcommand is a thin layer over the library.

Every subcommand ends the same way, here in the group: an error a user can cause (QuadfdiError, or a
bad option) is one line `quadfdi: error: ...` and exit code 2; Ctrl-C is one line saying what was
written (`replay: interrupted after 12345 messages; wrote run.mcap, events.jsonl`) and exit code 130.
The commands that write files as they go (sim, demo, daemon, replay) take the first Ctrl-C as a
request to stop at their next step, so that their files are finished; a second one stops at once.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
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
from quadfdi.core.profile import PROFILE_OPTIONS

from .alerts_display import alerts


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
    ...` and exit code 2, Ctrl-C as one line saying what was written and exit code 130. The subcommands
    in `lazy` (name -> module holding a command of that name) are imported only when looked up (run, or
    listed by --help): the simulator's, so that `quadfdi daemon` and `replay` never import quadfdi.sim, and
    plot's (it takes the daemon's profile options from this module)."""

    def __init__(self, *args: Any, lazy: dict[str, str] | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.lazy = lazy or {}

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*self.commands, *self.lazy})

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in self.commands and name in self.lazy:
            self.add_command(getattr(importlib.import_module(self.lazy[name]), name), name)
        return super().get_command(ctx, name)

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


@click.group(cls=_Group, lazy={"sim": "quadfdi.daemon.sim_command", "plot": "quadfdi.daemon.plot"},
             context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="quadfdi")
def main() -> None:
    """Sensor fault detection and isolation for MAVLink quadrotors.

    A software-in-the-loop quadrotor (paper eq. 4, sliding-mode control) streams real MAVLink; a
    Hammerstein-Wiener model and an MLP name the faulty sensor; the daemon alerts ground stations.
    """


main.add_command(alerts)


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
    from .demo import run_demo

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
    """Identify the Hammerstein-Wiener model from fault-free flights (tlog, MCAP or ULog files) or with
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
    from quadfdi.core.profile import Autopilot
    from quadfdi.models.errors import DataError
    from quadfdi.models.identify import identify_logs, identify_sim_paper

    if bool(data) == sim_paper:
        raise click.UsageError("give DATA files or --sim-paper (one of the two)")
    if sim_paper and profile_path is not None:
        raise click.UsageError("--profile reads DATA: --sim-paper flies this project's simulator")
    check_folder_writable(out_dir)  # before the work, not after it
    progress = _progress("identify")
    profile = None
    if sim_paper:
        report = identify_sim_paper(max_nfev=max_nfev, progress=progress)
    else:
        profile, logs = _read_logs(data, profile_path, progress)
        try:
            report = identify_logs(logs, profile=profile, max_nfev=max_nfev, progress=progress)
        except DataError as exc:
            where = str(data[0]) if len(data) == 1 else f"the {len(data)} files together"
            raise DataError(f"{where}: {exc}") from None
    model_path, report_path = report.save(out_dir)
    progress(f"wrote {model_path}, {report_path} and the profile ({report.seconds:.1f} s)")
    if profile is None or profile.autopilot is Autopilot.QUADFDI:
        progress(f"{out_dir} holds the Hammerstein-Wiener model, not yet a detector: `quadfdi train --hw {out_dir} "
                 "--out MODEL` trains the classifier on it (with this project's simulated flights)")
    else:
        progress(f"{out_dir} holds the vehicle's Hammerstein-Wiener model and profile: `quadfdi replay LOG --model "
                 f"{out_dir}` and the daemon run it as residuals only (no classifier for this vehicle yet)")
    click.echo(report.to_json() if as_json else report.table())


def _read_logs(data: tuple[Path, ...], profile_path: Path | None, progress: Callable[[str], None]
               ) -> tuple[Any, list[tuple[str, list[Any]]]]:
    """The profile (--profile, else the one the logs propose; None for this project's simulator) and every
    log's flights read with it, each (path, flights), saying what was read."""
    import numpy as np

    from quadfdi.core.profile import load

    from .sources import controlled_flights

    if profile_path is not None:
        profile = load(profile_path)
        _check_autopilot(profile, data, profile_path)
    else:
        profile = _surveyed_profile(data, progress)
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
    return profile, logs


def _check_autopilot(profile: Any, data: tuple[Path, ...], path: Path) -> None:
    """Refuse (one line) a --profile whose autopilot is not the one the logs' HEARTBEAT names: the model
    would carry it, and then not apply to the vehicle it was identified from."""
    from quadfdi.core.profile import ProfileError

    from .survey import survey

    found = survey(data).profile.autopilot
    if found is not profile.autopilot:
        raise ProfileError(f"{path}: autopilot {profile.autopilot.value}, but the logs' HEARTBEAT says {found.value}: "
                           "the model would not apply to the vehicle it comes from (set autopilot in the profile)")


def _surveyed_profile(data: tuple[Path, ...], progress: Callable[[str], None]) -> Any:
    """The profile the logs propose (`quadfdi profile`), its notes said; None for this project's simulator
    (whose logs are read by guessing their input and altitude messages, per log); refused (one line) where
    the vehicle's frame or autopilot is not known well enough to turn its motor outputs into inputs."""
    from quadfdi.core.profile import Autopilot
    from quadfdi.models.errors import DataError

    from .survey import survey

    found = survey(data)
    for note in found.notes:
        progress(f"profile: {note}")
    where = str(data[0]) if len(data) == 1 else f"the {len(data)} files"
    autopilot = found.profile.autopilot
    if autopilot not in (Autopilot.QUADFDI, Autopilot.ARDUPILOT, Autopilot.PX4):
        raise DataError(f"{where}: the autopilot is {autopilot.value}, whose profile cannot be "
                        "proposed yet: give the vehicle's profile with --profile")
    if autopilot is not Autopilot.QUADFDI and found.frame_assumed:
        raise DataError(f"{where}: {'an ArduPilot' if autopilot is Autopilot.ARDUPILOT else 'a PX4'} vehicle, but its "
                        "frame is unknown (see the notes above): give the vehicle's profile with --profile")
    return None if found.profile.autopilot is Autopilot.QUADFDI else found.profile


@main.command()
@click.argument("logs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--sysid", type=click.IntRange(1, 255), help="The vehicle to survey (default: the one sending the most "
                                                           "ATTITUDE).")
@click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Write the proposed profile here: TOML for a .toml name, else JSON.")
@click.option("--json", "as_json", is_flag=True, help="Print the survey as JSON.")
def profile(logs: tuple[Path, ...], sysid: int | None, out_path: Path | None, as_json: bool) -> None:
    """Read a vehicle's tlog, MCAP or PX4 ULog files and propose its vehicle profile: the autopilot from its
    HEARTBEAT, frame, motor outputs and thrust curve from its PARAM_VALUEs, the input and altitude
    messages it sends; print it with the message rates actually present and plain notes of what is
    missing, too slow for the model, or assumed. Exit 0 whenever the logs could be read.

    \b
    Examples:
      quadfdi profile flight.tlog
      quadfdi profile flight1.tlog flight2.mcap --out vehicle.toml
      quadfdi profile flight.tlog --sysid 2 --json
    """
    from quadfdi.core.profile import save

    from .survey import survey

    if out_path is not None:  # before the work, not after it
        check_not_an_input(out_path, *logs)
        check_writable(out_path)
    found = survey(logs, sysid)
    if out_path is not None:
        try:
            save(found.profile, out_path)
        except OSError as exc:
            raise OutputError(unwritable(out_path, exc)) from None
        click.echo(f"profile: wrote {out_path}", err=True)
    click.echo(json.dumps(found.to_dict(), indent=2) if as_json else found.text())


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
@click.argument("logs", nargs=-1, type=click.Path(path_type=Path))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Model directory to write (created if needed).")
@click.option("--from-logs", "from_logs", is_flag=True,
              help="Train for the vehicle in LOGS (tlog, MCAP or ULog files of its healthy flights) instead of this "
                   "project's simulator: identify its HW model, calibrate to its healthy spread, and train the "
                   "classifier on the flights with injected sensor faults.")
@click.option("--profile", "profile_path", type=click.Path(dir_okay=False, path_type=Path),
              help="With --from-logs: the vehicle profile (TOML or JSON) to read LOGS with; default: the one the "
                   "logs propose.")
@click.option("--seed", type=int, default=7, show_default=True, help="Seed of every generated flight and of training.")
@click.option("--fault-flights", type=click.IntRange(min=8), default=960, show_default=True,
              help="Training flights with a sensor fault (90 s each; every kind, sensor and sign).")
@click.option("--free-flights", type=click.IntRange(min=2), default=240, show_default=True,
              help="Fault-free training flights (90 s each).")
@click.option("--randomise", type=click.FloatRange(0.0, 1.0), metavar="FRACTION",
              help="The fraction of training flights whose conditions are drawn at random (noise per channel, IMU "
                   "noise, wind, airframe, gyro and accelerometer model, delays); the rest fly the example's noise "
                   "and wind, scaled. 0 (the default): the training flights of the models before issue 12 and of "
                   "the committed default model.")
@click.option("--lag-tolerant", is_flag=True,
              help="Take each kinematic residual at the IMU lag (0-2.5 ticks) that explains it best, so that "
                   "attitude and altitude that arrive a tick or two after the IMU are no fault.")
@click.option("--baseline", is_flag=True,
              help="The paper's classifier: 4 inputs (the HW residuals at the shortest horizon), 10 tanh units.")
@click.option("--paper", is_flag=True,
              help="Only reproduce the paper's dataset (5 runs x 100 s, +0.1 abrupt faults, random row split) "
                   "and report its accuracy; writes nothing to --out but the report.")
@click.option("--hw", "hw_path", type=click.Path(path_type=Path),
              help="Use this Hammerstein-Wiener model (the --out folder of `quadfdi identify`, or its hw.npz) "
                   "instead of identifying one on calm simulated flights.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def train(logs: tuple[Path, ...], out_dir: Path, from_logs: bool, profile_path: Path | None, seed: int,
          fault_flights: int, free_flights: int, randomise: float | None, lag_tolerant: bool, baseline: bool,
          paper: bool, hw_path: Path | None, as_json: bool) -> None:
    """Identify the HW model, fly seeded training flights, train the MLP classifier (L-BFGS; the
    paper's scaled conjugate gradient is not in torch) with a 70/15/15 split by flight, and write
    the model directory. With --from-logs, the same from a vehicle's own healthy logs (split by whole
    logs: every third validates).

    \b
    Examples:
      quadfdi train --out mymodel/
      quadfdi train --out baseline/ --baseline
      quadfdi train --out paper/ --paper --json
      quadfdi identify flight.tlog --out hw/ && quadfdi train --hw hw/ --out mymodel/
      quadfdi train --from-logs healthy/*.tlog --out copter/
    """
    if from_logs:
        if not logs:
            raise click.UsageError("--from-logs needs the healthy logs to train from")
        if paper or baseline or lag_tolerant or hw_path is not None:
            raise click.UsageError("--from-logs identifies and trains on the logs: --paper, --baseline, "
                                   "--lag-tolerant and --hw are for the simulator")
        _train_from_logs(logs, out_dir, profile_path, seed, as_json)
        return
    if logs or profile_path is not None:
        raise click.UsageError("LOGS and --profile are for --from-logs (without it, training flies the simulator)")
    from quadfdi.core.profile import Autopilot
    from quadfdi.models.bundle import Bundle
    from quadfdi.models.errors import ModelFileError
    from quadfdi.models.hammerstein_wiener import HammersteinWiener
    from quadfdi.models.identify import MODEL_FILE
    from quadfdi.models.imu_lag import IMU_LAGS
    from quadfdi.models.training import train as run_training
    from quadfdi.models.training import train_paper

    check_folder_writable(out_dir)  # before the work, not after it
    say = _progress("train")
    if paper and hw_path is not None:
        raise click.UsageError("--paper identifies its own model: give --paper or --hw, not both")
    if paper and lag_tolerant:
        raise click.UsageError("--paper reproduces the paper's dataset, which has no IMU: --lag-tolerant is for "
                               "the product's classifier")
    hw = None
    if hw_path is not None:
        hw = HammersteinWiener.load(hw_path / MODEL_FILE if hw_path.is_dir() else hw_path)
        identified = Bundle.load(hw_path, residuals_only=True).profile if hw_path.is_dir() else None
        if identified is not None and identified.autopilot is not Autopilot.QUADFDI:
            raise ModelFileError(f"{hw_path}: identified from the logs of an {identified.autopilot.value} vehicle; "
                                 "--hw trains on this project's simulated flights, which that vehicle is not: "
                                 "replay and the daemon run it as residuals only")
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
                          hw=hw, randomise=randomise, imu_lags=IMU_LAGS if lag_tolerant else (0.0,))
    with _writing_into(out_dir):
        result.bundle.save(out_dir)
    say(f"wrote {out_dir} in {result.seconds:.0f} s")
    summary = {"out": str(out_dir), "seconds": round(result.seconds, 1), "flights": result.flights,
               "tick_accuracy": result.accuracy, "features": len(result.bundle.features)}
    click.echo(json.dumps(summary) if as_json else
               "tick accuracy by flight split: "
               + ", ".join(f"{k} {100 * v:.1f} %" for k, v in result.accuracy.items()))


def _train_from_logs(data: tuple[Path, ...], out_dir: Path, profile_path: Path | None, seed: int,
                     as_json: bool) -> None:
    """`train --from-logs`: read the logs with their profile, train, write the model directory."""
    from quadfdi.core.profile import VehicleProfile
    from quadfdi.models.errors import DataError
    from quadfdi.models.log_training import train_from_logs

    check_folder_writable(out_dir)  # before the work, not after it
    say = _progress("train")
    profile, logs = _read_logs(data, profile_path, say)
    profile = profile or VehicleProfile()  # this project's simulator
    try:
        report = train_from_logs(logs, profile, seed=seed, progress=say)
    except DataError as exc:
        where = str(data[0]) if len(data) == 1 else f"the {len(data)} files together"
        raise DataError(f"{where}: {exc}") from None
    with _writing_into(out_dir):
        report.train.bundle.save(out_dir)
    say(f"wrote {out_dir} in {report.seconds:.0f} s: `quadfdi replay LOG --model {out_dir}` or the daemon with "
        f"--model {out_dir}")
    summary = {"out": str(out_dir), **report.to_dict()}
    click.echo(json.dumps(summary) if as_json else
               f"{sum(report.minutes.values()):.1f} min of flight under thrust; tick accuracy by log split: "
               + ", ".join(f"{k} {100 * v:.1f} %" for k, v in report.train.accuracy.items()))


@main.command()
@click.option("--suite", metavar="NAME_OR_DIR",
              help="Built-in seeded suite (heldout, heldout-fresh, heldout-imu, heldout-shift, shift-dev, "
                   "heldout-kinds, long, quick) or a folder of scenario files.")
@click.option("--logs", "logs_dir", type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="A folder of recorded flights instead: every *.tlog under it (recursively) with its truth file "
                   "NAME.truth.json beside it (schema quadfdi-sitl-truth/1).")
@click.option("--model", "model_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Model directory (default: the committed default model).")
@click.option("--profile", "profile_path", type=click.Path(dir_okay=False, path_type=Path),
              help="With --logs: the vehicle profile (default: the model's).")
@click.option("--floor", "floors", multiple=True, metavar="CLASS=SIGNAL:VALUE",
              help="With --logs: the noise floor of a class, a truth-file error signal and its value (default "
                   "z=alt_err_m:0.5, roll=roll_err_deg:1, pitch=pitch_err_deg:1, yaw=yaw_err_deg:3).")
@click.option("--markdown", "markdown_path", type=click.Path(dir_okay=False, path_type=Path),
              help="With --logs: also write the per-flight table as Markdown here.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def evaluate(suite: str | None, logs_dir: Path | None, model_dir: Path | None, profile_path: Path | None,
             floors: tuple[str, ...], markdown_path: Path | None, as_json: bool) -> None:
    """Fly a suite through the same pipeline replay uses and score it against the truth:
    isolation rate (by size, sensor, kind), detection delay, false alarms per fault-free hour.
    With --logs, replay recorded fault flights instead and score them against their truth files, with
    the autopilot's own detection (STATUSTEXT, EKF_STATUS_REPORT) beside ours.

    \b
    Examples:
      quadfdi evaluate --suite heldout --json
      quadfdi evaluate --suite my_scenarios/ --model mymodel/
      quadfdi evaluate --logs ../shared/sitl-logs/ --model mymodel/ --markdown flights.md
    """
    if (suite is None) == (logs_dir is None):
        raise click.UsageError("give exactly one of --suite (simulated flights) and --logs (recorded flights)")
    if logs_dir is None:
        given = [name for name, value in (("--profile", profile_path), ("--floor", floors),
                                          ("--markdown", markdown_path)) if value]
        if given:
            raise click.UsageError(f"{given[0]} goes with --logs, not --suite")
        from quadfdi.models.evaluate import evaluate as run_evaluation

        report = run_evaluation(suite, None if model_dir is None else str(model_dir), _progress("evaluate"))
        click.echo(report.to_json() if as_json else report.table())
        return
    from quadfdi.models.log_evaluation import parse_floor

    from .log_evaluation import evaluate_logs

    chosen = dict(parse_floor(text) for text in floors)
    if markdown_path is not None:
        check_writable(markdown_path)  # before the replays, not after them
    logs = evaluate_logs(logs_dir, model_dir, profile_path, chosen, _progress("evaluate"))
    if markdown_path is not None:
        try:
            markdown_path.write_text(logs.markdown())
        except OSError as exc:
            raise OutputError(unwritable(markdown_path, exc)) from None
        click.echo(f"evaluate: wrote {markdown_path}", err=True)
    click.echo(logs.to_json() if as_json else logs.table())


#: How each daemon option is spelled as a flag (the help and defaults come from daemon.config).
_FLAG_KWARGS: dict[str, dict[str, Any]] = {
    "listen": {"metavar": "URL"}, "alerts": {"multiple": True, "metavar": "udpout:HOST:PORT"},
    "reply": {}, "request_streams": {}, "mcap": {"metavar": "PATH"},
    "mcap_max_mb": {"type": float}, "mcap_max_h": {"type": float}, "model": {"metavar": "DIR"},
    "events": {"metavar": "FILE"}, "repeat_s": {"type": float}, "residual_hz": {"type": float},
    "profile": {"metavar": "FILE"}, "altitude": {"metavar": "SOURCE"}, "inputs": {"metavar": "SOURCE"},
    "frame": {"metavar": "LAYOUT"},
    "signing_key": {"metavar": "FILE"},
    "require_signed": {}, "state_dir": {"metavar": "DIR"}, "gap_s": {"type": float},
    "stale_s": {"type": float},
}


def _config_options(names: tuple[str, ...] | None = None):
    """Options of daemon.config (all, or `names`) as flags, with --config; an absent flag falls through
    to env, config file and default."""
    from .config import OPTIONS

    def decorate(func):
        for option in reversed(OPTIONS):
            if names is not None and option.name not in names:
                continue
            name = "--" + option.name.replace("_", "-")
            decls = [f"{name}/--no-{name[2:]}" if isinstance(option.default, bool) else name, option.name]
            text = option.help if "default:" in option.help else \
                f"{option.help} [default: {_default_text(option.default)}]"
            func = click.option(*decls, help=text, default=None, **_FLAG_KWARGS[option.name])(func)
        return click.option("--config", "config_path", type=click.Path(dir_okay=False, path_type=Path),
                            help="TOML config file (default: /etc/quadfdi/quadfdi.toml when present).")(func)
    return decorate


def _default_text(value: Any) -> str:
    return "none" if value in (None, ()) else str(value).lower() if isinstance(value, bool) else str(value)


@main.command()
@_config_options()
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
    from .service import DaemonStats, run_daemon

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

    stats = DaemonStats()
    try:
        with _ctrl_c_stops(stop) as pressed:
            run_daemon(cfg, stop=stop, on_ready=ready, stats=stats)
    except KeyboardInterrupt:  # a second Ctrl-C: the MCAP was finished on the way out all the same
        _run().wrote(stats.mcap, cfg.events)
        raise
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
@_config_options()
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
@click.argument("flights", nargs=-1, required=True, metavar="FLIGHT...")
@click.option("--model", "model_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Model directory (default: QUADFDI_MODEL or the config file's, else a replayed daemon MCAP's own, "
                   "else the committed default model).")
@click.option("--events", "events_path", type=click.Path(dir_okay=False, path_type=Path),
              help="One flight: write the events as JSON lines here instead of stdout.")
@click.option("--mcap", "mcap_path", metavar="PATH",
              help="One flight: also write an MCAP log of the replay (a file, or a directory ending in /).")
@click.option("--json", "as_json", is_flag=True,
              help="Print the summary as JSON on stdout (one flight: the events then need --events; several: the "
                   "table as JSON).")
@click.option("--jobs", type=click.IntRange(min=1), metavar="N",
              help="Several flights: replay them on N worker processes [default: the cores].")
@click.option("--events-dir", "events_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Several flights: each one's events as JSON lines in DIR/<its path below the flights' common "
                   "folder>.jsonl.")
@click.option("--csv", "csv_path", metavar="FILE", help="Several flights: also write the table as CSV to FILE "
                                                        "(- for stdout).")
@click.option("--dask", "dask_address", metavar="tcp://HOST:8786",
              help="Several flights: replay them on the workers of this Dask scheduler (they must see the same "
                   "paths; needs quadfdi[dask]).")
@_config_options(("profile", *PROFILE_OPTIONS))
def replay(flights: tuple[str, ...], model_dir: Path | None, events_path: Path | None, mcap_path: str | None,
           as_json: bool, jobs: int | None, events_dir: Path | None, csv_path: str | None, dask_address: str | None,
           config_path: Path | None, **options: Any) -> None:
    """Run the detection pipeline on recorded flights (.tlog, .mcap with /mavlink/raw, a PX4 ULog .ulg; a
    scenario .json is flown by the simulator in-process) as fast as the CPU goes.

    One flight: its events go out as JSON lines, a summary goes to stderr. Several (files, folders, which
    give their .tlog, .mcap and .ulg files below them, or quoted globs), or any of --jobs, --events-dir,
    --csv, --dask: each file is replayed on its own by a worker process (or a Dask worker), and one table
    ends the run, a row per vehicle of each file; exit code 1 when a file could not be read.

    The vehicle profile is taken as the daemon takes it (flag > QUADFDI_* > config file > --profile >
    the model's); a daemon's own MCAP brings the settings it ran with, so its replay gives the live
    run's events.

    \b
    Examples:
      quadfdi replay flight.tlog
      quadfdi replay run.mcap --events events.jsonl --json
      quadfdi replay ardupilot.tlog --model mymodel/ --profile vehicle.toml
      quadfdi replay logs/ 'more/*.tlog' --jobs 4 --events-dir events/ --csv fleet.csv
    """
    from .config import resolve_detector_options
    from .fleet import Settings, names_a_file

    settings = Settings.of(resolve_detector_options({**options, "model": model_dir}, config_path))
    if len(flights) == 1 and names_a_file(flights[0]) and (jobs, events_dir, csv_path, dask_address) == (None,) * 4:
        return _replay_one(Path(flights[0]), settings, events_path, mcap_path, as_json)
    if events_path is not None or mcap_path is not None:
        raise click.UsageError("--events and --mcap are for one flight: with several, give --events-dir DIR")
    from .fleet_command import replay_many

    replay_many(flights, settings, as_json=as_json, jobs=jobs, events_dir=events_dir, csv_path=csv_path,
                dask_address=dask_address)


def _replay_one(flight: Path, settings: Any, events_path: Path | None, mcap_path: str | None, as_json: bool) -> None:
    """One flight: events on stdout (or --events), the summary on stderr (or, with --json, stdout)."""
    from quadfdi.models.detector import metadata_of

    from .fleet import EventLines, open_flight, replay_flight
    from .mcap_log import McapLog, check_mcap_target, open_text_for_writing

    if as_json and events_path is None:
        raise click.UsageError("--json prints the summary on stdout: give --events FILE for the events")
    opened = open_flight(flight, settings)
    for line in opened.notes:
        click.echo(f"replay: {line}", err=True)
    if events_path is not None:  # both outputs checked before either is created
        check_not_an_input(events_path, flight)
        check_writable(events_path)
    if mcap_path is not None:
        check_not_an_input(mcap_path, flight)
        check_mcap_target(mcap_path)
    run = _run()
    log = McapLog(mcap_path, metadata=metadata_of(opened.detector)) if mcap_path is not None else None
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
    # a full disk or a closed pipe ends the replay with one line
    events = EventLines(out, events_path if events_path is not None else "<stdout>")
    stop = threading.Event()
    try:
        with _ctrl_c_stops(stop) as pressed:
            summary = replay_flight(opened, stop, events, log=log, progress=sys.stderr if sys.stderr.isatty() else None)
    finally:  # the MCAP log is finished by the replay itself, whatever happened
        if out is not sys.stdout:
            events.close()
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
