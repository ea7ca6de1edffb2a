"""The environment's configuration: frozen, validated, JSON-safe dataclasses.

The machinery (strict ``from_dict``, ``to_dict``, ``merged``, the value checks) is in
:mod:`accompany_gym.config_base`. Physical quantities carry SI units in their names. This
module is a leaf of the package: it imports only :mod:`accompany_gym.config_base`; person
motions register their parameter configs in :data:`MOTION_CONFIGS` (from
:mod:`accompany_gym.humans`), so that a scenario can check its ``motion_params`` without an
import back.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from typing import Any

from accompany_gym.config_base import (
    ConfigBase,
    ConfigError,
    _at_least,
    _at_most,
    _choice,
    _non_negative,
    _positive,
    _probability,
    _suggest,
)

#: Person motion name -> the config class of its parameters. Filled by accompany_gym.humans
#: when it is imported (``import accompany_gym`` does that first).
MOTION_CONFIGS: dict[str, type[ConfigBase]] = {}


def motion_config(name: str, params: Any = None) -> ConfigBase:
    """The validated config of person motion ``name`` (unknown names and keys raise ConfigError)."""
    if name not in MOTION_CONFIGS:
        known = ", ".join(MOTION_CONFIGS) or "(none registered: import accompany_gym first)"
        raise ConfigError(
            f"unknown person motion {name!r}; choose one of {known}.{_suggest(name, list(MOTION_CONFIGS))}"
        )
    return MOTION_CONFIGS[name].from_dict(dict(params or {}), _where=f"motion {name!r}")


# ----------------------------------------------------------------------------- robot


@dataclass(frozen=True)
class RobotConfig(ConfigBase):
    """A differential-drive robot, modelled as a unicycle at its wheel-axle midpoint.

    The command ``(v, w)`` is saturated to the speed limits, then rate-limited by the
    acceleration limits, then (optionally) delayed, then applied by the wheels.
    """

    radius_m: float = 0.25
    mass_kg: float = 30.0
    max_speed_mps: float = 1.5
    max_turn_rate_radps: float = 2.0
    max_accel_mps2: float = 3.0
    max_angular_accel_radps2: float = 6.0
    #: Distance of the controlled point P ahead of the axle (the paper's d).
    control_point_offset_m: float = 0.2
    wheel_base_m: float = 0.4
    #: Optional wheel-speed limit: |v| + |w| wheel_base/2 <= max_wheel_speed_mps.
    max_wheel_speed_mps: float | None = None
    actuation_delay_s: float = 0.0

    def __post_init__(self) -> None:
        _positive(
            self,
            "radius_m",
            "mass_kg",
            "max_speed_mps",
            "max_turn_rate_radps",
            "max_accel_mps2",
            "max_angular_accel_radps2",
            "wheel_base_m",
            "max_wheel_speed_mps",
        )
        _non_negative(self, "control_point_offset_m", "actuation_delay_s")


@dataclass(frozen=True)
class PersonConfig(ConfigBase):
    """The accompanied person's body and the limits every person motion obeys."""

    radius_m: float = 0.2
    max_speed_mps: float = 2.0
    max_accel_mps2: float = 3.0
    max_turn_rate_radps: float = 3.0
    max_turn_accel_radps2: float = 12.0
    #: Whether the person steers around obstacles ahead (on top of the scripted intent).
    avoid_obstacles: bool = True
    avoid_lookahead_m: float = 3.0
    avoid_clearance_m: float = 0.35
    #: Gain pulling the heading back to the intended heading after an avoidance [1/s].
    heading_gain_per_s: float = 1.5
    #: Walk *with* the robot as with a partner: slow down when it falls behind the person's
    #: shoulder line by more than companion_slow_lag_m, stand and wait beyond
    #: companion_wait_lag_m, resume as it rejoins; and step around it like an obstacle.
    #: False: the indifferent walker of the paper's scenarios.
    companion: bool = False
    companion_slow_lag_m: float = 0.5
    companion_wait_lag_m: float = 2.0
    #: Multiplies every motion's walking speed (a replayed recording plays this much faster);
    #: the domain randomisation draws it per episode.
    speed_scale: float = 1.0

    def __post_init__(self) -> None:
        _positive(
            self,
            "radius_m",
            "max_speed_mps",
            "max_accel_mps2",
            "max_turn_rate_radps",
            "max_turn_accel_radps2",
            "avoid_lookahead_m",
        )
        _non_negative(self, "avoid_clearance_m", "heading_gain_per_s", "companion_slow_lag_m")
        _at_most(self, 10.0, "companion_slow_lag_m", "companion_wait_lag_m")
        _positive(self, "speed_scale")
        _at_most(self, 3.0, "speed_scale")
        if self.companion_wait_lag_m <= self.companion_slow_lag_m:
            raise ConfigError(
                "PersonConfig.companion_wait_lag_m must exceed companion_slow_lag_m"
            )
        if self.max_speed_mps > 2.0 + 1e-9:
            raise ConfigError(
                f"PersonConfig.max_speed_mps must be <= 2.0 (a brisk human walk), got {self.max_speed_mps}"
            )


