"""The person's walk model (paper eq. 2) and the machinery every motion shares.

A motion supplies an *intent*: the forward speed it wants, a feed-forward turn rate and,
optionally, the heading it wants. :class:`Walker` turns that intent into motion that obeys the
non-holonomic walk model ``x' = v cos yaw, y' = v sin yaw, yaw' = w`` (integrated exactly with
a zero-order hold) within the person's speed, acceleration and turn-rate limits, and steers
around obstacles ahead: it never passes through them. Replayed tracks set the pose directly
(:class:`accompany_gym.humans.replay.ReplayMotion`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from accompany_gym.config import PersonConfig
from accompany_gym.geometry import unicycle_step, wrap_angle

#: A person pressed against a wall turns along it unless the heading's part along the wall is
#: below this (facing it within ~15 degrees of square: they keep their heading).
WALL_SQUARE_ALONG = 0.25


@dataclass
class PersonState:
    """The person's pose and velocity: ``(x, y)`` [m], ``yaw`` [rad], ``v`` [m/s], ``w`` [rad/s]."""

    x: float
    y: float
    yaw: float
    v: float
    w: float

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.x, self.y, self.yaw


class ObstacleView(Protocol):
    """What a walker needs to know about obstacles: circles that bound them, world frame."""

    def circle_list(self) -> list[tuple[float, float, float]]:
        """``(x, y, radius)`` [m] of a circle around every obstacle (walls excluded)."""
        ...

    def push_out_of_walls(self, x: float, y: float, radius: float) -> tuple[float, float]:
        """The position moved out of any wall it overlaps."""
        ...


class Motion:
    """Base class of person motions. Subclasses implement :meth:`start` and :meth:`intent`."""

    #: Whether the motion sets the pose itself (replay) instead of giving an intent.
    kinematic: bool = False

    def reset(self, rng: np.random.Generator, limits: PersonConfig, dt: float) -> None:
        """Draws whatever is random about this motion from ``rng``; ``dt`` is the step [s]."""

    def start(self) -> PersonState:
        """The person's initial state."""
        raise NotImplementedError

    def intent(self, t: float, s: float, state: PersonState) -> tuple[float, float, float | None]:
        """The intended ``(speed [m/s], feed-forward turn rate [rad/s], heading [rad] or None)``.

        Args:
            t: time since the start [s].
            s: distance walked so far [m].
            state: the person's current state.
        """
        raise NotImplementedError

    def state_at(self, t: float) -> PersonState:
        """The state at time ``t`` of a kinematic motion (replay); others do not implement it."""
        raise NotImplementedError

    def finished(self, t: float) -> bool:
        """True when a finite motion (a replayed track) has nothing more to play."""
        return False

    def describe(self) -> str:
        return type(self).__name__


