"""Bystanders: a crowd around the pair, on the navground crowd engine.

Each bystander is a navground agent (ORCA by default; HRVO, HL or SocialForce selectable) with
an omnidirectional body of ``radius_m``, walking to goals drawn from the episode's seeded
stream. The accompanied person and (with ``see_robot=True``) the robot are *external* agents
of the same navground world: their poses and velocities are set every step from the
simulation, so bystanders avoid them (and each other, the walls and the obstacles), but their
own motion is the simulator's. With ``see_robot=False`` the robot is invisible to the crowd,
as in CrowdNav's published numbers.

Goals (``goals``), in the frame of the person's nominal path (``s`` along it, ``l`` to its
left) over the crowd's area:

* ``"crossing"``: from one side of the path to the other and back;
* ``"streams"``: along the path in both directions (counter-flow), turning at its ends;
* ``"random"``: random destinations in the area;
* ``"mixed"``: a third of each of those three;
* ``"oncoming"``: starting ahead of the pair and walking towards it, along the path (with
  ``stubborn`` bystanders coming straight down the robot's line without giving way);
* ``"overtaking"``: along the path in the person's direction, half of them ahead and slower
  (``slow_speed_mps``), half behind and faster (``fast_speed_mps``);
* ``"standing"``: standing in groups of up to three (they step aside when pushed, and stay);
* ``"routes"``: along the given polylines, waypoint by waypoint (around a corner).

``area_world`` replaces the path's area by a box in the world (a room).

A bystander that has not moved for ``stall_s`` gets a new random destination, so nobody
freezes for good. The crowd is reproducible from the seed (navground's ORCA is
deterministic), and pickles as plain state: its navground world is rebuilt on unpickling and
continues identically.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from accompany_gym.config import BEHAVIORS, CrowdConfig
from accompany_gym.config_base import ConfigError


@dataclass
class _Area:
    """The crowd's area in the frame of the person's path: origin, unit axes, extents."""

    origin: np.ndarray
    u: np.ndarray
    n: np.ndarray
    s_lo: float
    s_hi: float
    l_lo: float
    l_hi: float

    def world(self, s: float, lat: float) -> tuple[float, float]:
        p = self.origin + s * self.u + lat * self.n
        return float(p[0]), float(p[1])

    def local(self, x: float, y: float) -> tuple[float, float]:
        d = np.array([x, y]) - self.origin
        return float(d @ self.u), float(d @ self.n)


class Crowd:
    """The bystanders of one episode. Build it at reset; call :meth:`step` every physics step.

    Args:
        cfg: the crowd's config.
        rng: its own seeded stream (placement, speeds, goals).
        path_xy: (N, 2) the person's nominal path (or its start point alone).
        obstacles: the episode's ObstacleSet (static circles and segments are walls to the
            crowd; a placement keeps clear of everything).
        person: (x, y, radius) of the person at the start; robot: the same for the robot.
        dt: the physics step: bystanders decide every step (their navground agents then keep
            no timer between steps, which is what lets a rebuilt crowd continue identically).
    """

    def __init__(
        self,
        cfg: CrowdConfig,
        rng: np.random.Generator,
        path_xy: np.ndarray,
        obstacles: Any,
        person: tuple[float, float, float],
        robot: tuple[float, float, float],
        dt: float,
    ) -> None:
        self.cfg = cfg
        self.rng = rng
        self.dt = dt
        if cfg.area_world is not None:
            x0, y0, x1, y1 = cfg.area_world
            self.area = _Area(
                np.array([x0, y0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), 0.0, x1 - x0, 0.0, y1 - y0
            )
        else:
            self.area = _area(np.asarray(path_xy, dtype=np.float64).reshape(-1, 2), cfg.margin_m)
        self._static = _static_geometry(obstacles)
        self.person_radius_m = person[2]
        self.robot_radius_m = robot[2]
        n = cfg.count
        speeds = np.clip(
            rng.normal(cfg.speed_mean_mps, cfg.speed_std_mps, n), cfg.speed_min_mps, cfg.speed_max_mps
        )
        modes = [self._mode(k) for k in range(n)]
        if cfg.goals == "overtaking":  # slower ahead (even k), faster from behind (odd k)
            spread = rng.normal(0.0, 0.1, n)
            speeds = np.where(
                np.arange(n) % 2 == 0, cfg.slow_speed_mps + spread, cfg.fast_speed_mps + spread
            )
            speeds = np.clip(speeds, 0.2, cfg.speed_max_mps)
        self.speeds = speeds
        self.modes = modes
        self._robot_lateral = self.area.local(robot[0], robot[1])[1]
        #: Per bystander on a route: its route and the index of its next waypoint.
        self.route_of = np.zeros(n, dtype=np.int64)
        self.route_next = np.zeros(n, dtype=np.int64)
        self.route_dir = np.ones(n, dtype=np.int64)
        starts = self._place(n, obstacles, person, robot)
        self.goals = np.array([self._goal(k, starts[k], modes[k]) for k in range(n)]).reshape(n, 2)
        self.stalled_s = np.zeros(n)
        self._walking = np.array([m != "standing" for m in modes], dtype=bool)
        self.time_s = 0.0
        self._build(
            positions=starts,
            orientations=np.zeros(n),
            velocities=np.zeros((n, 2)),
            world_time=0.0,
            world_step=0,
            person=person,
            robot=robot,
        )

    # ------------------------------------------------------------------ set-up

    def _mode(self, k: int) -> str:
        if self.cfg.goals != "mixed":
            return self.cfg.goals
        return ("crossing", "streams", "random")[k % 3]

    def _candidate(self, k: int, mode: str, placed: list[tuple[float, float]]) -> tuple[float, float]:
        """A random start for bystander ``k`` in ``mode`` (checked by :meth:`_place`)."""
        a, rng, c = self.area, self.rng, self.cfg
        span = a.s_hi - a.s_lo
        if mode == "routes":
            r = k % len(c.routes)
            pts = np.asarray(c.routes[r], dtype=np.float64)
            seg = np.hypot(*np.diff(pts, axis=0).T)
            u = float(rng.uniform(0.0, float(seg.sum())))
            i = min(int(np.searchsorted(np.cumsum(seg), u)), len(seg) - 1)
            f = (u - float(np.sum(seg[:i]))) / max(float(seg[i]), 1e-9)
            p = pts[i] + f * (pts[i + 1] - pts[i])
            jitter = rng.normal(0.0, 0.3, 2)
            self.route_of[k], self.route_next[k], self.route_dir[k] = r, i + 1, 1
            return float(p[0] + jitter[0]), float(p[1] + jitter[1])
        if mode == "oncoming":
            lat = (
                self._robot_lateral
                if k < c.stubborn
                else float(np.clip(rng.normal(0.0, 1.2), a.l_lo, a.l_hi))
            )
            return a.world(float(rng.uniform(a.s_lo + 0.4 * span, a.s_hi)), lat)
        if mode == "overtaking":
            lat = float(np.clip(rng.normal(0.0, 1.2), a.l_lo, a.l_hi))
            if k % 2 == 0:  # ahead, slower
                return a.world(float(rng.uniform(3.0, max(3.5, min(12.0, 0.5 * a.s_hi)))), lat)
            behind = -3.0 if a.s_lo < -3.5 else 0.5 * a.s_lo  # behind, faster
            return a.world(float(rng.uniform(a.s_lo, behind)), lat)
        if mode == "standing" and k % 3 and placed:  # next to the group's first member
            ox, oy = placed[-1]
            ang = float(rng.uniform(-math.pi, math.pi))
            dist = 2 * c.radius_m + 0.35
            return ox + dist * math.cos(ang), oy + dist * math.sin(ang)
        return a.world(float(rng.uniform(a.s_lo, a.s_hi)), float(rng.uniform(a.l_lo, a.l_hi)))

    def _place(
        self,
        n: int,
        obstacles: Any,
        person: tuple[float, float, float],
        robot: tuple[float, float, float],
    ) -> np.ndarray:
        r, c = self.cfg.radius_m, self.cfg
        out: list[tuple[float, float]] = []
        for k in range(n):
            for _try in range(200):
                x, y = self._candidate(k, self.modes[k], out)
                if obstacles is not None and obstacles.min_distance(x, y, r) < 0.1:
                    continue
                if any(math.hypot(x - px, y - py) < pr + r + c.keep_clear_m for px, py, pr in (person, robot)):
                    continue
                if any(math.hypot(x - ox, y - oy) < 2 * r + 0.2 for ox, oy in out):
                    continue
                break
            else:
                raise ConfigError(
                    f"crowd: no free place for bystander {len(out) + 1} of {n} in the area; "
                    "lower crowd.count or raise crowd.margin_m"
                )
            out.append((x, y))
        return np.array(out, dtype=np.float64).reshape(n, 2)

    def _goal(self, k: int, at: np.ndarray, mode: str) -> tuple[float, float]:
        a = self.area
        s, lat = a.local(float(at[0]), float(at[1]))
        rng = self.rng
        if mode == "crossing":  # to the other side of the path, about where it crossed
            side = -1.0 if lat > 0 else 1.0
            target = a.l_hi if side > 0 else a.l_lo
            return a.world(float(np.clip(s + rng.normal(0.0, 2.0), a.s_lo, a.s_hi)), target)
        if mode == "streams":  # along the path, to the far end
            end = a.s_lo if s > 0.5 * (a.s_lo + a.s_hi) else a.s_hi
            return a.world(end, float(np.clip(lat + rng.normal(0.0, 0.5), a.l_lo, a.l_hi)))
        if mode == "oncoming":  # towards the pair's start, keeping to its line; then back
            end = a.s_hi if s < a.s_lo + 1.0 else a.s_lo
            return a.world(end, lat)
        if mode == "overtaking":  # the person's way, to the far end
            return a.world(a.s_hi, lat)
        if mode == "standing":
            return float(at[0]), float(at[1])
        if mode == "routes":
            route = self.cfg.routes[int(self.route_of[k])]
            i = int(self.route_next[k])
            if not 0 <= i < len(route):  # at an end: walk it back
                self.route_dir[k] = -self.route_dir[k]
                i = len(route) - 2 if i >= len(route) else 1
            self.route_next[k] = i + self.route_dir[k]
            x, y = route[i]
            return float(x), float(y)
        return a.world(float(rng.uniform(a.s_lo, a.s_hi)), float(rng.uniform(a.l_lo, a.l_hi)))

    def _build(
        self,
        positions: np.ndarray,
        orientations: np.ndarray,
        velocities: np.ndarray,
        world_time: float,
        world_step: int,
        person: tuple[float, float, float],
        robot: tuple[float, float, float],
    ) -> None:
        try:
            from navground import core, sim
        except ImportError as exc:  # pragma: no cover - a declared dependency
            raise ImportError("bystanders need navground: pip install navground") from exc
        c = self.cfg
        w = sim.World()
        for x0, y0, x1, y1 in self._static["segments"]:
            w.add_wall(sim.Wall(core.LineSegment((x0, y0), (x1, y1))))
        for x, y, r in self._static["circles"]:
            w.add_obstacle(sim.Obstacle((x, y), r))
        behavior_cls = getattr(core.behaviors, BEHAVIORS[c.behavior])
        self._agents: list[Any] = []
        self._behaviors: list[Any] = []
        for k in range(c.count):
            # A stubborn bystander heads straight for its destination, giving way to nobody.
            beh = core.behaviors.DummyBehavior() if k < c.stubborn else behavior_cls()
            beh.optimal_speed = float(self.speeds[k])
            beh.horizon = c.horizon_s
            beh.safety_margin = c.safety_margin_m
            beh.target = core.Target(position=tuple(self.goals[k]), position_tolerance=0.5)
            agent = sim.Agent(
                radius=c.radius_m,
                behavior=beh,
                kinematics=core.kinematics.OmnidirectionalKinematics(c.speed_max_mps, 3.0),
                control_period=self.dt,
            )
            agent.pose = core.Pose2(tuple(positions[k]), float(orientations[k]))
            agent.twist = core.Twist2(tuple(velocities[k]), 0.0)
            w.add_agent(agent)
            self._agents.append(agent)
            self._behaviors.append(beh)
        grow = c.external_margin_m
        self._person = sim.Agent(radius=person[2] + grow)
        self._person.pose = core.Pose2((person[0], person[1]), 0.0)
        w.add_agent(self._person)
        self._robot = None
        if c.see_robot:
            self._robot = sim.Agent(radius=robot[2] + grow)
            self._robot.pose = core.Pose2((robot[0], robot[1]), 0.0)
            w.add_agent(self._robot)
        w.time = world_time
        w.step = world_step
        self._world = w
        self._core = core
        self.positions = positions.astype(np.float64).copy()

    # ------------------------------------------------------------------ stepping

    def step(
        self,
        dt: float,
        person_xy_v: tuple[float, float, float, float],
        robot_xy_v: tuple[float, float, float, float],
    ) -> np.ndarray:
        """Advances the crowd by ``dt`` with the person and the robot at ``(x, y, vx, vy)``;
        returns the bystanders' new positions (n, 2)."""
        core = self._core
        for agent, (x, y, vx, vy) in (
            (self._person, person_xy_v),
            (self._robot, robot_xy_v),
        ):
            if agent is not None:
                agent.pose = core.Pose2((x, y), 0.0)
                agent.twist = core.Twist2((vx, vy), 0.0)
        self._world.update(dt)
        self.time_s += dt
        agents = self._agents
        prev = self.positions
        pos = np.array([a.position for a in agents], dtype=np.float64).reshape(-1, 2)
        self.positions = pos
        arrived = np.hypot(*(pos - self.goals).T) < 0.6
        arrived &= self._walking
        slow = np.hypot(*(pos - prev).T) < 0.05 * dt  # slower than 5 cm/s
        self.stalled_s = np.where(slow & ~arrived & self._walking, self.stalled_s + dt, 0.0)
        for k in np.flatnonzero(arrived | (self.stalled_s > self.cfg.stall_s)):
            mode = "random" if self.stalled_s[k] > self.cfg.stall_s else self.modes[k]
            self.goals[k] = self._goal(int(k), pos[k], mode)
            self.stalled_s[k] = 0.0
            self._behaviors[k].target = core.Target(
                position=tuple(self.goals[k]), position_tolerance=0.5
            )
        return pos

    @property
    def velocities(self) -> np.ndarray:
        """The bystanders' velocities (n, 2) [m/s] (read from the engine on access)."""
        return np.array([a.velocity for a in self._agents], dtype=np.float64).reshape(-1, 2)

    # ------------------------------------------------------------------ pickling

    def __getstate__(self) -> dict[str, Any]:
        state = {k: v for k, v in self.__dict__.items() if k not in ("_world", "_agents", "_behaviors", "_person", "_robot", "_core")}
        state["_plain"] = {
            "velocities": self.velocities,
            "orientations": np.array([a.orientation for a in self._agents]),
            "world_time": self._world.time,
            "world_step": self._world.step,
            "person": (*self._person.position, self.person_radius_m),
            "person_velocity": tuple(self._person.velocity),
            "robot": None if self._robot is None else (*self._robot.position, self.robot_radius_m),
            "robot_velocity": None if self._robot is None else tuple(self._robot.velocity),
        }
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        plain = state.pop("_plain")
        self.__dict__.update(state)
        robot = plain["robot"] or (0.0, 0.0, self.robot_radius_m)
        self._build(
            positions=self.positions,
            orientations=plain["orientations"],
            velocities=plain["velocities"],
            world_time=plain["world_time"],
            world_step=plain["world_step"],
            person=plain["person"],
            robot=robot,
        )
        core = self._core
        self._person.twist = core.Twist2(plain["person_velocity"], 0.0)
        if self._robot is not None and plain["robot_velocity"] is not None:
            self._robot.twist = core.Twist2(plain["robot_velocity"], 0.0)


