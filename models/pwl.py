"""Piecewise-linear static maps: the input and output nonlinearities of the Hammerstein-Wiener model.

A map is a set of breakpoints x_0 < ... < x_{n-1} with values v_i; between breakpoints it
interpolates linearly and outside them it extends the end segments (so it never saturates on data
slightly beyond what it was fitted on). The identity map has v_i = x_i.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ModelFileError

#: Breakpoints per map, as the paper.
N_BREAKPOINTS = 10


@dataclass
class PiecewiseLinear:
    """y = f(x) through (x_i, v_i) with linear extension beyond the end breakpoints."""

    x: np.ndarray
    v: np.ndarray

    def __post_init__(self) -> None:
        self.x = np.asarray(self.x, float)
        self.v = np.asarray(self.v, float)
        if self.x.ndim != 1 or self.x.shape != self.v.shape or self.x.size < 2:
            raise ModelFileError(f"piecewise-linear map needs >= 2 matching breakpoints, got {self.x.shape} "
                                 f"and {self.v.shape}")
        if not (np.all(np.isfinite(self.x)) and np.all(np.isfinite(self.v))):
            raise ModelFileError("piecewise-linear map has non-finite breakpoints or values")
        if np.any(np.diff(self.x) <= 0):
            raise ModelFileError("piecewise-linear breakpoints must be strictly increasing")

    @classmethod
    def identity(cls, data: np.ndarray, n: int = N_BREAKPOINTS) -> PiecewiseLinear:
        """The identity map with breakpoints at evenly spaced quantiles of `data`."""
        x = np.quantile(np.asarray(data, float), np.linspace(0.0, 1.0, n))
        x = _spread(x)
        return cls(x, x.copy())

    def __call__(self, data: np.ndarray) -> np.ndarray:
        return evaluate(self.x, self.v, np.asarray(data, float))

    @property
    def monotone(self) -> bool:
        """True when the map is strictly increasing (so it can be inverted)."""
        return bool(np.all(np.diff(self.v) > 0))

    def inverse(self, data: np.ndarray) -> np.ndarray:
        """x with f(x) = data; the map must be monotone."""
        return evaluate(self.v, self.x, np.asarray(data, float))


def evaluate(x: np.ndarray, v: np.ndarray, data: np.ndarray) -> np.ndarray:
    """The map through (x, v) at `data`, extending the end segments linearly."""
    out = np.interp(data, x, v)
    lo, hi = data < x[0], data > x[-1]
    if lo.any():
        out[lo] = v[0] + (data[lo] - x[0]) * (v[1] - v[0]) / (x[1] - x[0])
    if hi.any():
        out[hi] = v[-1] + (data[hi] - x[-1]) * (v[-1] - v[-2]) / (x[-1] - x[-2])
    return out


def _spread(x: np.ndarray) -> np.ndarray:
    """Breakpoints made strictly increasing (quantiles of data with repeated values are not)."""
    span = max(float(x[-1] - x[0]), 1e-6)
    if np.all(np.diff(x) > 1e-9 * span):
        return x
    return np.linspace(x[0], x[0] + span, x.size)
