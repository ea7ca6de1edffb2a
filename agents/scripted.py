"""A simple scripted controller that uses only the sensor observation.

``SlotPursuitPolicy`` steers the robot towards a point a little ahead of its slot beside the
person, with the person's speed estimated from successive EMTM readings and odometry. It is
not the paper's controller (see ``agents.mpc``); it is a transparent baseline and the demo's
driver, and it shows that the observation alone suffices to hold the formation.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from accompany_gym.geometry import wrap_angle
from accompany_gym.observation import EmtmPose, OdomTwist


class SlotPursuitPolicy:
    """Pure pursuit of the slot ``rho_d`` beside the person, ``lookahead_m`` ahead of it.

    Implements the SB3 ``predict(obs, state, episode_start, deterministic)`` protocol on a
    single (unbatched) observation dict and returns a normalised action in [-1, 1]^2.
    """

    def __init__(
        self,
        rho_d_m: float,
        alpha_d_rad: float,
        max_speed_mps: float,
        max_turn_rate_radps: float,
        ctrl_dt_s: float = 1 / 30,
        lookahead_m: float = 0.8,
        gain_speed: float = 1.2,
        gain_turn: float = 2.5,
    ) -> None:
        self.rho_d = rho_d_m
        self.alpha_d = alpha_d_rad
        self.v_max = max_speed_mps
        self.w_max = max_turn_rate_radps
        self.dt = ctrl_dt_s
        self.lookahead = lookahead_m
        self.k_v = gain_speed
        self.k_w = gain_turn
        self.reset()

    @classmethod
    def for_env(cls, env: Any, **kwargs: Any) -> SlotPursuitPolicy:
        cfg = env.unwrapped.cfg
        return cls(
            cfg.formation.rho_d_m,
            cfg.formation.alpha_d_rad,
            cfg.robot.max_speed_mps,
            cfg.robot.max_turn_rate_radps,
            cfg.ctrl_dt_s,
            **kwargs,
        )

    def reset(self, seed: int | None = None) -> None:
        self._prev: tuple[float, float] | None = None
        self._v_h = 0.0

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        if episode_start is not None and bool(np.any(episode_start)):
            self.reset()
        px, py, pyaw = EmtmPose.decode(observation["emtm_pose"])
        v_odom, w_odom = OdomTwist.decode(observation["odom_twist"])
        # Person speed: their displacement in the robot frame plus the robot's own motion.
        if self._prev is not None:
            vx = (px - self._prev[0]) / self.dt + v_odom - w_odom * py
            vy = (py - self._prev[1]) / self.dt + w_odom * px
            along = vx * math.cos(pyaw) + vy * math.sin(pyaw)
            self._v_h += 0.1 * (min(max(along, 0.0), 2.0) - self._v_h)
        self._prev = (px, py)
        phi = pyaw + self.alpha_d
        hx, hy = math.cos(pyaw), math.sin(pyaw)
        tx = px + self.rho_d * math.cos(phi) + self.lookahead * hx
        ty = py + self.rho_d * math.sin(phi) + self.lookahead * hy
        bearing = math.atan2(ty, tx)
        v = self._v_h + self.k_v * (tx - self.lookahead)
        w = self.k_w * wrap_angle(bearing) if math.hypot(tx, ty) > 0.2 else 0.0
        action = np.array([v / self.v_max, w / self.w_max], dtype=np.float32)
        return np.clip(action, -1.0, 1.0), state
