"""The one policy protocol, and what a policy is built for when there is no simulator.

:class:`Policy` is SB3's ``predict`` signature plus ``reset``: every controller (MPC, PID,
scripted, learned) implements it, so one evaluation loop and the deployment wrapper serve all
of them. It lives here, in the environment library, so that deployment can type the policy it
runs without importing ``agents``.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces

from accompany_gym.config import EnvConfig
from accompany_gym.observation import ObservationLayout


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


class PolicyTarget:
    """What policy builders read from an env (``unwrapped.cfg``, the spaces), without a
    simulator: ``agents.make_policy(name, PolicyTarget(cfg))`` builds a policy for the robot,
    ``PolicyTarget.for_id("SideBySide-v0")`` for a registered env as ``gym.make`` would."""

    def __init__(self, cfg: EnvConfig, env_id: str = "") -> None:
        self.cfg = cfg
        self.env_id = env_id
        self.layout = ObservationLayout.from_config(cfg)
        self.observation_space = self.layout.space()
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)

    @classmethod
    def for_id(cls, env_id: str, overrides: dict[str, Any] | None = None) -> PolicyTarget:
        from accompany_gym.scenarios import config_for_id

        return cls(config_for_id(env_id, overrides), env_id)

    @property
    def unwrapped(self) -> PolicyTarget:
        return self
