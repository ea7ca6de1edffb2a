"""The field's navigation baselines, given the formation slot as their goal: ORCA and social
force (navground's behaviours) and the dynamic window approach (DWA, written here).

Every baseline sees what the MPC sees (the sensor observation, no privileged state) through
the same perception (:mod:`accompany_gym.perception`, :mod:`agents.tracking`):

* the person: the EMTM pose and the walk-model velocity estimate ``(v_h, w_h)``;
* obstacles: the LiDAR scan with the person's own returns removed; clusters that belong to a
  moving confirmed track (the multi-target tracker) are moving obstacles with that track's
  velocity, the rest is static structure.

**The goal is the slot**: the robot axle pose that realises ``zeta_d = (rho_d, alpha_d,
beta_d)`` (:func:`accompany_gym.interaction.robot_pose_from_zeta`) moves with the person as a
rigid formation, so ORCA and social force steer towards the slot's velocity plus a
proportional pull onto it, ``v_goal = v_slot + k (p_slot - p)`` (clamped to the speed limit):
"ORCA with a moving goal" of the accompaniment literature; DWA scores its arcs against the
slot's predicted path. Where a baseline avoids, it
avoids the person too (a neighbour with the person's velocity).

* ``NavgroundBaseline("ORCA" | "SocialForce")``: the behaviour runs in the robot's frame each
  step on a holonomic point ``e`` the robot's ``d`` ahead of the axle (0.2 m if ``d`` < 0.1 m),
  whose disc (radius ``r + d``) covers the robot: its velocity command ``(vx, vy)`` becomes
  ``v = vx, w = vy / d`` (feedback linearisation, as in NH-ORCA; both behaviours are
  holonomic models). The goal velocity is ``e``'s slot velocity plus a pull onto ``e``'s
  slot. LiDAR clusters are line obstacles (``outline``), moving tracks and the person are
  neighbours.
* ``DwaPolicy``: samples (v, w) in the dynamic window the acceleration limits allow over one
  control step, rolls each out as an arc over ``horizon_s``, discards those that come within
  the robot's radius (+ margin) of a return, a predicted moving track or the predicted person,
  or cannot brake before the nearest one, and picks the lowest cost: distance of the arc to the
  predicted slot, speed error to the slot's speed, and the inverse clearance.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from accompany_gym.config_base import ConfigBase, ConfigError, _positive
from accompany_gym.geometry import relative_pose, world_to_body
from accompany_gym.interaction import equilibrium, robot_pose_from_zeta
from accompany_gym.perception import PersonTracker
from agents.avoidance import ScanClusterer
from agents.base import ControllerSpec


@dataclass(frozen=True)
class BaselineConfig(ConfigBase):
    """What the baselines share: the pull onto the slot and which tracks move (SI units)."""

    #: Proportional pull onto the slot [1/s]: v_goal = v_slot + gain * (slot - robot).
    slot_gain_per_s: float = 1.5
    #: A track slower than this is static structure [m/s].
    min_moving_speed_mps: float = 0.3
    #: A return within this of a moving track's disc belongs to the track [m].
    track_match_m: float = 0.35
    #: Clearance kept beyond the robot's radius [m].
    safety_margin_m: float = 0.05
    #: How far ahead ORCA / social force look for collisions [s].
    time_horizon_s: float = 2.0
    #: Static returns become polylines of at most this length each [m] (see ``outline``).
    outline_chunk_m: float = 1.0

    def __post_init__(self) -> None:
        _positive(
            self, "slot_gain_per_s", "min_moving_speed_mps", "track_match_m", "time_horizon_s",
            "outline_chunk_m",
        )
        if self.safety_margin_m < 0:
            raise ConfigError(
                f"BaselineConfig.safety_margin_m must be >= 0 m, got {self.safety_margin_m}"
            )


@dataclass
class Perceived:
    """One step's view in the robot's frame (axle at the origin, x forward)."""

    person: tuple[float, float, float]  # pose (x, y, yaw)
    person_velocity: tuple[float, float]  # (v_h, w_h)
    slot: tuple[float, float, float]  # the axle pose of the formation slot
    slot_velocity: tuple[float, float]  # (vx, vy) of the slot's axle [m/s]
    static_points: np.ndarray  # (N, 2) returns of static structure
    static_clusters: list[np.ndarray]  # the same returns, per cluster, (K, 2) each
    moving: list[tuple[float, float, float, float, float]]  # (x, y, vx, vy, radius)
    twist: tuple[float, float]  # the robot's odometry (v, w)


class SlotBaseline:
    """Perception and the slot goal shared by the baselines (the protocol's ``predict``)."""

    def __init__(
        self,
        spec: ControllerSpec,
        tracker: PersonTracker | None = None,
        config: BaselineConfig | None = None,
    ) -> None:
        from agents.tracking import MultiTargetTracker, TrackerConfig

        self.spec = spec
        self.cfg = config or BaselineConfig()
        self.rho_d, self.alpha_d, self.d = spec.rho_d_m, spec.alpha_d_rad, spec.control_point_offset_m
        self.dt = spec.ctrl_dt_s
        self.v_max, self.w_max = float(spec.max_speed_mps), float(spec.max_turn_rate_radps)
        self.a_max = float(spec.max_accel_mps2)
        self.alpha_max = float(spec.max_angular_accel_radps2)
        self.r_robot, self.r_person = spec.robot_radius_m, spec.person_radius_m
        self.tracker = tracker or spec.person_tracker()
        angles = spec.require_lidar("a baseline")
        self.obstacle_tracker = MultiTargetTracker(
            angles, spec.lidar_max_range_m, TrackerConfig(pair_legs=spec.legs), spec.lidar_mount_pose
        )
        self._clusterer = ScanClusterer(
            angles, spec.lidar_max_range_m, spec.person_radius_m + 0.3, 0.3, spec.lidar_mount_pose
        )
        self.reset()

    @classmethod
    def for_env(cls, env: Any, **kwargs: Any) -> Any:
        return cls(ControllerSpec.from_env(env), **kwargs)

    def reset(self, seed: int | None = None) -> None:
        self.tracker.reset()
        self.obstacle_tracker.reset()
        self._steps = 0
        self._u_prev = (0.0, 0.0)

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        if episode_start is not None and bool(np.any(episode_start)):
            self.reset()
        scene = self.perceive(observation)
        if scene is None:  # no person estimate: brake at the acceleration limit
            v, w = self.brake(self._u_prev)
        else:
            v, w = self.command(scene)
        v = min(max(v, -self.v_max), self.v_max)
        w = min(max(w, -self.w_max), self.w_max)
        if not (math.isfinite(v) and math.isfinite(w)):
            v = w = 0.0
        self._u_prev = (v, w)
        action = (v / self.v_max, w / self.w_max)
        return np.clip(np.array(action, dtype=np.float32), -1.0, 1.0), state

    def brake(self, twist: tuple[float, float]) -> tuple[float, float]:
        """One control step of braking from ``twist`` at the acceleration limits."""
        v0, w0 = twist
        dv, dw = self.a_max * self.dt, self.alpha_max * self.dt
        return math.copysign(max(abs(v0) - dv, 0.0), v0), math.copysign(max(abs(w0) - dw, 0.0), w0)

    def command(self, scene: Perceived) -> tuple[float, float]:  # pragma: no cover - abstract
        raise NotImplementedError

    # ------------------------------------------------------------------ perception

    def perceive(self, obs: dict[str, np.ndarray]) -> Perceived | None:
        """The person, the slot and the obstacles in the robot's frame (None: no person)."""
        self._steps += 1
        est = self.tracker.update(obs)
        twist = (float(self.tracker.twist[0]), float(self.tracker.twist[1]))
        if not est.valid:
            return None
        person = relative_pose(est.person_pose_odom, est.robot_pose_odom)
        v_h, w_h = est.person_velocity if est.velocity_valid else (0.0, 0.0)
        beta_d = equilibrium(self.rho_d, self.alpha_d, v_h, w_h, self.d).beta_d
        slot = robot_pose_from_zeta(person, (self.rho_d, self.alpha_d, beta_d), self.d)
        ch, sh = math.cos(person[2]), math.sin(person[2])
        rx, ry = slot[0] - person[0], slot[1] - person[1]
        slot_v = (v_h * ch - w_h * ry, v_h * sh + w_h * rx)

        ranges = obs["lidar_ranges"]
        clusters = self._clusterer.segments(ranges, (person[0], person[1]))
        pose = est.robot_pose_odom
        tracks = self.obstacle_tracker.update(self._steps * self.dt, ranges, pose, person[:2])
        moving = []
        for tr in tracks:
            vx_w, vy_w = tr.velocity
            if math.hypot(vx_w, vy_w) < self.cfg.min_moving_speed_mps:
                continue
            t_ahead = self._steps * self.dt - tr.t_s
            px, py = world_to_body(tr.x[0] + vx_w * t_ahead, tr.x[1] + vy_w * t_ahead, *pose)
            vx, vy = world_to_body(vx_w, vy_w, 0.0, 0.0, pose[2])
            moving.append((px, py, vx, vy, tr.radius_m))
        static: list[np.ndarray] = []
        for cx, cy in clusters:
            pts = np.column_stack([cx, cy])
            if moving:
                near = np.zeros(len(pts), dtype=bool)
                for mx, my, _, _, mr in moving:
                    near |= np.hypot(pts[:, 0] - mx, pts[:, 1] - my) < mr + self.cfg.track_match_m
                pts = pts[~near]
            if len(pts):
                static.append(pts)
        points = np.concatenate(static) if static else np.zeros((0, 2))
        return Perceived(
            person, (v_h, w_h), slot, slot_v, points, static, moving, twist
        )


def outline(points: np.ndarray, chunk_m: float) -> list[np.ndarray]:
    """A cluster's returns (K, 2), in scan order, as few polylines: chunks of at most
    ``chunk_m`` along the cluster, each the polyline first -> nearest to the robot -> last
    return (the front the robot faces; a chord alone would cut through a disc's bulge). One
    obstacle then counts once, not once per beam (social force adds the forces up)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return []
    step = np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))
    along = np.concatenate([[0.0], np.cumsum(step)])
    chunk = np.floor(along / chunk_m).astype(np.int64)
    out = []
    for k in np.unique(chunk):
        idx = np.flatnonzero(chunk == k)
        part = pts[idx[0] : idx[-1] + 1]
        near = int(np.argmin(np.hypot(part[:, 0], part[:, 1])))
        keep = sorted({0, near, len(part) - 1})
        out.append(part[keep])
    return out


class NavgroundBaseline(SlotBaseline):
    """ORCA or social force (navground) towards the moving slot; see the module docstring."""

    def __init__(self, *args: Any, behavior: str = "ORCA", **kwargs: Any) -> None:
        if behavior not in ("ORCA", "SocialForce"):
            raise ValueError(f"behavior must be 'ORCA' or 'SocialForce', got {behavior!r}")
        self.behavior_name = behavior
        super().__init__(*args, **kwargs)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        try:
            from navground import core
        except ImportError as exc:  # pragma: no cover - navground is a core dependency
            raise ImportError("the ORCA and social-force baselines need navground") from exc
        self._core = core
        b = getattr(core.behaviors, f"{self.behavior_name}Behavior")()
        # A holonomic point e = (de, 0) ahead of the axle (feedback linearisation, as NH-ORCA
        # does): its disc, radius r + de, covers the robot's.
        self._de = self.d if self.d >= 0.1 else 0.2
        b.kinematics = core.kinematics.OmnidirectionalKinematics(self.v_max, self.w_max)
        b.radius = self.r_robot + self._de
        b.optimal_speed = self.v_max
        b.max_speed = self.v_max
        b.horizon = self.cfg.time_horizon_s * self.v_max
        b.safety_margin = self.cfg.safety_margin_m
        if self.behavior_name == "ORCA":
            b.time_horizon = self.cfg.time_horizon_s
            b.static_time_horizon = 0.5 * self.cfg.time_horizon_s
        self._behavior = b

    def command(self, scene: Perceived) -> tuple[float, float]:
        core = self._core
        b = self._behavior
        de = self._de
        # The behaviour steers the point e ahead of the axle, holonomically: its velocity
        # (vx, vy) in the body frame is (v, w de), so v = vx, w = vy / de.
        b.pose = core.Pose2((de, 0.0), 0.0)
        v0, w0 = scene.twist
        b.twist = core.Twist2((v0, w0 * de), 0.0)
        state = b.environment_state
        px, py, pyaw = scene.person
        v_h, w_h = scene.person_velocity
        neighbours = [
            core.Neighbor((px, py), self.r_person, (v_h * math.cos(pyaw), v_h * math.sin(pyaw)), 0)
        ]
        for i, (mx, my, vx, vy, r) in enumerate(scene.moving):
            neighbours.append(core.Neighbor((mx, my), r, (vx, vy), i + 1))
        state.neighbors = neighbours
        lines, discs = [], []
        for pts in scene.static_clusters:
            for poly in outline(pts, self.cfg.outline_chunk_m):
                if len(poly) == 1:
                    discs.append(core.Disc(tuple(poly[0]), 0.02))
                for a, c in itertools.pairwise(poly):
                    lines.append(core.LineSegment(tuple(a), tuple(c)))
        state.line_obstacles = lines
        state.static_obstacles = discs
        # e's place in the slot, and its velocity as the formation turns with the person.
        sx, sy, syaw = scene.slot
        ex, ey = sx + de * math.cos(syaw), sy + de * math.sin(syaw)
        gx = v_h * math.cos(pyaw) - w_h * (ey - py)
        gy = v_h * math.sin(pyaw) + w_h * (ex - px)
        k = self.cfg.slot_gain_per_s
        gx, gy = gx + k * (ex - de), gy + k * ey
        speed = math.hypot(gx, gy)
        if speed > self.v_max:
            gx, gy, speed = gx * self.v_max / speed, gy * self.v_max / speed, self.v_max
        if speed < 1e-6:
            b.target = core.Target(speed=0.0, direction=(1.0, 0.0))
        else:
            b.target = core.Target(speed=speed, direction=(gx / speed, gy / speed))
        cmd = b.compute_cmd(self.dt, core.Frame.absolute, True)
        return float(cmd.velocity[0]), float(cmd.velocity[1]) / de


@dataclass(frozen=True)
class DwaConfig(ConfigBase):
    """The dynamic window approach's samples and weights."""

    num_v: int = 9
    num_w: int = 15
    horizon_s: float = 1.5
    rollout_dt_s: float = 0.1
    #: The window spans this many control steps of acceleration each way.
    window_steps: int = 3
    weight_slot: float = 1.0
    weight_speed: float = 0.3
    weight_clearance: float = 0.05
    #: Clearance beyond which an obstacle costs nothing [m].
    clearance_cap_m: float = 1.0

    def __post_init__(self) -> None:
        _positive(self, "horizon_s", "rollout_dt_s", "clearance_cap_m")
        for name, least in (("num_v", 2), ("num_w", 2), ("window_steps", 1)):
            if getattr(self, name) < least:
                raise ConfigError(f"DwaConfig.{name} must be >= {least}, got {getattr(self, name)}")


def arc_rollout(v: np.ndarray, w: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (S, T) of unicycles starting at the origin heading +x with constant (v, w),
    at ``times`` (closed form; w -> 0 is the straight line)."""
    v = np.asarray(v, dtype=np.float64)[:, None]
    w = np.asarray(w, dtype=np.float64)[:, None]
    t = np.asarray(times, dtype=np.float64)[None, :]
    th = w * t
    small = np.abs(w) < 1e-6
    w_safe = np.where(small, 1.0, w)
    x = np.where(small, v * t, v * np.sin(th) / w_safe)
    y = np.where(small, 0.5 * v * w * t * t, v * (1.0 - np.cos(th)) / w_safe)
    return x, y


class DwaPolicy(SlotBaseline):
    """The dynamic window approach towards the moving slot (see the module docstring)."""

    def __init__(self, *args: Any, dwa: DwaConfig | None = None, **kwargs: Any) -> None:
        self.dwa = dwa or DwaConfig()
        super().__init__(*args, **kwargs)
        c = self.dwa
        n = int(round(c.horizon_s / c.rollout_dt_s))
        self.times = c.rollout_dt_s * np.arange(1, n + 1)

    def candidates(self, twist: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        """The (v, w) grid of the dynamic window around the current twist, flattened."""
        c = self.dwa
        reach_v = self.a_max * self.dt * c.window_steps
        reach_w = self.alpha_max * self.dt * c.window_steps
        v0, w0 = twist
        vs = np.linspace(max(v0 - reach_v, 0.0), min(max(v0 + reach_v, 0.0), self.v_max), c.num_v)
        ws = np.linspace(max(w0 - reach_w, -self.w_max), min(w0 + reach_w, self.w_max), c.num_w)
        vv, ww = np.meshgrid(vs, ws, indexing="ij")
        return vv.ravel(), ww.ravel()

    def costs(self, scene: Perceived, v: np.ndarray, w: np.ndarray) -> np.ndarray:
        """The cost of each candidate (inf: inadmissible)."""
        c = self.dwa
        t = self.times
        x, y = arc_rollout(v, w, t)  # (S, T)
        # The predicted slot: the person walks on at (v_h, w_h), the slot rides along.
        px, py, pyaw = scene.person
        v_h, w_h = scene.person_velocity
        yaw_t = pyaw + w_h * t
        if abs(w_h) < 1e-6:
            hx = px + v_h * math.cos(pyaw) * t
            hy = py + v_h * math.sin(pyaw) * t
        else:
            hx = px + v_h / w_h * (np.sin(yaw_t) - math.sin(pyaw))
            hy = py - v_h / w_h * (np.cos(yaw_t) - math.cos(pyaw))
        ox, oy = scene.slot[0] - px, scene.slot[1] - py  # the slot relative to the person
        cy0, sy0 = math.cos(pyaw), math.sin(pyaw)
        lx, ly = cy0 * ox + sy0 * oy, -sy0 * ox + cy0 * oy  # ... in the person's frame
        sx = hx + np.cos(yaw_t) * lx - np.sin(yaw_t) * ly
        sy = hy + np.sin(yaw_t) * lx + np.cos(yaw_t) * ly
        slot_cost = np.mean(np.hypot(x - sx, y - sy), axis=1)
        slot_speed = math.hypot(*scene.slot_velocity)
        speed_cost = np.abs(v - slot_speed)
        # Clearance over the rollout (to the surface of the robot's disc).
        clear = np.full(len(v), np.inf)
        pts = scene.static_points
        if len(pts):
            dx = x[:, :, None] - pts[None, None, :, 0]
            dy = y[:, :, None] - pts[None, None, :, 1]
            clear = np.minimum(clear, np.sqrt(np.min(dx * dx + dy * dy, axis=(1, 2))) - self.r_robot)
        movers = [(hx, hy, self.r_person)] + [
            (mx + mvx * t, my + mvy * t, mr) for mx, my, mvx, mvy, mr in scene.moving
        ]
        for ax, ay, ar in movers:
            d = np.min(np.hypot(x - ax[None, :], y - ay[None, :]), axis=1) - self.r_robot - ar
            clear = np.minimum(clear, d)
        margin = self.cfg.safety_margin_m
        # Admissible: never closer than the margin, and able to brake within the clearance.
        ok = (clear > margin) & (v <= np.sqrt(2.0 * self.a_max * np.maximum(clear - margin, 0.0)))
        clear_cost = 1.0 / np.maximum(np.minimum(clear, c.clearance_cap_m), 1e-3)
        clear_cost -= 1.0 / c.clearance_cap_m
        cost = c.weight_slot * slot_cost + c.weight_speed * speed_cost + c.weight_clearance * clear_cost
        return np.where(ok, cost, np.inf)

    def command(self, scene: Perceived) -> tuple[float, float]:
        v, w = self.candidates(scene.twist)
        cost = self.costs(scene, v, w)
        k = int(np.argmin(cost))
        if not math.isfinite(float(cost[k])):  # nothing admissible: brake
            return self.brake(scene.twist)
        return float(v[k]), float(w[k])
