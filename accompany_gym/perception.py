"""From the robot's own sensors to the person's state: what every controller consumes.

Pipeline (paper Fig. 2, with the corrections of docs/model.md to eq. 1):

1. **Odometry frame.** The robot's pose is dead-reckoned from the odometry twist (exact
   zero-order-hold unicycle); the EMTM reading (person in the robot frame) is converted into
   that frame.
2. **Moving average** over the last ``window`` tracker samples of the person's position and
   heading (headings averaged as unit vectors). It delays by ``(window - 1)/2`` samples.
3. **Walk model (eqs. 1-2), causal.** Eq. 1 is a centred difference that needs a future
   sample; here it is centred one sample back: ``v = |p(k) - p(k-2)| / (2 tau)`` is the speed
   one sample ago, and ``w = wrap(th(k) - th(k-2)) / (2 tau)``. The heading is the EMTM's own
   orientation, which the non-holonomic model says equals eq. 1's ``atan2`` of the velocity
   and which is far less noisy than a differentiated position (eq. 1's heading was tried:
   docs/experiments.md).
4. **Latency compensation.** The filtered pose describes the person ``age + filter delay``
   ago; it is propagated to *now* with the walk model at the estimated ``(v, w)``.
5. **Dropouts.** Without a new valid sample the estimate coasts on the walk model and is
   flagged ``stale``; after ``lost_after_s`` it is ``lost``; after a gap longer than that the
   filter is re-baselined (old samples dropped) when tracking returns.

Lag of the estimates, in samples of the tracker: position 0 after compensation (a constant-
velocity assumption over ``age + (window-1)/2``), speed 1 + (window-1)/2, turn rate the same,
plus the sample age.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from accompany_gym.geometry import (
    OdometryPath,
    compose_pose,
    unicycle_step,
    wrap_angle,
)
from accompany_gym.interaction import zeta_from_poses
from accompany_gym.observation import EmtmPose, EmtmStatus

Pose = tuple[float, float, float]


@dataclass(frozen=True)
class PersonEstimate:
    """What the perception gives a controller at one control step.

    Attributes:
        zeta: estimated ``(rho, alpha, beta)`` at the robot's controlled point.
        person_velocity: estimated ``(v_h [m/s], w_h [rad/s])``.
        person_pose_odom: estimated person pose in the odometry frame, now.
        robot_pose_odom: dead-reckoned robot axle pose.
        valid: a usable estimate (tracking, or coasting for less than ``lost_after_s``).
        stale: no new valid sample this step (coasting).
        lost: no valid sample for ``lost_after_s`` or more (or never).
        age_s: age of the newest valid sample.
        velocity_valid: the velocity has been estimated (it needs two samples after a reset
            or a re-baseline); before that ``person_velocity`` reads (0, 0).
    """

    zeta: tuple[float, float, float]
    person_velocity: tuple[float, float]
    person_pose_odom: Pose
    robot_pose_odom: Pose
    valid: bool
    stale: bool
    lost: bool
    age_s: float
    velocity_valid: bool = True


class PersonTracker:
    """Turns observations (``emtm_pose``, ``emtm_status``, ``odom_twist``) into a PersonEstimate.

    Args:
        ctrl_dt_s: control period [s].
        control_point_offset_m: the robot's d (zeta is measured to the point ahead of the axle).
        sample_period_s: the tracker's sample period (the eq. 1 step ``tau``).
        window: moving-average length in samples (1 disables it).
        lost_after_s: coast this long on the walk model before declaring the person lost.
        compensate_latency: propagate the estimate by the sample age and filter delay.
    """

    def __init__(
        self,
        ctrl_dt_s: float,
        control_point_offset_m: float,
        sample_period_s: float | None = None,
        window: int = 5,
        lost_after_s: float = 0.5,
        compensate_latency: bool = True,
    ) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1 sample, got {window}")
        self.dt = ctrl_dt_s
        self.d = control_point_offset_m
        self.tau = sample_period_s or ctrl_dt_s
        self.window = window
        self.lost_after = lost_after_s
        self.compensate = compensate_latency
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.robot: Pose = (0.0, 0.0, 0.0)
        self.t = 0.0
        #: The window's samples (t, x, y, cos yaw, sin yaw).
        self._raw: deque[tuple[float, float, float, float, float]] = deque(maxlen=self.window)
        self._filt: deque[tuple[float, float, float, float]] = deque(maxlen=3)
        self._last_sample_t = -math.inf
        self._v = 0.0
        self._w = 0.0
        self._first = True
        self.twist = (0.0, 0.0)
        self.n_updates = 0
        self.last_estimate: PersonEstimate | None = None
        # The dead-reckoned path of the last HISTORY_S.
        self._path = OdometryPath(maxlen=math.ceil(self.HISTORY_S / self.dt) + 1)

    #: How far back :meth:`robot_pose_at` follows the dead-reckoned path [s].
    HISTORY_S = 1.0

    def robot_pose_at(self, age_s: float) -> Pose:
        """The robot's odometry pose ``age_s`` [s] before now: on the dead-reckoned path
        (exact under its zero-order hold, between control steps too) for the last
        :attr:`HISTORY_S`, stepped back along the oldest twist before that."""
        if not self._path or not age_s > 0.0:
            return self.robot
        return self._path.pose_at(self.t - age_s)

    def scan_origin(self, age_s: float) -> Pose | None:
        """Where the robot was when a scan ``age_s`` old was taken, in its frame now (None
        for a scan of now, or an age that is not a finite time >= 0): a 10 Hz LiDAR under a
        30 Hz controller is up to 67 ms old, 0.1 m at 1.5 m/s, more than the braking
        shield's margin (``accompany_gym.observation.ScanPoints.xy`` moves the returns)."""
        return self._path.origin(age_s)

    def config_key(self) -> tuple[Any, ...]:
        """Everything that fixes the estimates: two trackers with equal keys fed the same
        observations give the same estimates (so one can serve both, e.g. expert and features)."""
        return (
            self.dt,
            self.d,
            self.tau,
            self.window,
            self.lost_after,
            self.compensate,
        )

    def update(self, obs: dict[str, np.ndarray]) -> PersonEstimate:
        """Consumes one observation (one control step) and returns the estimate for now
        (also kept as :attr:`last_estimate`; :attr:`n_updates` counts the calls).

        Non-finite readings are not used: a bad odometry twist is replaced by the last good
        one, a bad EMTM reading counts as no new sample.
        """
        self.n_updates += 1
        self.last_estimate = self._update(obs)
        return self.last_estimate

    def _update(self, obs: dict[str, np.ndarray]) -> PersonEstimate:
        twist = obs["odom_twist"]
        v_o, w_o = float(twist[0]), float(twist[1])
        if math.isfinite(v_o) and math.isfinite(w_o) and abs(v_o) < 1e3 and abs(w_o) < 1e3:
            self.twist = (v_o, w_o)
        else:
            v_o, w_o = self.twist
        if self._first:
            self._first = False
        else:
            self.robot = unicycle_step(*self.robot, v_o, w_o, self.dt)
            self.t += self.dt
        self._path.append(self.t, self.robot, (v_o, w_o))
        status = EmtmStatus.decode(obs["emtm_status"])
        pose_ok = all(map(math.isfinite, EmtmPose.decode(obs["emtm_pose"]))) and all(
            map(math.isfinite, status)
        )
        age = status.age_s if pose_ok else math.inf
        valid_now = pose_ok and status.newest_valid
        t_sample = self.t - age
        new = pose_ok and 0.0 <= age < 1e3 and t_sample > self._last_sample_t + 1e-6
        if new and (status.newest_valid or age <= self.lost_after):
            # The pose in the observation is from the newest *valid* sample, taken at t - age.
            if t_sample - self._last_sample_t > self.lost_after:
                self._raw.clear()
                self._filt.clear()
            self._last_sample_t = t_sample
            px, py, pyaw = EmtmPose.decode(obs["emtm_pose"])
            # The robot pose at the sample time: step back along the current twist (exact for
            # a constant twist over the age).
            robot_then = unicycle_step(*self.robot, v_o, w_o, -age) if age > 0 else self.robot
            person = compose_pose(robot_then, (px, py, pyaw))
            self._raw.append(
                (t_sample, person[0], person[1], math.cos(person[2]), math.sin(person[2]))
            )
            self._filt.append(self._average())
            self._estimate_velocity()
        stale = not new or not valid_now
        since = self.t - self._last_sample_t
        lost = not self._filt or since > self.lost_after
        if not self._filt:
            return PersonEstimate(
                (math.nan, math.nan, math.nan),
                (0.0, 0.0),
                (math.nan,) * 3,
                self.robot,
                valid=False,
                stale=True,
                lost=True,
                age_s=math.inf,
                velocity_valid=False,
            )
        t_f, x, y, yaw = self._filt[-1]
        pose: Pose = (x, y, yaw)
        if self.compensate:
            lag = self.t - t_f
            if lag > 0:
                pose = unicycle_step(x, y, yaw, self._v, self._w, lag)
        zeta = zeta_from_poses(pose, self.robot, self.d)
        return PersonEstimate(
            zeta,
            (self._v, self._w),
            pose,
            self.robot,
            valid=not lost,
            stale=stale,
            lost=lost,
            age_s=since,
            velocity_valid=len(self._filt) >= 2,
        )

    def _average(self) -> tuple[float, float, float, float]:
        # One pass, each sum plainly in order from 0 (sum() of floats up to Python 3.11, so
        # the same numbers there; 3.12's sum() compensates); the heading's cosine and sine
        # are kept with each sample, not recomputed per call.
        t = x = y = c = s = 0.0
        for rt, rx, ry, rc, rs in self._raw:
            t += rt
            x += rx
            y += ry
            c += rc
            s += rs
        n = len(self._raw)
        return t / n, x / n, y / n, math.atan2(s, c)

    def _estimate_velocity(self) -> None:
        f = self._filt
        if len(f) < 2:
            return
        a, b = f[0], f[-1]  # two samples apart when full: centred one sample back
        span = b[0] - a[0]
        if span <= 0:
            return
        vx, vy = (b[1] - a[1]) / span, (b[2] - a[2]) / span
        self._w = wrap_angle(b[3] - a[3]) / span
        h = b[3]
        # Forward speed: the velocity's component along the heading (eq. 2: no side-slip).
        self._v = max(0.0, vx * math.cos(h) + vy * math.sin(h))
