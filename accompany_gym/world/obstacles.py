"""Obstacle geometry as numpy arrays: one description shared by physics, LiDAR and distances.

Circles (static or moving) and line segments (walls and the edges of boxes). Boxes are kept
as polygons too, for pymunk, and each box has a bounding circle for the person's avoidance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from accompany_gym.compiled import hypot
from accompany_gym.config import ObstacleConfig


@dataclass
class ObstacleSet:
    """All obstacles of an episode, world frame.

    Attributes:
        centres: (Nc, 2) circle centres [m], updated in place for moving circles.
        radii: (Nc,) circle radii [m].
        moving: (Nc,) bool, True for circles that move (shuttle, or are driven).
        shuttle_origin, shuttle_dir: (Nc, 2) centre of the shuttle and its unit direction.
        shuttle_amp_m: (Nc,) half-length of the shuttle [m]; shuttle_speed_mps (Nc,).
        shuttle_phase_m: (Nc,) initial position along the shuttle in [0, 4 amp).
        segments: (Ns, 4) as ``x0, y0, x1, y1`` [m].
        boxes: list of (4, 2) polygons (world frame), whose edges are also in ``segments``.
    """

    centres: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    radii: np.ndarray = field(default_factory=lambda: np.zeros(0))
    moving: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    shuttle_origin: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    shuttle_dir: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    shuttle_amp_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    shuttle_speed_mps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    shuttle_phase_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    boxes: list[np.ndarray] = field(default_factory=list)
    box_circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    #: Per segment: the index of the box it belongs to, or -1 for a wall.
    segment_groups: list[int] = field(default_factory=list)
    #: (Nc,) bool, True for moving circles driven from outside (bystanders), not shuttling.
    driven: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def __post_init__(self) -> None:
        self._refresh_bounding()

    def _refresh_bounding(self) -> None:
        """Marks the cached views (segments and boxes as the sweeps read them, the shuttles'
        parameters) stale; they are rebuilt on next use. Moving a circle needs no rebuild: the
        sweeps read ``centres`` itself."""
        self._dirty = True

    def _rebuild(self) -> None:
        self._dirty = False
        # Per circle: amplitude, origin, phase, speed, direction of its shuttle (Python floats).
        self._shuttles = list(
            zip(
                self.shuttle_amp_m.tolist(),
                self.shuttle_origin[:, 0].tolist(),
                self.shuttle_origin[:, 1].tolist(),
                self.shuttle_phase_m.tolist(),
                self.shuttle_speed_mps.tolist(),
                self.shuttle_dir[:, 0].tolist(),
                self.shuttle_dir[:, 1].tolist(),
            )
        )
        seg = self.segments
        e = seg[:, 2:] - seg[:, :2]
        len2 = np.einsum("ij,ij->i", e, e)
        # Per segment, as the compiled sweeps read it: start, direction, 1/|e|^2 (0 for a
        # point) and its box's index (-1 for a wall, stored as a float).
        self._seg_arr = np.empty((len(seg), 6))
        self._seg_arr[:, :2] = seg[:, :2]
        self._seg_arr[:, 2:4] = e
        self._seg_arr[:, 4] = np.where(len2 > 0, 1.0 / np.where(len2 > 0, len2, 1.0), 0.0)
        self._seg_arr[:, 5] = self.segment_groups
        self._box_arr = np.ascontiguousarray(self.box_circles, dtype=np.float64).reshape(-1, 3)

    @property
    def num_circles(self) -> int:
        return len(self.radii)

    def add_circle(self, x: float, y: float, r: float) -> None:
        self.centres = np.vstack([self.centres, [x, y]])
        self.radii = np.append(self.radii, r)
        self.moving = np.append(self.moving, False)
        self.driven = np.append(self.driven, False)
        self.shuttle_origin = np.vstack([self.shuttle_origin, [x, y]])
        self.shuttle_dir = np.vstack([self.shuttle_dir, [1.0, 0.0]])
        self.shuttle_amp_m = np.append(self.shuttle_amp_m, 0.0)
        self.shuttle_speed_mps = np.append(self.shuttle_speed_mps, 0.0)
        self.shuttle_phase_m = np.append(self.shuttle_phase_m, 0.0)
        self._refresh_bounding()

    def add_moving_circle(
        self,
        origin: tuple[float, float],
        direction: tuple[float, float],
        amp_m: float,
        speed_mps: float,
        r: float,
        phase_m: float = 0.0,
    ) -> None:
        self.add_circle(origin[0], origin[1], r)
        n = math.hypot(*direction)
        self.moving[-1] = True
        self.shuttle_dir[-1] = (direction[0] / n, direction[1] / n)
        self.shuttle_amp_m[-1] = amp_m
        self.shuttle_speed_mps[-1] = speed_mps
        self.shuttle_phase_m[-1] = phase_m
        self.centres[-1] = self.shuttle_position(len(self.radii) - 1, 0.0)
        self._refresh_bounding()

    def add_driven_circle(self, x: float, y: float, r: float) -> int:
        """A moving circle whose position is set from outside every step (a bystander);
        returns its index."""
        self.add_circle(x, y, r)
        self.moving[-1] = True
        self.driven[-1] = True
        self._refresh_bounding()
        return len(self.radii) - 1

    def add_segment(self, x0: float, y0: float, x1: float, y1: float, group: int = -1) -> None:
        self.segments = np.vstack([self.segments, [x0, y0, x1, y1]])
        self.segment_groups.append(group)
        self._refresh_bounding()

    def add_box(self, cx: float, cy: float, length: float, width: float, yaw: float) -> None:
        c, s = math.cos(yaw), math.sin(yaw)
        hl, hw = 0.5 * length, 0.5 * width
        local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        poly = local @ np.array([[c, s], [-s, c]]) + [cx, cy]
        self.boxes.append(poly)
        for i in range(4):
            a, b = poly[i], poly[(i + 1) % 4]
            self.add_segment(a[0], a[1], b[0], b[1], group=len(self.boxes) - 1)
        self.box_circles = np.vstack([self.box_circles, [cx, cy, math.hypot(hl, hw)]])
        self._refresh_bounding()

    def shuttle_position(self, i: int, t: float) -> tuple[float, float]:
        """Triangle-wave position of moving circle ``i`` at time ``t`` [s]."""
        if self._dirty:
            self._rebuild()
        amp, ox, oy, phase, speed, dx, dy = self._shuttles[i]
        if amp <= 0:
            return ox, oy
        u = (phase + speed * t) % (4 * amp)
        offset = u if u < amp else (2 * amp - u if u < 3 * amp else u - 4 * amp)
        return ox + offset * dx, oy + offset * dy

    def move_circle(self, i: int, x: float, y: float) -> None:
        """Puts circle ``i`` at (x, y) (moving obstacles)."""
        self.centres[i, 0] = x
        self.centres[i, 1] = y

    def move_driven(self, idx: np.ndarray, positions: np.ndarray) -> None:
        """Puts the driven circles ``idx`` (K,) at ``positions`` (K, 2) [m]."""
        self.centres[idx] = positions

    def sweep_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What the compiled sweeps read (the walk step's
        :class:`accompany_gym.humans.base.ObstacleView`, the world's push-out): centres,
        radii, segments (M, 6) and the boxes' bounding circles (G, 3)."""
        if self._dirty:
            self._rebuild()
        return self.centres, self.radii, self._seg_arr, self._box_arr

    def push_out_of_walls(self, x: float, y: float, radius: float) -> tuple[float, float]:
        """Moves a disc out of the walls and box edges it overlaps (not out of circles): how
        the person slides along a wall instead of walking through it."""
        if self._dirty:
            self._rebuild()
        if not len(self._seg_arr):
            return x, y
        x, y, _ = self.push_out(x, y, radius, circles=False)
        return x, y

    def push_out(
        self, x: float, y: float, radius: float, iterations: int = 3, circles: bool = True
    ) -> tuple[float, float, float]:
        """Moves a disc at (x, y) out of every obstacle it overlaps, along the contact normals.

        Returns the corrected position and the disc's smallest surface distance to any obstacle
        before the correction (negative: it overlapped and was moved; ``inf``: no obstacles).
        A few Gauss-Seidel sweeps settle corners between two obstacles (:func:`push_out_kernel`).
        """
        if self._dirty:
            self._rebuild()
        return push_out_kernel(
            x, y, radius, iterations, circles, self.centres, self.radii, self._seg_arr,
            self._box_arr,
        )

    @property
    def wall_segments(self) -> np.ndarray:
        """Segments that are walls (not box edges), (K, 4)."""
        mask = np.array([g < 0 for g in self.segment_groups], dtype=bool)
        return self.segments[mask] if len(self.segments) else self.segments

    def min_distance(self, x: float, y: float, radius: float) -> float:
        """The smallest surface distance [m] from a disc at (x, y) to any obstacle (inf if none).

        A box's edges are skipped when its circumcircle is already farther than the best so far
        (:func:`_min_distance_kernel`).
        """
        if self._dirty:
            self._rebuild()
        return _min_distance_kernel(
            x, y, radius, self.centres, self.radii, self._seg_arr, self._box_arr
        )


