"""Environments."""

from accompany_gym.envs.side_by_side import SideBySideEnv

__all__ = ["SideBySideEnv"]
