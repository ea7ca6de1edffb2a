"""Behavioural-dynamics obstacle avoidance (paper eqs. 11-13, with the fixes of docs/model.md).

Obstacles come from the LiDAR scan: returns are clustered along the scan (a gap of more than
``cluster_gap_m`` between neighbouring returns splits clusters), the person's own returns are
removed using the EMTM estimate, and each cluster is represented by its nearest point: the
bearing ``psi`` in the robot frame (CCW positive) and the surface distance
``d_ob = range - robot radius``.

For each obstacle ahead within ``safe_distance_m`` (eq. 11, with this psi the printed sign
turns the robot *away*)::

    theta_ddot = -k0 psi_eff exp(-c1 |psi_eff|) exp(-c2 d_ob)

and the contributions add up (eq. 12's superposition). Fixes (docs/model.md section 6):

* **head-on tie-break**: ``psi_eff = psi - s psi_b`` with ``s = sin(alpha_d)``, so a dead-ahead
  obstacle is passed on the side away from the person;
* **person/obstacle gap check**: when eq. 11 would turn the robot towards the person (the
  obstacle lies on the far side) and so pass between obstacle and person, and that gap is below
  ``2 R_robot + squeeze_margin_m``, the obstacle is mirrored, ``psi_eff = -s (|psi| + psi_b)``,
  and passed on the far side instead;
* **damping** (Fajen-Warren): ``w_ob(k+1) = w_ob(k) + tau (-b w_ob(k) + sum theta_ddot)``,
  clamped to ``max_turn_rate_radps``; the paper's plain integral keeps turning after the pass;
* the controller adds ``w_ob`` *after* the MPC and keeps it out of ``u~`` (anti-windup).

Two additions of ours beyond the path-relative bearing below: the gap check measures the
*lateral* room between obstacle and person (across the direction of travel), and a **person
guard** fades out any avoidance turn towards the person once they are closer than
``person_guard_m`` (surface to surface): with the plain law the repeller drove the robot into
the person in 3 of 5 seeds of ``SideBySide-v0``.

One addition of ours: **bearing relative to the path, not the heading.** Accompanying a person
on a curve, the robot's path bends with curvature ``kappa = w_d / v_d``; an obstacle straight
on that path shows up at ``psi = kappa r / 2`` (the chord angle), on the inside of the turn, and
eq. 11 with the plain heading bearing steers the robot across the person (we saw it collide
with the person on every seed of the figure-8 with obstacles). The law uses
``psi_path = psi - kappa r / 2`` instead; on a straight walk the two are the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from accompany_gym.compiled import hypot
from accompany_gym.config_base import ConfigBase
from accompany_gym.observation import EmtmPose, EmtmStatus, OdomTwist, ScanPoints
from accompany_gym.sensors.lidar import beam_angles


@dataclass(frozen=True)
class AvoidanceConfig(ConfigBase):
    """Parameters (the recommended window; it is narrow)."""

    k0: float = 300.0
    c1: float = 3.0
    c2: float = 0.4
    safe_distance_m: float = 2.0
    damping_per_s: float = 3.0
    max_turn_rate_radps: float = 2.0
    tie_break_rad: float = 0.1
    squeeze_margin_m: float = 0.4
    cluster_gap_m: float = 0.3
    person_exclusion_m: float = 0.3
    #: Avoidance turns towards the person fade out between these surface distances [m].
    person_guard_m: float = 0.6
    person_stop_m: float = 0.2


@dataclass(frozen=True)
class ScanObstacle:
    """A cluster of returns: nearest point (x, y) in the robot frame, bearing psi, range."""

    x: float
    y: float
    psi: float
    range_m: float
    n_returns: int


class ScanClusterer:
    """Clusters LiDAR scans (observation ranges, max range = no return) into obstacles.

    The beam directions are computed once. :meth:`cluster` always clusters; calling the object
    reuses the previous result when neither the scan nor the set of returns left after
    excluding the person changed (the LiDAR runs slower than control, and a walking person
    moves across a beam only now and then), which gives the same clusters.

    Args:
        angles: beam angles in the robot frame [rad], (B,).
        max_range_m: the observation's "no return" value.
        person_clearance_m: returns within this of the person's position are the person's.
        cluster_gap_m: neighbouring returns farther apart than this start a new cluster.
    """

    def __init__(
        self,
        angles: np.ndarray,
        max_range_m: float,
        person_clearance_m: float,
        cluster_gap_m: float,
        mount_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.scan = ScanPoints(angles, max_range_m, mount_pose)
        self.angles = self.scan.angles
        self.clearance = person_clearance_m
        self.gap = cluster_gap_m
        a = self.angles
        self.full_circle = len(a) > 1 and abs((a[-1] - a[0]) + (a[1] - a[0]) - 2 * math.pi) < 1e-6
        self._scan_key: bytes | None = None
        self._mask_key: bytes | None = None
        self._last: list[ScanObstacle] = []
        #: The last clusters' returns: (x, y, valid beam indices, index groups), for
        #: :meth:`representatives` (references, nothing copied per call).
        self._last_groups: tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]] | None = None

    def __call__(
        self, ranges: np.ndarray, person_xy: tuple[float, float] | None
    ) -> list[ScanObstacle]:
        raw = np.asarray(ranges)
        scan_key = raw.tobytes()
        if scan_key != self._scan_key:  # a new scan: its points once
            self._scan_key = scan_key
            self._mask_key = None  # the clusters belong to the previous scan
            self._r = raw.astype(np.float64)
            self._x, self._y, self._valid = self._points(self._r, None)
        valid = self._valid
        if person_xy is not None:
            valid = _outside(
                valid, self._x, self._y, float(person_xy[0]), float(person_xy[1]), self.clearance
            )
        mask_key = valid.tobytes()
        if mask_key != self._mask_key:
            self._last, self._last_groups = self._cluster_groups(self._r, self._x, self._y, valid)
            self._mask_key = mask_key
        return self._last

    def cluster(
        self, ranges: np.ndarray, person_xy: tuple[float, float] | None
    ) -> list[ScanObstacle]:
        r = np.asarray(ranges, dtype=np.float64)
        return self._cluster(r, *self._points(r, person_xy))

    def _points(
        self, r: np.ndarray, person_xy: tuple[float, float] | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.scan.points(r, None, person_xy, self.clearance)

    def segments(
        self, ranges: np.ndarray, person_xy: tuple[float, float] | None
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """The clusters of one scan as their points: a list of (x, y) arrays in the robot
        frame, in scan order (the person's returns excluded)."""
        r = np.asarray(ranges, dtype=np.float64)
        x, y, valid = self._points(r, person_xy)
        idx, groups = self._groups(r, x, y, valid)
        return [(x[idx[g]], y[idx[g]]) for g in groups]

    def _groups(
        self, r: np.ndarray, x: np.ndarray, y: np.ndarray, valid: np.ndarray
    ) -> tuple[np.ndarray, list[np.ndarray]]:
        """Indices of the valid beams and the clusters as positions into them (int arrays, in
        scan order): a gap of more than ``cluster_gap_m`` between neighbouring returns, or a
        missing beam, splits; on a full-circle scan the last and first clusters are one when
        they meet across the seam (:func:`_groups_kernel`)."""
        idx, order, bounds = _groups_kernel(x, y, valid, self.gap, self.full_circle)
        b = bounds.tolist()
        return idx, [order[b[i] : b[i + 1]] for i in range(len(b) - 1)]

    def representatives(self, spacing_m: float) -> list[tuple[float, float]]:
        """Points standing for the clusters of the last call (robot frame): each cluster's
        nearest return and, along the cluster in scan order, every return at least
        ``spacing_m`` from the last one kept, and its last return (none nearer another than
        half the spacing, none farther than 1.5 spacings plus a beam's step from the next): a
        box or a wall is its outline, not one point. Call after :meth:`__call__` on the same
        scan."""
        out: list[tuple[float, float]] = []
        if self._last_groups is None:
            return out
        x, y, idx, groups = self._last_groups
        for o, g in zip(self._last, groups):
            gx, gy = x[idx[g]], y[idx[g]]
            out.append((o.x, o.y))
            kx, ky = float(gx[0]), float(gy[0])
            keep = [(kx, ky)]
            for px, py in zip(gx[1:].tolist(), gy[1:].tolist()):
                if math.hypot(px - kx, py - ky) >= spacing_m:
                    kx, ky = px, py
                    keep.append((kx, ky))
            last = (float(gx[-1]), float(gy[-1]))
            if len(keep) > 1 and math.hypot(keep[-1][0] - last[0], keep[-1][1] - last[1]) < (
                0.5 * spacing_m
            ):
                keep[-1] = last  # the end stands for a sample just short of it
            elif keep[-1] != last:
                keep.append(last)
            out.extend(q for q in keep if math.hypot(q[0] - o.x, q[1] - o.y) >= 0.5 * spacing_m)
        return out

    def _cluster(
        self, r: np.ndarray, x: np.ndarray, y: np.ndarray, valid: np.ndarray
    ) -> list[ScanObstacle]:
        return self._cluster_groups(r, x, y, valid)[0]

    def _cluster_groups(
        self, r: np.ndarray, x: np.ndarray, y: np.ndarray, valid: np.ndarray
    ) -> tuple[list[ScanObstacle], tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]]:
        """The clusters, and what locates each one's returns: (x, y, idx, groups)."""
        idx, groups = self._groups(r, x, y, valid)
        out = []
        for g in groups:
            k = g[int(np.argmin(r[idx[g]]))]
            i = idx[k]
            out.append(
                ScanObstacle(float(x[i]), float(y[i]), float(self.angles[i]), float(r[i]), len(g))
            )
        return out, (x, y, idx, groups)


