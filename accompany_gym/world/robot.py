"""The robot's drive: from a commanded ``(v, w)`` to what the wheels actually do."""

from __future__ import annotations

from collections import deque

from accompany_gym.compiled import py_clamp
from accompany_gym.config import RobotConfig


class DiffDrive:
    """Saturation, optional wheel-speed limit, acceleration limits and actuation delay.

    Order per control step: the command is saturated to ``|v| <= max_speed_mps`` and
    ``|w| <= max_turn_rate_radps`` (and the wheel-speed limit, scaling both down), delayed by
    ``round(actuation_delay_s / ctrl_dt)`` steps, then rate-limited against the wheels' current
    velocity by the acceleration limits over ``ctrl_dt``.
    """

    def __init__(self, cfg: RobotConfig, ctrl_dt: float, v0: float = 0.0, w0: float = 0.0) -> None:
        self.cfg = cfg
        self.ctrl_dt = ctrl_dt
        self.v = v0
        self.w = w0
        n_delay = int(round(cfg.actuation_delay_s / ctrl_dt))
        self.queue: deque[tuple[float, float]] = deque([(v0, w0)] * n_delay)

    def saturate(self, v: float, w: float) -> tuple[float, float]:
        c = self.cfg
        v = py_clamp(v, -c.max_speed_mps, c.max_speed_mps)
        w = py_clamp(w, -c.max_turn_rate_radps, c.max_turn_rate_radps)
        if c.max_wheel_speed_mps is not None:
            need = abs(v) + abs(w) * 0.5 * c.wheel_base_m
            if need > c.max_wheel_speed_mps:
                scale = c.max_wheel_speed_mps / need
                v, w = v * scale, w * scale
        return v, w

    def apply(self, v_cmd: float, w_cmd: float) -> tuple[float, float]:
        """Takes the command for this control step; returns the wheels' ``(v, w)`` for it."""
        c = self.cfg
        v_cmd, w_cmd = self.saturate(v_cmd, w_cmd)
        if self.queue:
            self.queue.append((v_cmd, w_cmd))
            v_cmd, w_cmd = self.queue.popleft()
        dv = c.max_accel_mps2 * self.ctrl_dt
        dw = c.max_angular_accel_radps2 * self.ctrl_dt
        self.v = v = py_clamp(v_cmd, self.v - dv, self.v + dv)
        self.w = w = py_clamp(w_cmd, self.w - dw, self.w + dw)
        return v, w
