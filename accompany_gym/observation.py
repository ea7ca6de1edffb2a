"""The observation layout: the one contract shared by simulation, policies and deployment.

The observation is what the robot's own sensors give (a ``gymnasium.spaces.Dict``, float32,
finite bounds):

==================  ==========  =============================================================
key                 shape       meaning
==================  ==========  =============================================================
``emtm_pose``       (3,)        person's ``x [m], y [m], yaw [rad]`` in the robot base frame,
                                from the newest *valid* EMTM sample (zeros before the first)
``emtm_status``     (5,)        one-hot ``tracking, uncertain, lost`` of the newest sample,
                                its ``quality`` in [0, 1], and the ``age [s]`` of ``emtm_pose``
``lidar_ranges``    (B,)        ranges of the newest scan [m]; no return and invalid beams read
                                ``max_range_m``, returns closer than ``min_range_m`` read 0
``lidar_age``       (1,)        age of that scan [s]
``odom_twist``      (2,)        measured forward speed [m/s] and turn rate [rad/s]
==================  ==========  =============================================================

Ages are rounded to whole microseconds and saturate at ``EnvConfig.max_age_s``: stamps that
went through a nanosecond clock (ROS time, a bag) then give the very same observation as the
simulator's float clock. The privileged variant adds the truth:
``zeta`` (rho, alpha, beta), ``zeta_desired``, ``person_velocity`` (v_h, w_h),
``robot_velocity`` (v, w) and ``nearest_obstacles`` (the K nearest obstacle surface points in
the robot frame, flattened as ``x1, y1, x2, y2, ...``, padded with ``(lidar max range, 0)``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from functools import cached_property
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces
from numba import njit

from accompany_gym.compiled import py_clamp
from accompany_gym.config import EnvConfig
from accompany_gym.sensors.emtm import LOST, TRACKING, UNCERTAIN, EmtmReading

NUM_NEAREST_OBSTACLES = 4


class EmtmStatus(NamedTuple):
    """The fields of ``emtm_status``, in order: the one place that knows the positions."""

    tracking: float  # 1 when the newest sample is TRACKING
    uncertain: float  # 1 when it is UNCERTAIN
    lost: float  # 1 when it is LOST
    quality: float  # of the newest sample, [0, 1]
    age_s: float  # age of ``emtm_pose`` (the newest *valid* sample) [s]

    @classmethod
    def decode(cls, vector: Any) -> EmtmStatus:
        v = vector.tolist() if isinstance(vector, np.ndarray) else vector  # (exact floats)
        return cls(float(v[0]), float(v[1]), float(v[2]), float(v[3]), float(v[4]))

    @property
    def newest_valid(self) -> bool:
        """The newest sample is not LOST (False when the flag is NaN)."""
        return self.lost < 0.5


class EmtmPose(NamedTuple):
    """The fields of ``emtm_pose``: the person in the robot's base frame."""

    x_m: float
    y_m: float
    yaw_rad: float

    @classmethod
    def decode(cls, vector: Any) -> EmtmPose:
        v = vector.tolist() if isinstance(vector, np.ndarray) else vector  # (exact floats)
        return cls(float(v[0]), float(v[1]), float(v[2]))


class OdomTwist(NamedTuple):
    """The fields of ``odom_twist``."""

    v_mps: float
    w_radps: float

    @classmethod
    def decode(cls, vector: Any) -> OdomTwist:
        return cls(float(vector[0]), float(vector[1]))
_PI_F32 = float(np.nextafter(np.float32(math.pi), np.float32(0.0)))
SENSOR_KEYS = ("emtm_pose", "emtm_status", "lidar_ranges", "lidar_age", "odom_twist")
PRIVILEGED_KEYS = ("zeta", "zeta_desired", "person_velocity", "robot_velocity", "nearest_obstacles")