# The two sweeps over every obstacle, compiled: they run twice a physics step (the robot's
# push-out, the person's from the walls). CPython's math.hypot rounds differently from the C
# library's, hence accompany_gym.compiled.hypot; tests/test_world.py checks both kernels
# against the plain-Python loops they replaced, bit for bit.


@njit(cache=True, inline="always")
def _from_segment(x: float, y: float, segs: np.ndarray, k: int) -> tuple[float, float]:
    """(x, y) less its nearest point on segment ``k`` of ``segs`` (the rows of
    :func:`push_out_kernel`)."""
    ex, ey = segs[k, 2], segs[k, 3]
    px, py = x - segs[k, 0], y - segs[k, 1]
    t = (px * ex + py * ey) * segs[k, 4]
    t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
    return px - t * ex, py - t * ey


@njit(cache=True)
def push_out_kernel(
    x: float,
    y: float,
    radius: float,
    iterations: int,
    use_circles: bool,
    centres: np.ndarray,
    radii: np.ndarray,
    segs: np.ndarray,
    boxes: np.ndarray,
) -> tuple[float, float, float]:
    """:meth:`ObstacleSet.push_out` on the arrays: ``segs`` (M, 6) ``ax, ay, ex, ey, 1/|e|^2,
    box index or -1``, ``boxes`` (G, 3) the boxes' bounding circles."""
    first = math.inf
    n_circles = radii.shape[0] if use_circles else 0
    for sweep in range(iterations):
        changed = False
        for i in range(n_circles):
            dx = x - centres[i, 0]
            dy = y - centres[i, 1]
            dist = hypot(dx, dy)
            pen = radii[i] + radius - dist
            if sweep == 0 and -pen < first:
                first = -pen
            if pen > 0.0:
                if dist < 1e-12:
                    dx, dy, dist = 1.0, 0.0, 1.0
                x += dx / dist * pen
                y += dy / dist * pen
                changed = True
        for k in range(segs.shape[0]):
            group = int(segs[k, 5])
            if group >= 0:
                gap = hypot(boxes[group, 0] - x, boxes[group, 1] - y) - boxes[group, 2] - radius
                # A box whose bounding circle is clear of the disc cannot push it; in the
                # first sweep it also cannot be nearer than the nearest obstacle so far.
                limit = first if sweep == 0 and use_circles else 0.0
                if gap >= limit or (sweep > 0 and gap >= 0.0):
                    continue
            dx, dy = _from_segment(x, y, segs, k)
            dist = hypot(dx, dy)
            pen = radius - dist
            if sweep == 0 and -pen < first:
                first = -pen
            if pen > 0.0:
                if dist < 1e-12:
                    ex, ey = segs[k, 2], segs[k, 3]
                    dx, dy, dist = -ey, ex, max(hypot(ex, ey), 1e-12)
                x += dx / dist * pen
                y += dy / dist * pen
                changed = True
        if not changed:
            break
    return x, y, first


