"""A synthetic robot session for the deployment tests: what the drivers would deliver.

The robot drives with odometry twist ``(v, w)``; the person walks beside it at a fixed pose in
the robot frame; obstacles are discs whose robot-frame centre is a function of time. The EMTM
samples at 30 Hz with 20 ms latency, the LiDAR at 10 Hz (ray-cast with the simulator's own
caster, the person's disc included), odometry at 30 Hz. ``fault`` may drop or alter any
reading (return None to drop it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from accompany_gym.config import EnvConfig, LidarConfig
from accompany_gym.deploy.bag import ReplaySource
from accompany_gym.deploy.messages import EmtmPacket, ScanMsg, TwistMsg, quaternion_from_yaw
from accompany_gym.deploy.pipeline import ObservationPipeline
from accompany_gym.deploy.runner import DeployRunner, NullActuator, TickResult
from accompany_gym.deploy.safety import SafetyConfig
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
    fault: Callable[[object], object | None] | None = None

    def readings(self) -> list[tuple[float, object]]:
        out: list[tuple[float, object]] = []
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


class ConstPolicy:
    """Always the same normalised action; counts resets. ``action`` may be a callable of the
    observation, for policies that misbehave on cue."""

    def __init__(self, action=(0.5, 0.0)) -> None:
        self.action = action
        self.resets = 0
        self.calls = 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        a = self.action(obs) if callable(self.action) else self.action
        return np.asarray(a, dtype=np.float64), state

    def reset(self, seed=None) -> None:
        self.resets += 1


def run_session(
    session: Session, policy, safety: SafetyConfig | None = None, **runner_kw
) -> tuple[list[TickResult], DeployRunner]:
    cfg = session.env_config()
    pipe = ObservationPipeline(cfg)
    runner = DeployRunner(
        policy,
        [ReplaySource(session.readings())],
        NullActuator(),
        session.ctrl_hz,
        pipe,
        safety or SafetyConfig(),
        **runner_kw,
    )
    return [runner.tick(t) for t in session.ticks()], runner


def assert_command_stream_safe(results: list[TickResult], cfg: SafetyConfig, dt: float) -> None:
    """Finite, within the limits, and never changing faster than the ramps allow."""
    prev_v = prev_w = 0.0
    for r in results:
        v, w = r.safe.v_mps, r.safe.w_radps
        assert math.isfinite(v) and math.isfinite(w), r
        assert -cfg.max_reverse_speed_mps - 1e-12 <= v <= cfg.max_speed_mps + 1e-12, r
        assert abs(w) <= cfg.max_turn_rate_radps + 1e-12, r
        assert abs(v - prev_v) <= max(cfg.stop_decel_mps2, cfg.max_accel_mps2) * dt + 1e-9, r
        assert (
            abs(w - prev_w)
            <= max(cfg.stop_angular_decel_radps2, cfg.max_angular_accel_radps2) * dt + 1e-9
        ), r
        prev_v, prev_w = v, w


def first_time(results: list[TickResult], pred, after: float = -math.inf) -> float:
    for r in results:
        if r.t_s >= after and pred(r):
            return r.t_s
    return math.inf
