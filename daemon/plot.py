"""`quadfdi plot RUN.mcap --out PNG`: a picture of a daemon (or replay) run from its MCAP log.

Four stacked panels of one vehicle's residuals, one of its class probabilities with the detection
threshold, and its alerts as vertical lines across all of them, against vehicle flight time. matplotlib
(the `plots` extra) is imported only when a plot is drawn, so `quadfdi --help` stays fast.
"""

from __future__ import annotations

import json
import math
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click
from mcap.exceptions import McapError

from quadfdi.models.classifier import CLASSES
from quadfdi.models.decision import DecisionRule
from quadfdi.sim.errors import QuadfdiError, unreadable
from quadfdi.sim.plant import OUTPUTS

from .damage import OnDamage
from .mcap_log import ALERTS_TOPIC, CLASSIFICATION_TOPIC, RESIDUALS_TOPIC, read_mcap

if TYPE_CHECKING:
    from matplotlib.figure import Figure

FIGSIZE_IN = (10.0, 9.0)
DPI = 110
#: The default rule's detection threshold, drawn dashed on the probability panel.
P_DETECT = DecisionRule().p_detect
UNITS = {"z": "m", "roll": "rad", "pitch": "rad", "yaw": "rad"}
#: One colour per class, for its residual and its probability; red and green are kept for the alerts.
CLASS_COLORS = {"none": "black", "z": "tab:blue", "roll": "tab:orange", "pitch": "tab:purple", "yaw": "tab:brown"}
FAULT_COLOR, OK_COLOR, OTHER_COLOR = "tab:red", "tab:green", "tab:gray"
_FAULT = re.compile(r"FDI:\s*\w+ sensor fault\b")
_OK = re.compile(r"FDI:\s*\w+ sensor OK\b")
_ALERT_SYSID = re.compile(r"\bsysid (\d+)$")


class PlotError(QuadfdiError, ValueError):
    """A run log that cannot be plotted, or a picture that cannot be written (one line, naming the file)."""


@dataclass(frozen=True)
class Alert:
    """One logged alert: vehicle flight time (s) and text."""

    t: float
    text: str

    @property
    def color(self) -> str:
        """Red for a fault alert, green for a sensor OK, grey for anything else."""
        if _FAULT.search(self.text):
            return FAULT_COLOR
        return OK_COLOR if _OK.search(self.text) else OTHER_COLOR


@dataclass
class VehicleRun:
    """One vehicle's FDI results in a run log, in file order (NaN where the log holds null)."""

    sysid: int
    #: (t, z, roll, pitch, yaw) per tick with residuals.
    residuals: list[tuple[float, ...]] = field(default_factory=list)
    #: (t, p_none, p_z, p_roll, p_pitch, p_yaw) per tick with probabilities.
    proba: list[tuple[float, ...]] = field(default_factory=list)
    alerts: list[Alert] = field(default_factory=list)


def _number(value: Any) -> float:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else math.nan


def _body(path: Path, topic: str, data: bytes) -> dict[str, Any]:
    """The JSON object of one /fdi message; PlotError if it is not one."""
    try:
        body = json.loads(data)
    except ValueError:
        body = None
    if not isinstance(body, dict):
        raise PlotError(f"{path}: a {topic} message is not a JSON object; not an MCAP written by quadfdi?")
    return body


def _sysid(path: Path, topic: str, body: dict[str, Any]) -> int:
    sysid = body.get("sysid")
    if not isinstance(sysid, int) or isinstance(sysid, bool):
        raise PlotError(f"{path}: a {topic} message has no integer sysid; not an MCAP written by quadfdi?")
    return sysid


def load_run(path: str | Path, on_damage: OnDamage | None = None) -> dict[int, VehicleRun]:
    """Every vehicle with residuals in a run's MCAP log (also one cut short by a crash or with damaged
    chunks, whose Damage notes go to `on_damage`), by sysid; alerts are attributed by their `name`
    ("quadfdi sysid N") and placed at their publish time (flight time)."""
    path = Path(path)
    runs: dict[int, VehicleRun] = {}
    probas: dict[int, list[tuple[float, ...]]] = {}
    alerts: dict[int, list[Alert]] = {}
    try:
        for channel, message in read_mcap(path, (RESIDUALS_TOPIC, CLASSIFICATION_TOPIC, ALERTS_TOPIC),
                                          on_damage=on_damage):
            body = _body(path, channel.topic, message.data)
            if channel.topic == ALERTS_TOPIC:
                match = _ALERT_SYSID.search(str(body.get("name", "")))
                if match is not None:
                    alerts.setdefault(int(match[1]), []).append(
                        Alert(message.publish_time / 1e9, str(body.get("message", ""))))
                continue
            sysid = _sysid(path, channel.topic, body)
            t = _number(body.get("t"))
            if not math.isfinite(t):
                continue
            if channel.topic == RESIDUALS_TOPIC:
                run = runs.setdefault(sysid, VehicleRun(sysid))
                run.residuals.append((t, *(_number(body.get(o)) for o in OUTPUTS)))
            else:
                probas.setdefault(sysid, []).append((t, *(_number(body.get(c)) for c in CLASSES)))
    except OSError as exc:
        raise PlotError(unreadable(path, exc, "an MCAP file")) from None
    except McapError as exc:
        raise PlotError(f"{path}: not a readable MCAP file: {exc}") from None
    for sysid, run in runs.items():
        run.proba = probas.get(sysid, [])
        run.alerts = alerts.get(sysid, [])
    return runs


