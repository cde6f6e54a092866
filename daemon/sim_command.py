"""`quadfdi sim`: fly a scenario on this project's simulator and emit its MAVLink telemetry.

A module of its own, which the `quadfdi` group imports only when this command is run or listed, so that
the runtime (`quadfdi daemon`, `replay`) never imports the simulator.
"""

from __future__ import annotations

import json
import sys
import threading
from pathlib import Path
from typing import Any

import click

from quadfdi.core.errors import check_not_an_input
from quadfdi.core.names import SENSORS
from quadfdi.sim.faults import MOTORS, FaultKind
from quadfdi.sim.scenario import QUICK_REFERENCES, build_scenario
from quadfdi.sim.stream import FlightSummary, fly
from quadfdi.sim.tlog import truth_path

from .cli import _ctrl_c_stops, _run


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


@click.command()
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

