"""Safety as soft constraints inside the MPC: the robust alternative to eqs. 11-13.

Instead of adding a turn rate after the MPC (which the MPC's feedback then fights, docs/model.md
section 6), obstacles and the person enter the QP as linear constraints on the increments,
relaxed by one heavily weighted safety slack ``eps_s``:

* **obstacles**: for each of the nearest LiDAR clusters (nearest point ``q``, robot frame, taken
  as static over the horizon) and each checked prediction step ``i`` at which the robot would
  be alongside it, the predicted axle position must stay ``R_robot + margin`` to the side of
  ``q``: ``n . (x_i - q) >= R_robot + margin`` with ``n`` the left or right normal of the
  predicted heading. ``x_i`` is linearised around the nominal prediction (the shifted previous
  plan): ``x_i ~ x_i0 + J_i Theta_i (dU - dU0)`` with ``J_i = d x / d zeta`` from the person's
  predicted pose. The side is the one the nominal already passes on, except between obstacle
  and person with too small a gap, or head-on: then the far side from the person (docs/model.md's
  gap check and tie-break, inside the optimisation). A normal pointing back at the robot (the
  usual linearisation) makes the MPC brake behind the obstacle instead of steering round it.
* **moving obstacles** (``predict_motion``, with LiDAR tracks, agents/tracking.py): a cluster
  matched to a moving track is predicted along its velocity, ``q_i = q + v t_i``, and its
  safety radius grows with the velocity's uncertainty, ``+ min(k sigma_v t_i, max_inflation)``;
  the same side/behind rows then make the plan step aside of (or hang back from) where the
  obstacle *will* be, instead of braking where it is.
* **the person**: ``rho_i >= rho_min`` at the checked steps, with a slack of their own
  (``person_slack``) or the obstacles' one.

Rows are a fixed number (unused ones have zero coefficients and no bound), so the QP's
sparsity pattern never changes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from accompany_gym.compiled import blas_ddot, fma, hypot, py_max, py_min
from accompany_gym.config_base import ConfigBase, ConfigError
from accompany_gym.geometry import relative_pose, unicycle_step
from accompany_gym.interaction import robot_pose_from_zeta


@dataclass(frozen=True)
class SafetyConfig(ConfigBase):
    """Parameters of the soft safety constraints."""

    max_obstacles: int = 3
    check_steps: tuple[int, ...] = (3, 6, 10, 15, 20, 26, 33, 40)
    margin_m: float = 0.25
    #: The margin kept instead of ``margin_m`` from a LiDAR cluster matched to a tracked mover
    #: that moves along the robot's heading (a passer-by, the same way or oncoming; with
    #: ``predict_crossing_deg`` > 0 such movers are taken where they are, not predicted) [m].
    #: None: ``margin_m``. Needs ``predict_motion`` (the tracks). A walker overtaking the pair
    #: between the robot and the person otherwise pushed the robot out of its slot by the
    #: whole margin (docs/experiments.md, "Passers-by between the robot and the person").
    passer_margin_m: float | None = None
    #: A passer-by moves at least this fast [m/s] (walking pace: people walk at 0.5 m/s and
    #: more; ``SideBySide-v0``'s shuttling disc at 0.4 m/s). With the adaptive formation, a
    #: return that persisted (``FormationConfig.static_filter``: near a return of the scan
    #: half a second older, odometry frame) is static whatever its track says: a box's
    #: visible face shifting as the robot drives by gives it a track at walking pace.
    passer_min_speed_mps: float = 0.5
    rho_min_m: float = 0.6
    squeeze_margin_m: float = 0.4
    consider_within_m: float = 4.0
    #: An obstacle constrains the predicted steps at which the robot is within this much
    #: (plus the safety radius) of it along the predicted heading.
    alongside_m: float = 0.3
    slack_weight: float = 1e5
    slack_max: float = 10.0
    #: Predict tracked obstacles along their velocity over the horizon (needs a tracker).
    predict_motion: bool = False
    #: Slower tracks are taken as static (the tracker's velocity noise on a still object).
    min_moving_speed_mps: float = 0.15
    #: A cluster belongs to a track whose centre is within the track's radius plus this.
    track_match_m: float = 0.35
    #: Standard deviations of the velocity added to the safety radius per second ahead.
    uncertainty_sigmas: float = 2.0
    max_inflation_m: float = 0.5
    #: Only tracks crossing the robot's heading at least this steeply are predicted [deg];
    #: those moving along it (oncoming, or the same way) count where they are. 0: all.
    predict_crossing_deg: float = 0.0
    #: Where the robot is already nearer an obstacle than the safety radius (it cut a corner,
    #: or was pushed there), a side row asks for the clearance it has now plus this rate times
    #: the time ahead, up to the radius, instead of the whole radius at once: no plan reaches
    #: that in a tenth of a second, and the QP then stood still against the obstacle while the
    #: person walked away [m/s]. 0: the whole radius from the first step.
    recover_rate_mps: float = 0.0
    #: A LiDAR cluster enters the rows as its nearest return (0) or, with this spacing [m],
    #: as its outline: the nearest return plus returns along the cluster this far apart and
    #: its ends (``ScanClusterer.representatives``); ``max_obstacles`` nearest points count.
    outline_spacing_m: float = 0.0
    #: At a step where the nominal plan has already passed an obstacle's point (beside it,
    #: but ahead of it along the heading) on the side the row asks for, the row keeps the
    #: robot off a disc round the point (its normal from the point to the nominal position)
    #: instead of off the line along the heading: a robot past a pillar may curve back
    #: towards the person. With the line, a slow nominal kept every step beside the pillar
    #: and the plan crept along it while the person walked on. Only while the formation is
    #: beside the person: behind them (single file, the robot nearer than its follow
    #: distance), off a disc round a walker passing by the plan fled forwards, into the back
    #: of the person and on into a wall (the corridor, seed 1047).
    round_past: bool = False
    #: The person's rows (``rho_i >= rho_min``) get a slack of their own, weighted
    #: ``person_slack_weight``, instead of sharing ``eps_s`` with the obstacles' rows. With one
    #: slack, an obstacle row the plan cannot meet (the robot squeezed against a pillar) paid
    #: for violating every person row by as much: the plan then let a person turning towards
    #: the robot walk into it (``SideBySide-v0``, seed 1068: eps_s 0.48 m, the plan's rho
    #: 0.12 m where 0.6 m was asked).
    person_slack: bool = False
    person_slack_weight: float = 1e5

    def __post_init__(self) -> None:
        for name in ("recover_rate_mps", "outline_spacing_m"):  # 0: off
            if not getattr(self, name) >= 0.0:
                raise ConfigError(
                    f"SafetyConfig.{name} must be >= 0 (0: off), got {getattr(self, name)!r}"
                )
        if not self.passer_min_speed_mps >= 0.0:
            raise ConfigError(
                "SafetyConfig.passer_min_speed_mps must be >= 0 [m/s], got "
                f"{self.passer_min_speed_mps!r}"
            )
        if self.passer_margin_m is not None and not self.passer_margin_m >= 0.0:
            raise ConfigError(
                "SafetyConfig.passer_margin_m must be >= 0 [m] (None: margin_m), got "
                f"{self.passer_margin_m!r}"
            )
        if not self.person_slack_weight > 0.0:
            raise ConfigError(
                f"SafetyConfig.person_slack_weight must be > 0, got {self.person_slack_weight!r}"
            )
        if not 0.0 <= self.predict_crossing_deg < 90.0:
            raise ConfigError(
                "SafetyConfig.predict_crossing_deg must be in [0, 90) degrees (0: every moving "
                f"track is predicted), got {self.predict_crossing_deg!r}"
            )


class SafetyRows:
    """Builds the safety rows for one step.

    Args:
        n_p, n_c: horizons; check steps beyond ``n_p`` are dropped.
        robot_radius_m, person_radius_m, d: geometry.
        rho_d, alpha_d: the formation.
    """

    def __init__(
        self,
        cfg: SafetyConfig,
        n_p: int,
        n_c: int,
        robot_radius_m: float,
        person_radius_m: float,
        d: float,
        rho_d: float,
        alpha_d: float,
        tau: float,
    ) -> None:
        self.cfg = cfg
        self.steps = [i for i in cfg.check_steps if 1 <= i <= n_p]
        self.n_c = n_c
        self.r_robot = robot_radius_m
        self.r_person = person_radius_m
        self.d = d
        self.rho_d = rho_d
        self.s = math.sin(alpha_d)
        self.beside = abs(self.s) >= 0.5
        self.tau = tau
        self.n_rows = len(self.steps) * (cfg.max_obstacles + 1)
        self._steps = np.array(self.steps, dtype=np.int64)
        #: Which rows are the person's (``rho_i >= rho_min``): the first of each step's block.
        self.person_rows = np.arange(self.n_rows) % (cfg.max_obstacles + 1) == 0

    def set_side(self, alpha_d: float) -> None:
        """The side the formation is on (the preferred side to pass obstacles); in line with
        the person (behind or ahead) it keeps the side it was on (and ``round_past`` is off)."""
        s = math.sin(alpha_d)
        self.beside = abs(s) >= 0.5
        if self.beside:
            self.s = s

    def build(
        self,
        theta: np.ndarray,
        f: np.ndarray,
        zeta_op: tuple[float, float, float],
        zeta_now: tuple[float, float, float],
        u_h: tuple[float, float],
        obstacles_xy: list[tuple[float, float]],
        du0: np.ndarray,
        motion: np.ndarray | Sequence[Sequence[float]] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows ``G`` (n_rows, 2 Nc) and bounds: ``lo <= G dU + eps_s`` (upper bound +inf).

        ``f = Phi delta + G_affine`` (3 Np,) is the free response; ``du0`` (2 Nc,) the nominal
        increments the linearisation is taken around. ``motion`` (one per obstacle, or None):
        its velocity (vx, vy) [m/s] in the robot frame now and that velocity's standard
        deviation [m/s]; (0, 0, 0) is a static obstacle; an optional fourth entry, nonzero
        for a passer-by (a tracked mover along the heading, taken where it is), gives that
        obstacle ``passer_margin_m`` instead of ``margin_m``
        (:func:`agents.tracking.moving_track_at_points`'s rows).
        """
        cfg = self.cfg
        n = 2 * self.n_c
        rows = np.zeros((self.n_rows, n))
        lo = np.empty(self.n_rows)
        lo.fill(-np.inf)
        moves = motion if motion is not None else np.zeros((len(obstacles_xy), 3))
        if len(moves) != len(obstacles_xy):
            raise ValueError(f"motion has {len(moves)} entries for {len(obstacles_xy)} obstacles")
        dist = [math.hypot(x, y) for x, y in obstacles_xy]
        order = sorted(range(len(obstacles_xy)), key=dist.__getitem__)
        order = [j for j in order if dist[j] < cfg.consider_within_m]
        order = order[: cfg.max_obstacles]
        obs = [obstacles_xy[j] for j in order]
        vel = [moves[j][:3] for j in order]
        passer = cfg.margin_m if cfg.passer_margin_m is None else cfg.passer_margin_m
        r_safe = np.array(
            [
                self.r_robot + (passer if len(moves[j]) > 3 and moves[j][3] else cfg.margin_m)
                for j in order
            ],
            dtype=np.float64,
        )
        if obs:
            # The person's pose in the robot frame now, and predicted with the walk model.
            robot_in_person = robot_pose_from_zeta((0.0, 0.0, 0.0), zeta_now, self.d)
            person0 = relative_pose((0.0, 0.0, 0.0), robot_in_person)
            e0 = theta @ du0 + f
        _rows_kernel(
            theta, f, e0 if obs else f, zeta_op, person0 if obs else (0.0, 0.0, 0.0), u_h,
            np.array(obs, dtype=np.float64).reshape(-1, 2),
            np.array(vel, dtype=np.float64).reshape(-1, 3), du0, self._steps, self.tau,
            self.d, self.s, self.r_person, self.r_robot, cfg.rho_min_m, cfg.max_obstacles,
            r_safe, cfg.uncertainty_sigmas, cfg.max_inflation_m,
            cfg.alongside_m, cfg.squeeze_margin_m, cfg.recover_rate_mps,
            cfg.round_past and self.beside, rows, lo,
        )  # fmt: skip
        return rows, lo, np.full(self.n_rows, np.inf)


