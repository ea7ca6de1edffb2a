"""Angles and planar frames: the one place where the conventions live.

Conventions (ROS REP 103): x forward, y left, yaw counter-clockwise, angles wrapped to
[-pi, pi). A planar pose is ``(x, y, yaw)`` in metres and radians. Frame names appear in
variable names: ``pose_world`` is a pose in the world frame, ``p_rel_robot`` a point
expressed in the robot's body frame.

The scalar helpers use :mod:`math` on purpose: they run on the environment's hot path,
where numpy's per-call overhead on 2- and 3-element arrays would dominate. Those marked
``register_jitable`` also compile into the env's kernels unchanged (the same source, the same
floating-point operations; :mod:`accompany_gym.compiled`).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numba.extending import register_jitable
from numpy.typing import ArrayLike, NDArray

TWO_PI = 2.0 * math.pi


@register_jitable
def wrap_angle(angle: float) -> float:
    """Wraps a scalar angle [rad] to [-pi, pi)."""
    return (angle + math.pi) % TWO_PI - math.pi


def wrap_angles(angles: ArrayLike) -> NDArray[np.float64]:
    """Wraps an array of angles [rad] to [-pi, pi), element-wise."""
    a = np.asarray(angles, dtype=np.float64)
    return np.mod(a + math.pi, TWO_PI) - math.pi


@register_jitable
def world_to_body(
    x_world: float, y_world: float, body_x: float, body_y: float, body_yaw: float
) -> tuple[float, float]:
    """Expresses a world point in the frame of a body at ``(body_x, body_y, body_yaw)``."""
    dx = x_world - body_x
    dy = y_world - body_y
    c = math.cos(body_yaw)
    s = math.sin(body_yaw)
    return c * dx + s * dy, -s * dx + c * dy


@register_jitable
def body_to_world(
    x_body: float, y_body: float, body_x: float, body_y: float, body_yaw: float
) -> tuple[float, float]:
    """Expresses a point given in a body's frame in the world frame."""
    c = math.cos(body_yaw)
    s = math.sin(body_yaw)
    return body_x + c * x_body - s * y_body, body_y + s * x_body + c * y_body


@register_jitable
def relative_pose(
    pose_world: tuple[float, float, float], ref_world: tuple[float, float, float]
) -> tuple[float, float, float]:
    """The pose ``pose_world`` seen from the frame ``ref_world``: (x, y, yaw) in that frame."""
    x, y = world_to_body(pose_world[0], pose_world[1], *ref_world)
    return x, y, wrap_angle(pose_world[2] - ref_world[2])


@register_jitable
def compose_pose(
    ref_world: tuple[float, float, float], pose_rel: tuple[float, float, float]
) -> tuple[float, float, float]:
    """Inverse of :func:`relative_pose`: a pose given in frame ``ref_world``, in the world."""
    x, y = body_to_world(pose_rel[0], pose_rel[1], *ref_world)
    return x, y, wrap_angle(ref_world[2] + pose_rel[2])


@register_jitable
def unicycle_step(
    x: float, y: float, yaw: float, v: float, w: float, dt: float
) -> tuple[float, float, float]:
    """Exact zero-order-hold integration of the unicycle ``x' = v cos yaw, y' = v sin yaw, yaw' = w``.

    Over one step with constant (v, w) the body moves along a circular arc; its chord has
    length ``2 v/w sin(w dt/2)`` and points along ``yaw + w dt/2``. The returned yaw is wrapped.
    """
    chord, mid_yaw = unicycle_chord(yaw, v, w, dt)
    return (
        x + chord * math.cos(mid_yaw),
        y + chord * math.sin(mid_yaw),
        wrap_angle(yaw + w * dt),
    )


@register_jitable
def unicycle_chord(yaw: float, v: float, w: float, dt: float) -> tuple[float, float]:
    """Length and direction of the chord travelled by a unicycle in one ZOH step."""
    half = 0.5 * w * dt
    # sin(h)/h -> 1 - h^2/6 for small h keeps the formula exact to round-off near w = 0.
    sinc = math.sin(half) / half if abs(half) > 1e-6 else 1.0 - half * half / 6.0
    return v * dt * sinc, yaw + half


class OdometryPath:
    """The robot's dead-reckoned path over its last ``maxlen`` samples: where it was at an
    earlier time, in the odometry frame, and where it was seen from where it is now.

    Each sample is ``(t [s], pose, twist)``, the twist ``(v [m/s], w [rad/s])`` being the one
    held over the step that *led* to the pose (zero-order hold), so a pose between two samples
    is exact under that hold (:func:`unicycle_step` from the earlier one). A time before the
    oldest sample steps back along the oldest sample's twist.

    The one definition for whoever must place an old reading (a scan taken before now) in the
    robot's frame now: :class:`accompany_gym.perception.PersonTracker` and the deployment's
    safety layer.
    """

    def __init__(self, maxlen: int) -> None:
        if maxlen < 1:
            raise ValueError(f"OdometryPath needs room for at least 1 sample, got maxlen={maxlen}")
        self.samples: deque[tuple[float, tuple[float, float, float], tuple[float, float]]] = deque(
            maxlen=maxlen
        )

    def __len__(self) -> int:
        return len(self.samples)

    def clear(self) -> None:
        self.samples.clear()

    def append(
        self, t: float, pose: tuple[float, float, float], twist: tuple[float, float]
    ) -> None:
        self.samples.append((t, pose, twist))

    @property
    def latest(self) -> tuple[float, tuple[float, float, float]]:
        """The newest ``(t, pose)``."""
        t, pose, _ = self.samples[-1]
        return t, pose

    def pose_at(self, t: float) -> tuple[float, float, float]:
        """The pose at time ``t`` [s] (the newest one for ``t`` at or after the newest sample)."""
        path = self.samples
        if not path:
            raise ValueError("OdometryPath.pose_at: no sample yet (append one first)")
        for k in range(len(path) - 1, -1, -1):
            t_k, pose_k, _ = path[k]
            if t_k <= t + 1e-12:
                if k == len(path) - 1 or t - t_k <= 1e-12:
                    return pose_k
                v, w = path[k + 1][2]
                return unicycle_step(*pose_k, v, w, t - t_k)
        t_0, pose_0, (v, w) = path[0]
        return unicycle_step(*pose_0, v, w, t - t_0)

    def origin(self, age_s: float) -> tuple[float, float, float] | None:
        """Where the robot was ``age_s`` [s] before the newest sample, in its frame at that
        sample; None for no sample yet, an age of 0, or one that is not a finite time >= 0."""
        age = float(age_s)
        if not self.samples or not (0.0 < age < 1e3):
            return None
        t, pose = self.latest
        return relative_pose(self.pose_at(t - age), pose)
