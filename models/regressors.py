"""Physically informed input maps: what each output's dynamics are driven by, from telemetry alone.

The paper drives its HW model with the four raw control inputs; the channels are double
integrators whose accelerations depend on the attitude (thrust is tilted) and on the body rates
(gyroscopic and inertial coupling), so raw inputs leave a mean-acceleration error that integrates
into metres. Here each output gets the regressors its Newton-Euler equation names, formed from the
interval-mean inputs of tick k and the measured attitude and gyro at ticks k-1 and k:

    z     : u_z / mean(1/(cos phi cos theta))   (thrust along the vertical; exact when the
            controller's u_z cos phi cos theta is constant over the interval; the mean is taken
            by Simpson's rule over the attitude interpolated between ticks with a cubic Hermite
            that matches the Euler rates from the gyro at both ends)
    roll  : u_phi, q r, q Omega~                (Omega~ = u_psi / sqrt(u_z) ~ -2 d sqrt(b) Omega:
    pitch : u_theta, p r, p Omega~               the rotor-speed sum of the gyroscopic term)
    yaw   : u_psi, p q
with p, q, r the gyro's interval means (what an IMU's delta-angle integrator reports). Every linear block also carries a
constant (gravity for z, trims for the angles).

The same row kernel also gives the kinematic signals the residuals compare against: the Euler
angle rates from the gyro at tick k and the vertical acceleration from the accelerometer.
One compiled kernel per row serves both the batch (training) and the streaming (live) paths.
"""

from __future__ import annotations

import math

import numpy as np

from quadfdi.core.jit import kernel

from .flight import Flight

#: Regressor names per output; columns COLUMNS[j]:COLUMNS[j+1] of the packed regressor row.
NAMES: tuple[tuple[str, ...], ...] = (
    ("thrust_vertical",),
    ("u_phi", "q_r", "q_omega"),
    ("u_theta", "p_r", "p_omega"),
    ("u_psi", "p_q"),
)
COLUMNS = np.cumsum([0] + [len(n) for n in NAMES])
N_REGRESSORS = int(COLUMNS[-1])
MIN_COS = 0.1
SIMPSON_POINTS = 9
GRAVITY = 9.81


@kernel
def euler_rates(phi, theta, p, q, r, out):
    """Euler angle rates from the gyro. The simulator flies the paper's eq. (4), whose attitude
    states are Euler angles driven directly by the body-rate equations (phi' = p, theta' = q,
    psi' = r: the small-angle kinematics), so its gyro reports the Euler rates themselves."""
    out[0] = p
    out[1] = q
    out[2] = r


@kernel
def regressor_row(y0, y1, g0, g1, u, f, dt, w, rate, rate0):
    """Regressors w (N_REGRESSORS) for the interval from tick 0 to tick 1, the interval's mean Euler
    rates into `rate` (rate0: scratch), and the vertical acceleration (m/s^2, up) from the mean
    specific force f over the interval, which it returns. g0, g1: the gyro's interval means."""
    # the gyro reports interval means: g1 over this interval, g0 over the previous one, so the rate
    # at tick 0 is about their average and at tick 1 about g1 + (g1 - g0) / 2
    euler_rates(y0[1], y0[2], 0.5 * (g0[0] + g1[0]), 0.5 * (g0[1] + g1[1]), 0.5 * (g0[2] + g1[2]), rate0)
    euler_rates(y1[1], y1[2], 1.5 * g1[0] - 0.5 * g0[0], 1.5 * g1[1] - 0.5 * g0[1], 1.5 * g1[2] - 0.5 * g0[2],
                rate)
    total, wsum = 0.0, 0.0
    for i in range(SIMPSON_POINTS):
        s = i / (SIMPSON_POINTS - 1)
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
        phi = h00 * y0[1] + h10 * dt * rate0[0] + h01 * y1[1] + h11 * dt * rate[0]
        theta = h00 * y0[2] + h10 * dt * rate0[1] + h01 * y1[2] + h11 * dt * rate[1]
        weight = 1.0 if i == 0 or i == SIMPSON_POINTS - 1 else (4.0 if i % 2 == 1 else 2.0)
        total += weight / max(math.cos(phi) * math.cos(theta), MIN_COS)
        wsum += weight
    p, q, r = g1[0], g1[1], g1[2]
    omega = u[3] / math.sqrt(max(u[0], 1e-3))
    w[0] = u[0] * wsum / total
    w[1], w[2], w[3] = u[1], q * r, q * omega
    w[4], w[5], w[6] = u[2], p * r, p * omega
    w[7], w[8] = u[3], p * q
    euler_rates(y1[1], y1[2], g1[0], g1[1], g1[2], rate)  # the interval's mean Euler rates
    # vertical (up) component of R f, minus gravity. The body-z force (thrust) is tilted like the
    # thrust regressor (its interval mean over the mean of 1/(cos phi cos theta)); the small body-x/y
    # forces (drag, gusts) at the interval's mean attitude.
    phi, theta = 0.5 * (y0[1] + y1[1]), 0.5 * (y0[2] + y1[2])
    down = -math.sin(theta) * f[0] + math.cos(theta) * math.sin(phi) * f[1] + f[2] * wsum / total
    return -down - GRAVITY


@kernel
def regressor_rows(y, g, u, f, reset, dt, w, rates, up):
    """regressor_row for every tick of a flight (a reset tick is its own predecessor)."""
    scratch = np.empty(3)
    for k in range(y.shape[0]):
        prev = k if (k == 0 or reset[k]) else k - 1
        up[k] = regressor_row(y[prev], y[k], g[prev], g[k], u[k], f[k], dt, w[k], rates[k], scratch)


def signals(flight: Flight) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(regressors (N, N_REGRESSORS), Euler rates (N, 3), vertical acceleration (N,)) of a flight."""
    n = flight.n
    w, rates, up = np.empty((n, N_REGRESSORS)), np.empty((n, 3)), np.empty(n)
    dt = 1.0 / flight.rate_hz if n > 1 else 0.1
    regressor_rows(flight.y, flight.gyro, flight.u, flight.accel, flight.reset, dt, w, rates, up)
    return w, rates, up


def regressors(flight: Flight) -> list[np.ndarray]:
    """Per output an (N, M_j) array of its regressors."""
    w = signals(flight)[0]
    return [w[:, COLUMNS[j]:COLUMNS[j + 1]] for j in range(len(NAMES))]