@dataclass(frozen=True)
class FormationConfig(ConfigBase):
    """The desired side-by-side formation: separation and side (alpha_d = +-pi/2)."""

    rho_d_m: float = 1.0
    #: "left": the robot walks on the person's left (alpha_d = +pi/2); "right": alpha_d = -pi/2.
    side: str = "left"

    def __post_init__(self) -> None:
        _positive(self, "rho_d_m")
        _choice(self, "side", ("left", "right"))

    @property
    def alpha_d_rad(self) -> float:
        return math.pi / 2 if self.side == "left" else -math.pi / 2


# ----------------------------------------------------------------------------- sensors


@dataclass(frozen=True)
class EmtmConfig(ConfigBase):
    """Electromagnetic tracker (AmfiTrack-like): transmitter on the robot, receiver on the person.

    Position noise has standard deviation ``pos_noise_std_m`` up to ``ref_range_m`` and grows as
    ``(r / ref_range_m)**4`` beyond, capped at ``pos_noise_cap_m`` (the field falls as r^-3, so
    the signal-to-noise ratio of a pose falls steeply with range). Heading noise scales the
    same way. A smooth static bias field (metal distortion) of amplitude ``bias_amplitude_m``
    is drawn per episode. Dropouts come in bursts (a two-state Markov chain per sample) and
    every sample beyond ``max_range_m`` is lost.
    """

    #: Samples are taken on physics steps: a rate above ctrl rate x sim_substeps is capped there.
    rate_hz: float = 30.0
    latency_s: float = 0.02
    max_range_m: float = 4.0
    ref_range_m: float = 1.5
    uncertain_range_m: float = 2.5
    pos_noise_std_m: float = 0.005
    pos_noise_cap_m: float = 0.3
    yaw_noise_std_rad: float = 0.01
    yaw_noise_cap_rad: float = 0.5
    bias_amplitude_m: float = 0.01
    bias_wavelength_m: float = 2.0
    #: Probability per sample of entering a dropout burst, and of leaving one.
    dropout_start_prob: float = 0.002
    dropout_end_prob: float = 0.3
    #: Transmitter pose in the robot's base frame (axle midpoint) [m, m, rad].
    transmitter_pose_robot: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: A sample whose quality is below this is reported LOST: the gate the deployment's EMTM
    #: driver applies (:mod:`accompany_gym.deploy.emtm`), applied in simulation too so that a
    #: policy sees the same status from the same sample on both sides.
    reject_quality: float = 0.1

    def __post_init__(self) -> None:
        _positive(self, "rate_hz", "max_range_m", "ref_range_m", "uncertain_range_m")
        _at_most(self, 1000.0, "rate_hz")
        _at_most(self, 100.0, "max_range_m", "ref_range_m", "uncertain_range_m")
        _probability(self, "reject_quality")
        _positive(self, "bias_wavelength_m")
        _non_negative(
            self,
            "latency_s",
            "pos_noise_std_m",
            "pos_noise_cap_m",
            "yaw_noise_std_rad",
            "yaw_noise_cap_rad",
            "bias_amplitude_m",
        )
        _probability(self, "dropout_start_prob", "dropout_end_prob")

    @classmethod
    def noise_free(cls, **kwargs: Any) -> EmtmConfig:
        """An ideal tracker: no noise, bias, dropouts or latency (the paper's simulation)."""
        return cls(**kwargs).without_noise()

    def without_noise(self) -> EmtmConfig:
        """This tracker's geometry and rates, with no noise, bias, dropouts or latency."""
        return dataclasses.replace(
            self,
            latency_s=0.0,
            pos_noise_std_m=0.0,
            yaw_noise_std_rad=0.0,
            bias_amplitude_m=0.0,
            dropout_start_prob=0.0,
        )


