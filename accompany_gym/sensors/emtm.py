"""Electromagnetic tracking module (AmfiTrack-like): the person's pose relative to the robot.

The transmitter sits on the robot (``EmtmConfig.transmitter_pose_robot``), the receiver on the
person's torso. Each sample measures the receiver's planar pose in the transmitter frame:

* position noise with std ``sigma(r) = pos_noise_std_m * max(1, r / ref_range_m)**4``, capped
  at ``pos_noise_cap_m``; heading noise scaled alike;
* a smooth static bias field of the receiver's position (metal distortion): a sum of a few
  seeded sinusoids of wavelength ``bias_wavelength_m`` and amplitude ``bias_amplitude_m``;
* dropouts in bursts (a two-state Markov chain per sample) and total loss beyond
  ``max_range_m``;
* a status like the device's frames: TRACKING, UNCERTAIN (beyond ``uncertain_range_m``) or
  LOST, and a quality in [0, 1] that falls as the noise grows; a sample of quality below
  ``reject_quality`` is LOST, as the deployment's driver gate makes it.

The reading is then converted to the robot's base frame (the axle midpoint), which is what the
observation carries.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from accompany_gym.config import EmtmConfig
from accompany_gym.geometry import compose_pose, relative_pose, wrap_angle
from accompany_gym.sensors.base import NoiseStream, SampleClock

TRACKING = 0
UNCERTAIN = 1
LOST = 2
STATUS_NAMES = ("tracking", "uncertain", "lost")

_N_BIAS = 4


class EmtmReading(NamedTuple):
    """One EMTM sample in the robot's base frame (immutable).

    Attributes:
        x_m, y_m, yaw_rad: the person's pose relative to the robot (meaningless when LOST).
        status: TRACKING, UNCERTAIN or LOST.
        quality: 0 (useless) .. 1 (best).
        t_sample_s: when the sample was taken.
    """

    x_m: float
    y_m: float
    yaw_rad: float
    status: int
    quality: float
    t_sample_s: float

    @property
    def valid(self) -> bool:
        return self.status != LOST


class EmtmSensor:
    """The EMTM model. Call :meth:`update` every physics step and :meth:`read` at control steps."""

    def __init__(self, cfg: EmtmConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.clock: SampleClock[EmtmReading] = SampleClock(cfg.rate_hz, cfg.latency_s)
        self.noise = NoiseStream(rng, block=1024)
        self.in_burst = False
        self.last_valid: EmtmReading | None = None
        self._tx_offset = any(v != 0.0 for v in cfg.transmitter_pose_robot)
        # Bias field: per axis (x, y), _N_BIAS plane waves with random directions and phases.
        k = 2 * math.pi / cfg.bias_wavelength_m
        ang = rng.uniform(0, 2 * math.pi, size=(2, _N_BIAS))
        phase = rng.uniform(0, 2 * math.pi, size=(2, _N_BIAS))
        self._bias_waves = [
            [
                (float(k * math.cos(ang[a, i])), float(k * math.sin(ang[a, i])), float(phase[a, i]))
                for i in range(_N_BIAS)
            ]
            for a in range(2)
        ]
        self._bias_scale = cfg.bias_amplitude_m / math.sqrt(_N_BIAS / 2)

    def bias(self, x: float, y: float) -> tuple[float, float]:
        """The static bias [m] at receiver position (x, y) in the transmitter frame.

        Each axis is a sum of plane waves with RMS ``bias_amplitude_m`` over space.
        """
        if self._bias_scale == 0.0:
            return 0.0, 0.0
        sin = math.sin
        bx = 0.0
        for kx, ky, ph in self._bias_waves[0]:
            bx += sin(kx * x + ky * y + ph)
        by = 0.0
        for kx, ky, ph in self._bias_waves[1]:
            by += sin(kx * x + ky * y + ph)
        return self._bias_scale * bx, self._bias_scale * by

    def noise_std(self, r: float) -> tuple[float, float]:
        """Position and heading noise std at range ``r`` [m]."""
        c = self.cfg
        g = max(1.0, r / c.ref_range_m) ** 4
        return min(c.pos_noise_std_m * g, c.pos_noise_cap_m), min(
            c.yaw_noise_std_rad * g, c.yaw_noise_cap_rad
        )

    def quality(self, r: float) -> float:
        return min(1.0, (self.cfg.ref_range_m / max(r, 1e-9)) ** 4)

    def measure(
        self,
        t: float,
        robot_pose: tuple[float, float, float],
        person_pose: tuple[float, float, float],
    ) -> EmtmReading:
        """One sample at time ``t`` from the true robot axle pose and person pose (world)."""
        c = self.cfg
        tx = compose_pose(robot_pose, c.transmitter_pose_robot) if self._tx_offset else robot_pose
        rx, ry, ryaw = relative_pose(person_pose, tx)
        r = math.hypot(rx, ry)
        u = self.noise.uniform()
        if self.in_burst:
            if u < c.dropout_end_prob:
                self.in_burst = False
        elif u < c.dropout_start_prob:
            self.in_burst = True
        if self.in_burst or r > c.max_range_m:
            return EmtmReading(0.0, 0.0, 0.0, LOST, 0.0, t)
        s_pos, s_yaw = self.noise_std(r)
        bx, by = self.bias(rx, ry)
        mx, my, myaw = rx + bx, ry + by, ryaw
        if s_pos > 0.0:
            mx += s_pos * self.noise.normal()
            my += s_pos * self.noise.normal()
        if s_yaw > 0.0:
            myaw = wrap_angle(ryaw + s_yaw * self.noise.normal())
        if self._tx_offset:
            mx, my, myaw = compose_pose(c.transmitter_pose_robot, (mx, my, myaw))
        x, y, yaw = mx, my, myaw
        quality = self.quality(r)
        if quality < c.reject_quality:  # the driver's gate (after the draws: same stream)
            return EmtmReading(0.0, 0.0, 0.0, LOST, 0.0, t)
        status = TRACKING if r <= c.uncertain_range_m else UNCERTAIN
        return EmtmReading(x, y, yaw, status, quality, t)

    def update(
        self,
        t: float,
        robot_pose: tuple[float, float, float],
        person_pose: tuple[float, float, float],
    ) -> None:
        if self.clock.due(t):
            self.clock.push(t, self.measure(t, robot_pose, person_pose))

    def warm_start(
        self, robot_pose: tuple[float, float, float], person_pose: tuple[float, float, float]
    ) -> None:
        """At reset: a sample as if taken ``latency_s`` ago, visible now, so the first
        observation has a reading; the next sample follows on the grid from t = 0."""
        reading = self.measure(-self.cfg.latency_s, robot_pose, person_pose)
        self.clock.seed_history(-self.cfg.latency_s, reading)
        if reading.valid:
            self.last_valid = reading

    def read(self, t: float) -> tuple[EmtmReading | None, EmtmReading | None]:
        """The newest visible sample and the newest *valid* one (either may be None)."""
        for reading in self.clock.release(t):
            if reading.valid:
                self.last_valid = reading
        return self.clock.latest, self.last_valid
