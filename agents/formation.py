"""The adaptive formation: a supervisor that picks the desired formation from what the robot
senses (the paper's future work), for any controller that regulates to ``(rho_d, alpha_d)``.

Modes (``FormationSupervisor.mode``):

* ``"side"``: beside the person at ``alpha_d`` (the configured side, ``+-|alpha_d|``). When
  the robot's bearing is within ``switch_within_rad`` of the *other* side and nearer it than
  its own by ``switch_margin_rad``, it takes that side (**side switch**), if that side fits.
  Falling back behind the person (bearing near pi, both sides equally far) never switches. A
  side once taken is kept for ``side_hold_s`` (no flapping), unless it stops fitting. On a
  curve whose outer slot moves faster than the robot can drive (``outer_speed_fraction`` of
  its top speed, for ``outer_switch_after_s``) while the inner one does not, it takes the
  inner side (the **slot out of reach**).
* ``"pivot"``: the person turns on the spot (turn rate above ``pivot_turn_rate_radps`` at a
  speed below ``pivot_speed_mps`` for ``pivot_after_s``), e.g. a U-turn. The slot then
  sweeps round them faster than any partner walks; a human partner stands and lets the person turn, and so does the
  robot. When the turn ends (below half that rate) it goes on on the side it is nearer: after
  a reversal, the other one.
* ``"single-file"``: the side slot does not fit: over the next ``lookahead_s`` of the
  person's predicted walk, a LiDAR return lies within the robot's radius + ``fit_margin_m``
  of the line from the person to their slot (a doorway, a corridor narrower than the pair,
  a wall or a parked obstacle beside them; people walking by count only in a confined place,
  ``static_filter``). If the other side fits, the robot takes that side
  instead; if neither has for ``blocked_after_s``, it falls in behind the person (alpha = pi,
  the controller following their footsteps), and rejoins
  beside them (the configured side first) once a side has fitted for ``rejoin_after_s``
  (the person is out of the narrow place) and the robot can get there: itself
  ``rejoin_clear_m`` clear of every return, the straight line to that slot clear, and the
  slot clear of the LiDAR's moving tracks walked on at their velocity for
  ``rejoin_movers_s`` (someone coming the other way down a corridor). While it waits it
  closes up behind the person (``rejoin_follow_distance_m``) and steps out of their
  footsteps towards that side (``rejoin_step_out_m``), and the side it rejoins swings out
  at ``rejoin_turn_rate_radps``.
* **cut off** (still ``"single-file"``, with ``FormationSupervisor.cut_off`` set and a
  ``"cut-off"`` event): beside the person, a return (any: a box or a pillar in the open,
  which the slot test leaves to the MPC; with ``cutoff_persisted_only``, only those that
  persisted, not a passer-by) has lain on the straight line from the robot to its
  slot for ``cutoff_after_s`` while the robot has fallen more than ``cutoff_margin_m``
  behind (rho > rho_d + that). The MPC sees only its horizon and pressed against the
  obstacle while the person walked away; now the robot steers along a path planned round
  every return to the person (:meth:`AdaptiveFormation.detour`, ``agents/planning.py``) at
  the follow speed (the person's speed away from it), and goes back to its own side as soon
  as it has caught up (rho within half the margin) or the line to the slot is clear of every
  return and the side has fitted for ``rejoin_after_s``.
* ``"standstill"``: the person has stood (speed below ``stop_speed_mps``) for
  ``stop_after_s``. The person walking again (above ``walk_speed_mps``) ends it, on the side
  the robot is nearer then.

In a pivot or a standstill the controller holds still where it is while it is at a
comfortable distance (``|rho - rho_d| <= hold_band_m``), turning on the spot to face the way
the person faces, so a person who turns on the spot is not orbited; outside the band it closes in (or backs off) towards the side slot with the
person taken as standing.

Every decision is kept in ``events`` (step, mode, alpha_d) and the current one in ``mode`` /
``alpha_d``, so an evaluation can judge the formation against the side that was chosen.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from accompany_gym.compiled import hypot
from accompany_gym.config_base import ConfigBase, ConfigError, _positive
from accompany_gym.geometry import unicycle_step, world_to_body, wrap_angle
from accompany_gym.observation import EmtmPose
from agents.planning import min_dist2, min_dist2_each, plan_path, segment_clear, waypoint
from agents.tracking import tracks_in_robot_frame


@dataclass(frozen=True)
class FormationConfig(ConfigBase):
    """The supervisor's thresholds (SI units)."""

    switch_sides: bool = True
    #: Turning on the spot: faster than this [rad/s] ...
    pivot_turn_rate_radps: float = 1.2
    #: ... while slower than this [m/s] ...
    pivot_speed_mps: float = 0.6
    #: ... for this long (a swerve round a bystander is no pivot) [s].
    pivot_after_s: float = 0.2
    #: A side once taken is kept at least this long, unless it stops fitting [s].
    side_hold_s: float = 2.0
    #: Switch when the other side's bearing error is smaller than this [rad] ...
    switch_within_rad: float = 0.9
    #: ... and smaller than the own side's by at least this [rad] (hysteresis).
    switch_margin_rad: float = 0.6
    #: The slot out of reach: on a curve the outer slot moves faster than the person (its
    #: speed ``hypot(v_h - w_h rho_d sin alpha_d, w_h rho_d cos alpha_d)``); when it has stayed
    #: above ``outer_speed_fraction`` of the robot's top speed for ``outer_switch_after_s``
    #: while the other slot's is not, the robot takes the other (inner) side, if it fits and
    #: the side has been held ``side_hold_s``. Without it a robot that fell behind outside a
    #: curve hardly caught up with a brisk walker (it gains only its top speed minus theirs;
    #: ``SideBySide-v0``'s walkers reach 1.6 m/s, the robot 1.5). 0: never (nor when the
    #: supervisor is not told the robot's top speed) [s].
    outer_switch_after_s: float = 2.0
    outer_speed_fraction: float = 1.1
    standstill: bool = True
    stop_speed_mps: float = 0.15
    stop_after_s: float = 0.5
    walk_speed_mps: float = 0.3
    single_file: bool = True
    #: How far ahead the slot must fit [s], sampled every ``fit_step_s`` [s] ...
    lookahead_s: float = 1.5
    fit_step_s: float = 0.25
    #: ... with this clearance beyond the robot's radius [m].
    fit_margin_m: float = 0.1
    #: Only static structure narrows the way: a LiDAR cluster counts for the slot test when at
    #: least ``static_share`` of its returns lie within ``static_radius_m`` of a return of the
    #: scan ``static_after_s`` earlier (odometry frame). A wall persists; a person walking by
    #: does not (a walker slower than static_radius_m / static_after_s counts as structure).
    static_filter: bool = True
    static_after_s: float = 0.5
    static_radius_m: float = 0.15
    static_share: float = 0.2
    #: ... and spans at least this much (its bounding box's diagonal) [m]: a wall, not a
    #: pillar or a box in the open, which the controller steps round beside the person
    #: (0: every static cluster).
    structure_min_extent_m: float = 1.5
    #: Neighbouring clusters (scan order) nearer than this are one piece for that span: a
    #: wall the beams hit sparsely breaks into clusters, a gap the robot fits through does
    #: not join [m].
    structure_link_m: float = 0.7
    #: Where static structure lies within this of the line from the person to the slot (a
    #: corridor, a doorway), people walking by count too: there they cannot be passed
    #: beside the pair [m].
    confined_m: float = 1.5
    #: Single file starts when neither side has fitted for this long (a bystander crossing
    #: the slot is not a doorway) [s].
    blocked_after_s: float = 0.2
    #: A side that has fitted this long ends single file [s] ...
    rejoin_after_s: float = 0.5
    #: ... with the robot itself this far (surface to surface) from every return: out of
    #: the narrow place, not still in its door frame [m].
    rejoin_clear_m: float = 0.5
    #: Before it rejoins, the slot must also stay clear of the LiDAR's moving tracks (each
    #: walked on at its velocity, faster than ``mover_min_speed_mps``) for this long [s]:
    #: someone coming the other way down a corridor would push it back into single file
    #: (0: movers count only where they are now).
    rejoin_movers_s: float = 3.0
    mover_min_speed_mps: float = 0.3
    #: What the rejoin timer counts: "fits", the steps a side has fitted (whether the robot
    #: can get there is asked when the time is up, and every step after: the wait for the
    #: person to be out of the narrow place overlaps the robot's own way out of it); "free",
    #: only the steps it fitted *and* the robot could get there (the rule before 2026-12-21,
    #: kept for the bundles trained with it: the two wait in turn, 0.5 s longer in the doorway).
    rejoin_timer: str = "fits"
    #: While a side fits again (the person is out), the robot, still in their footsteps,
    #: closes up to this distance behind them at ``rejoin_follow_gain_per_s``, so that it
    #: rejoins from nearer (0: it keeps ``follow_distance_m``) [m] ...
    rejoin_follow_distance_m: float = 0.6
    rejoin_follow_gain_per_s: float = 3.0
    #: ... and steps out towards the side it will rejoin: its pursuit point moved this far
    #: sideways where the returns leave room (0: straight behind; in a corridor the person
    #: walks close to the wall, and a robot in their footsteps is never clear of it) [m].
    rejoin_step_out_m: float = 0.4
    #: ... and out of single file the regulated side swings from behind the person to the
    #: side at this rate (0: ``side_change_rate_radps``; at that rate the slot the MPC
    #: regulates to starts behind the closed-up robot, which brakes for it) [rad/s].
    rejoin_turn_rate_radps: float = 10.0
    #: Cut off from the slot: beside the person, when the straight line from the robot to
    #: its slot passes within its radius + ``fit_margin_m`` of any return (a box or a pillar
    #: in the open too, which the slot test leaves to the MPC) while the robot is more than
    #: ``cutoff_margin_m`` farther from the person than ``rho_d``, for this long, it falls in
    #: behind them (single file: the way the person walked is clear) and rejoins as after a
    #: narrow place, the line to the slot then clear of every return. Without it the MPC,
    #: which sees only its horizon, pressed against the obstacle while the person walked away
    #: (0: never) [s].
    cutoff_after_s: float = 0.5
    cutoff_margin_m: float = 0.3
    #: Only returns that persisted count for the cut-off (within ``static_radius_m`` of a
    #: return of the scan ``static_after_s`` earlier, odometry frame; needs ``static_filter``):
    #: a bystander walking across the line to the slot does not cut the robot off, a box does.
    #: Off: on 100 seeds of the bystander scenes it gave back 11 successes and lost 9 more
    #: people (docs/results.md ``scene-persist-100``); a person lost is the worse failure.
    cutoff_persisted_only: bool = False
    #: The line must also be blocked from where the robot will be this long ahead (straight
    #: on at its odometry's speed and turn rate) to where the slot will be (the person walked
    #: on at their velocity) [s], while the robot drives at least half the person's speed: a
    #: robot driving past a pillar beside the person is not cut off by it, one held at a box
    #: is (0: the line now only, the rule before 2026-12-24; docs/experiments.md, "Passing a
    #: pillar").
    cutoff_lookahead_s: float = 1.0
    #: Cut off, the robot steers along a path planned round every return
    #: (agents/planning.py) with this clearance beyond its radius [m], to the farthest point
    #: of it in a straight line within ``detour_reach_m`` [m].
    detour_clearance_m: float = 0.12
    detour_reach_m: float = 1.5
    #: In single file the robot follows the person's path (pure pursuit, this far along it
    #: from the robot's nearest point of it [m]) ...
    follow_lookahead_m: float = 0.8
    #: ... the nearest point sought only on the last this much of the path before the person
    #: [m] (a path that looped back past the robot, as after a side switch, must not send it
    #: after the loop's older part, away from the person; 0: the whole path kept) ...
    follow_path_m: float = 4.0
    #: ... keeping its controlled point this far from the person [m] ...
    follow_distance_m: float = 1.0
    #: ... and only at least this far [m] (nearer, the MPC regulates to the slot behind them,
    #: with its rho >= rho_min constraints).
    follow_min_distance_m: float = 0.6
    #: ... by a speed correction of this gain [1/s], its pursuit point kept this far from
    #: every return (surface to surface) [m].
    follow_gain_per_s: float = 1.0
    follow_clearance_m: float = 0.15
    #: The controller turns its regulated alpha_d to a new side at this rate [rad/s],
    #: starting from the robot's bearing.
    side_change_rate_radps: float = 1.5
    #: When the person estimate is lost (the EMTM out of range or occluded), walk on beside
    #: where the person is predicted to be (straight on from their last estimate, at their
    #: last speed) for up to this long, until the estimate returns [s]; 0: stop at once.
    reacquire_s: float = 6.0
    #: In a pivot or standstill, hold still while |rho - rho_d| is within this [m] ...
    hold_band_m: float = 0.35
    #: ... turning on the spot to face the person's way at this gain [1/s].
    hold_turn_gain_per_s: float = 2.0

    @property
    def uses_movers(self) -> bool:
        """Whether the supervisor reads the LiDAR's tracks (it needs a tracker)."""
        return self.rejoin_movers_s > 0.0

    def __post_init__(self) -> None:
        _positive(
            self, "pivot_turn_rate_radps", "pivot_speed_mps", "pivot_after_s", "side_hold_s",
            "switch_within_rad",
            "switch_margin_rad", "stop_speed_mps", "stop_after_s",
            "walk_speed_mps", "hold_band_m", "hold_turn_gain_per_s", "lookahead_s", "fit_step_s",
            "rejoin_after_s", "blocked_after_s", "side_change_rate_radps", "follow_lookahead_m", "follow_distance_m", "follow_min_distance_m",
            "follow_gain_per_s", "static_after_s", "static_radius_m", "static_share", "confined_m",
            "rejoin_follow_gain_per_s", "detour_reach_m", "outer_speed_fraction",
        )
        if self.rejoin_timer not in REJOIN_TIMERS:
            raise ConfigError(
                f"FormationConfig.rejoin_timer is one of {', '.join(REJOIN_TIMERS)}; "
                f"got {self.rejoin_timer!r}"
            )
        if self.static_share > 1.0:
            raise ConfigError(
                f"FormationConfig.static_share is a share of a cluster's returns, in (0, 1]; "
                f"got {self.static_share}"
            )
        for name in (
            "fit_margin_m", "rejoin_clear_m", "follow_clearance_m", "structure_min_extent_m",
            "structure_link_m", "reacquire_s", "rejoin_follow_distance_m", "rejoin_turn_rate_radps",
            "rejoin_movers_s", "mover_min_speed_mps", "rejoin_step_out_m", "cutoff_after_s",
            "cutoff_margin_m", "detour_clearance_m", "outer_switch_after_s", "cutoff_lookahead_s",
            "follow_path_m",
        ):
            if getattr(self, name) < 0:
                raise ConfigError(f"FormationConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.walk_speed_mps < self.stop_speed_mps:
            raise ConfigError(
                f"FormationConfig.walk_speed_mps ({self.walk_speed_mps}) must be >= "
                f"stop_speed_mps ({self.stop_speed_mps}): the person must walk faster to end a "
                "standstill than to start one"
            )


class LostPersonPredictor:
    """Where the person is taken to be while their estimate is lost (the EMTM out of range
    or occluded), for up to ``reacquire_s`` [s] after the last estimate. The scene expert walks
    on beside this person, and its learners' features read the same prediction (one
    definition for both).

    With ``scan`` (a :class:`agents.tracking.PersonScanTracker`, fed every step through
    :meth:`observe_scan`) the person is followed in the LiDAR scan: where its filter was
    tracking them when the EMTM lost them, the prediction is the filter's (position, and the
    heading and speed of its velocity). Otherwise, or without a LiDAR: straight on from the
    last estimate, at its forward speed (never backwards).

    Call :meth:`seen` on every step with a valid estimate and :meth:`predict` on a step
    without; times are the caller's step clock [s].
    """

    #: The scan filter must have seen the person this close to the last estimate [s].
    SCAN_FRESH_S = 0.5
    #: Slower than this, the scan's velocity tells no heading: the last estimate's is kept.
    MIN_SCAN_SPEED_MPS = 0.2

    def __init__(self, reacquire_s: float, scan: Any = None) -> None:
        if not (reacquire_s >= 0.0 and math.isfinite(reacquire_s)):
            raise ConfigError(f"reacquire_s must be a finite time >= 0 [s], got {reacquire_s!r}")
        self.reacquire_s = float(reacquire_s)
        self.scan = scan
        self.reset()

    def reset(self) -> None:
        #: (time [s], person pose (odometry frame), forward speed [m/s]) of the last estimate.
        self.last: tuple[float, tuple[float, float, float], float] | None = None
        if self.scan is not None:
            self.scan.reset()

    def config_key(self) -> tuple[Any, ...]:
        """Everything that fixes the predictions: two predictors with equal keys fed the same
        calls predict the same person (so one can serve both the expert and its features)."""
        return (self.reacquire_s, None if self.scan is None else self.scan.config_key())

    def seen(self, t_s: float, pose_odom: tuple[float, float, float], v_mps: float) -> None:
        self.last = (t_s, pose_odom, v_mps)

    def observe_scan(
        self,
        t_s: float,
        ranges: np.ndarray,
        robot_pose_odom: tuple[float, float, float],
        person_pose_odom: tuple[float, float, float] | None,
    ) -> None:
        """Every step (before :meth:`seen` / :meth:`predict`): the LiDAR scan, the robot's
        odometry pose and the person's estimated pose (None: lost)."""
        if self.scan is not None:
            person = None if person_pose_odom is None else (person_pose_odom[0], person_pose_odom[1])
            self.scan.update(t_s, ranges, robot_pose_odom, person)

    def lost_for_s(self, t_s: float) -> float:
        """How long the estimate has been lost at ``t_s`` (inf: never seen)."""
        return math.inf if self.last is None else t_s - self.last[0]

    def predict(
        self, t_s: float
    ) -> tuple[tuple[float, float, float], tuple[float, float]] | None:
        """The predicted pose (odometry frame) and velocity (v, w) at ``t_s``; None when the
        person was never seen or was lost longer than ``reacquire_s`` (the robot then brakes
        to a stop)."""
        if self.last is None:
            return None
        t_seen, (hx, hy, hyaw), v_h = self.last
        lost_s = t_s - t_seen
        if lost_s > self.reacquire_s:
            return None
        scan = self.scan
        if scan is not None and scan.last_hit_s >= t_seen - self.SCAN_FRESH_S:
            state = scan.state(t_s)
            if state is not None:
                x, y, vx, vy = state
                speed = math.hypot(vx, vy)
                if speed >= self.MIN_SCAN_SPEED_MPS:
                    return (x, y, math.atan2(vy, vx)), (speed, 0.0)
                return (x, y, hyaw), (0.0, 0.0)
        v = max(v_h, 0.0)
        pose = (hx + v * lost_s * math.cos(hyaw), hy + v * lost_s * math.sin(hyaw), hyaw)
        return pose, (v, 0.0)


def slot_fits(
    points_xy: np.ndarray,
    person_pose: tuple[float, float, float],
    u_h: tuple[float, float],
    rho_d_m: float,
    alpha_d_rad: float,
    clearance_m: float,
    times_s: np.ndarray,
) -> bool:
    """Whether the slot at ``(rho_d, alpha_d)`` stays clear while the person walks on at
    ``u_h`` (constant, the walk model) for ``times_s``: no point of ``points_xy`` (N, 2)
    within ``clearance_m`` of the segment from the person to the slot at any of those times.
    All positions in one frame (the robot's)."""
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return True
    hx, hy, ex, ey = _slot_segments(person_pose, u_h, rho_d_m, alpha_d_rad, times_s)
    # Distance of every point to every segment (T, N).
    wx = pts[None, :, 0] - hx[:, None]
    wy = pts[None, :, 1] - hy[:, None]
    d2 = min_dist2(wx, wy, ex[:, None], ey[:, None], rho_d_m * rho_d_m)
    return d2 > clearance_m * clearance_m


def movers_clear(
    movers: np.ndarray,
    person_pose: tuple[float, float, float],
    u_h: tuple[float, float],
    rho_d_m: float,
    alpha_d_rad: float,
    clearance_m: float,
    times_s: np.ndarray,
    min_speed_mps: float = 0.0,
) -> bool:
    """Whether the slot at ``(rho_d, alpha_d)`` stays clear of moving targets while the
    person walks on at ``u_h`` for ``times_s``: each row of ``movers`` (N, >= 5: x, y, vx, vy,
    radius, as :func:`agents.tracking.tracks_in_robot_frame` gives them) walked on at its
    velocity, its surface farther than ``clearance_m`` from the segment from the person to
    the slot at every one of those times. Rows slower than ``min_speed_mps`` are left out
    (standing things are in the scan's returns). All positions in the robot frame."""
    m = np.asarray(movers, dtype=np.float64)
    if m.size == 0:
        return True
    m = m.reshape(len(m), -1)
    m = m[np.hypot(m[:, 2], m[:, 3]) > min_speed_mps]
    if len(m) == 0:
        return True
    t = np.asarray(times_s, dtype=np.float64)
    hx, hy, ex, ey = _slot_segments(person_pose, u_h, rho_d_m, alpha_d_rad, t)
    # Each mover where it will be at each time, against that time's segment (T, N).
    wx = m[None, :, 0] + m[None, :, 2] * t[:, None] - hx[:, None]
    wy = m[None, :, 1] + m[None, :, 3] * t[:, None] - hy[:, None]
    d2 = min_dist2_each(wx, wy, ex[:, None], ey[:, None], rho_d_m * rho_d_m)
    reach = clearance_m + m[None, :, 4]
    return bool(np.all(d2 > reach * reach))


def _slot_segments(
    person_pose: tuple[float, float, float],
    u_h: tuple[float, float],
    rho_d_m: float,
    alpha_d_rad: float,
    times_s: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The person's predicted positions (walk model: constant ``u_h``) at ``times_s`` and the
    vectors from them to the slot at ``(rho_d, alpha_d)``: (hx, hy, ex, ey), each (T,)."""
    x0, y0, th0 = person_pose
    v, w = u_h
    t = np.asarray(times_s, dtype=np.float64)
    th = th0 + w * t
    if abs(w) < 1e-9:
        hx, hy = x0 + v * math.cos(th0) * t, y0 + v * math.sin(th0) * t
    else:
        hx = x0 + v / w * (np.sin(th) - math.sin(th0))
        hy = y0 - v / w * (np.cos(th) - math.cos(th0))
    ex, ey = rho_d_m * np.cos(th + alpha_d_rad), rho_d_m * np.sin(th + alpha_d_rad)
    return hx, hy, ex, ey


#: Steering to a planned waypoint, the arc there must keep the robot's radius + this from
#: every return (the braking shield's default ``obstacle_margin_m``; the controller passes its
#: shield's own) [m]; where it does not, the robot turns on the
#: spot while the waypoint is more than 0.6 rad off its heading and drives at full speed only
#: facing it.
_ARC_MARGIN_M = 0.08
#: A waypoint behind the robot and this near it is backed to, at most this fast.
_REVERSE_WITHIN_M = 0.8
_REVERSE_SPEED_MPS = 0.5
_DETOUR_COS = math.cos(0.6)
#: ... turning to it at this gain on its bearing [1/s].
_DETOUR_TURN_GAIN_PER_S = 3.0

#: The values of ``FormationConfig.rejoin_timer``.
REJOIN_TIMERS = ("fits", "free")

#: The rejoin as it was before these fields existed (2026-12-21): a bundle whose stored
#: formation lacks them gets these, so its features are computed as when it was trained.
REJOIN_BEFORE_2026_12_21 = {
    "rejoin_timer": "free",
    "rejoin_follow_distance_m": 0.0,
    "rejoin_follow_gain_per_s": 1.0,
    "rejoin_turn_rate_radps": 0.0,
    "rejoin_movers_s": 0.0,
    "rejoin_step_out_m": 0.0,
}


#: The cut-off from the slot did not exist before 2026-12-22: a bundle whose stored formation
#: lacks it gets it off (its features are computed as when it was trained).
CUTOFF_BEFORE_2026_12_22 = {"cutoff_after_s": 0.0}

#: Nor the switch to the inner side when the outer slot is out of reach (2026-12-22).
OUTER_BEFORE_2026_12_22 = {"outer_switch_after_s": 0.0}

#: Nor the cut-off's look-ahead (2026-12-24).
LOOKAHEAD_BEFORE_2026_12_24 = {"cutoff_lookahead_s": 0.0}

#: Every formation field a bundle's stored formation may lack, as it behaved before it.
FORMATION_BEFORE = {
    **REJOIN_BEFORE_2026_12_21, **CUTOFF_BEFORE_2026_12_22, **OUTER_BEFORE_2026_12_22,
    **LOOKAHEAD_BEFORE_2026_12_24,
}


@dataclass(frozen=True)
class FormationDecision:
    """The formation for this step: its mode, the desired side, and whether to hold still."""

    mode: str  # "side", "single-file", "pivot" or "standstill"
    alpha_d_rad: float
    hold: bool  # standstill and inside the hold band: stop where it is
    #: In single file with a side fitting again: close up before rejoining ...
    closing: bool = False
    #: ... towards this side (its alpha_d [rad]; 0: none).
    closing_side_rad: float = 0.0


class FormationSupervisor:
    """Picks the desired formation each control step (see the module docstring).

    Args:
        cfg: thresholds.
        rho_d_m, alpha_d_rad: the configured formation (the side it starts on).
        ctrl_dt_s: the control period (for the standstill timer).
    """

    def __init__(
        self,
        cfg: FormationConfig,
        rho_d_m: float,
        alpha_d_rad: float,
        ctrl_dt_s: float,
        robot_radius_m: float = 0.25,
        max_speed_mps: float = math.inf,
    ) -> None:
        if not 0.0 < abs(alpha_d_rad) < math.pi:
            raise ConfigError(
                f"the supervisor switches between beside-left and beside-right; alpha_d_rad "
                f"must be strictly between -pi and pi and nonzero, got {alpha_d_rad}"
            )
        self.cfg = cfg
        self.rho_d = rho_d_m
        self.alpha_home = alpha_d_rad
        #: Steps below the stop speed that make a standstill (counted, not summed in float).
        self.stop_steps = max(1, math.ceil(cfg.stop_after_s / ctrl_dt_s - 1e-9))
        self.rejoin_steps = max(1, math.ceil(cfg.rejoin_after_s / ctrl_dt_s - 1e-9))
        self.pivot_steps = max(1, math.ceil(cfg.pivot_after_s / ctrl_dt_s - 1e-9))
        self.blocked_steps = max(1, math.ceil(cfg.blocked_after_s / ctrl_dt_s - 1e-9))
        self.cutoff_steps = (
            max(1, math.ceil(cfg.cutoff_after_s / ctrl_dt_s - 1e-9)) if cfg.cutoff_after_s > 0 else 0
        )
        self.hold_side_steps = max(1, math.ceil(cfg.side_hold_s / ctrl_dt_s - 1e-9))
        #: Steps the own slot must stay out of reach before a switch (0: never).
        self.outer_steps = (
            max(1, math.ceil(cfg.outer_switch_after_s / ctrl_dt_s - 1e-9))
            if cfg.outer_switch_after_s > 0 and math.isfinite(max_speed_mps)
            else 0
        )
        self.max_speed_mps = max_speed_mps
        self.clearance_m = robot_radius_m + cfg.fit_margin_m
        self.robot_radius_m = robot_radius_m
        n = max(1, round(cfg.lookahead_s / cfg.fit_step_s))
        self.fit_times_s = cfg.fit_step_s * np.arange(n + 1)
        #: The times the slot must stay clear of moving tracks before a rejoin (None: off).
        self.mover_times_s = (
            cfg.fit_step_s * np.arange(math.ceil(cfg.rejoin_movers_s / cfg.fit_step_s - 1e-9) + 1)
            if cfg.uses_movers
            else None
        )
        self.reset()

    def reset(self) -> None:
        self.alpha_d = self.alpha_home
        self.mode = "side"
        self._slow_steps = 0
        self._fit_steps = 0
        self._turn_steps = 0
        self._blocked = 0
        self._outer = 0
        self._cut = 0
        #: The single file now was entered cut off from the slot (not for a narrow place).
        self.cut_off = False
        self.cutoffs = 0
        self._rho = self.rho_d
        self._last_switch = -(10**9)
        self._side_before = self.alpha_home  # the side single file left
        self.steps = 0
        self.switches = 0
        self.events: list[tuple[int, str, float]] = []
        self._near: np.ndarray = np.zeros((0, 2))
        self._movers: np.ndarray | None = None
        self._twist: tuple[float, float] | None = None
        self._persisted: np.ndarray | None = None
        self._fitting_side = 0.0

    def update(
        self,
        zeta: tuple[float, float, float],
        u_h: tuple[float, float],
        points_xy: np.ndarray | None = None,
        person_pose: tuple[float, float, float] | None = None,
        near_xy: np.ndarray | None = None,
        movers: np.ndarray | None = None,
        persisted_xy: np.ndarray | None = None,
        robot_twist: tuple[float, float] | None = None,
    ) -> FormationDecision:
        """One control step with the estimated ``zeta`` and person velocity ``u_h``; with the
        LiDAR's returns ``points_xy`` (N, 2) and the person's pose, both in the robot frame,
        it also judges whether the slot fits (single file). ``near_xy``: every return, for
        the robot's own clearance before it rejoins (None: ``points_xy``; a door jamb seen
        from inside the door is too short to be structure, yet the robot is not out).
        ``movers``: the LiDAR's tracks in the robot frame ((N, 6) rows of
        :func:`agents.tracking.tracks_in_robot_frame`), for ``rejoin_movers_s``.
        ``persisted_xy``: the returns that persisted (:attr:`StaticReturns.persisted`), for
        ``cutoff_persisted_only`` (None: every return counts). ``robot_twist``: the robot's
        (v, w) from its odometry, for ``cutoff_lookahead_s`` (None: the line now only)."""
        c = self.cfg
        self._movers = movers
        self._twist = robot_twist
        self._persisted = persisted_xy
        self.steps += 1
        v_h = abs(u_h[0])
        rho, alpha = zeta[0], zeta[1]
        mode = self.mode
        if c.standstill:
            self._slow_steps = self._slow_steps + 1 if v_h < c.stop_speed_mps else 0
        turning = abs(u_h[1]) >= c.pivot_turn_rate_radps and v_h < c.pivot_speed_mps
        self._turn_steps = self._turn_steps + 1 if turning else 0
        pivoting = c.switch_sides and self._turn_steps >= self.pivot_steps
        walking = mode in ("side", "single-file")
        if walking:
            if pivoting:
                mode = "pivot"
            elif c.standstill and self._slow_steps >= self.stop_steps:
                mode = "standstill"
        elif mode == "pivot" and abs(u_h[1]) < 0.5 * c.pivot_turn_rate_radps:
            mode = "side"
            self._pick_nearer_side(alpha)  # the turn is over: the side it is on now
        elif mode == "standstill" and v_h > c.walk_speed_mps:
            mode = "side"
            self._pick_nearer_side(alpha)  # walking on: the side it is on now
        if mode != self.mode and self.mode == "single-file" and mode != "side":
            self.alpha_d = self._side_before  # a stop in single file: beside again after it
        room = c.single_file and points_xy is not None and person_pose is not None
        pts = np.asarray(points_xy, dtype=np.float64) if room else np.zeros((0, 2))
        if room:
            assert person_pose is not None
            self._near = pts if near_xy is None else np.asarray(near_xy, dtype=np.float64)
            self._rho = rho
            mode = self._room(mode, pts, person_pose, u_h)
        settled = self.steps - self._last_switch >= self.hold_side_steps
        outer = self._out_of_reach(mode, u_h)
        if mode == "side" and c.switch_sides and settled:
            own = abs(wrap_angle(alpha - self.alpha_d))
            other = abs(wrap_angle(alpha + self.alpha_d))
            if (
                (other < c.switch_within_rad and other < own - c.switch_margin_rad) or outer
            ) and (not room or self.fits(pts, person_pose, u_h, -self.alpha_d)):  # type: ignore[arg-type]
                self._set_side(-self.alpha_d)
                self._outer = 0
        if mode != self.mode:
            self.mode = mode
            self.events.append((self.steps, mode, self.alpha_d))
        hold = mode in ("pivot", "standstill") and abs(rho - self.rho_d) <= c.hold_band_m
        closing = mode == "single-file" and self._fit_steps > 0
        side = self._fitting_side if closing else 0.0
        return FormationDecision(mode, self.alpha_d, hold, closing, side)

    def _out_of_reach(self, mode: str, u_h: tuple[float, float]) -> bool:
        """``outer_switch_after_s``: the own slot has moved faster than the robot can drive,
        and the other not, for that long (counted here, one call a step)."""
        if not self.outer_steps or mode != "side" or abs(math.sin(self.alpha_d)) < 1e-9:
            self._outer = 0
            return False
        limit = self.cfg.outer_speed_fraction * self.max_speed_mps
        v, w = u_h
        own = slot_speed_mps(v, w, self.rho_d, self.alpha_d)
        other = slot_speed_mps(v, w, self.rho_d, -self.alpha_d)
        self._outer = self._outer + 1 if own > limit >= other else 0
        return self._outer >= self.outer_steps

    def fits(
        self,
        points_xy: np.ndarray,
        person_pose: tuple[float, float, float],
        u_h: tuple[float, float],
        alpha_d: float,
    ) -> bool:
        """Whether the slot on side ``alpha_d`` fits over the look-ahead (:func:`slot_fits`)."""
        return slot_fits(
            points_xy, person_pose, u_h, self.rho_d, alpha_d, self.clearance_m, self.fit_times_s
        )

    def _room(
        self,
        mode: str,
        points: np.ndarray,
        person: tuple[float, float, float],
        u_h: tuple[float, float],
    ) -> str:
        """Side or single file, from whether the slots fit."""
        if mode == "side":
            if self._cut_off_now(person, u_h):
                self._blocked = 0
                self.cut_off = True
                self.cutoffs += 1
                self.events.append((self.steps, "cut-off", self.alpha_d))
                return self._into_single_file()
            if self.fits(points, person, u_h, self.alpha_d):
                self._blocked = 0
                return mode
            settled = self.steps - self._last_switch >= self.hold_side_steps
            if settled and self.fits(points, person, u_h, -self.alpha_d):
                self._set_side(-self.alpha_d)  # the other side has room
                self._blocked = 0
                return mode
            self._blocked += 1
            if self._blocked < self.blocked_steps:
                return mode
            self._blocked = 0
            self.cut_off = False
            return self._into_single_file()
        if mode == "single-file" and self.cut_off and self._rho <= self.rho_d + 0.5 * self.cfg.cutoff_margin_m:
            self._set_side(self._side_before)  # caught up: the MPC takes it to the side again
            return "side"
        if mode == "single-file":
            # A side is free when its slot fits ahead and the robot can get there now (a
            # straight line to it clear: past the doorway, not through its wall). The timer
            # counts the steps a side fits ("fits") or only those it is also free ("free").
            first = self._side_before
            # Cut off beside the person (not in a narrow place), it goes back to its side:
            # it is still nearer that one than the other, round behind the person.
            sides = (first,) if self.cut_off else (first, -first)
            fitting = [a for a in sides if self.fits(points, person, u_h, a)]
            self._fitting_side = fitting[0] if fitting else 0.0
            counts_fit = self.cfg.rejoin_timer == "fits"
            if counts_fit:
                self._fit_steps = self._fit_steps + 1 if fitting else 0
            free = (
                next((a for a in fitting if self._reachable(points, person, u_h, a)), None)
                if fitting and (not counts_fit or self._fit_steps >= self.rejoin_steps)
                else None
            )
            if not counts_fit:
                self._fit_steps = self._fit_steps + 1 if free is not None else 0
            if free is not None and self._fit_steps >= self.rejoin_steps:
                self._set_side(free)
                return "side"
        return mode

    def _into_single_file(self) -> str:
        self._side_before = self.alpha_d
        self.alpha_d = math.pi  # in line, behind the person
        self._fit_steps = 0
        self._cut = 0
        return "single-file"

    def _slot_xy(self, person: tuple[float, float, float], alpha_d: float) -> tuple[float, float]:
        x, y, th = person
        return x + self.rho_d * math.cos(th + alpha_d), y + self.rho_d * math.sin(th + alpha_d)

    def _cut_off_now(self, person: tuple[float, float, float], u_h: tuple[float, float]) -> bool:
        """``cutoff_after_s``: the robot, fallen behind, has had a return on the straight
        line to its slot for that long (counted here, one call a step beside the person)."""
        c = self.cfg
        if not self.cutoff_steps:
            return False
        pts = self._near
        if c.cutoff_persisted_only and self._persisted is not None:
            pts = self._persisted
        blocked = (
            self._rho > self.rho_d + c.cutoff_margin_m
            and len(pts) > 0
            and not segment_clear(
                pts, (0.0, 0.0), self._slot_xy(person, self.alpha_d), self.clearance_m
            )
        )
        if (
            blocked
            and c.cutoff_lookahead_s > 0.0
            and self._twist is not None
            and self._twist[0] >= 0.5 * abs(u_h[0])  # driving on, not held at it
        ):
            t = c.cutoff_lookahead_s
            rx, ry, _ = unicycle_step(0.0, 0.0, 0.0, self._twist[0], self._twist[1], t)
            ahead = unicycle_step(person[0], person[1], person[2], u_h[0], u_h[1], t)
            blocked = not segment_clear(
                pts, (rx, ry), self._slot_xy(ahead, self.alpha_d), self.clearance_m
            )
        self._cut = self._cut + 1 if blocked else 0
        return self._cut >= self.cutoff_steps

    def _reachable(
        self,
        points: np.ndarray,
        person: tuple[float, float, float],
        u_h: tuple[float, float],
        alpha_d: float,
    ) -> bool:
        slot = self._slot_xy(person, alpha_d)
        near = self._near
        c = self.cfg
        if len(near) and c.rejoin_clear_m > 0.0:
            own = self.robot_radius_m + c.rejoin_clear_m
            if float(np.min(near[:, 0] ** 2 + near[:, 1] ** 2)) < own * own:
                return False
        # Cut off by a box in the open, the way back must be clear of it too (the structure
        # the slot test counts leaves it out).
        line = near if self.cut_off and len(near) else points
        if not segment_clear(line, (0.0, 0.0), slot, self.clearance_m):
            return False
        if self.mover_times_s is not None and self._movers is not None:
            return movers_clear(
                self._movers, person, u_h, self.rho_d, alpha_d, self.clearance_m,
                self.mover_times_s, c.mover_min_speed_mps,
            )
        return True

    def _pick_nearer_side(self, alpha: float) -> None:
        a = abs(self.alpha_home)
        side = a if abs(wrap_angle(alpha - a)) <= abs(wrap_angle(alpha + a)) else -a
        self._set_side(side)

    def _set_side(self, alpha_d: float) -> None:
        if alpha_d != self.alpha_d:
            self._last_switch = self.steps
            if self.alpha_d != math.pi:  # leaving single file is a rejoin, not a switch
                self.switches += 1
            self.alpha_d = alpha_d
            self.events.append((self.steps, "switch", alpha_d))


def slot_speed_mps(v_h: float, w_h: float, rho_m: float, alpha_rad: float) -> float:
    """How fast the point at ``(rho, alpha)`` in the frame of a person walking at ``v_h``
    [m/s] and turning at ``w_h`` [rad/s] moves [m/s]: ``v_h`` ahead plus ``w_h`` times its
    offset ``rho (cos alpha, sin alpha)`` turned a quarter (the outer side of a curve is the
    faster one)."""
    return math.hypot(v_h - w_h * rho_m * math.sin(alpha_rad), w_h * rho_m * math.cos(alpha_rad))


def clear_heading(
    eta: float,
    obstacles_xy: np.ndarray,
    clearance_m: float,
    reach_m: float = 0.6,
    step_rad: float = 0.15,
    max_offset_rad: float = 1.2,
) -> float:
    """The heading (robot frame) nearest to ``eta`` along which a straight ``reach_m`` keeps
    ``clearance_m`` from every return of ``obstacles_xy`` (N, 2), or at least gets no nearer
    to them than the robot is now (a robot already brushing a door jamb may leave it);
    offsets of ``step_rad`` up to ``max_offset_rad``, first away from the nearest return.
    ``eta`` itself when no heading is clear (the braking shield then stops the robot)."""
    pts = np.asarray(obstacles_xy, dtype=np.float64).reshape(-1, 2)
    if not len(pts):
        return eta
    d2 = pts[:, 0] ** 2 + pts[:, 1] ** 2
    k = int(np.argmin(d2))
    need2 = min(clearance_m * clearance_m, float(d2[k]))  # no nearer than now
    # Away from the nearest return first: turning left when it is on the right.
    first = 1.0 if math.sin(math.atan2(float(pts[k, 1]), float(pts[k, 0])) - eta) < 0 else -1.0
    n = int(max_offset_rad / step_rad + 1e-9)
    for off in [0.0] + [sign * j * step_rad for j in range(1, n + 1) for sign in (first, -first)]:
        h = eta + off
        ex, ey = reach_m * math.cos(h), reach_m * math.sin(h)
        if min_dist2(pts[:, 0], pts[:, 1], ex, ey, reach_m * reach_m) >= need2:
            return h
    return eta


class Footsteps:
    """The person's own path, for single file: where they walked, a doorway is clear.

    :meth:`extend` keeps the person's positions (odometry frame), one per ``spacing_m`` walked
    (the last ``max_points``); :meth:`command` is pure pursuit along them: towards the point
    ``follow_lookahead_m`` along the path from its point nearest the robot (:meth:`target`;
    the person themselves when they are nearer), at the person's speed corrected by ``follow_gain_per_s (rho -
    follow_distance_m)``, turning first when that point is to the side or behind.
    """

    def __init__(self, cfg: FormationConfig, spacing_m: float = 0.05, max_points: int = 400) -> None:
        self.cfg = cfg
        self.spacing_m = spacing_m
        self.points: deque[tuple[float, float]] = deque(maxlen=max_points)
        self.person_xy = (0.0, 0.0)

    def reset(self) -> None:
        self.points.clear()
        self.person_xy = (0.0, 0.0)

    def extend(self, person_pose_odom: tuple[float, float, float]) -> None:
        x, y = float(person_pose_odom[0]), float(person_pose_odom[1])
        pts = self.points
        if not pts or math.hypot(x - pts[-1][0], y - pts[-1][1]) >= self.spacing_m:
            pts.append((x, y))
        self.person_xy = (x, y)

    def predict(self, person_pose_odom: tuple[float, float, float]) -> None:
        """While the estimate is lost: the path ends at where the person is predicted to be
        (:class:`LostPersonPredictor`), no footstep kept; the next real sighting replaces it.
        Without it the robot stopped at the last footstep while the person walked on."""
        self.person_xy = (float(person_pose_odom[0]), float(person_pose_odom[1]))

    def safe(self, rho: float) -> bool:
        """Followed only at a distance: nearer than ``follow_min_distance_m`` (a person who
        turns back into the robot) the controller regulates to the slot behind them instead."""
        return rho >= self.cfg.follow_min_distance_m

    def target(self, robot_xy: tuple[float, float]) -> tuple[float, float]:
        """The pursuit point (odometry frame): ``follow_lookahead_m`` along the path from the
        point of it nearest the robot (on a segment, not only at a footstep: footsteps are not
        kept while the estimate is lost, and a long gap between two must not put the point
        behind a robot already half-way along it)."""
        path = np.array([*self.points, self.person_xy], dtype=np.float64)
        if len(path) == 1:
            return float(path[0, 0]), float(path[0, 1])
        rx, ry = robot_xy
        e = np.diff(path, axis=0)
        len2 = e[:, 0] ** 2 + e[:, 1] ** 2
        keep = self.cfg.follow_path_m
        if keep > 0.0:
            # Only the last follow_path_m of the path (the segment across that mark included).
            behind = np.cumsum(np.sqrt(len2)[::-1])[::-1]  # along it, each segment's start
            within = int(np.searchsorted(-behind, -keep, side="left"))  # first within keep
            first = min(max(within - 1, 0), len(e) - 1)
            path, e, len2 = path[first:], e[first:], len2[first:]
        a = path[:-1]
        t = np.clip(
            ((rx - a[:, 0]) * e[:, 0] + (ry - a[:, 1]) * e[:, 1]) / np.maximum(len2, 1e-18), 0.0, 1.0
        )
        px, py = a[:, 0] + t * e[:, 0], a[:, 1] + t * e[:, 1]
        i = int(np.argmin((px - rx) ** 2 + (py - ry) ** 2))  # the first, on a tie
        left = self.cfg.follow_lookahead_m
        x0, y0 = float(px[i]), float(py[i])
        for j in range(i + 1, len(path)):
            x1, y1 = float(path[j, 0]), float(path[j, 1])
            seg = math.hypot(x1 - x0, y1 - y0)
            if seg >= left:
                f = left / seg
                return x0 + f * (x1 - x0), y0 + f * (y1 - y0)
            left -= seg
            x0, y0 = x1, y1
        return float(path[-1, 0]), float(path[-1, 1])

    def command(
        self,
        robot_pose_odom: tuple[float, float, float],
        v_h: float,
        rho: float,
        limits: tuple[float, float],
        obstacles_xy: np.ndarray | None = None,
        robot_radius_m: float = 0.25,
        closing: bool = False,
        closing_side_rad: float = 0.0,
        waypoint_xy: tuple[float, float] | None = None,
        arc_margin_m: float | None = None,
    ) -> tuple[float, float]:
        """(v [m/s], w [rad/s]) within ``limits`` = (v_max, w_max). With the LiDAR's returns
        ``obstacles_xy`` (N, 2, robot frame) it steers the nearest heading that keeps
        ``robot_radius_m + follow_clearance_m`` from them (:func:`clear_heading`): a person who
        brushes a door jamb leaves footsteps a wider robot cannot take. ``closing``: a side
        (``closing_side_rad``) fits again, the robot closes up and steps out towards it.
        ``waypoint_xy``: steer to this point (robot frame; a planned way round an obstacle,
        :meth:`AdaptiveFormation.detour`) instead of the footsteps, as it is, the arc there
        keeping ``robot_radius_m + arc_margin_m`` from every return (the braking shield's
        ``obstacle_margin_m``: an arc the shield would stop on is not taken; None: its
        default, ``_ARC_MARGIN_M``)."""
        rx, ry, ryaw = robot_pose_odom
        c = self.cfg
        if waypoint_xy is not None:
            return self._to_waypoint(
                waypoint_xy, v_h, rho, limits, obstacles_xy,
                robot_radius_m + (_ARC_MARGIN_M if arc_margin_m is None else arc_margin_m),
            )
        else:
            tx, ty = self.target((rx, ry))
            bx, by = world_to_body(tx, ty, rx, ry, ryaw)
        if closing and closing_side_rad != 0.0 and c.rejoin_step_out_m > 0.0:
            bx, by = self._step_out(
                bx, by, math.copysign(c.rejoin_step_out_m, closing_side_rad), obstacles_xy,
                robot_radius_m + c.follow_clearance_m,
            )
        eta = math.atan2(by, bx)
        if obstacles_xy is not None and len(obstacles_xy):
            eta = clear_heading(eta, obstacles_xy, robot_radius_m + self.cfg.follow_clearance_m)
        dist = max(math.hypot(bx, by), 0.3)
        v_max, w_max = limits
        v = self._follow_speed(v_h, rho, v_max, closing) * max(math.cos(eta), 0.0)  # turn first
        if math.cos(eta) < 1e-9:  # the way on is beside or behind: turn to it at full rate
            return v, math.copysign(w_max, math.sin(eta) if math.sin(eta) != 0.0 else 1.0)
        w = min(max(2.0 * max(v, 0.3) * math.sin(eta) / dist, -w_max), w_max)
        return v, w

    def _follow_speed(self, v_h: float, rho: float, v_max: float, closing: bool = False) -> float:
        """The speed that keeps the robot ``follow_distance_m`` behind a person walking at
        ``v_h`` (``rejoin_follow_distance_m`` while closing up for a rejoin, when set), in
        [0, ``v_max``], ``rho`` their distance now [m/s]."""
        c = self.cfg
        if closing and c.rejoin_follow_distance_m > 0.0:
            v = max(v_h, 0.0) + c.rejoin_follow_gain_per_s * (rho - c.rejoin_follow_distance_m)
        else:
            v = max(v_h, 0.0) + c.follow_gain_per_s * (rho - c.follow_distance_m)
        return min(max(v, 0.0), v_max)

    def _to_waypoint(
        self,
        waypoint_xy: tuple[float, float],
        v_h: float,
        rho: float,
        limits: tuple[float, float],
        obstacles_xy: np.ndarray | None,
        clearance_m: float,
    ) -> tuple[float, float]:
        """Towards a planned waypoint (robot frame) at the follow speed: along the arc
        tangent to the heading that ends there, when that arc keeps ``clearance_m`` from every
        return (turning as it drives); otherwise on the spot until it faces the waypoint (the
        straight line to it is the planned one), then along it."""
        bx, by = waypoint_xy
        v_max, w_max = limits
        v = self._follow_speed(v_h, rho, v_max)
        d2 = bx * bx + by * by
        eta = math.atan2(by, bx)
        if d2 < 1e-12:
            return 0.0, 0.0
        kappa = 2.0 * by / d2  # the arc through the robot, tangent to its heading, and the point
        if abs(eta) < 0.5 * math.pi and _arc_clear(bx, by, kappa, obstacles_xy, clearance_m):
            if abs(kappa) * v > w_max:
                v = w_max / abs(kappa)
            return v, v * kappa
        if (
            bx < 0.0
            and d2 <= _REVERSE_WITHIN_M**2
            and _arc_clear(bx, by, kappa, obstacles_xy, clearance_m)
        ):  # just behind (backing off an obstacle it faces): backwards along the arc
            v = min(v, _REVERSE_SPEED_MPS)
            if abs(kappa) * v > w_max:
                v = w_max / abs(kappa)
            return -v, -v * kappa
        v *= min(max((math.cos(eta) - _DETOUR_COS) / (1.0 - _DETOUR_COS), 0.0), 1.0)
        return v, min(max(_DETOUR_TURN_GAIN_PER_S * eta, -w_max), w_max)

    @staticmethod
    def _step_out(
        bx: float, by: float, offset_m: float, obstacles_xy: np.ndarray | None, clearance_m: float
    ) -> tuple[float, float]:
        """The pursuit point (robot frame) moved ``offset_m`` to the left (negative: right) of
        the way to it, or half that, whichever first leaves the straight line to it
        ``clearance_m`` clear of every return; unmoved if neither does."""
        d = math.hypot(bx, by)
        if d < 1e-9:
            return bx, by
        nx, ny = -by / d, bx / d
        for f in (1.0, 0.5):
            cx, cy = bx + f * offset_m * nx, by + f * offset_m * ny
            if obstacles_xy is None or segment_clear(obstacles_xy, (0.0, 0.0), (cx, cy), clearance_m):
                return cx, cy
        return bx, by


def _arc_clear(
    bx: float, by: float, kappa: float, obstacles_xy: np.ndarray | None, clearance_m: float
) -> bool:
    """Whether the short arc of curvature ``kappa`` from the robot (origin, heading +x; driven
    backwards when ``bx`` < 0) to (bx, by) keeps ``clearance_m`` from every point of ``obstacles_xy`` (sampled every 5 cm;
    a robot already nearer than that to a point: no nearer than it is)."""
    if obstacles_xy is None or not len(obstacles_xy):
        return True
    pts = np.asarray(obstacles_xy, dtype=np.float64).reshape(-1, 2)
    if abs(kappa) < 1e-9:
        length = math.hypot(bx, by)
    else:
        length = abs(2.0 * math.asin(min(abs(kappa) * math.hypot(bx, by) / 2.0, 1.0)) / kappa)
    # Forward to a point ahead, backwards (the same circle, the other way) to one behind.
    s = math.copysign(1.0, bx) * np.linspace(0.0, length, max(2, int(length / 0.05) + 1))
    if abs(kappa) < 1e-9:
        ax, ay = s, np.zeros_like(s)
    else:
        ax, ay = np.sin(kappa * s) / kappa, (1.0 - np.cos(kappa * s)) / kappa
    d2 = (pts[None, :, 0] - ax[:, None]) ** 2 + (pts[None, :, 1] - ay[:, None]) ** 2
    need = min(clearance_m * clearance_m, float(np.min(d2[0])) - 1e-9)
    return bool(np.min(d2[1:]) >= need)


def slot_obstacles(
    structure_xy: np.ndarray,
    every_xy: np.ndarray,
    person_pose: tuple[float, float, float],
    rho_d_m: float,
    alpha_d_rad: float,
    confined_m: float,
) -> np.ndarray:
    """The returns the slot test counts: the static structure ``structure_xy``, or every
    return ``every_xy`` (people walking by too) where that structure lies within
    ``confined_m`` of the segment from the person to the slot at ``(rho_d, alpha_d)``. In the
    open the MPC steps round a passer-by beside the pair; in a corridor it cannot."""
    x, y, th = person_pose
    slot = (x + rho_d_m * math.cos(th + alpha_d_rad), y + rho_d_m * math.sin(th + alpha_d_rad))
    confined = not segment_clear(structure_xy, (x, y), slot, confined_m)
    return every_xy if confined else structure_xy


class StaticReturns:
    """Which LiDAR clusters are static structure (the supervisor's slot test counts only
    those; see ``FormationConfig.static_filter``).

    :meth:`update` takes each new scan's clusters (robot frame) and the robot's odometry pose;
    it keeps the scans' points in the odometry frame for ``static_after_s`` (plus one scan)
    and returns the points (robot frame) of the clusters that persisted: at least
    ``static_share`` of their returns within ``static_radius_m`` of a return of the newest scan
    at least ``static_after_s`` older, and that span ``structure_min_extent_m``. Until such a
    scan exists every cluster that wide counts (the conservative answer: a doorway is never
    missed). Returns (the static points, every point), both (N, 2) in the robot frame."""

    def __init__(self, cfg: FormationConfig) -> None:
        self.cfg = cfg
        self.history: deque[tuple[float, np.ndarray]] = deque()
        #: The newest scan's returns that persisted (robot frame, (N, 2)): within
        #: ``static_radius_m`` of a return of the scan ``static_after_s`` earlier, whatever
        #: their extent; every return until such a scan exists.
        self.persisted: np.ndarray = np.zeros((0, 2))

    def reset(self) -> None:
        self.history.clear()
        self.persisted = np.zeros((0, 2))

    def _remember(
        self, t_s: float, pts: np.ndarray, pose_odom: tuple[float, float, float]
    ) -> np.ndarray | None:
        """Keeps this scan's points (robot frame) in the odometry frame and sets
        :attr:`persisted`; returns which points persisted (None: no scan old enough yet)."""
        c = self.cfg
        x0, y0, th = pose_odom
        cs, sn = math.cos(th), math.sin(th)
        odom = np.column_stack([x0 + cs * pts[:, 0] - sn * pts[:, 1], y0 + sn * pts[:, 0] + cs * pts[:, 1]])
        ref = None
        for t_old, old in self.history:  # oldest first: the newest one old enough
            if t_old <= t_s - c.static_after_s + 1e-9:
                ref = old
        # Keep what a later scan may still need as its reference, and this scan.
        while len(self.history) > 1 and self.history[1][0] <= t_s - c.static_after_s + 1e-9:
            self.history.popleft()
        self.history.append((t_s, odom))
        near = None if ref is None or not len(pts) else _has_neighbour(odom, ref, c.static_radius_m**2)
        self.persisted = pts if near is None else pts[near]
        return near

    def update(
        self,
        t_s: float,
        clusters: list[tuple[np.ndarray, np.ndarray]],
        pose_odom: tuple[float, float, float],
    ) -> tuple[np.ndarray, np.ndarray]:
        c = self.cfg
        if clusters:
            pts = np.column_stack(
                [np.concatenate([x for x, _ in clusters]), np.concatenate([y for _, y in clusters])]
            )
        else:
            pts = np.zeros((0, 2))
        near = self._remember(t_s, pts, pose_odom)
        if not clusters:
            return pts, pts
        ends = np.cumsum(np.array([len(x) for x, _ in clusters], dtype=np.int64))
        keep = _structure_kernel(
            pts, ends, np.zeros(0, dtype=np.bool_) if near is None else near, near is not None,
            c.structure_link_m, c.structure_min_extent_m, c.static_share,
        )  # fmt: skip
        return pts[keep], pts

    def update_python(
        self,
        t_s: float,
        clusters: list[tuple[np.ndarray, np.ndarray]],
        pose_odom: tuple[float, float, float],
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`update` in Python and numpy, as it was before its per-cluster loops were
        compiled (the reference tests/test_formation.py checks it against, bit for bit)."""
        c = self.cfg
        parts = [np.column_stack([x, y]) for x, y in clusters]
        pts = np.concatenate(parts) if parts else np.zeros((0, 2))
        near = self._remember(t_s, pts, pose_odom)
        if not parts:
            return pts, pts
        wide = _wide_groups(parts, c.structure_link_m, c.structure_min_extent_m)
        keep = np.zeros(len(pts), dtype=bool)
        start = 0
        for part, is_wide in zip(parts, wide):
            end = start + len(part)
            if is_wide and (near is None or np.mean(near[start:end]) >= c.static_share):
                keep[start:end] = True
            start = end
        return pts[keep], pts


