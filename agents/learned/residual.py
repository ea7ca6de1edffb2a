"""A residual policy: a learned correction on top of a model-based controller.

The learner's action ``a`` in [-1, 1]^2 is added, scaled, to the base policy's (the MPC by
default): the env receives ``clip(base(obs) + scale * a, -1, 1)``. With ``a = 0`` the robot is
driven by the base alone, so RL starts from the expert's behaviour instead of from scratch.
The base's incremental state follows the applied action (``observe_action``), and the
features' "previous action" is the applied one, exactly as :class:`LearnedPolicy` replays it
from a bundle with ``residual = {"base": ..., "scale": ...}``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from agents.learned.rl import FeatureObservation


class ResidualAction(gym.Wrapper):
    """Wraps a :class:`FeatureObservation` env; see the module docstring.

    ``info["base_action"]`` and ``info["applied_action"]`` report both parts.
    """

    def __init__(self, env: FeatureObservation, base: str = "mpc", scale: float = 0.2) -> None:
        if not isinstance(env, FeatureObservation):
            raise TypeError(
                "ResidualAction wraps a FeatureObservation env (it reads the raw observation)"
            )
        if not 0.0 < scale <= 2.0:
            raise ValueError(
                f"scale must be in (0, 2] (a fraction of the action range), got {scale}"
            )
        super().__init__(env)
        from agents import make_policy

        self.base_name = base
        self.scale = float(scale)
        self.base = make_policy(base, env.unwrapped)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.base.reset()
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        base, _ = self.base.predict(self.env.last_observation)  # type: ignore[attr-defined]
        applied = np.clip(base + self.scale * a, -1.0, 1.0).astype(np.float32)
        observe = getattr(self.base, "observe_action", None)
        if observe is not None:
            observe(applied)
        obs, reward, terminated, truncated, info = self.env.step(applied)
        info["base_action"] = base
        info["applied_action"] = applied
        return obs, float(reward), terminated, truncated, info
