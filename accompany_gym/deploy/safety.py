"""The safety layer between any policy and the wheels (after Nav2's collision monitor,
velocity smoother and twist_mux).

Each tick :meth:`SafetyLayer.filter` takes the policy's command in SI units (or ``None`` when
the policy failed), the health of the inputs on the run loop's steady clock and the newest
scan, and returns a :class:`SafeCommand` that is always finite and within the limits. In order
of priority:

==================  ===================================================  =================
state               when                                                  command
==================  ===================================================  =================
``fault``           the policy raised, returned NaN/inf or overran its    0 (stop ramp),
                    budget; an input was refused                          latched until
                                                                          :meth:`resume`
``sensor_stale``    no scan for ``lidar_timeout_s`` or no odometry for    0 (stop ramp)
                    ``odom_timeout_s``, or the newest scan is invalid
                    (no return, NaN beams, impossible limits)
``obstacle_stop``   ``stop_min_points`` returns inside the stop zone      0 (stop ramp),
                                                                          until clear for
                                                                          ``resume_clear_s``
``person_lost``     no accepted EMTM sample for ``emtm_hold_s``           0 (normal ramp)
``slow``            returns inside the slow-down zone                     |v| capped
``person_uncertain`` the EMTM sample is stale or uncertain (holding)      the policy's
``ok``                                                                    the policy's
==================  ===================================================  =================

Then every command is saturated to the speed limits and rate-limited: towards a stop with
``stop_decel_mps2`` / ``stop_angular_decel_radps2``, otherwise with the ``max_accel`` limits.

Zones are in the robot base frame. The stop zone is the footprint circle grown by
``stop_margin_m`` plus a rectangle ``stop_length_m`` long beyond the footprint in the direction
of travel (forward or backward), ``stop_half_width_m`` wide each side; the slow zone is the
same with the ``slow_*`` sizes. Returns near the tracked person (within
``person_exclusion_m`` of the EMTM position) are not obstacles. A scan return reading 0 (REP
117 ``-inf``, too close to measure) is an obstacle at the sensor.

A scan is judged where its returns are *now*: it was taken ``Health.scan_age_s`` ago (its
latency, plus up to a scan period, plus up to ``lidar_timeout_s`` when scans are lost), and at
1.2 m/s even 0.3 s is more than the stop zone's length; the layer dead-reckons the robot's
pose from the odometry twist each tick (:class:`accompany_gym.geometry.OdometryPath`) and
moves the returns by the motion since the scan. That is exact for what stands still; what
moves on its own is seen where it was when the scan was taken.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from accompany_gym.config import LidarConfig
from accompany_gym.config_base import (
    ConfigBase,
    ConfigError,
    _at_least,
    _at_most,
    _non_negative,
    _positive,
)
from accompany_gym.geometry import OdometryPath, unicycle_step
from accompany_gym.observation import ScanPoints
from accompany_gym.sensors.lidar import beam_angles

STATES = (
    "ok",
    "person_uncertain",
    "slow",
    "person_lost",
    "obstacle_stop",
    "sensor_stale",
    "fault",
)


@dataclass(frozen=True)
class SafetyConfig(ConfigBase):
    """Limits, zones and watchdogs of the safety layer (SI units)."""

    max_speed_mps: float = 1.2
    max_reverse_speed_mps: float = 0.3
    max_turn_rate_radps: float = 1.5
    max_accel_mps2: float = 1.5
    max_angular_accel_radps2: float = 4.0
    stop_decel_mps2: float = 3.0
    stop_angular_decel_radps2: float = 6.0
    #: The robot's footprint radius [m]; None: the policy's ``robot.radius_m``.
    footprint_radius_m: float | None = None
    stop_margin_m: float = 0.05
    stop_length_m: float = 0.3
    stop_half_width_m: float = 0.35
    slow_length_m: float = 1.0
    slow_half_width_m: float = 0.45
    slow_speed_mps: float = 0.4
    stop_min_points: int = 2
    resume_clear_s: float = 0.2
    person_exclusion_m: float = 0.45
    emtm_hold_s: float = 0.5
    lidar_timeout_s: float = 0.35
    odom_timeout_s: float = 0.2
    policy_budget_s: float = 0.02
    #: Give up on an input stream at start if nothing arrived after this long [s].
    startup_timeout_s: float = 5.0
    #: A reading sampled longer than this before it arrived is refused as late [s] (a burst
    #: of queued messages must not look fresh to the watchdogs, which count from arrival).
    max_input_latency_s: float = 0.5
    #: A reading stamped up to this far in the future is accepted (clock offset between a
    #: driver and the run loop); beyond, it is refused [s].
    max_clock_skew_s: float = 0.05

    def __post_init__(self) -> None:
        _positive(
            self,
            "max_speed_mps",
            "max_turn_rate_radps",
            "max_accel_mps2",
            "max_angular_accel_radps2",
            "stop_decel_mps2",
            "stop_angular_decel_radps2",
            "footprint_radius_m",
            "lidar_timeout_s",
            "odom_timeout_s",
            "policy_budget_s",
            "startup_timeout_s",
        )
        _non_negative(
            self,
            "max_reverse_speed_mps",
            "stop_margin_m",
            "stop_length_m",
            "stop_half_width_m",
            "slow_length_m",
            "slow_half_width_m",
            "slow_speed_mps",
            "resume_clear_s",
            "person_exclusion_m",
            "emtm_hold_s",
        )
        _at_most(self, 5.0, "max_speed_mps")
        _at_most(self, 2.0, "max_reverse_speed_mps")
        _at_most(self, 6.0, "max_turn_rate_radps")
        _at_most(self, 10.0, "max_accel_mps2", "stop_decel_mps2")
        _at_most(self, 30.0, "max_angular_accel_radps2", "stop_angular_decel_radps2")
        _at_least(self, 0.5, "stop_decel_mps2", why="a gentler deceleration is no stop")
        _at_least(self, 1.0, "stop_angular_decel_radps2", why="a gentler deceleration is no stop")
        _at_most(self, 2.0, "footprint_radius_m")
        _at_most(self, 1.0, "stop_margin_m")
        _at_least(
            self, 0.1, "stop_length_m", "stop_half_width_m", why="a smaller zone stops nothing"
        )
        _at_most(self, 5.0, "stop_length_m", "stop_half_width_m")
        _at_most(self, 10.0, "slow_length_m", "slow_half_width_m")
        _at_most(self, self.max_speed_mps, "slow_speed_mps")
        _at_most(self, 50, "stop_min_points", why="more points than that ignores small obstacles")
        _at_most(self, 5.0, "resume_clear_s", "emtm_hold_s")
        _at_most(
            self, 1.0, "person_exclusion_m", why="beyond, obstacles beside the person are ignored"
        )
        _at_most(self, 2.0, "lidar_timeout_s", "odom_timeout_s")
        _at_most(self, 0.5, "policy_budget_s")
        _at_most(self, 120.0, "startup_timeout_s")
        _positive(self, "max_input_latency_s")
        _non_negative(self, "max_clock_skew_s")
        _at_most(self, 2.0, "max_input_latency_s", why="older data is no basis to move on")
        _at_most(self, 0.5, "max_clock_skew_s")
        braking = self.max_speed_mps**2 / (2 * self.stop_decel_mps2)
        if braking > self.stop_length_m:
            raise ConfigError(
                f"SafetyConfig: from max_speed_mps {self.max_speed_mps} the robot brakes over "
                f"{braking:.2f} m at stop_decel_mps2 {self.stop_decel_mps2}, beyond its stop zone "
                f"(stop_length_m {self.stop_length_m}): lower the speed, raise the deceleration "
                "or lengthen the zone"
            )
        if self.stop_min_points < 1:
            raise ConfigError(
                f"SafetyConfig.stop_min_points must be >= 1, got {self.stop_min_points}"
            )
        if (
            self.slow_length_m < self.stop_length_m
            or self.slow_half_width_m < self.stop_half_width_m
        ):
            raise ConfigError("SafetyConfig: the slow zone must contain the stop zone")


@dataclass(frozen=True)
class Health:
    """Input health at one tick, on the steady clock.

    Attributes:
        emtm_age_s: since the last *accepted* EMTM sample arrived (inf: never).
        emtm_uncertain: the newest sample is stale, rejected, lost or uncertain.
        lidar_age_s, odom_age_s: since the last scan / odometry message arrived.
        person_xy_m: the tracked person in the robot frame (None when unknown).
        lidar_fault: why the newest scan was refused (None: it was valid).
        scan_age_s: how old the newest scan's data is: now minus the time it was *taken*
            (its latency plus the time since it arrived). The layer moves its returns by
            the robot's own motion since then, dead-reckoned from ``odom_twist``; 0 takes
            the scan as taken now.
        odom_twist: the newest odometry ``(v [m/s], w [rad/s])``, held until the next.
    """

    emtm_age_s: float
    emtm_uncertain: bool
    lidar_age_s: float
    odom_age_s: float
    person_xy_m: tuple[float, float] | None = None
    lidar_fault: str | None = None
    scan_age_s: float = 0.0
    odom_twist: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class SafeCommand:
    v_mps: float
    w_radps: float
    state: str
    reasons: tuple[str, ...] = ()
    latched: bool = False


@dataclass
class _Zone:
    length: float
    half_width: float


class SafetyLayer:
    """See the module docstring. ``dt_s`` is the control period the rate limits use."""

    def __init__(
        self, cfg: SafetyConfig, lidar: LidarConfig, dt_s: float, robot_radius_m: float = 0.25
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ConfigError(f"the control period must be > 0 s, got {dt_s!r}")
        self.cfg = cfg
        self.footprint_m = (
            robot_radius_m if cfg.footprint_radius_m is None else cfg.footprint_radius_m
        )
        self.dt = dt_s
        self._scan = ScanPoints(beam_angles(lidar), lidar.max_range_m, lidar.mount_pose_robot)
        # Covers the oldest scan the watchdogs let through (lidar_timeout_s after it arrived,
        # max_input_latency_s after it was taken) at the control rate.
        history_s = cfg.lidar_timeout_s + cfg.max_input_latency_s + 2 * dt_s
        self._odom_path = OdometryPath(maxlen=math.ceil(history_s / dt_s) + 1)
        self._stop = _Zone(cfg.stop_length_m, cfg.stop_half_width_m)
        self._slow = _Zone(cfg.slow_length_m, cfg.slow_half_width_m)
        self.reset()

    def reset(self) -> None:
        self.v = 0.0
        self.w = 0.0
        self.latched_reason: str | None = None
        self._clear_since = -math.inf
        self._stopping_for_obstacle = False
        self.counts: dict[str, int] = dict.fromkeys(STATES, 0)
        self._odom_path.clear()

    # ------------------------------------------------------------------ faults

    def latch(self, reason: str) -> None:
        """A protective stop that only :meth:`resume` lifts."""
        if self.latched_reason is None:
            self.latched_reason = reason

    def resume(self) -> None:
        """Lifts a latched stop (an operator's explicit decision)."""
        self.latched_reason = None

    # ------------------------------------------------------------------ zones

    def points(
        self,
        ranges: np.ndarray,
        person_xy: tuple[float, float] | None,
        origin: tuple[float, float, float] | None = None,
    ) -> np.ndarray:
        """Scan returns as robot-frame points (2, K), the person's returns removed.

        ``origin``: where the robot was when the scan was taken, in its frame now
        (:meth:`scan_origin`); the returns are moved into the frame of now. The person's
        returns are picked out in the scan's own frame: the person walks with the robot, so
        where they are seen from the robot now is where they were seen from it then.
        """
        r = np.asarray(ranges, dtype=np.float64)
        # numpy, not ScanPoints.points' compiled pass: the layer runs from the first tick,
        # before anything has loaded a compiled kernel (loading one made its first scans 0.4 s
        # late in tests/test_deploy_ros2.py).
        x, y = self._scan.xy(r)
        keep = self._scan.returns(r, x, y, person_xy, self.cfg.person_exclusion_m)
        x, y = x[keep], y[keep]
        if origin is not None:
            x, y = ScanPoints.moved(x, y, origin)
        return np.vstack([x, y])

    def track_odometry(self, twist: tuple[float, float], now_s: float) -> None:
        """Dead-reckons the robot's pose from the odometry twist held since the last tick
        (called by :meth:`filter` each tick; a non-finite twist counts as standing still)."""
        v, w = float(twist[0]), float(twist[1])
        if not (math.isfinite(v) and math.isfinite(w)):
            v, w = 0.0, 0.0
        path = self._odom_path
        pose = (0.0, 0.0, 0.0)  # the odometry frame starts where the first tick finds it
        if path:
            t_prev, pose = path.latest
            dt = now_s - t_prev
            if not dt > 0.0:  # the same tick again, or a clock that stepped back
                return
            pose = unicycle_step(*pose, v, w, dt)
        path.append(now_s, pose, (v, w))

    def scan_origin(self, scan_age_s: float) -> tuple[float, float, float] | None:
        """Where the robot was when a scan ``scan_age_s`` [s] old was taken, in its frame
        now (on the odometry path :meth:`track_odometry` keeps; None for a scan of now)."""
        return self._odom_path.origin(scan_age_s)

    def in_zone(self, pts: np.ndarray, zone: str, direction: float) -> int:
        """How many points lie in the "stop" or "slow" zone for travel direction +1 or -1."""
        z = self._stop if zone == "stop" else self._slow
        c = self.cfg
        x, y = pts[0], pts[1]
        r = self.footprint_m
        near = x * x + y * y <= (r + c.stop_margin_m) ** 2
        xs = x * (1.0 if direction >= 0 else -1.0)
        box = (xs >= 0.0) & (xs <= r + z.length) & (np.abs(y) <= z.half_width)
        return int(np.count_nonzero(near | box))

    # ------------------------------------------------------------------ the filter

    def filter(
        self,
        command: tuple[float, float] | None,
        health: Health,
        ranges: np.ndarray | None,
        now_s: float,
        fault: str | None = None,
    ) -> SafeCommand:
        """One tick. ``command`` None or non-finite latches a fault; so does ``fault``."""
        c = self.cfg
        reasons: list[str] = []
        if fault is not None:
            self.latch(fault)
        if command is None:
            self.latch("no command from the policy")
            v_in, w_in = 0.0, 0.0
        else:
            v_in, w_in = float(command[0]), float(command[1])
            if not (math.isfinite(v_in) and math.isfinite(w_in)):
                self.latch(f"non-finite command {command!r}")
                v_in, w_in = 0.0, 0.0
        state = "ok"
        target_v, target_w = v_in, w_in
        urgent = False
        if self.latched_reason is not None:
            state, urgent = "fault", True
            reasons.append(self.latched_reason)
        if not (health.lidar_age_s <= c.lidar_timeout_s) or ranges is None:  # NaN is stale
            reasons.append(f"no scan for {health.lidar_age_s:.2f} s")
            if state == "ok":
                state, urgent = "sensor_stale", True
        if health.lidar_fault is not None:
            reasons.append(f"scan invalid: {health.lidar_fault}")
            if state == "ok":
                state, urgent = "sensor_stale", True
        if not (health.odom_age_s <= c.odom_timeout_s):
            reasons.append(f"no odometry for {health.odom_age_s:.2f} s")
            if state == "ok":
                state, urgent = "sensor_stale", True
        direction = v_in if abs(v_in) > 1e-3 else self.v
        n_stop = n_slow = 0
        self.track_odometry(health.odom_twist, now_s)
        if ranges is not None and health.lidar_age_s <= c.lidar_timeout_s:
            # A scan is up to lidar_timeout_s + its latency old: at 1.2 m/s that is further
            # than the stop zone reaches, so its returns are placed where they are now.
            origin = self.scan_origin(health.scan_age_s)
            pts = self.points(ranges, health.person_xy_m, origin)
            n_stop = self.in_zone(pts, "stop", direction)
            n_slow = self.in_zone(pts, "slow", direction)
        if n_stop >= c.stop_min_points:
            self._clear_since = math.inf
            self._stopping_for_obstacle = True
        elif self._stopping_for_obstacle:
            if self._clear_since == math.inf:
                self._clear_since = now_s
            if now_s - self._clear_since >= c.resume_clear_s:
                self._stopping_for_obstacle = False
        if self._stopping_for_obstacle:
            reasons.append(f"{n_stop} returns in the stop zone")
            if state == "ok":
                state, urgent = "obstacle_stop", True
        if not (health.emtm_age_s <= c.emtm_hold_s):
            reasons.append(f"person not tracked for {health.emtm_age_s:.2f} s")
            if state == "ok":
                state = "person_lost"
        if state in ("fault", "sensor_stale", "obstacle_stop", "person_lost"):
            target_v, target_w = 0.0, 0.0
        elif n_slow >= c.stop_min_points:
            state = "slow"
            reasons.append(f"{n_slow} returns in the slow-down zone")
            target_v = min(max(target_v, -c.slow_speed_mps), c.slow_speed_mps)
        if state == "ok" and health.emtm_uncertain:
            state = "person_uncertain"
        target_v = min(max(target_v, -c.max_reverse_speed_mps), c.max_speed_mps)
        target_w = min(max(target_w, -c.max_turn_rate_radps), c.max_turn_rate_radps)
        self.v = _ramp(self.v, target_v, c.stop_decel_mps2 if urgent else c.max_accel_mps2, self.dt)
        self.w = _ramp(
            self.w,
            target_w,
            c.stop_angular_decel_radps2 if urgent else c.max_angular_accel_radps2,
            self.dt,
        )
        self.counts[state] += 1
        return SafeCommand(self.v, self.w, state, tuple(reasons), self.latched_reason is not None)


def _ramp(current: float, target: float, rate: float, dt: float) -> float:
    step = rate * dt
    return current + min(max(target - current, -step), step)


__all__ = ["STATES", "Health", "SafeCommand", "SafetyConfig", "SafetyLayer"]
