"""A smooth, seeded random walk: the training distribution of ``SideBySide-v0``."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from accompany_gym.config import ConfigBase, ConfigError, PersonConfig
from accompany_gym.humans.base import Motion, PersonState


@dataclass(frozen=True)
class RandomWalkConfig(ConfigBase):
    """Speed and turn rate as mean-reverting (Ornstein-Uhlenbeck) processes, plus pauses.

    Speed reverts to ``speed_mean_mps`` with stationary std ``speed_std_mps`` and correlation
    time ``speed_tau_s``, clipped to ``[speed_min_mps, speed_max_mps]``. Turn rate reverts to 0
    with std ``turn_std_radps`` and time ``turn_tau_s``. With rate ``stop_rate_per_s`` the
    person pauses for ``stop_duration_s``.
    """

    speed_mean_mps: float = 1.0
    speed_std_mps: float = 0.25
    speed_tau_s: float = 5.0
    speed_min_mps: float = 0.3
    speed_max_mps: float = 1.6
    turn_std_radps: float = 0.3
    turn_tau_s: float = 3.0
    stop_rate_per_s: float = 0.01
    stop_duration_s: float = 2.0

    def __post_init__(self) -> None:
        if not (0 <= self.speed_min_mps <= self.speed_mean_mps <= self.speed_max_mps):
            raise ConfigError("random_walk: need 0 <= speed_min <= speed_mean <= speed_max")
        if not (self.speed_tau_s > 0 and self.turn_tau_s > 0):
            raise ConfigError("random_walk: correlation times must be > 0")
        if self.speed_std_mps < 0 or self.turn_std_radps < 0 or self.stop_rate_per_s < 0:
            raise ConfigError("random_walk: standard deviations and rates must be >= 0")


class RandomWalkMotion(Motion):
    def __init__(self, cfg: RandomWalkConfig) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(0)
        self.dt = 1.0 / 60.0
        self.v = cfg.speed_mean_mps
        self.w = 0.0
        self.heading0 = 0.0
        self.stop_until = -1.0
        self._last_t = -1.0

    def reset(self, rng: np.random.Generator, limits: PersonConfig, dt: float) -> None:
        c = self.cfg
        if c.speed_max_mps > limits.max_speed_mps:
            raise ConfigError(
                f"random_walk.speed_max_mps={c.speed_max_mps} exceeds PersonConfig.max_speed_mps"
            )
        self.rng = np.random.default_rng(rng.integers(2**63))
        self.dt = dt
        self.v = float(np.clip(c.speed_mean_mps + c.speed_std_mps * self.rng.standard_normal(),
                               c.speed_min_mps, c.speed_max_mps))
        self.w = 0.0
        self.heading0 = float(self.rng.uniform(-math.pi, math.pi))
        self.stop_until = -1.0
        self._last_t = -1.0

    def start(self) -> PersonState:
        return PersonState(0.0, 0.0, self.heading0, self.v, 0.0)

    def intent(self, t: float, s: float, state: PersonState) -> tuple[float, float, float | None]:
        c = self.cfg
        if t > self._last_t:  # advance the processes once per step
            self._last_t = t
            dt = self.dt
            a_v = math.exp(-dt / c.speed_tau_s)
            a_w = math.exp(-dt / c.turn_tau_s)
            n_v, n_w, u = self.rng.standard_normal(), self.rng.standard_normal(), self.rng.random()
            self.v = c.speed_mean_mps + a_v * (self.v - c.speed_mean_mps) + c.speed_std_mps * math.sqrt(1 - a_v * a_v) * n_v
            self.v = min(max(self.v, c.speed_min_mps), c.speed_max_mps)
            self.w = a_w * self.w + c.turn_std_radps * math.sqrt(1 - a_w * a_w) * n_w
            if t >= self.stop_until and u < c.stop_rate_per_s * dt:
                self.stop_until = t + c.stop_duration_s
        if t < self.stop_until:
            return 0.0, 0.0, None
        return self.v, self.w, None