@dataclass(frozen=True)
class LidarConfig(ConfigBase):
    """A 2-D scanning LiDAR at the robot's axle midpoint (plus ``mount_pose_robot``).

    Beam ``i`` points at ``angle_min_rad + i * fov_rad / num_beams`` in the sensor frame. Ranges
    beyond ``max_range_m`` are "no return"; a dropped beam is "invalid". In the observation
    both read as ``max_range_m`` (see :mod:`accompany_gym.observation`).
    """

    num_beams: int = 360
    fov_rad: float = 2 * math.pi
    angle_min_rad: float = -math.pi
    max_range_m: float = 10.0
    min_range_m: float = 0.05
    rate_hz: float = 10.0
    latency_s: float = 0.0
    range_noise_std_m: float = 0.01
    dropout_prob: float = 0.01
    mount_pose_robot: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.num_beams < 1 or self.num_beams > 8192:
            raise ConfigError(f"LidarConfig.num_beams must be in 1..8192, got {self.num_beams}")
        _positive(self, "fov_rad", "max_range_m", "rate_hz")
        _at_most(self, 1000.0, "rate_hz")
        _at_most(self, 200.0, "max_range_m")
        _non_negative(self, "min_range_m", "latency_s", "range_noise_std_m")
        _probability(self, "dropout_prob")
        if self.fov_rad > 2 * math.pi + 1e-9:
            raise ConfigError(f"LidarConfig.fov_rad must be <= 2 pi, got {self.fov_rad}")
        if self.min_range_m >= self.max_range_m:
            raise ConfigError("LidarConfig.min_range_m must be below max_range_m")

    @classmethod
    def noise_free(cls, **kwargs: Any) -> LidarConfig:
        return cls(**kwargs).without_noise()

    def without_noise(self) -> LidarConfig:
        """This scanner's layout and rate, with no range noise, dropouts or latency."""
        return dataclasses.replace(self, range_noise_std_m=0.0, dropout_prob=0.0, latency_s=0.0)


@dataclass(frozen=True)
class OdometryConfig(ConfigBase):
    """Wheel odometry: the robot's measured twist, with white noise and an optional drift."""

    speed_noise_std_mps: float = 0.01
    turn_rate_noise_std_radps: float = 0.01
    #: Random-walk drift of the turn-rate bias [rad/s per sqrt(s)]; 0 disables drift.
    turn_rate_drift_radps_per_sqrt_s: float = 0.0

    def __post_init__(self) -> None:
        _non_negative(
            self,
            "speed_noise_std_mps",
            "turn_rate_noise_std_radps",
            "turn_rate_drift_radps_per_sqrt_s",
        )


# ----------------------------------------------------------------------------- reward


@dataclass(frozen=True)
class RewardConfig(ConfigBase):
    """Reward weights. ``info["reward_terms"]`` has exactly these keys; reward = their sum.

    Per step: ``alive`` is added; ``rho, alpha, beta`` weigh the squared formation errors
    against the exact equilibrium; ``v, w`` the squared velocity perturbation ``u - u_d``;
    ``smoothness`` the squared command change per step (normalised by the limits);
    ``collision`` is charged on a collision step; ``lost`` when the person is lost.
    """

    alive: float = 1.0
    rho: float = 1.0
    alpha: float = 0.5
    beta: float = 0.2
    v: float = 0.05
    w: float = 0.02
    smoothness: float = 0.5
    collision: float = 20.0
    lost: float = 20.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                raise ConfigError(f"RewardConfig.{f.name} must be finite, got {value!r}")


# ----------------------------------------------------------------------------- scenario


