"""The paper's scripted walks and the other deterministic or seeded person motions.

Every motion starts at the origin walking along +x unless it says otherwise (the figure-8
starts at its rightmost point, walking up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from accompany_gym.config import PersonConfig
from accompany_gym.config_base import ConfigBase, ConfigError, _positive
from accompany_gym.humans.base import Motion, PersonState


def _speed_at(t: float, base: float, changes: tuple[tuple[float, float], ...]) -> float:
    v = base
    for t_change, speed in changes:
        if t >= t_change:
            v = speed
    return v


def _check_speed(name: str, speed: float, limits: PersonConfig) -> None:
    if not (0.0 <= speed <= limits.max_speed_mps):
        raise ConfigError(
            f"{name}: speed {speed} m/s is outside [0, {limits.max_speed_mps}] "
            "(PersonConfig.max_speed_mps)"
        )


# ----------------------------------------------------------------------------- line


@dataclass(frozen=True)
class LineConfig(ConfigBase):
    """Straight walk at ``speed_mps``; ``speed_changes`` are ``(t_s, new_speed_mps)`` steps."""

    speed_mps: float = 1.0
    speed_changes: tuple[tuple[float, float], ...] = ()
    heading_rad: float = 0.0


class LineMotion(Motion):
    """Straight line (paper Fig. 4a with ``speed_changes``, Table I without)."""

    def __init__(self, cfg: LineConfig) -> None:
        self.cfg = cfg

    def reset(self, rng: np.random.Generator, limits: PersonConfig, dt: float) -> None:
        for v in (self.cfg.speed_mps, *(s for _, s in self.cfg.speed_changes)):
            _check_speed("line", v, limits)

    def start(self) -> PersonState:
        return PersonState(0.0, 0.0, self.cfg.heading_rad, self.cfg.speed_mps, 0.0)

    def intent(self, t: float, s: float, state: PersonState) -> tuple[float, float, float | None]:
        return _speed_at(t, self.cfg.speed_mps, self.cfg.speed_changes), 0.0, self.cfg.heading_rad


# ----------------------------------------------------------------------------- circle


@dataclass(frozen=True)
class CircleConfig(ConfigBase):
    """Uniform circle of ``radius_m``; ``direction`` "ccw" (turning left) or "cw" (right)."""

    radius_m: float = 3.0
    speed_mps: float = 0.5
    speed_changes: tuple[tuple[float, float], ...] = ((10.0, 1.0),)
    direction: str = "cw"

    def __post_init__(self) -> None:
        if not self.radius_m > 0:
            raise ConfigError(f"circle.radius_m must be > 0, got {self.radius_m}")
        if self.direction not in ("cw", "ccw"):
            raise ConfigError(f"circle.direction must be 'cw' or 'ccw', got {self.direction!r}")


class CircleMotion(Motion):
    """Uniform circular walk (paper Fig. 4c: the speed doubles at ``t1``)."""

    def __init__(self, cfg: CircleConfig) -> None:
        self.cfg = cfg
        self.sign = 1.0 if cfg.direction == "ccw" else -1.0

    def reset(self, rng: np.random.Generator, limits: PersonConfig, dt: float) -> None:
        for v in (self.cfg.speed_mps, *(s for _, s in self.cfg.speed_changes)):
            _check_speed("circle", v, limits)
            if v / self.cfg.radius_m > limits.max_turn_rate_radps:
                raise ConfigError(
                    f"circle: speed {v} m/s on radius {self.cfg.radius_m} m needs a turn rate "
                    f"above PersonConfig.max_turn_rate_radps={limits.max_turn_rate_radps}"
                )

    def start(self) -> PersonState:
        v = self.cfg.speed_mps
        return PersonState(0.0, 0.0, 0.0, v, self.sign * v / self.cfg.radius_m)

    def intent(self, t: float, s: float, state: PersonState) -> tuple[float, float, float | None]:
        v = _speed_at(t, self.cfg.speed_mps, self.cfg.speed_changes)
        # The intended heading is the tangent at the distance walked: exact on the circle.
        return v, self.sign * v / self.cfg.radius_m, self.sign * s / self.cfg.radius_m


# ----------------------------------------------------------------------------- figure 8


@dataclass(frozen=True)
class Figure8Config(ConfigBase):
    """Bernoulli lemniscate ``x = a cos p/(1+sin^2 p), y = a sin p cos p/(1+sin^2 p)``.

    Walked at ``v(t) = speed_mean_mps + speed_amplitude_mps sin(2 pi t / speed_period_s)``
    (docs/model.md section 7: a = 8 m gives a minimum turning radius of a/3 = 2.7 m).
    """

    a_m: float = 8.0
    speed_mean_mps: float = 0.8
    speed_amplitude_mps: float = 0.2
    speed_period_s: float = 15.0

    def __post_init__(self) -> None:
        if not self.a_m > 0:
            raise ConfigError(f"figure8.a_m must be > 0, got {self.a_m}")
        if self.speed_amplitude_mps > self.speed_mean_mps:
            raise ConfigError("figure8: speed_amplitude_mps must not exceed speed_mean_mps")
        if not self.speed_period_s > 0:
            raise ConfigError("figure8.speed_period_s must be > 0")


def lemniscate_table(a: float, n: int = 20001) -> tuple[np.ndarray, ...]:
    """Arc length, position, tangent heading and curvature of one lap of the lemniscate.

    Returns ``(s, x, y, yaw, kappa)``, each of shape ``(n,)``, with ``yaw`` unwrapped.
    """
    p = np.linspace(0.0, 2 * math.pi, n)
    sp, cp = np.sin(p), np.cos(p)
    den = 1 + sp**2
    x = a * cp / den
    y = a * sp * cp / den
    # Analytic derivatives of x(p), y(p).
    dx = a * (-sp * den - cp * 2 * sp * cp) / den**2
    dy = a * (np.cos(2 * p) * den - sp * cp * 2 * sp * cp) / den**2
    ddx = np.gradient(dx, p)
    ddy = np.gradient(dy, p)
    speed = np.hypot(dx, dy)
    kappa = (dx * ddy - dy * ddx) / speed**3
    ds = 0.5 * (speed[1:] + speed[:-1]) * np.diff(p)
    s = np.concatenate([[0.0], np.cumsum(ds)])
    yaw = np.unwrap(np.arctan2(dy, dx))
    return s, x, y, yaw, kappa


class Figure8Motion(Motion):
    """8-shaped walk with time-varying speed and turn rate (paper Fig. 5 and Table I)."""

    def __init__(self, cfg: Figure8Config) -> None:
        self.cfg = cfg
        self.s_tab, self.x_tab, self.y_tab, self.yaw_tab, self.k_tab = lemniscate_table(cfg.a_m)
        self.lap_m = float(self.s_tab[-1])

    def reset(self, rng: np.random.Generator, limits: PersonConfig, dt: float) -> None:
        vmax = self.cfg.speed_mean_mps + self.cfg.speed_amplitude_mps
        _check_speed("figure8", vmax, limits)
        if vmax * float(np.max(np.abs(self.k_tab))) > limits.max_turn_rate_radps:
            raise ConfigError("figure8: the 8 is too tight for PersonConfig.max_turn_rate_radps")

    def speed(self, t: float) -> float:
        c = self.cfg
        return c.speed_mean_mps + c.speed_amplitude_mps * math.sin(
            2 * math.pi * t / c.speed_period_s
        )

    def lap_time_s(self, dt: float = 1e-3) -> float:
        """Time to walk one lap at the speed profile (numerically integrated)."""
        t, s = 0.0, 0.0
        while s < self.lap_m:
            s += self.speed(t) * dt
            t += dt
        return t

    def start(self) -> PersonState:
        v = self.speed(0.0)
        return PersonState(
            float(self.x_tab[0]),
            float(self.y_tab[0]),
            float(self.yaw_tab[0]),
            v,
            v * float(self.k_tab[0]),
        )

    def intent(self, t: float, s: float, state: PersonState) -> tuple[float, float, float | None]:
        v = self.speed(t)
        s_lap = s % self.lap_m
        kappa = float(np.interp(s_lap, self.s_tab, self.k_tab))
        yaw = float(np.interp(s_lap, self.s_tab, self.yaw_tab))
        return v, v * kappa, yaw


# ----------------------------------------------------------------------------- turns


@dataclass(frozen=True)
class TurnsConfig(ConfigBase):
    """Continuous speed changes with 180-degree reversals in a short time (paper Fig. 8).

    The speed follows ``speed_mean_mps + speed_amplitude_mps sin(2 pi t / speed_period_s)``;
    at each of ``turn_times_s`` the person slows to ``turn_speed_mps`` and reverses direction
    within ``turn_duration_s``, alternating left and right turns.
    """

    speed_mean_mps: float = 0.9
    speed_amplitude_mps: float = 0.3
    speed_period_s: float = 8.0
    turn_times_s: tuple[float, ...] = (10.0, 20.0)
    turn_duration_s: float = 1.5
    turn_speed_mps: float = 0.3

    def __post_init__(self) -> None:
        if not self.turn_duration_s > 0:
            raise ConfigError("turns.turn_duration_s must be > 0")


class TurnsMotion(Motion):
    def __init__(self, cfg: TurnsConfig) -> None:
        self.cfg = cfg

    def reset(self, rng: np.random.Generator, limits: PersonConfig, dt: float) -> None:
        c = self.cfg
        _check_speed("turns", c.speed_mean_mps + c.speed_amplitude_mps, limits)
        if math.pi / c.turn_duration_s > limits.max_turn_rate_radps:
            raise ConfigError(
                f"turns: a 180-degree turn in {c.turn_duration_s} s needs more than "
                f"PersonConfig.max_turn_rate_radps={limits.max_turn_rate_radps}"
            )

    def start(self) -> PersonState:
        return PersonState(0.0, 0.0, 0.0, self.cfg.speed_mean_mps, 0.0)

    def _heading(self, t: float) -> tuple[float, float]:
        c = self.cfg
        yaw, rate = 0.0, 0.0
        for i, t0 in enumerate(c.turn_times_s):
            sign = 1.0 if i % 2 == 0 else -1.0
            frac = (t - t0) / c.turn_duration_s
            if frac >= 1.0:
                yaw += sign * math.pi
            elif frac > 0.0:
                # Smooth (cosine) profile of the heading through the turn.
                yaw += sign * math.pi * 0.5 * (1 - math.cos(math.pi * frac))
                rate += (
                    sign * math.pi * 0.5 * math.pi * math.sin(math.pi * frac) / c.turn_duration_s
                )
        return yaw, rate

    def intent(self, t: float, s: float, state: PersonState) -> tuple[float, float, float | None]:
        c = self.cfg
        v = c.speed_mean_mps + c.speed_amplitude_mps * math.sin(2 * math.pi * t / c.speed_period_s)
        for t0 in c.turn_times_s:
            # Slow down 1 s before, through, and 1 s after the turn.
            if t0 - 1.0 <= t <= t0 + c.turn_duration_s + 0.5:
                v = min(v, c.turn_speed_mps)
        yaw, rate = self._heading(t)
        return v, rate, yaw


# ----------------------------------------------------------------------------- stop and go


@dataclass(frozen=True)
class StopAndGoConfig(ConfigBase):
    """Walk ``go_s`` at ``speed_mps``, stand ``stop_s``, repeat; an optional gentle turn rate."""

    speed_mps: float = 1.0
    go_s: float = 6.0
    stop_s: float = 3.0
    turn_rate_radps: float = 0.0

    def __post_init__(self) -> None:
        if not (self.go_s > 0 and self.stop_s >= 0):
            raise ConfigError("stop_and_go: go_s must be > 0 and stop_s >= 0")


class StopAndGoMotion(Motion):
    def __init__(self, cfg: StopAndGoConfig) -> None:
        self.cfg = cfg

    def reset(self, rng: np.random.Generator, limits: PersonConfig, dt: float) -> None:
        _check_speed("stop_and_go", self.cfg.speed_mps, limits)

    def start(self) -> PersonState:
        return PersonState(0.0, 0.0, 0.0, self.cfg.speed_mps, 0.0)

    def intent(self, t: float, s: float, state: PersonState) -> tuple[float, float, float | None]:
        c = self.cfg
        phase = t % (c.go_s + c.stop_s)
        moving = phase < c.go_s
        return (c.speed_mps if moving else 0.0), (c.turn_rate_radps if moving else 0.0), None


# ----------------------------------------------------------------------------- waypoints


@dataclass(frozen=True)
class WaypointsConfig(ConfigBase):
    """Walk along the polyline ``points`` ((x, y) [m], at least two) at ``speed_mps``, aiming
    ``lookahead_m`` ahead along it (corners are rounded, a detour rejoins it), slowing to stand
    at its end."""

    points: tuple[tuple[float, float], ...] = ((0.0, 0.0), (10.0, 0.0), (10.0, 10.0))
    speed_mps: float = 1.0
    lookahead_m: float = 1.0
    stop_decel_mps2: float = 0.5

    def __post_init__(self) -> None:
        if len(self.points) < 2:
            raise ConfigError(f"waypoints: need at least 2 points, got {self.points}")
        for a, b in zip(self.points, self.points[1:]):
            if math.hypot(b[0] - a[0], b[1] - a[1]) < 1e-6:
                raise ConfigError(f"waypoints: two consecutive points coincide at {a}")
        _positive(self, "speed_mps", "lookahead_m", "stop_decel_mps2")


class WaypointsMotion(Motion):
    """Pure pursuit of a polyline: heading towards the point ``lookahead_m`` beyond the
    person's projection on it (a corner, a room entrance)."""

    def __init__(self, cfg: WaypointsConfig) -> None:
        self.cfg = cfg
        self._pts = np.asarray(cfg.points, dtype=np.float64)
        seg = np.diff(self._pts, axis=0)
        self._len = np.hypot(seg[:, 0], seg[:, 1])
        self._cum = np.concatenate([[0.0], np.cumsum(self._len)])
        self.length_m = float(self._cum[-1])
        #: Per segment: start, direction, 1/length^2, arc length at its start, length.
        self._segs = [
            (float(a[0]), float(a[1]), float(e[0]), float(e[1]), 1.0 / float(n * n), float(s0), float(n))
            for a, e, n, s0 in zip(self._pts[:-1], seg, self._len, self._cum[:-1])
        ]

    def reset(self, rng: np.random.Generator, limits: PersonConfig, dt: float) -> None:
        _check_speed("waypoints", self.cfg.speed_mps, limits)

    def start(self) -> PersonState:
        (x0, y0), (x1, y1) = self.cfg.points[0], self.cfg.points[1]
        return PersonState(x0, y0, math.atan2(y1 - y0, x1 - x0), self.cfg.speed_mps, 0.0)

    def progress(self, x: float, y: float) -> float:
        """Arc length [m] of the point of the polyline nearest to (x, y)."""
        best, best_s = math.inf, 0.0
        for (ax, ay, ex, ey, inv, s0, length) in self._segs:
            f = ((x - ax) * ex + (y - ay) * ey) * inv
            f = 0.0 if f < 0.0 else (1.0 if f > 1.0 else f)
            d = math.hypot(ax + f * ex - x, ay + f * ey - y)
            if d < best:
                best, best_s = d, s0 + f * length
        return best_s

    def point_at(self, s: float) -> tuple[float, float]:
        """The polyline's point at arc length ``s`` [m] (clamped to its ends)."""
        s = min(max(s, 0.0), self.length_m)
        for (ax, ay, ex, ey, _inv, s0, length) in self._segs:
            if s <= s0 + length:
                f = (s - s0) / length
                return ax + f * ex, ay + f * ey
        ax, ay, ex, ey, *_ = self._segs[-1]
        return ax + ex, ay + ey

    def intent(self, t: float, s: float, state: PersonState) -> tuple[float, float, float | None]:
        c = self.cfg
        here = self.progress(state.x, state.y)
        left = self.length_m - here
        speed = min(c.speed_mps, math.sqrt(2.0 * c.stop_decel_mps2 * max(left - 0.05, 0.0)))
        if left < 0.1:
            return 0.0, 0.0, state.yaw
        tx, ty = self.point_at(here + c.lookahead_m)
        return speed, 0.0, math.atan2(ty - state.y, tx - state.x)
