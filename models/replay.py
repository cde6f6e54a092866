"""What a replay (or a live run so far) saw and found, per vehicle, from the one Pipeline's state.

The loop itself is the daemon's Monitor (`quadfdi.daemon.monitor.replay`), the same object the
live daemon drives; this module only summarises.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .decision import EventKind
from .pipeline import Pipeline


@dataclass
class ReplaySummary:
    """What a replay saw and found."""

    messages: int = 0
    wall_s: float = 0.0
    vehicles: dict[int, dict[str, Any]] = field(default_factory=dict)
    #: What was wrong with the file that was read anyway, as the readers' Damage notes' `to_dict()`
    #: (kind "truncated", "unfinished", "damaged" or "lost_channel", byte offsets, a one-line "message");
    #: empty for a whole file.
    damage: list[dict[str, Any]] = field(default_factory=list)

    @classmethod
    def of(cls, pipeline: Pipeline, messages: int, wall_s: float) -> ReplaySummary:
        """The summary of a pipeline's vehicles after `messages` messages and `wall_s` s."""
        summary = cls(messages, wall_s)
        for sysid, state in pipeline.vehicles.items():
            span = 0.0 if state.first_t is None else state.last_t - state.first_t
            summary.vehicles[sysid] = {
                "flight_s": round(span, 3), "ticks": state.ticks, "on_ground": state.on_ground,
                "classified": state.classified,
                "not_applicable": pipeline.applicability(state),
                "events": [e.to_dict() for e in state.events]}
        return summary

    def faults_found(self) -> list[tuple[int, str, float]]:
        """(sysid, sensor, t) of every fault_detected event."""
        return [(sysid, e["fault"], e["t"]) for sysid, v in self.vehicles.items() for e in v["events"]
                if e["event"] == EventKind.FAULT_DETECTED.value]

    def warnings(self) -> list[str]:
        """One line per damage note of the file, per vehicle the model does not apply to, and for a file
        with no vehicle."""
        notes = [d["message"] for d in self.damage]
        if not self.vehicles:
            return [*notes, "no vehicle sent ATTITUDE: nothing to check"]
        return notes + [f"sysid {s}: model does not apply: {v['not_applicable']}; no fault can be raised"
                        for s, v in self.vehicles.items() if v["not_applicable"]]

    def to_dict(self) -> dict[str, Any]:
        """The summary as JSON-able data."""
        return {"messages": self.messages, "wall_s": round(self.wall_s, 3),
                "vehicles": {str(k): v for k, v in self.vehicles.items()},
                "faults_found": [{"sysid": s, "fault": f, "t": t} for s, f, t in self.faults_found()],
                "damage": self.damage}

    def table(self) -> str:
        """The summary as a small table: flight time, ticks, those on the ground and those the model ran on
        (residuals and, with a classifier, a class: the JSON's `classified`), faults found, messages."""
        lines = [f"{'sysid':>5}  {'flight s':>9}  {'ticks':>7}  {'on ground':>9}  {'modelled':>8}  faults found"]
        for sysid, v in self.vehicles.items():
            found = ", ".join(f"{f} at {t:.1f} s" for s, f, t in self.faults_found() if s == sysid)
            status = found or ("none" if not v["not_applicable"] else f"model does not apply: {v['not_applicable']}")
            lines.append(f"{sysid:>5}  {v['flight_s']:>9.1f}  {v['ticks']:>7}  {v['on_ground']:>9}  "
                         f"{v['classified']:>8}  {status}")
        lines.append(f"{self.messages} messages in {self.wall_s:.2f} s")
        return "\n".join(lines)