@njit(cache=True)
def _min_distance_kernel(
    x: float,
    y: float,
    radius: float,
    centres: np.ndarray,
    radii: np.ndarray,
    segs: np.ndarray,
    boxes: np.ndarray,
) -> float:
    """:meth:`ObstacleSet.min_distance` on the arrays of :func:`push_out_kernel`."""
    best = math.inf
    for i in range(radii.shape[0]):
        d = hypot(centres[i, 0] - x, centres[i, 1] - y) - radii[i]
        if d < best:
            best = d
    for k in range(segs.shape[0]):
        group = int(segs[k, 5])
        if group >= 0:
            if hypot(boxes[group, 0] - x, boxes[group, 1] - y) - boxes[group, 2] >= best:
                continue
        dx, dy = _from_segment(x, y, segs, k)
        d = hypot(dx, dy)
        if d < best:
            best = d
    return best - radius


@dataclass(frozen=True)
class NominalPath:
    """The person's scripted walk without obstacles: arrays (N,) of ``s, x, y, yaw``."""

    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray

    def at(self, s: float) -> tuple[float, float, float]:
        k = int(np.clip(np.searchsorted(self.s, s), 0, len(self.s) - 1))
        return float(self.x[k]), float(self.y[k]), float(self.yaw[k])

    def distance_to(self, x: float, y: float) -> float:
        return float(np.min(np.hypot(self.x - x, self.y - y)))