def _area(path_xy: np.ndarray, margin: float) -> _Area:
    start = path_xy[0]
    end = path_xy[-1]
    d = end - start
    if float(np.hypot(*d)) < 1.0:  # a loop or a standing person: the path's own extent
        d = np.array([1.0, 0.0])
    u = d / np.hypot(*d)
    n = np.array([-u[1], u[0]])
    rel = path_xy - start
    s = rel @ u
    lat = rel @ n
    return _Area(
        start.copy(), u, n, float(s.min()) - margin, float(s.max()) + margin,
        float(lat.min()) - margin, float(lat.max()) + margin,
    )


def _static_geometry(obstacles: Any) -> dict[str, list[tuple[float, ...]]]:
    if obstacles is None:
        return {"segments": [], "circles": []}
    static = ~np.asarray(obstacles.moving, dtype=bool)
    circles: list[tuple[float, ...]] = [
        (float(x), float(y), float(r))
        for (x, y), r, keep in zip(obstacles.centres, obstacles.radii, static)
        if keep
    ]
    segments = [tuple(float(v) for v in seg) for seg in obstacles.segments]
    return {"segments": segments, "circles": circles}


class Legs:
    """What a shin-height LiDAR sees of walking bystanders: two legs each.

    Each leg is a disc of ``leg_radius_m``, ``leg_spacing_m / 2`` to either side of the body's
    centre across its walking direction, and swinging along it in antiphase by
    ``leg_swing_m * sin(phase)`` (scaled by the speed up to 1.3 m/s; side by side when
    standing); the phase advances by 2 pi per ``stride_m`` walked. The heading is the
    direction of motion, held while nearly standing.
    """

    def __init__(self, cfg: CrowdConfig, positions: np.ndarray) -> None:
        self.cfg = cfg
        n = len(positions)
        self.heading = np.zeros(n)
        self.phase = np.zeros(n)
        self.speed = np.zeros(n)
        self._last = positions.copy()

    def step(self, positions: np.ndarray, dt: float) -> None:
        d = positions - self._last
        dist = np.hypot(d[:, 0], d[:, 1])
        moving = dist > 0.1 * dt  # faster than 0.1 m/s
        self.heading = np.where(moving, np.arctan2(d[:, 1], d[:, 0]), self.heading)
        self.phase = np.mod(self.phase + 2 * math.pi * dist / self.cfg.stride_m, 2 * math.pi)
        self.speed = dist / dt
        self._last = positions.copy()

    def circles(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Leg centres (2n, 2) (left legs, then right legs) and radii (2n,)."""
        c = self.cfg
        f = np.column_stack([np.cos(self.heading), np.sin(self.heading)])
        lat = np.column_stack([-f[:, 1], f[:, 0]])
        swing = c.leg_swing_m * np.minimum(self.speed / 1.3, 1.0) * np.sin(self.phase)
        half = 0.5 * c.leg_spacing_m
        left = positions + half * lat + swing[:, None] * f
        right = positions - half * lat - swing[:, None] * f
        centres = np.concatenate([left, right])
        return centres, np.full(len(centres), c.leg_radius_m)