def _wide_groups(
    parts: list[np.ndarray], link_m: float, min_extent_m: float
) -> list[bool]:
    """Per cluster (scan order, (n, 2) points each): whether the piece it belongs to spans
    ``min_extent_m`` (bounding-box diagonal), clusters whose ends lie within ``link_m`` of
    the next one's start (the last and the first too: a full scan) being one piece."""
    n = len(parts)
    if min_extent_m <= 0.0:
        return [True] * n
    group = list(range(n))
    for i in range(n - 1):
        if math.hypot(*(parts[i + 1][0] - parts[i][-1])) < link_m:
            group[i + 1] = group[i]
    if n > 1 and group[-1] != group[0] and math.hypot(*(parts[0][0] - parts[-1][-1])) < link_m:
        last = group[-1]
        group = [group[0] if g == last else g for g in group]
    lo: dict[int, np.ndarray] = {}
    hi: dict[int, np.ndarray] = {}
    for g, part in zip(group, parts):
        a, b = part.min(axis=0), part.max(axis=0)
        lo[g] = np.minimum(lo[g], a) if g in lo else a
        hi[g] = np.maximum(hi[g], b) if g in hi else b
    return [float(np.hypot(*(hi[g] - lo[g]))) >= min_extent_m for g in group]


@njit(cache=True)
def _structure_kernel(
    pts: np.ndarray,
    ends: np.ndarray,
    near: np.ndarray,
    have_near: bool,
    link_m: float,
    min_extent_m: float,
    share: float,
) -> np.ndarray:
    """Which points (N, 2; the clusters' points one after another, cluster k ending at
    ``ends[k]``) belong to clusters kept as structure: their piece is wide
    (:func:`_wide_groups`) and, with ``have_near``, at least ``share`` of their points
    persisted (``near``). The loops of :meth:`StaticReturns.update_python` compiled in their
    arithmetic (CPython's ``math.hypot`` for the links, the C library's for numpy's
    ``np.hypot`` of the extent)."""
    n = len(ends)
    starts = np.empty(n, dtype=np.int64)
    starts[0] = 0
    starts[1:] = ends[:-1]
    wide = np.ones(n, dtype=np.bool_)
    if min_extent_m > 0.0:
        group = np.arange(n)
        for i in range(n - 1):
            j, k = starts[i + 1], ends[i] - 1
            if hypot(pts[j, 0] - pts[k, 0], pts[j, 1] - pts[k, 1]) < link_m:
                group[i + 1] = group[i]
        k = ends[n - 1] - 1
        if n > 1 and group[n - 1] != group[0] and hypot(pts[0, 0] - pts[k, 0], pts[0, 1] - pts[k, 1]) < link_m:
            last = group[n - 1]
            for i in range(n):
                if group[i] == last:
                    group[i] = group[0]
        lo = np.full((n, 2), np.inf)
        hi = np.full((n, 2), -np.inf)
        for i in range(n):
            g = group[i]
            for p in range(starts[i], ends[i]):
                for a in range(2):
                    v = pts[p, a]
                    if v < lo[g, a]:
                        lo[g, a] = v
                    if v > hi[g, a]:
                        hi[g, a] = v
        for i in range(n):
            g = group[i]
            wide[i] = math.hypot(hi[g, 0] - lo[g, 0], hi[g, 1] - lo[g, 1]) >= min_extent_m
    keep = np.zeros(pts.shape[0], dtype=np.bool_)
    for i in range(n):
        if not wide[i]:
            continue
        if have_near:
            count = 0
            for p in range(starts[i], ends[i]):
                count += near[p]
            if count / (ends[i] - starts[i]) < share:
                continue
        keep[starts[i] : ends[i]] = True
    return keep


