"""The paper's human-accompanying controller: feed-forward + incremental MPC (eqs. 5-10).

Each control step: perception (EMTM + odometry -> zeta, u_h) -> operating point (feed-forward
``u_d`` and ``zeta_op``) -> condensed QP -> DAQP (or OSQP, ``MpcConfig.solver``) -> the control law
``u(k) = u_d(k) + u~(k-1) + du*(k)`` -> saturation -> anti-windup ``u~(k) = u_applied - u_d - u_ob``.

Failure handling, every step: the solver's status is checked. If the solve fails, the controller uses
the next increment of the previous plan (shifted, clipped to this step's bounds); if there is
none, it decelerates to a stop at the increment bounds. It never returns a non-finite command.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from accompany_gym.geometry import relative_pose, wrap_angle
from accompany_gym.interaction import zeta_error, zeta_from_poses
from accompany_gym.observation import EmtmPose
from accompany_gym.perception import PersonTracker
from agents.avoidance import ScanClusterer
from agents.base import ControllerSpec
from agents.formation import AdaptiveFormation, LostPersonPredictor
from agents.mpc.ltv import PlanLinearizer, shifted_plan
from agents.mpc.model import augment, feed_forward, operating_point, relinearize
from agents.mpc.problem import BoundsBuilder, Condenser, CostBuilder, MpcConfig, constraint_matrix
from agents.mpc.qp import make_qp
from agents.mpc.safety import SafetyConfig, SafetyRows
from agents.mpc.shield import BrakingShield, ShieldConfig
from agents.tracking import (
    PersonScanTracker,
    crossing_slope,
    moving_track_at_points,
    tracks_in_robot_frame,
)


@dataclass
class StepStats:
    """Diagnostics of the last control step (``MpcPolicy.stats``)."""

    status: str = "not run"
    mode: str = "none"  # "mpc", "fallback-plan", "fallback-stop", "person-lost", "warming-up"
    iters: int = 0
    solve_time_s: float = 0.0  # the QP solver's own solve time
    perception_s: float = 0.0  # wall time of the perception update
    build_s: float = 0.0  # operating point, condensing, cost and bounds
    qp_s: float = 0.0  # QP update + solve, wall time
    step_time_s: float = 0.0
    #: The slack of the soft input bounds (the paper's eps; not the safety rows').
    slack: float = 0.0
    #: The safety rows' slack (the largest, with a slack of the person's own) [m].
    safety_slack: float = 0.0
    #: The braking shield reduced the speed this step.
    shielded: bool = False
    fallbacks: int = 0
    steps: int = 0
    #: (Theta, dU*, Phi, delta, G, zeta_op) of the last solved plan, for predicted_zeta.
    prediction: tuple[np.ndarray, ...] | None = field(default=None, repr=False)
    #: Steps the plan-linearised model could not be built (its nominal diverged) and the
    #: operating-point model stood in.
    ltv_fallbacks: int = 0
    #: The feed-forward u_d and the person velocity u_h the last plan was made with.
    u_d: tuple[float, float] = (0.0, 0.0)
    u_h: tuple[float, float] = (0.0, 0.0)
    #: The formation supervisor's mode ("side", "single-file", "pivot", "standstill"; "fixed"
    #: without one) and the side it chose (alpha_d [rad], pi in single file).
    formation: str = "fixed"
    alpha_d: float = math.nan
    #: The person estimate is lost and the controller regulates to where the person is
    #: predicted to be (``FormationConfig.reacquire_s``).
    coasting: bool = False

    @property
    def predicted_zeta(self) -> np.ndarray | None:
        """The plan's predicted zeta over the horizon, (Np, 3) (None without a solved plan);
        computed on access, not every step."""
        if self.prediction is None:
            return None
        theta, du, phi, delta, g, zeta_op = self.prediction
        return (theta @ du + phi @ delta + g).reshape(-1, 3) + zeta_op


class MpcPolicy:
    """Feed-forward + incremental MPC on the env's sensor observation.

    Args:
        spec: the robot and the scene (:class:`agents.base.ControllerSpec`: the formation,
            d, the control period, the limits, the sizes, the LiDAR's geometry).
        config: MPC parameters.
        tracker: perception; ``spec.person_tracker()`` when None.
        avoidance: an optional object with ``turn_rate(obs, dt) -> w_ob`` added after the MPC
            (paper eqs. 11-13).
        safety: soft safety constraints in the QP (agents/mpc/safety.py); need the LiDAR.
        shield: the braking shield (agents/mpc/shield.py); needs the LiDAR.
        obstacle_tracker: a :class:`agents.tracking.MultiTargetTracker` of the LiDAR clusters;
            with ``safety.predict_motion`` the soft constraints predict the tracked obstacles
            along their velocities (agents/mpc/safety.py).
        tracker_config: the :class:`agents.tracking.TrackerConfig` of the LiDAR trackers this
            policy builds (the rows' and shield's, and the formation's own); None:
            ``TrackerConfig(pair_legs=spec.legs)``. Not with ``obstacle_tracker``.
        supervisor: an :class:`agents.formation.FormationSupervisor` that picks the side and
            the standstill each step (the adaptive formation); None keeps the spec's side.
        use_privileged: read ``zeta`` and ``person_velocity`` from a privileged observation
            (upper-bound ablation) instead of estimating them; None: ``spec.privileged``.
    """

    def __init__(
        self,
        spec: ControllerSpec,
        config: MpcConfig | None = None,
        *,
        tracker: PersonTracker | None = None,
        avoidance: Any = None,
        safety: SafetyConfig | None = None,
        shield: ShieldConfig | None = None,
        obstacle_tracker: Any = None,
        tracker_config: Any = None,
        supervisor: Any = None,
        use_privileged: bool | None = None,
    ) -> None:
        self.spec = spec
        rho_d_m, alpha_d_rad = spec.rho_d_m, spec.alpha_d_rad
        control_point_offset_m, ctrl_dt_s = spec.control_point_offset_m, spec.ctrl_dt_s
        max_speed_mps, max_turn_rate_radps = spec.max_speed_mps, spec.max_turn_rate_radps
        robot_radius_m, person_radius_m = spec.robot_radius_m, spec.person_radius_m
        lidar_max_range_m, lidar_mount_pose = spec.lidar_max_range_m, spec.lidar_mount_pose
        use_privileged = spec.privileged if use_privileged is None else use_privileged
        self.cfg = config or MpcConfig()
        self.rho_d = rho_d_m
        self.alpha_d = alpha_d_rad
        self.alpha_home = alpha_d_rad
        self.supervisor = supervisor
        #: The adaptive formation around the supervisor (built below, with the LiDAR model).
        self.formation: AdaptiveFormation | None = None
        self.d = control_point_offset_m
        self.r_robot = robot_radius_m
        self.dt = ctrl_dt_s
        self.u_max = np.array([max_speed_mps, max_turn_rate_radps])
        self.u_min = -self.u_max
        self._u_max = (float(max_speed_mps), float(max_turn_rate_radps))
        self.use_privileged = use_privileged
        self.tracker = tracker or spec.person_tracker()
        self.avoidance = avoidance
        c = self.cfg
        self.condenser = Condenser(c.horizon_pred, c.horizon_ctrl)
        self.ltv = (
            PlanLinearizer(c.horizon_pred, c.horizon_ctrl, control_point_offset_m, ctrl_dt_s)
            if c.linearization == "plan"
            else None
        )
        self._aug: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.cost = CostBuilder(c)
        self.bounds = BoundsBuilder(c, self.u_min, self.u_max)
        self.safety = None
        a_base = constraint_matrix(c.horizon_ctrl)
        if safety is None:
            self.qp_layout: tuple[np.ndarray, np.ndarray | None] = (a_base, None)
            self.qp = make_qp(c, a_base)
        else:
            lidar_angles = spec.require_lidar("the MPC's safety constraints")
            self.safety = SafetyRows(
                safety,
                c.horizon_pred,
                c.horizon_ctrl,
                robot_radius_m,
                person_radius_m,
                control_point_offset_m,
                rho_d_m,
                alpha_d_rad,
                ctrl_dt_s,
            )
            self.safety_cfg = safety
            #: |vy| / |vx| (robot frame) below which a track moves along the heading and is
            #: not predicted (``SafetyConfig.predict_crossing_deg``; 0: every track is).
            self._crossing_slope = crossing_slope(safety.predict_crossing_deg)
            self.lidar_angles = np.asarray(lidar_angles, dtype=np.float64)
            self.lidar_max_range = lidar_max_range_m
            self.r_person = person_radius_m
            # Returns within 0.3 m of the person's surface are the person's; 0.3 m gaps split.
            self._clusterer = ScanClusterer(
                self.lidar_angles, lidar_max_range_m, person_radius_m + 0.3, 0.3, lidar_mount_pose
            )
            n = 2 * c.horizon_ctrl
            m0 = a_base.shape[0]
            k = self.safety.n_rows
            # Decision [dU; eps; eps_s] or, with a slack of the person's own, [...; eps_p].
            # The safety slacks: eps_s, and eps_p with ``person_slack``.
            self._n_slack = n_slack = 2 if self.safety_cfg.person_slack else 1
            a = np.zeros((m0 + k + n_slack, n + 1 + n_slack))
            a[:m0, : n + 1] = a_base
            if n_slack == 2:
                mine = self.safety.person_rows
                a[m0 : m0 + k, n + 1] = ~mine  # + eps_s relaxes the obstacles' rows
                a[m0 : m0 + k, n + 2] = mine  # + eps_p the person's
            else:
                a[m0 : m0 + k, n + 1] = 1.0  # + eps_s relaxes every safety row
            for j in range(n_slack):
                a[m0 + k + j, n + 1 + j] = 1.0  # 0 <= eps_s, eps_p <= M_s
            mask = np.zeros_like(a, dtype=bool)
            mask[m0 : m0 + k, :n] = True
            self._a_full = a
            self._m0 = m0
            # The slacks' constant parts of q, l and u (copied into each step's arrays).
            self._slack_zeros = np.zeros(n_slack)
            self._slack_max = np.full(n_slack, self.safety_cfg.slack_max)
            self.qp_layout = (a.copy(), mask)  # A's constant part and what may change
            self.qp = make_qp(c, a, a_mask=mask)
        #: Where the person is taken to be while their estimate is lost (with a formation).
        self.lost_person: LostPersonPredictor | None = None
        if supervisor is not None:
            scan = None
            if spec.lidar_angles is not None:  # followed in the LiDAR scan while lost
                scan = PersonScanTracker(
                    np.asarray(spec.lidar_angles, dtype=np.float64), lidar_max_range_m,
                    person_radius_m, mount_pose=lidar_mount_pose,
                )
            self.lost_person = LostPersonPredictor(supervisor.cfg.reacquire_s, scan)
        # The formation's rejoin watches movers only where it judges the slot (a LiDAR model).
        formation_movers = (
            supervisor is not None
            and supervisor.cfg.uses_movers
            and self.safety is not None
        )
        needs_tracks = (safety is not None and safety.predict_motion) or (
            shield is not None and (shield.predict_motion or shield.dodge)
        )
        from agents.tracking import MultiTargetTracker, TrackerConfig

        if tracker_config is not None:
            if not isinstance(tracker_config, TrackerConfig):
                raise TypeError(
                    "tracker_config must be an agents.tracking.TrackerConfig, got "
                    f"{type(tracker_config).__name__}"
                )
            if obstacle_tracker is not None:
                raise ValueError(
                    "give either obstacle_tracker or tracker_config, not both (a tracker "
                    "brings its own config)"
                )
        trk_cfg = tracker_config or TrackerConfig(pair_legs=spec.legs)

        def new_tracker() -> MultiTargetTracker:
            return MultiTargetTracker(
                spec.require_lidar("the obstacle tracker"), spec.lidar_max_range_m,
                trk_cfg, spec.lidar_mount_pose,
            )

        if needs_tracks and obstacle_tracker is None:
            obstacle_tracker = new_tracker()
        self.obstacle_tracker = obstacle_tracker
        if supervisor is not None:
            self.formation = AdaptiveFormation(
                supervisor,
                rho_d_m,
                alpha_d_rad,
                ctrl_dt_s,
                self._clusterer if self.safety is not None else None,
                robot_radius_m,
                new_tracker() if formation_movers else None,  # its own: single file only
            )
        self._robot_pose_odom: tuple[float, float, float] | None = None
        self.shield: BrakingShield | None = None
        if shield is not None:
            lidar_angles = spec.require_lidar("the braking shield")
            self.shield = BrakingShield(
                shield,
                np.asarray(lidar_angles, dtype=np.float64),
                lidar_max_range_m,
                robot_radius_m,
                person_radius_m,
                ctrl_dt_s,
                spec.max_accel_mps2,
                spec.max_angular_accel_radps2,
                lidar_mount_pose,
                spec.max_speed_mps,
                spec.max_turn_rate_radps,
            )
        # (ranges, the person in the robot frame, their velocity, the LiDAR tracks or None,
        # where the robot was when the scan was taken, in its frame now, or None)
        self._shield_input: (
            tuple[
                np.ndarray, tuple[float, float, float] | None, tuple[float, float],
                np.ndarray | None, tuple[float, float, float] | None,
            ]
            | None
        ) = None
        self.stats = StepStats()
        self.reset()

    @classmethod
    def for_env(cls, env: Any, **kwargs: Any) -> MpcPolicy:
        """The MPC for a SideBySide env (:meth:`ControllerSpec.from_env`)."""
        return cls(ControllerSpec.from_env(env), **kwargs)

    # ------------------------------------------------------------------ protocol

    def reset(self, seed: int | None = None) -> None:
        self.tracker.reset()
        self.u_tilde: np.ndarray | None = None
        self.u_d_prev: tuple[float, float] | None = None
        self.u_prev = np.zeros(2)
        self.last_plan: np.ndarray | None = None
        self.stats = StepStats()
        self._shield_input = None
        self._robot_pose_odom = None
        if self.lost_person is not None:
            self.lost_person.reset()
        self._person_odom: tuple[float, float, float] | None = None
        if self.obstacle_tracker is not None:
            self.obstacle_tracker.reset()
        if self.formation is not None:
            self.formation.reset()
        self._set_side(self.alpha_home)
        if self.shield is not None:
            self.shield.reset()
        if self.avoidance is not None and hasattr(self.avoidance, "reset"):
            self.avoidance.reset()

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        if episode_start is not None and bool(np.any(episode_start)):
            self.reset()
        v, w = self.command(observation)
        a_v, a_w = v / self._u_max[0], w / self._u_max[1]
        # Clipped as floats (np.clip costs more than the rest of this); +-1 are exact in
        # float32, so clipping before the rounding gives the same numbers.
        action = (min(max(a_v, -1.0), 1.0), min(max(a_w, -1.0), 1.0))
        return np.array(action, dtype=np.float32), state

    def observe_action(self, action: np.ndarray) -> None:
        """Tells the controller which normalised action was actually applied (when another
        policy drove, e.g. DAgger's learner), so its incremental state ``u~`` stays true."""
        a = np.asarray(action, dtype=np.float64).reshape(2)
        a_v, a_w = float(a[0]), float(a[1])
        if math.isnan(a_v) or math.isnan(a_w):
            return  # (an infinite action is clipped to the limit, as the env applies it)
        u = np.array((min(max(a_v, -1.0), 1.0), min(max(a_w, -1.0), 1.0))) * self.u_max
        self.u_prev = u
        if self.u_tilde is not None and self.u_d_prev is not None:
            self.u_tilde = (
                u
                - np.asarray(self.u_d_prev)
                - np.array([0.0, getattr(self.avoidance, "w_ob", 0.0)])
            )

    # ------------------------------------------------------------------ control law

    def command(self, obs: dict[str, np.ndarray]) -> tuple[float, float]:
        """The physical command (v [m/s], w [rad/s]) for this step."""
        t0 = time.perf_counter()
        st = self.stats
        st.steps += 1
        if self.use_privileged:
            z = obs["zeta"]
            zeta: tuple[float, float, float] = (float(z[0]), float(z[1]), float(z[2]))
            u_h = (float(obs["person_velocity"][0]), float(obs["person_velocity"][1]))
            valid = True
        else:
            est = self.tracker.update(obs)
            zeta, u_h, valid = est.zeta, est.person_velocity, est.valid
            self._robot_pose_odom = est.robot_pose_odom
            person_odom = est.person_pose_odom if valid else None
            st.coasting = False
            if self.lost_person is not None:
                self.lost_person.observe_scan(
                    st.steps * self.dt, obs["lidar_ranges"], est.robot_pose_odom, person_odom
                )
            if self.formation is not None and valid:
                self.formation.observe_person(est.person_pose_odom)
                assert self.lost_person is not None
                self.lost_person.seen(st.steps * self.dt, est.person_pose_odom, float(u_h[0]))
            elif (
                self.lost_person is not None
                and (pred := self.lost_person.predict(st.steps * self.dt)) is not None
            ):
                # Lost (out of the EMTM's range, occluded): on beside where they were walking.
                person_odom, u_h = pred
                zeta = zeta_from_poses(person_odom, est.robot_pose_odom, self.d)
                valid = st.coasting = True
                if self.formation is not None:
                    self.formation.observe_person(person_odom, predicted=True)
            self._person_odom = person_odom
            if self.shield is not None:
                person = (
                    None if person_odom is None else relative_pose(person_odom, est.robot_pose_odom)
                )
                sc = self.shield.cfg
                movers = self._movers(obs) if sc.predict_motion or sc.dodge else None
                origin = self.tracker.scan_origin(float(obs["lidar_age"][0]))
                self._shield_input = (obs["lidar_ranges"], person, u_h, movers, origin)
            st.perception_s = time.perf_counter() - t0
            if valid and not st.coasting and not est.velocity_valid:
                # One sample does not tell the person's velocity: hold the current motion.
                twist = np.asarray(self.tracker.twist, dtype=np.float64)
                st.mode, st.status = "warming-up", "waiting for a second tracker sample"
                self.u_tilde = None
                return self._finish(twist, (0.0, 0.0), 0.0, t0)
        if not valid:
            u = self._decelerate()
            st.mode, st.status = "person-lost", "no valid person estimate"
            return self._finish(u, (0.0, 0.0), 0.0, t0)

        if self.formation is not None:
            fst = self.formation.step(
                obs, st.steps * self.dt, zeta, u_h, self._person_in_robot(obs),
                self._robot_pose_odom,
            )
            decision = fst.decision
            st.formation = decision.mode
            if fst.restart_from is not None:
                self._set_side(fst.restart_from)
            if fst.alpha_d_rad != self.alpha_d:
                self._steer_side(fst.alpha_d_rad)
            st.alpha_d = decision.alpha_d_rad  # the side chosen (the metrics judge against it)
            if decision.hold:  # a standing or pivoting person, at a comfortable distance
                st.mode, st.status = "hold", f"holding still ({decision.mode})"
                out = self._finish(self._hold(zeta[2]), (0.0, 0.0), 0.0, t0)
                self.u_tilde = None  # walking on starts from the twist, like a first step
                return out
            fs = self.formation.footsteps
            if (
                decision.mode == "single-file"
                and self._robot_pose_odom is not None
                and fs.safe(zeta[0])
            ):
                st.mode, st.status = "single-file", "in the person's footsteps"
                st.u_h = (float(u_h[0]), float(u_h[1]))  # the person's velocity this step
                person = fst.person_in_robot
                way = None if person is None else self.formation.detour(obs, person)
                v_h = u_h[0]
                if way is not None:
                    assert person is not None
                    st.status = "round an obstacle to the person"
                    # Only the person's speed away from the robot: one who turns back towards
                    # it is not run into.
                    v_h *= math.cos(person[2] - math.atan2(person[1], person[0]))
                v, w = fs.command(
                    self._robot_pose_odom, v_h, zeta[0], self._u_max,
                    None if person is None else self.formation.returns(obs, person),
                    self.r_robot, decision.closing, decision.closing_side_rad, way,
                    None if self.shield is None else self.shield.cfg.obstacle_margin_m,
                )
                out = self._finish(self._toward(v, w), (0.0, 0.0), 0.0, t0)
                self.u_tilde = None  # beside again: the MPC starts from the twist
                self.last_plan = None
                return out
            if decision.mode != "side":
                u_h = (0.0, 0.0)  # closing in on a standing person: take them as standing
        if self.formation is None:
            st.alpha_d = self.alpha_d
        c = self.cfg
        t1 = time.perf_counter()
        zeta_op, u_d, _ = feed_forward(self.rho_d, self.alpha_d, u_h, self.d, c.operating_point)
        if self.u_tilde is None:  # first step: the robot's current velocity relative to u_d
            twist = np.asarray(
                obs["robot_velocity"] if self.use_privileged else self.tracker.twist,
                dtype=np.float64,
            )
            self.u_tilde = twist[:2] - np.asarray(u_d)
            self.u_d_prev = None
        du_d = (
            (0.0, 0.0)
            if self.u_d_prev is None
            else (u_d[0] - self.u_d_prev[0], u_d[1] - self.u_d_prev[1])
        )
        e: np.ndarray = np.asarray(zeta_error(zeta, zeta_op), dtype=np.float64)
        delta = np.concatenate([e, self.u_tilde])
        ltv = None
        if self.ltv is not None:
            try:
                ltv = self.ltv.condense(
                    e, self.u_tilde, shifted_plan(self.last_plan, c.horizon_ctrl), zeta_op,
                    u_d, u_h,
                )
            except FloatingPointError:  # the nominal left eq. 3's domain: this step at op
                st.ltv_fallbacks += 1
        if ltv is not None:
            theta, phi, g = ltv
        else:
            op = operating_point(self.rho_d, self.alpha_d, u_h, self.d, self.dt, c.operating_point)
            if max(abs(e[0]), abs(e[1])) > c.relinearize_beyond:
                self._aug = augment(
                    *relinearize(op, zeta, e, self.u_tilde, u_h, self.d, self.dt), self._aug
                )
            else:
                self._aug = augment(op.A, op.B, op.c, self._aug)
            a_bar, b_bar, c_bar = self._aug
            theta, phi, g = self.condenser.condense(a_bar, b_bar, c_bar)
        p, q = self.cost(theta, phi, g, delta)
        lo, hi = self.bounds(u_d, self.u_tilde, du_d)
        a_full = None
        if self.safety is not None:
            p, q, lo, hi, a_full = self._with_safety(
                obs, zeta, u_h, zeta_op, theta, phi @ delta + g, p, q, lo, hi
            )
        t2 = time.perf_counter()
        res = self.qp.solve(p, q, lo, hi, a_full)
        st.build_s = t2 - t1
        st.qp_s = time.perf_counter() - t2
        st.status, st.iters, st.solve_time_s = res.status, res.iters, res.solve_time_s
        n = 2 * c.horizon_ctrl
        if res.ok and res.x is not None:
            du0 = res.x[:2]
            self.last_plan = res.x[:n].copy()
            st.slack = float(res.x[n])
            st.safety_slack = float(np.max(res.x[n + 1 :])) if len(res.x) > n + 1 else 0.0
            st.mode = "mpc"
            st.prediction = (theta, self.last_plan, phi, delta, g, np.asarray(zeta_op))
            st.u_d, st.u_h = u_d, u_h
        elif self.last_plan is not None and len(self.last_plan) >= 4:
            # Fallback 1: the shifted previous plan, clipped to this step's increment bounds;
            # it lasts Nc - 1 steps, then fallback 2.
            du0 = np.clip(self.last_plan[2:4], lo[2 * n : 2 * n + 2], hi[2 * n : 2 * n + 2])
            self.last_plan = self.last_plan[2:]
            st.mode = "fallback-plan"
            st.fallbacks += 1
        else:
            st.mode = "fallback-stop"
            st.fallbacks += 1
            u = self._decelerate()
            return self._finish(u, u_d, 0.0, t0)
        u = np.asarray(u_d) + self.u_tilde + du0
        w_ob = 0.0
        if self.avoidance is not None:
            w_ob = float(self.avoidance.turn_rate(obs, self.dt, self))
        return self._finish(u, u_d, w_ob, t0)

    def _with_safety(
        self,
        obs: dict[str, np.ndarray],
        zeta: tuple[float, float, float],
        u_h: tuple[float, float],
        zeta_op: tuple[float, float, float],
        theta: np.ndarray,
        f: np.ndarray,
        p: np.ndarray,
        q: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Extends the QP by the safety slack and rows (see agents/mpc/safety.py)."""
        assert self.safety is not None
        n = 2 * self.cfg.horizon_ctrl
        person_xy = EmtmPose.decode(obs["emtm_pose"])[:2]
        clusters = self._clusterer(obs["lidar_ranges"], person_xy)
        du0 = np.zeros(n)
        if self.last_plan is not None and len(self.last_plan) == n:
            du0[:-2] = self.last_plan[2:]
        spacing = self.safety_cfg.outline_spacing_m
        points = (
            self._clusterer.representatives(spacing)
            if spacing > 0.0
            else [(o.x, o.y) for o in clusters]
        )
        motion = None
        if self.obstacle_tracker is not None and self.safety_cfg.predict_motion:
            motion = self._obstacle_motion(obs, points)
        rows, lo_s, hi_s = self.safety.build(theta, f, zeta_op, zeta, u_h, points, du0, motion)
        cfg = self.safety_cfg
        n_slack = self._n_slack
        p2 = np.zeros((n + 1 + n_slack, n + 1 + n_slack))
        p2[: n + 1, : n + 1] = p
        p2[n + 1, n + 1] = 2.0 * cfg.slack_weight
        if n_slack == 2:
            p2[n + 2, n + 2] = 2.0 * cfg.person_slack_weight
        q2 = np.concatenate((q, self._slack_zeros))
        a = self._a_full
        m0 = self._m0
        k = self.safety.n_rows
        a[m0 : m0 + k, :n] = rows
        lo2 = np.concatenate((lo, lo_s, self._slack_zeros))
        hi2 = np.concatenate((hi, hi_s, self._slack_max))
        return p2, q2, lo2, hi2, a

    def _tracks(
        self, obs: dict[str, np.ndarray]
    ) -> tuple[list[Any], tuple[float, float, float] | None]:
        """The LiDAR tracks, updated with this step's scan (a second call on the same scan
        returns the same tracks), and the robot pose in their (odometry) frame; ([], None)
        without a tracker or a pose."""
        tracker = self.obstacle_tracker
        pose = self._robot_pose_odom
        if pose is None and "robot_pose" in obs:
            rp = obs["robot_pose"]
            pose = (float(rp[0]), float(rp[1]), float(rp[2]))
        if tracker is None or pose is None:
            return [], None
        person_xy = EmtmPose.decode(obs["emtm_pose"])[:2]
        tracks = tracker.update(
            self.stats.steps * self.dt, obs["lidar_ranges"], pose,
            (float(person_xy[0]), float(person_xy[1])),
        )
        return tracks, pose

    def _movers(self, obs: dict[str, np.ndarray]) -> np.ndarray | None:
        """The tracks now in the robot frame, (N, 6) rows of
        :func:`agents.tracking.tracks_in_robot_frame`, for the shield; None when there are
        none."""
        tracks, pose = self._tracks(obs)
        if not tracks or pose is None:
            return None
        return tracks_in_robot_frame(tracks, self.stats.steps * self.dt, pose)

    def _obstacle_motion(
        self,
        obs: dict[str, np.ndarray],
        points: list[tuple[float, float]],
    ) -> np.ndarray:
        """Per cluster (nearest point, robot frame): the velocity (robot frame) and its standard
        deviation of the moving track it belongs to, or (0, 0, 0), and whether it is a
        passer-by along the heading, (N, 4) (:func:`agents.tracking.moving_track_at_points`;
        with the adaptive formation, not where a return persisted:
        :meth:`agents.formation.AdaptiveFormation.persisted_near`). Tracks run in the odometry
        frame, updated once per new scan on the controller's clock."""
        tracks, pose = self._tracks(obs)
        if pose is None:
            return np.zeros((len(points), 4))
        pts = np.array(points, dtype=np.float64).reshape(-1, 2)
        motion = moving_track_at_points(
            pts, pose, tracks, self.stats.steps * self.dt, self.safety_cfg.track_match_m,
            self.safety_cfg.min_moving_speed_mps, self._crossing_slope,
            self.safety_cfg.passer_min_speed_mps,
        )  # fmt: skip
        if self.formation is not None and motion[:, 3].any():
            static = self.formation.persisted_near(pts)
            if static is not None:
                motion[static, 3] = 0.0
        return motion

    def _steer_side(self, alpha_d: float) -> None:
        """A small move of the regulated alpha_d: the plan and u~ stay (the control law's
        feed-forward moves with it)."""
        self.alpha_d = alpha_d
        if self.safety is not None:
            self.safety.set_side(alpha_d)

    def _set_side(self, alpha_d: float) -> None:
        """Regulates to ``alpha_d`` from now on: the plan and ``u~`` belonged to the other
        side's operating point, so the next step starts afresh from the current twist."""
        if alpha_d != self.alpha_d:
            self.u_tilde = None
            self.last_plan = None
        self.alpha_d = alpha_d
        if self.safety is not None:
            self.safety.set_side(alpha_d)
        self.stats.alpha_d = alpha_d

    def _person_in_robot(self, obs: dict[str, np.ndarray]) -> tuple[float, float, float]:
        """The person's pose in the robot frame: the tracker's estimate (or, coasting, the
        predicted one), else the EMTM's."""
        if self.stats.coasting and self._person_odom is not None and self._robot_pose_odom:
            return relative_pose(self._person_odom, self._robot_pose_odom)
        est = self.tracker.last_estimate
        if self.use_privileged or est is None or not est.valid:
            px, py, pyaw = EmtmPose.decode(obs["emtm_pose"])
            return (float(px), float(py), float(pyaw))
        return relative_pose(est.person_pose_odom, est.robot_pose_odom)

    def _hold(self, beta: float) -> np.ndarray:
        """Stands where it is, turning on the spot to face the way the person faces (beta ->
        0, at the supervisor's ``hold_turn_gain_per_s``), within the increment bounds."""
        assert self.supervisor is not None
        w_max = self._u_max[1]
        gain = float(self.supervisor.cfg.hold_turn_gain_per_s)
        w = float(self._toward(0.0, min(max(gain * wrap_angle(beta), -w_max), w_max))[1])
        v0 = float(self.u_prev[0])  # braking keeps the sign of a zero speed
        return np.array([math.copysign(max(abs(v0) - float(self.cfg.du_max[0]), 0.0), v0), w])

    def _toward(self, v: float, w: float) -> np.ndarray:
        """The command one step from the last towards (v, w), within the increment bounds
        ``du_max`` (what the QP's bounds give the MPC's own commands)."""
        dv, dw = (float(x) for x in self.cfg.du_max)
        v0, w0 = float(self.u_prev[0]), float(self.u_prev[1])
        return np.array([v0 + min(max(v - v0, -dv), dv), w0 + min(max(w - w0, -dw), dw)])

    def _decelerate(self) -> np.ndarray:
        dv = np.asarray(self.cfg.du_max)
        return np.sign(self.u_prev) * np.maximum(np.abs(self.u_prev) - dv, 0.0)

    def _finish(
        self, u: np.ndarray, u_d: tuple[float, float], w_ob: float, t0: float
    ) -> tuple[float, float]:
        v, w = float(u[0]), float(u[1]) + w_ob
        if not (math.isfinite(v) and math.isfinite(w)):
            v = w = 0.0
            self.stats.mode = "non-finite-dropped"
        # Clipped to the limits (u_min = -u_max) as floats: np.clip costs more than the rest.
        v_max, w_max = self._u_max
        u_cmd = np.array((min(max(v, -v_max), v_max), min(max(w, -w_max), w_max)))
        if self.shield is not None and self._shield_input is not None:
            ranges, person, u_h, movers, origin = self._shield_input
            v, w = self.shield.filter(
                float(u_cmd[0]),
                float(u_cmd[1]),
                float(self.u_prev[0]),
                float(self.u_prev[1]),
                ranges,
                person,
                u_h,
                movers,
                origin,
                # A fallback command has no fresh plan whose rows vouch for it.
                self.stats.safety_slack if self.stats.mode == "mpc" else math.inf,
            )
            u_cmd = np.array((min(max(v, -v_max), v_max), min(max(w, -w_max), w_max)))
            self.stats.shielded = self.shield.active
        # Anti-windup: store what was applied, without the avoidance term (docs/model.md section 6).
        ud0, ud1 = float(u_d[0]), float(u_d[1])
        v_out, w_out = float(u_cmd[0]), float(u_cmd[1])
        self.u_tilde = np.array((v_out - ud0 - 0.0, w_out - ud1 - w_ob))  # numpy's operations
        self.u_d_prev = (ud0, ud1)
        self.u_prev = u_cmd
        self.stats.step_time_s = time.perf_counter() - t0
        return v_out, w_out
