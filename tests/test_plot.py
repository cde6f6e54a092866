"""`quadfdi plot`: the PNG of a run's MCAP log (size, alert colours, vehicle choice, damage read past), of a tlog,
a scenario or an old run log replayed for it, what it draws (fault intervals in every panel, detections, repeats
and clears told apart, the warm-up explained in the model's numbers) and its one-line errors."""

from __future__ import annotations

import json
import math
import struct
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner, Result

from quadfdi.daemon import plot as plot_module
from quadfdi.daemon.demo import demo_scenario
from quadfdi.daemon.mcap_log import McapLog, read_mcap
from quadfdi.daemon.monitor import replay
from quadfdi.daemon.plot import (
    CLASS_COLORS,
    DPI,
    FAULT_COLOR,
    FIGSIZE_IN,
    OK_COLOR,
    Interval,
    Mark,
    draw_run,
    load_run,
    plot,
)
from quadfdi.daemon.sources import TlogSource
from quadfdi.models.bundle import Bundle
from quadfdi.models.residuals import history_needed
from quadfdi.sim.run import simulate
from quadfdi.sim.stream import write_tlog

DATA = Path(__file__).parent / "data"
#: A replay's MCAP log written by the code before issue 13 (/mavlink/<MSG> as JSON): a 13 s demo flight with a
#: roll fault at 9 s, `replay(Bundle.load(), SimulatorSource(scenario), log=McapLog(path))` at commit e7d7ff9.
OLD_LAYOUT = DATA / "old-json-layout.mcap"
PANELS = ["r z (m)", "r roll (rad)", "r pitch (rad)", "r yaw (rad)", "class probability"]

START = 1_765_000_000.0
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
WIDTH, HEIGHT = round(FIGSIZE_IN[0] * DPI), round(FIGSIZE_IN[1] * DPI)
CRITICAL, NOTICE, WARNING = 2, 5, 4


def _write_run(path: Path, sysids: tuple[int, ...] = (1,), n: int = 100, chunk_size: int = 256 * 1024) -> Path:
    """A run log as the daemon writes it: n ticks at 10 Hz of residuals and probabilities per vehicle, and
    for sysid 1 a roll fault alert, its sensor OK and an unrelated warning."""
    with McapLog(path, chunk_size=chunk_size) as log:
        for k in range(n):
            t = 5.0 + 0.1 * k
            for sysid in sysids:
                roll = 0.1 if 40 <= k < 70 else 0.0
                log.residuals(START + t, t, sysid, [0.01 * math.sin(k / 5), roll, -0.01, math.nan])
                p_roll = 0.97 if 42 <= k < 70 else 0.01
                log.classification(START + t, t, sysid, [1.0 - p_roll - 0.02, 0.01, p_roll, 0.005, 0.005])
            if k == 45:
                log.alert(START + t, t, CRITICAL, "FDI: roll sensor fault (p=0.97)", 1)
            if k == 75:
                log.alert(START + t, t, NOTICE, "FDI: roll sensor OK", 1)
            if k == 80:
                log.alert(START + t, t, WARNING, "quadfdi: link quiet", 1)
    return path


#: The events of `_write_daemon_run`: roll detected, repeated 30 s later, cleared; yaw detected, still active
#: at the end; and an unrelated warning.
ROLL_ON, ROLL_REPEAT, ROLL_OFF, YAW_ON, STALE, END = 20.0, 50.0, 55.0, 40.0, 30.0, 70.0
#: A stretch of lost telemetry: no ticks, so no residuals.
GAP = (60.0, 62.0)