def choose_vehicle(runs: dict[int, VehicleRun], sysid: int | None, path: Path) -> VehicleRun:
    """The run of `sysid` (None: of the lowest sysid present); PlotError when there is none to plot."""
    if not runs:
        raise PlotError(f"{path}: no {RESIDUALS_TOPIC} messages; was it written by `quadfdi daemon --mcap` "
                        "or `quadfdi replay --mcap`?")
    if sysid is None:
        return runs[min(runs)]
    if sysid not in runs:
        raise PlotError(f"{path}: no residuals of sysid {sysid} (sysids present: {_listed(runs)})")
    return runs[sysid]


def _listed(runs: dict[int, VehicleRun]) -> str:
    return ", ".join(str(s) for s in sorted(runs))


def _figure_class() -> type[Figure]:
    """matplotlib's Figure (drawn with Agg on savefig, so no display is needed); PlotError if not installed."""
    try:
        from matplotlib.figure import Figure
    except ImportError:
        raise PlotError("the plot command needs matplotlib: install it with pip install 'quadfdi[plots]'") from None
    return Figure


def _columns(rows: Sequence[tuple[float, ...]], width: int) -> list[list[float]]:
    """The columns of a list of equal-length tuples (empty columns for no rows)."""
    return [list(col) for col in zip(*rows, strict=True)] if rows else [[] for _ in range(width)]


def draw_run(run: VehicleRun, title: str) -> Figure:
    """The figure of one vehicle's run: residual panels, probability panel, alerts across all."""
    fig = _figure_class()(figsize=FIGSIZE_IN, dpi=DPI, layout="constrained")
    axes = fig.subplots(len(OUTPUTS) + 1, 1, sharex=True, height_ratios=[1] * len(OUTPUTS) + [1.4])
    t, *residuals = _columns(run.residuals, 1 + len(OUTPUTS))
    for ax, name, values in zip(axes[:-1], OUTPUTS, residuals, strict=True):
        ax.axhline(0.0, color="0.8", lw=0.6)
        ax.plot(t, values, color=CLASS_COLORS[name], lw=0.8)
        ax.set_ylabel(f"r {name} ({UNITS[name]})", fontsize=8)
    ax_p = axes[-1]
    tp, *proba = _columns(run.proba, 1 + len(CLASSES))
    for name, values in zip(CLASSES, proba, strict=True):
        ax_p.plot(tp, values, color=CLASS_COLORS[name], lw=0.9, label=name)
    ax_p.axhline(P_DETECT, color="0.3", ls="--", lw=0.8, label=f"p_detect {P_DETECT:g}")
    ax_p.set_ylim(-0.03, 1.03)
    ax_p.set_ylabel("class probability", fontsize=8)
    ax_p.set_xlabel("vehicle flight time (s)")
    ax_p.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7, frameon=False)
    for alert in run.alerts:
        for ax in axes:
            ax.axvline(alert.t, color=alert.color, lw=0.9, alpha=0.8)
        axes[0].text(alert.t, 0.97, alert.text, transform=axes[0].get_xaxis_transform(), rotation=90,
                     ha="right", va="top", fontsize=6, color=alert.color,
                     bbox={"facecolor": "white", "alpha": 0.7, "edgecolor": "none", "pad": 1})
    for ax in axes:
        ax.tick_params(labelsize=7)
        ax.margins(x=0.01)
    fig.suptitle(title, fontsize=10)
    return fig


def _save(fig: Figure, out: Path) -> None:
    try:
        fig.savefig(out, format="png", dpi=DPI)
    except OSError as exc:
        raise PlotError(f"--out {out}: cannot write: {exc.strerror or exc}") from None


def _to_stderr(line: str) -> None:
    print(line, file=sys.stderr)


def plot_run(path: str | Path, out: str | Path, sysid: int | None = None, *,
             warn: Callable[[str], object] = _to_stderr) -> VehicleRun:
    """Plot one vehicle of a run's MCAP log to the PNG `out` and return its run; with several vehicles and
    no `sysid`, the lowest, saying with `warn` which are present (and what damage was read past).
    PlotError (one line) for what cannot be done."""
    path, out = Path(path), Path(out)
    if not out.parent.is_dir():
        raise PlotError(f"--out {out}: {out.parent} is not an existing folder")
    _figure_class()  # fail before reading a long log
    runs = load_run(path, on_damage=lambda note: warn(f"plot: {note.message}"))
    run = choose_vehicle(runs, sysid, path)
    if sysid is None and len(runs) > 1:
        warn(f"plot: {path.name} has sysids {_listed(runs)}; plotting sysid {run.sysid} (choose with --sysid)")
    _save(draw_run(run, f"{path.name}: sysid {run.sysid}"), out)
    return run


@click.command("plot")
@click.argument("run_mcap", metavar="RUN.mcap", type=click.Path(path_type=Path))
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="PNG file to write.")
@click.option("--sysid", type=click.IntRange(1, 255), help="Vehicle to plot (default: the lowest one in the log).")
def plot(run_mcap: Path, out: Path, sysid: int | None) -> None:
    """Plot the residuals, class probabilities and alerts of a daemon or replay run from its MCAP log
    (`quadfdi daemon --mcap` or `quadfdi replay --mcap`) as a PNG; needs matplotlib (quadfdi[plots]).

    \b
    Example:
      quadfdi plot run.mcap --out run.png --sysid 1
    """
    try:
        run = plot_run(run_mcap, out, sysid)
    except QuadfdiError as exc:  # as the quadfdi group does, also when this command is run on its own
        click.echo(f"quadfdi: error: {exc}", err=True)
        sys.exit(2)
    ts = [r[0] for r in run.residuals]
    click.echo(f"plot: wrote {out} (sysid {run.sysid}: {len(ts)} ticks with residuals, {min(ts):.1f}-{max(ts):.1f} s, "
               f"{len(run.alerts)} alert{'' if len(run.alerts) == 1 else 's'})", err=True)
