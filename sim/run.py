"""Fly a scenario: the closed loop (sensors -> controller -> mixer -> plant) in one compiled loop.

The loop integrates with RK4 at an internal step of at most 2 ms and records one sample per
telemetry period T = 1 / rate_hz at t_k = k T, k = 1..N (flight t = 0 is time_boot_ms = 0).
Sample k carries the measurements at t_k and, for the inputs, rotor speeds, gyro and accelerometer,
the MEAN over the interval [t_{k-1}, t_k): a switching controller sampled instantaneously at 10 Hz
aliases badly, a mean does not (and an IMU's delta-angle and delta-velocity integrators report
exactly such means). The scenario's telemetry model can make the gyro an instantaneous sample at
t_k instead, leave the drag out of the accelerometer, and report the inputs and the measured
outputs whole samples late (the controller is not delayed: it is the stream's timing). The
plant, mixer and controller all take the scenario's airframe. The vehicle starts on its reference
(position and velocity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadfdi.core.jit import kernel
from quadfdi.core.names import OUTPUTS

from .controller import ControllerParams, sliding_mode
from .faults import apply_sensor_faults, fault_table, motor_loss
from .noise import (
    STREAM_ACCEL,
    STREAM_ACCEL_REPORT,
    STREAM_FAULT0,
    STREAM_GYRO,
    STREAM_GYRO_REPORT,
    STREAM_SENSORS,
    STREAM_WIND,
    gauss_markov_step,
    normal,
    streams,
)
from .plant import (
    N_STATE,
    PAR_G,
    PAR_IX,
    PAR_IY,
    PAR_IZ,
    PAR_M,
    PHI,
    PSI,
    THETA,
    VX,
    VY,
    VZ,
    X,
    Y,
    Z,
    mix,
    rk4_step,
    specific_force,
    without_drag,
)
from .scenario import GyroSampling, PlantKind, Scenario

#: Longest internal integration step, s.
MAX_STEP_S = 0.002


@dataclass
class FlightLog:
    """A flown scenario at the telemetry rate. Arrays have one row per sample; columns of the
    four-channel arrays are OUTPUTS (z, roll, pitch, yaw) or INPUTS (u_z, u_phi, u_theta, u_psi)."""

    scenario: Scenario
    t: np.ndarray  # flight time of each sample, s
    y_true: np.ndarray  # true outputs
    y_meas: np.ndarray  # measured outputs (noise and sensor faults; yaw unwrapped), sensor delay applied
    gyro: np.ndarray  # measured body rates p, q, r, interval mean (or sample) + noise (rad/s)
    rates_true: np.ndarray  # true body rates, sampled as the gyro is
    accel: np.ndarray  # measured specific force, FRD body, interval mean (m/s^2)
    u: np.ndarray  # applied inputs, interval mean (N, N m), input delay applied
    omega: np.ndarray  # rotor speeds, interval mean (rad/s), input delay applied
    pos_ned: np.ndarray  # north, east, down position (m)
    vel_ned: np.ndarray  # north, east, down velocity (m/s)
    ref: np.ndarray  # reference at each sample

    @property
    def n(self) -> int:
        """Number of samples."""
        return self.t.size

    def tracking_rmse(self) -> dict[str, float]:
        """RMS of reference minus true output per channel (yaw error wrapped)."""
        err = self.ref - self.y_true
        err[:, 3] = np.arctan2(np.sin(err[:, 3]), np.cos(err[:, 3]))
        return {name: float(np.sqrt(np.mean(err[:, i] ** 2))) for i, name in enumerate(OUTPUTS)}


def internal_steps(rate_hz: float) -> int:
    """Integration steps per telemetry sample, so that the step is at most MAX_STEP_S."""
    return max(1, math.ceil(1.0 / rate_hz / MAX_STEP_S - 1e-9))


def simulate(scenario: Scenario, controller: ControllerParams | None = None) -> FlightLog:
    """Fly `scenario` from start to end as fast as the CPU goes; deterministic for its seed."""
    controller = controller or ControllerParams(switching=scenario.switching)
    n_samples = int(round(scenario.duration_s * scenario.rate_hz))
    n_sub = internal_steps(scenario.rate_hz)
    period = 1.0 / scenario.rate_hz
    dt = period / n_sub
    n_total = n_samples * n_sub
    ref, ref_dot = scenario.reference.evaluate(np.arange(n_total + 1) * dt, seed=scenario.seed)
    table = fault_table(scenario.faults)
    rng = streams(scenario.seed, STREAM_FAULT0 + len(scenario.faults))
    wind = scenario.wind
    wind_par = np.array([wind.force_std_n, wind.torque_std_nm, math.exp(-dt / wind.corr_time_s)])
    x0 = np.zeros(N_STATE)
    x0[[Z, PHI, THETA, PSI]] = ref[0]
    x0[[VZ, VZ + 1, VZ + 2, VZ + 3]] = ref_dot[0]
    out = {name: np.empty((n_samples, 4 if name in _FOUR else 3)) for name in _FIELDS}
    t = np.arange(1, n_samples + 1) * period
    tm = scenario.telemetry
    _fly(x0, ref, ref_dot, scenario.airframe.as_array(), controller.as_array(), scenario.plant is PlantKind.FULL,
         scenario.noise_std.as_array(), wind_par, table, rng, n_sub, dt, tm.gyro is GyroSampling.SAMPLE,
         tm.accel_drag, *(out[name] for name in _FIELDS))
    for name, ticks in (("u", tm.input_delay_ticks), ("omega", tm.input_delay_ticks),
                        ("y_meas", tm.sensor_delay_ticks)):
        if ticks:
            out[name] = delayed(out[name], ticks)
    return FlightLog(scenario=scenario, t=t, ref=ref[n_sub::n_sub].copy(), **out)


def delayed(rows: np.ndarray, ticks: int) -> np.ndarray:
    """rows reported `ticks` samples late: row k is row k - ticks, the first row held before that."""
    return rows[np.maximum(np.arange(rows.shape[0]) - ticks, 0)]


_FIELDS = ("y_true", "y_meas", "gyro", "rates_true", "accel", "u", "omega", "pos_ned", "vel_ned")
_FOUR = {"y_true", "y_meas", "u", "omega"}


@kernel
def _fly(x0, ref, ref_dot, par, ctrl, full, noise, wind_par, table, rng, n_sub, dt, gyro_sample, accel_drag,
         y_true, y_meas, gyro, rates_true, accel, u_mean, omega_mean, pos_ned, vel_ned):
    """The closed loop; fills the per-sample output arrays (see FlightLog)."""
    n_total = y_true.shape[0] * n_sub
    m = par[PAR_M]
    g = par[PAR_G]
    inertia = np.array([par[PAR_IX], par[PAR_IY], par[PAR_IZ]])
    k_obs1 = ctrl[13]
    k_obs2 = ctrl[14]
    k_obs3 = ctrl[15]
    s = x0.copy()
    s0 = np.zeros(N_STATE)
    k1, k2, k3, k4, tmp = np.zeros(N_STATE), np.zeros(N_STATE), np.zeros(N_STATE), np.zeros(N_STATE), \
        np.zeros(N_STATE)
    felt = np.zeros(N_STATE)  # the start derivative as the accelerometer feels it (drag left out)
    ym, gy, ydot, ucmd = np.zeros(4), np.zeros(3), np.zeros(4), np.zeros(4)
    applied, actual, speeds, loss = np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4)
    fb, fa = np.zeros(3), np.zeros(3)
    fa[2] = -g
    u_sum, om_sum, f_sum, r_sum = np.zeros(4), np.zeros(4), np.zeros(3), np.zeros(3)
    held = np.zeros(table.shape[0])
    captured = np.zeros(table.shape[0], dtype=np.bool_)
    wstd = wind_par[0:2].copy()
    decay = wind_par[2]
    w = np.zeros(6)
    for i in range(6):  # start the gusts in their stationary distribution
        w[i] = (wstd[0] if i < 3 else wstd[1]) * normal(rng, STREAM_WIND)
    zhat = x0[Z]
    vhat = x0[VZ]
    bhat = 0.0
    for j in range(n_total + 1):
        t = j * dt
        # Sensors.
        ym[0] = s[Z]
        ym[1] = s[PHI]
        ym[2] = s[THETA]
        ym[3] = s[PSI]
        for i in range(4):
            ym[i] += noise[i] * normal(rng, STREAM_SENSORS)
        apply_sensor_faults(t, table, held, captured, rng, ym)
        for i in range(3):
            gy[i] = s[VZ + 1 + i] + noise[4 + i] * normal(rng, STREAM_GYRO)
        if j > 0 and j % n_sub == 0:
            k = j // n_sub - 1
            y_true[k, 0] = s[Z]
            y_true[k, 1] = s[PHI]
            y_true[k, 2] = s[THETA]
            y_true[k, 3] = s[PSI]
            for i in range(4):
                y_meas[k, i] = ym[i]
                u_mean[k, i] = u_sum[i] / n_sub
                omega_mean[k, i] = om_sum[i] / n_sub
                u_sum[i] = 0.0
                om_sum[i] = 0.0
            for i in range(3):
                rates_true[k, i] = s[VZ + 1 + i] if gyro_sample else r_sum[i] / n_sub
                gyro[k, i] = rates_true[k, i] + noise[4 + i] * normal(rng, STREAM_GYRO_REPORT)
                accel[k, i] = f_sum[i] / n_sub + noise[7 + i] * normal(rng, STREAM_ACCEL_REPORT)
                f_sum[i] = 0.0
                r_sum[i] = 0.0
            pos_ned[k, 0] = s[X]
            pos_ned[k, 1] = s[Y]
            pos_ned[k, 2] = -s[Z]
            vel_ned[k, 0] = s[VX]
            vel_ned[k, 1] = s[VY]
            vel_ned[k, 2] = -s[VZ]
        if j == n_total:
            break
        # Vertical speed: complementary filter of measured altitude and accelerometer, rotated to
        # the world with the measured attitude, with an accelerometer-bias state (as an
        # autopilot's estimator has), so a constant bias leaves no steady speed error.
        cph = math.cos(ym[1])
        sph = math.sin(ym[1])
        cth = math.cos(ym[2])
        sth = math.sin(ym[2])
        a_up = -(-sth * fa[0] + cth * sph * fa[1] + cth * cph * fa[2]) - g
        err = ym[0] - zhat
        zhat += dt * (vhat + k_obs1 * err)
        vhat += dt * (a_up + bhat + k_obs2 * err)
        bhat += dt * k_obs3 * err
        ydot[0] = vhat
        ydot[1] = gy[0]
        ydot[2] = gy[1]
        ydot[3] = gy[2]
        sliding_mode(ref[j], ref_dot[j], ym, ydot, m, g, inertia, ctrl, ucmd)
        motor_loss(t, table, loss)
        omega_r = mix(ucmd, loss, par, applied, actual, speeds)
        gauss_markov_step(w, wstd, decay, rng)
        for i in range(N_STATE):
            s0[i] = s[i]
        rk4_step(s, actual, omega_r, w, par, full, dt, k1, k2, k3, k4, tmp)
        if accel_drag or not full:
            specific_force(s0, k1, par, fb)
        else:
            without_drag(s0, k1, par, felt)
            specific_force(s0, felt, par, fb)
        for i in range(4):
            u_sum[i] += applied[i]
            om_sum[i] += speeds[i]
        for i in range(3):
            f_sum[i] += fb[i]
            r_sum[i] += s0[VZ + 1 + i]
            fa[i] = fb[i] + noise[7 + i] * normal(rng, STREAM_ACCEL)
