"""Named scenarios (presets): the paper's walks and the training distribution.

Each preset is a dict of :class:`~accompany_gym.config.EnvConfig` overrides plus the episode
length. The conditions the paper leaves open are fixed as in the docs/model.md (section 7):
robot starting on its slot circle 0.2 rad behind the slot and moving at the equilibrium
velocity, 1.0 m/s for 20 s on the line, a Bernoulli 8 of a = 8 m at 0.8 +- 0.2 m/s for one lap.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from accompany_gym.config import EnvConfig, OdometryConfig
from accompany_gym.config_base import ConfigError

# Robot starts 0.2 rad behind its slot, at the formation's distance and orientation.
_LAG = {
    "start_offset_low": (0.0, 0.2, 0.0),
    "start_offset_high": (0.0, 0.2, 0.0),
    "start_moving": True,
}

#: The blind corner: outer walls 0.9 m right of the person's line, inner ones 2.1 m left.
_CORNER_WALLS = (
    (-10.0, -0.9, 12.9, -0.9),
    (12.9, -0.9, 12.9, 30.0),
    (-10.0, 2.1, 9.9, 2.1),
    (9.9, 2.1, 9.9, 30.0),
)
#: The room entrance: the hallway (y -1.2 .. 1.8) with a door x 11.4 .. 12.6 into the room.
_ROOM_WALLS = (
    (-10.0, -1.2, 30.0, -1.2),
    (-10.0, 1.8, 11.4, 1.8),
    (12.6, 1.8, 30.0, 1.8),
    (6.0, 1.8, 6.0, 10.0),
    (18.0, 1.8, 18.0, 10.0),
    (6.0, 10.0, 18.0, 10.0),
)

_FIG8 = {"a_m": 8.0, "speed_mean_mps": 0.8, "speed_amplitude_mps": 0.2, "speed_period_s": 15.0}


def _figure8_lap_s(a_m: float, mean: float, amp: float, period: float) -> float:
    from accompany_gym.humans.scripted import Figure8Config, Figure8Motion

    motion = Figure8Motion(Figure8Config(a_m, mean, amp, period))
    return motion.lap_time_s()


@dataclass(frozen=True)
class Preset:
    """A scenario: config overrides, episode length, and what it reproduces."""

    name: str
    overrides: dict[str, Any]
    duration_s: float
    description: str


def _presets() -> dict[str, Preset]:
    lap = _figure8_lap_s(**{k: v for k, v in zip(("a_m", "mean", "amp", "period"), _FIG8.values())})
    p = [
        Preset(
            "default",
            {
                "scenario": {
                    "motion": "random_walk",
                    "obstacles": {"random_circles": 5, "random_boxes": 2, "random_moving": 1},
                }
            },
            60.0,
            "Training distribution: smooth random walk with pauses, random static and moving "
            "obstacles, random start offsets, noisy EMTM/LiDAR/odometry.",
        ),
        Preset(
            "line",
            {"scenario": {"motion": "line", "motion_params": {"speed_mps": 1.0}, **_LAG}},
            20.0,
            "Table I 'Linear': straight walk at 1.0 m/s for 20 s.",
        ),
        Preset(
            "figure8",
            {"scenario": {"motion": "figure8", "motion_params": dict(_FIG8), **_LAG}},
            lap,
            f"Table I '8-shaped': Bernoulli 8 (a = 8 m, R_min 2.7 m) at 0.8 +- 0.2 m/s "
            f"(period 15 s), one lap ({lap:.1f} s).",
        ),
        Preset(
            "speed_steps",
            {
                "scenario": {
                    "motion": "line",
                    "motion_params": {"speed_mps": 1.0, "speed_changes": ((7.0, 1.4), (14.0, 0.6))},
                    **_LAG,
                }
            },
            21.0,
            "Fig. 4a: straight walk, 1.0 m/s, up to 1.4 m/s at 7 s, down to 0.6 m/s at 14 s.",
        ),
        Preset(
            "circle",
            {
                "scenario": {
                    "motion": "circle",
                    "motion_params": {
                        "radius_m": 3.0,
                        "speed_mps": 0.5,
                        "speed_changes": ((10.0, 1.0),),
                        "direction": "cw",
                    },
                    **_LAG,
                }
            },
            25.0,
            "Fig. 4c: circle of 3 m turning right (robot on the outside), 0.5 m/s doubling at 10 s.",
        ),
        Preset(
            "figure8_obstacles",
            {
                "scenario": {
                    "motion": "figure8",
                    "motion_params": dict(_FIG8),
                    **_LAG,
                    # Two discs of 0.3 m on the robot's nominal path (1 m left of the person).
                    "obstacles": {"on_path": ((9.0, 1.0, 0.3), (30.0, 1.0, 0.3))},
                }
            },
            lap,
            "Figs. 5 and 7: the 8 with two obstacles of radius 0.3 m on the robot's nominal path.",
        ),
        Preset(
            "turns",
            {"scenario": {"motion": "turns", **_LAG}},
            30.0,
            "Fig. 8: continuously varying speed with two 180-degree reversals in 1.5 s.",
        ),
        Preset(
            "stop_and_go",
            {"scenario": {"motion": "stop_and_go", **_LAG}},
            30.0,
            "Walk 6 s at 1.0 m/s, stand 3 s, repeat (the model loses controllability at rest).",
        ),
        Preset(
            "replay",
            {
                "scenario": {
                    "motion": "replay",
                    "start_offset_low": (0.0, 0.0, 0.0),
                    "start_offset_high": (0.0, 0.0, 0.0),
                }
            },
            600.0,
            "A recorded walk: gym.make(..., recording=NAME or path=FILE, person_id=None, "
            "random_track=False); ends with the track.",
        ),
        Preset(
            "crowd",
            {
                "scenario": {"motion": "random_walk"},
                "crowd": {"count": 20, "goals": "mixed"},
            },
            60.0,
            "An open plaza: the random walk among 20 bystanders walking across, along and at "
            "random (crowd={'count': N} sets the density; see_robot=False hides the robot).",
        ),
        Preset(
            "crossing",
            {
                "scenario": {"motion": "line", "motion_params": {"speed_mps": 1.0}, **_LAG},
                "crowd": {"count": 16, "goals": "crossing", "margin_m": 4.0},
            },
            30.0,
            "A straight walk at 1.0 m/s through a stream of 16 people crossing the path.",
        ),
        Preset(
            "corridor",
            {
                "scenario": {
                    "motion": "line",
                    "motion_params": {"speed_mps": 1.0},
                    **_LAG,
                    # A 2.4 m hallway, 60 m long, the person walking 0.6 m right of its axis.
                    "obstacles": {"segments_world": ((-10.0, 1.8, 50.0, 1.8), (-10.0, -0.6, 50.0, -0.6))},
                },
                "crowd": {"count": 8, "goals": "streams", "margin_m": 0.9},
            },
            40.0,
            "A 2.4 m wide hallway with 8 people walking along it both ways (counter-flow).",
        ),
        Preset(
            "doorway",
            {
                "scenario": {
                    "motion": "line",
                    "motion_params": {"speed_mps": 1.0},
                    **_LAG,
                    # A wall across the way at 12 m with a 1.0 m door on the person's line:
                    # narrower than the formation (person, 1 m, robot: 1.45 m).
                    "obstacles": {
                        "segments_world": ((12.0, -20.0, 12.0, -0.5), (12.0, 0.5, 12.0, 20.0))
                    },
                },
            },
            25.0,
            "A wall across the way with a 1.0 m doorway, narrower than the side-by-side pair.",
        ),
        Preset(
            "frontal",
            {
                "scenario": {"motion": "line", "motion_params": {"speed_mps": 1.0}, **_LAG},
                "crowd": {"count": 6, "goals": "oncoming", "stubborn": 1, "margin_m": 3.0},
            },
            30.0,
            "A straight walk at 1.0 m/s against 6 people coming head-on; one of them walks "
            "straight down the robot's line and gives way to nobody.",
        ),
        Preset(
            "overtaking",
            {
                "scenario": {"motion": "line", "motion_params": {"speed_mps": 1.0}, **_LAG},
                "crowd": {"count": 8, "goals": "overtaking", "margin_m": 8.0},
            },
            40.0,
            "A straight walk at 1.0 m/s: the pair overtakes 4 people walking the same way at "
            "0.6 m/s and is overtaken by 4 at 1.7 m/s.",
        ),
        Preset(
            "corner",
            {
                "scenario": {
                    "motion": "waypoints",
                    "motion_params": {"points": ((0.0, 0.0), (12.0, 0.0), (12.0, 24.0))},
                    **_LAG,
                    # An L-shaped 3.0 m hallway turning left at 12 m: the robot walks on the
                    # inside, and the inner corner hides the second leg from its LiDAR.
                    "obstacles": {"segments_world": _CORNER_WALLS},
                },
                "crowd": {
                    "count": 4,
                    "goals": "routes",
                    "routes": (((11.4, 28.0), (11.4, 0.6), (-8.0, 0.6)),),
                    "margin_m": 1.0,
                },
            },
            35.0,
            "A blind corner: an L-shaped 3.0 m hallway turning left, with 4 people walking it "
            "the other way round the corner.",
        ),
        Preset(
            "room_entrance",
            {
                "scenario": {
                    "motion": "waypoints",
                    "motion_params": {"points": ((0.0, 0.0), (12.0, 0.0), (12.0, 5.0), (15.0, 7.5))},
                    **_LAG,
                    # A 3.0 m hallway with a 1.2 m door in its left wall into a 12 x 8.2 m room.
                    "obstacles": {"segments_world": _ROOM_WALLS},
                },
                "crowd": {
                    "count": 6,
                    "goals": "standing",
                    "area_world": (7.0, 3.0, 17.5, 9.5),
                    "keep_clear_m": 1.0,
                },
            },
            30.0,
            "Along a hallway, left through a 1.2 m door (narrower than the pair) into a room "
            "where two groups of three people stand.",
        ),
        Preset(
            "crowd_replay",
            {
                "scenario": {
                    "motion": "replay",
                    "start_offset_low": (0.0, 0.0, 0.0),
                    "start_offset_high": (0.0, 0.0, 0.0),
                },
                "crowd": {"replay": True, "keep_clear_m": 0.2},
            },
            600.0,
            "A recorded walk among everybody else recorded at the time, replayed as they walked "
            "(not reactive); the same arguments as SideBySideReplay-v0.",
        ),
        Preset(
            "privileged",
            {
                "observation": "privileged",
                "scenario": {
                    "motion": "random_walk",
                    "obstacles": {"random_circles": 5, "random_boxes": 2, "random_moving": 1},
                },
            },
            60.0,
            "SideBySide-v0 with the true state added to the observation (ablations, upper bounds).",
        ),
    ]
    for preset in p:
        preset.overrides.setdefault("scenario", {})["duration_s"] = preset.duration_s
    return {x.name: x for x in p}


PRESETS: dict[str, Preset] = _presets()

#: Registered id -> preset name.
ENV_IDS: dict[str, str] = {
    "SideBySide-v0": "default",
    "SideBySideLine-v0": "line",
    "SideBySideFigure8-v0": "figure8",
    "SideBySideSpeedSteps-v0": "speed_steps",
    "SideBySideCircle-v0": "circle",
    "SideBySideFigure8Obstacles-v0": "figure8_obstacles",
    "SideBySideTurns-v0": "turns",
    "SideBySideStopAndGo-v0": "stop_and_go",
    "SideBySideReplay-v0": "replay",
    "SideBySidePrivileged-v0": "privileged",
    "SideBySideCrowd-v0": "crowd",
    "SideBySideCrossing-v0": "crossing",
    "SideBySideCorridor-v0": "corridor",
    "SideBySideDoorway-v0": "doorway",
    "SideBySideFrontal-v0": "frontal",
    "SideBySideOvertaking-v0": "overtaking",
    "SideBySideCorner-v0": "corner",
    "SideBySideRoomEntrance-v0": "room_entrance",
    "SideBySideCrowdReplay-v0": "crowd_replay",
}


#: The arguments of ``gym.make(SideBySideReplay-v0, ...)`` that select the replayed walk.
REPLAY_ARGS = ("recording", "path", "person_id", "random_track")


def resolve_config(
    preset: str = "default",
    config: EnvConfig | Mapping[str, Any] | None = None,
    overrides: Mapping[str, Any] | None = None,
    replay: Mapping[str, Any] | None = None,
    noise_free: bool = False,
) -> EnvConfig:
    """The EnvConfig of ``gym.make(id, config=..., noise_free=..., <replay args>, **overrides)``.

    Layers, each deep-merged onto the one before (nested configs merge, other values replace;
    unknown keys are refused with the allowed ones): the defaults, the preset's overrides, then
    ``config`` (a mapping of overrides; a whole :class:`EnvConfig` replaces both instead), then
    ``overrides``, then the replay arguments (``recording``, ``path``, ``person_id``,
    ``random_track``; only for the replay motion), and finally ``noise_free`` (ideal EMTM,
    LiDAR and odometry). Builds no simulator: deployment reads a policy's config through it.
    """
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    if not isinstance(noise_free, bool):
        raise ConfigError(f"noise_free must be True or False, got {noise_free!r}")
    if isinstance(config, EnvConfig):
        cfg = config
    else:
        cfg = EnvConfig().merged(PRESETS[preset].overrides).merged(config)
    cfg = cfg.merged(overrides)
    replay_kw = {k: v for k, v in (replay or {}).items() if v is not None}
    unknown = sorted(set(replay_kw) - set(REPLAY_ARGS))
    if unknown:
        raise ConfigError(f"unknown replay argument(s) {unknown}; allowed: {', '.join(REPLAY_ARGS)}")
    if replay_kw:
        if cfg.scenario.motion != "replay":
            raise ConfigError(
                f"{', '.join(replay_kw)} only apply to the replay scenarios (SideBySideReplay-v0, "
                "SideBySideCrowdReplay-v0); "
                f"this env's person motion is {cfg.scenario.motion!r}"
            )
        if "path" in replay_kw:
            replay_kw["path"] = str(replay_kw["path"])
        params = {**cfg.scenario.motion_params, **replay_kw}
        cfg = cfg.merged({"scenario": {"motion_params": params}})
    if noise_free:
        cfg = dataclasses.replace(
            cfg,
            emtm=cfg.emtm.without_noise(),
            lidar=cfg.lidar.without_noise(),
            odometry=OdometryConfig(0.0, 0.0, 0.0),
        )
    return cfg


def config_for_id(env_id: str, overrides: dict[str, Any] | None = None) -> EnvConfig:
    """The EnvConfig that ``gym.make(env_id, **overrides)`` would use (no simulator is built).

    ``env_id`` is one of :data:`ENV_IDS` or an id registered with this package's entry point.
    """
    if env_id in ENV_IDS:
        spec_kwargs: dict[str, Any] = {"preset": ENV_IDS[env_id]}
    else:
        import gymnasium as gym

        try:
            spec = gym.spec(env_id)
        except gym.error.Error as exc:
            raise ConfigError(
                f"unknown env id {env_id!r}; registered: {', '.join(ENV_IDS)}"
            ) from exc
        spec_kwargs = dict(spec.kwargs)
    kwargs = {**spec_kwargs, **(overrides or {})}
    kwargs.pop("render_mode", None)
    preset = kwargs.pop("preset", "default")
    config = kwargs.pop("config", None)
    noise_free = kwargs.pop("noise_free", False)
    replay = {k: kwargs.pop(k) for k in REPLAY_ARGS if k in kwargs}
    return resolve_config(preset, config, kwargs, replay, noise_free)