@dataclass(frozen=True)
class ObstacleConfig(ConfigBase):
    """Obstacles of an episode.

    Fixed obstacles are given in the world frame. Path obstacles are placed along the person's
    *nominal* path (its scripted motion rolled out without obstacles): ``(s_m, lateral_m,
    radius_m)`` puts a circle at arc length ``s_m`` with ``lateral_m`` to the left of the path
    (``lateral_m = rho_d`` puts it on the robot's nominal path when the robot walks on the left).
    Random obstacles are drawn per episode near the nominal path but off the person's own
    corridor; moving ones shuttle back and forth across it.
    """

    circles_world: tuple[tuple[float, float, float], ...] = ()
    segments_world: tuple[tuple[float, float, float, float], ...] = ()
    #: Boxes as (centre x, centre y, length, width, yaw).
    boxes_world: tuple[tuple[float, float, float, float, float], ...] = ()
    on_path: tuple[tuple[float, float, float], ...] = ()
    random_circles: int = 0
    random_boxes: int = 0
    random_moving: int = 0
    random_radius_m: tuple[float, float] = (0.2, 0.5)
    random_lateral_m: tuple[float, float] = (-4.0, 4.0)
    #: Keep random obstacles this far from the person's nominal path (surface to path).
    person_corridor_m: float = 0.6
    moving_speed_mps: float = 0.4
    #: The LiDAR sees a wall's free end (a door jamb, a hallway's end) as a post of this
    #: radius, set back along the wall so that it ends where the wall does: a wall segment has
    #: no thickness, and seen along its own line (from inside a doorway) its end is edge-on to
    #: every beam. Only the LiDAR sees the posts (contacts, the walkers and the crowd keep the
    #: bare segments; the opening's width is the same). 0: bare segments.
    wall_end_radius_m: float = 0.05

    def __post_init__(self) -> None:
        for c in self.circles_world + self.on_path:
            if not (c[2] > 0 and math.isfinite(c[2])):
                raise ConfigError(f"ObstacleConfig: circle radius must be > 0, got {c}")
        for b in self.boxes_world:
            if not (b[2] > 0 and b[3] > 0):
                raise ConfigError(f"ObstacleConfig: box length and width must be > 0, got {b}")
        for name in ("random_circles", "random_boxes", "random_moving"):
            if getattr(self, name) < 0:
                raise ConfigError(f"ObstacleConfig.{name} must be >= 0")
        _at_most(self, 100, "random_circles", "random_boxes", "random_moving")
        _at_most(self, 5.0, "moving_speed_mps")
        n_fixed = len(self.circles_world) + len(self.segments_world) + len(self.boxes_world)
        if n_fixed + len(self.on_path) > 10_000:
            raise ConfigError("ObstacleConfig: at most 10,000 fixed obstacles")
        lo, hi = self.random_radius_m
        if not (0 < lo <= hi):
            raise ConfigError(
                f"ObstacleConfig.random_radius_m must be 0 < low <= high, got {self.random_radius_m}"
            )
        _non_negative(self, "person_corridor_m", "moving_speed_mps", "wall_end_radius_m")
        _at_most(self, 0.5, "wall_end_radius_m")


@dataclass(frozen=True)
class ScenarioConfig(ConfigBase):
    """What the person does and where the robot starts.

    ``motion`` names a person motion of :mod:`accompany_gym.humans` and ``motion_params`` its
    parameters (checked by that motion's own config). The robot starts at the desired formation
    plus an offset drawn uniformly from ``[start_offset_low, start_offset_high]`` in
    ``(rho [m], alpha [rad], beta [rad])``; a positive alpha offset puts the robot *behind* its
    slot on either side. ``start_moving``: the robot starts at the equilibrium velocity.
    """

    motion: str = "random_walk"
    motion_params: dict[str, Any] = field(default_factory=dict)
    start_offset_low: tuple[float, float, float] = (-0.3, -0.4, -0.3)
    start_offset_high: tuple[float, float, float] = (0.3, 0.4, 0.3)
    start_moving: bool = True
    obstacles: ObstacleConfig = field(default_factory=ObstacleConfig)
    #: The episode's length [s]: truncated after ``round(duration_s / ctrl_dt_s)`` control
    #: steps, whatever the rate; obstacles near the path are placed along this much of the
    #: person's nominal walk.
    duration_s: float = 60.0

    def __post_init__(self) -> None:
        motion_config(self.motion, self.motion_params)  # raises ConfigError with details
        _positive(self, "duration_s")
        _at_most(self, 3600.0, "duration_s", why="episodes of at most an hour")
        for lo, hi in zip(self.start_offset_low, self.start_offset_high):
            if lo > hi:
                raise ConfigError("ScenarioConfig.start_offset_low must be <= start_offset_high")


