"""Every ``gymnasium.register`` call of the package; run on ``import accompany_gym``."""

from __future__ import annotations

import gymnasium as gym

from accompany_gym.scenarios import ENV_IDS

ENTRY_POINT = "accompany_gym.envs.side_by_side:SideBySideEnv"


def register_envs() -> None:
    for env_id, preset in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point=ENTRY_POINT,
            # No step-count limit: the env truncates at its scenario's duration in seconds,
            # whatever the control rate (ScenarioConfig.duration_s).
            kwargs={"preset": preset},
        )
