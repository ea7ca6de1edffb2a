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
from numba import njit

from accompany_gym.compiled import hypot, py_max, py_min
from accompany_gym.config import PersonConfig
from accompany_gym.geometry import unicycle_step, wrap_angle
from accompany_gym.world.obstacles import push_out_kernel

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
    """What a walker needs to know about obstacles (:class:`accompany_gym.world.ObstacleSet`
    is one), world frame, as the compiled walk step reads them."""

    def sweep_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``centres`` (N, 2) and ``radii`` (N,) of the circles, the segments (M, 6) as
        ``ax, ay, ex, ey, 1/|e|^2, box index or -1`` (walls and box edges: the person is
        pushed out of these) and the boxes' bounding circles (G, 3) ``x, y, r`` (the person
        steers round these and the circles) [m]."""
        ...


#: A walker among no obstacles.
_NO_OBSTACLES = (np.zeros((0, 2)), np.zeros(0), np.zeros((0, 6)), np.zeros((0, 3)))
#: The companion argument of :func:`_walk_kernel` when there is none (x, y, radius).
_NO_COMPANION = (0.0, 0.0, 0.0)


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
        self._lim_src, self._lim_dt = limits, dt
        self._lim = _kernel_limits(limits, dt)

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
        if self._lim_src is not lim or self._lim_dt != dt:  # limits or step replaced
            self._lim = _kernel_limits(lim, dt)
            self._lim_src, self._lim_dt = lim, dt
        comp = self.companion if lim.companion else None
        centres, radii, segs, boxes = (
            obstacles.sweep_arrays() if obstacles is not None else _NO_OBSTACLES
        )
        x, y, yaw, v, w, self.intended_yaw, self.avoiding = _walk_kernel(
            st.x, st.y, st.yaw, st.v, st.w, self.intended_yaw,
            v_i * rate, w_ff, yaw_i is not None, 0.0 if yaw_i is None else yaw_i, dt, self._lim,
            lim.avoid_obstacles and (obstacles is not None or comp is not None),
            obstacles is not None, comp is not None, *(comp if comp is not None else _NO_COMPANION),
            centres, radii, segs, boxes,
        )  # fmt: skip
        self.t += dt
        self.s += v * dt
        self.state = PersonState(x, y, yaw, v, w)
        return self.state

    def preview(self, horizon_s: float, dt: float) -> tuple[list[float], ...]:
        """The walk from the motion's start without obstacles, at step ``dt``, for up to
        ``horizon_s``: lists ``(s, x, y, yaw)``. The same walk step as :meth:`step` (its
        kernel, with nothing to avoid); this walker's own state is not touched."""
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
        lim_k = _kernel_limits(lim, dt)
        centres, radii, segs, boxes = _NO_OBSTACLES
        ss, xs, ys, yaws = [0.0], [x], [y], [yaw]
        for _ in range(int(math.ceil(horizon_s / dt))):
            v_i, w_ff, yaw_i = motion.intent(t, s_walk, PersonState(x, y, yaw, v, w))
            # The walk step of :meth:`step` with nothing to avoid, at the motion's own pace.
            x, y, yaw, v, w, intended, _ = _walk_kernel(
                x, y, yaw, v, w, intended, v_i * scale, w_ff, yaw_i is not None,
                0.0 if yaw_i is None else yaw_i, dt, lim_k, False, False, False, *_NO_COMPANION,
                centres, radii, segs, boxes,
            )  # fmt: skip
            t += dt
            s_walk += v * dt
            ss.append(s_walk)
            xs.append(x)
            ys.append(y)
            yaws.append(yaw)
            if motion.finished(t):
                break
        return ss, xs, ys, yaws


def _kernel_limits(lim: PersonConfig, dt: float) -> np.ndarray:
    """The limits as :func:`_walk_kernel` reads them, (8,) float64 (an array: a tuple
    argument costs the compiled call more)."""
    return np.array(
        (
            lim.radius_m, lim.radius_m + lim.avoid_clearance_m, lim.avoid_lookahead_m,
            lim.heading_gain_per_s, lim.max_speed_mps, lim.max_turn_rate_radps,
            lim.max_accel_mps2 * dt, lim.max_turn_accel_radps2 * dt,
        ),
        dtype=np.float64,
    )  # fmt: skip


