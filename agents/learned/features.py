"""Features for learned policies: the same perception the MPC uses, then a flat vector.

A single observation does not tell the person's velocity (the EMTM gives a pose), so learned
policies do not read the raw observation: :class:`Featurizer` runs the shared
:class:`~accompany_gym.perception.PersonTracker` on the observation stream and returns, per step
(float32, in this order):

============  ===  ============================================================================
name          n    meaning
============  ===  ============================================================================
e_zeta        3    zeta - zeta_d (the exact equilibrium for the estimated person velocity)
u_d           2    the equilibrium velocity (v_d, w_d) over the robot's limits
odom          2    measured twist over the robot's limits
prev_action   2    the previous action (normalised), 0 after a reset
valid         2    person estimate valid, velocity estimate valid (0/1)
quality       1    EMTM quality of the newest sample
lidar         S    minimum range in each of S equal sectors over the max range (1: free)
============  ===  ============================================================================

Version 2 adds what the scene expert's decisions depend on, each block optional:

* ``formation`` (a :class:`agents.formation.FormationConfig`; 12 values): the featurizer runs
  the expert's own :class:`agents.formation.AdaptiveFormation` on the same perception, so on
  the same observations it takes the expert's decisions: the mode one-hot (side, single file,
  pivot, standstill), hold (0/1), zeta - zeta_d against the side the expert regulates to now
  (3; the person taken as standing outside side mode, as the expert does), cos/sin of the
  side decided (2), and in single file the pursuit point along the person's footsteps in the
  robot frame over 2 m (2). Zeros before the person's velocity is known.
* ``tracks`` = K (5 K values): the K nearest confirmed LiDAR tracks
  (:class:`agents.tracking.MultiTargetTracker`), each (x, y) in the robot frame over 5 m,
  (v_x, v_y) over the robot's speed limit (their motion over ground, in robot axes) and 1;
  zeros where there are fewer.

Version 3 adds, after them, what the expert does when the person's estimate is lost
(``coasting``, with a formation; 2 values): it walks on beside where the person is predicted
to be (:class:`agents.formation.LostPersonPredictor`), and so do these features: while the
prediction lasts, e_zeta and u_d (and the formation block) are computed against the
predicted person, and the block holds 1 and the time lost over ``reacquire_s``; zeros when
the estimate is valid or the prediction has run out. (``valid`` keeps telling the estimate.)

The spec (:class:`FeatureSpec`) is stored in every policy bundle and checked on load; a
version-1 or version-2 bundle loads as before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from accompany_gym.config_base import ConfigBase, ConfigError
from accompany_gym.geometry import relative_pose, world_to_body
from accompany_gym.interaction import equilibrium, zeta_error, zeta_from_poses
from accompany_gym.observation import EmtmPose, EmtmStatus, ObservationLayout
from accompany_gym.perception import PersonEstimate, PersonTracker
from agents.formation import FormationConfig, LostPersonPredictor
from agents.tracking import tracks_in_robot_frame

FEATURE_VERSION = 3
#: Scales of the version-2 blocks.
TRACK_RANGE_M = 5.0
PURSUIT_RANGE_M = 2.0
MODES = ("side", "single-file", "pivot", "standstill")
#: Tracks in the features of a scene expert's learner (:meth:`FeatureSpec.for_expert`).
EXPERT_TRACKS = 4


@dataclass(frozen=True)
class FeatureSpec(ConfigBase):
    """What fixes the feature vector: the env's observation layout and the formation."""

    version: int
    num_beams: int
    lidar_max_range_m: float
    lidar_sectors: int
    rho_d_m: float
    alpha_d_rad: float
    control_point_offset_m: float
    ctrl_dt_s: float
    max_speed_mps: float
    max_turn_rate_radps: float
    tracker_sample_period_s: float
    #: Version 2: the expert's adaptive formation (None: no formation block) ...
    formation: FormationConfig | None = None
    #: ... the K nearest LiDAR tracks (0: no track block) ...
    tracks: int = 0
    #: ... the expert's coasting through a lost estimate (version 3; needs the formation) ...
    coasting: bool = False
    #: ... and the scene facts they need (None in version 1).
    robot_radius_m: float | None = None
    person_radius_m: float | None = None
    lidar_fov_rad: float | None = None
    lidar_angle_min_rad: float | None = None
    lidar_mount_pose: tuple[float, float, float] | None = None
    legs: bool | None = None

    def __post_init__(self) -> None:
        if self.tracks < 0:
            raise ConfigError(f"FeatureSpec.tracks must be >= 0, got {self.tracks}")
        if self.coasting and (self.formation is None or self.version < 3):
            raise ConfigError(
                "FeatureSpec.coasting needs version 3 and the formation block (the person is "
                "predicted with FormationConfig.reacquire_s); build the spec with "
                "FeatureSpec.for_env(env, formation=..., coasting=True)"
            )
        extended = self.formation is not None or self.tracks > 0
        if extended and (self.version < 2 or self.robot_radius_m is None):
            raise ConfigError(
                "FeatureSpec: the formation and track blocks need version 2 and the scene's "
                "facts; build the spec with FeatureSpec.for_env(env, formation=..., tracks=...)"
            )

    @property
    def size(self) -> int:
        return (
            12
            + self.lidar_sectors
            + (12 if self.formation is not None else 0)
            + 5 * self.tracks
            + (2 if self.coasting else 0)
        )

    @classmethod
    def for_env(
        cls,
        env: Any,
        lidar_sectors: int = 16,
        formation: FormationConfig | None = None,
        tracks: int = 0,
        coasting: bool = False,
    ) -> FeatureSpec:
        """The spec of ``env``'s observation; ``formation`` / ``tracks`` add the version-2
        blocks, ``coasting`` the version-3 one (without them the spec is version 1, as every
        bundle before them)."""
        from agents.base import ControllerSpec

        layout = ObservationLayout.from_config(env.unwrapped.cfg)
        c = ControllerSpec.from_env(env)  # the one reading of the robot and the scene
        assert c.tracker_sample_period_s is not None
        extra: dict[str, Any] = {}
        if formation is not None or tracks > 0:
            lidar = env.unwrapped.cfg.lidar
            extra = dict(
                formation=formation,
                tracks=tracks,
                robot_radius_m=c.robot_radius_m,
                person_radius_m=c.person_radius_m,
                lidar_fov_rad=lidar.fov_rad,
                lidar_angle_min_rad=lidar.angle_min_rad,
                lidar_mount_pose=tuple(c.lidar_mount_pose),
                legs=c.legs,
            )
        return cls(
            num_beams=layout.num_beams,
            lidar_max_range_m=layout.lidar_max_range_m,
            lidar_sectors=lidar_sectors,
            rho_d_m=c.rho_d_m,
            alpha_d_rad=c.alpha_d_rad,
            control_point_offset_m=c.control_point_offset_m,
            ctrl_dt_s=c.ctrl_dt_s,
            max_speed_mps=c.max_speed_mps,
            max_turn_rate_radps=c.max_turn_rate_radps,
            tracker_sample_period_s=c.tracker_sample_period_s,
            version=3 if coasting else 2 if extra else 1,
            coasting=coasting,
            **extra,
        )

    @classmethod
    def for_expert(cls, env: Any, expert: Any, lidar_sectors: int = 16) -> FeatureSpec:
        """The features a learner of ``expert`` (a built policy) needs on ``env``: what the
        expert's decisions depend on. An expert with the adaptive formation
        (``expert.formation``) or with LiDAR tracks (``expert.obstacle_tracker``) adds the
        formation block (its own :class:`FormationConfig`) and :data:`EXPERT_TRACKS` tracks,
        and an expert that coasts through a lost estimate (``expert.lost_person``) the
        coasting block; any other expert gives the version-1 features."""
        formation = getattr(expert, "formation", None)
        cfg = None if formation is None else formation.cfg
        tracked = cfg is not None or getattr(expert, "obstacle_tracker", None) is not None
        coasts = cfg is not None and getattr(expert, "lost_person", None) is not None
        return cls.for_env(env, lidar_sectors, cfg, EXPERT_TRACKS if tracked else 0, coasts)

    def beam_angles(self) -> np.ndarray:
        """The LiDAR's beam angles (sensor frame) of a version-2 spec."""
        from accompany_gym.config import LidarConfig
        from accompany_gym.sensors.lidar import beam_angles

        assert self.lidar_fov_rad is not None and self.lidar_angle_min_rad is not None
        return beam_angles(
            LidarConfig(
                num_beams=self.num_beams,
                fov_rad=self.lidar_fov_rad,
                angle_min_rad=self.lidar_angle_min_rad,
                max_range_m=self.lidar_max_range_m,
            )
        )

    def mismatch(self, other: FeatureSpec) -> list[str]:
        """Human-readable differences (empty when the two specs are interchangeable)."""
        a, b = self.to_dict(), other.to_dict()
        return [f"{k}: bundle has {a[k]!r}, env gives {b[k]!r}" for k in a if a[k] != b[k]]


