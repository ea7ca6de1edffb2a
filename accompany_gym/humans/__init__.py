"""Person motions: the paper's scripted walks, random walks and replays of recorded tracks.

Use :func:`make_motion` with a name from :data:`MOTIONS` and that motion's parameters.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from accompany_gym.config import MOTION_CONFIGS, motion_config
from accompany_gym.config_base import ConfigBase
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
    WaypointsConfig,
    WaypointsMotion,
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
    "waypoints": (WaypointsConfig, WaypointsMotion),
}


# The scenario config checks motion parameters through this registry (config stays a leaf).
MOTION_CONFIGS.update({name: cfg_cls for name, (cfg_cls, _) in MOTIONS.items()})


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
