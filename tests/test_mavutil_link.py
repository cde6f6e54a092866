"""Any other pymavlink connection string: the daemon over TCP (a vehicle or router serving MAVLink
on a TCP port, as SITL does) monitors the stream and answers on the same connection."""

from __future__ import annotations

import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.daemon.config import DaemonConfig
from quadfdi.daemon.demo import demo_scenario
from quadfdi.daemon.link import open_link
from quadfdi.daemon.service import run_daemon
from quadfdi.daemon.udp import LinkError, UdpLink
from quadfdi.sim.run import simulate
from quadfdi.sim.telemetry import flight_packets


def test_udp_strings_get_the_udp_link_and_bad_strings_one_line() -> None:
    link = open_link("udpin:127.0.0.1:0")
    assert isinstance(link, UdpLink) and link.describe().startswith("udpin:127.0.0.1:")
    link.close()
    with pytest.raises(LinkError, match="cannot open"):
        open_link("tcp:127.0.0.1:1")  # nothing listens there


def test_daemon_over_tcp_detects_and_answers_on_the_connection() -> None:
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    accepted: list[socket.socket] = []
    acceptor = threading.Thread(target=lambda: accepted.append(server.accept()[0]))
    acceptor.start()
    cfg = DaemonConfig.defaults(listen=f"tcp:127.0.0.1:{port}")
    stop, ready, out = threading.Event(), threading.Event(), {}
    worker = threading.Thread(target=lambda: out.setdefault("s", run_daemon(cfg, stop=stop,
                                                                             on_ready=lambda _l: ready.set())))
    worker.start()
    received = b""
    try:
        assert ready.wait(60)
        acceptor.join(timeout=10)
        (conn,) = accepted
        conn.settimeout(0.05)
        for i, packet in enumerate(flight_packets(simulate(demo_scenario(26.0)))):
            conn.sendall(packet.data)
            if i % 50 == 0:
                time.sleep(0.005)
                try:
                    received += conn.recv(65536)
                except TimeoutError:
                    pass
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline and b"roll sensor fault" not in received:
            try:
                received += conn.recv(65536)
            except TimeoutError:
                pass
    finally:
        stop.set()
        worker.join(timeout=10)
        for c in accepted:
            c.close()
        server.close()
    assert [(e.event.value, e.fault) for e in out["s"].events] == [("fault_detected", "roll")]
    texts = [m.text for m in mavlink.MAVLink(None).parse_buffer(received) or [] if m.get_type() == "STATUSTEXT"]
    assert any(t.startswith("FDI: roll sensor fault") for t in texts)
