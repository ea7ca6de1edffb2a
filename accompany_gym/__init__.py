"""accompany-gym: environments for robots that walk side by side with a person.

Importing the package registers the environments (see :data:`accompany_gym.scenarios.ENV_IDS`)::

    import gymnasium as gym
    import accompany_gym  # noqa: F401

    env = gym.make("SideBySide-v0")
"""

from accompany_gym.config import EnvConfig
from accompany_gym.config_base import ConfigError
from accompany_gym.registration import register_envs
from accompany_gym.scenarios import ENV_IDS, PRESETS

__version__ = "0.1.0"

register_envs()

__all__ = ["ENV_IDS", "PRESETS", "ConfigError", "EnvConfig", "__version__"]
