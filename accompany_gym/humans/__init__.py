"""Person motions: the paper's scripted walks, random walks and replays of recorded tracks.

Use :func:`make_motion` with a name from :data:`MOTIONS` and that motion's parameters.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from accompany_gym.config import ConfigBase, ConfigError
from accompany_gym.humans.base import Motion, ObstacleView, PersonState, Walker
from accompany_gym.humans.random_walk import RandomWalkConfig, RandomWalkMotion
from accompany_gym.humans.replay import ReplayConfig, ReplayMotion, Track, load_tracks, resample
from accompany_gym.humans.scripted import (
    CircleConfig,
    CircleMotion,
    Figure8Config,
    Figure8Motion,
    LineConfig,
    LineMotion,
    StopAndGoConfig,
    StopAndGoMotion,
    TurnsConfig,
    TurnsMotion,
)

#: name -> (config class, motion class)
MOTIONS: dict[str, tuple[type[ConfigBase], type[Motion]]] = {
    "line": (LineConfig, LineMotion),
    "circle": (CircleConfig, CircleMotion),
    "figure8": (Figure8Config, Figure8Motion),
    "turns": (TurnsConfig, TurnsMotion),
    "stop_and_go": (StopAndGoConfig, StopAndGoMotion),
    "random_walk": (RandomWalkConfig, RandomWalkMotion),
    "replay": (ReplayConfig, ReplayMotion),
}


def motion_config(name: str, params: Mapping[str, Any] | None = None) -> ConfigBase:
    """The validated config of motion ``name`` (unknown names and keys raise ConfigError)."""
    if name not in MOTIONS:
        raise ConfigError(f"unknown person motion {name!r}; choose one of {', '.join(MOTIONS)}")
    cfg_cls, _ = MOTIONS[name]
    return cfg_cls.from_dict(dict(params or {}), _where=f"motion {name!r}")


def make_motion(name: str, params: Mapping[str, Any] | None = None) -> Motion:
    cfg = motion_config(name, params)
    return MOTIONS[name][1](cfg)  # type: ignore[call-arg]


__all__ = [
    "MOTIONS",
    "Motion",
    "ObstacleView",
    "PersonState",
    "Track",
    "Walker",
    "load_tracks",
    "make_motion",
    "motion_config",
    "resample",
]
