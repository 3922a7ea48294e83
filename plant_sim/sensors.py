"""Sensor models: steering angle, yaw-rate gyro, two-axis accelerometer, wheel speeds.

Each sample is truth + per-run bias + white noise, then rounded to the DBC
resolution (the resolution of the signal the sensor node puts on the bus). All
randomness comes from one seeded ``numpy.random.Generator``: same seed, same samples.

The accelerometer sits at the CoG, fixed to the body: it measures the specific force
(a - g_vec) in body axes, so once a wheel has lifted and the body rolls by phi_x
(and pitches by theta) it also sees gravity:
    a_y,meas = a_y cos(phi_x) + g sin(phi_x)
    a_x,meas = a_x cos(theta) - g sin(theta)
(small-angle split of the rotation about the tipping axis, vertical_loads.body_tilt).
"""
from __future__ import annotations

import math

import numpy as np

from .params import SensorParams

# DBC scale factors (trike.dbc); tests/plant_sim check these against the DBC.
RESOLUTION = {
    "SteerAngle": 0.0001,
    "SteerRate": 0.001,
    "YawRate": 0.0001,
    "AccelLat": 0.001,
    "AccelLong": 0.001,
    "WheelSpeedFront": 0.01,
    "WheelSpeedRearLeft": 0.01,
    "WheelSpeedRearRight": 0.01,
}
SIGNALS = tuple(RESOLUTION)


def quantize(value: float, step: float) -> float:
    """Round to the nearest multiple of ``step`` (the DBC resolution)."""
    return round(value / step) * step


class SensorModel:
    """Samples every sensor at once (one frame cycle)."""

    def __init__(self, params: SensorParams, rng: np.random.Generator) -> None:
        self.params = params
        self.rng = rng
        p = params
        # per-run (turn-on) biases, drawn once
        b = rng.standard_normal(4)
        self.bias = {
            "SteerAngle": p.steer_bias_sd * b[0],
            "YawRate": p.gyro_bias_sd * b[1],
            "AccelLat": p.accel_bias_sd * b[2],
            "AccelLong": p.accel_bias_sd * b[3],
        }
        self._noise = (p.steer_noise, p.steer_rate_noise, p.gyro_noise, p.accel_noise, p.accel_noise,
                       p.wheel_speed_noise, p.wheel_speed_noise, p.wheel_speed_noise)

    def sample(self, delta: float, delta_rate: float, yaw_rate: float, ax: float, ay: float,
               roll_x: float, pitch: float, g: float, wheel_speeds: tuple[float, float, float]) -> dict[str, float]:
        """Measured values (SI) of all sensor signals, keyed by DBC signal name."""
        n = self.rng.standard_normal(8)
        s = self._noise
        b = self.bias
        ay_m = ay * math.cos(roll_x) + g * math.sin(roll_x)
        ax_m = ax * math.cos(pitch) - g * math.sin(pitch)
        out = {
            "SteerAngle": delta + b["SteerAngle"] + s[0] * n[0],
            "SteerRate": delta_rate + s[1] * n[1],
            "YawRate": yaw_rate + b["YawRate"] + s[2] * n[2],
            "AccelLong": ax_m + b["AccelLong"] + s[3] * n[3],
            "AccelLat": ay_m + b["AccelLat"] + s[4] * n[4],
            # a wheel speed sensor measures |omega| R; it cannot read negative
            "WheelSpeedFront": max(0.0, wheel_speeds[0] + s[5] * n[5]),
            "WheelSpeedRearLeft": max(0.0, wheel_speeds[1] + s[6] * n[6]),
            "WheelSpeedRearRight": max(0.0, wheel_speeds[2] + s[7] * n[7]),
        }
        if self.params.quantize:
            for k, v in out.items():
                out[k] = quantize(float(v), RESOLUTION[k])
        else:
            for k, v in out.items():
                out[k] = float(v)
        return out
