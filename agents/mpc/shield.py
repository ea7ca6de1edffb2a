"""A braking shield on the MPC's command: the last line of the robust variant.

The soft constraints (agents/mpc/safety.py) are linearised around the formation's operating
point, so after a large detour (a big beta, the robot heading across the person's path) their
prediction of rho and of the robot's position is wrong, and the robot can close in on the
person or an obstacle at speed while every row looks satisfied. The shield checks the command
against the *exact* unicycle motion instead:

for a command ``(v, w)`` (already limited to what the drive can reach in one step), the robot
keeps it for one control period and then brakes at ``brake_decel_mps2`` (its turn rate decays
at ``brake_angular_decel_radps2``) until it stops. Along that braking path the axle must stay
``obstacle_margin_m`` clear of every LiDAR return (returns near the tracked person excluded)
and ``person_margin_m`` clear of the person, whose path is predicted with the walk model at
the estimated ``(v_h, w_h)``. The shield keeps the MPC's command if that holds, otherwise the
fastest of a few slower speeds (down to the hardest reachable braking) that does; if none does,
the one that keeps the most clearance. When the robot is already inside a margin, a candidate
only has to not get closer than it is now, so the robot can still move away or along.

When no forward speed down to the hardest braking is safe (an obstacle or a person closing in
on a robot that cannot brake away from them) and the LiDAR sees all round, the shield backs
away instead: the slowest reverse speed, down to ``evade_speed_mps``, whose own braking path
is safe, else the reverse speed that keeps the most clearance if it keeps more than every
forward one (``evade_speed_mps = 0`` turns this off).

A safe command is passed on untouched: the drive limits its acceleration anyway, and
the controller must keep what it asked for. (Handing back the command clipped to one step's
reach fed the feed-forward's noise into the incremental MPC's state: on
``SideBySideLine-v0`` the alpha RMSE of ``mpc-robust`` was 0.050 rad against 0.027 without
the shield.)

Only the speed is changed (the turn rate is the MPC's): braking along the planned arc is
always available, while a turn computed here would fight the MPC the way eqs. 11-13 do.

**The scan's age**: the returns are checked where they are now. A scan is up to a LiDAR
period old (67 ms at 10 Hz under a 30 Hz controller) plus its latency; ``filter`` takes where
the robot was when it was taken (``scan_origin``, from the dead-reckoned path:
:meth:`accompany_gym.perception.PersonTracker.scan_origin`) and moves the returns into the
robot's frame now. Without it the robot stopped on a wall it drove at with a 10 Hz scan.

**Moving obstacles** (``predict_motion``, given ``movers``: the LiDAR tracks of
:mod:`agents.tracking` in the robot frame): a track faster than ``min_moving_speed_mps`` is a
disc moving at its estimated velocity, its returns (within its radius + ``mover_returns_m``
of its centre) are no longer static points, and the braking path must stay clear of the disc
where it will be at each instant, over at least ``motion_horizon_s`` (a robot that has stopped
still stands in the way of a disc that keeps coming), with a radius grown by the track's
velocity uncertainty times the time ahead. A disc closing in on a robot that cannot brake away
makes every forward speed unsafe, and the shield backs away (the branch above).

**The dodge** (``dodge``, given ``movers``): braking is the wrong answer to a disc that would
hit the robot even once it stands. When a tracked disc faster than ``min_moving_speed_mps``,
kept at its velocity, comes within ``dodge_margin_m`` of the robot braked to a standstill
within ``dodge_trigger_s``, the shield steps out of its way: it rolls out commands reached at
the drive's limits, held for ``dodge_horizon_s`` and then braked, against the discs' predicted
positions (each disc anywhere between where it is and where its velocity takes it: it may slow
down or stop), the static returns and the person (walking on as predicted or stopping), and
takes the safe one nearest the MPC's command; if none is safe, the one that keeps the most
clearance when it keeps at least 0.05 m more than braking (else the braking check decides).
Speeds at the MPC's turn rate come first (faster past the disc, or back); a grid of turn rates
(``dodge_turns`` > 1) only when no speed alone is safe, since swerving among walkers who would
have stepped aside loses the person; ``dodge_choice="person"`` instead weighs every speed and
turn rate at once and takes the clear one whose hold ends nearest the person (a disc coming
head-on no longer has the robot back away in front of it while the person walks on). Off by
default and for every registered controller: on
the scene expert it took contacts away in the open and in crowds but cost successes and added
contacts of the robot's own in narrow places (docs/experiments.md, "The shield's dodge").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from accompany_gym.config_base import ConfigBase, ConfigError
from accompany_gym.observation import ScanPoints
from agents.tracking import crossing_slope

#: A disc inside the dodge's margin triggers it by coming at least this much closer [m].
_DODGE_CLOSING_M = 0.02
#: With no clear dodge, the best must keep this much more clearance than braking [m].
_DODGE_GAIN_M = 0.05


@njit(cache=True)
def _static_scores_kernel(
    cands: np.ndarray,
    w0: float,
    h: float,
    n_first: int,
    brake: float,
    brake_w: float,
    px: np.ndarray,
    py: np.ndarray,
    has_person: bool,
    hx: float,
    hy: float,
    hyaw: float,
    vh: float,
    wh: float,
    need_person: float,
    r_robot: float,
    gap: float,
    obstacle_margin_m: float,
    out: np.ndarray,
) -> None:
    """:meth:`BrakingShield.scores` without moving discs, in one compiled loop: the braking
    paths of :meth:`BrakingShield._paths` and the clearances from the returns and the person,
    every operation as numpy's there (the same scores bit for bit, a test). ``need_person``:
    the person margin, or less inside it (the distance now, CPython's ``math.hypot``)."""
    k_n = cands.shape[0]
    v_top = 0.0
    for k in range(k_n):
        a = abs(cands[k])
        if a > v_top or a != a:
            v_top = a
    t_stop = v_top / brake if k_n else 0.0
    n = n_first + math.ceil(t_stop / h) + 1
    first = n_first * h
    t = np.empty(n)
    tb = np.empty(n)
    yaw = np.empty(n)
    w_sum = 0.0
    sign_w = math.copysign(1.0, w0)
    for i in range(n):
        t[i] = h * (i + 1)
        b = t[i] - first
        tb[i] = b if (b > 0.0 or b != b) else 0.0
        wi = abs(w0) - brake_w * tb[i]
        wi = sign_w * (wi if (wi > 0.0 or wi != wi) else 0.0)
        w_sum += wi
        yaw[i] = w_sum * h - wi * h
    cos_y = np.cos(yaw)
    sin_y = np.sin(yaw)
    n_p = px.shape[0]
    need_obs = 0.0
    if n_p:
        d_min = np.inf
        for p in range(n_p):
            dp = math.hypot(px[p], py[p])
            if dp < d_min or dp != dp:
                d_min = dp
        d_now = d_min - r_robot
        need_obs = d_now if d_now < obstacle_margin_m else obstacle_margin_m
    if has_person:
        qx = np.empty(n)
        qy = np.empty(n)
        for i in range(n):
            if abs(wh) > 1e-6:
                yaw_h = hyaw + wh * t[i]
                qx[i] = hx + vh / wh * (math.sin(yaw_h) - math.sin(hyaw))
                qy[i] = hy - vh / wh * (math.cos(yaw_h) - math.cos(hyaw))
            else:
                qx[i] = hx + vh * t[i] * math.cos(hyaw)
                qy[i] = hy + vh * t[i] * math.sin(hyaw)
    for k in range(k_n):
        v0 = cands[k]
        sign_v = 1.0 if v0 > 0.0 else (-1.0 if v0 < 0.0 else (0.0 if v0 == 0.0 else v0))
        x = 0.0
        y = 0.0
        d2_min = np.inf
        dp_min = np.inf
        for i in range(n):
            vi = abs(v0) - brake * tb[i]
            vi = sign_v * (vi if (vi > 0.0 or vi != vi) else 0.0)
            x += vi * cos_y[i] * h
            y += vi * sin_y[i] * h
            for p in range(n_p):
                dx = x - px[p]
                dy = y - py[p]
                d2 = dx * dx + dy * dy
                if d2 < d2_min or d2 != d2:
                    d2_min = d2
            if has_person:
                dh = math.hypot(x - qx[i], y - qy[i])
                if dh < dp_min or dh != dh:
                    dp_min = dh
        score = np.inf
        if n_p:
            score = math.sqrt(d2_min) - r_robot - need_obs
        if has_person:
            sp = dp_min - gap - need_person
            if sp < score or sp != sp:
                score = sp
        out[k] = score


@dataclass(frozen=True)
class ShieldConfig(ConfigBase):
    """Parameters of the braking shield (SI units)."""

    obstacle_margin_m: float = 0.08
    person_margin_m: float = 0.08
    #: Braking the shield plans with; at most the drive's acceleration limit.
    brake_decel_mps2: float = 3.0
    brake_angular_decel_radps2: float = 6.0
    #: Slower speeds tried when the command is not safe (fractions of the way to the hardest
    #: reachable braking).
    candidates: int = 6
    sim_dt_s: float = 0.05
    #: LiDAR returns this close to the tracked person are the person's own [m].
    person_exclusion_m: float = 0.5
    #: Fastest reverse speed the shield backs away at when no forward speed is safe [m/s]
    #: (0: never; only with an all-round LiDAR).
    evade_speed_mps: float = 0.5
    #: Check the braking path against the tracked obstacles' predicted motion (``movers``).
    #: Off by default: it halves the collisions with moving discs that do not avoid the robot
    #: (``SideBySide-v0``) but makes the robot hang back from walkers who would have stepped
    #: aside (crowds lose the person far more often); docs/experiments.md has the figures.
    predict_motion: bool = False
    #: Tracks slower than this are static (their returns count where they are) [m/s].
    min_moving_speed_mps: float = 0.2
    #: With ``predict_motion``: only tracks moving across the robot's heading at least this
    #: steeply [deg] are predicted; those moving along it (oncoming, or the same way) count
    #: where they are (0: every track). The scene MPC's rows do the same
    #: (``SafetyConfig.predict_crossing_deg``).
    predict_crossing_deg: float = 0.0
    #: With ``predict_motion``: the tracks are predicted only while the MPC's plan violates
    #: its own safety rows by more than this (``filter``'s ``plan_slack_m``, the controller's
    #: ``stats.safety_slack``) [m]: a plan that keeps its rows steers round the movers
    #: itself. Below it the tracks count where they are. 0: always.
    predict_above_slack_m: float = 0.0
    #: The predicted discs are checked at least this far ahead, the robot standing once
    #: stopped [s].
    motion_horizon_s: float = 1.0
    #: Returns this far outside a moving track's radius are its own [m].
    mover_returns_m: float = 0.15
    #: A moving disc's radius grows by this times its velocity std times the time ahead.
    mover_std_scale: float = 1.0
    #: Step out of the way of a mover that would hit the robot even if it stopped: when a
    #: tracked disc (``movers``, faster than ``min_moving_speed_mps``), kept at its velocity,
    #: or (``dodge_person``) the person on their predicted walk, comes within
    #: ``dodge_margin_m`` (the person: ``person_margin_m``) of the robot braked to a standstill
    #: within ``dodge_trigger_s``, the shield picks the reachable command whose path over
    #: ``dodge_horizon_s`` (then braking) keeps clear of the movers' predicted discs, the
    #: static returns and the person. Off, also for the scene expert: docs/experiments.md.
    dodge: bool = False
    dodge_trigger_s: float = 0.6
    dodge_horizon_s: float = 1.5
    dodge_margin_m: float = 0.05
    #: The threat must hold this long, step after step, before the robot dodges [s].
    dodge_persist_s: float = 0.0
    #: Only discs moving across the robot's heading at more than this angle threaten (0: all).
    dodge_crossing_deg: float = 0.0
    dodge_person: bool = True
    #: Stand down where a static return (not a track's own, not the person's) is within this
    #: of the robot's surface [m]: along walls and in narrow places (0: never stand down).
    dodge_clear_m: float = 0.0
    #: The dodge's speeds, from ``-evade_speed_mps`` (with an all-round LiDAR; else 0) to the
    #: top speed, at the MPC's turn rate ...
    dodge_speeds: int = 7
    #: ... and, with ``dodge_turns`` > 1, when no speed alone is safe, those speeds times this
    #: many turn rates from -max to +max (1: never turn; swerving among walkers who would have
    #: stepped aside loses the person: docs/experiments.md).
    dodge_turns: int = 1
    #: Which safe dodge to take: ``"command"`` the one nearest the MPC's command (speeds at
    #: its turn rate first, the turn grid only when none is safe); ``"person"`` among every
    #: speed and (with ``dodge_turns`` > 1) turn rate at once, the one whose hold ends nearest
    #: the person walking on as predicted (a companion keeps up with the person, not with
    #: the command it dodges).
    dodge_choice: str = "command"

    def __post_init__(self) -> None:
        for name in (
            "obstacle_margin_m", "person_margin_m", "person_exclusion_m", "evade_speed_mps",
            "min_moving_speed_mps", "motion_horizon_s", "mover_returns_m", "mover_std_scale",
            "dodge_margin_m", "dodge_persist_s", "dodge_clear_m", "predict_above_slack_m",
        ):
            if not getattr(self, name) >= 0.0:
                raise ConfigError(f"ShieldConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        for name in (
            "brake_decel_mps2", "brake_angular_decel_radps2", "sim_dt_s", "dodge_trigger_s",
            "dodge_horizon_s",
        ):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"ShieldConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("predict_crossing_deg", "dodge_crossing_deg"):
            if not 0.0 <= getattr(self, name) < 90.0:
                raise ConfigError(
                    f"ShieldConfig.{name} must be in [0, 90) degrees (0: every track), "
                    f"got {getattr(self, name)!r}"
                )
        if self.dodge_choice not in ("command", "person"):
            raise ConfigError(
                f"ShieldConfig.dodge_choice must be 'command' or 'person', got {self.dodge_choice!r}"
            )
        for name in ("candidates", "dodge_speeds", "dodge_turns"):
            low = 1 if name == "dodge_turns" else 2
            if getattr(self, name) < low:
                raise ConfigError(
                    f"ShieldConfig.{name} must be >= {low}, got {getattr(self, name)!r}"
                )


def _person_walk(
    person_pose: tuple[float, float, float], person_velocity: tuple[float, float], t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Where the person at ``person_pose`` walking on at (v_h, w_h) is at times ``t`` (T,):
    the unicycle's arc (a straight line for |w_h| <= 1e-6)."""
    hx, hy, hyaw = person_pose
    vh, wh = person_velocity
    if abs(wh) > 1e-6:
        yaw = hyaw + wh * t
        return (
            hx + vh / wh * (np.sin(yaw) - math.sin(hyaw)),
            hy - vh / wh * (np.cos(yaw) - math.cos(hyaw)),
        )
    return hx + vh * t * math.cos(hyaw), hy + vh * t * math.sin(hyaw)


def _crossing(vx: np.ndarray, vy: np.ndarray, slope: float) -> np.ndarray:
    """Mask of the velocities (robot frame: x along the heading) with ``|vy| >= slope |vx|``
    (:func:`agents.tracking.crossing_slope`); all of them for slope 0."""
    return np.abs(vy) >= slope * np.abs(vx)


class BrakingShield:
    """See the module docstring.

    Args:
        angles: LiDAR beam angles in the robot frame [rad], (B,).
        max_range_m: the observation's "no return" value.
        robot_radius_m, person_radius_m: body radii.
        ctrl_dt_s: control period.
        max_accel_mps2, max_angular_accel_radps2: the drive's limits (what one step can reach).
    """

    def __init__(
        self,
        cfg: ShieldConfig,
        angles: np.ndarray,
        max_range_m: float,
        robot_radius_m: float,
        person_radius_m: float,
        ctrl_dt_s: float,
        max_accel_mps2: float,
        max_angular_accel_radps2: float,
        mount_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        max_speed_mps: float | None = None,
        max_turn_rate_radps: float | None = None,
    ) -> None:
        if cfg.dodge and (max_speed_mps is None or max_turn_rate_radps is None):
            raise ValueError(
                "ShieldConfig(dodge=True) needs the robot's max_speed_mps and "
                "max_turn_rate_radps (BrakingShield(..., max_speed_mps=, max_turn_rate_radps=))"
            )
        self.cfg = cfg
        self.v_max = max_speed_mps
        self.w_max = max_turn_rate_radps
        self.scan = ScanPoints(angles, max_range_m, mount_pose)
        self.r_robot = robot_radius_m
        self.r_person = person_radius_m
        self.dt = ctrl_dt_s
        self.a = max_accel_mps2
        self.aw = max_angular_accel_radps2
        self.brake = min(cfg.brake_decel_mps2, max_accel_mps2)
        self.brake_w = min(cfg.brake_angular_decel_radps2, max_angular_accel_radps2)
        self._predict_slope = crossing_slope(cfg.predict_crossing_deg)
        self._dodge_slope = crossing_slope(cfg.dodge_crossing_deg)
        self.active = False
        self.activations = 0
        # Backing away needs eyes behind: beams all round (no gap wider than 0.25 rad).
        a = np.sort(np.mod(np.asarray(angles, dtype=np.float64) + mount_pose[2], 2 * math.pi))
        gaps = np.diff(np.concatenate([a, a[:1] + 2 * math.pi])) if len(a) else np.array([7.0])
        self.sees_all_round = bool(np.max(gaps) <= 0.25)
        self.evasions = 0
        self.dodges = 0
        self._threat_steps = 0

    def reset(self) -> None:
        self.active = False
        self.activations = 0
        self.evasions = 0
        self.dodges = 0
        self._threat_steps = 0

    def _paths(
        self, v0: np.ndarray, w0: float, horizon_s: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """Braking paths of the candidate speeds ``v0`` (K,): x and y (K, T), times (T,), at
        least ``horizon_s`` long (the robot standing once stopped), and how many of the T
        instants the braking itself lasts (one past the stop)."""
        c = self.cfg
        h = c.sim_dt_s
        n_first = max(1, round(self.dt / h))
        t_stop = float(np.max(np.abs(v0))) / self.brake if len(v0) else 0.0
        n_brake = n_first + math.ceil(t_stop / h) + 1
        n = max(n_brake, math.ceil(horizon_s / h - 1e-9))
        t = h * np.arange(1, n + 1)
        tb = np.maximum(t - n_first * h, 0.0)  # time spent braking
        v = np.sign(v0)[:, None] * np.maximum(np.abs(v0)[:, None] - self.brake * tb[None, :], 0.0)
        w = math.copysign(1.0, w0) * np.maximum(abs(w0) - self.brake_w * tb, 0.0)
        yaw = np.cumsum(w) * h - w * h  # heading at the start of each sub-step
        x = np.cumsum(v * np.cos(yaw)[None, :] * h, axis=1)
        y = np.cumsum(v * np.sin(yaw)[None, :] * h, axis=1)
        return x, y, t, n_brake

    def scores(
        self,
        cands: np.ndarray,
        w_t: float,
        px: np.ndarray,
        py: np.ndarray,
        person_pose: tuple[float, float, float] | None,
        person_velocity: tuple[float, float],
        movers: np.ndarray | None = None,
    ) -> np.ndarray:
        """Clearance left along each candidate speed's braking path (>= 0: safe), (K,);
        ``px, py`` (P,) the LiDAR returns that count as obstacles, robot frame; ``movers``
        (M, 6) the moving discs (x, y, vx, vy, radius, velocity std), robot frame."""
        c = self.cfg
        moving = movers is not None and len(movers) > 0
        x, y, t, nb = self._paths(cands, w_t, c.motion_horizon_s if moving else 0.0)
        score = np.full(len(cands), np.inf)
        if moving:
            assert movers is not None
            mx, my, mvx, mvy, mr, ms = (movers[:, j] for j in range(6))
            d_now = float(np.min(np.hypot(mx, my) - mr)) - self.r_robot
            need = min(c.obstacle_margin_m, d_now)
            qx = mx[None, :] + mvx[None, :] * t[:, None]  # (T, M): where each disc will be
            qy = my[None, :] + mvy[None, :] * t[:, None]
            grow = mr[None, :] + c.mover_std_scale * ms[None, :] * t[:, None]
            dx = x[:, :, None] - qx[None, :, :]
            dy = y[:, :, None] - qy[None, :, :]
            d = np.min(np.sqrt(dx * dx + dy * dy) - grow[None, :, :], axis=(1, 2)) - self.r_robot
            score = np.minimum(score, d - need)
        # Static returns and the person over the braking path (as without movers).
        x, y, t = x[:, :nb], y[:, :nb], t[:nb]
        if len(px):
            d_now = float(np.min(np.hypot(px, py))) - self.r_robot
            need = min(c.obstacle_margin_m, d_now)
            dx = x[:, :, None] - px[None, None, :]
            dy = y[:, :, None] - py[None, None, :]
            d = np.sqrt(np.min(dx * dx + dy * dy, axis=(1, 2))) - self.r_robot
            score = np.minimum(score, d - need)
        if person_pose is not None:
            hx, hy, _ = person_pose
            qx, qy = _person_walk(person_pose, person_velocity, t)
            gap = self.r_robot + self.r_person
            d_now = math.hypot(hx, hy) - gap
            need = min(c.person_margin_m, d_now)
            dp = np.min(np.hypot(x - qx[None, :], y - qy[None, :]), axis=1) - gap
            score = np.minimum(score, dp - need)
        return score

    def _scores(
        self,
        cands: np.ndarray,
        w_t: float,
        px: np.ndarray,
        py: np.ndarray,
        person_pose: tuple[float, float, float] | None,
        person_velocity: tuple[float, float],
        movers: np.ndarray | None,
    ) -> np.ndarray:
        """:meth:`scores`, compiled when no disc moves (:func:`_static_scores_kernel`, the
        same numbers)."""
        if movers is not None and len(movers):
            return self.scores(cands, w_t, px, py, person_pose, person_velocity, movers)
        c = self.cfg
        h = c.sim_dt_s
        out = np.empty(len(cands))
        if person_pose is None:
            hx = hy = hyaw = vh = wh = need_person = 0.0
        else:
            hx, hy, hyaw = person_pose
            vh, wh = person_velocity
            need_person = min(c.person_margin_m, math.hypot(hx, hy) - (self.r_robot + self.r_person))
        _static_scores_kernel(
            np.ascontiguousarray(cands, dtype=np.float64), float(w_t), h,
            max(1, round(self.dt / h)), self.brake, self.brake_w,
            np.ascontiguousarray(px, dtype=np.float64), np.ascontiguousarray(py, dtype=np.float64),
            person_pose is not None, float(hx), float(hy), float(hyaw), float(vh), float(wh),
            float(need_person), self.r_robot, self.r_robot + self.r_person, c.obstacle_margin_m,
            out,
        )  # fmt: skip
        return out

    def filter(
        self,
        v_cmd: float,
        w_cmd: float,
        v_prev: float,
        w_prev: float,
        ranges: np.ndarray,
        person_pose: tuple[float, float, float] | None,
        person_velocity: tuple[float, float],
        movers: np.ndarray | None = None,
        scan_origin: tuple[float, float, float] | None = None,
        plan_slack_m: float = 0.0,
    ) -> tuple[float, float]:
        """The shielded command; :attr:`active` says whether the speed was changed (a safe
        command is returned as it came). ``movers``: the LiDAR tracks now, robot frame, (M, 6)
        rows (x [m], y [m], vx [m/s], vy [m/s], radius [m], velocity std [m/s]); used with
        ``predict_motion``. ``scan_origin``: where the robot was when ``ranges`` were taken,
        in its frame now (``PersonTracker.scan_origin`` of the scan's age);
        the returns are checked where they are now, not where the robot saw them (None: a
        scan of now). ``plan_slack_m``: how far the plan behind the command violates its
        safety rows (``predict_above_slack_m``; inf: no plan to trust)."""
        c = self.cfg
        v_lo, v_hi = v_prev - self.a * self.dt, v_prev + self.a * self.dt
        v_t = min(max(v_cmd, v_lo), v_hi)
        w_t = min(max(w_cmd, w_prev - self.aw * self.dt), w_prev + self.aw * self.dt)
        r = np.asarray(ranges, dtype=np.float64)
        # Ranges are from where the scan was taken: a return that matters now is at most the
        # robot's displacement since then farther.
        shift = 0.0 if scan_origin is None else math.hypot(scan_origin[0], scan_origin[1])
        person_xy = None if person_pose is None else (person_pose[0], person_pose[1])
        px, py, near = self.scan.points(r, scan_origin, person_xy, c.person_exclusion_m)
        mv = self._moving(movers, plan_slack_m)
        if mv is not None:  # a moving disc's returns are the disc, not static points
            gx = px[:, None] - mv[None, :, 0]
            gy = py[:, None] - mv[None, :, 1]
            reach = (mv[:, 4] + c.mover_returns_m) ** 2
            near &= ~np.any(gx * gx + gy * gy <= reach[None, :], axis=1)
        if c.dodge:
            dodged = self._dodge(
                v_cmd, w_cmd, v_prev, w_prev, px[near], py[near], person_pose, person_velocity,
                None if movers is None else np.asarray(movers, dtype=np.float64).reshape(-1, 6),
            )
            if dodged is not None:
                self.active = True
                self.activations += 1
                self.dodges += 1
                return dodged
        keep = near & (r < self._reach(v_t) + shift)
        ox, oy = px[keep], py[keep]
        # The command itself first: it is kept whenever it is safe, and the other candidates
        # (slower, |v| <= |v_t|, so the same time grid) do not change that choice.
        score = self._scores(np.array([v_t]), w_t, ox, oy, person_pose, person_velocity, mv)
        if score[0] >= 0.0:
            self.active = False
            return float(v_cmd), float(w_cmd)
        stop = min(max(0.0, v_lo), v_hi)  # the hardest reachable braking
        cands = np.linspace(v_t, stop, max(2, c.candidates))
        score = self._scores(cands, w_t, ox, oy, person_pose, person_velocity, mv)
        ok = np.flatnonzero(score >= 0.0)
        if len(ok):
            i = int(ok[0])
        else:
            i = int(np.argmax(score))
            back = max(v_lo, -c.evade_speed_mps)
            if self.sees_all_round and back < stop - 1e-9:
                # Backing away, slowest first, checked against the returns its path can reach.
                rev = np.linspace(stop, back, max(2, c.candidates))[1:]
                keep = near & (r < self._reach(float(back)) + shift)
                s_rev = self._scores(
                    rev, w_t, px[keep], py[keep], person_pose, person_velocity, mv
                )
                ok_rev = np.flatnonzero(s_rev >= 0.0)
                # The slowest safe reverse speed; if none is safe, the one that keeps the
                # most clearance, when it keeps more than any forward speed (a person who
                # walks into a standing robot: backing away beats waiting).
                j = int(ok_rev[0]) if len(ok_rev) else int(np.argmax(s_rev))
                if len(ok_rev) or s_rev[j] > score[i]:
                    self.active = True
                    self.activations += 1
                    self.evasions += 1
                    return float(rev[j]), float(w_t)
        self.active = i != 0
        if not self.active:
            return float(v_cmd), float(w_cmd)
        self.activations += 1
        return float(cands[i]), float(w_t)

    def _dodge(
        self,
        v_cmd: float,
        w_cmd: float,
        v_prev: float,
        w_prev: float,
        px: np.ndarray,
        py: np.ndarray,
        person_pose: tuple[float, float, float] | None,
        person_velocity: tuple[float, float],
        movers: np.ndarray | None,
    ) -> tuple[float, float] | None:
        """The dodge (``ShieldConfig.dodge``): None unless a moving track (or, with
        ``dodge_person``, the person) would reach the robot braked to a standstill within
        ``dodge_trigger_s`` and no static return is within ``dodge_clear_m``; then the
        reachable command towards the best candidate (v, w). ``px, py``: the returns that are
        not the person's, robot frame (the movers' own are dropped here)."""
        c = self.cfg
        assert self.v_max is not None and self.w_max is not None
        m = None
        if movers is not None:
            vx, vy = movers[:, 2], movers[:, 3]
            fast = np.hypot(vx, vy) >= c.min_moving_speed_mps
            fast &= _crossing(vx, vy, self._dodge_slope)
            m = movers[fast]
        if m is None:
            m = np.zeros((0, 6))
        if not len(m) and not (c.dodge_person and person_pose is not None):
            self._threat_steps = 0
            return None
        dt, a, aw = self.dt, self.a, self.aw
        v_lo, v_hi = v_prev - a * dt, v_prev + a * dt
        w_lo, w_hi = w_prev - aw * dt, w_prev + aw * dt
        stop = min(max(0.0, v_lo), v_hi)
        w_t = min(max(w_cmd, w_lo), w_hi)
        # The trigger: the hardest braking, then standing, against the movers kept at their
        # velocity.
        x, y, t, _ = self._paths(np.array([stop]), w_t, c.dodge_trigger_s)
        keep_t = t <= max(c.dodge_trigger_s, t[0]) + 1e-9  # at least the first instant
        threat = False
        if len(m):
            d_stop = self._mover_clearance(x[:, keep_t], y[:, keep_t], t[keep_t], m)
            # A disc already within the margin triggers only by closing in further.
            d_now = float(np.min(np.hypot(m[:, 0], m[:, 1]) - m[:, 4])) - self.r_robot
            threat = bool(d_stop[0] < min(c.dodge_margin_m, d_now - _DODGE_CLOSING_M))
        if not threat and c.dodge_person and person_pose is not None:
            d_p = self._person_clearance(
                x[:, keep_t], y[:, keep_t], t[keep_t], person_pose, person_velocity
            )
            threat = bool(d_p[0] < -_DODGE_CLOSING_M)
        if threat and c.dodge_clear_m > 0.0 and len(px):
            gx = px[:, None] - m[None, :, 0]
            gy = py[:, None] - m[None, :, 1]
            own = np.any(gx * gx + gy * gy <= ((m[:, 4] + c.mover_returns_m) ** 2)[None, :], axis=1)
            d = np.hypot(px[~own], py[~own])
            threat = not (len(d) and float(np.min(d)) - self.r_robot < c.dodge_clear_m)
        if not threat:
            self._threat_steps = 0
            return None
        self._threat_steps += 1
        if self._threat_steps * dt < c.dodge_persist_s - 1e-9:
            return None
        # The grid, and the MPC's own command, each reached at the drive's limits, held over
        # dodge_horizon_s, then braked.
        vs = np.linspace(-c.evade_speed_mps if self.sees_all_round else 0.0, self.v_max, c.dodge_speeds)
        # The speeds first, at the MPC's turn rate; the grid of turn rates only when no speed
        # alone is safe (swerving among walkers who step aside anyway loses the person).
        # (The last of the first stage is standing: what braking gives.)
        stages = [(np.append(vs, (v_cmd, 0.0)), np.full(len(vs) + 2, w_cmd))]
        if c.dodge_turns > 1:
            ws = np.linspace(-self.w_max, self.w_max, c.dodge_turns)
            stages.append((np.repeat(vs, len(ws)), np.tile(ws, len(vs))))
        by_person = c.dodge_choice == "person" and person_pose is not None
        if by_person and len(stages) > 1:  # one stage: every speed and turn rate at once
            # (the grid first: the last candidate stays standing, what braking gives)
            (v0, w0), (v1, w1) = stages
            stages = [(np.concatenate([v1, v0]), np.concatenate([w1, w0]))]
        best, best_score, standing = None, -math.inf, -math.inf
        for k, (vc, wc) in enumerate(stages):
            x, y, t = self._dodge_paths(v_prev, w_prev, vc, wc)
            score = self._dodge_scores(x, y, t, px, py, person_pose, person_velocity, m)
            if k == 0:
                standing = float(score[-1])
            ok = np.flatnonzero(score >= 0.0)
            if len(ok):  # the safe command nearest the MPC's (or ending nearest the person)
                far = ((vc[ok] - v_cmd) / self.v_max) ** 2 + ((wc[ok] - w_cmd) / self.w_max) ** 2
                if by_person:
                    assert person_pose is not None
                    far = self._person_gap_at_hold(
                        x[ok], y[ok], t, person_pose, person_velocity
                    ) + 1e-3 * far
                i = int(ok[int(np.argmin(far))])
                best, best_score = (float(vc[i]), float(wc[i])), math.inf
                break
            i = int(np.argmax(score))
            if score[i] > best_score:
                best, best_score = (float(vc[i]), float(wc[i])), float(score[i])
        assert best is not None
        if best == (v_cmd, w_cmd) or best_score < standing + _DODGE_GAIN_M:
            return None  # the MPC's command, or nothing much better than braking: the shield's
        return min(max(best[0], v_lo), v_hi), min(max(best[1], w_lo), w_hi)

    def _dodge_scores(
        self,
        x: np.ndarray,
        y: np.ndarray,
        t: np.ndarray,
        px: np.ndarray,
        py: np.ndarray,
        person_pose: tuple[float, float, float] | None,
        person_velocity: tuple[float, float],
        m: np.ndarray,
    ) -> np.ndarray:
        """Clearance (K,) left along the dodge paths (K, T) at times t (T,) of
        :meth:`_dodge_paths` from the moving discs ``m`` beyond ``dodge_margin_m``, from the
        static returns (not the discs' own) and from the person beyond their margins (or,
        inside one, beyond the distance now)."""
        c = self.cfg
        score = self._mover_clearance(x, y, t, m, swept=True) - c.dodge_margin_m
        if len(px):
            gx = px[:, None] - m[None, :, 0]
            gy = py[:, None] - m[None, :, 1]
            own = np.any(gx * gx + gy * gy <= ((m[:, 4] + c.mover_returns_m) ** 2)[None, :], axis=1)
            sx, sy = px[~own], py[~own]
            if len(sx):
                d_now = float(np.min(np.hypot(sx, sy))) - self.r_robot
                need = min(c.obstacle_margin_m, d_now)
                dx = x[:, :, None] - sx[None, None, :]
                dy = y[:, :, None] - sy[None, None, :]
                d = np.sqrt(np.min(dx * dx + dy * dy, axis=(1, 2))) - self.r_robot
                score = np.minimum(score, d - need)
        if person_pose is not None:
            # Walking on as predicted, or stopping where they are: clear of both.
            walk = self._person_clearance(x, y, t, person_pose, person_velocity)
            stand = self._person_clearance(x, y, t, person_pose, (0.0, 0.0))
            score = np.minimum(score, np.minimum(walk, stand))
        return score

    def _person_gap_at_hold(
        self,
        x: np.ndarray,
        y: np.ndarray,
        t: np.ndarray,
        person_pose: tuple[float, float, float],
        person_velocity: tuple[float, float],
    ) -> np.ndarray:
        """Distance (K,) from where the dodge paths (K, T) at times t (T,) of
        :meth:`_dodge_paths` are at the end of the hold (``dodge_horizon_s``) to where the
        person walking on at (v_h, w_h) is then [m]."""
        j = min(int(np.searchsorted(t, self.cfg.dodge_horizon_s - 1e-9)), len(t) - 1)
        qx, qy = _person_walk(person_pose, person_velocity, t[j : j + 1])
        return np.hypot(x[:, j] - qx[0], y[:, j] - qy[0])

    def _dodge_paths(
        self, v_prev: float, w_prev: float, vc: np.ndarray, wc: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Paths (K, T) of commands (vc, wc) (K,) reached from (v_prev, w_prev) at the drive's
        limits, held until ``dodge_horizon_s``, then braked to a stop; times (T,)."""
        c = self.cfg
        h = c.sim_dt_s
        n_hold = math.ceil(c.dodge_horizon_s / h - 1e-9)
        v_top = float(np.max(np.abs(vc))) if len(vc) else 0.0
        n = n_hold + math.ceil(max(v_top, abs(v_prev)) / self.brake / h) + 1
        t0 = h * np.arange(n)  # the start of each sub-step
        ramp = np.minimum(t0, c.dodge_horizon_s)[None, :]
        v = v_prev + np.clip(vc[:, None] - v_prev, -self.a * ramp, self.a * ramp)
        w = w_prev + np.clip(wc[:, None] - w_prev, -self.aw * ramp, self.aw * ramp)
        tb = np.maximum(t0 - c.dodge_horizon_s, 0.0)[None, :]
        v = np.sign(v) * np.maximum(np.abs(v) - self.brake * tb, 0.0)
        w = np.sign(w) * np.maximum(np.abs(w) - self.brake_w * tb, 0.0)
        yaw = np.cumsum(w, axis=1) * h - w * h  # heading at the start of each sub-step
        x = np.cumsum(v * np.cos(yaw) * h, axis=1)
        y = np.cumsum(v * np.sin(yaw) * h, axis=1)
        return x, y, t0 + h

    def _mover_clearance(
        self, x: np.ndarray, y: np.ndarray, t: np.ndarray, m: np.ndarray, swept: bool = False
    ) -> np.ndarray:
        """Least surface distance (K,) between paths (K, T) at times t (T,) and the discs
        ``m`` (M, 6) moving at their velocity (inf without discs); ``swept``: at each instant
        the disc may be anywhere between where it is now and where its velocity takes it (it
        may slow down or stop)."""
        if not len(m):
            return np.full(x.shape[0], np.inf)
        ex = m[None, :, 2] * t[:, None]  # (T, M): the way each disc goes by then
        ey = m[None, :, 3] * t[:, None]
        wx = x[:, :, None] - m[None, None, :, 0]  # (K, T, M): from the disc now to the path
        wy = y[:, :, None] - m[None, None, :, 1]
        if swept:
            e2 = np.maximum(ex * ex + ey * ey, 1e-12)
            f = np.clip((wx * ex[None] + wy * ey[None]) / e2[None], 0.0, 1.0)
        else:
            f = 1.0
        dx = wx - f * ex[None]
        dy = wy - f * ey[None]
        d = np.sqrt(dx * dx + dy * dy) - m[None, None, :, 4]
        return np.min(d, axis=(1, 2)) - self.r_robot

    def _person_clearance(
        self,
        x: np.ndarray,
        y: np.ndarray,
        t: np.ndarray,
        person_pose: tuple[float, float, float],
        person_velocity: tuple[float, float],
    ) -> np.ndarray:
        """Clearance (K,) beyond the person margin (or, inside it, beyond the distance now)
        between paths (K, T) and the person walking on at (v_h, w_h)."""
        hx, hy, _ = person_pose
        qx, qy = _person_walk(person_pose, person_velocity, t)
        gap = self.r_robot + self.r_person
        need = min(self.cfg.person_margin_m, math.hypot(hx, hy) - gap)
        return np.min(np.hypot(x - qx[None, :], y - qy[None, :]), axis=1) - gap - need

    def _moving(self, movers: np.ndarray | None, plan_slack_m: float = 0.0) -> np.ndarray | None:
        """The rows of ``movers`` that count as moving (``predict_motion``), or None."""
        if movers is None or not self.cfg.predict_motion or len(movers) == 0:
            return None
        gate = self.cfg.predict_above_slack_m
        if gate > 0.0 and not plan_slack_m > gate:  # the plan keeps its rows: nothing predicted
            return None
        m = np.asarray(movers, dtype=np.float64).reshape(-1, 6)
        fast = np.hypot(m[:, 2], m[:, 3]) >= self.cfg.min_moving_speed_mps
        m = m[fast & _crossing(m[:, 2], m[:, 3], self._predict_slope)]
        return m if len(m) else None

    def _reach(self, v: float) -> float:
        """How far a return can be and still matter to a braking path from speed ``v`` [m]."""
        return (
            abs(v) * self.dt
            + v * v / (2 * self.brake)
            + self.r_robot
            + self.cfg.obstacle_margin_m
            + 0.2
        )