def _write_daemon_run(path: Path, rate: float = 10.0) -> Path:
    """A run log as the daemon writes it for one vehicle: ticks at `rate` from t = 0 with /fdi/state at the
    first tick, once a second and at each event, residuals and probabilities once the warm-up is over, and
    the alerts of the events above (a repeat as the alerter sends it: the detection's text again)."""
    need = history_needed(rate)
    roll = (CRITICAL, "FDI: roll sensor fault (p=0.98)")
    texts = {ROLL_ON: roll, ROLL_REPEAT: roll, ROLL_OFF: (NOTICE, "FDI: roll sensor OK"),
             YAW_ON: (CRITICAL, "FDI: yaw sensor fault (p=0.99)"),
             STALE: (WARNING, "FDI: inputs stale")}
    last_state = -math.inf
    with McapLog(path) as log:
        for k in range(round(END * rate) + 1):
            t = k / rate
            if GAP[0] < t < GAP[1]:
                continue
            active = [f for f, on, off in (("roll", ROLL_ON, ROLL_OFF), ("yaw", YAW_ON, math.inf)) if on <= t < off]
            if k >= need - 1 and not GAP[1] <= t < GAP[1] + 1.0:
                log.residuals(START + t, t, 1, [0.01, 0.1 if "roll" in active else 0.0, -0.01, 0.0])
                log.classification(START + t, t, 1, [0.9, 0.02, 0.04, 0.02, 0.02])
            event = next((e for e in texts if abs(e - t) < 1e-9), None)
            if event is not None:
                log.alert(START + t, t, *texts[event], 1)
            if event in (ROLL_ON, ROLL_OFF, YAW_ON) or t - last_state >= 1.0:
                log.state(START + t, t, 1, active, k + 1, None)
                last_state = t
    return path


def _spans(ax) -> list[tuple[float, float, tuple[float, ...]]]:
    """(start, end, RGBA face colour) of every vertical band in a panel."""
    return [(round(p.get_x(), 6), round(p.get_x() + p.get_width(), 6), tuple(p.get_facecolor())) for p in ax.patches]


def _vlines(ax) -> dict[float, tuple[str, str, float]]:
    """x -> (colour, line style, alpha) of every vertical line in a panel."""
    from matplotlib.colors import to_hex

    return {round(line.get_xdata()[0], 6): (to_hex(line.get_color()), line.get_linestyle(), line.get_alpha())
            for line in ax.get_lines() if len(set(line.get_xdata())) == 1 and len(line.get_xdata()) == 2}


def _invoke(*args: str | Path) -> Result:
    return CliRunner().invoke(plot, [str(a) for a in args])


def _png_size(path: Path) -> tuple[int, int]:
    """Width and height from the IHDR chunk (right after the 8-byte signature and the chunk's length and type)."""
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_SIGNATURE and head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def _has_colour(image: np.ndarray, rgb: tuple[float, float, float], tol: float = 0.08) -> bool:
    return bool(np.any(np.all(np.abs(image[..., :3] - np.array(rgb)) < tol, axis=-1)))


def test_plot_writes_png_of_expected_size_with_alert_lines(tmp_path: Path) -> None:
    from matplotlib.colors import to_rgb
    from matplotlib.image import imread

    run = _write_run(tmp_path / "run.mcap")
    out = tmp_path / "run.png"
    result = _invoke(run, "--out", out)
    assert result.exit_code == 0, result.output
    assert _png_size(out) == (WIDTH, HEIGHT)
    image = imread(out)
    assert image.shape[:2] == (HEIGHT, WIDTH)
    assert _has_colour(image, to_rgb("tab:red")) and _has_colour(image, to_rgb("tab:green"))
    assert result.stdout == ""
    assert result.stderr.strip().splitlines() == [
        f"plot: wrote {out} (sysid 1: 100 ticks with residuals, 5.0-14.9 s, 3 alerts)"]


def test_load_run_reads_ticks_nulls_and_alerts_by_flight_time(tmp_path: Path) -> None:
    runs = load_run(_write_run(tmp_path / "run.mcap", sysids=(1, 2), n=10))
    assert sorted(runs) == [1, 2]
    first = runs[1].residuals[0]
    assert first[:4] == (5.0, 0.0, 0.0, -0.01) and math.isnan(first[4])  # the NaN yaw was logged as null
    assert len(runs[1].proba) == len(runs[2].proba) == 10
    assert runs[2].alerts == []


def test_several_vehicles_plot_the_lowest_and_name_them(tmp_path: Path) -> None:
    run = _write_run(tmp_path / "two.mcap", sysids=(3, 1))
    result = _invoke(run, "--out", tmp_path / "two.png")
    assert result.exit_code == 0, result.output
    lines = result.stderr.strip().splitlines()
    assert lines[0] == "plot: two.mcap has sysids 1, 3; plotting sysid 1 (choose with --sysid)"
    assert "sysid 1: 100 ticks" in lines[1]