# ----------------------------------------------------------------------------- crowd

CROWD_GOALS = (
    "crossing", "streams", "random", "mixed", "oncoming", "overtaking", "standing", "routes"
)
BEHAVIORS = {"ORCA": "ORCABehavior", "HRVO": "HRVOBehavior", "HL": "HLBehavior",
             "SocialForce": "SocialForceBehavior"}


@dataclass(frozen=True)
class CrowdConfig(ConfigBase):
    """Bystanders around the pair (``count`` 0: none).

    Args:
        count: number of bystanders.
        speed_mean_mps, speed_std_mps: their preferred walking speeds, drawn per bystander
            (about 1.3 +- 0.25 m/s for pedestrians), clipped to [speed_min_mps, speed_max_mps].
        radius_m: body radius.
        goals: "crossing", "streams", "random", "mixed", "oncoming", "overtaking",
            "standing" or "routes" (see :mod:`accompany_gym.humans.crowd`).
        margin_m: the crowd's area is the person's nominal path inflated by this much.
        area_world: instead, an axis-aligned box (x_lo, y_lo, x_hi, y_hi) [m] in the world
            (a room): where bystanders start and find their destinations.
        routes: for ``goals="routes"``: polylines ((x, y), ...) [m] in the world; bystander k
            walks route k modulo their number from a random point along it, waypoint by
            waypoint, and back again at its end (a way around a corner).
        stubborn: the first ``stubborn`` bystanders do not give way to anyone (navground's
            Dummy behaviour: straight to their destination); with ``goals="oncoming"`` they
            come head-on along the robot's line.
        slow_speed_mps, fast_speed_mps: ``goals="overtaking"``: half the bystanders walk
            ahead of the pair at the slow speed, half come from behind at the fast one.
        legs: the LiDAR sees each bystander as two legs (discs of ``leg_radius_m``,
            ``leg_spacing_m`` apart across the walking direction, swinging fore and aft by up
            to ``leg_swing_m`` once per ``stride_m`` walked) instead of one body disc; bodies
            still collide. Real 2-D LiDARs at shin height see legs.
        replay: the bystanders are the other pedestrians of the person's recording (the
            replay motion), walking as recorded and reacting to nobody
            (:mod:`accompany_gym.humans.replay_crowd`); ``count`` and the fields above about
            goals and speeds do not apply, ``radius_m`` does.
        see_robot: bystanders avoid the robot (False: it is invisible to them).
        behavior: the navground behaviour ("ORCA", "HRVO", "HL", "SocialForce").
        horizon_s: how far ahead the behaviour looks [s].
        safety_margin_m: extra clearance the behaviour keeps [m].
        stall_s: a bystander slower than 0.05 m/s for this long gets a new destination [s].
        keep_clear_m: no bystander starts closer than this to the person or the robot [m].
        external_margin_m: the person and the robot are larger by this much to the crowd:
            ORCA-like behaviours expect every neighbour to take half of an avoidance, which a
            person or a robot driven by the simulator does not, so bystanders would otherwise
            pass a standing robot in contact [m].
    """

    count: int = 0
    speed_mean_mps: float = 1.3
    speed_std_mps: float = 0.25
    speed_min_mps: float = 0.5
    speed_max_mps: float = 2.0
    radius_m: float = 0.25
    goals: str = "mixed"
    margin_m: float = 5.0
    see_robot: bool = True
    behavior: str = "ORCA"
    horizon_s: float = 5.0
    safety_margin_m: float = 0.05
    stall_s: float = 3.0
    keep_clear_m: float = 1.5
    external_margin_m: float = 0.15
    area_world: tuple[float, float, float, float] | None = None
    routes: tuple[tuple[tuple[float, float], ...], ...] = ()
    stubborn: int = 0
    slow_speed_mps: float = 0.6
    fast_speed_mps: float = 1.7
    replay: bool = False
    legs: bool = False
    leg_radius_m: float = 0.06
    leg_spacing_m: float = 0.2
    leg_swing_m: float = 0.15
    stride_m: float = 1.4

    @property
    def enabled(self) -> bool:
        """Whether the scene has bystanders (engine-driven or replayed)."""
        return self.replay or self.count > 0

    def __post_init__(self) -> None:
        if self.count < 0:
            raise ConfigError(f"CrowdConfig.count must be >= 0, got {self.count}")
        _at_most(self, 200, "count")
        _positive(self, "speed_mean_mps", "speed_min_mps", "speed_max_mps", "radius_m")
        _positive(self, "horizon_s", "stall_s")
        _non_negative(
            self, "speed_std_mps", "margin_m", "safety_margin_m", "keep_clear_m", "external_margin_m"
        )
        _at_most(self, 1.0, "external_margin_m")
        _at_most(self, 3.0, "speed_mean_mps", "speed_min_mps", "speed_max_mps")
        _at_most(self, 1.0, "radius_m")
        _at_most(self, 50.0, "margin_m")
        if self.speed_min_mps > self.speed_max_mps:
            raise ConfigError("CrowdConfig.speed_min_mps must not exceed speed_max_mps")
        _choice(self, "goals", CROWD_GOALS)
        _choice(self, "behavior", tuple(BEHAVIORS))
        if not 0 <= self.stubborn <= self.count:
            raise ConfigError(
                f"CrowdConfig.stubborn must be in [0, count={self.count}], got {self.stubborn}"
            )
        _positive(self, "slow_speed_mps", "fast_speed_mps")
        _at_most(self, 3.0, "slow_speed_mps", "fast_speed_mps")
        _positive(self, "leg_radius_m", "stride_m")
        _non_negative(self, "leg_spacing_m", "leg_swing_m")
        _at_most(self, 5.0, "stride_m")
        if self.leg_radius_m + 0.5 * self.leg_spacing_m > self.radius_m + 1e-9:
            raise ConfigError(
                "CrowdConfig: the legs must fit in the body: leg_radius_m + leg_spacing_m / 2 "
                f"= {self.leg_radius_m + 0.5 * self.leg_spacing_m:.3f} m > radius_m = {self.radius_m} m"
            )
        if self.leg_swing_m > self.radius_m:
            raise ConfigError(f"CrowdConfig.leg_swing_m must be <= radius_m = {self.radius_m} m")
        if self.area_world is not None:
            x0, y0, x1, y1 = self.area_world
            if not (x1 - x0 >= 1.0 and y1 - y0 >= 1.0):
                raise ConfigError(
                    "CrowdConfig.area_world must be (x_lo, y_lo, x_hi, y_hi) with each side at "
                    f"least 1 m, got {self.area_world}"
                )
        if self.goals == "routes" and not self.routes:
            raise ConfigError('CrowdConfig: goals="routes" needs routes=((x, y), ...) polylines')
        for i, route in enumerate(self.routes):
            if len(route) < 2:
                raise ConfigError(f"CrowdConfig.routes[{i}] needs at least 2 points, got {route}")



