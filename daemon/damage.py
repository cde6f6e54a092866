"""What was wrong with a log file that was read anyway: cut short, unfinished, or with damaged stretches skipped.

The tlog and MCAP readers (`daemon/sources.py`, `daemon/mcap_log.py`) read every record they can and
report the rest as Damage notes: each says where (byte offsets), what kind, why and, where known, how many
messages were lost. Every command that reads logs prints each note's `message` on stderr, one line; replay
also lists them, as `to_dict()`, under `"damage"` in its `--json` summary (empty for a whole file).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any


class DamageKind(StrEnum):
    """How a file departs from a whole one."""

    #: The file ends inside a record (a torn last record, or zeros where the end was never written):
    #: everything from `offset` to the end is lost, the whole records before it were read.
    TRUNCATED = "truncated"
    #: An MCAP file that ends after whole records but without the summary and footer a finished file
    #: has (its writer was killed or is still writing): every record in it was read.
    UNFINISHED = "unfinished"
    #: Bytes from `offset` to `end` that are not readable records (a chunk failing its CRC, a record that
    #: does not decode, bytes that are no record at all) were skipped; reading went on after them. A tlog's
    #: stretches are one note: `places` of them, `size` bytes in all, the first at `offset`, the last ending at `end`.
    DAMAGED = "damaged"
    #: Messages on MCAP channels that are defined nowhere in the file (their definition was in a damaged
    #: chunk), skipped: `messages_lost` of them, in records from `offset` to `end`.
    LOST_CHANNEL = "lost_channel"


@dataclass(frozen=True)
class Damage:
    """One note about a log file that was read despite it; `reason` says what was found there."""

    file: str
    kind: DamageKind
    offset: int
    end: int
    reason: str
    #: Bytes skipped (for DAMAGED; the rest of the file for TRUNCATED; 0 otherwise).
    size: int = 0
    places: int = 1
    #: Messages known to be lost with it (from the chunk's message index, for instance); None where unknown.
    messages_lost: int | None = None

    @property
    def message(self) -> str:
        """The note as one line (without the command's prefix), saying what was still read."""
        lost = "" if self.messages_lost is None else f"; {self.messages_lost} messages lost"
        if self.kind is DamageKind.TRUNCATED:
            return (f"{self.file} ends mid-record at byte {self.offset} (truncated file: {self.reason}); "
                    "read what came before")
        if self.kind is DamageKind.UNFINISHED:
            return (f"{self.file} ends at byte {self.offset} without the summary and footer of a finished MCAP "
                    f"({self.reason}); read every record in it")
        if self.kind is DamageKind.LOST_CHANNEL:
            return f"{self.file}: skipped {self.messages_lost} messages {self.reason}; read the others"
        where = (f"bytes {self.offset}-{self.end}" if self.places == 1
                 else f"{self.size} bytes in {self.places} places between bytes {self.offset} and {self.end}")
        return f"{self.file}: skipped {where} ({self.reason}{lost}); read the rest"

    def to_dict(self) -> dict[str, Any]:
        """The note as JSON-able data: every field, and the one-line `message`."""
        return {"file": self.file, "kind": str(self.kind), "offset": self.offset, "end": self.end,
                "size": self.size, "places": self.places, "messages_lost": self.messages_lost,
                "reason": self.reason, "message": self.message}


#: What a reader calls with each note.
OnDamage = Callable[[Damage], Any]