def test_sysid_option_chooses_the_vehicle(tmp_path: Path) -> None:
    run = _write_run(tmp_path / "two.mcap", sysids=(1, 3))
    out = tmp_path / "three.png"
    result = _invoke(run, "--out", out, "--sysid", "3")
    assert result.exit_code == 0, result.output
    assert result.stderr.strip().splitlines() == [
        f"plot: wrote {out} (sysid 3: 100 ticks with residuals, 5.0-14.9 s, 0 alerts)"]
    assert _png_size(out) == (WIDTH, HEIGHT)


def test_run_cut_short_by_a_crash_still_plots(tmp_path: Path) -> None:
    run = _write_run(tmp_path / "run.mcap", chunk_size=2000)
    data = run.read_bytes()
    run.write_bytes(data[: len(data) // 2])  # no summary, no footer, a torn chunk
    result = _invoke(run, "--out", tmp_path / "cut.png")
    assert result.exit_code == 0, result.output
    ticks = int(result.stderr.split("sysid 1: ")[1].split()[0])
    assert 0 < ticks < 100
    assert _png_size(tmp_path / "cut.png") == (WIDTH, HEIGHT)


def test_run_with_a_damaged_chunk_plots_the_rest_and_says_so(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    run = _write_run(tmp_path / "run.mcap", chunk_size=2000)
    with open(run, "rb") as fh:
        chunks = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    bad = chunks[len(chunks) // 2]
    data = bytearray(run.read_bytes())
    data[bad.chunk_start_offset + bad.chunk_length - 8] ^= 0x01
    run.write_bytes(bytes(data))
    result = _invoke(run, "--out", tmp_path / "damaged.png")
    assert result.exit_code == 0, result.output
    lines = result.stderr.strip().splitlines()
    assert lines[0].startswith(f"plot: {run}: skipped bytes {bad.chunk_start_offset}-"), lines
    assert 0 < int(lines[1].split("sysid 1: ")[1].split()[0]) < 100
    assert _png_size(tmp_path / "damaged.png") == (WIDTH, HEIGHT)


def _assert_error(result: Result, *fragments: str) -> None:
    assert result.exit_code == 2, result.output
    assert result.stderr.count("\n") == 1 and result.stderr.startswith("quadfdi: error: "), result.stderr
    for fragment in fragments:
        assert fragment in result.stderr, result.stderr


@pytest.mark.parametrize(("name", "content", "why"), [
    ("notes.txt", b"not a log\n", "not a MAVLink log (text without MAVLink packets"),
    ("noise.bin", bytes(range(256)) * 8, "not a MAVLink log (binary data without MAVLink packets"),
    ("fake.mcap", b"not an mcap\n", "not an MCAP file (no MCAP magic at the start)"),
    ("empty.tlog", b"", "empty file, not a MAVLink log")])
def test_a_file_that_is_no_flight_is_one_line_exit_2(tmp_path: Path, name: str, content: bytes, why: str) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    _assert_error(_invoke(path, "--out", tmp_path / "x.png"), f"{name}: {why}")
    assert not (tmp_path / "x.png").exists()


def test_missing_input_file(tmp_path: Path) -> None:
    _assert_error(_invoke(tmp_path / "gone.mcap", "--out", tmp_path / "x.png"), "gone.mcap: no such file")


def test_mcap_without_fdi_topics_is_replayed_and_says_why_nothing_is_left(tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msg = mavlink.MAVLink(None).parse_buffer(mav.heartbeat_encode(2, 3, 0, 0, 4).pack(mav))[0]
    path = tmp_path / "raw.mcap"
    with McapLog(path) as log:
        log.mavlink(START, msg, 1.0)
    _assert_error(_invoke(path, "--out", tmp_path / "x.png"), "raw.mcap: nothing to plot after replaying its 1 "
                  "message: sysid 1: model does not apply: autopilot ARDUPILOTMEGA")


def test_missing_sysid_names_those_present(tmp_path: Path) -> None:
    run = _write_run(tmp_path / "two.mcap", sysids=(1, 2), n=5)
    _assert_error(_invoke(run, "--out", tmp_path / "x.png", "--sysid", "7"),
                  "no residuals of sysid 7 (sysids present: 1, 2)")


def test_missing_output_folder(tmp_path: Path) -> None:
    run = _write_run(tmp_path / "run.mcap", n=5)
    _assert_error(_invoke(run, "--out", tmp_path / "nowhere" / "x.png"), "cannot write: no folder")


def test_the_output_cannot_be_the_log_it_plots(tmp_path: Path) -> None:
    run = _write_run(tmp_path / "run.mcap", n=5)
    before = run.read_bytes()
    _assert_error(_invoke(run, "--out", run), "it is the input file")
    assert run.read_bytes() == before


def test_unwritable_output(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from matplotlib.figure import Figure

    def refuse(self: Figure, fname: object, **kwargs: object) -> None:
        raise PermissionError(13, "Permission denied", str(fname))

    monkeypatch.setattr(Figure, "savefig", refuse)
    run = _write_run(tmp_path / "run.mcap", n=5)
    _assert_error(_invoke(run, "--out", tmp_path / "x.png"), "x.png: cannot write: Permission denied")


def test_matplotlib_missing_says_how_to_install(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("matplotlib", "matplotlib.figure"):
        monkeypatch.setitem(sys.modules, name, None)  # makes `import` raise ImportError
    run = _write_run(tmp_path / "run.mcap", n=5)
    _assert_error(_invoke(run, "--out", tmp_path / "x.png"), "pip install 'quadfdi[plots]'")


def test_plot_of_a_real_replay(tmp_path: Path) -> None:
    """The whole chain on a short demo flight: simulate, tlog, replay into an MCAP, plot; a few seconds."""
    from quadfdi.daemon.demo import demo_scenario
    from quadfdi.daemon.monitor import replay
    from quadfdi.daemon.sources import TlogSource
    from quadfdi.models.bundle import Bundle
    from quadfdi.sim.run import simulate
    from quadfdi.sim.stream import write_tlog

    start = time.perf_counter()
    tlog = tmp_path / "flight.tlog"
    write_tlog(simulate(demo_scenario(26.0)), tlog, start_unix_s=START)
    with McapLog(tmp_path / "replay.mcap") as log:
        replay(Bundle.load(), TlogSource(tlog), log=log)
    out = tmp_path / "replay.png"
    result = _invoke(tmp_path / "replay.mcap", "--out", out)
    assert result.exit_code == 0, result.output
    assert _png_size(out) == (WIDTH, HEIGHT)
    assert "sysid 1:" in result.stderr and "1 alert)" in result.stderr  # the roll fault at 20 s
    run = load_run(tmp_path / "replay.mcap")[1]
    (roll,) = run.intervals()  # from the pipeline's own /fdi/state: detected, still active at the end
    assert (roll.fault, roll.open, roll.end) == ("roll", True, run.residuals[-1][0])
    assert roll.start == pytest.approx(run.alerts[0].t) and run.mark(run.alerts[0], [roll]) is Mark.DETECTED
    (warm_up,) = run.quiet()  # from the first tick to the first residual: the residual windows' history
    assert warm_up[1] == run.residuals[0][0]
    assert warm_up[1] - warm_up[0] == pytest.approx((history_needed(10.0) - 1) / 10.0)
    assert time.perf_counter() - start < 30.0


def test_fault_intervals_come_from_the_state_and_detections_are_told_from_repeats(tmp_path: Path) -> None:
    run = load_run(_write_daemon_run(tmp_path / "run.mcap"))[1]
    intervals = run.intervals()
    assert intervals == [Interval("roll", ROLL_ON, ROLL_OFF), Interval("yaw", YAW_ON, END, open=True)]
    marks = {alert.t: run.mark(alert, intervals) for alert in run.alerts}
    assert marks == {ROLL_ON: Mark.DETECTED, STALE: Mark.OTHER, YAW_ON: Mark.DETECTED, ROLL_REPEAT: Mark.REPEATED,
                     ROLL_OFF: Mark.CLEARED}


def test_every_panel_shades_each_active_fault_and_marks_alerts_by_kind(tmp_path: Path) -> None:
    from matplotlib.colors import to_hex, to_rgba

    run = load_run(_write_daemon_run(tmp_path / "run.mcap"))[1]
    fig = draw_run(run, "run")
    panels = fig.axes[:5]
    assert len(fig.axes) == 5
    red, green = to_hex(FAULT_COLOR), to_hex(OK_COLOR)
    for ax in panels:
        spans = _spans(ax)
        assert (ROLL_ON, ROLL_OFF, to_rgba(CLASS_COLORS["roll"], 0.13)) in spans
        assert (YAW_ON, END, to_rgba(CLASS_COLORS["yaw"], 0.13)) in spans
        lines = _vlines(ax)
        assert lines[ROLL_ON] == lines[YAW_ON] == (red, "-", 0.9)  # detections: solid, strong
        assert lines[ROLL_OFF] == (green, "--", 0.9)  # the clear: dashed green
        colour, style, alpha = lines[ROLL_REPEAT]  # the repeat: the same red, dotted and faint
        assert (colour, style) == (red, ":") and alpha < 0.5
    texts = [[t.get_text() for t in ax.texts] for ax in panels]
    roll_panel, yaw_panel = texts[1], texts[3]
    assert roll_panel == ["FDI: roll sensor fault (p=0.98) at 20.0 s", "FDI: roll sensor OK at 55.0 s"]
    assert yaw_panel == ["FDI: yaw sensor fault (p=0.99) at 40.0 s"]
    assert texts[0] == ["FDI: inputs stale at 30.0 s"]  # not about a sensor: the top panel
    assert not any("50.0 s" in t for panel in texts for t in panel)  # the repeat has no label


@pytest.mark.parametrize("rate", [10.0, 20.0])
def test_the_warm_up_is_hatched_and_explained_with_the_model_numbers(rate: float, tmp_path: Path) -> None:
    run = load_run(_write_daemon_run(tmp_path / "run.mcap", rate=rate))[1]
    need = history_needed(rate)
    first = (need - 1) / rate  # the first tick with residuals
    assert run.rate_hz == rate and run.residuals[0][0] == pytest.approx(first)
    gap = (GAP[0], GAP[1] + 1.0)  # lost telemetry, then residuals again a second later in this log
    assert [(round(a, 6), round(b, 6)) for a, b in run.quiet()] == [(0.0, round(first, 6)), gap]
    fig = draw_run(run, "run")
    for ax in fig.axes[:5]:
        hatched = [(a, b) for a, b, _ in _spans(ax)]
        assert (0.0, round(first, 6)) in hatched and gap in hatched
    note = " ".join(fig.axes[0].get_title(loc="left").split())  # wrapped to the figure's width
    assert f"until the residual windows hold {need} ticks of clean history ({need / rate:.1f} s at {rate:g} Hz)" in note
    assert "1 gap in the residuals" in note
    assert "warm-up" in [t.get_text() for t in fig.axes[-1].texts]


def test_a_start_longer_than_the_warm_up_is_not_called_the_warm_up(tmp_path: Path) -> None:
    """47 s without residuals at the start of a live run (the model did not apply, then the warm-up) once
    read "the warm-up ... 7.2 s"."""
    path = tmp_path / "late.mcap"
    with McapLog(path) as log:
        for k in range(400):
            t = 0.1 * k
            if k % 10 == 0:
                log.state(START + t, t, 1, [], k + 1, "no control inputs (ACTUATOR_CONTROL_TARGET) at the tick rate")
            if t >= 30.0:
                log.residuals(START + t, t, 1, [0.01, 0.0, -0.01, 0.0])
                log.classification(START + t, t, 1, [0.9, 0.02, 0.04, 0.02, 0.02])
    run = load_run(path)[1]
    note = " ".join(draw_run(run, "run").axes[0].get_title(loc="left").split())
    assert note.startswith("Hatched at the start: 30.0 s without residuals, longer than a warm-up: the model did "
                           "not apply for a while"), note


def _drawn(monkeypatch: pytest.MonkeyPatch) -> list:
    """The figures `quadfdi plot` draws, kept as they are saved."""
    figures: list = []
    save = plot_module._save
    monkeypatch.setattr(plot_module, "_save", lambda fig, out: (figures.append(fig), save(fig, out)))
    return figures


def _runs_equal(a, b) -> bool:
    """Two vehicles' runs hold the same results (NaN equal to NaN)."""
    def rows(run):
        return [[None if math.isnan(v) else v for v in row] for row in run.residuals + run.proba]
    return rows(a) == rows(b) and a.alerts == b.alerts and a.states == b.states


@pytest.fixture(scope="module")
def demo_tlog(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("demo") / "flight.tlog"
    write_tlog(simulate(demo_scenario(26.0)), path, start_unix_s=START)  # roll +0.1 at 20 s
    return path


def test_a_tlog_is_replayed_as_quadfdi_replay_does_and_drawn(demo_tlog: Path, tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    figures = _drawn(monkeypatch)
    out = tmp_path / "tlog.png"
    result = _invoke(demo_tlog, "--out", out)
    assert result.exit_code == 0, result.output
    assert _png_size(out) == (WIDTH, HEIGHT) and result.stdout == ""
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith(f"plot: wrote {out} (sysid 1: ") and line.endswith("1 alert)")  # the roll fault
    (fig,) = figures
    assert [ax.get_ylabel() for ax in fig.axes] == PANELS
    assert fig.get_suptitle() == "flight.tlog (replayed): sysid 1"
    assert any(t.get_text().startswith("FDI: roll sensor fault") for t in fig.axes[1].texts)  # in the roll panel
    with McapLog(tmp_path / "replay.mcap") as log:  # what `quadfdi replay flight.tlog --mcap` logs
        replay(Bundle.load(), TlogSource(demo_tlog), log=log)
    drawn = plot_module.replay_run(demo_tlog, {})[1]
    assert _runs_equal(drawn, load_run(tmp_path / "replay.mcap")[1])


def test_a_scenario_is_flown_replayed_and_drawn(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    scenario = tmp_path / "flight.json"
    scenario.write_text(json.dumps(demo_scenario(26.0).to_dict()))
    figures = _drawn(monkeypatch)
    result = _invoke(scenario, "--out", tmp_path / "scenario.png")
    assert result.exit_code == 0, result.output
    assert _png_size(tmp_path / "scenario.png") == (WIDTH, HEIGHT)
    assert "(sysid 1: " in result.stderr and result.stderr.strip().endswith("1 alert)")
    (fig,) = figures
    assert [ax.get_ylabel() for ax in fig.axes] == PANELS and "replayed" in fig.get_suptitle()
    (roll,) = plot_module.replay_run(scenario, {})[1].intervals()  # the same run again: the flight is seeded
    assert roll.fault == "roll" and 20.0 < roll.start < 21.0


def test_model_and_profile_options_replay_even_a_run_log(demo_tlog: Path, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    with McapLog(tmp_path / "replay.mcap") as log:
        replay(Bundle.load(), TlogSource(demo_tlog), log=log)
    figures = _drawn(monkeypatch)
    default_model = Path(plot_module.__file__).parents[1] / "models" / "default"
    result = _invoke(tmp_path / "replay.mcap", "--out", tmp_path / "again.png", "--model", default_model)
    assert result.exit_code == 0, result.output
    assert figures[-1].get_suptitle() == "replay.mcap (replayed): sysid 1"
    result = _invoke(tmp_path / "replay.mcap", "--out", tmp_path / "logged.png")
    assert result.exit_code == 0 and figures[-1].get_suptitle() == "replay.mcap: sysid 1"  # drawn as logged
    _assert_error(_invoke(demo_tlog, "--out", tmp_path / "x.png", "--model", tmp_path / "none"),
                  "none: not a model directory")
    _assert_error(_invoke(demo_tlog, "--out", tmp_path / "x.png", "--altitude", "sonar"),
                  "--altitude: altitude = 'sonar': must be one of")
    assert not (tmp_path / "x.png").exists()


def test_a_run_log_of_the_old_json_layout_still_plots_and_replays(tmp_path: Path, ungated_default: Path) -> None:
    from mcap.reader import make_reader

    with open(OLD_LAYOUT, "rb") as fh:  # the fixture is what it says: /mavlink/<MSG> in JSON
        channels = make_reader(fh).get_summary().channels.values()
    assert {c.message_encoding for c in channels if c.topic == "/mavlink/ATTITUDE"} == {"json"}
    result = _invoke(OLD_LAYOUT, "--out", tmp_path / "old.png")
    assert result.exit_code == 0, result.output
    assert result.stderr.strip().endswith("1 alert)") and _png_size(tmp_path / "old.png") == (WIDTH, HEIGHT)
    logged = load_run(OLD_LAYOUT)[1]
    (alert,) = logged.alerts
    assert alert.text.startswith("FDI: roll sensor fault") and alert.t == pytest.approx(9.4)
    # its /mavlink/raw replays the same with the model it ran (the default before its flight gate)
    assert _runs_equal(plot_module.replay_run(OLD_LAYOUT, {"model": str(ungated_default)})[1], logged)
    raw = sum(1 for c, _ in read_mcap(OLD_LAYOUT) if c.topic == "/mavlink/raw")
    assert raw == 808
