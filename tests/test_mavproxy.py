"""A ground station nobody here wrote shows our alert: MAVProxy, headless, as the issue starts it.

MAVProxy is installed by `make` (without its GUI dependencies); where it is missing the test skips
and says why.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from quadfdi.daemon.config import DaemonConfig
from quadfdi.daemon.demo import demo_scenario
from quadfdi.daemon.service import run_daemon
from quadfdi.sim.run import simulate
from quadfdi.sim.stream import stream_live

MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is not installed in this environment (make installs it)")
def test_mavproxy_shows_the_fdi_alert(tmp_path: Path) -> None:
    gcs_port, daemon_port = _free_port(), _free_port()
    mavproxy = subprocess.Popen(
        [sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{gcs_port}", "--daemon", "--target-system=1",
         "--target-component=0", "--nowait"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=tmp_path)
    cfg = DaemonConfig.defaults(listen=f"udpin:127.0.0.1:{daemon_port}", alerts=[f"udpout:127.0.0.1:{gcs_port}"],
                                reply=False)
    stop, ready = threading.Event(), threading.Event()
    worker = threading.Thread(target=run_daemon, kwargs={"cfg": cfg, "stop": stop,
                                                         "on_ready": lambda _l: ready.set()})
    worker.start()
    try:
        assert ready.wait(60)
        time.sleep(1.0)  # MAVProxy binds its port
        stream_live(simulate(demo_scenario(26.0)), f"udpout:127.0.0.1:{daemon_port}", speed=10.0)
        time.sleep(1.5)
    finally:
        stop.set()
        worker.join(timeout=10)
        mavproxy.terminate()
        try:
            output = mavproxy.communicate(timeout=10)[0].decode(errors="replace")
        except subprocess.TimeoutExpired:
            mavproxy.kill()
            output = mavproxy.communicate(timeout=5)[0].decode(errors="replace")
    assert "Detected vehicle 1:191" in output, output
    assert "FDI: roll sensor fault (p=" in output, output
