"""`quadfdi plot`: the PNG of a run's MCAP log (size, alert colours, vehicle choice) and its one-line errors."""

from __future__ import annotations

import math
import struct
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner, Result

from quadfdi.daemon.mcap_log import McapLog
from quadfdi.daemon.plot import DPI, FIGSIZE_IN, load_run, plot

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


def test_text_file_is_not_an_mcap(tmp_path: Path) -> None:
    notes = tmp_path / "notes.txt"
    notes.write_text("not a log\n")
    _assert_error(_invoke(notes, "--out", tmp_path / "x.png"), "notes.txt: not a readable MCAP file")
    assert not (tmp_path / "x.png").exists()


def test_missing_input_file(tmp_path: Path) -> None:
    _assert_error(_invoke(tmp_path / "gone.mcap", "--out", tmp_path / "x.png"), "gone.mcap: no such file")


def test_mcap_without_fdi_topics_says_how_to_make_one(tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msg = mavlink.MAVLink(None).parse_buffer(mav.heartbeat_encode(2, 3, 0, 0, 4).pack(mav))[0]
    path = tmp_path / "raw.mcap"
    with McapLog(path) as log:
        log.mavlink(START, msg, 1.0)
    _assert_error(_invoke(path, "--out", tmp_path / "x.png"), "no /fdi/residuals",
                  "`quadfdi daemon --mcap` or `quadfdi replay --mcap`")


def test_missing_sysid_names_those_present(tmp_path: Path) -> None:
    run = _write_run(tmp_path / "two.mcap", sysids=(1, 2), n=5)
    _assert_error(_invoke(run, "--out", tmp_path / "x.png", "--sysid", "7"),
                  "no residuals of sysid 7 (sysids present: 1, 2)")


def test_missing_output_folder(tmp_path: Path) -> None:
    run = _write_run(tmp_path / "run.mcap", n=5)
    _assert_error(_invoke(run, "--out", tmp_path / "nowhere" / "x.png"), "is not an existing folder")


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
    assert time.perf_counter() - start < 30.0