@njit(cache=True)
def _rows_kernel(
    theta: np.ndarray,
    f: np.ndarray,
    e0: np.ndarray,
    zeta_op: tuple[float, float, float],
    person0: tuple[float, float, float],
    u_h: tuple[float, float],
    obs: np.ndarray,
    vel: np.ndarray,
    du0: np.ndarray,
    steps: np.ndarray,
    tau: float,
    d: float,
    s_side: float,
    r_person: float,
    r_robot: float,
    rho_min: float,
    max_obstacles: int,
    r_safe0: np.ndarray,
    sigmas: float,
    max_inflation: float,
    alongside: float,
    squeeze: float,
    recover: float,
    round_past: bool,
    rows: np.ndarray,
    lo: np.ndarray,
) -> None:
    """The rows of :meth:`SafetyRows.build`, compiled, into ``rows`` (zeros) and ``lo``
    (-inf): ``obs`` (K, 2) the obstacles in use, nearest first, ``vel`` (K, 3) their velocity
    and its std, ``r_safe0`` (K,) their safety radii before any growth,
    ``e0 = theta @ du0 + f`` (numpy's product, passed in). numpy's products are
    reproduced as numpy rounds them here: the Jacobian's ``(2, 3) @ (3, 2 Nc)`` as an ``fma``
    chain, the 1-D ``@`` as :func:`accompany_gym.compiled.blas_ddot`; tests/test_safety.py
    checks the rows against the Python loop they replaced, bit for bit."""
    n = theta.shape[1]
    n_obs = obs.shape[0]
    jt = np.empty((2, n))
    coeff = np.empty(n)
    k = 0
    for i in steps:
        b = 3 * (i - 1)
        # rho_i >= rho_min
        for c in range(n):
            rows[k, c] = theta[b, c]
        lo[k] = rho_min - zeta_op[0] - f[b]
        k += 1
        if n_obs == 0:  # no obstacle rows in use: they stay zero with no bound
            k += max_obstacles
            continue
        hx, hy, hyaw = unicycle_step(person0[0], person0[1], person0[2], u_h[0], u_h[1], i * tau)
        rho = zeta_op[0] + e0[b]
        alpha = zeta_op[1] + e0[b + 1]
        beta = zeta_op[2] + e0[b + 2]
        phi = hyaw + alpha
        th_r = hyaw - beta
        px = hx + rho * math.cos(phi) - d * math.cos(th_r)
        py = hy + rho * math.sin(phi) - d * math.sin(th_r)
        have_jt = False  # d position / d dU, formed when a row needs it
        tx, ty = math.cos(th_r), math.sin(th_r)  # predicted heading
        lx, ly = -ty, tx  # its left normal
        t_i = i * tau
        for j in range(max_obstacles):
            if j < n_obs:
                qx, qy = obs[j, 0], obs[j, 1]
                vx, vy, sv = vel[j, 0], vel[j, 1], vel[j, 2]
                r_safe = r_safe0[j]
                if vx != 0.0 or vy != 0.0 or sv != 0.0:
                    qx, qy = qx + vx * t_i, qy + vy * t_i
                    r_safe = r_safe0[j] + py_min(sigmas * sv * t_i, max_inflation)
                along = tx * (qx - px) + ty * (qy - py)
                lat = lx * (px - qx) + ly * (py - qy)
                behind = -r_safe - alongside <= along < -r_safe and abs(lat) < r_safe
                beside = -r_safe <= along <= r_safe + alongside
                if not have_jt and (behind or beside):
                    a00, a01, a02 = math.cos(phi), -rho * math.sin(phi), -d * math.sin(th_r)
                    a10, a11, a12 = math.sin(phi), rho * math.cos(phi), d * math.cos(th_r)
                    for c in range(n):
                        t0, t1, t2 = theta[b, c], theta[b + 1, c], theta[b + 2, c]
                        jt[0, c] = fma(a02, t2, fma(a01, t1, a00 * t0))
                        jt[1, c] = fma(a12, t2, fma(a11, t1, a10 * t0))
                    have_jt = True
                if behind:
                    # Passed, and in the robot's lane behind it: do not back into it.
                    for c in range(n):
                        coeff[c] = tx * jt[0, c] + ty * jt[1, c]
                        rows[k, c] = coeff[c]
                    lo[k] = r_safe + along + blas_ddot(coeff, du0)
                elif beside:
                    # Alongside (or about to be): stay to one side of it.
                    side = math.copysign(1.0, lat) if abs(lat) > 0.05 else s_side
                    if side != s_side:
                        # Between obstacle and person: only with room to spare.
                        gap = hypot(qx - hx, qy - hy) - r_person
                        if gap < 2 * r_robot + squeeze:
                            side = s_side
                    nx, ny = side * lx, side * ly
                    if round_past and along < 0.0 and side * lat > 0.0:
                        # Past the point on this side: off the disc round it.
                        dist = hypot(px - qx, py - qy)
                        nx, ny = (px - qx) / dist, (py - qy) / dist
                    for c in range(n):
                        coeff[c] = nx * jt[0, c] + ny * jt[1, c]
                        rows[k, c] = coeff[c]
                    need = r_safe
                    if recover > 0.0:
                        # The robot's clearance now (it is at the origin) on this normal.
                        c_now = -(nx * obs[j, 0] + ny * obs[j, 1])
                        need = py_min(r_safe, py_max(c_now, 0.0) + recover * t_i)
                    lo[k] = need - (nx * (px - qx) + ny * (py - qy)) + blas_ddot(coeff, du0)
            k += 1
