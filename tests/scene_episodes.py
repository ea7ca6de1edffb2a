"""A shared test helper: where a registered policy's episode first touches something."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

import accompany_gym  # noqa: F401
from agents import make_policy


def first_contact(
    env_id: str,
    seed: int,
    steps: int,
    policy: str = "mpc-adaptive",
    env_kwargs: dict[str, Any] | None = None,
    **policy_kwargs: Any,
) -> tuple[int, str, str] | None:
    """(step, what was touched, who moved into whom) of the first contact within ``steps``
    steps of ``policy`` on ``env_id`` with ``seed``, or None (also when the episode ends)."""
    env = gym.make(env_id, **(env_kwargs or {}))
    pol = make_policy(policy, env, **policy_kwargs)
    obs, _ = env.reset(seed=seed)
    pol.reset(seed)
    for k in range(steps):
        obs, _, term, trunc, info = env.step(pol.predict(obs)[0])
        if info["collision"]:
            return k, info["collision_with"], info["collision_mover"]
        if term or trunc:
            break
    return None