# ----------------------------------------------------------------------------- randomisation

Range = tuple[float, float]


@dataclass(frozen=True)
class RandomizeConfig(ConfigBase):
    """Domain randomisation: each range ``(low, high)`` is drawn uniformly at every reset from
    the episode's seed (its own stream: the walk, the obstacles and the noise draws stay as
    they were); ``None`` keeps the configured value. Factors (``*_scale``) multiply the
    configured values. The observation layout and the action's scale (fractions of the
    configured ``robot.max_speed_mps`` and ``max_turn_rate_radps``) never change; the drive
    saturates at the episode's limits. The drawn config of the episode is
    ``env.unwrapped.episode_cfg``; :meth:`apply` makes it from one uniform number per field.

    Args:
        emtm_latency_s, lidar_latency_s: sensor latencies [s].
        emtm_noise_scale: factor on the EMTM position and yaw noise.
        lidar_noise_scale: factor on the LiDAR range noise and dropout probability.
        odometry_noise_scale: factor on the odometry noise.
        robot_max_speed_scale: factor on the robot's speed and turn-rate limits.
        robot_accel_scale: factor on its acceleration limits.
        actuation_delay_s: the drive's delay [s].
        person_speed_scale: factor on the person's walking speed (``person.speed_scale``).
        crowd_count: the number of bystanders, integers ``(low, high)`` inclusive.
    """

    emtm_latency_s: Range | None = None
    lidar_latency_s: Range | None = None
    emtm_noise_scale: Range | None = None
    lidar_noise_scale: Range | None = None
    odometry_noise_scale: Range | None = None
    robot_max_speed_scale: Range | None = None
    robot_accel_scale: Range | None = None
    actuation_delay_s: Range | None = None
    person_speed_scale: Range | None = None
    crowd_count: tuple[int, int] | None = None

    #: Largest value allowed for each range's high end.
    LIMITS: typing.ClassVar[dict[str, float]] = {
        "emtm_latency_s": 1.0,
        "lidar_latency_s": 1.0,
        "emtm_noise_scale": 10.0,
        "lidar_noise_scale": 10.0,
        "odometry_noise_scale": 10.0,
        "robot_max_speed_scale": 2.0,
        "robot_accel_scale": 5.0,
        "actuation_delay_s": 0.5,
        "person_speed_scale": 2.0,
        "crowd_count": 200,
    }

    def __post_init__(self) -> None:
        for name, limit in self.LIMITS.items():
            rng = getattr(self, name)
            if rng is None:
                continue
            lo, hi = rng
            scale = name.endswith("_scale")
            if not (0 <= lo <= hi <= limit) or (scale and lo <= 0):
                raise ConfigError(
                    f"RandomizeConfig.{name} must be (low, high) with "
                    f"{'0 <' if scale else '0 <='} low <= high <= {limit}, got {rng}"
                )

    @property
    def enabled(self) -> bool:
        return any(getattr(self, name) is not None for name in self.LIMITS)

    def apply(self, cfg: EnvConfig, unit: typing.Sequence[float]) -> EnvConfig:
        """The episode's config: ``cfg`` with each range set at ``low + u (high - low)``,
        ``u`` from ``unit`` (one number in [0, 1] per field of :attr:`LIMITS`, in order)."""
        if len(unit) != len(self.LIMITS):
            raise ValueError(f"apply needs {len(self.LIMITS)} numbers in [0, 1], got {len(unit)}")
        at = dict(zip(self.LIMITS, unit))

        def value(name: str, default: float) -> float:
            rng = getattr(self, name)
            if rng is None:
                return default
            return rng[0] + float(at[name]) * (rng[1] - rng[0])

        rep = dataclasses.replace
        e, li, o, r = cfg.emtm, cfg.lidar, cfg.odometry, cfg.robot
        f_emtm = value("emtm_noise_scale", 1.0)
        f_lidar = value("lidar_noise_scale", 1.0)
        f_odom = value("odometry_noise_scale", 1.0)
        f_speed = value("robot_max_speed_scale", 1.0)
        f_acc = value("robot_accel_scale", 1.0)
        count = cfg.crowd.count
        if self.crowd_count is not None:
            lo, hi = self.crowd_count
            count = min(int(lo + math.floor(float(at["crowd_count"]) * (hi - lo + 1))), hi)
        return rep(
            cfg,
            emtm=rep(
                e,
                latency_s=value("emtm_latency_s", e.latency_s),
                pos_noise_std_m=e.pos_noise_std_m * f_emtm,
                yaw_noise_std_rad=e.yaw_noise_std_rad * f_emtm,
            ),
            lidar=rep(
                li,
                latency_s=value("lidar_latency_s", li.latency_s),
                range_noise_std_m=li.range_noise_std_m * f_lidar,
                dropout_prob=min(li.dropout_prob * f_lidar, 1.0),
            ),
            odometry=rep(
                o,
                speed_noise_std_mps=o.speed_noise_std_mps * f_odom,
                turn_rate_noise_std_radps=o.turn_rate_noise_std_radps * f_odom,
            ),
            robot=rep(
                r,
                max_speed_mps=r.max_speed_mps * f_speed,
                max_turn_rate_radps=r.max_turn_rate_radps * f_speed,
                max_accel_mps2=r.max_accel_mps2 * f_acc,
                max_angular_accel_radps2=r.max_angular_accel_radps2 * f_acc,
                actuation_delay_s=value("actuation_delay_s", r.actuation_delay_s),
            ),
            person=rep(cfg.person, speed_scale=value("person_speed_scale", cfg.person.speed_scale)),
            crowd=rep(cfg.crowd, count=count),
            randomize=RandomizeConfig(),
        )


