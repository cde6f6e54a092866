"""The paper's sliding-mode controller, with a boundary layer by default.

Per axis, with e = ref - y and sigma = e' + lambda e, the law commands an acceleration
rho * sat(sigma / epsilon) (or rho * sign(sigma) with switching "sign", the paper's literal law):

    U_phi = I_x rho sat(sigma_phi / eps),  U_theta = I_y rho ...,  U_psi = I_z rho ...
    U_z   = m / (cos(theta) cos(phi)) (g + rho_z sat(sigma_z / eps_z))

b_axis is the input gain of the plant as implemented (phi'' = U_phi / I_x, so 1 / b = I_x); the
paper's b1 = l / I_x belongs to U_phi = F3 - F4 without the arm, and mixing the two forms is
inconsistent. The paper's eq. (25c) has no g and cannot hover: gravity compensation is added.
Pure sign() chatters at the integration rate; the boundary layer (epsilon in units of sigma, rad/s
for the angles and m/s for Z) turns the law into a stiff linear one inside |sigma| < epsilon.

The law is built from the airframe it flies, as a tuned autopilot is: m, g and I_x, I_y, I_z come
from the scenario's airframe (the gains act on accelerations and need no retuning).

The controller sees what a real autopilot sees: measured angles and altitude (faults and noise
included), gyro rates, and a vertical speed from a complementary filter of the measured altitude
and the accelerometer with a bias state (there is no vertical-rate sensor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from quadfdi.core.jit import kernel


class Switching(StrEnum):
    """How the sliding-mode law switches."""

    SAT = "sat"  # boundary layer sat(sigma / epsilon): the default, no chattering
    SIGN = "sign"  # the paper's literal sign(sigma)


@dataclass(frozen=True)
class ControllerParams:
    """Gains per axis in the order z, roll, pitch, yaw (the paper: lambda 1.5 and rho 120 on all)."""

    lam: tuple[float, float, float, float] = (1.5, 1.5, 1.5, 1.5)
    rho: tuple[float, float, float, float] = (120.0, 120.0, 120.0, 120.0)
    #: Boundary-layer width: 1 m/s on Z, 0.5 rad/s on the angles.
    epsilon: tuple[float, float, float, float] = (1.0, 0.5, 0.5, 0.5)
    switching: Switching = Switching.SAT
    #: Natural frequency (triple pole) of the altitude / vertical-speed / accelerometer-bias
    #: complementary filter, rad/s.
    observer_hz: float = 3.0
    #: Tilt compensation 1/(cos phi cos theta) is capped at 1/min_tilt_cos (the paper's flight
    #: reaches cos phi cos theta = 0.163).
    min_tilt_cos: float = 0.15

    def as_array(self) -> np.ndarray:
        """Pack for the compiled loop: lam[4], rho[4], eps[4], sign flag, observer gains k1, k2, k3
        (a triple pole at observer_hz), min cos."""
        w = self.observer_hz
        return np.array(
            [*self.lam, *self.rho, *self.epsilon, float(self.switching is Switching.SIGN),
             3.0 * w, 3.0 * w * w, w**3, self.min_tilt_cos],
            dtype=np.float64,
        )


@kernel
def sliding_mode(ref, ref_dot, y, y_dot, m, g, inertia, ctrl, out):
    """Commanded [U_z, U_phi, U_theta, U_psi] from references and measured outputs and rates.

    Yaw error is wrapped to (-pi, pi] so a reference across the +-pi seam takes the short way.
    """
    sign_mode = ctrl[12] > 0.5
    for i in range(4):
        e = ref[i] - y[i]
        if i == 3:
            e = math.atan2(math.sin(e), math.cos(e))
        sigma = (ref_dot[i] - y_dot[i]) + ctrl[i] * e
        if sign_mode:
            v = 1.0 if sigma > 0.0 else (-1.0 if sigma < 0.0 else 0.0)
        else:
            v = min(max(sigma / ctrl[8 + i], -1.0), 1.0)
        a = ctrl[4 + i] * v
        if i == 0:
            tilt = max(math.cos(y[1]) * math.cos(y[2]), ctrl[16])
            out[0] = m / tilt * (g + a)
        else:
            out[i] = inertia[i - 1] * a
