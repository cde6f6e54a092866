"""A flight as the model stage sees it: aligned arrays of ticks (what telemetry carries, no truth).

Built from a stream of Ticks (replay, live) or straight from a simulated FlightLog (training, where
the values are rounded to float32 as MAVLink carries them), so identification, training and
detection all read the same fields. The log is taken by what it carries (SimulatedTelemetry): the
runtime does not import the simulator.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .tick import Tick

_NAN4, _NAN2 = np.full(4, np.nan), np.full(2, np.nan)


class SimulatedTelemetry(Protocol):
    """What a simulated flight's log (quadfdi.sim.run.FlightLog) carries that a Flight is made of."""

    t: np.ndarray  # (N,) flight time, s
    y_meas: np.ndarray  # (N, 4) measured outputs
    gyro: np.ndarray  # (N, 3)
    accel: np.ndarray  # (N, 3)
    u: np.ndarray  # (N, 4) applied inputs, interval means

    @property
    def n(self) -> int:
        """Number of samples."""
        ...


@dataclass
class Flight:
    """One vehicle's ticks as arrays; channel orders as Tick (outputs z, roll, pitch, yaw)."""

    t: np.ndarray  # (N,) flight time, s
    y: np.ndarray  # (N, 4) measured outputs, yaw unwrapped
    gyro: np.ndarray  # (N, 3) body rates p, q, r
    accel: np.ndarray  # (N, 3) specific force, FRD body (NaN where none)
    u: np.ndarray  # (N, 4) u_z, u_phi, u_theta, u_psi interval means (NaN where none)
    reset: np.ndarray  # (N,) bool: model state restarts at this tick
    compass: np.ndarray | None = None  # (N, 4) compass reading and its age (Tick.compass); None: NaN, none sent
    gps: np.ndarray | None = None  # (N, 2) GPS altitude and its age (Tick.gps); None: NaN, none sent

    def __post_init__(self) -> None:
        if self.compass is None:
            self.compass = np.full((self.t.size, 4), np.nan)
        if self.gps is None:
            self.gps = np.full((self.t.size, 2), np.nan)

    @property
    def n(self) -> int:
        """Number of ticks."""
        return int(self.t.size)

    @property
    def rate_hz(self) -> float:
        """Median tick rate."""
        return float(1.0 / np.median(np.diff(self.t))) if self.n > 1 else 0.0

    def slice(self, start: int, stop: int) -> Flight:
        """Ticks start..stop-1 as a flight of their own (its first tick restarts the state)."""
        reset = self.reset[start:stop].copy()
        if reset.size:
            reset[0] = True
        return Flight(self.t[start:stop], self.y[start:stop], self.gyro[start:stop], self.accel[start:stop],
                      self.u[start:stop], reset, self.compass[start:stop], self.gps[start:stop])

    @classmethod
    def concat(cls, flights: list[Flight]) -> Flight:
        """Several flights end to end as one; each one's first tick restarts the state."""
        if not flights:
            return cls.from_ticks([])
        parts = [f.slice(0, f.n) for f in flights]
        return cls(*(np.concatenate([getattr(f, name) for f in parts])
                     for name in ("t", "y", "gyro", "accel", "u", "reset", "compass", "gps")))

    @classmethod
    def from_log(cls, log: SimulatedTelemetry) -> Flight:
        """The telemetry of a simulated flight, at MAVLink's float32 precision."""
        def f32(a: np.ndarray) -> np.ndarray:
            return a.astype(np.float32).astype(np.float64)
        reset = np.zeros(log.n, bool)
        reset[0] = True
        return cls(log.t.copy(), f32(log.y_meas), f32(log.gyro), f32(log.accel), f32(log.u), reset)

    @classmethod
    def from_ticks(cls, ticks: Iterable[Tick]) -> Flight:
        """Stack one vehicle's ticks."""
        ticks = list(ticks)
        if not ticks:
            empty = np.zeros((0, 4))
            return cls(np.zeros(0), empty, np.zeros((0, 3)), np.zeros((0, 3)), empty, np.zeros(0, bool))
        return cls(np.array([k.t for k in ticks]), np.array([k.y for k in ticks]),
                   np.array([k.gyro for k in ticks]), np.array([k.accel for k in ticks]),
                   np.array([k.u for k in ticks]), np.array([k.reset for k in ticks]),
                   np.array([_NAN4 if k.compass is None else k.compass for k in ticks]),
                   np.array([_NAN2 if k.gps is None else k.gps for k in ticks]))
