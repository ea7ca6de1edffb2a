"""Wheel odometry: the robot's twist as its wheel encoders report it.

It measures what the wheels do (the drive's ``(v, w)``), not the body's true motion: pushed
against an obstacle, the wheels still turn. White noise on both, and an optional random-walk
bias on the turn rate (gyro-free heading drift).
"""

from __future__ import annotations

import math

import numpy as np

from accompany_gym.config import OdometryConfig
from accompany_gym.sensors.base import NoiseStream


class Odometry:
    def __init__(self, cfg: OdometryConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.noise = NoiseStream(rng, block=1024)
        self.w_bias = 0.0

    def measure(self, v: float, w: float, dt: float) -> tuple[float, float]:
        """Measured ``(v [m/s], w [rad/s])`` for wheel twist ``(v, w)`` over a step ``dt``."""
        c = self.cfg
        if c.turn_rate_drift_radps_per_sqrt_s > 0:
            self.w_bias += c.turn_rate_drift_radps_per_sqrt_s * math.sqrt(dt) * self.noise.normal()
        v_m = v + c.speed_noise_std_mps * self.noise.normal() if c.speed_noise_std_mps else v
        w_m = w + self.w_bias
        if c.turn_rate_noise_std_radps:
            w_m += c.turn_rate_noise_std_radps * self.noise.normal()
        return v_m, w_m