def wall_end_posts(
    segments: tuple[tuple[float, float, float, float], ...] | np.ndarray, radius_m: float
) -> list[tuple[float, float, float]]:
    """Posts ``(x, y, radius)`` at the walls' free ends: an end that touches no other wall
    (not a corner, not a T-junction) gets a disc of ``radius_m`` whose centre is set back along
    its wall by the radius, so the post ends where the wall does (the wall's end face); a
    wall shorter than its post's diameter gets one post at its middle."""
    segs = [(float(s[0]), float(s[1]), float(s[2]), float(s[3])) for s in segments]
    posts: list[tuple[float, float, float]] = []
    for i, (ax, ay, bx, by) in enumerate(segs):
        others = ObstacleSet()  # the one point-to-wall distance: ObstacleSet.min_distance
        for j, seg in enumerate(segs):
            if j != i:
                others.add_segment(*seg)
        free_a = others.min_distance(ax, ay, 0.0) > 1e-6
        free_b = others.min_distance(bx, by, 0.0) > 1e-6
        length = math.hypot(bx - ax, by - ay)
        if length <= 2.0 * radius_m:
            if free_a or free_b:
                posts.append((0.5 * (ax + bx), 0.5 * (ay + by), radius_m))
            continue
        ux, uy = (bx - ax) / length, (by - ay) / length
        if free_a:
            posts.append((ax + radius_m * ux, ay + radius_m * uy, radius_m))
        if free_b:
            posts.append((bx - radius_m * ux, by - radius_m * uy, radius_m))
    return posts


def build_obstacles(
    cfg: ObstacleConfig,
    path: NominalPath | None,
    rng: np.random.Generator,
    keep_clear: list[tuple[float, float, float]],
    person_radius_m: float,
) -> ObstacleSet:
    """Obstacles of one episode from the config, the nominal path and the obstacle stream.

    ``keep_clear`` lists discs ``(x, y, r)`` (the start positions) that no obstacle may touch.
    Random placements that fail their constraints are redrawn (at most 200 tries each).
    """
    obs = ObstacleSet()
    for x, y, r in cfg.circles_world:
        obs.add_circle(x, y, r)
    for seg in cfg.segments_world:
        obs.add_segment(*seg)
    for box in cfg.boxes_world:
        obs.add_box(*box)
    if path is not None:
        for s, lat, r in cfg.on_path:
            px, py, yaw = path.at(s)
            obs.add_circle(px - lat * math.sin(yaw), py + lat * math.cos(yaw), r)
    n_random = cfg.random_circles + cfg.random_boxes + cfg.random_moving
    if n_random == 0 or path is None or len(path.s) < 2:
        return obs
    clear = list(keep_clear)
    s_max = float(path.s[-1])
    s_min = min(4.0, 0.3 * s_max)

    def placement(radius: float, lateral_lo: float) -> tuple[float, float] | None:
        for _ in range(200):
            s = rng.uniform(s_min, s_max)
            lat = rng.uniform(*cfg.random_lateral_m)
            if abs(lat) < lateral_lo:
                continue
            px, py, yaw = path.at(s)
            x, y = px - lat * math.sin(yaw), py + lat * math.cos(yaw)
            if path.distance_to(x, y) - radius - person_radius_m < cfg.person_corridor_m:
                continue
            if any(math.hypot(x - cx, y - cy) < radius + cr + 0.3 for cx, cy, cr in clear):
                continue
            return x, y
        return None

    for _ in range(cfg.random_circles):
        r = rng.uniform(*cfg.random_radius_m)
        pos = placement(r, r + person_radius_m + cfg.person_corridor_m)
        if pos is not None:
            obs.add_circle(pos[0], pos[1], r)
            clear.append((pos[0], pos[1], r))
    for _ in range(cfg.random_boxes):
        length = rng.uniform(*cfg.random_radius_m) * 2
        width = rng.uniform(*cfg.random_radius_m) * 2
        half = 0.5 * math.hypot(length, width)
        pos = placement(half, half + person_radius_m + cfg.person_corridor_m)
        if pos is not None:
            obs.add_box(pos[0], pos[1], length, width, rng.uniform(-math.pi, math.pi))
            clear.append((pos[0], pos[1], half))
    for _ in range(cfg.random_moving):
        # A pedestrian-like disc shuttling across the person's path ahead.
        r = rng.uniform(*cfg.random_radius_m)
        s = rng.uniform(s_min, s_max)
        px, py, yaw = path.at(s)
        amp = rng.uniform(2.0, 4.0)
        obs.add_moving_circle(
            (px, py),
            (-math.sin(yaw), math.cos(yaw)),
            amp,
            cfg.moving_speed_mps,
            r,
            phase_m=rng.uniform(0, 4 * amp),
        )
    return obs
