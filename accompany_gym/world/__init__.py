"""The physical world of an episode: pymunk space, robot drive and obstacles."""

from accompany_gym.world.obstacles import NominalPath, ObstacleSet, build_obstacles
from accompany_gym.world.robot import DiffDrive
from accompany_gym.world.world import CONTACT_TOLERANCE_M, World

__all__ = [
    "CONTACT_TOLERANCE_M",
    "DiffDrive",
    "NominalPath",
    "ObstacleSet",
    "World",
    "build_obstacles",
]