@njit(cache=True)
def _walk_kernel(
    x: float,
    y: float,
    yaw: float,
    v0: float,
    w0: float,
    intended_yaw: float,
    v_i: float,
    w_ff: float,
    has_yaw_i: bool,
    yaw_i: float,
    dt: float,
    lim: np.ndarray,
    avoid: bool,
    walls: bool,
    has_companion: bool,
    companion_x: float,
    companion_y: float,
    companion_r: float,
    centres: np.ndarray,
    radii: np.ndarray,
    segs: np.ndarray,
    boxes: np.ndarray,
) -> tuple[float, float, float, float, float, float, bool]:
    """One step of :meth:`Walker.step` after the motion's intent, compiled: the avoidance,
    the limits, the exact unicycle step and the slide along a wall. ``lim`` is ``radius,
    radius + clearance, look-ahead, heading gain, max speed, max turn rate, max speed change
    and max turn-rate change in a step``. Returns the new ``x, y, yaw, v, w``, the intended
    heading and whether the person is avoiding something. The companion's robot (x, y,
    radius) comes as three floats (a tuple argument costs the call more)."""
    radius, margin, reach, gain = lim[0], lim[1], lim[2], lim[3]
    v_max, w_max, dv, dw = lim[4], lim[5], lim[6], lim[7]
    intended = yaw_i if has_yaw_i else wrap_angle(intended_yaw + w_ff * dt)
    # Avoidance: for each bounding circle within the look-ahead and in front, the heading
    # must make an angle of at least asin((R + r_person + clearance) / distance) with the line
    # to its centre. The person turns away (to the right at a dead-on tie) by the missing
    # angle, weighted by proximity; contributions add up. Circles, then the boxes' bounding
    # circles, then the companion's robot.
    w_avoid = 0.0
    avoiding = False
    if avoid:
        c, s = math.cos(yaw), math.sin(yaw)
        n_c = radii.shape[0] if walls else 0
        n_b = boxes.shape[0] if walls else 0
        for k in range(n_c + n_b + (1 if has_companion else 0)):
            if k < n_c:
                ox, oy, r = centres[k, 0], centres[k, 1], radii[k]
            elif k < n_c + n_b:
                ox, oy, r = boxes[k - n_c, 0], boxes[k - n_c, 1], boxes[k - n_c, 2]
            else:
                ox, oy, r = companion_x, companion_y, companion_r
            dx, dy = ox - x, oy - y
            fwd = dx * c + dy * s
            if fwd <= 0.0:
                continue  # behind
            need = r + margin
            dist = hypot(dx, dy)
            gap = dist - need
            if gap > reach:
                continue
            lat = -dx * s + dy * c
            theta_clear = math.asin(py_min(1.0, need / dist))
            p = math.atan2(lat, fwd)
            if abs(p) >= theta_clear:
                continue
            avoiding = True
            side = -1.0 if p >= 0.0 else 1.0  # obstacle on the left -> turn right
            proximity = py_max(0.0, 1.0 - gap / reach)
            w_avoid += side * 4.0 * (theta_clear - abs(p)) * (0.5 + proximity)
    if avoiding:
        w_cmd = w_ff + w_avoid
    else:
        w_cmd = w_ff + gain * wrap_angle(intended - yaw)
    v_cmd = py_min(py_max(v_i, 0.0), v_max)
    w_cmd = py_min(py_max(w_cmd, -w_max), w_max)
    v = py_min(py_max(v_cmd, v0 - dv), v0 + dv)
    w = py_min(py_max(w_cmd, w0 - dw), w0 + dw)
    x1, y1, yaw1 = unicycle_step(x, y, yaw, v, w, dt)
    if walls and segs.shape[0] > 0:  # a person slides along a wall, never through it ...
        xw, yw, _ = push_out_kernel(x1, y1, radius, 3, False, centres, radii, segs, boxes)
        nx, ny = xw - x1, yw - y1  # the wall's normal, out of it
        push = hypot(nx, ny)
        if push > 0.0:
            # ... and walks along it, facing the way they are going, never into it (a body
            # sliding sideways breaks the walk model the robot's estimate rests on, eq. 2; no
            # person walks so).
            nx, ny = nx / push, ny / push
            hx, hy = math.cos(yaw1), math.sin(yaw1)
            tx, ty = -ny, nx
            along = hx * tx + hy * ty
            meant = tx * math.cos(intended) + ty * math.sin(intended)
            if hx * nx + hy * ny < 0.0 and abs(along) >= WALL_SQUARE_ALONG and along * meant > 0.0:
                # The heading less its part into the wall, when it leans the way they mean to
                # go. Facing the wall nearly square, or leaning against their way (about to
                # turn round towards it), they keep their heading.
                if along < 0.0:
                    tx, ty = -tx, -ty
                yaw1 = math.atan2(ty, tx)
                w = py_min(py_max(wrap_angle(yaw1 - yaw) / dt, -w_max), w_max)
            x1, y1 = xw, yw
    return x1, y1, yaw1, v, w, intended, avoiding
