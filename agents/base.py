"""The policy protocol (defined in :mod:`accompany_gym.policy`, re-exported here) and the one
description of the robot and the scene that every model-based controller is built from."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from accompany_gym.policy import Policy

__all__ = ["ControllerSpec", "Policy"]


@dataclass(frozen=True, eq=False)
class ControllerSpec:
    """The robot and the scene as a model-based controller sees them (SI units), read once
    from an env's configuration (:meth:`from_env`) instead of copied field by field into each
    controller: the formation, the controlled point, the control period, the robot's limits
    and size, the person's size, the LiDAR's geometry and the perception's sample period.

    ``lidar_angles`` None: no LiDAR model (the controllers that need one say so)."""

    rho_d_m: float
    alpha_d_rad: float
    control_point_offset_m: float
    ctrl_dt_s: float
    max_speed_mps: float
    max_turn_rate_radps: float
    max_accel_mps2: float = 3.0
    max_angular_accel_radps2: float = 6.0
    robot_radius_m: float = 0.25
    person_radius_m: float = 0.2
    lidar_angles: np.ndarray | None = None
    lidar_max_range_m: float = 10.0
    lidar_mount_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: The person tracker's sample period (the EMTM's, at least one physics step) [s];
    #: None: the control period.
    tracker_sample_period_s: float | None = None
    #: The observation carries the true state (``observation="privileged"``).
    privileged: bool = False
    #: The LiDAR sees bystanders' legs (pairs of narrow clusters), not their bodies.
    legs: bool = False

    @classmethod
    def from_env(cls, env: Any) -> ControllerSpec:
        """The spec of a SideBySide env, a registered env id's config target
        (:class:`accompany_gym.policy.PolicyTarget`), or anything with ``unwrapped.cfg``."""
        from accompany_gym.sensors.lidar import beam_angles

        cfg = env.unwrapped.cfg
        return cls(
            rho_d_m=cfg.formation.rho_d_m,
            alpha_d_rad=cfg.formation.alpha_d_rad,
            control_point_offset_m=cfg.robot.control_point_offset_m,
            ctrl_dt_s=cfg.ctrl_dt_s,
            max_speed_mps=cfg.robot.max_speed_mps,
            max_turn_rate_radps=cfg.robot.max_turn_rate_radps,
            max_accel_mps2=cfg.robot.max_accel_mps2,
            max_angular_accel_radps2=cfg.robot.max_angular_accel_radps2,
            robot_radius_m=cfg.robot.radius_m,
            person_radius_m=cfg.person.radius_m,
            lidar_angles=beam_angles(cfg.lidar),
            lidar_max_range_m=cfg.lidar.max_range_m,
            lidar_mount_pose=cfg.lidar.mount_pose_robot,
            tracker_sample_period_s=max(1.0 / cfg.emtm.rate_hz, cfg.sim_dt_s),
            privileged=cfg.observation == "privileged",
            legs=cfg.crowd.legs,
        )

    def replace(self, **changes: Any) -> ControllerSpec:
        """A copy with ``changes`` (e.g. another formation)."""
        return dataclasses.replace(self, **changes)

    def person_tracker(self) -> Any:
        """The shared perception (:class:`accompany_gym.perception.PersonTracker`) at this
        spec's control and sample periods."""
        from accompany_gym.perception import PersonTracker

        return PersonTracker(
            self.ctrl_dt_s,
            self.control_point_offset_m,
            sample_period_s=self.tracker_sample_period_s,
        )

    def require_lidar(self, who: str) -> np.ndarray:
        """The beam angles, or a clear error for a controller ``who`` that needs them."""
        if self.lidar_angles is None:
            raise ValueError(
                f"{who} needs the LiDAR's beam angles: build the spec with "
                "ControllerSpec.from_env(env) or give lidar_angles"
            )
        return np.asarray(self.lidar_angles, dtype=np.float64)