class Walker:
    """Integrates a motion's intent into a person state, with limits and obstacle avoidance."""

    def __init__(self, motion: Motion, limits: PersonConfig, dt: float) -> None:
        self.motion = motion
        self.limits = limits
        self.dt = dt
        self.t = 0.0
        self.s = 0.0
        self.state = motion.start()
        self.intended_yaw = self.state.yaw
        self.avoiding = False
        #: The robot (x, y, radius) for a companion person; the env sets it every step.
        self.companion: tuple[float, float, float] | None = None
        #: The companion's pace: 1 walking as the motion says, 0 waiting.
        self.pace = 1.0

    def _companion_pace(self) -> float:
        """How fast a companion walks: 1 while the robot keeps up, down to 0 (waiting) as it
        falls behind the shoulder line between the slow and the wait lag."""
        lim = self.limits
        if self.companion is None or not lim.companion:
            return 1.0
        st = self.state
        rx, ry, _ = self.companion
        lag = -((rx - st.x) * math.cos(st.yaw) + (ry - st.y) * math.sin(st.yaw))
        span = lim.companion_wait_lag_m - lim.companion_slow_lag_m
        return min(max(1.0 - (lag - lim.companion_slow_lag_m) / span, 0.0), 1.0)

    def step(self, obstacles: ObstacleView | None = None) -> PersonState:
        """Advances the person by one step ``dt`` and returns the new state."""
        dt = self.dt
        lim = self.limits
        st = self.state
        pace = self.pace = self._companion_pace()
        rate = pace * lim.speed_scale
        if self.motion.kinematic:  # a recording: its clock slows with the pace
            self.t += dt * rate
            rec = self.motion.state_at(self.t)
            self.state = PersonState(rec.x, rec.y, rec.yaw, rec.v * rate, rec.w * rate)
            self.s += self.state.v * dt
            return self.state
        v_i, w_ff, yaw_i = self.motion.intent(self.t, self.s, st)
        v_i *= rate
        if yaw_i is None:
            self.intended_yaw = wrap_angle(self.intended_yaw + w_ff * dt)
        else:
            self.intended_yaw = yaw_i
        w_avoid = 0.0
        self.avoiding = False
        partner = self.companion is not None and lim.companion
        if (obstacles is not None or partner) and lim.avoid_obstacles:
            w_avoid = self._avoidance(obstacles)
        if self.avoiding:
            w_cmd = w_ff + w_avoid
        else:
            w_cmd = w_ff + lim.heading_gain_per_s * wrap_angle(self.intended_yaw - st.yaw)
        v_cmd = min(max(v_i, 0.0), lim.max_speed_mps)
        w_cmd = min(max(w_cmd, -lim.max_turn_rate_radps), lim.max_turn_rate_radps)
        dv = lim.max_accel_mps2 * dt
        dw = lim.max_turn_accel_radps2 * dt
        v = min(max(v_cmd, st.v - dv), st.v + dv)
        w = min(max(w_cmd, st.w - dw), st.w + dw)
        x, y, yaw = unicycle_step(st.x, st.y, st.yaw, v, w, dt)
        if obstacles is not None:  # a person slides along a wall, never through it ...
            xw, yw = obstacles.push_out_of_walls(x, y, lim.radius_m)
            nx, ny = xw - x, yw - y  # the wall's normal, out of it
            push = math.hypot(nx, ny)
            if push > 0.0:
                # ... and walks along it, facing the way they are going, never into it (a
                # body sliding sideways breaks the walk model the robot's estimate rests on,
                # eq. 2; no person walks so).
                nx, ny = nx / push, ny / push
                hx, hy = math.cos(yaw), math.sin(yaw)
                tx, ty = -ny, nx
                along = hx * tx + hy * ty
                meant = tx * math.cos(self.intended_yaw) + ty * math.sin(self.intended_yaw)
                if (
                    hx * nx + hy * ny < 0.0
                    and abs(along) >= WALL_SQUARE_ALONG
                    and along * meant > 0.0
                ):
                    # The heading less its part into the wall, when it leans the way they
                    # mean to go. Facing the wall nearly square, or leaning against their
                    # way (about to turn round towards it), they keep their heading.
                    if along < 0.0:
                        tx, ty = -tx, -ty
                    yaw = math.atan2(ty, tx)
                    w_max = lim.max_turn_rate_radps
                    w = min(max(wrap_angle(yaw - st.yaw) / dt, -w_max), w_max)
                x, y = xw, yw
        self.t += dt
        self.s += v * dt
        self.state = PersonState(x, y, yaw, v, w)
        return self.state

    def preview(self, horizon_s: float, dt: float) -> tuple[list[float], ...]:
        """The walk from the motion's start without obstacles, at step ``dt``, for up to
        ``horizon_s``: lists ``(s, x, y, yaw)``. The same law as :meth:`step` in a lean loop;
        this walker's own state is not touched."""
        motion = self.motion
        lim = self.limits
        st = motion.start()
        scale = lim.speed_scale
        if motion.kinematic:
            n = int(math.ceil(horizon_s / dt))
            out: tuple[list[float], ...] = ([0.0], [st.x], [st.y], [st.yaw])
            s_acc = 0.0
            for k in range(1, n + 1):
                st = motion.state_at(k * dt * scale)
                s_acc += st.v * scale * dt
                for lst, val in zip(out, (s_acc, st.x, st.y, st.yaw)):
                    lst.append(val)
                if motion.finished(k * dt * scale):
                    break
            return out
        x, y, yaw, v, w = st.x, st.y, st.yaw, st.v, st.w
        intended = yaw
        t = s_walk = 0.0
        gain = lim.heading_gain_per_s
        vmax, wmax = lim.max_speed_mps, lim.max_turn_rate_radps
        dv, dw = lim.max_accel_mps2 * dt, lim.max_turn_accel_radps2 * dt
        ss, xs, ys, yaws = [0.0], [x], [y], [yaw]
        for _ in range(int(math.ceil(horizon_s / dt))):
            v_i, w_ff, yaw_i = motion.intent(t, s_walk, PersonState(x, y, yaw, v, w))
            v_i *= scale
            intended = wrap_angle(intended + w_ff * dt) if yaw_i is None else yaw_i
            w_cmd = w_ff + gain * wrap_angle(intended - yaw)
            v_cmd = min(max(v_i, 0.0), vmax)
            w_cmd = min(max(w_cmd, -wmax), wmax)
            v = min(max(v_cmd, v - dv), v + dv)
            w = min(max(w_cmd, w - dw), w + dw)
            x, y, yaw = unicycle_step(x, y, yaw, v, w, dt)
            t += dt
            s_walk += v * dt
            ss.append(s_walk)
            xs.append(x)
            ys.append(y)
            yaws.append(yaw)
            if motion.finished(t):
                break
        return ss, xs, ys, yaws

    def _avoidance(self, obstacles: ObstacleView | None) -> float:
        """Turn rate that makes the person pass every obstacle ahead with a clearance.

        For each bounding circle within the look-ahead and in front, the heading must make an
        angle of at least ``asin((R + r_person + clearance) / distance)`` with the line to the
        obstacle's centre. The person turns away from the obstacle (to the right at a dead-on
        tie) by the missing angle, weighted by proximity; contributions add up.
        """
        lim = self.limits
        st = self.state
        margin = lim.radius_m + lim.avoid_clearance_m
        reach = lim.avoid_lookahead_m
        c, s = math.cos(st.yaw), math.sin(st.yaw)
        w_total = 0.0
        circles = obstacles.circle_list() if obstacles is not None else []
        if self.companion is not None and lim.companion:  # a partner steps around the robot
            circles = [*circles, self.companion]
        for ox, oy, r in circles:
            dx, dy = ox - st.x, oy - st.y
            fwd = dx * c + dy * s
            if fwd <= 0.0:
                continue  # behind
            need = r + margin
            dist = math.hypot(dx, dy)
            gap = dist - need
            if gap > reach:
                continue
            lat = -dx * s + dy * c
            theta_clear = math.asin(min(1.0, need / dist))
            p = math.atan2(lat, fwd)
            if abs(p) >= theta_clear:
                continue
            self.avoiding = True
            side = -1.0 if p >= 0.0 else 1.0  # obstacle on the left -> turn right
            proximity = max(0.0, 1.0 - gap / reach)
            w_total += side * 4.0 * (theta_clear - abs(p)) * (0.5 + proximity)
        return w_total
