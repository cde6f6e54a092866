"""The quadrotor plant: the paper's eq. (4) (or eq. (5)), rotor-speed limits and fixed-step RK4.

Frames. Body axes are FRD (forward, right, down) and the world is NED horizontally, as MAVLink
uses them, so roll, pitch and yaw are exactly what ATTITUDE carries. The altitude state Z is
positive up (Z = -z_NED), as the paper writes it and as ALTITUDE.altitude_relative reports it.

Rotational dynamics are Euler's equations in body axes with the Euler rates standing in for the
body rates (the paper's small-angle model):

    phi''   = theta' psi' (I_y - I_z) / I_x - (J_T / I_x) theta' Omega + U_phi   / I_x - K_phi   phi'   / I_x
    theta'' = phi'   psi' (I_z - I_x) / I_y + (J_T / I_y) phi'   Omega + U_theta / I_y - K_theta theta' / I_y
    psi''   = phi' theta' (I_x - I_y) / I_z                            + U_psi   / I_z - K_psi   psi'   / I_z
    Z''     = cos(phi) cos(theta) U_z / m - g - K_z Z' / m

The paper's eq. (4c) prints 1/I_x where 1/I_y belongs and flips the sign of the coupling terms; the
form above is the physically consistent Newton-Euler one (the gyroscopic torque is -omega x h_rotor).
Because U_phi = l (F3 - F4) already carries the arm length, the input gain of each attitude axis is
1 / I (not the paper's l / I). Horizontal motion (x, y in NED) is integrated for completeness
(GLOBAL_POSITION_INT) and never feeds back into the four outputs.

Rotors. F_i = b Omega_i^2, tau_i = d Omega_i^2, with
    U_z = F1 + F2 + F3 + F4,  U_phi = l (F3 - F4),  U_theta = l (F1 - F2),  U_psi = tau1 + tau2 - tau3 - tau4,
i.e. a "+" frame with motor 1 front, 2 rear, 3 left, 4 right; 1 and 2 spin counter-clockwise seen
from above and 3 and 4 clockwise, so the rotor momentum is J_T Omega along body z with
Omega = Omega3 + Omega4 - Omega1 - Omega2. Commanded inputs are turned into rotor speeds by inverting
these equations; speeds are limited to 0 <= Omega_i <= Omega_max. When a command cannot be met the
mixer gives roll and pitch priority, then collective thrust, then yaw (as autopilot mixers do). The
inputs the plant really receives are recomputed from the limited speeds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from quadfdi.core.jit import kernel

# State vector layout: NED x, y; altitude Z (up); roll, pitch, yaw; then their time derivatives.
X, Y, Z, PHI, THETA, PSI, VX, VY, VZ, P, Q, R = range(12)
N_STATE = 12



@dataclass(frozen=True)
class QuadParams:
    """Every physical parameter of the vehicle, in SI units; the one place they are defined.

    m, I_x, I_y, I_z, J_T and g are the paper's (from Cen et al. 2013). The paper gives no arm
    length, rotor coefficients, drag or speed limit; the values below are plausible for a 1 kg
    quadrotor with 10-inch propellers: hover needs Omega = 213 rad/s per rotor. Omega_max = 600
    rad/s (thrust-to-weight 7.9, an agile racing frame) is what the paper's eq. (26) flight needs:
    it tilts to 67 degrees, where holding altitude takes 6x the hover thrust.
    """

    m: float = 1.0  # kg
    ix: float = 8.1e-3  # kg m^2
    iy: float = 8.1e-3  # kg m^2
    iz: float = 14.2e-3  # kg m^2
    jt: float = 104e-6  # rotor inertia, kg m^2
    g: float = 9.81  # m/s^2
    arm: float = 0.24  # l, m
    b: float = 5.4e-5  # thrust coefficient, N s^2
    d: float = 1.1e-6  # drag-torque coefficient, N m s^2
    kx: float = 0.01  # translational drag, N s/m
    ky: float = 0.01
    kz: float = 0.01
    kphi: float = 1.2e-3  # rotational drag, N m s/rad
    ktheta: float = 1.2e-3
    kpsi: float = 1.2e-3
    omega_max: float = 600.0  # rad/s

    def as_array(self) -> np.ndarray:
        """Pack the parameters in field order for the compiled kernels."""
        return np.array([getattr(self, f.name) for f in fields(self)], dtype=np.float64)

    @property
    def hover_thrust(self) -> float:
        """U_z that balances gravity, N."""
        return self.m * self.g


# Indices into QuadParams.as_array(), for the compiled code.
(PAR_M, PAR_IX, PAR_IY, PAR_IZ, PAR_JT, PAR_G, PAR_ARM, PAR_B, PAR_D, PAR_KX, PAR_KY, PAR_KZ, PAR_KPHI, PAR_KTHETA,
 PAR_KPSI, PAR_OMAX) = range(16)


@kernel
def mix(u_cmd, loss, par, out_applied, out_actual, out_speeds):
    """Rotor speeds for commanded inputs [U_z, U_phi, U_theta, U_psi]; returns Omega (gyro sum).

    Writes the inputs the limited rotor speeds produce (what the autopilot applied) to out_applied,
    the same after per-motor thrust loss (what acts on the airframe) to out_actual, and the four
    rotor speeds to out_speeds.
    """
    b = par[PAR_B]
    d = par[PAR_D]
    arm = par[PAR_ARM]
    smax = par[PAR_OMAX] * par[PAR_OMAX]
    # Squared speeds s_i = c + rp_i + yaw_i: collective, roll/pitch and yaw parts.
    c = u_cmd[0] / (4.0 * b)
    roll = u_cmd[1] / (2.0 * arm * b)
    pitch = u_cmd[2] / (2.0 * arm * b)
    yaw = u_cmd[3] / (4.0 * d)
    # Priority as in autopilot mixers: roll and pitch first, then collective, then yaw.
    spread = 2.0 * max(abs(roll), abs(pitch))
    if spread > smax:
        k = smax / spread
        roll *= k
        pitch *= k
    lo = max(abs(roll), abs(pitch))
    c = min(max(c, lo), smax - lo)
    r1 = c + pitch
    r2 = c - pitch
    r3 = c + roll
    r4 = c - roll
    # Motors 1, 2 take +yaw and 3, 4 take -yaw; keep every speed inside [0, smax].
    yaw_hi = min(min(smax - r1, smax - r2), min(r3, r4))
    yaw_lo = max(max(-r1, -r2), max(r3 - smax, r4 - smax))
    yaw = min(max(yaw, yaw_lo), yaw_hi)
    s1 = min(max(r1 + yaw, 0.0), smax)
    s2 = min(max(r2 + yaw, 0.0), smax)
    s3 = min(max(r3 - yaw, 0.0), smax)
    s4 = min(max(r4 - yaw, 0.0), smax)
    out_speeds[0] = math.sqrt(s1)
    out_speeds[1] = math.sqrt(s2)
    out_speeds[2] = math.sqrt(s3)
    out_speeds[3] = math.sqrt(s4)
    out_applied[1] = arm * b * (s3 - s4)
    out_applied[2] = arm * b * (s1 - s2)
    out_applied[3] = d * (s1 + s2 - s3 - s4)
    out_applied[0] = b * (s1 + s2 + s3 + s4)
    e1 = (1.0 - loss[0]) * s1
    e2 = (1.0 - loss[1]) * s2
    e3 = (1.0 - loss[2]) * s3
    e4 = (1.0 - loss[3]) * s4
    out_actual[1] = arm * b * (e3 - e4)
    out_actual[2] = arm * b * (e1 - e2)
    out_actual[3] = d * (e1 + e2 - e3 - e4)
    out_actual[0] = b * (e1 + e2 + e3 + e4)
    return out_speeds[2] + out_speeds[3] - out_speeds[0] - out_speeds[1]


@kernel
def derivative(s, u, omega_r, wind, par, full, out):
    """Time derivative of the state s under actual inputs u, rotor-speed sum omega_r and wind.

    wind = [F_north, F_east, F_down (N, world), tau_x, tau_y, tau_z (N m, body)]. full=False is
    the paper's eq. (5): no drag and no gyroscopic term.
    """
    m = par[PAR_M]
    ix = par[PAR_IX]
    iy = par[PAR_IY]
    iz = par[PAR_IZ]
    phi = s[PHI]
    theta = s[THETA]
    psi = s[PSI]
    p = s[P]
    q = s[Q]
    r = s[R]
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    cth = math.cos(theta)
    sth = math.sin(theta)
    cpsi = math.cos(psi)
    spsi = math.sin(psi)
    thrust = u[0] / m
    # NED acceleration of the thrust (-z body) rotated to the world by the ZYX attitude.
    ax = -(cphi * sth * cpsi + sphi * spsi) * thrust + wind[0] / m
    ay = -(cphi * sth * spsi - sphi * cpsi) * thrust + wind[1] / m
    az_up = cphi * cth * thrust - par[PAR_G] - wind[2] / m
    pd = q * r * (iy - iz) / ix + u[1] / ix + wind[3] / ix
    qd = p * r * (iz - ix) / iy + u[2] / iy + wind[4] / iy
    rd = p * q * (ix - iy) / iz + u[3] / iz + wind[5] / iz
    if full:
        ax -= par[PAR_KX] * s[VX] / m
        ay -= par[PAR_KY] * s[VY] / m
        az_up -= par[PAR_KZ] * s[VZ] / m
        pd += -par[PAR_JT] * q * omega_r / ix - par[PAR_KPHI] * p / ix
        qd += par[PAR_JT] * p * omega_r / iy - par[PAR_KTHETA] * q / iy
        rd += -par[PAR_KPSI] * r / iz
    out[X] = s[VX]
    out[Y] = s[VY]
    out[Z] = s[VZ]
    out[PHI] = p
    out[THETA] = q
    out[PSI] = r
    out[VX] = ax
    out[VY] = ay
    out[VZ] = az_up
    out[P] = pd
    out[Q] = qd
    out[R] = rd


@kernel
def specific_force(s, deriv, par, out):
    """What a body-mounted accelerometer measures (FRD, m/s^2): R^T (a_NED - g_NED)."""
    phi = s[PHI]
    theta = s[THETA]
    psi = s[PSI]
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    cth = math.cos(theta)
    sth = math.sin(theta)
    cpsi = math.cos(psi)
    spsi = math.sin(psi)
    fx = deriv[VX]
    fy = deriv[VY]
    fz = -deriv[VZ] - par[PAR_G]  # a_down - g
    # R (body -> NED) for ZYX angles; its transpose takes the world vector into the body.
    out[0] = cth * cpsi * fx + cth * spsi * fy - sth * fz
    out[1] = (sphi * sth * cpsi - cphi * spsi) * fx + (sphi * sth * spsi + cphi * cpsi) * fy + sphi * cth * fz
    out[2] = (cphi * sth * cpsi + sphi * spsi) * fx + (cphi * sth * spsi - sphi * cpsi) * fy + cphi * cth * fz


@kernel
def without_drag(s, deriv, par, out):
    """deriv with the translational drag taken out of the acceleration (what an accelerometer that
    does not feel drag measures, given to specific_force); the other entries are copied."""
    for i in range(N_STATE):
        out[i] = deriv[i]
    out[VX] += par[PAR_KX] * s[VX] / par[PAR_M]
    out[VY] += par[PAR_KY] * s[VY] / par[PAR_M]
    out[VZ] += par[PAR_KZ] * s[VZ] / par[PAR_M]


@kernel
def rk4_step(s, u, omega_r, wind, par, full, dt, k1, k2, k3, k4, tmp):
    """Advance s in place by one RK4 step of dt with inputs held; k1 keeps the start derivative."""
    derivative(s, u, omega_r, wind, par, full, k1)
    for i in range(N_STATE):
        tmp[i] = s[i] + 0.5 * dt * k1[i]
    derivative(tmp, u, omega_r, wind, par, full, k2)
    for i in range(N_STATE):
        tmp[i] = s[i] + 0.5 * dt * k2[i]
    derivative(tmp, u, omega_r, wind, par, full, k3)
    for i in range(N_STATE):
        tmp[i] = s[i] + dt * k3[i]
    derivative(tmp, u, omega_r, wind, par, full, k4)
    for i in range(N_STATE):
        s[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


class Plant:
    """Open-loop access to the plant, for tests and for users exploring the model.

    `step` applies commanded inputs through the rotor limits and integrates with RK4; internal
    steps never exceed `max_dt` (2 ms).
    """

    max_dt = 0.002

    def __init__(self, params: QuadParams | None = None, full: bool = True) -> None:
        self.params = params or QuadParams()
        self.full = full
        self._par = self.params.as_array()

    def step(
        self,
        state: np.ndarray,
        u_cmd: np.ndarray,
        duration: float,
        wind: np.ndarray | None = None,
        loss: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Integrate `duration` seconds from `state` with `u_cmd` held; returns (state, applied U)."""
        s = np.array(state, dtype=np.float64)
        u_cmd = np.asarray(u_cmd, dtype=np.float64)
        w = np.zeros(6) if wind is None else np.asarray(wind, dtype=np.float64)
        lo = np.zeros(4) if loss is None else np.asarray(loss, dtype=np.float64)
        applied, actual, speeds = np.zeros(4), np.zeros(4), np.zeros(4)
        omega_r = mix(u_cmd, lo, self._par, applied, actual, speeds)
        n = max(1, math.ceil(duration / self.max_dt - 1e-9))
        dt = duration / n
        k1, k2, k3, k4, tmp = (np.zeros(N_STATE) for _ in range(5))
        for _ in range(n):
            rk4_step(s, actual, omega_r, w, self._par, self.full, dt, k1, k2, k3, k4, tmp)
        return s, applied
