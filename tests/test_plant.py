"""The plant alone: equilibria and analytic responses of eq. (4) / (5), and the rotor mixer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadfdi.sim import plant
from quadfdi.sim.plant import PHI, PSI, THETA, VZ, Plant, QuadParams, Z, derivative, mix, specific_force

P = QuadParams()


def test_hover_equilibrium_holds_for_a_minute() -> None:
    state = np.zeros(12)
    state[Z] = 5.0
    for full in (True, False):
        s, applied = Plant(full=full).step(state, [P.hover_thrust, 0, 0, 0], 60.0)
        np.testing.assert_allclose(applied, [P.hover_thrust, 0, 0, 0], atol=1e-12)
        np.testing.assert_allclose(s, state, atol=1e-9)


def test_free_fall_under_zero_thrust_matches_g() -> None:
    state = np.zeros(12)
    state[Z] = 100.0
    t = 3.0
    s, _ = Plant(full=False).step(state, [0, 0, 0, 0], t)
    assert s[Z] == pytest.approx(100.0 - 0.5 * P.g * t**2, abs=1e-9)
    assert s[VZ] == pytest.approx(-P.g * t, abs=1e-9)
    # With linear drag K_z: v(t) = -(m g / K_z)(1 - exp(-K_z t / m)).
    s, _ = Plant(full=True).step(state, [0, 0, 0, 0], t)
    tau = P.m / P.kz
    v = -P.g * tau * (1 - math.exp(-t / tau))
    z = 100.0 - P.g * tau * (t - tau * (1 - math.exp(-t / tau)))
    assert s[VZ] == pytest.approx(v, abs=1e-9)
    assert s[Z] == pytest.approx(z, abs=1e-8)


def test_free_fall_reads_zero_specific_force() -> None:
    s = np.zeros(12)
    d = np.zeros(12)
    derivative(s, np.zeros(4), 0.0, np.zeros(6), P.as_array(), False, d)
    f = np.zeros(3)
    specific_force(s, d, P.as_array(), f)
    np.testing.assert_allclose(f, 0.0, atol=1e-12)
    derivative(s, np.array([P.hover_thrust, 0, 0, 0]), 0.0, np.zeros(6), P.as_array(), False, d)
    specific_force(s, d, P.as_array(), f)
    np.testing.assert_allclose(f, [0, 0, -P.g], atol=1e-12)  # FRD: an accelerometer at rest reads -g on z


@pytest.mark.parametrize("axis,col,inertia,drag", [(1, PHI, P.ix, P.kphi), (2, THETA, P.iy, P.ktheta),
                                                   (3, PSI, P.iz, P.kpsi)])
def test_torque_step_matches_the_analytic_response(axis: int, col: int, inertia: float, drag: float) -> None:
    torque = 0.01
    u = [P.hover_thrust, 0, 0, 0]
    u[axis] = torque
    t = 0.5
    state = np.zeros(12)
    state[Z] = 10.0
    s, applied = Plant(full=False).step(state, u, t)
    assert applied[axis] == pytest.approx(torque, rel=1e-12)
    assert s[col] == pytest.approx(torque * t**2 / (2 * inertia), rel=1e-9)
    # Full plant: first-order rate with time constant I / K; angle is its integral.
    s, _ = Plant(full=True).step(state, u, t)
    tau = inertia / drag
    rate_inf = torque / drag
    assert s[col + 6] == pytest.approx(rate_inf * (1 - math.exp(-t / tau)), rel=1e-9)
    assert s[col] == pytest.approx(rate_inf * (t - tau * (1 - math.exp(-t / tau))), rel=1e-9)


def test_roll_step_couples_into_pitch_through_the_rotor_gyroscope_only_in_the_full_plant() -> None:
    state = np.zeros(12)
    u = [P.hover_thrust, 0.01, 0, 0]
    simplified, _ = Plant(full=False).step(state, u, 0.5)
    full, _ = Plant(full=True).step(state, u, 0.5)
    assert simplified[THETA] == 0.0
    assert full[THETA] != 0.0 and abs(full[THETA]) < 1e-3 * abs(full[PHI])


def _speeds(u: list[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    applied, actual, speeds = np.zeros(4), np.zeros(4), np.zeros(4)
    omega_r = mix(np.array(u, dtype=float), np.zeros(4), P.as_array(), applied, actual, speeds)
    return applied, actual, speeds, omega_r


def test_mixer_inverts_the_rotor_equations() -> None:
    u = [12.0, 0.2, -0.15, 0.05]
    applied, actual, w, omega_r = _speeds(u)
    f = P.b * w**2
    tau = P.d * w**2
    np.testing.assert_allclose(applied, u, rtol=1e-12)
    np.testing.assert_allclose(actual, u, rtol=1e-12)
    assert f.sum() == pytest.approx(u[0])
    assert P.arm * (f[2] - f[3]) == pytest.approx(u[1])
    assert P.arm * (f[0] - f[1]) == pytest.approx(u[2])
    assert tau[0] + tau[1] - tau[2] - tau[3] == pytest.approx(u[3])
    assert omega_r == pytest.approx(w[2] + w[3] - w[0] - w[1])


def test_mixer_saturates_rotor_speeds_and_keeps_attitude_before_thrust_and_yaw() -> None:
    applied, _, w, _ = _speeds([1000.0, 0.5, 0.0, 5.0])
    assert np.all(w <= P.omega_max + 1e-9) and np.all(w >= 0)
    assert applied[1] == pytest.approx(0.5)  # roll kept
    assert applied[0] < 1000.0 and applied[3] < 5.0  # thrust and yaw given up
    applied, _, w, _ = _speeds([-50.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(w, 0.0)
    assert applied[0] == 0.0  # no negative thrust


def test_motor_loss_reduces_actual_but_not_commanded_inputs() -> None:
    applied, actual, speeds = np.zeros(4), np.zeros(4), np.zeros(4)
    mix(np.array([P.hover_thrust, 0, 0, 0]), np.array([0.5, 0, 0, 0]), P.as_array(), applied, actual, speeds)
    assert applied[0] == pytest.approx(P.hover_thrust)
    assert actual[0] == pytest.approx(P.hover_thrust * (1 - 0.5 / 4))
    assert actual[2] < 0  # motor 1 (front) weaker: the nose drops


def test_an_accelerometer_without_drag_reads_the_thrust_alone() -> None:
    """Level, hovering thrust, moving at (2, -1, 0.5 up) m/s: the drag shows in the specific force
    unless it is taken out, which leaves -U_z / m along body z."""
    state = np.zeros(12)
    state[[plant.VX, plant.VY, VZ]] = [2.0, -1.0, 0.5]
    deriv, felt, f = np.zeros(12), np.zeros(12), np.zeros(3)
    derivative(state, np.array([P.hover_thrust, 0.0, 0.0, 0.0]), 0.0, np.zeros(6), P.as_array(), True, deriv)
    specific_force(state, deriv, P.as_array(), f)
    np.testing.assert_allclose(f, [-P.kx * 2.0 / P.m, P.ky * 1.0 / P.m, -P.g + P.kz * 0.5 / P.m], atol=1e-12)
    plant.without_drag(state, deriv, P.as_array(), felt)
    specific_force(state, felt, P.as_array(), f)
    np.testing.assert_allclose(f, [0.0, 0.0, -P.g], atol=1e-12)
