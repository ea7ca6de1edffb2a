"""The pymunk world: robot, person and obstacles. Built anew for every episode.

* The robot is a dynamic disc. Each physics step its velocity is set so that pymunk's
  integrator reproduces the exact zero-order-hold unicycle motion for the wheels' ``(v, w)``
  (velocity along the chord of the arc); contacts then push it out of obstacles and the person.
  Shapes are frictionless, so a contact never spins the robot.
* The person is a kinematic disc that follows its motion: it pushes the robot and is never
  pushed (it can be bumped into).
* Static obstacles are static shapes; shuttling ones kinematic discs. Driven circles
  (bystanders) live in the numpy geometry only and are moved there every step.

Distances and collisions are computed from the same numpy geometry the LiDAR uses
(:class:`~accompany_gym.world.obstacles.ObstacleSet`), so they do not depend on pymunk's
internal contact state.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import pymunk
from numba import njit
from pymunk import _chipmunk

from accompany_gym.compiled import hypot, py_max, py_min
from accompany_gym.geometry import unicycle_chord, wrap_angle
from accompany_gym.world.obstacles import ObstacleSet, push_out_kernel

if TYPE_CHECKING:  # the walker's module imports the obstacle sweeps from this package
    from accompany_gym.humans.base import PersonState

#: Surface distance at or below which two bodies count as touching [m].
CONTACT_TOLERANCE_M = 1e-3

# The hot path calls Chipmunk through pymunk's cffi binding, as pymunk's own properties do
# (``Body.velocity = v`` is ``lib.cpBodySetVelocity(body._body, v)`` behind a typo check and an
# assert; ``Space.step`` adds its bookkeeping for callbacks and deferred adds, which this world
# never has after its first step): the same calls, the same numbers, about a microsecond less
# each. tests/test_world.py checks them against the public properties. pymunk is pinned < 8.
_cp = _chipmunk.lib

CAT_ROBOT = 0b0001
CAT_PERSON = 0b0010
CAT_OBSTACLE = 0b0100


class World:
    """Physics of one episode.

    Args:
        obstacles: the episode's obstacles (moved in place if some are moving).
        robot_pose: ``(x, y, yaw)`` of the robot's axle midpoint [m, m, rad].
        robot_radius_m, robot_mass_kg: the robot's disc.
        person: the person's initial state; person_radius_m its disc.
    """

    def __init__(
        self,
        obstacles: ObstacleSet,
        robot_pose: tuple[float, float, float],
        robot_radius_m: float,
        robot_mass_kg: float,
        person: PersonState,
        person_radius_m: float,
    ) -> None:
        self.obstacles = obstacles
        self.robot_radius_m = robot_radius_m
        self.person_radius_m = person_radius_m
        self.t = 0.0
        space = pymunk.Space()
        space.collision_slop = 1e-4
        space.iterations = 10
        self.space = space

        body = pymunk.Body(robot_mass_kg, math.inf)
        body.position = robot_pose[0], robot_pose[1]
        body.angle = robot_pose[2]
        shape = pymunk.Circle(body, robot_radius_m)
        shape.friction = 0.0
        shape.elasticity = 0.0
        shape.filter = pymunk.ShapeFilter(categories=CAT_ROBOT)
        space.add(body, shape)
        self.robot_body = body
        self._robot_pose = (float(robot_pose[0]), float(robot_pose[1]), wrap_angle(robot_pose[2]))
        self._obstacle_distance = obstacles.min_distance(
            robot_pose[0], robot_pose[1], robot_radius_m
        )
        self._person_distance = (
            math.hypot(robot_pose[0] - person.x, robot_pose[1] - person.y)
            - robot_radius_m
            - person_radius_m
        )

        pb = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        pb.position = person.x, person.y
        pb.angle = person.yaw
        ps = pymunk.Circle(pb, person_radius_m)
        ps.friction = 0.0
        ps.filter = pymunk.ShapeFilter(categories=CAT_PERSON)
        space.add(pb, ps)
        self.person_body = pb
        self.person = person

        self.moving_bodies: list[tuple[int, pymunk.Body]] = []
        #: Where each of them is now (as the geometry has it), in the same order.
        self._moving_xy: list[tuple[float, float]] = []
        driven = np.flatnonzero(obstacles.driven)
        self._driven_idx = driven if len(driven) else None
        static = space.static_body
        for i in range(obstacles.num_circles):
            c = obstacles.centres[i]
            r = float(obstacles.radii[i])
            if obstacles.driven[i]:
                # Bystanders live in the numpy geometry only: a contact with one ends the
                # episode, so pymunk has no impulse to resolve for them.
                continue
            if obstacles.moving[i]:
                mb = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                mb.position = float(c[0]), float(c[1])
                cs = pymunk.Circle(mb, r)
                space.add(mb, cs)
                self.moving_bodies.append((i, mb))
                self._moving_xy.append((float(c[0]), float(c[1])))
            else:
                cs = pymunk.Circle(static, r, offset=(float(c[0]), float(c[1])))
                space.add(cs)
            cs.friction = 0.0
            cs.filter = pymunk.ShapeFilter(categories=CAT_OBSTACLE)
        for poly in obstacles.boxes:
            shp = pymunk.Poly(static, [tuple(p) for p in poly])
            shp.friction = 0.0
            shp.filter = pymunk.ShapeFilter(categories=CAT_OBSTACLE)
            space.add(shp)
        for seg in obstacles.wall_segments:
            wall = pymunk.Segment(static, (seg[0], seg[1]), (seg[2], seg[3]), 0.0)
            wall.friction = 0.0
            wall.filter = pymunk.ShapeFilter(categories=CAT_OBSTACLE)
            space.add(wall)

    # ------------------------------------------------------------------ state

    def robot_pose(self) -> tuple[float, float, float]:
        """The robot's axle pose ``(x, y, yaw)``, read from the physics after each step."""
        return self._robot_pose

    def robot_obstacle_distance(self) -> float:
        """Surface distance from the robot to the nearest obstacle [m] after the last step
        (0 when touching, inf when there are no obstacles)."""
        return self._obstacle_distance

    def robot_person_distance(self) -> float:
        """Surface distance between the robot's and the person's discs [m] (0 when touching)."""
        return self._person_distance

    # ------------------------------------------------------------------ step

    def step(
        self,
        v: float,
        w: float,
        person_next: PersonState,
        dt: float,
        driven_next: np.ndarray | None = None,
    ) -> None:
        """Advances the world by ``dt`` with the wheels at ``(v, w)``, the person moving to
        ``person_next`` and the driven circles (bystanders, in index order) to
        ``driven_next`` (K, 2)."""
        b = self.robot_body
        chord, mid = unicycle_chord(self._robot_pose[2], v, w, dt)
        speed = chord / dt
        _cp.cpBodySetVelocity(b._body, (speed * math.cos(mid), speed * math.sin(mid)))
        _cp.cpBodySetAngularVelocity(b._body, w)

        pb = self.person_body._body
        cur = self.person
        _cp.cpBodySetPosition(pb, (cur.x, cur.y))
        _cp.cpBodySetVelocity(pb, ((person_next.x - cur.x) / dt, (person_next.y - cur.y) / dt))

        t_next = self.t + dt
        if self._driven_idx is not None:
            if driven_next is None:
                raise ValueError("this world has driven circles (bystanders): pass driven_next")
            self.obstacles.move_driven(self._driven_idx, driven_next)
        if self.moving_bodies:
            obs = self.obstacles
            moved_xy = self._moving_xy
            for k, (i, mb) in enumerate(self.moving_bodies):
                x0, y0 = moved_xy[k]
                x1, y1 = obs.shuttle_position(i, t_next)
                _cp.cpBodySetPosition(mb._body, (x0, y0))
                _cp.cpBodySetVelocity(mb._body, ((x1 - x0) / dt, (y1 - y0) / dt))
                obs.move_circle(i, x1, y1)
                moved_xy[k] = (x1, y1)

        space = self.space
        if (
            space._bodies_to_check
            or space._add_later
            or space._remove_later
            or space._post_step_callbacks
        ):
            space.step(dt)  # the first step checks the bodies; nothing else defers work
        else:
            _cp.cpSpaceStep(space._space, dt)
        p = _cp.cpBodyGetPosition(b._body)
        self._robot_pose = (p.x, p.y, wrap_angle(_cp.cpBodyGetAngle(b._body)))
        self._resolve_penetration(person_next)
        self.person = person_next
        self.t = t_next

    def _resolve_penetration(self, person: PersonState) -> None:
        """Projects the robot out of obstacles and the person after the physics step.

        pymunk integrates positions *before* it solves contacts, and the robot's velocity is
        set from the command every step, so its contact impulses alone would let a robot that
        keeps pushing sink into a wall. Like a kinematic character controller, the robot is
        moved back along the contact normals to the surface: it slides along walls and is
        shoved by the person, never through them. The same sweep gives the distances.
        """
        x, y, yaw = self._robot_pose
        x, y, self._obstacle_distance, self._person_distance, moved = _separate_kernel(
            x, y, self.robot_radius_m, person.x, person.y, person.yaw, self.person_radius_m,
            *self.obstacles.sweep_arrays(),
        )  # fmt: skip
        if moved:
            _cp.cpBodySetPosition(self.robot_body._body, (x, y))
            self._robot_pose = (x, y, yaw)

    def lidar_circles(self) -> tuple[np.ndarray, np.ndarray]:
        """Every disc the LiDAR can see (obstacles and the person): centres (N, 2), radii (N,)."""
        obs = self.obstacles
        centres = np.empty((obs.num_circles + 1, 2))
        centres[:-1] = obs.centres
        centres[-1] = (self.person.x, self.person.y)
        radii = np.empty(obs.num_circles + 1)
        radii[:-1] = obs.radii
        radii[-1] = self.person_radius_m
        return centres, radii


