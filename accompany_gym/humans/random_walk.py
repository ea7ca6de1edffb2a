"""A smooth, seeded random walk: the training distribution of ``SideBySide-v0``."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from accompany_gym.config import PersonConfig
from accompany_gym.config_base import ConfigBase, ConfigError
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
        self._v_raw = v0
        self._v = [min(max(v0, c.speed_min_mps), c.speed_max_mps)]
        self._w = [0.0]
        self._stop = [False]
        self._stop_left = 0
        self._extend()

    def _extend(self) -> None:
        """Appends ``CHUNK`` knots. The OU recursions run in closed form:
        ``x_k = a^k x_0 + sum_j a^(k-j) s e_j``; the speed is the unclipped process clipped
        into its range."""
        c = self.cfg
        dt = self.KNOT_DT_S
        n = self.CHUNK
        a_v = math.exp(-dt / c.speed_tau_s)
        a_w = math.exp(-dt / c.turn_tau_s)
        noise = self.rng.standard_normal((2, n))
        u = self.rng.random(n)
        k = np.arange(1, n + 1)
        out = []
        for a, std, x0, e in (
            (a_v, c.speed_std_mps, self._v_raw - c.speed_mean_mps, noise[0]),
            (a_w, c.turn_std_radps, self._w[-1], noise[1]),
        ):
            scale = std * math.sqrt(1 - a * a)
            # a^(k-j) = a^k / a^j; a^-n stays far inside float64's range for n = 256 knots.
            inv = a ** -np.arange(1, n + 1, dtype=np.float64)
            out.append(a**k * (x0 + np.cumsum(inv * scale * e)))
        self._v_raw = float(out[0][-1]) + c.speed_mean_mps
        v = np.clip(out[0] + c.speed_mean_mps, c.speed_min_mps, c.speed_max_mps)
        stop = np.zeros(n, dtype=bool)
        left = self._stop_left
        if left > 0:
            stop[: min(left, n)] = True
        n_stop = int(round(c.stop_duration_s / dt))
        for i in np.flatnonzero(u < c.stop_rate_per_s * dt):
            stop[i : i + n_stop] = True
            left = max(left, int(i) + n_stop)
        self._stop_left = max(0, left - n)
        self._v.extend(v.tolist())
        self._w.extend(out[1].tolist())
        self._stop.extend(stop.tolist())

    def start(self) -> PersonState:
        return PersonState(0.0, 0.0, self.heading0, self._v[0], 0.0)

    def nominal_path(self, horizon_s: float) -> tuple[np.ndarray, ...]:
        """A vectorised preview on the knot grid: ``(s, x, y, yaw)`` arrays.

        Ignores the walker's acceleration limits (a stop takes 0.33 s instead of a step), so it
        stays within a few tens of centimetres of the real walk; it only places obstacles.
        """
        dt = self.KNOT_DT_S
        n = int(math.ceil(horizon_s / dt))
        while n + 1 >= len(self._v):
            self._extend()
        v = np.asarray(self._v[:n])
        w = np.asarray(self._w[:n])
        stop = np.asarray(self._stop[: n + 1])
        moving = ~(stop[:n] | stop[1 : n + 1])
        v = np.where(moving, v, 0.0)
        w = np.where(moving, w, 0.0)
        yaw = self.heading0 + np.concatenate([[0.0], np.cumsum(w * dt)])
        half = 0.5 * w * dt
        sinc = np.where(np.abs(half) > 1e-9, np.sin(half) / np.where(half == 0, 1.0, half), 1.0)
        chord = v * dt * sinc
        mid = yaw[:-1] + half
        x = np.concatenate([[0.0], np.cumsum(chord * np.cos(mid))])
        y = np.concatenate([[0.0], np.cumsum(chord * np.sin(mid))])
        s = np.concatenate([[0.0], np.cumsum(v * dt)])
        return s, x, y, np.mod(yaw + math.pi, 2 * math.pi) - math.pi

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
