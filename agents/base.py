"""The one policy protocol: SB3's ``predict`` signature plus ``reset``.

Every controller (MPC, PID, scripted, learned) implements it, so one evaluation loop and the
deployment wrapper serve all of them.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Policy(Protocol):
    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """A normalised action in [-1, 1]^2 for one observation, and the recurrent state."""
        ...

    def reset(self, seed: int | None = None) -> None:
        """Forgets everything about the previous episode."""
        ...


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
