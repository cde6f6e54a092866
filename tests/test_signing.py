"""MAVLink 2 signing: keys as MAVProxy makes them, signed alerts, unsigned input refused, and a
timestamp that never goes back across restarts."""

from __future__ import annotations

import hashlib
import socket
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from quadfdi.daemon.config import ConfigError, DaemonConfig, resolve
from quadfdi.daemon.demo import demo_scenario
from quadfdi.daemon.service import run_daemon
from quadfdi.daemon.signing import EPOCH_UNIX_S, SAVE_MARGIN, TIMESTAMP_FILE, Signer, SigningError, load_key
from quadfdi.sim.run import simulate
from quadfdi.sim.telemetry import flight_packets


def test_keys_raw_or_passphrase_and_clear_errors(tmp_path: Path) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes(range(32)))
    assert load_key(raw) == bytes(range(32))
    phrase = tmp_path / "phrase.key"
    phrase.write_text("correct horse battery staple\n")
    assert load_key(phrase) == hashlib.sha256(b"correct horse battery staple").digest()
    (tmp_path / "empty.key").write_text("  \n")
    with pytest.raises(SigningError, match="empty"):
        load_key(tmp_path / "empty.key")
    with pytest.raises(SigningError, match="cannot read"):
        load_key(tmp_path / "missing.key")
    with pytest.raises(ConfigError, match="require_signed needs a signing_key"):
        resolve({"require_signed": True}, None, {})


def test_timestamp_is_persisted_and_never_goes_back(tmp_path: Path) -> None:
    key = bytes(32)
    first = Signer(key, tmp_path)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    first.sign(mav)
    mav.signing.timestamp += 10**12  # as if it had signed far ahead of the clock
    first.save()
    saved = int((tmp_path / TIMESTAMP_FILE).read_text())
    assert saved == mav.signing.timestamp + SAVE_MARGIN  # a margin for what is signed before the next save
    assert Signer(key, tmp_path).start == saved + 1


def test_a_late_encoder_starts_at_the_clock_and_recorded_packets_cannot_be_replayed() -> None:
    key = bytes(range(32))
    signer = Signer(key)
    early = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    signer.sign(early)
    signer.start -= 10**9  # as if the daemon had started hours ago
    late = mavlink.MAVLink(None, srcSystem=2, srcComponent=191)
    signer.sign(late)
    assert late.signing.timestamp >= early.signing.timestamp
    old = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    old.signing.secret_key, old.signing.sign_outgoing, old.signing.timestamp = key, True, 1000  # 2015
    recorded = mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(old)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    signer.verify(parser, require=True)
    assert [m.get_type() for m in parser.parse_buffer(recorded)] == ["BAD_DATA"]


def _signed_packets(key: bytes, n_skip_sign: int = 0) -> tuple[list[bytes], list[bytes]]:
    log = simulate(demo_scenario(26.0))
    plain = [p.data for p in flight_packets(log)]
    parser, signer = mavlink.MAVLink(None), mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key, signer.signing.sign_outgoing = key, True
    signer.signing.timestamp = int((time.time() - EPOCH_UNIX_S) * 1e5)  # a vehicle with a clock
    return plain, [parser.parse_buffer(p)[0].pack(signer, force_mavlink1=False) for p in plain]


def test_require_signed_drops_unsigned_and_signs_what_it_sends(tmp_path: Path) -> None:
    key_file = tmp_path / "key"
    key_file.write_text("a passphrase")
    key = load_key(key_file)
    plain, signed = _signed_packets(key)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.bind(("127.0.0.1", 0))
        gcs.settimeout(0.2)
        cfg = DaemonConfig.defaults(listen="udpin:127.0.0.1:0", alerts=[f"udpout:127.0.0.1:{gcs.getsockname()[1]}"],
                                    reply=False, signing_key=str(key_file), require_signed=True,
                                    state_dir=str(tmp_path / "state"))
        stop, ready, out = threading.Event(), threading.Event(), {}
        address: list = []
        worker = threading.Thread(target=lambda: out.setdefault("s", run_daemon(
            cfg, stop=stop, on_ready=lambda link: (address.append(link.address), ready.set()))))
        worker.start()
        received: list[bytes] = []
        try:
            assert ready.wait(60)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
                for i, (p, s) in enumerate(zip(plain, signed, strict=True)):
                    tx.sendto(p, address[0])  # an attacker's unsigned copy: must change nothing
                    tx.sendto(s, address[0])
                    if i % 20 == 0:
                        time.sleep(0.002)
            deadline = time.monotonic() + 3
            while time.monotonic() < deadline:
                try:
                    received.append(gcs.recv(4096))
                except TimeoutError:
                    pass
        finally:
            stop.set()
            worker.join(timeout=10)
    stats = out["s"]
    assert stats.link["unsigned"] == len(plain) and stats.messages == len(signed)
    assert [(e.event.value, e.fault) for e in stats.events] == [("fault_detected", "roll")]
    checker = mavlink.MAVLink(None)
    checker.signing.secret_key = key
    checker.signing.allow_unsigned_callback = lambda _m, _i: False
    decoded = [m for data in received for m in checker.parse_buffer(data) or []]
    assert decoded and all(m.get_type() != "BAD_DATA" for m in decoded)  # every packet signed with our key
    assert any(m.get_type() == "STATUSTEXT" and "roll sensor fault" in m.text for m in decoded)
    assert int((tmp_path / "state" / TIMESTAMP_FILE).read_text()) > 0
