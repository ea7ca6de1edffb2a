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
    """The processes are sampled on a fixed grid of ``KNOT_DT_S`` and interpolated linearly.

    Tying the randomness to time (not to how often :meth:`intent` is called) keeps a walk the
    same whatever the simulation step, so a cheap coarse roll-out previews the walk exactly
    enough to place obstacles near it.
    """

    KNOT_DT_S = 0.1
    CHUNK = 256

    def __init__(self, cfg: RandomWalkConfig) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(0)
        self.heading0 = 0.0
        self._v: list[float] = []
        self._w: list[float] = []
        self._stop: list[bool] = []

    def reset(self, rng: np.random.Generator, limits: PersonConfig, dt: float) -> None:
        c = self.cfg
        if c.speed_max_mps > limits.max_speed_mps:
            raise ConfigError(
                f"random_walk.speed_max_mps={c.speed_max_mps} exceeds PersonConfig.max_speed_mps"
            )
        self.rng = np.random.default_rng(rng.integers(2**63))
        self.heading0 = float(self.rng.uniform(-math.pi, math.pi))
        v0 = c.speed_mean_mps + c.speed_std_mps * float(self.rng.standard_normal())
        self._v = [min(max(v0, c.speed_min_mps), c.speed_max_mps)]
        self._w = [0.0]
        self._stop = [False]
        self._stop_left = 0
        self._extend()

    def _extend(self) -> None:
        c = self.cfg
        dt = self.KNOT_DT_S
        a_v = math.exp(-dt / c.speed_tau_s)
        a_w = math.exp(-dt / c.turn_tau_s)
        s_v = c.speed_std_mps * math.sqrt(1 - a_v * a_v)
        s_w = c.turn_std_radps * math.sqrt(1 - a_w * a_w)
        noise = self.rng.standard_normal((self.CHUNK, 2)).tolist()
        u = self.rng.random(self.CHUNK).tolist()
        p_stop = c.stop_rate_per_s * dt
        n_stop = int(round(c.stop_duration_s / dt))
        v, w = self._v[-1], self._w[-1]
        for k in range(self.CHUNK):
            v = c.speed_mean_mps + a_v * (v - c.speed_mean_mps) + s_v * noise[k][0]
            v = min(max(v, c.speed_min_mps), c.speed_max_mps)
            w = a_w * w + s_w * noise[k][1]
            if self._stop_left > 0:
                self._stop_left -= 1
            elif u[k] < p_stop:
                self._stop_left = n_stop
            self._v.append(v)
            self._w.append(w)
            self._stop.append(self._stop_left > 0)

    def start(self) -> PersonState:
        return PersonState(0.0, 0.0, self.heading0, self._v[0], 0.0)

    def intent(self, t: float, s: float, state: PersonState) -> tuple[float, float, float | None]:
        x = t / self.KNOT_DT_S
        k = int(x)
        while k + 1 >= len(self._v):
            self._extend()
        if self._stop[k] or self._stop[k + 1]:
            return 0.0, 0.0, None
        f = x - k
        return (
            self._v[k] + f * (self._v[k + 1] - self._v[k]),
            self._w[k] + f * (self._w[k + 1] - self._w[k]),
            None,
        )
