"""MAVLink 2 message signing: the daemon signs what it sends and can refuse what is not signed.

The key file holds either the 32 raw key bytes or a passphrase, which is hashed with SHA-256 as
MAVProxy's `signing setup PASSPHRASE` does (so the same passphrase works in both). The signature
timestamp (10 us units since 2015-01-01) must never go back for a receiver to accept us: it starts
at the later of the clock and the last value used, which is kept in the state directory.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

from quadfdi.core.errors import QuadfdiError

KEY_BYTES = 32
#: MAVLink signing epoch: 2015-01-01T00:00:00Z.
EPOCH_UNIX_S = 1420070400
TIMESTAMP_FILE = "signing-timestamp"
LINK_ID = 0
#: Persisted timestamps are ahead of the last one used by this much (10 us units: 60 s).
SAVE_MARGIN = 6_000_000


def _now() -> int:
    """The clock as a signing timestamp."""
    return int((time.time() - EPOCH_UNIX_S) * 1e5)


class SigningError(QuadfdiError, ValueError):
    """A key file that is missing, empty or unreadable."""


def load_key(path: Path) -> bytes:
    """The 32-byte secret key from a file of 32 raw bytes, or of a passphrase (SHA-256 of it)."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise SigningError(f"signing key {path}: cannot read: {exc.strerror or exc}") from None
    if len(data) == KEY_BYTES:
        return data
    try:
        passphrase = data.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise SigningError(f"signing key {path}: neither {KEY_BYTES} key bytes nor a text passphrase "
                           f"({len(data)} bytes)") from None
    if not passphrase:
        raise SigningError(f"signing key {path}: the file is empty")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


class Signer:
    """Signs outgoing packets with one key; keeps the timestamp monotonic across restarts."""

    def __init__(self, key: bytes, state_dir: Path | None = None) -> None:
        self.key = key
        self.path = None if state_dir is None else Path(state_dir) / TIMESTAMP_FILE
        self.start = max(_now(), self._persisted() + 1)
        self._encoders: list = []
        #: Shared by every verifying parser: the latest timestamp seen per (sysid, compid, link), so a
        #: packet recorded on one address cannot be replayed from another.
        self._streams: dict = {}

    def _persisted(self) -> int:
        try:
            return int(self.path.read_text().strip()) if self.path is not None else 0
        except (OSError, ValueError):
            return 0

    def _latest(self) -> int:
        return max([m.signing.timestamp for m in self._encoders] + [self.start])

    def sign(self, mav) -> None:
        """Make a pymavlink MAVLink encoder sign everything it packs from now on, starting at the
        clock (receivers refuse a new stream more than a minute behind theirs) and after every
        timestamp this key has used."""
        mav.signing.secret_key = self.key
        mav.signing.link_id = LINK_ID
        mav.signing.timestamp = max(_now(), self._latest() + 1)
        mav.signing.sign_outgoing = True
        self._encoders.append(mav)

    def verify(self, mav, require: bool) -> None:
        """Make a pymavlink parser check signatures against the key and the clock (a recorded packet
        is too old to replay); with `require`, unsigned and badly signed packets are refused. Without
        it they are processed: the key then only signs what we send."""
        mav.signing.secret_key = self.key
        mav.signing.timestamp = _now()
        mav.signing.stream_timestamps = self._streams
        mav.signing.allow_unsigned_callback = (lambda _mav, _msgid: False) if require else (lambda _mav, _msgid: True)

    def refresh(self) -> None:
        """Bring every encoder's timestamp up to the clock (a stream idle for a while must not fall a
        minute behind), then persist (call every few seconds)."""
        now = _now()
        for mav in self._encoders:
            mav.signing.timestamp = max(mav.signing.timestamp, now)
        self.save()

    def save(self) -> None:
        """Persist the latest timestamp used, plus a margin of a minute for what is signed before the
        next save (so a restart after a crash never reuses one)."""
        if self.path is None:
            return
        latest = self._latest() + SAVE_MARGIN
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_suffix(".tmp")
            tmp.write_text(f"{latest}\n")
            tmp.replace(self.path)
        except OSError:
            pass  # a read-only state dir costs only the restart guarantee; detection goes on
