"""The paper's human-accompanying controller: feed-forward + incremental MPC (eqs. 5-10).

Each control step: perception (EMTM + odometry -> zeta, u_h) -> operating point (feed-forward
``u_d`` and ``zeta_op``) -> condensed QP -> OSQP -> the control law
``u(k) = u_d(k) + u~(k-1) + du*(k)`` -> saturation -> anti-windup ``u~(k) = u_applied - u_d - u_ob``.

Failure handling, every step: OSQP's status is checked. If the solve fails, the controller uses
the next increment of the previous plan (shifted, clipped to this step's bounds); if there is
none, it decelerates to a stop at the increment bounds. It never returns a non-finite command.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from accompany_gym.interaction import zeta_error
from accompany_gym.perception import PersonTracker
from agents.mpc.model import augment, operating_point
from agents.mpc.problem import BoundsBuilder, Condenser, CostBuilder, MpcConfig, constraint_matrix
from agents.mpc.qp import DenseUpperQP


@dataclass
class StepStats:
    """Diagnostics of the last control step (``MpcPolicy.stats``)."""

    status: str = "not run"
    mode: str = "none"  # "mpc", "fallback-plan", "fallback-stop", "person-lost", "warming-up"
    iters: int = 0
    solve_time_s: float = 0.0  # OSQP's own solve time
    perception_s: float = 0.0  # wall time of the perception update
    build_s: float = 0.0  # operating point, condensing, cost and bounds
    qp_s: float = 0.0  # OSQP update + solve, wall time
    step_time_s: float = 0.0
    slack: float = 0.0
    fallbacks: int = 0
    steps: int = 0
    predicted_zeta: np.ndarray | None = field(default=None, repr=False)


class MpcPolicy:
    """Feed-forward + incremental MPC on the env's sensor observation.

    Args:
        rho_d_m, alpha_d_rad: the desired formation.
        control_point_offset_m: the robot's d.
        ctrl_dt_s: control period.
        max_speed_mps, max_turn_rate_radps: the robot's limits (the action's scale).
        config: MPC parameters.
        use_privileged: read ``zeta`` and ``person_velocity`` from a privileged observation
            (upper-bound ablation) instead of estimating them.
        tracker: perception; built with defaults when None.
        avoidance: an optional object with ``turn_rate(obs, dt) -> w_ob`` added after the MPC
            (paper eqs. 11-13).
    """

    def __init__(
        self,
        rho_d_m: float,
        alpha_d_rad: float,
        control_point_offset_m: float,
        ctrl_dt_s: float,
        max_speed_mps: float,
        max_turn_rate_radps: float,
        config: MpcConfig | None = None,
        use_privileged: bool = False,
        tracker: PersonTracker | None = None,
        avoidance: Any = None,
    ) -> None:
        self.cfg = config or MpcConfig()
        self.rho_d = rho_d_m
        self.alpha_d = alpha_d_rad
        self.d = control_point_offset_m
        self.dt = ctrl_dt_s
        self.u_max = np.array([max_speed_mps, max_turn_rate_radps])
        self.u_min = -self.u_max
        self.use_privileged = use_privileged
        self.tracker = tracker or PersonTracker(ctrl_dt_s, control_point_offset_m)
        self.avoidance = avoidance
        c = self.cfg
        self.condenser = Condenser(c.horizon_pred, c.horizon_ctrl)
        self.cost = CostBuilder(c)
        self.bounds = BoundsBuilder(c, self.u_min, self.u_max)
        self.qp = DenseUpperQP(constraint_matrix(c.horizon_ctrl), c.eps_abs, c.eps_rel, c.max_iter)
        self.stats = StepStats()
        self.reset()

    @classmethod
    def for_env(cls, env: Any, **kwargs: Any) -> MpcPolicy:
        """Reads the formation, limits, d and control period from a SideBySide env."""
        cfg = env.unwrapped.cfg
        kwargs.setdefault("use_privileged", cfg.observation == "privileged")
        if "tracker" not in kwargs:
            kwargs["tracker"] = PersonTracker(
                cfg.ctrl_dt_s,
                cfg.robot.control_point_offset_m,
                sample_period_s=max(1.0 / cfg.emtm.rate_hz, cfg.sim_dt_s),
            )
        return cls(
            cfg.formation.rho_d_m,
            cfg.formation.alpha_d_rad,
            cfg.robot.control_point_offset_m,
            cfg.ctrl_dt_s,
            cfg.robot.max_speed_mps,
            cfg.robot.max_turn_rate_radps,
            **kwargs,
        )

    # ------------------------------------------------------------------ protocol

    def reset(self, seed: int | None = None) -> None:
        self.tracker.reset()
        self.u_tilde: np.ndarray | None = None
        self.u_d_prev: tuple[float, float] | None = None
        self.u_prev = np.zeros(2)
        self.last_plan: np.ndarray | None = None
        self.stats = StepStats()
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
        action = np.array([v / self.u_max[0], w / self.u_max[1]], dtype=np.float32)
        return np.clip(action, -1.0, 1.0), state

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
            st.perception_s = time.perf_counter() - t0
            if valid and not est.velocity_valid:
                # One sample does not tell the person's velocity: hold the current motion.
                twist = np.asarray(self.tracker.twist, dtype=np.float64)
                st.mode, st.status = "warming-up", "waiting for a second tracker sample"
                self.u_tilde = None
                return self._finish(twist, (0.0, 0.0), 0.0, t0)
        if not valid:
            u = self._decelerate()
            st.mode, st.status = "person-lost", "no valid person estimate"
            return self._finish(u, (0.0, 0.0), 0.0, t0)

        c = self.cfg
        t1 = time.perf_counter()
        op = operating_point(self.rho_d, self.alpha_d, u_h, self.d, self.dt, c.operating_point)
        if self.u_tilde is None:  # first step: the robot's current velocity relative to u_d
            twist = np.asarray(
                obs["robot_velocity"] if self.use_privileged else self.tracker.twist,
                dtype=np.float64,
            )
            self.u_tilde = twist[:2] - np.asarray(op.u_d)
            self.u_d_prev = None
        du_d = (
            (0.0, 0.0)
            if self.u_d_prev is None
            else (op.u_d[0] - self.u_d_prev[0], op.u_d[1] - self.u_d_prev[1])
        )
        e: np.ndarray = np.asarray(zeta_error(zeta, op.zeta_op), dtype=np.float64)
        delta = np.concatenate([e, self.u_tilde])
        a_bar, b_bar, c_bar = augment(op.A, op.B, op.c)
        theta, phi, g = self.condenser.condense(a_bar, b_bar, c_bar)
        p, q = self.cost(theta, phi, g, delta)
        lo, hi = self.bounds(op.u_d, self.u_tilde, du_d)
        t2 = time.perf_counter()
        res = self.qp.solve(p, q, lo, hi)
        st.build_s = t2 - t1
        st.qp_s = time.perf_counter() - t2
        st.status, st.iters, st.solve_time_s = res.status, res.iters, res.solve_time_s
        n = 2 * c.horizon_ctrl
        if res.ok and res.x is not None:
            du0 = res.x[:2]
            self.last_plan = res.x[:n].copy()
            st.slack = float(res.x[n])
            st.mode = "mpc"
            st.predicted_zeta = (theta @ res.x[:n] + phi @ delta + g).reshape(-1, 3) + np.asarray(
                op.zeta_op
            )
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
            return self._finish(u, op.u_d, 0.0, t0)
        u = np.asarray(op.u_d) + self.u_tilde + du0
        w_ob = 0.0
        if self.avoidance is not None:
            w_ob = float(self.avoidance.turn_rate(obs, self.dt, self))
        return self._finish(u, op.u_d, w_ob, t0)

    def _decelerate(self) -> np.ndarray:
        dv = np.asarray(self.cfg.du_max)
        return np.sign(self.u_prev) * np.maximum(np.abs(self.u_prev) - dv, 0.0)

    def _finish(
        self, u: np.ndarray, u_d: tuple[float, float], w_ob: float, t0: float
    ) -> tuple[float, float]:
        u_cmd = np.array([u[0], u[1] + w_ob])
        if not np.all(np.isfinite(u_cmd)):
            u_cmd = np.zeros(2)
            self.stats.mode = "non-finite-dropped"
        u_cmd = np.clip(u_cmd, self.u_min, self.u_max)
        # Anti-windup: store what was applied, without the avoidance term (memo section 6).
        self.u_tilde = u_cmd - np.asarray(u_d) - np.array([0.0, w_ob])
        self.u_d_prev = (float(u_d[0]), float(u_d[1]))
        self.u_prev = u_cmd
        self.stats.step_time_s = time.perf_counter() - t0
        return float(u_cmd[0]), float(u_cmd[1])
