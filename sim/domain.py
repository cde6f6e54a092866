"""Domain randomisation: a flight under the conditions real vehicles differ in, drawn at random.

A detector trained on one airframe with one noise level and one way of reporting the IMU raises
false alarms on every other; `randomised_scenario` keeps a base flight (duration, rate, seed,
plant, switching law, reference, faults) and redraws those conditions, each independently:

    noise           z, roll, pitch, yaw: each std U(0, 3) x the base's std of that channel
    IMU noise       each gyro and each accelerometer axis: std U(0, 3) x IMU_NOISE_DENSITY x sqrt(rate_hz)
                    (a MEMS IMU's white-noise density; 0.0005 rad/s and 0.005 m/s^2 at 10 Hz)
    wind            force std and torque std each U(0, 2) x the base's; correlation time U(0.5, 2) x the base's
    airframe        around the base's airframe (today's by default), scaled consistently with
                    s = mass / base mass ~ U(0.8, 2.5) (0.8-2.5 kg for today's 1 kg) and size
                    c = s^(1/3) x U(0.9, 1.1):
                      arm            base x c
                      inertia        each axis base x s c^2 x U(0.8, 1.25)  (I ~ m l^2)
                      rotor inertia  base x s c^2 x U(0.7, 1.4)
                      rotors         hover speed base x U(0.8, 1.25) / sqrt(c) (bigger props turn slower),
                                     thrust coefficient b = m g / (4 hover speed^2), thrust/weight
                                     U(6.5, 10) sets the rotor speed limit (today 7.9; the paper's
                                     reference needs 6.1 at its steepest tilt), torque/thrust ratio
                                     d / b = base x c x U(0.8, 1.25)
                      drag           each translational axis base x s x log-U(0.5, 20) (today 0.01 N s/m,
                                     up to 0.2 N s/m per kg: real rotor drag); each rotational axis
                                     base damping rate (K / I) x the new I x log-U(0.5, 3)
    telemetry       gyro interval mean or instantaneous sample (1/2 each), accelerometer with or
                    without the drag (1/2 each), input delay and sensor delay each 0, 1 or 2 samples (1/3 each)
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .scenario import GyroSampling, Scenario

#: White-noise density of a MEMS IMU: gyro rad/s/sqrt(Hz), accelerometer m/s^2/sqrt(Hz) (about
#: 0.009 deg/s/sqrt(Hz) and 160 ug/sqrt(Hz)); an interval mean at rate f has std density x sqrt(f).
IMU_NOISE_DENSITY = {"gyro": 1.6e-4, "accel": 1.6e-3}
#: Largest input or sensor delay drawn, samples.
MAX_DRAWN_DELAY = 2

#: A second airframe, a 2.5 kg frame on 0.35 m arms with three times today's inertia and propellers
#: sized for it (today's thrust-to-weight 7.9 and hover rotor speed), in the scenario file's form.
HEAVY_AIRFRAME: dict[str, Any] = {
    "mass_kg": 2.5, "inertia_kg_m2": [0.0243, 0.0243, 0.0426], "arm_m": 0.35,
    "thrust_coeff_n_s2": 1.35e-4, "torque_coeff_n_m_s2": 4.0e-6, "rotor_inertia_kg_m2": 3.1e-4,
    "max_rotor_speed_rad_s": 600.0, "drag_n_s_m": [0.025, 0.025, 0.025], "rot_drag_n_m_s": [3.6e-3, 3.6e-3, 3.6e-3],
}


def randomised_scenario(rng: np.random.Generator, base: Scenario) -> Scenario:
    """`base` with noise, IMU noise, wind, airframe and telemetry model drawn as the module says."""
    data = base.to_dict()
    noise = base.noise_std
    imu_scale = math.sqrt(base.rate_hz)
    data["noise_std"] = {
        **{k: float(getattr(noise, k) * rng.uniform(0.0, 3.0)) for k in ("z", "roll", "pitch", "yaw")},
        **{k: (IMU_NOISE_DENSITY[k] * imu_scale * rng.uniform(0.0, 3.0, 3)).tolist() for k in ("gyro", "accel")},
    }
    wind = base.wind
    data["wind"] = {"force_std_n": float(wind.force_std_n * rng.uniform(0.0, 2.0)),
                    "torque_std_nm": float(wind.torque_std_nm * rng.uniform(0.0, 2.0)),
                    "corr_time_s": float(wind.corr_time_s * rng.uniform(0.5, 2.0))}
    data["airframe"] = _airframe(rng, base)
    data["telemetry"] = {
        "gyro": (GyroSampling.MEAN, GyroSampling.SAMPLE)[int(rng.integers(2))].value,
        "accel_drag": bool(rng.integers(2)),
        "input_delay_ticks": int(rng.integers(MAX_DRAWN_DELAY + 1)),
        "sensor_delay_ticks": int(rng.integers(MAX_DRAWN_DELAY + 1)),
    }
    return Scenario.from_dict(data, source="randomised scenario")


def _airframe(rng: np.random.Generator, base: Scenario) -> dict[str, Any]:
    """An airframe around the base's, in the scenario file's form (see the module docstring)."""
    p = base.airframe
    s = float(rng.uniform(0.8, 2.5))
    c = s ** (1.0 / 3.0) * float(rng.uniform(0.9, 1.1))
    mass = p.m * s
    inertia = np.array([p.ix, p.iy, p.iz]) * s * c * c * rng.uniform(0.8, 1.25, 3)
    hover_speed = math.sqrt(p.hover_thrust / (4.0 * p.b)) * float(rng.uniform(0.8, 1.25)) / math.sqrt(c)
    b = mass * p.g / (4.0 * hover_speed ** 2)
    damping = np.array([p.kphi / p.ix, p.ktheta / p.iy, p.kpsi / p.iz])
    values = {
        "mass_kg": mass,
        "inertia_kg_m2": inertia.tolist(),
        "arm_m": p.arm * c,
        "thrust_coeff_n_s2": b,
        "torque_coeff_n_m_s2": b * (p.d / p.b) * c * float(rng.uniform(0.8, 1.25)),
        "rotor_inertia_kg_m2": p.jt * s * c * c * float(rng.uniform(0.7, 1.4)),
        "max_rotor_speed_rad_s": hover_speed * math.sqrt(float(rng.uniform(6.5, 10.0))),
        "drag_n_s_m": (np.array([p.kx, p.ky, p.kz]) * s * _log_uniform(rng, 0.5, 20.0, 3)).tolist(),
        "rot_drag_n_m_s": (damping * inertia * _log_uniform(rng, 0.5, 3.0, 3)).tolist(),
    }
    return values


def _log_uniform(rng: np.random.Generator, lo: float, hi: float, n: int) -> np.ndarray:
    return np.exp(rng.uniform(math.log(lo), math.log(hi), n))
