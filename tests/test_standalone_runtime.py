"""The runtime stands without the simulator: importing the CLI, replaying a tlog through `quadfdi replay`
and running the daemon import no module of quadfdi.sim (a companion computer need not carry it).

Checked in a fresh interpreter (this one has imported the simulator to write the flight)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from quadfdi.daemon.demo import demo_scenario
from quadfdi.sim.run import simulate
from quadfdi.sim.stream import write_tlog

#: Replays the tlog argv[1] through the CLI and runs the daemon on its messages over a MemoryLink, then
#: prints which quadfdi.sim modules were imported, as JSON.
_RUNTIME = """
import io, json, sys, threading, time
from click.testing import CliRunner
from quadfdi.daemon.cli import main

tlog, events = sys.argv[1], sys.argv[2]
result = CliRunner().invoke(main, ["replay", tlog, "--events", events, "--json"])
assert result.exit_code == 0, result.output
replayed = json.loads(result.stdout)
assert CliRunner().invoke(main, ["daemon", "--help"]).exit_code == 0

from quadfdi.daemon.config import DaemonConfig
from quadfdi.daemon.link import MemoryLink
from quadfdi.daemon.service import run_daemon
from quadfdi.daemon.sources import TlogSource

link = MemoryLink(TlogSource(tlog))
stop = threading.Event()
def stop_when_received(deadline=time.monotonic() + 60.0):
    while link.pending and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)  # the last batch handled
    stop.set()
threading.Thread(target=stop_when_received, daemon=True).start()
stats = run_daemon(DaemonConfig.defaults(), stop=stop, link=link, out=io.StringIO(), err=io.StringIO())
print(json.dumps({"sim": sorted(m for m in sys.modules if m.split(".")[:2] == ["quadfdi", "sim"]),
                  "replayed": replayed["messages"], "ticks": replayed["vehicles"]["1"]["ticks"],
                  "daemon": stats.messages, "errors": stats.errors, "events": len(stats.events)}))
"""


def test_replay_and_the_daemon_import_nothing_of_the_simulator(tmp_path: Path) -> None:
    tlog = tmp_path / "flight.tlog"
    written = write_tlog(simulate(demo_scenario(8.0)), tlog)
    done = subprocess.run([sys.executable, "-c", _RUNTIME, str(tlog), str(tmp_path / "events.jsonl")],
                          capture_output=True, text=True, timeout=180, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.splitlines()[-1])
    assert report["replayed"] == report["daemon"] == written.packets and report["ticks"] == 80
    assert report["errors"] == {} and report["events"] == 0
    assert report["sim"] == [], f"the runtime imported {report['sim']}"
