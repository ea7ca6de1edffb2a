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
from numba import njit

from accompany_gym.compiled import hypot, py_max, py_min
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


#: Positions of the numbers :func:`_measure_kernel` reads from its ``params`` array: the
#: config's, the transmitter's pose on the robot (x, y, yaw), then the bias waves (per axis x,
#: y, ``_N_BIAS`` rows of (kx, ky, phase)), all in one array (each array or tuple argument
#: costs the compiled call more).
_P_START, _P_END, _P_MAX_R, _P_REF_R, _P_POS_STD, _P_POS_CAP = 0, 1, 2, 3, 4, 5
_P_YAW_STD, _P_YAW_CAP, _P_UNCERTAIN_R, _P_REJECT, _P_BIAS_SCALE = 6, 7, 8, 9, 10
_P_TX_X, _P_TX_Y, _P_TX_YAW, _P_WAVES = 11, 12, 13, 14
#: The most numbers one sample draws: a uniform, then up to three normals.
_MAX_NORMALS = 3


@njit(cache=True)
def _measure_kernel(
    robot_x: float,
    robot_y: float,
    robot_yaw: float,
    person_x: float,
    person_y: float,
    person_yaw: float,
    tx_offset: bool,
    params: np.ndarray,
    in_burst: bool,
    normals: np.ndarray,
    i_n: int,
    uniforms: np.ndarray,
    i_u: int,
) -> tuple[float, float, float, int, float, bool, int, int]:
    """:meth:`EmtmSensor.measure_python` as one compiled call, the same operations in the
    same order (bit for bit, tests/test_sensors.py): (x, y, yaw, status, quality, in_burst,
    next normal, next uniform). The caller guarantees one uniform and three normals left.
    (The poses come as six floats: a tuple argument costs the call more.) ``params``: see
    ``_P_*`` (``_N_BIAS`` bias waves per axis)."""
    tx_pose = (params[_P_TX_X], params[_P_TX_Y], params[_P_TX_YAW])
    robot = (robot_x, robot_y, robot_yaw)
    tx = compose_pose(robot, tx_pose) if tx_offset else robot
    rx, ry, ryaw = relative_pose((person_x, person_y, person_yaw), tx)
    r = hypot(rx, ry)
    u = uniforms[i_u]
    i_u += 1
    if in_burst:
        if u < params[_P_END]:
            in_burst = False
    elif u < params[_P_START]:
        in_burst = True
    if in_burst or r > params[_P_MAX_R]:
        return 0.0, 0.0, 0.0, LOST, 0.0, in_burst, i_n, i_u
    g = math.pow(py_max(1.0, r / params[_P_REF_R]), 4.0)
    s_pos = py_min(params[_P_POS_STD] * g, params[_P_POS_CAP])
    s_yaw = py_min(params[_P_YAW_STD] * g, params[_P_YAW_CAP])
    bx = 0.0
    by = 0.0
    scale = params[_P_BIAS_SCALE]
    if scale != 0.0:
        for i in range(_N_BIAS):
            j = _P_WAVES + 3 * i
            bx += math.sin(params[j] * rx + params[j + 1] * ry + params[j + 2])
        for i in range(_N_BIAS):
            j = _P_WAVES + 3 * (_N_BIAS + i)
            by += math.sin(params[j] * rx + params[j + 1] * ry + params[j + 2])
        bx = scale * bx
        by = scale * by
    mx, my, myaw = rx + bx, ry + by, ryaw
    if s_pos > 0.0:
        mx += s_pos * normals[i_n]
        my += s_pos * normals[i_n + 1]
        i_n += 2
    if s_yaw > 0.0:
        myaw = wrap_angle(ryaw + s_yaw * normals[i_n])
        i_n += 1
    if tx_offset:
        mx, my, myaw = compose_pose(tx_pose, (mx, my, myaw))
    quality = py_min(1.0, math.pow(params[_P_REF_R] / py_max(r, 1e-9), 4.0))
    if quality < params[_P_REJECT]:
        return 0.0, 0.0, 0.0, LOST, 0.0, in_burst, i_n, i_u
    status = TRACKING if r <= params[_P_UNCERTAIN_R] else UNCERTAIN
    return mx, my, myaw, status, quality, in_burst, i_n, i_u


def _as_pose(pose: tuple[float, float, float]) -> tuple[float, float, float]:
    """A pose as the compiled sample takes it: a tuple of three floats (an array or a list
    converted; a tuple as it is)."""
    if type(pose) is tuple:
        return pose
    return (float(pose[0]), float(pose[1]), float(pose[2]))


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
        # What the compiled sample reads (the same numbers as the fields above; _P_*).
        self._params = np.array(
            [
                cfg.dropout_start_prob, cfg.dropout_end_prob, cfg.max_range_m, cfg.ref_range_m,
                cfg.pos_noise_std_m, cfg.pos_noise_cap_m, cfg.yaw_noise_std_rad,
                cfg.yaw_noise_cap_rad, cfg.uncertain_range_m, cfg.reject_quality,
                self._bias_scale, *_as_pose(cfg.transmitter_pose_robot),
                *(v for axis in self._bias_waves for wave in axis for v in wave),
            ],
            dtype=np.float64,
        )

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
        """One sample at time ``t`` from the true robot axle pose and person pose (world):
        :meth:`measure_python` in one compiled call (the same numbers; near the end of a
        noise block, where the draws would refill it, the interpreted one)."""
        noise = self.noise
        i_n, i_u = noise.positions
        if noise.block - i_n < _MAX_NORMALS or noise.block - i_u < 1:
            return self.measure_python(t, robot_pose, person_pose)
        rx, ry, ryaw = _as_pose(robot_pose)
        px, py, pyaw = _as_pose(person_pose)
        x, y, yaw, status, quality, self.in_burst, i_n, i_u = _measure_kernel(
            rx, ry, ryaw, px, py, pyaw,
            self._tx_offset, self._params, self.in_burst,
            noise.normals_array, i_n, noise.uniforms_array, i_u,
        )
        noise.advance(i_n, i_u)
        return EmtmReading(x, y, yaw, status, quality, t)

    def measure_python(
        self,
        t: float,
        robot_pose: tuple[float, float, float],
        person_pose: tuple[float, float, float],
    ) -> EmtmReading:
        """:meth:`measure` in the interpreter (the reference its compiled call is tested
        against)."""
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
