"""Named scenarios (presets): the paper's walks and the training distribution.

Each preset is a dict of :class:`~accompany_gym.config.EnvConfig` overrides plus the episode
length. The conditions the paper leaves open are fixed as in the model memo (section 5):
robot starting on its slot circle 0.2 rad behind the slot and moving at the equilibrium
velocity, 1.0 m/s for 20 s on the line, a Bernoulli 8 of a = 8 m at 0.8 +- 0.2 m/s for one lap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

CTRL_HZ = 30

# Robot starts 0.2 rad behind its slot, at the formation's distance and orientation.
_LAG = {
    "start_offset_low": (0.0, 0.2, 0.0),
    "start_offset_high": (0.0, 0.2, 0.0),
    "start_moving": True,
}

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

    @property
    def max_episode_steps(self) -> int:
        return int(math.ceil(self.duration_s * CTRL_HZ))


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
        preset.overrides["scenario"]["nominal_horizon_s"] = preset.duration_s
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
}