class Featurizer:
    """Stateful: call :meth:`reset` at episode start, :meth:`__call__` on every observation,
    and :meth:`observe_action` with the action actually taken."""

    def __init__(self, spec: FeatureSpec) -> None:
        self.spec = spec
        self.tracker = PersonTracker(
            spec.ctrl_dt_s,
            spec.control_point_offset_m,
            sample_period_s=spec.tracker_sample_period_s,
        )
        self.u_max = np.array([spec.max_speed_mps, spec.max_turn_rate_radps])
        edges = np.linspace(0, spec.num_beams, spec.lidar_sectors + 1).astype(int)
        self._sector_starts = edges[:-1]
        self._base = 12 + spec.lidar_sectors
        self.formation: Any = None
        self.obstacle_tracker: Any = None
        self.lost_person: LostPersonPredictor | None = None
        if spec.coasting:
            assert spec.formation is not None and spec.person_radius_m is not None
            from agents.tracking import PersonScanTracker

            scan = PersonScanTracker(
                spec.beam_angles(), spec.lidar_max_range_m, float(spec.person_radius_m),
                mount_pose=spec.lidar_mount_pose or (0.0, 0.0, 0.0),
            )
            self.lost_person = LostPersonPredictor(spec.formation.reacquire_s, scan)
        if spec.formation is not None or spec.tracks > 0:
            assert spec.robot_radius_m is not None and spec.person_radius_m is not None
            r_robot, r_person = float(spec.robot_radius_m), float(spec.person_radius_m)
            angles = spec.beam_angles()
            mount = spec.lidar_mount_pose or (0.0, 0.0, 0.0)
        # The expert's LiDAR trackers: one for the track block, and the formation's own for a
        # rejoin that watches movers (it runs in single file only, as the expert's does).
        if spec.tracks > 0 or (spec.formation is not None and spec.formation.uses_movers):
            from agents.tracking import MultiTargetTracker, TrackerConfig

            def new_tracker() -> MultiTargetTracker:
                return MultiTargetTracker(
                    angles, spec.lidar_max_range_m, TrackerConfig(pair_legs=bool(spec.legs)),
                    mount,
                )
        if spec.tracks > 0:
            self.obstacle_tracker = new_tracker()
        if spec.formation is not None:
            from agents.avoidance import ScanClusterer
            from agents.formation import AdaptiveFormation, FormationSupervisor

            sup = FormationSupervisor(
                spec.formation, spec.rho_d_m, spec.alpha_d_rad, spec.ctrl_dt_s, r_robot
            )
            # The expert's clusterer: returns within 0.3 m of the person are theirs.
            clusterer = ScanClusterer(angles, spec.lidar_max_range_m, r_person + 0.3, 0.3, mount)
            self.formation = AdaptiveFormation(
                sup, spec.rho_d_m, spec.alpha_d_rad, spec.ctrl_dt_s, clusterer, r_robot,
                new_tracker() if spec.formation.uses_movers else None,
            )
        self.reset()

    def reset(self) -> None:
        self.tracker.reset()
        self.prev_action = np.zeros(2, np.float32)
        self.steps = 0
        self._shared_steps = 0
        #: The LiDAR tracks of the last features, robot frame (N, 6) rows of
        #: :func:`agents.tracking.tracks_in_robot_frame`; None: none (or no tracker).
        self.track_rows: np.ndarray | None = None
        #: Coasting (version 3): the predicted person's pose (odometry frame) and velocity
        #: of the last features; None when the estimate is valid or the prediction ran out.
        self.coasting_person: tuple[tuple[float, float, float], tuple[float, float]] | None = None
        if self.lost_person is not None:
            self.lost_person.reset()
        if self.formation is not None:
            self.formation.reset()
        if self.obstacle_tracker is not None:
            self.obstacle_tracker.reset()

    def observe_action(self, action: np.ndarray) -> None:
        a = np.asarray(action, dtype=np.float32).reshape(2)
        # Non-finite -> 0, else clipped to [-1, 1] (as floats: np.clip is slow on 2 numbers).
        self.prev_action = np.array(
            [min(max(x, -1.0), 1.0) if math.isfinite(x) else 0.0 for x in a.tolist()],
            dtype=np.float32,
        )

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.features(obs, self.tracker.update(obs))

    def features(
        self, obs: dict[str, np.ndarray], est: PersonEstimate, formation: Any = None
    ) -> np.ndarray:
        """The feature vector from this step's estimate of :attr:`tracker` (already updated
        with ``obs``): lets a caller whose controller runs the same tracker share it. With a
        formation block, ``formation`` is the :class:`agents.formation.AdaptiveFormation` of
        a controller that runs the same one on the same perception and has stepped it (or
        not) this step: its decision is read, not taken again (None: the featurizer's own
        runs)."""
        sp = self.spec
        self.steps += 1
        out = np.zeros(sp.size, np.float32)
        # The person the expert regulates to: the estimate, or (coasting) the predicted one.
        zeta, u_h, have = est.zeta, est.person_velocity, est.valid
        self.coasting_person = None
        if self.lost_person is not None:
            t_s = self.steps * sp.ctrl_dt_s
            self.lost_person.observe_scan(
                t_s, obs["lidar_ranges"], est.robot_pose_odom,
                est.person_pose_odom if est.valid else None,
            )
            if est.valid:
                self.lost_person.seen(t_s, est.person_pose_odom, float(est.person_velocity[0]))
            elif (pred := self.lost_person.predict(t_s)) is not None:
                self.coasting_person = pred
                u_h = pred[1]
                zeta = zeta_from_poses(pred[0], est.robot_pose_odom, sp.control_point_offset_m)
                have = True
                lost = self.lost_person.lost_for_s(t_s) / max(self.lost_person.reacquire_s, 1e-9)
                out[-2], out[-1] = 1.0, min(lost, 1.0)
        if have:
            eq = equilibrium(
                sp.rho_d_m,
                sp.alpha_d_rad,
                u_h[0],
                u_h[1],
                sp.control_point_offset_m,
            )
            e = zeta_error(zeta, (sp.rho_d_m, sp.alpha_d_rad, eq.beta_d))
            out[0:3] = e
            out[3] = eq.v_d / self.u_max[0]
            out[4] = eq.w_d / self.u_max[1]
        out[5:7] = np.asarray(self.tracker.twist) / self.u_max
        out[7:9] = self.prev_action
        out[9] = float(est.valid)
        out[10] = float(est.velocity_valid)
        q = EmtmStatus.decode(obs["emtm_status"]).quality
        out[11] = q if math.isfinite(q) else 0.0
        ranges = np.asarray(obs["lidar_ranges"], dtype=np.float32)
        ranges = np.where(np.isfinite(ranges), ranges, sp.lidar_max_range_m)
        out[12 : self._base] = (
            np.minimum.reduceat(ranges, self._sector_starts) / sp.lidar_max_range_m
        )
        k = self._base
        if self.formation is not None:
            self._formation_block(out[k : k + 12], obs, est, formation, zeta, u_h)
            k += 12
        if self.obstacle_tracker is not None:
            self._track_block(out[k : k + 5 * sp.tracks], obs, est)
        if not np.isfinite(out).all():  # np.nan_to_num alone costs more than the rest here
            np.nan_to_num(out, copy=False, nan=0.0, posinf=1.0, neginf=-1.0)
        return out

    def _formation_block(
        self,
        out: np.ndarray,
        obs: dict[str, np.ndarray],
        est: PersonEstimate,
        shared: Any,
        zeta: tuple[float, float, float],
        u_h: tuple[float, float],
    ) -> None:
        """The expert's formation decision (see the module docstring); the same calls, in
        the same order and under the same conditions, as ``MpcPolicy.command`` makes.
        ``zeta``/``u_h``: the person regulated to (the estimate's, or the predicted one's)."""
        if shared is None:
            f = self.formation
            coast = self.coasting_person
            if est.valid:
                f.observe_person(est.person_pose_odom)
            elif coast is not None:
                f.observe_person(coast[0], predicted=True)
            if coast is None and not (est.valid and est.velocity_valid):
                return
            person_odom = est.person_pose_odom if coast is None else coast[0]
            person = relative_pose(person_odom, est.robot_pose_odom)
            fst = f.step(
                obs, self.steps * self.spec.ctrl_dt_s, zeta, u_h, person, est.robot_pose_odom
            )
        else:
            f = shared
            if f.n_steps == self._shared_steps:  # the controller took no decision this step
                return
            self._shared_steps = f.n_steps
            fst = f.last
        sp = self.spec
        d = fst.decision
        out[MODES.index(d.mode)] = 1.0
        out[4] = float(d.hold)
        v_h, w_h = u_h if d.mode == "side" else (0.0, 0.0)
        eq = equilibrium(sp.rho_d_m, fst.alpha_d_rad, v_h, w_h, sp.control_point_offset_m)
        out[5:8] = zeta_error(zeta, (sp.rho_d_m, fst.alpha_d_rad, eq.beta_d))
        out[8], out[9] = math.cos(d.alpha_d_rad), math.sin(d.alpha_d_rad)
        if d.mode == "single-file":
            rx, ry, ryaw = est.robot_pose_odom
            tx, ty = f.footsteps.target((rx, ry))
            bx, by = world_to_body(tx, ty, rx, ry, ryaw)
            out[10], out[11] = bx / PURSUIT_RANGE_M, by / PURSUIT_RANGE_M

    def _track_block(self, out: np.ndarray, obs: dict[str, np.ndarray], est: PersonEstimate) -> None:
        """The K nearest confirmed LiDAR tracks, robot frame (see the module docstring)."""
        t_s = self.steps * self.spec.ctrl_dt_s
        pose = est.robot_pose_odom
        px, py, _ = EmtmPose.decode(obs["emtm_pose"])
        tracks = self.obstacle_tracker.update(
            t_s, obs["lidar_ranges"], pose, (float(px), float(py))
        )
        self.track_rows = tracks_in_robot_frame(tracks, t_s, pose) if tracks else None
        if self.track_rows is None:
            return
        rows = [
            (float(bx * bx + by * by), bx, by, vx, vy)
            for bx, by, vx, vy, _, _ in self.track_rows.tolist()
        ]
        rows.sort(key=lambda r: r[0])
        v_max = self.spec.max_speed_mps
        for i, (_, bx, by, vx, vy) in enumerate(rows[: self.spec.tracks]):
            out[5 * i : 5 * i + 5] = (
                bx / TRACK_RANGE_M, by / TRACK_RANGE_M, vx / v_max, vy / v_max, 1.0
            )