@njit(cache=True)
def _outside(
    valid: np.ndarray, x: np.ndarray, y: np.ndarray, px: float, py: float, clearance: float
) -> np.ndarray:
    """``valid & (np.hypot(x - px, y - py) > clearance)`` in one pass (a new array)."""
    out = np.empty(valid.shape[0], dtype=np.bool_)
    for i in range(valid.shape[0]):
        out[i] = valid[i] and math.hypot(x[i] - px, y[i] - py) > clearance
    return out


@njit(cache=True)
def _groups_kernel(
    x: np.ndarray,
    y: np.ndarray,
    valid: np.ndarray,
    gap: float,
    full_circle: bool,
    bridge: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The valid beams ``idx`` and their clusters, as positions into ``idx``: cluster ``i`` is
    ``order[bounds[i]:bounds[i + 1]]``. Neighbouring returns split where their distance
    exceeds ``gap`` (the C library's ``hypot``, as ``np.hypot``) or more than ``bridge``
    beams between them are missing (0: any; a dropped beam in the middle of an object
    otherwise cuts it in two); on a full circle the last cluster joins the first (its returns
    first) when their ends lie within ``gap`` across the seam (CPython's ``math.hypot``) with
    at most ``bridge`` beams missing there, as the numpy code before did with ``bridge=0``
    (tests/test_controllers.py checks the clusters against it)."""
    idx = np.flatnonzero(valid)
    n = len(idx)
    order = np.arange(n)
    if n == 0:
        return idx, order, np.zeros(1, dtype=np.int64)
    px = x[idx]
    py = y[idx]
    starts = [0]
    for k in range(n - 1):
        if math.hypot(px[k + 1] - px[k], py[k + 1] - py[k]) > gap or idx[k + 1] - idx[k] > 1 + bridge:
            starts.append(k + 1)
    g = len(starts)
    bounds = np.empty(g + 1, dtype=np.int64)
    for i in range(g):
        bounds[i] = starts[i]
    bounds[g] = n
    if (
        full_circle
        and g > 1
        and idx[0] + (len(valid) - 1 - idx[-1]) <= bridge
        and hypot(px[0] - px[-1], py[0] - py[-1]) <= gap
    ):
        last = starts[g - 1]
        shift = n - last
        order = np.concatenate((np.arange(last, n), np.arange(0, last)))
        bounds = np.empty(g, dtype=np.int64)
        bounds[0] = 0
        for i in range(1, g):
            bounds[i] = starts[i] + shift
    return idx, order, bounds


def scan_obstacles(
    ranges: np.ndarray,
    angles: np.ndarray,
    max_range_m: float,
    person_xy: tuple[float, float] | None,
    person_clearance_m: float,
    cluster_gap_m: float,
) -> list[ScanObstacle]:
    """Clusters one scan (see :class:`ScanClusterer`)."""
    return ScanClusterer(angles, max_range_m, person_clearance_m, cluster_gap_m).cluster(
        ranges, person_xy
    )


class BehaviouralAvoidance:
    """Damped behavioural-dynamics turn rate from the LiDAR scan (see module docs)."""

    def __init__(
        self,
        angles: np.ndarray,
        max_range_m: float,
        robot_radius_m: float,
        person_radius_m: float,
        alpha_d_rad: float,
        config: AvoidanceConfig | None = None,
        mount_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.cfg = config or AvoidanceConfig()
        self.r_robot = robot_radius_m
        self.r_person = person_radius_m
        self.s = math.sin(alpha_d_rad)
        self._clusterer = ScanClusterer(
            angles,
            max_range_m,
            person_radius_m + self.cfg.person_exclusion_m,
            self.cfg.cluster_gap_m,
            mount_pose,
        )
        self.reset()

    @classmethod
    def for_env(cls, env: Any, **kwargs: Any) -> BehaviouralAvoidance:
        cfg = env.unwrapped.cfg
        return cls(
            beam_angles(cfg.lidar),
            cfg.lidar.max_range_m,
            cfg.robot.radius_m,
            cfg.person.radius_m,
            cfg.formation.alpha_d_rad,
            **{"mount_pose": cfg.lidar.mount_pose_robot, **kwargs},
        )

    def reset(self) -> None:
        self.w_ob = 0.0
        self.last_obstacles: list[ScanObstacle] = []
        self._scan: bytes | None = None

    def accelerations(
        self,
        obstacles: list[ScanObstacle],
        person_xy: tuple[float, float] | None,
        curvature_per_m: float = 0.0,
    ) -> list[float]:
        """theta_ddot of each obstacle (0 beyond the safe distance or behind)."""
        c = self.cfg
        out = []
        for ob in obstacles:
            d_ob = ob.range_m - self.r_robot
            psi = math.remainder(ob.psi - 0.5 * curvature_per_m * ob.range_m, 2 * math.pi)
            if d_ob > c.safe_distance_m or abs(psi) >= 0.5 * math.pi:
                out.append(0.0)
                continue
            psi_eff = psi - self.s * c.tie_break_rad
            # Eq. 11 turns away from the obstacle; when that is *towards* the person (the
            # obstacle on the far side, s psi_eff > 0) the robot would pass between obstacle and
            # person: allowed only with room for it, otherwise mirrored to the far side.
            squeezes = self.s * psi_eff > 0.0
            if squeezes and person_xy is not None:
                # Lateral room between obstacle and person, across the direction of travel.
                gap = abs(ob.y - person_xy[1]) - self.r_person
                if gap < 2 * self.r_robot + c.squeeze_margin_m:
                    psi_eff = -self.s * (abs(psi) + c.tie_break_rad)
            out.append(-c.k0 * psi_eff * math.exp(-c.c1 * abs(psi_eff)) * math.exp(-c.c2 * d_ob))
        return out

    def turn_rate(self, obs: dict[str, np.ndarray], dt: float, controller: Any = None) -> float:
        """Advances the damped avoidance turn rate by one step and returns ``w_ob``."""
        c = self.cfg
        person_xy = None
        status = EmtmStatus.decode(obs["emtm_status"])
        if status.newest_valid or status.age_s < 1.0:
            person_xy = EmtmPose.decode(obs["emtm_pose"])[:2]
        ranges = obs["lidar_ranges"]
        scan = np.asarray(ranges).tobytes()
        if scan != self._scan:
            # A new scan (the LiDAR runs slower than control): cluster it once, with the person
            # where the tracker puts them now; between scans the clusters are reused.
            self._scan = scan
            self.last_obstacles = self._clusterer.cluster(ranges, person_xy)
        obstacles = self.last_obstacles
        # Curvature of the robot's path: the controller's feed-forward if it has one.
        u_ref = getattr(controller, "u_d_prev", None)
        if u_ref is None:
            u_ref = tuple(OdomTwist.decode(obs["odom_twist"]))
        kappa = u_ref[1] / u_ref[0] if abs(u_ref[0]) > 0.1 else 0.0
        acc = sum(self.accelerations(obstacles, person_xy, kappa))
        self.w_ob += dt * (-c.damping_per_s * self.w_ob + acc)
        self.w_ob = min(max(self.w_ob, -c.max_turn_rate_radps), c.max_turn_rate_radps)
        return self.w_ob * self.person_guard(person_xy)

    def person_guard(self, person_xy: tuple[float, float] | None) -> float:
        """Factor in [0, 1] on a turn *towards* the person when close: 1 beyond
        ``person_guard_m`` (surface distance), 0 at ``person_stop_m``. The repeller must never
        be what drives the robot into the person (we saw it in SideBySide-v0)."""
        c = self.cfg
        if person_xy is None or self.w_ob == 0.0:
            return 1.0
        towards = math.copysign(1.0, self.w_ob) == math.copysign(
            1.0, math.atan2(person_xy[1], person_xy[0])
        )
        if not towards:
            return 1.0
        d = math.hypot(*person_xy) - self.r_person - self.r_robot
        return min(1.0, max(0.0, (d - c.person_stop_m) / (c.person_guard_m - c.person_stop_m)))
