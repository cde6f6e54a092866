"""Random processes for the compiled loop: independent seeded normal streams and Gauss-Markov wind.

Each purpose (sensor noise, gyro, accelerometer, wind, each noise fault) draws from its own stream,
so adding a fault to a scenario never changes the wind or the noise that the same seed gives.
"""

from __future__ import annotations

import math

import numpy as np

from quadfdi.core.jit import kernel

# Stream numbers; noise faults use STREAM_FAULT0 + their index in the scenario.
(STREAM_SENSORS, STREAM_GYRO, STREAM_ACCEL, STREAM_ACCEL_REPORT, STREAM_WIND, STREAM_GYRO_REPORT,
 STREAM_FAULT0) = range(7)

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)


def streams(seed: int, n: int) -> np.ndarray:
    """Initial states of n independent streams derived from one seed (numpy SeedSequence)."""
    return np.random.SeedSequence(seed).generate_state(n, dtype=np.uint64)


@kernel
def _next(state, k):
    """splitmix64: the next 64 random bits of stream k."""
    state[k] += _GOLDEN
    z = state[k]
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


@kernel
def normal(state, k):
    """One standard normal from stream k (Box-Muller)."""
    u1 = (float(_next(state, k) >> np.uint64(11)) + 1.0) / 9007199254740992.0  # (0, 1]
    u2 = float(_next(state, k) >> np.uint64(11)) / 9007199254740992.0  # [0, 1)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@kernel
def gauss_markov_step(w, std, decay, state):
    """Advance wind [F_n, F_e, F_d, tau_x, tau_y, tau_z] one step of a first-order Gauss-Markov
    process with stationary std (forces std[0], torques std[1]) and per-step decay exp(-dt / tau)."""
    kick = math.sqrt(max(1.0 - decay * decay, 0.0))
    for i in range(6):
        s = std[0] if i < 3 else std[1]
        w[i] = decay * w[i] + kick * s * normal(state, STREAM_WIND)
