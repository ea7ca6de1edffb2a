"""Synthetic robot sessions: what the drivers would deliver, for tests, benchmarks and the
stop-zone acceptance check.

The robot drives with odometry twist ``(v, w)``; the person walks beside it at a fixed pose in
the robot frame; obstacles are discs whose robot-frame centre is a function of time. The EMTM
samples at 30 Hz with 20 ms latency, the LiDAR at 10 Hz (ray-cast with the simulator's own
caster, the person's disc included; optional range noise and dropouts from a seeded
generator), odometry at 30 Hz. ``fault`` may drop or alter any reading (None drops it).
:meth:`Session.write_bag` writes the session as a ROS 2 bag.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from accompany_gym.config import EnvConfig, LidarConfig
from accompany_gym.deploy.messages import (
    EmtmPacket,
    ScanMsg,
    TwistMsg,
    quaternion_from_yaw,
    yaw_from_quaternion,
)
from accompany_gym.sensors.lidar import RayCaster, beam_angles

Obstacle = Callable[[float], tuple[float, float, float]]  # t -> (x, y, r) in the robot frame


@dataclass
class Session:
    duration_s: float = 4.0
    v_mps: float = 0.8
    w_radps: float = 0.0
    person_robot: tuple[float, float, float] = (0.0, 1.0, 0.0)
    obstacles: list[Obstacle] = field(default_factory=list)
    lidar: LidarConfig = field(default_factory=lambda: LidarConfig(num_beams=360))
    emtm_hz: float = 30.0
    lidar_hz: float = 10.0
    ctrl_hz: float = 30.0
    emtm_latency_s: float = 0.02
    person_radius_m: float = 0.2
    range_noise_std_m: float = 0.0
    dropout_prob: float = 0.0
    seed: int = 0
    fault: Callable[[Any], Any] | None = None

    def readings(self) -> list[tuple[float, Any]]:
        """(arrival time, reading) pairs sorted by arrival."""
        out: list[tuple[float, Any]] = []
        rng = np.random.default_rng(self.seed)
        caster = RayCaster(beam_angles(self.lidar), self.lidar.max_range_m)
        px, py, pyaw = self.person_robot
        inc = self.lidar.fov_rad / self.lidar.num_beams
        for k in range(int(self.duration_s * self.emtm_hz) + 1):
            ts = k / self.emtm_hz
            arrival = ts + self.emtm_latency_s
            p = EmtmPacket(
                (px, py, 0.0),
                quaternion_from_yaw(pyaw),
                True,
                1.0,
                0.0,
                k,
                arrival,
                self.emtm_latency_s,
            )
            out.append((arrival, p))
        for k in range(int(self.duration_s * self.lidar_hz) + 1):
            ts = k / self.lidar_hz
            discs = [o(ts) for o in self.obstacles] + [(px, py, self.person_radius_m)]
            centres = np.array([[d[0], d[1]] for d in discs])
            radii = np.array([d[2] for d in discs])
            ranges = caster.cast((0.0, 0.0, 0.0), centres, radii, np.zeros((0, 4)))
            if self.range_noise_std_m > 0:
                ranges = ranges + self.range_noise_std_m * rng.standard_normal(ranges.shape)
            if self.dropout_prob > 0:
                ranges[rng.random(ranges.shape) < self.dropout_prob] = np.nan
            out.append(
                (
                    ts,
                    ScanMsg(
                        self.lidar.angle_min_rad,
                        inc,
                        self.lidar.min_range_m,
                        self.lidar.max_range_m,
                        ranges,
                        ts,
                        0.0,
                    ),
                )
            )
        for k in range(int(self.duration_s * self.ctrl_hz) + 1):
            ts = k / self.ctrl_hz
            out.append((ts, TwistMsg(self.v_mps, self.w_radps, ts)))
        if self.fault is not None:
            kept = []
            for t, r in out:
                r2 = self.fault(r)
                if r2 is not None:
                    kept.append((getattr(r2, "arrival_s", t), r2))
            out = kept
        out.sort(key=lambda x: x[0])
        return out

    def env_config(self) -> EnvConfig:
        return EnvConfig().merged({"lidar": self.lidar.to_dict()})

    def ticks(self) -> list[float]:
        return [k / self.ctrl_hz for k in range(int(self.duration_s * self.ctrl_hz) + 1)]

    def write_bag(self, path: str | Path, ros1: bool = False) -> None:
        """Writes the readings into a ROS 2 (or ROS 1) bag; no cmd_vel: replay ticks on a grid."""
        from accompany_gym.deploy.bag import BagWriter

        with BagWriter(path, ros1=ros1) as w:
            for t, r in self.readings():
                if isinstance(r, EmtmPacket):
                    yaw = yaw_from_quaternion(*r.quaternion_xyzw)
                    pose = (r.position_m[0], r.position_m[1], yaw) if r.tracking else None
                    w.emtm(t, r.sample_s, pose, "tracking" if r.tracking else "lost", r.quality)
                elif isinstance(r, ScanMsg):
                    w.scan(
                        t,
                        r.sample_s,
                        r.ranges,
                        r.angle_min_rad,
                        r.angle_increment_rad,
                        r.range_min_m,
                        r.range_max_m,
                        1.0 / self.lidar_hz,
                    )
                else:
                    w.odom(t, r.v_mps, r.w_radps)


def zone_hazard(
    disc: Callable[[float], tuple[float, float, float]],
    t_end: float,
    footprint_radius_m: float,
    margin_m: float,
    length_m: float,
    half_width_m: float,
    dt_s: float = 1e-3,
) -> list[tuple[float, float]]:
    """When the disc overlaps the forward stop zone, from the geometry (not from a scan):
    intervals ``(start, end)`` sampled every ``dt_s``."""
    out: list[tuple[float, float]] = []
    start = None
    for t in np.arange(0.0, t_end, dt_s):
        x, y, r = disc(float(t))
        d_rect = math.hypot(
            max(
                0.0,
                abs(x - 0.5 * (footprint_radius_m + length_m))
                - 0.5 * (footprint_radius_m + length_m),
            ),
            max(0.0, abs(y) - half_width_m),
        )
        d_circ = math.hypot(x, y) - (footprint_radius_m + margin_m)
        inside = min(d_rect, d_circ) <= r
        if inside and start is None:
            start = float(t)
        elif not inside and start is not None:
            out.append((start, float(t)))
            start = None
    if start is not None:
        out.append((start, t_end))
    return out


@dataclass
class StopAcceptance:
    """Stop-zone behaviour against the hazard intervals (the Nav2 collision-monitor checks)."""

    hazards: list[tuple[float, float]]
    time_to_stop_command_s: list[float] = field(default_factory=list)
    time_to_zero_speed_s: list[float] = field(default_factory=list)
    stop_held_fraction: list[float] = field(default_factory=list)
    time_to_resume_s: list[float] = field(default_factory=list)
    false_stop_fraction: float = 0.0

    def passed(
        self,
        max_stop_s: float = 0.6,
        min_hold: float = 0.9,
        max_resume_s: float = 0.6,
        max_false: float = 0.05,
    ) -> bool:
        return (
            bool(self.hazards)
            and max(self.time_to_zero_speed_s) <= max_stop_s
            and min(self.stop_held_fraction) >= min_hold
            and max(self.time_to_resume_s) <= max_resume_s
            and self.false_stop_fraction <= max_false
        )


def stop_acceptance(
    results: list[Any], hazards: list[tuple[float, float]], grace_s: float = 0.6
) -> StopAcceptance:
    """Measures the safe command stream of replayed ticks against ``hazards``.

    A tick is *stopping* when the safety layer commands a stop for an obstacle
    (``obstacle_stop``: the speed ramps to zero at the stop deceleration). Per hazard: the time
    from its start to the first stopping tick and to zero speed, the fraction of its ticks
    that are stopping, and the time from its end to a non-stopping tick with speed > 0. False
    stops: stopping ticks outside every ``[start, end + grace_s]``, as a fraction of those ticks.
    """
    acc = StopAcceptance(hazards)
    t = np.array([r.t_s for r in results])
    stop = np.array([r.safe.state == "obstacle_stop" for r in results])
    v = np.array([r.safe.v_mps for r in results])
    free = np.ones(len(t), bool)
    for a, b in hazards:
        inside = (t >= a) & (t < b)
        free &= ~((t >= a) & (t < b + grace_s))
        after = t >= a
        i_stop = np.argmax(stop & after) if (stop & after).any() else None
        i_zero = np.argmax((v == 0.0) & after) if ((v == 0.0) & after).any() else None
        acc.time_to_stop_command_s.append(math.inf if i_stop is None else float(t[i_stop] - a))
        acc.time_to_zero_speed_s.append(math.inf if i_zero is None else float(t[i_zero] - a))
        acc.stop_held_fraction.append(float(stop[inside].mean()) if inside.any() else 0.0)
        go = (t >= b) & ~stop & (v > 0.0)
        acc.time_to_resume_s.append(float(t[np.argmax(go)] - b) if go.any() else math.inf)
    acc.false_stop_fraction = float(stop[free].mean()) if free.any() else 0.0
    return acc