@njit(cache=True)
def _separate_kernel(
    x: float,
    y: float,
    r: float,
    px: float,
    py: float,
    p_yaw: float,
    p_r: float,
    centres: np.ndarray,
    radii: np.ndarray,
    segs: np.ndarray,
    boxes: np.ndarray,
) -> tuple[float, float, float, float, bool]:
    """:meth:`World._resolve_penetration` for a robot disc (x, y, r) and the person's disc
    (px, py, p_r) heading ``p_yaw``: out of the obstacles, then out of the person (sideways
    to their heading when exactly on them) and out of the obstacles again. Returns the new
    position, the surface distances to the obstacles and to the person (0 when touching) and
    whether the robot was moved."""
    x, y, d_obs = push_out_kernel(x, y, r, 3, True, centres, radii, segs, boxes)
    moved = d_obs < 0.0
    dx, dy = x - px, y - py
    dist = hypot(dx, dy)
    pen = r + p_r - dist
    if pen > 0.0:
        if dist < 1e-12:
            side = p_yaw + math.pi / 2
            dx, dy, dist = math.cos(side), math.sin(side), 1.0
        x += dx / dist * pen
        y += dy / dist * pen
        x, y, d2 = push_out_kernel(x, y, r, 3, True, centres, radii, segs, boxes)
        d_obs = py_min(d_obs, d2)
        moved = True
    # After a correction the robot touches the surface: report contact (0), not the overlap.
    return x, y, py_max(d_obs, 0.0), py_max(-pen, 0.0), moved
