"""Reference trajectories for the four controlled outputs (z, roll, pitch, yaw), with derivatives.

Every kind evaluates on an array of flight times and returns (ref, ref_dot), each of shape (n, 4),
so the whole flight's references are computed at once with numpy before the compiled loop runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

Vec4 = tuple[float, float, float, float]
ZERO4: Vec4 = (0.0, 0.0, 0.0, 0.0)

#: Number of sinusoids summed per axis by the `random` kind.
RANDOM_COMPONENTS = 8


class ReferenceKind(StrEnum):
    """The families of reference flight."""

    PAPER = "paper"  # the paper's eq. (26)
    SINES = "sines"  # offset + amplitude sin(2 pi t / period + phase)
    HOVER = "hover"  # constant offsets
    RANDOM = "random"  # smooth band-limited, from the seed
    STEPS = "steps"  # piecewise constant, [t, z, roll, pitch, yaw] rows


@dataclass(frozen=True)
class Reference:
    """One reference flight; which fields matter depends on `kind` (see ReferenceKind)."""

    kind: ReferenceKind
    amplitude: Vec4 = ZERO4
    period_s: Vec4 | None = None
    phase: Vec4 = ZERO4
    offset: Vec4 = ZERO4
    bandwidth_hz: Vec4 | None = None
    steps: tuple[tuple[float, float, float, float, float], ...] = ()

    def evaluate(self, t: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """References and their time derivatives at flight times t (seconds)."""
        t = np.asarray(t, dtype=np.float64)
        off = np.asarray(self.offset)
        if self.kind is ReferenceKind.PAPER:
            ref, dref = _paper(t)
            return ref + off, dref
        if self.kind is ReferenceKind.SINES:
            w = 2.0 * np.pi / np.asarray(self.period_s)
            arg = t[:, None] * w + np.asarray(self.phase)
            amp = np.asarray(self.amplitude)
            return off + amp * np.sin(arg), amp * w * np.cos(arg)
        if self.kind is ReferenceKind.HOVER:
            return np.broadcast_to(off, (t.size, 4)).copy(), np.zeros((t.size, 4))
        if self.kind is ReferenceKind.RANDOM:
            return _random(t, np.asarray(self.amplitude), np.asarray(self.bandwidth_hz), off, seed)
        return _steps(t, np.asarray(self.steps, dtype=np.float64))


def _paper(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (26): Z = A cos(t/20) sin(pi t/15), phi = A sin(t/25) sin(pi t/15),
    theta = A cos(t/15) sin(pi t/15), psi = A sin(t/15) cos(pi t/15), with A = 3 pi / 8."""
    a = 3.0 * math.pi / 8.0
    w = math.pi / 15.0
    s, c = np.sin(w * t), np.cos(w * t)
    ref = np.empty((t.size, 4))
    dref = np.empty((t.size, 4))
    ref[:, 0] = a * np.cos(t / 20) * s
    dref[:, 0] = a * (-np.sin(t / 20) / 20 * s + np.cos(t / 20) * w * c)
    ref[:, 1] = a * np.sin(t / 25) * s
    dref[:, 1] = a * (np.cos(t / 25) / 25 * s + np.sin(t / 25) * w * c)
    ref[:, 2] = a * np.cos(t / 15) * s
    dref[:, 2] = a * (-np.sin(t / 15) / 15 * s + np.cos(t / 15) * w * c)
    ref[:, 3] = a * np.sin(t / 15) * c
    dref[:, 3] = a * (np.cos(t / 15) / 15 * c - np.sin(t / 15) * w * s)
    return ref, dref


def _random(
    t: np.ndarray, amp: np.ndarray, bw: np.ndarray, off: np.ndarray, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """A sum of RANDOM_COMPONENTS sinusoids per axis with frequencies in [0.1 bw, bw] and random
    phases; the weights sum to one, so |ref - offset| never exceeds the amplitude."""
    rng = np.random.default_rng([seed, 0x5EF])
    k = RANDOM_COMPONENTS
    freq = rng.uniform(0.1, 1.0, size=(k, 4)) * bw  # Hz
    phase = rng.uniform(0.0, 2.0 * np.pi, size=(k, 4))
    weight = rng.uniform(0.5, 1.0, size=(k, 4))
    weight /= weight.sum(axis=0)
    w = 2.0 * np.pi * freq
    arg = t[:, None, None] * w + phase  # (n, k, 4)
    ref = off + amp * np.einsum("nka,ka->na", np.sin(arg), weight)
    dref = amp * np.einsum("nka,ka->na", np.cos(arg), weight * w)
    return ref, dref


def _steps(t: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hold each row's values from its time on (the first row's before it); derivative zero."""
    idx = np.searchsorted(rows[:, 0], t, side="right") - 1
    return rows[np.clip(idx, 0, None), 1:].copy(), np.zeros((t.size, 4))
