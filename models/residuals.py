"""Residual features per tick: what the classifier sees.

Every residual compares a measured output with a prediction made from an independent signal:

- HW horizon residuals: the Hammerstein-Wiener block's state is fitted to the measurements of a
  window that ends W s ago (least squares on its two initial values and a constant disturbance,
  so neither sensor noise nor a gust sets the velocity), the model then runs forward on the
  inputs, and y - y_hat is averaged over the last M s. Free-run prediction cannot stay on track
  in wind; a short horizon can.
- Kinematic residuals: the same window fit (with a constant rate or acceleration bias) and forward
  run with the measured angle against the integrated Euler rates from the gyro (0.5-3 s; almost
  immune to wind), and the altitude against the doubly integrated accelerometer (the vertical
  rate sensor that the altitude lacks; 3-5 s windows average the altitude noise down; the bias
  term keeps an attitude error, which tilts the accelerometer's vertical, from reading as an
  altitude fault).
- Altitude step scan: a generalised likelihood-ratio test for a step in z minus the doubly
  integrated accelerometer at any tick of the last SCAN_S s (after the level, rate, acceleration
  bias and, each within its bound, the impulsive ticks' steps are fitted), as the t statistic of
  the best step. It sees a step for the first 5 s after its onset (onsets in the window's first
  second are not scored; the accel windows see it only until their fit window reaches it), and
  its own noise estimate scales it.
- Activity: log10 RMS over 1 s of the tick-to-tick change of the gyro rates and vertical acceleration
  (the kinematic residuals are least exact in hard manoeuvres; this tells the classifier when).
- Noise level: log10 RMS over 2 s of the one-step kinematic innovation (pure sensor noise when healthy).
- Stuck: fraction of the last second whose samples repeat the previous value exactly.
- Tilt: mean of 1/(cos phi cos theta) - 1 over the last second (at large tilt, angle noise enters
  the vertical acceleration, so the accelerometer residual is less exact there).
- Compass (models from logs that carry one): the yaw against the compass's heading, tilt-compensated with
  the attitude at the reading's time (its age, plus the vehicle's compass lag, back along the gyro rates).
  Their difference is a constant when healthy (declination, mounting); a window fit of it and the mean of
  the last M s against that, as for the kinematic windows. A faulty compass moves the heading at once and
  the estimate's yaw only in part (an estimator fusing it), so this sees what the yaw alone shows late.
- GPS height (models from logs that carry a 3D fix): the altitude, taken back to the GPS reading's time, against
  the GPS altitude; their difference is a constant when healthy (the barometer's reference), and windows of 3
  and 8 s see a barometer that drifts away, which an estimator flying by it and the accelerometer do not.

The same compiled kernels run over a whole flight (training, evaluation) and tick by tick over
ring buffers (live): `flight_features` and `ResidualGenerator` give identical numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadfdi.core.jit import kernel
from quadfdi.core.names import OUTPUTS

from .flight import Flight
from .hammerstein_wiener import HammersteinWiener
from .regressors import COLUMNS, N_REGRESSORS, regressor_row
from .tick import Tick


@dataclass(frozen=True)
class Horizon:
    """A window fit of L s ending W s before the tick, residual averaged over the last M s."""

    fit_s: float
    ahead_s: float
    mean_s: float
    bias: bool = True  # fit a constant disturbance too (robust to bias and wind, blind to drift)

    def samples(self, rate_hz: float) -> tuple[int, int, int, int]:
        """(nfit, h, m, bias) in ticks at `rate_hz`."""
        h = max(1, round(self.ahead_s * rate_hz))
        return max(2, round(self.fit_s * rate_hz)), h, min(h, max(1, round(self.mean_s * rate_hz))), int(self.bias)

    def name(self, kind: str, output: str) -> str:
        """Feature name, e.g. gyro1.5_roll; `raw` marks a window fit without the bias term."""
        return f"{kind}{self.ahead_s:g}{'' if self.bias else 'raw'}_{output}"


HW_HORIZONS = (Horizon(1.0, 0.3, 0.1), Horizon(1.0, 1.0, 0.5))
# Kinematic windows with the bias term are immune to sensor biases and to another sensor's
# fault leaking in (an attitude error tilts the accelerometer's vertical: without the bias term
# an angle fault raises the altitude residual for as long as the vehicle is tilted); the `raw`
# gyro window, without it, sees slow drifts.
# The last, 8 s ahead without the bias term, sees an attitude estimator that drifts off over seconds (a real
# autopilot's EKF taking in a biased accelerometer or gyro); it needs the most history (LONG_FEATURES).
GYRO_HORIZONS = (Horizon(0.5, 0.5, 0.3), Horizon(1.0, 1.5, 0.8), Horizon(1.0, 3.0, 1.5),
                 Horizon(2.0, 3.0, 1.0, bias=False), Horizon(2.0, 8.0, 2.0, bias=False))
ACCEL_HORIZONS = (Horizon(3.0, 0.2, 0.2), Horizon(5.0, 1.0, 1.0), Horizon(5.0, 2.0, 1.5))
#: Compass windows (their constant is the healthy difference of heading and yaw; the 8 s one sees slow ramps).
COMPASS_HORIZONS = (Horizon(2.0, 0.5, 0.3), Horizon(2.0, 1.5, 0.8), Horizon(3.0, 3.0, 1.5), Horizon(2.0, 8.0, 2.0))
#: GPS height windows (their constant: the altimeter's reference against mean sea level).
GPS_HORIZONS = (Horizon(2.0, 3.0, 1.5), Horizon(2.0, 8.0, 2.0))
N_HW, N_GYRO, N_ACCEL = len(HW_HORIZONS), len(GYRO_HORIZONS), len(ACCEL_HORIZONS)
N_COMPASS = len(COMPASS_HORIZONS)
NOISE_S, STUCK_S = 2.0, 1.0
#: An interval whose acceleration may have moved the vehicle this much (m) more or less than its
#: mean says is an impulsive one: the accelerometer windows fit a position step there (or, after
#: the fit window, discount its bound).
STEP_TOL_M = 0.002
MAX_STEPS = 6
#: The altitude step scan: a window of SCAN_S s, candidate onsets at least SCAN_MIN_S after its
#: start, and at most SCAN_MAX_STEPS impulsive ticks fitted (more, and it reports 0: blind). Its
#: noise estimate is at least SCAN_NOISE_FLOOR_M (m): no altimeter is better, and a noise-free
#: simulation would otherwise turn the float32 rounding of MAVLink into huge t statistics.
SCAN_S, SCAN_MIN_S, SCAN_MAX_STEPS = 6.0, 1.0, 9
SCAN_NOISE_FLOOR_M = 0.002
COLUMNS_ARR = np.asarray(COLUMNS, np.int64)
#: Activity and noise levels are reported as log10(LOG_FLOOR + RMS): they span decades, and a
#: manoeuvre or a noise fault far beyond training should not drive the classifier's tanh units
#: into extrapolation.
LOG_FLOOR = 1e-4
ANGLES = OUTPUTS[1:]
_NO_COMPASS, _NO_GPS = np.full(4, np.nan), np.full(2, np.nan)

#: Feature names in order; the first four are the residuals at the shortest HW horizon.
FEATURES: tuple[str, ...] = (
    *(h.name("hw", o) for h in HW_HORIZONS for o in OUTPUTS),
    *(h.name("gyro", o) for h in GYRO_HORIZONS for o in ANGLES),
    *(h.name("accel", "z") for h in ACCEL_HORIZONS),
    "stepscan_z",
    *(f"activity_{o}" for o in OUTPUTS),
    *(f"noise_{o}" for o in OUTPUTS),
    *(f"stuck_{o}" for o in OUTPUTS),
    "tilt",
    *(h.name("compass", "yaw") for h in COMPASS_HORIZONS),
    *(h.name("gps", "z") for h in GPS_HORIZONS),
)
N_FEATURES = len(FEATURES)
#: The features that need more history than the others: a model without them keeps the shorter warm-up.
LONG_FEATURES: tuple[str, ...] = tuple(GYRO_HORIZONS[-1].name("gyro", o) for o in ANGLES)
#: The compass features: only a model whose training logs carry a compass uses them.
COMPASS_FEATURES: tuple[str, ...] = tuple(h.name("compass", "yaw") for h in COMPASS_HORIZONS)
#: The GPS height features: only a model whose training logs carry a GPS altitude uses them.
GPS_FEATURES: tuple[str, ...] = tuple(h.name("gps", "z") for h in GPS_HORIZONS)
#: Every feature but the long, compass and GPS ones (the simulator's default model's inputs).
BASE_FEATURES: tuple[str, ...] = tuple(f for f in FEATURES if f not in LONG_FEATURES + COMPASS_FEATURES + GPS_FEATURES)


def _specs(rate_hz: float) -> np.ndarray:
    """(n, 4) int array of (nfit, h, m, bias): HW horizons, then gyro, accel, compass and GPS horizons."""
    return np.array([h.samples(rate_hz) for h in (*HW_HORIZONS, *GYRO_HORIZONS, *ACCEL_HORIZONS, *COMPASS_HORIZONS,
                                                  *GPS_HORIZONS)], np.int64)


def feature_needs(rate_hz: float) -> np.ndarray:
    """(N_FEATURES,) ticks of clean history each feature needs before it is defined (NaN before)."""
    specs = _specs(rate_hz)
    horizon = specs[:, 0] + specs[:, 1] + 2
    per = [int(horizon[i]) for i in range(N_HW) for _ in OUTPUTS]
    per += [int(horizon[N_HW + i]) for i in range(N_GYRO) for _ in ANGLES]
    per += [int(horizon[N_HW + N_GYRO + i]) for i in range(N_ACCEL)]
    per += [_scan(rate_hz)[0] + 2] + [round(NOISE_S * rate_hz) + 2] * (3 * len(OUTPUTS) + 1)
    per += [int(horizon[N_HW + N_GYRO + N_ACCEL + i]) for i in range(N_COMPASS + len(GPS_HORIZONS))]
    return np.array(per, np.int64)


def history_needed(rate_hz: float, features: tuple[str, ...] = BASE_FEATURES) -> int:
    """Ticks of clean history before every one of `features` is defined (by default all but the long ones)."""
    needs = feature_needs(rate_hz)
    return int(max(needs[FEATURES.index(f)] for f in features))


def _scan(rate_hz: float) -> tuple[int, int]:
    """(window, first candidate) of the step scan in ticks at `rate_hz`."""
    return max(8, round(SCAN_S * rate_hz)), max(2, round(SCAN_MIN_S * rate_hz))


@kernel
def pwl(x, v, s):
    """Piecewise-linear map through (x, v) at scalar s, end segments extended."""
    n = x.size
    i = 0
    if s >= x[n - 1]:
        i = n - 2
    elif s > x[0]:
        lo, hi = 0, n - 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if x[mid] <= s:
                lo = mid
            else:
                hi = mid
        i = lo
    return v[i] + (s - x[i]) * (v[i + 1] - v[i]) / (x[i + 1] - x[i])


@kernel
def prepare_row(y0, y1, g0, g1, u, f, dt, in_x, in_v, out_x, out_v, x_row, v_row, rate_row, scratch, w):
    """One tick's model inputs: mapped regressors x_row, output-map-inverted outputs v_row, Euler
    rates rate_row; returns the vertical acceleration."""
    up = regressor_row(y0, y1, g0, g1, u, f, dt, w, rate_row, scratch)
    for i in range(w.size):
        x_row[i] = pwl(in_x[i], in_v[i], w[i])
    for j in range(4):
        v_row[j] = pwl(out_v[j], out_x[j], y1[j])
    return up


@kernel
def _solve(g, r, n, out):
    """The n x n (n <= 3) system g x = r into out, by Gaussian elimination with partial pivoting
    (in place on g and r: scratch arrays)."""
    for col in range(n):
        piv = col
        for row in range(col + 1, n):
            if abs(g[row, col]) > abs(g[piv, col]):
                piv = row
        if piv != col:
            for q in range(n):
                g[col, q], g[piv, q] = g[piv, q], g[col, q]
            r[col], r[piv] = r[piv], r[col]
        for row in range(col + 1, n):
            f = g[row, col] / g[col, col]
            for q in range(col, n):
                g[row, q] -= f * g[col, q]
            r[row] -= f * r[col]
    for row in range(n - 1, -1, -1):
        acc = r[row]
        for q in range(row + 1, n):
            acc -= g[row, q] * out[q]
        out[row] = acc / g[row, row]


@kernel
def _column(na, p):
    """Basis column of fitted parameter p: (v[s-1], v[s-2], disturbance) or (v[s-1], disturbance)."""
    if na == 2:
        return p + 1
    return 1 if p == 0 else 3


@kernel
def window_residual(y, v, x, c0, c1, a, b, c, k, nfit, h, m, na, bias, out_x, out_v, mapped, work, gram, rhs, coef):
    """Mean over ticks k-m+1..k of y - prediction. The prediction runs F(q) v = B(q) x + c + d
    (F = (1 - q^-1)(1 - a q^-1) for na = 2, 1 - q^-1 for na = 1; B over columns c0:c1 of x) from
    tick s = k-h-nfit, with its na initial values and (with `bias`) a constant disturbance d
    fitted by least squares to v over s..k-h. The disturbance absorbs what the inputs do not explain and is nearly
    constant over seconds: wind for the HW blocks, a gyro bias, or the vertical-acceleration bias
    that an attitude error leaves in the accelerometer channel (so an angle fault does not read as
    an altitude fault). With `mapped`, v = h^-1(y) and the prediction goes back through h."""
    s = k - h - nfit
    n = h + nfit + 1
    nb = na + (1 if bias else 0)
    basis = work  # rows 0..n+1: forced; v[s-1] = 1; v[s-2] = 1 (na = 2); unit disturbance
    for i in range(n + 2):
        for q in range(4):
            basis[i, q] = 0.0
    basis[1, 1] = 1.0
    if na == 2:
        basis[0, 2] = 1.0
    for i in range(n):
        kk = s + i
        acc = c
        for col in range(c0, c1):
            acc += b[col, 0] * x[kk, col] + b[col, 1] * x[kk - 1, col]
        if na == 2:
            for q in range(3):
                basis[i + 2, q] = (1.0 + a) * basis[i + 1, q] - a * basis[i, q]
            basis[i + 2, 3] = (1.0 + a) * basis[i + 1, 3] - a * basis[i, 3] + 1.0
        else:
            basis[i + 2, 0] = basis[i + 1, 0]
            basis[i + 2, 1] = basis[i + 1, 1]
            basis[i + 2, 3] = basis[i + 1, 3] + 1.0
        basis[i + 2, 0] += acc
    for p in range(3):
        rhs[p] = 0.0
        coef[p] = 0.0
        for q in range(3):
            gram[p, q] = 0.0
    for i in range(nfit + 1):
        d = v[s + i] - basis[i + 2, 0]
        for p in range(nb):
            bp = basis[i + 2, _column(na, p)]
            rhs[p] += bp * d
            for q in range(nb):
                gram[p, q] += bp * basis[i + 2, _column(na, q)]
    _solve(gram, rhs, nb, coef)
    total = 0.0
    for i in range(n - m, n):
        pred = basis[i + 2, 0]
        for p in range(nb):
            pred += coef[p] * basis[i + 2, _column(na, p)]
        total += y[s + i] - (pwl(out_x, out_v, pred) if mapped else pred)
    return total / m


@kernel
def compass_offset(y, rate, c, lag):
    """Yaw minus the compass heading (rad, wrapped to +-pi) at the compass reading's time: its age c[3] plus
    `lag` s before the tick, the attitude taken back there along the Euler rates; NaN without a reading."""
    tau = c[3] + lag
    if not (math.isfinite(tau) and math.isfinite(c[0] + c[1] + c[2])):
        return np.nan
    roll, pitch = y[1] - tau * rate[0], y[2] - tau * rate[1]
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    xh = c[0] * cp + c[1] * sr * sp + c[2] * cr * sp  # the field levelled: FRD body -> heading frame
    yh = c[1] * cr - c[2] * sr
    if xh == 0.0 and yh == 0.0:
        return np.nan
    d = y[3] - tau * rate[2] + math.atan2(yh, xh)  # the heading is -atan2(yh, xh)
    return (d + math.pi) % (2.0 * math.pi) - math.pi


@kernel
def height_offset(y, k, run, gps, lag, dt):
    """The altitude at the GPS reading's time (its age gps[1] plus `lag` s before tick k, linear between ticks, within
    the `run` ticks of clean history up to k) minus the GPS altitude gps[0]; NaN without a reading or that history."""
    tau = gps[1] + lag
    if not (math.isfinite(tau) and math.isfinite(gps[0])) or tau < 0.0:
        return np.nan
    back = tau / dt
    i = int(back)
    if i + 1 >= run:
        return np.nan
    frac = back - i
    return (1.0 - frac) * y[k - i, 0] + frac * y[k - i - 1, 0] - gps[0]


@kernel
def offset_residual(dc, k, nfit, h, m, period):
    """Mean over ticks k-m+1..k of an offset (compass, GPS height) minus its mean over the fit window s..k-h
    (s = k-h-nfit), each taken against the window's first value (wrapped to +-period/2 where period > 0: the offset
    is small, its level is not); 0.0, no evidence, where either has values on fewer than half its ticks."""
    s = k - h - nfit
    ref = np.nan
    fit, n_fit, recent, n_recent = 0.0, 0, 0.0, 0
    for kk in range(s, k + 1):
        if dc[kk] != dc[kk]:
            continue
        if ref != ref:
            ref = dc[kk]
        d = dc[kk] - ref
        if period > 0.0:
            d = (d + 0.5 * period) % period - 0.5 * period
        if kk <= k - h:
            fit += d
            n_fit += 1
        if kk > k - m:
            recent += d
            n_recent += 1
    if 2 * n_fit < nfit + 1 or 2 * n_recent < m:
        return 0.0
    return recent / n_recent - fit / n_fit


@kernel
def impulse_bound(up, kk, k, dt):
    """How far (m) the vehicle may have moved more or less than the interval means of the vertical
    acceleration say, around tick kk (k: the newest tick): dt^2/8 times the sharpest change next to it."""
    jump = abs(up[kk] - up[kk - 1])
    if kk < k:
        jump = max(jump, abs(up[kk + 1] - up[kk]))
    return 0.125 * dt * dt * jump


@kernel
def accel_residual(y, up, k, nfit, h, m, bias, dt, gram, rhs, coef, steps):
    """Mean over ticks k-m+1..k of z minus its doubly integrated vertical acceleration, after a window
    fit over s..k-h (s = k-h-nfit) of the initial level and rate, a constant acceleration bias (with
    `bias`) and a position step at each impulsive tick of the fit window. The IMU reports interval
    means, so where the acceleration changes sharply within an interval the position change is
    uncertain by up to dt^2/8 times that change, and the doubly integrated accelerometer then carries
    a step that a faulty altimeter would also make. Steps in the fit window are fitted away; the
    bounds of those after it (and of any beyond MAX_STEPS) are taken off the residual's magnitude,
    so what remains is what no such step can explain."""
    s = k - h - nfit
    n = h + nfit + 1
    n_steps = 0
    unexplained = 0.0
    for i in range(1, n):
        bound = impulse_bound(up, s + i, k, dt)
        if bound > STEP_TOL_M:
            if i > nfit or n_steps == MAX_STEPS:
                unexplained += bound
            else:
                steps[n_steps] = i
                n_steps += 1
    nb = 2 + bias + n_steps
    for p in range(nb):
        rhs[p] = 0.0
        for q in range(nb):
            gram[p, q] = 0.0
    col = np.empty(nb)
    forced, prev, prev2 = 0.0, 0.0, 0.0  # doubly integrated acceleration from zero initial values
    total = 0.0
    for i in range(n):
        kk = s + i
        forced = 2.0 * prev - prev2 + 0.5 * dt * dt * (up[kk] + up[kk - 1])
        prev2, prev = prev, forced
        col[0], col[1] = 1.0, float(i)
        if bias:
            col[2] = 0.5 * (i + 1) * (i + 2)  # response to a unit constant disturbance
        for q in range(n_steps):
            col[2 + bias + q] = 1.0 if i >= steps[q] else 0.0
        if i <= nfit:
            d = y[kk] - forced
            for p in range(nb):
                rhs[p] += col[p] * d
                for q in range(nb):
                    gram[p, q] += col[p] * col[q]
            if i == nfit:
                _solve(gram, rhs, nb, coef)
        elif i >= n - m:
            pred = forced
            for p in range(nb):
                pred += coef[p] * col[p]
            total += y[kk] - pred
    r = total / m
    return math.copysign(max(0.0, abs(r) - unexplained), r)


@kernel
def step_scan(y, up, k, n, jmin, dt, basis, e, scratch):
    """Signed t statistic of the best single step in z minus the doubly integrated acceleration over
    ticks k-n+1..k, at an onset jmin..n-1 ticks into the window, after least squares on the level,
    rate, a constant acceleration bias and a step at every impulsive tick (see accel_residual).
    Those impulsive steps are not free: each has a prior N(0, (bound / sqrt 3)^2), the spread of
    an error uniform within its bound, as a pseudo-observation row of weight sigma sqrt 3 / bound
    (sigma: the altimeter noise, estimated robustly), so a 0.1 m altimeter step at a 2 cm impulse
    still shows (the controller reacts within the fault's own interval). `scratch` holds at least
    max(n, 3 + SCAN_MAX_STEPS) values.
    Gram-Schmidt on that basis leaves the residual e; a step at j then adds, per unit, the suffix of
    the step column orthogonal to the basis, so every candidate costs O(basis size). 0.0 where
    more than SCAN_MAX_STEPS impulsive ticks leave the scan blind."""
    s = k - n + 1
    rows = n + SCAN_MAX_STEPS
    forced, prev, prev2 = 0.0, 0.0, 0.0
    for i in range(n):
        kk = s + i
        forced = 2.0 * prev - prev2 + 0.5 * dt * dt * (up[kk] + up[kk - 1])
        prev2, prev = prev, forced
        e[i] = y[kk] - forced
    for i in range(n, rows):
        e[i] = 0.0
    # the altimeter's noise, robustly: the MAD of second differences (white noise: std sqrt 6 sigma)
    for i in range(n - 2):
        scratch[i] = abs(e[i + 2] - 2.0 * e[i + 1] + e[i])
    sigma = max(SCAN_NOISE_FLOOR_M, 1.4826 * np.median(scratch[:n - 2]) / math.sqrt(6.0))
    for i in range(rows):
        for q in range(basis.shape[1]):
            basis[i, q] = 0.0
    for i in range(n):
        basis[i, 0] = 1.0
        basis[i, 1] = i / n
        basis[i, 2] = 0.5 * (i + 1) * (i + 2) / (n * n)
    p = 3
    for i in range(1, n):
        bound = impulse_bound(up, s + i, k, dt)
        if bound > STEP_TOL_M:
            if p == basis.shape[1]:
                return 0.0
            for q in range(i, n):
                basis[q, p] = 1.0
            basis[n + p - 3, p] = sigma * math.sqrt(3.0) / bound
            p += 1
    m = 0  # modified Gram-Schmidt in place: columns 0..m-1 orthonormal
    for c in range(p):
        for r in range(m):
            dot = 0.0
            for i in range(rows):
                dot += basis[i, r] * basis[i, c]
            for i in range(rows):
                basis[i, c] -= dot * basis[i, r]
        norm = 0.0
        for i in range(rows):
            norm += basis[i, c] * basis[i, c]
        norm = math.sqrt(norm)
        if norm > 1e-6:
            for i in range(rows):
                basis[i, m] = basis[i, c] / norm
            m += 1
    for r in range(m):
        dot = 0.0
        for i in range(rows):
            dot += basis[i, r] * e[i]
        for i in range(rows):
            e[i] -= dot * basis[i, r]
    ee = 0.0
    for i in range(rows):
        ee += e[i] * e[i]
    dof = n + p - 3 - m - 1  # data and prior rows, less the fitted parameters and the step
    for r in range(m):
        scratch[r] = 0.0  # suffix sums of the orthonormal columns
    tail, best = 0.0, 0.0
    for j in range(n - 1, jmin - 1, -1):
        tail += e[j]
        proj = 0.0
        for r in range(m):
            scratch[r] += basis[j, r]
            proj += scratch[r] * scratch[r]
        ss = (n - j) - proj  # squared norm of the step column's part orthogonal to the basis
        if ss < 0.5:  # a step there is all but the impulse's own (its bound well above the noise)
            continue
        var = max((ee - tail * tail / ss) / dof, SCAN_NOISE_FLOOR_M * SCAN_NOISE_FLOOR_M)
        t = tail / math.sqrt(ss * var)
        if abs(t) > abs(best):
            best = t
    return best


@kernel
def features_at(k, avail, y, x, v, rates, up, dc, dg, a, b, c, out_x, out_v, specs, scan, dt, n_noise, n_stuck, out):
    """All N_FEATURES at tick k from the histories (rows <= k), of which `avail` are clean; a window that
    reaches further back than that gives NaN (feature_needs)."""
    rows = 0
    for hz in range(specs.shape[0]):
        rows = max(rows, specs[hz, 0] + specs[hz, 1] + 3)
    work = np.empty((rows, 4))  # scratch of the window fits
    gram, rhs, coef = np.empty((3, 3)), np.empty(3), np.empty(3)
    ones = np.zeros((3, 2))  # angle_k - angle_{k-1} = T * mean Euler rate of interval k
    ones[:, 0] = dt
    i = 0
    for hz in range(N_HW):
        nfit, h, m = specs[hz, 0], specs[hz, 1], specs[hz, 2]
        for j in range(4):
            if nfit + h + 2 > avail:
                out[i] = np.nan
                i += 1
                continue
            # residual in output space: y - h(v_pred), v fitted in the output map's inverse space
            out[i] = window_residual(y[:, j], v[:, j], x, COLUMNS_ARR[j], COLUMNS_ARR[j + 1], a[j], b, c[j],
                                     k, nfit, h, m, 2, True, out_x[j], out_v[j], True, work, gram, rhs, coef)
            i += 1
    for hz in range(N_HW, N_HW + N_GYRO):
        nfit, h, m, bias = specs[hz, 0], specs[hz, 1], specs[hz, 2], specs[hz, 3] == 1
        for j in range(3):
            if nfit + h + 2 > avail:
                out[i] = np.nan
                i += 1
                continue
            out[i] = window_residual(y[:, j + 1], y[:, j + 1], rates, j, j + 1, 0.0, ones, 0.0, k, nfit, h, m, 1,
                                     bias, out_x[0], out_v[0], False, work, gram, rhs, coef)
            i += 1
    big_gram, big_rhs, big_coef = np.empty((3 + MAX_STEPS, 3 + MAX_STEPS)), np.empty(3 + MAX_STEPS), \
        np.empty(3 + MAX_STEPS)
    steps = np.empty(MAX_STEPS, np.int64)
    for hz in range(N_HW + N_GYRO, N_HW + N_GYRO + N_ACCEL):
        nfit, h, m, bias = specs[hz, 0], specs[hz, 1], specs[hz, 2], specs[hz, 3]
        if nfit + h + 2 > avail:
            out[i] = np.nan
            i += 1
            continue
        out[i] = accel_residual(y[:, 0], up, k, nfit, h, m, bias, dt, big_gram, big_rhs, big_coef, steps)
        i += 1
    if scan[0] + 2 > avail or n_noise + 2 > avail:
        for q in range(i, out.size):
            out[q] = np.nan
        return
    rows = scan[0] + SCAN_MAX_STEPS
    out[i] = step_scan(y[:, 0], up, k, scan[0], scan[1], dt, np.empty((rows, 3 + SCAN_MAX_STEPS)), np.empty(rows),
                       np.empty(max(scan[0], 3 + SCAN_MAX_STEPS)))
    i += 1
    # activity: RMS over the stuck window of the change of vertical acceleration and of the gyro
    # rates (kinematic residuals are least exact in hard manoeuvres; this tells the classifier when)
    for j in range(4):
        total = 0.0
        for kk in range(k - n_stuck + 1, k + 1):
            d = up[kk] - up[kk - 1] if j == 0 else rates[kk, j - 1] - rates[kk - 1, j - 1]
            total += d * d
        out[i] = math.log10(LOG_FLOOR + math.sqrt(total / n_stuck))
        i += 1
    # one-step kinematic innovations: RMS (noise level)
    for j in range(4):
        total = 0.0
        for kk in range(k - n_noise + 1, k + 1):
            if j == 0:
                e = y[kk, 0] - 2.0 * y[kk - 1, 0] + y[kk - 2, 0] - 0.5 * dt * dt * (up[kk] + up[kk - 1])
            else:
                e = y[kk, j] - y[kk - 1, j] - dt * rates[kk, j - 1]
            total += e * e
        out[i] = math.log10(LOG_FLOOR + math.sqrt(total / n_noise))
        i += 1
    for j in range(4):
        same = 0
        for kk in range(k - n_stuck + 1, k + 1):
            if y[kk, j] == y[kk - 1, j]:
                same += 1
        out[i] = same / n_stuck
        i += 1
    # tilt: at large tilt, angle noise enters the vertical acceleration (through cos phi cos theta)
    total = 0.0
    for kk in range(k - n_stuck + 1, k + 1):
        total += 1.0 / max(math.cos(y[kk, 1]) * math.cos(y[kk, 2]), 0.1) - 1.0
    out[i] = total / n_stuck
    i += 1
    for hz in range(N_HW + N_GYRO + N_ACCEL, specs.shape[0]):
        nfit, h, m = specs[hz, 0], specs[hz, 1], specs[hz, 2]
        compass = hz < N_HW + N_GYRO + N_ACCEL + N_COMPASS
        out[i] = np.nan if nfit + h + 2 > avail else \
            offset_residual(dc if compass else dg, k, nfit, h, m, 2.0 * math.pi if compass else 0.0)
        i += 1


@kernel
def features_all(y, x, v, rates, up, dc, dg, run, need, a, b, c, out_x, out_v, specs, scan, dt, n_noise, n_stuck,
                 out):
    """features_at for every tick with at least `need` ticks of clean history; other rows stay NaN."""
    for k in range(y.shape[0]):
        if run[k] >= need:
            features_at(k, run[k], y, x, v, rates, up, dc, dg, a, b, c, out_x, out_v, specs, scan, dt, n_noise,
                        n_stuck, out[k])


@kernel
def compass_all(y, rates, compass, lag, out):
    """compass_offset at every tick."""
    for k in range(y.shape[0]):
        out[k] = compass_offset(y[k], rates[k], compass[k], lag)


@kernel
def height_all(y, run, gps, lag, dt, out):
    """height_offset at every tick."""
    for k in range(y.shape[0]):
        out[k] = height_offset(y, k, run[k], gps[k], lag, dt)


@kernel
def prepare_all(y, g, u, f, reset, dt, in_x, in_v, out_x, out_v, x, v, rates, up):
    """prepare_row for every tick of a flight (a reset tick is its own predecessor)."""
    scratch = np.empty(3)
    w = np.empty(x.shape[1])
    for k in range(y.shape[0]):
        prev = k if (k == 0 or reset[k]) else k - 1
        up[k] = prepare_row(y[prev], y[k], g[prev], g[k], u[k], f[k], dt, in_x, in_v, out_x, out_v,
                            x[k], v[k], rates[k], scratch, w)


@kernel
def stream_push(yb, gb, xb, vb, rb, ub, db, hb, y, g, u, f, cm, lag, gp, gps_lag, run, first, dt, in_x, in_v, out_x,
                out_v, scratch, w):
    """Append one tick to the history buffers (oldest row dropped) and prepare its row, compass offset and GPS height
    offset (`run`: the ticks of clean history it ends); False (and nothing appended) when its outputs, gyro or
    inputs are not all finite."""
    for i in range(4):
        if not (math.isfinite(y[i]) and math.isfinite(u[i])):
            return False
    for i in range(3):
        if not math.isfinite(g[i]):
            return False
    last = yb.shape[0] - 1
    for i in range(last):
        yb[i] = yb[i + 1]
        gb[i] = gb[i + 1]
        xb[i] = xb[i + 1]
        vb[i] = vb[i + 1]
        rb[i] = rb[i + 1]
        ub[i] = ub[i + 1]
        db[i] = db[i + 1]
        hb[i] = hb[i + 1]
    yb[last] = y
    gb[last] = g
    fc = np.empty(3)
    for i in range(3):
        fc[i] = f[i] if math.isfinite(f[i]) else 0.0
    prev = last if first else last - 1
    ub[last] = prepare_row(yb[prev], yb[last], gb[prev], gb[last], u, fc, dt, in_x, in_v, out_x, out_v,
                           xb[last], vb[last], rb[last], scratch, w)
    db[last] = compass_offset(yb[last], rb[last], cm, lag)
    hb[last] = height_offset(yb, last, run, gp, gps_lag, dt)
    return True


@dataclass(frozen=True)
class ModelArrays:
    """The HW model packed for the kernels, plus the rate its tick counts are computed for."""

    in_x: np.ndarray
    in_v: np.ndarray
    out_x: np.ndarray
    out_v: np.ndarray
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    rate_hz: float

    @classmethod
    def of(cls, hw: HammersteinWiener) -> ModelArrays:
        """Pack a fitted model (every map has the same number of breakpoints)."""
        maps = [f for blk in hw.blocks for f in blk.inputs]
        return cls(np.array([f.x for f in maps]), np.array([f.v for f in maps]),
                   np.array([blk.output.x for blk in hw.blocks]), np.array([blk.output.v for blk in hw.blocks]),
                   np.array([blk.a for blk in hw.blocks]), np.vstack([blk.b for blk in hw.blocks]),
                   np.array([blk.c for blk in hw.blocks]), hw.rate_hz)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


def clean_run(flight: Flight) -> np.ndarray:
    """Per tick, how many consecutive ticks up to it have all values and no reset in between."""
    ok = np.all(np.isfinite(flight.y), 1) & np.all(np.isfinite(flight.gyro), 1) & np.all(np.isfinite(flight.u), 1)
    run = np.zeros(flight.n, np.int64)
    count = 0
    for k in range(flight.n):
        count = 0 if not ok[k] else (1 if flight.reset[k] else count + 1)
        run[k] = count
    return run


def _prepared(model: ModelArrays, flight: Flight) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, v, rates, up) of every tick: the mapped regressors, inverted outputs, Euler rates, vertical acceleration."""
    n = flight.n
    x, v, rates, up = np.empty((n, N_REGRESSORS)), np.empty((n, 4)), np.empty((n, 3)), np.empty(n)
    accel = np.where(np.isfinite(flight.accel), flight.accel, 0.0)
    prepare_all(flight.y, flight.gyro, flight.u, accel, flight.reset | (clean_run(flight) <= 1), model.dt,
                model.in_x, model.in_v, model.out_x, model.out_v, x, v, rates, up)
    return x, v, rates, up


def compass_offsets(model: ModelArrays, flight: Flight, compass_lag_s: float = 0.0,
                    rates: np.ndarray | None = None) -> np.ndarray:
    """(N,) yaw minus the compass heading per tick (rad, wrapped; NaN without a reading): compass_offset."""
    rates = _prepared(model, flight)[2] if rates is None else rates
    out = np.empty(flight.n)
    compass_all(flight.y, rates, flight.compass, compass_lag_s, out)
    return out


def height_offsets(model: ModelArrays, flight: Flight, gps_lag_s: float = 0.0) -> np.ndarray:
    """(N,) the altitude minus the GPS altitude per tick (m; NaN without a reading): height_offset."""
    out = np.empty(flight.n)
    height_all(flight.y, clean_run(flight), flight.gps, gps_lag_s, model.dt, out)
    return out


def flight_features(model: ModelArrays, flight: Flight, compass_lag_s: float = 0.0,
                    gps_lag_s: float = 0.0) -> np.ndarray:
    """(N, N_FEATURES) raw features of a whole flight; NaN where a feature's history is too short (whole rows
    before history_needed)."""
    x, v, rates, up = _prepared(model, flight)
    dc = compass_offsets(model, flight, compass_lag_s, rates)
    dg = height_offsets(model, flight, gps_lag_s)
    out = np.full((flight.n, N_FEATURES), np.nan)
    rate = model.rate_hz
    features_all(flight.y, x, v, rates, up, dc, dg, clean_run(flight), history_needed(rate), model.a, model.b, model.c,
                 model.out_x, model.out_v, _specs(rate), np.array(_scan(rate), np.int64), model.dt,
                 round(NOISE_S * rate), round(STUCK_S * rate), out)
    return out


class ResidualGenerator:
    """Streaming features of one vehicle, tick by tick, over fixed-size history buffers."""

    def __init__(self, model: ModelArrays, features: tuple[str, ...] = BASE_FEATURES,
                 compass_lag_s: float = 0.0, gps_lag_s: float = 0.0) -> None:
        """History for every feature; `update` gives them once `features` (the classifier's) are all defined;
        `compass_lag_s`, `gps_lag_s`: the vehicle's compass and GPS lags (models.log_training.fit_lag)."""
        self.model = model
        self.compass_lag_s, self.gps_lag_s = compass_lag_s, gps_lag_s
        rate = model.rate_hz
        self.need = history_needed(rate, features)
        size = history_needed(rate, FEATURES) + 2
        self._y, self._g = np.zeros((size, 4)), np.zeros((size, 3))
        self._x, self._v = np.zeros((size, N_REGRESSORS)), np.zeros((size, 4))
        self._rates, self._up, self._dc, self._dg = np.zeros((size, 3)), np.zeros(size), np.full(size, np.nan), \
            np.full(size, np.nan)
        self._scratch, self._w = np.empty(3), np.empty(N_REGRESSORS)
        self._specs, self._noise, self._stuck = _specs(rate), round(NOISE_S * rate), round(STUCK_S * rate)
        self._scan = np.array(_scan(rate), np.int64)
        self.run = 0

    def update(self, tick: Tick) -> np.ndarray | None:
        """The raw feature vector at this tick, or None while there is not enough clean history."""
        m = self.model
        first = tick.reset or self.run == 0
        run = 1 if first else self.run + 1
        if not stream_push(self._y, self._g, self._x, self._v, self._rates, self._up, self._dc, self._dg, tick.y,
                           tick.gyro, tick.u, tick.accel, _NO_COMPASS if tick.compass is None else tick.compass,
                           self.compass_lag_s, _NO_GPS if tick.gps is None else tick.gps, self.gps_lag_s, run, first,
                           m.dt, m.in_x, m.in_v, m.out_x, m.out_v, self._scratch, self._w):
            self.run = 0
            return None
        self.run = run
        if self.run < self.need:
            return None
        out = np.empty(N_FEATURES)
        features_at(self._y.shape[0] - 1, self.run, self._y, self._x, self._v, self._rates, self._up, self._dc,
                    self._dg, m.a, m.b, m.c, m.out_x, m.out_v, self._specs, self._scan, m.dt, self._noise, self._stuck,
                    out)
        return out


def horizon_prediction(model: ModelArrays, flight: Flight) -> np.ndarray:
    """(N, 4) the HW model's prediction of each output at the shortest horizon (NaN where the
    history is too short): y minus its horizon residual."""
    return flight.y - flight_features(model, flight)[:, :4]
