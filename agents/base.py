"""The policy protocol (defined in :mod:`accompany_gym.policy`, re-exported here) and what
every model-based controller reads from an env."""

from __future__ import annotations

from typing import Any

from accompany_gym.policy import Policy

__all__ = ["Policy", "controller_args", "tracker_for_env"]


def controller_args(env: Any) -> dict[str, Any]:
    """What every model-based controller reads from a SideBySide env: the formation, the
    controlled point, the control period and the robot's limits (keyword arguments)."""
    cfg = env.unwrapped.cfg
    return {
        "rho_d_m": cfg.formation.rho_d_m,
        "alpha_d_rad": cfg.formation.alpha_d_rad,
        "control_point_offset_m": cfg.robot.control_point_offset_m,
        "ctrl_dt_s": cfg.ctrl_dt_s,
        "max_speed_mps": cfg.robot.max_speed_mps,
        "max_turn_rate_radps": cfg.robot.max_turn_rate_radps,
    }


def tracker_for_env(env: Any) -> Any:
    """The shared perception, set to the env's tracker sample period."""
    from accompany_gym.perception import PersonTracker

    cfg = env.unwrapped.cfg
    return PersonTracker(
        cfg.ctrl_dt_s,
        cfg.robot.control_point_offset_m,
        sample_period_s=max(1.0 / cfg.emtm.rate_hz, cfg.sim_dt_s),
    )