# ----------------------------------------------------------------------------- env


@dataclass(frozen=True)
class EnvConfig(ConfigBase):
    """Everything that defines a SideBySide environment."""

    ctrl_dt_s: float = 1.0 / 30.0
    #: Physics steps per control step. The robot and person are integrated exactly (ZOH
    #: unicycle), so one is enough in free space; more refine contacts and let sensors
    #: sample faster than the control rate.
    sim_substeps: int = 1
    #: The person counts as lost (episode terminated) when rho exceeds this.
    rho_lost_m: float = 4.0
    #: "sensors": only what the robot's sensors give; "privileged": plus the true state.
    observation: str = "sensors"
    #: Ages in the observation saturate here (a sensor silent for longer reads this age).
    max_age_s: float = 5.0
    #: Tolerances that count as "in formation" for info["in_formation"] and is_success.
    formation_tolerance: tuple[float, float, float] = (0.2, 0.25, 0.35)
    #: Fraction of steps in formation (and no collision) for is_success.
    success_fraction: float = 0.8
    robot: RobotConfig = field(default_factory=RobotConfig)
    person: PersonConfig = field(default_factory=PersonConfig)
    formation: FormationConfig = field(default_factory=FormationConfig)
    emtm: EmtmConfig = field(default_factory=EmtmConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    crowd: CrowdConfig = field(default_factory=CrowdConfig)
    randomize: RandomizeConfig = field(default_factory=RandomizeConfig)

    def __post_init__(self) -> None:
        _positive(self, "ctrl_dt_s", "rho_lost_m", "max_age_s")
        _at_least(self, 1e-3, "ctrl_dt_s", why="a control rate of at most 1 kHz")
        _at_most(self, 1.0, "ctrl_dt_s", why="a control rate of at least 1 Hz")
        if self.sim_substeps < 1:
            raise ConfigError(f"EnvConfig.sim_substeps must be >= 1, got {self.sim_substeps}")
        _at_most(self, 100, "sim_substeps")
        _at_most(self, 100.0, "rho_lost_m")
        _at_most(self, 60.0, "max_age_s")
        _choice(self, "observation", ("sensors", "privileged"))
        _probability(self, "success_fraction")
        if self.rho_lost_m <= self.formation.rho_d_m:
            raise ConfigError("EnvConfig.rho_lost_m must exceed formation.rho_d_m")
        if self.randomize.enabled:  # every draw must be a valid config: check both ends now
            for end in (0.0, 1.0):
                try:
                    self.randomize.apply(self, [end] * len(self.randomize.LIMITS))
                except ConfigError as exc:
                    raise ConfigError(
                        f"randomize: at the {'low' if end == 0 else 'high'} end of its ranges "
                        f"the config is invalid: {exc}"
                    ) from exc
        if self.crowd.replay and self.scenario.motion != "replay":
            raise ConfigError(
                "crowd.replay replays the other pedestrians of the person's recording, so the "
                f"person must replay one too (scenario.motion 'replay', not "
                f"{self.scenario.motion!r}): use SideBySideCrowdReplay-v0"
            )
        # A body moving farther than its radius in one physics step can pass through a thin
        # wall between two contact checks: refuse it, with the substeps that would do.
        bodies = (
            ("robot", self.robot.max_speed_mps, self.robot.radius_m),
            ("person", self.person.max_speed_mps, self.person.radius_m),
        )
        fast = [(b, v, r) for b, v, r in bodies if v * self.sim_dt_s >= r]
        if fast:
            need = max(math.floor(v * self.ctrl_dt_s / r) + 1 for _, v, r in bodies)
            body, speed, radius = fast[0]
            raise ConfigError(
                f"EnvConfig: the {body} can move {speed * self.sim_dt_s:.3f} m in one physics "
                f"step (max speed {speed} m/s x {self.sim_dt_s:.4f} s), not less than its "
                f"radius {radius} m, and could pass through walls: set sim_substeps to at "
                f"least {need} (or a shorter ctrl_dt_s)"
            )

    @property
    def sim_dt_s(self) -> float:
        return self.ctrl_dt_s / self.sim_substeps

    @property
    def max_steps(self) -> int:
        """Control steps in an episode: the scenario's duration at this control rate."""
        return max(1, math.ceil(self.scenario.duration_s / self.ctrl_dt_s - 1e-6))