@dataclass(frozen=True)
class ObservationLayout:
    """Everything that fixes the shapes and bounds of the observation."""

    num_beams: int
    lidar_max_range_m: float
    lidar_min_range_m: float
    emtm_max_range_m: float
    max_age_s: float
    max_speed_mps: float
    max_turn_rate_radps: float
    rho_max_m: float
    privileged: bool

    @classmethod
    def from_config(cls, cfg: EnvConfig) -> ObservationLayout:
        return cls(
            num_beams=cfg.lidar.num_beams,
            lidar_max_range_m=cfg.lidar.max_range_m,
            lidar_min_range_m=cfg.lidar.min_range_m,
            emtm_max_range_m=cfg.emtm.max_range_m,
            max_age_s=cfg.max_age_s,
            max_speed_mps=cfg.robot.max_speed_mps,
            max_turn_rate_radps=cfg.robot.max_turn_rate_radps,
            rho_max_m=2.0 * cfg.rho_lost_m,
            privileged=cfg.observation == "privileged",
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def keys(self) -> tuple[str, ...]:
        return SENSOR_KEYS + (PRIVILEGED_KEYS if self.privileged else ())

    @cached_property
    def twist_limits(self) -> tuple[float, float]:
        """Bounds of ``odom_twist``: |v| [m/s] and |w| [rad/s] (twice the robot's limits + 1,
        room for odometry noise and slip)."""
        return 2 * self.max_speed_mps + 1.0, 2 * self.max_turn_rate_radps + 1.0

    def space(self) -> spaces.Dict:
        f32 = np.float32
        pi = math.pi
        # The EMTM may report a little beyond max range (noise); the box leaves room for it.
        r = self.emtm_max_range_m + 1.0
        twist_hi = np.array(self.twist_limits, f32)
        d: dict[str, spaces.Space[Any]] = {
            "emtm_pose": spaces.Box(
                np.array([-r, -r, -pi], f32), np.array([r, r, pi], f32), dtype=f32
            ),
            "emtm_status": spaces.Box(
                np.zeros(5, f32), np.array([1, 1, 1, 1, self.max_age_s], f32), dtype=f32
            ),
            "lidar_ranges": spaces.Box(0.0, self.lidar_max_range_m, (self.num_beams,), dtype=f32),
            "lidar_age": spaces.Box(0.0, self.max_age_s, (1,), dtype=f32),
            "odom_twist": spaces.Box(-twist_hi, twist_hi, dtype=f32),
        }
        if self.privileged:
            zlo = np.array([0.0, -pi, -pi], f32)
            zhi = np.array([self.rho_max_m, pi, pi], f32)
            vel_hi = np.array(
                [2 * self.max_speed_mps + 1.0, 2 * self.max_turn_rate_radps + 4.0], f32
            )
            rr = self.lidar_max_range_m
            d.update(
                zeta=spaces.Box(zlo, zhi, dtype=f32),
                zeta_desired=spaces.Box(zlo, zhi, dtype=f32),
                person_velocity=spaces.Box(-vel_hi, vel_hi, dtype=f32),
                robot_velocity=spaces.Box(-vel_hi, vel_hi, dtype=f32),
                nearest_obstacles=spaces.Box(-rr, rr, (2 * NUM_NEAREST_OBSTACLES,), dtype=f32),
            )
        return spaces.Dict(d)


class ScanPoints:
    """The one conversion of an observation scan into points in the robot's base frame, and
    of which of them are obstacle returns: not "no return" (which reads ``max_range_m``) and not
    the tracked person's own returns. A return reading 0 (closer than the scanner's minimum
    range, REP 117's -inf) is an obstacle at the scanner. The beam directions are computed once.

    Args:
        angles: beam angles in the sensor frame [rad], (B,).
        max_range_m: the scanner's maximum range (the observation's "no return" value).
        mount_pose: the sensor's pose in the robot's base frame (x [m], y [m], yaw [rad]).
    """

    def __init__(
        self,
        angles: np.ndarray,
        max_range_m: float,
        mount_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        mx, my, myaw = (float(v) for v in mount_pose)
        self.angles = np.asarray(angles, dtype=np.float64) + myaw  # in the robot frame
        self.cos = np.cos(self.angles)
        self.sin = np.sin(self.angles)
        self.mount_xy = (mx, my)
        self._offset = mx != 0.0 or my != 0.0
        # "no return" is max range as float32 in the observation: returns lie below it.
        self.no_return = float(np.float32(max_range_m))

    def xy(
        self, r: np.ndarray, origin: tuple[float, float, float] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Every beam's point (B,), (B,) [m] for ranges ``r`` (float64), in the robot frame
        of the scan or, with ``origin`` (where the robot was when the scan was taken, in the
        frame wanted: :meth:`accompany_gym.perception.PersonTracker.scan_origin`), in that
        frame."""
        x = r * self.cos
        y = r * self.sin
        if self._offset:
            x += self.mount_xy[0]
            y += self.mount_xy[1]
        if origin is not None:
            x, y = self.moved(x, y, origin)
        return x, y

    def points(
        self,
        r: np.ndarray,
        origin: tuple[float, float, float] | None = None,
        person_xy: tuple[float, float] | None = None,
        person_exclusion_m: float = 0.0,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`xy` and :meth:`returns` of those points in one compiled pass, the same
        numbers (``_points_kernel``; tests/test_sensors.py checks it bit for bit): ``(x, y,
        keep)`` for ranges ``r`` (float64), moved to ``origin``'s frame when given, the
        person's returns (``person_xy`` in that frame) left out of ``keep``."""
        moved = origin is not None
        ox, oy, oc, osin = 0.0, 0.0, 1.0, 0.0
        if origin is not None:
            ox, oy = float(origin[0]), float(origin[1])
            oc, osin = math.cos(origin[2]), math.sin(origin[2])
        has_person = person_xy is not None
        hx, hy = (float(person_xy[0]), float(person_xy[1])) if person_xy is not None else (0.0, 0.0)
        return _points_kernel(
            np.ascontiguousarray(r, dtype=np.float64), self.cos, self.sin, self._offset,
            float(self.mount_xy[0]), float(self.mount_xy[1]), moved, ox, oy, oc, osin,
            self.no_return, has_person, hx, hy, float(person_exclusion_m),
        )  # fmt: skip

    @staticmethod
    def moved(x: Any, y: Any, origin: tuple[float, float, float]) -> tuple[Any, Any]:
        """Points (arrays or floats) in the robot frame of a scan, in the frame ``origin`` is
        given in (where the robot was when the scan was taken, in its frame now)."""
        ox, oy, oyaw = origin
        c, s = math.cos(oyaw), math.sin(oyaw)
        return ox + c * x - s * y, oy + s * x + c * y

    def returns(
        self,
        r: np.ndarray,
        x: np.ndarray,
        y: np.ndarray,
        person_xy: tuple[float, float] | None = None,
        person_exclusion_m: float = 0.0,
    ) -> np.ndarray:
        """Mask (B,) of the beams that hit an obstacle: a return, farther than
        ``person_exclusion_m`` from ``person_xy`` (the person's position in the robot frame)."""
        keep = r < self.no_return
        if person_xy is not None:
            keep &= np.hypot(x - person_xy[0], y - person_xy[1]) > person_exclusion_m
        return keep


@njit(cache=True)
def _points_kernel(
    r: np.ndarray,
    cos: np.ndarray,
    sin: np.ndarray,
    offset: bool,
    mx: float,
    my: float,
    moved: bool,
    ox: float,
    oy: float,
    oc: float,
    osin: float,
    no_return: float,
    has_person: bool,
    hx: float,
    hy: float,
    exclusion: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`ScanPoints.points`: each beam's point and whether it is an obstacle return, in
    the arithmetic of :meth:`ScanPoints.xy`, :meth:`ScanPoints.moved` and
    :meth:`ScanPoints.returns` (the C library's ``hypot``, as ``np.hypot``)."""
    n = r.shape[0]
    x = np.empty(n)
    y = np.empty(n)
    keep = np.empty(n, dtype=np.bool_)
    for i in range(n):
        xi = r[i] * cos[i]
        yi = r[i] * sin[i]
        if offset:
            xi += mx
            yi += my
        if moved:
            xi, yi = ox + oc * xi - osin * yi, oy + osin * xi + oc * yi
        x[i] = xi
        y[i] = yi
        k = r[i] < no_return
        if has_person and k:
            k = math.hypot(xi - hx, yi - hy) > exclusion
        keep[i] = k
    return x, y, keep


#: Ages are rounded to this many decimals [s]: 1 us, far above the 1 ns of a ROS stamp.
AGE_DECIMALS = 6


_SCALE_US = 10.0**AGE_DECIMALS
#: Below this |x * 1e6| the product's rounding error (under 2**-22) cannot move it across a
#: half-integer that ``_TIE_GUARD`` keeps it away from.
_FAST_LIMIT = 2.0**31
_TIE_GUARD = 0.4999


def round_to_us(x: float) -> float:
    """``round(x, AGE_DECIMALS)``, bit for bit, without its decimal conversion.

    CPython rounds a float to ``n`` decimals through a correctly rounded decimal string and
    back (about a microsecond). The result is the double nearest to ``N / 10**6``, ``N`` the
    integer nearest to the exact ``x * 10**6`` (ties to even); IEEE division of the exact
    ``N`` by the exact ``10**6`` rounds to that same double. ``N`` is ``round(x * 1e6)``
    unless the product lies within about 2**-22 of a half-integer: there (and for huge,
    infinite or NaN ``x``) this falls back to ``round``. ``N == 0`` keeps the sign of ``x``,
    as ``round`` does. Checked against ``round`` in tests/test_sensors.py.
    """
    y = x * _SCALE_US
    if -_FAST_LIMIT < y < _FAST_LIMIT:
        n = round(y)
        d = y - n
        if -_TIE_GUARD < d < _TIE_GUARD:
            return n / _SCALE_US if n else math.copysign(0.0, x)
    return round(x, AGE_DECIMALS)


def sample_age(t: float, t_sample: float, max_age_s: float) -> float:
    """Age of a sample taken at ``t_sample`` seen at ``t`` [s]: in [0, ``max_age_s``],
    rounded to 1 us (see the module docstring)."""
    return py_clamp(round_to_us(t - t_sample), 0.0, max_age_s)


def encode_scan(ranges: np.ndarray, max_range_m: float) -> np.ndarray:
    """REP 117 ranges -> observation ranges (float32, finite, in [0, max_range_m]).

    ``+inf`` (no return) and ``NaN`` (invalid) read ``max_range_m``; ``-inf`` (too close) reads 0.
    """
    # NaN and +inf both fail "r <= max": they read max range; -inf is lifted to 0 by maximum.
    out = np.where(ranges <= max_range_m, ranges, max_range_m)
    np.maximum(out, 0.0, out=out)
    return out.astype(np.float32)


def emtm_fields(
    latest: EmtmReading | None,
    last_valid: EmtmReading | None,
    t: float,
    layout: ObservationLayout,
) -> tuple[float, ...]:
    """EMTM readings -> the 8 numbers of ``emtm_pose`` then ``emtm_status``, in their order
    (:class:`EmtmPose`, :class:`EmtmStatus`), as Python floats."""
    status = LOST if latest is None else latest.status
    quality = 0.0 if latest is None else latest.quality
    if last_valid is None:
        x = y = yaw = 0.0
        age = layout.max_age_s
    else:
        r = layout.emtm_max_range_m + 1.0
        x = py_clamp(last_valid.x_m, -r, r)
        y = py_clamp(last_valid.y_m, -r, r)
        # float32 rounding of a yaw near pi could step just outside [-pi, pi].
        yaw = py_clamp(last_valid.yaw_rad, -_PI_F32, _PI_F32)
        age = sample_age(t, last_valid.t_sample_s, layout.max_age_s)
    return (
        x,
        y,
        yaw,
        1.0 if status == TRACKING else 0.0,
        1.0 if status == UNCERTAIN else 0.0,
        1.0 if status == LOST else 0.0,
        quality,
        age,
    )


def sensor_observation(
    layout: ObservationLayout,
    emtm_latest: EmtmReading | None,
    emtm_last_valid: EmtmReading | None,
    scan_ranges: np.ndarray,
    scan_t: float,
    odom_twist: tuple[float, float],
    t: float,
) -> dict[str, np.ndarray]:
    """The sensor part of the observation at time ``t`` [s].

    The simulator and the deployment pipeline both call this, so a policy sees the same
    numbers from the same readings.

    Args:
        emtm_latest, emtm_last_valid: the newest EMTM sample and the newest valid one.
        scan_ranges: the newest scan, already :func:`encode_scan`-ed (float32, (num_beams,)).
        scan_t: when that scan was taken [s].
        odom_twist: measured ``(v [m/s], w [rad/s])``.

    The small entries are views of one float32 array made fresh for each call (one
    conversion instead of four; no two entries share an element, no two calls an array).
    """
    v_lim, w_lim = layout.twist_limits
    small = np.array(
        (
            *emtm_fields(emtm_latest, emtm_last_valid, t, layout),
            sample_age(t, scan_t, layout.max_age_s),
            py_clamp(float(odom_twist[0]), -v_lim, v_lim),
            py_clamp(float(odom_twist[1]), -w_lim, w_lim),
        ),
        np.float32,
    )
    return {
        "emtm_pose": small[0:3],
        "emtm_status": small[3:8],
        "lidar_ranges": scan_ranges.copy(),
        "lidar_age": small[8:9],
        "odom_twist": small[9:11],
    }