@njit(cache=True)
def _has_neighbour(a: np.ndarray, b: np.ndarray, r2: float) -> np.ndarray:
    """For each point of ``a`` (N, 2): a point of ``b`` (M, 2) lies within sqrt(r2)."""
    out = np.zeros(a.shape[0], dtype=np.bool_)
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            dx = a[i, 0] - b[j, 0]
            dy = a[i, 1] - b[j, 1]
            if dx * dx + dy * dy <= r2:
                out[i] = True
                break
    return out


@dataclass(frozen=True)
class FormationStep:
    """What :meth:`AdaptiveFormation.step` decided this step.

    ``decision`` is the supervisor's; ``alpha_d_rad`` the bearing the controller regulates to
    now (it turns towards the decided side at ``side_change_rate_radps``); ``restart_from``
    the bearing the regulated side restarted at when the decided side changed (the controller's
    plan belonged to the old one), else None; ``person_in_robot`` the person's pose the slot
    test used (robot frame), None without a LiDAR model (then there is no single file)."""

    decision: FormationDecision
    alpha_d_rad: float
    restart_from: float | None
    person_in_robot: tuple[float, float, float] | None


class AdaptiveFormation:
    """The adaptive formation as one piece: the supervisor, the person's footsteps (single
    file), the static-structure filter of its slot test and the regulated side. A controller
    (``MpcPolicy(supervisor=...)``) and a learner's features (``agents.learned.features``)
    run the same one on the same perception, so on the same observations they take the same
    decisions.

    Args:
        supervisor: the decisions.
        rho_d_m, alpha_d_rad: the configured formation.
        ctrl_dt_s: the control period.
        clusterer: the LiDAR's :class:`agents.avoidance.ScanClusterer` (its scan and the
            person's exclusion radius); None without a LiDAR model (no single file).
        robot_radius_m: the robot's radius.
        obstacle_tracker: an :class:`agents.tracking.MultiTargetTracker` of the same LiDAR,
            for ``FormationConfig.rejoin_movers_s``: its own (it runs only in single file,
            reset on entering it); None: movers count where they are.
    """

    def __init__(
        self,
        supervisor: FormationSupervisor,
        rho_d_m: float,
        alpha_d_rad: float,
        ctrl_dt_s: float,
        clusterer: Any = None,
        robot_radius_m: float = 0.25,
        obstacle_tracker: Any = None,
    ) -> None:
        self.obstacle_tracker = obstacle_tracker
        self.supervisor = supervisor
        self.cfg = supervisor.cfg
        self.rho_d = rho_d_m
        self.alpha_home = alpha_d_rad
        self.dt = ctrl_dt_s
        self.clusterer = clusterer
        self.robot_radius_m = robot_radius_m
        self.footsteps = Footsteps(self.cfg)
        self.static_returns = StaticReturns(self.cfg) if self.cfg.static_filter else None
        self.reset()

    def persisted_near(self, points_xy: np.ndarray) -> np.ndarray | None:
        """For each point (robot frame, (N, 2), of the newest scan): whether a return of that
        scan that persisted (:attr:`StaticReturns.persisted`: near a return of the scan
        ``static_after_s`` older, odometry frame) lies within ``static_radius_m`` of it, i.e.
        whether the point is static structure whatever a track says; None without the static
        filter."""
        if self.static_returns is None:
            return None
        pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
        ref = np.ascontiguousarray(self.static_returns.persisted, dtype=np.float64).reshape(-1, 2)
        return _has_neighbour(pts, ref, self.cfg.static_radius_m**2)

    def reset(self) -> None:
        self.supervisor.reset()
        self.footsteps.reset()
        if self.obstacle_tracker is not None:
            self.obstacle_tracker.reset()
        self._tracking = False
        if self.static_returns is not None:
            self.static_returns.reset()
        self._static_key: bytes | None = None
        self._static_pts: np.ndarray | None = None
        self._every_pts: np.ndarray | None = None
        #: The side decided and the bearing regulated to now.
        self.alpha_target = self.alpha_home
        self.alpha_d = self.alpha_home
        self._rejoining = False
        self.last: FormationStep | None = None
        #: Decisions taken since the reset.
        self.n_steps = 0

    def observe_person(
        self, person_pose_odom: tuple[float, float, float], predicted: bool = False
    ) -> None:
        """Each step with a valid person estimate: the footsteps single file follows; with
        ``predicted``, a step coasting through a lost estimate: where the path now ends
        (:meth:`Footsteps.predict`)."""
        if predicted:
            self.footsteps.predict(person_pose_odom)
        else:
            self.footsteps.extend(person_pose_odom)

    def step(
        self,
        obs: dict[str, np.ndarray],
        t_s: float,
        zeta: tuple[float, float, float],
        u_h: tuple[float, float],
        person_in_robot: tuple[float, float, float],
        robot_pose_odom: tuple[float, float, float] | None,
    ) -> FormationStep:
        """One decision, from this step's estimate: ``zeta``, the person's velocity ``u_h``,
        their pose in the robot frame and the robot's odometry pose; ``t_s`` the controller's
        clock (steps x period)."""
        room_points: np.ndarray | None = None
        room_person = None
        near = None
        if self.clusterer is not None:
            room_person = person_in_robot
            static = self.static_returns
            if static is not None and robot_pose_odom is not None:
                key = np.asarray(obs["lidar_ranges"]).tobytes()
                if key != self._static_key:  # a new scan: its clusters that persisted
                    self._static_key = key
                    clusters = self.clusterer.segments(
                        obs["lidar_ranges"], (room_person[0], room_person[1])
                    )
                    structure, every = static.update(t_s, clusters, robot_pose_odom)
                    # The side the slot test looks at first (in single file: the side it left).
                    side = self.alpha_d if abs(math.sin(self.alpha_d)) > 0.5 else self.alpha_home
                    self._static_pts = slot_obstacles(
                        structure, every, room_person, self.rho_d, side, static.cfg.confined_m
                    )
                    self._every_pts = every
                assert self._static_pts is not None
                room_points, near = self._static_pts, self._every_pts
            else:
                room_points = self.returns(obs, room_person)
        persisted = None
        if self.static_returns is not None and near is not None:
            persisted = self.static_returns.persisted
        movers = None
        tracker = self.obstacle_tracker
        in_file = self.supervisor.mode == "single-file"
        if (
            tracker is not None
            and in_file
            and room_points is not None
            and robot_pose_odom is not None
        ):
            # Tracked only in single file (the rejoin is the only reader), from scratch each
            # time: a fresh tracker, not tracks coasted over the steps beside the person.
            if not self._tracking:
                tracker.reset()
                self._tracking = True
            px, py, _ = EmtmPose.decode(obs["emtm_pose"])
            tracks = tracker.update(t_s, obs["lidar_ranges"], robot_pose_odom, (float(px), float(py)))
            movers = tracks_in_robot_frame(tracks, t_s, robot_pose_odom) if tracks else None
        self._tracking = self._tracking and in_file
        decision = self.supervisor.update(
            zeta, u_h, room_points, room_person, near, movers, persisted,
            (float(obs["odom_twist"][0]), float(obs["odom_twist"][1])) if "odom_twist" in obs else None,
        )

        restart = self._follow(decision.alpha_d_rad, zeta[1])
        self.n_steps += 1
        self.last = FormationStep(decision, self.alpha_d, restart, room_person)
        return self.last

    def detour(
        self, obs: dict[str, np.ndarray], person: tuple[float, float, float]
    ) -> tuple[float, float] | None:
        """Cut off from the slot (``FormationConfig.cutoff_after_s``): the point to steer to
        (robot frame) along the shortest way to the person (``person``, robot frame) that
        keeps the robot ``detour_clearance_m`` clear of every LiDAR return
        (:func:`agents.planning.plan_path`, :func:`agents.planning.waypoint`); None when
        not cut off or no way is found inside the planner's grid (the footsteps then)."""
        sup = self.supervisor
        if not (sup.mode == "single-file" and sup.cut_off) or self.clusterer is None:
            return None
        pts = self.returns(obs, person)
        clearance = self.robot_radius_m + self.cfg.detour_clearance_m
        path = plan_path(
            pts, (person[0], person[1]), clearance, goal_tolerance_m=self.cfg.follow_min_distance_m
        )
        if path is None or len(path) < 2:
            return None
        return waypoint(path, pts, clearance, self.cfg.detour_reach_m)

    def returns(
        self, obs: dict[str, np.ndarray], person: tuple[float, float, float] | None = None
    ) -> np.ndarray:
        """The LiDAR's returns (N, 2) in the robot frame, the person's own left out (at
        ``person``, robot frame; None: none left out)."""
        assert self.clusterer is not None
        scan = self.clusterer.scan
        r = np.asarray(obs["lidar_ranges"], dtype=np.float64)
        near = None if person is None else (person[0], person[1])
        x, y, keep = scan.points(r, None, near, self.clusterer.clearance)
        return np.column_stack([x[keep], y[keep]])

    def _follow(self, target: float, alpha_now: float) -> float | None:
        """Moves the regulated alpha_d towards the decided ``target``: a new target starts
        the reference at the robot's own bearing (after a pivot it is there already), which
        then turns towards the target the short way at ``side_change_rate_radps`` (into
        single file the slot swings round behind the person instead of jumping there).
        Returns the bearing it restarted at, or None."""
        restart = None
        if target != self.alpha_target:
            self._rejoining = self.alpha_target == math.pi
            self.alpha_target = target
            restart = wrap_angle(alpha_now)
            self.alpha_d = restart
        gap = wrap_angle(target - self.alpha_d)
        if gap != 0.0:
            rate = self.cfg.side_change_rate_radps
            if self._rejoining and self.cfg.rejoin_turn_rate_radps > 0.0:
                rate = self.cfg.rejoin_turn_rate_radps
            step = float(rate) * self.dt
            self.alpha_d = (
                target if abs(gap) <= step else wrap_angle(self.alpha_d + math.copysign(step, gap))
            )
        return restart
