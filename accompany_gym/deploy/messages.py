"""Plain readings that the deployment pipeline consumes, independent of any driver or ROS.

Every reading carries two times:

* ``arrival_s``: when it reached this process, on the **steady** clock of the run loop
  (``time.monotonic`` on the robot, the bag's receive time in a replay). Watchdogs use only
  this clock, so a jump of the wall clock or of a sensor's own clock cannot fool them.
* ``latency_s``: how long before arrival the sample was taken. A source that knows the sample
  stamp in the receiver's clock gives ``arrival - stamp``; a device with its own clock gives
  its configured latency. The sample time on the steady clock is ``arrival_s - latency_s``.

The message conversions from and to ROS types (``sensor_msgs/msg/LaserScan``,
``geometry_msgs/msg/PoseStamped``, ``geometry_msgs/msg/Twist``, ``nav_msgs/msg/Odometry``)
are plain functions on duck-typed messages, so they are tested without ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from accompany_gym.geometry import wrap_angle


@dataclass(frozen=True)
class EmtmPacket:
    """One tracker sample as the device gives it: the receiver's pose in the transmitter frame.

    Attributes:
        position_m: (x, y, z) of the receiver [m] in the transmitter frame (REP 103 axes).
        quaternion_xyzw: its orientation (x, y, z, w), any norm > 0.
        tracking: the device says the sample is tracked (not lost).
        quality: field quality in [0, 1] (1 best); ``nan`` if the device gives none.
        metal_distortion: distortion indicator in [0, 1] (0 none); ``nan`` if unknown.
        frame_id: the device's frame counter (``-1`` if unknown); repeats are dropped.
        status: an explicit status name ("tracking", "uncertain", "lost") if the source has
            one (a recorded session); otherwise the pipeline derives it.
        arrival_s, latency_s: see the module docstring.
    """

    position_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]
    tracking: bool
    quality: float
    metal_distortion: float
    frame_id: int
    arrival_s: float
    latency_s: float
    status: str | None = None

    @property
    def sample_s(self) -> float:
        return self.arrival_s - self.latency_s


@dataclass(frozen=True)
class ScanMsg:
    """A LaserScan-shaped reading with REP 117 semantics.

    ``ranges`` (float, (N,)): NaN = invalid, ``+inf`` = no return, ``-inf`` = too close.
    Beam ``i`` points at ``angle_min_rad + i * angle_increment_rad`` in the scanner frame.
    """

    angle_min_rad: float
    angle_increment_rad: float
    range_min_m: float
    range_max_m: float
    ranges: np.ndarray
    arrival_s: float
    latency_s: float

    @property
    def sample_s(self) -> float:
        return self.arrival_s - self.latency_s


@dataclass(frozen=True)
class TwistMsg:
    """The robot's measured twist (wheel odometry): ``v`` [m/s] forward, ``w`` [rad/s]."""

    v_mps: float
    w_radps: float
    arrival_s: float


# ----------------------------------------------------------------------------- quaternions


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading [rad] of the body x axis projected on the x-y plane (REP 103: yaw about z).

    Raises ValueError for a zero or non-finite quaternion.
    """
    n = x * x + y * y + z * z + w * w
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion (x, y, z, w) = {(x, y, z, w)} is zero or not finite")
    # The rotated body x axis: first column of the rotation matrix (unnormalised quaternion).
    fx = (w * w + x * x - y * y - z * z) / n
    fy = 2.0 * (x * y + w * z) / n
    return math.atan2(fy, fx)


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """The quaternion (x, y, z, w) of a rotation by ``yaw`` about z."""
    h = 0.5 * wrap_angle(yaw)
    return 0.0, 0.0, math.sin(h), math.cos(h)


# ----------------------------------------------------------------------------- ROS messages


def stamp_seconds(stamp: Any) -> float:
    """``builtin_interfaces/Time`` (``sec``, ``nanosec``) or ROS 1 (``secs``, ``nsecs``) -> s."""
    if hasattr(stamp, "nanosec"):
        return float(stamp.sec) + 1e-9 * float(stamp.nanosec)
    return float(stamp.secs) + 1e-9 * float(stamp.nsecs)


def scan_from_ros(msg: Any, arrival_s: float, latency_s: float) -> ScanMsg:
    """A ``sensor_msgs/LaserScan`` -> ScanMsg (ranges copied as float64)."""
    return ScanMsg(
        angle_min_rad=float(msg.angle_min),
        angle_increment_rad=float(msg.angle_increment),
        range_min_m=float(msg.range_min),
        range_max_m=float(msg.range_max),
        ranges=np.asarray(msg.ranges, dtype=np.float64).copy(),
        arrival_s=arrival_s,
        latency_s=latency_s,
    )


def emtm_from_ros_pose(
    msg: Any,
    arrival_s: float,
    latency_s: float,
    status: str | None = None,
    quality: float = math.nan,
) -> EmtmPacket:
    """A ``geometry_msgs/PoseStamped`` (receiver in the transmitter frame) -> EmtmPacket."""
    p, q = msg.pose.position, msg.pose.orientation
    return EmtmPacket(
        position_m=(float(p.x), float(p.y), float(p.z)),
        quaternion_xyzw=(float(q.x), float(q.y), float(q.z), float(q.w)),
        tracking=status != "lost",
        quality=quality,
        metal_distortion=math.nan,
        frame_id=-1,
        arrival_s=arrival_s,
        latency_s=latency_s,
        status=status,
    )


def twist_from_ros(msg: Any, arrival_s: float) -> TwistMsg:
    """``nav_msgs/Odometry`` (its ``twist.twist``) or ``geometry_msgs/Twist`` -> TwistMsg."""
    tw = msg.twist.twist if hasattr(msg, "twist") else msg
    return TwistMsg(float(tw.linear.x), float(tw.angular.z), arrival_s)


def emtm_status_from_ros(msg: Any) -> tuple[str, float] | None:
    """A ``diagnostic_msgs/DiagnosticArray`` on the EMTM status topic -> (status, quality).

    The first status entry's ``status`` value (else its ``message``) must be one of
    "tracking", "uncertain", "lost"; ``quality`` is a float string (NaN when absent).
    None for an empty or unknown status.
    """
    if not len(msg.status):
        return None
    st = msg.status[0]
    kv = {v.key: v.value for v in st.values}
    status = kv.get("status", st.message)
    if status not in ("tracking", "uncertain", "lost"):
        return None
    try:
        quality = float(kv.get("quality", "nan"))
    except ValueError:
        quality = math.nan
    return status, quality


def lost_emtm_packet(arrival_s: float, latency_s: float) -> EmtmPacket:
    """A sample the tracker reported as lost (no pose)."""
    return EmtmPacket(
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 0.0, 1.0),
        False,
        0.0,
        math.nan,
        -1,
        arrival_s,
        latency_s,
        "lost",
    )
