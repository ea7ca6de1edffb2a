"""SideBySideEnv: a robot learns to walk beside a person."""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from accompany_gym.compiled import py_clamp
from accompany_gym.config import EnvConfig, RewardConfig
from accompany_gym.geometry import world_to_body
from accompany_gym.humans import PersonState, Walker, make_motion
from accompany_gym.humans.crowd import Crowd, Legs
from accompany_gym.humans.replay_crowd import ReplayCrowd
from accompany_gym.interaction import (
    equilibrium,
    equilibrium_values,
    formation_state_flat,
    robot_pose_from_zeta,
)
from accompany_gym.observation import (
    NUM_NEAREST_OBSTACLES,
    ObservationLayout,
    encode_scan,
    sensor_observation,
)
from accompany_gym.scenarios import PRESETS, resolve_config
from accompany_gym.sensors import EmtmSensor, LidarSensor, Odometry
from accompany_gym.world import CONTACT_TOLERANCE_M, DiffDrive, NominalPath, World, build_obstacles
from accompany_gym.world.obstacles import wall_end_posts
from accompany_gym.world.walls import Walls

# Appending a stream keeps the others as they were (SeedSequence children are indexed).
_STREAMS = ("motion", "obstacles", "start", "emtm", "lidar", "odometry", "crowd", "randomize")
#: Walls farther than this across the person's heading do not narrow the way [m].
WALL_RAY_M = 10.0
#: Clearance the formation needs between the robot (or the person) and a wall [m].
FIT_MARGIN_M = 0.1


class StepState(NamedTuple):
    """What one control step produced: the input of the reward, the termination and ``info``.

    Poses are (x [m], y [m], yaw [rad]) in the world; ``zeta`` is (rho [m], alpha [rad],
    beta [rad]); velocities and commands are (v [m/s], w [rad/s]).
    """

    zeta: tuple[float, float, float]
    zeta_desired: tuple[float, float, float]
    zeta_error: tuple[float, float, float]
    u_desired: tuple[float, float]
    robot_pose: tuple[float, float, float]
    person: PersonState
    min_obstacle_distance_m: float
    person_distance_m: float
    bystander_distance_m: float  # to the nearest bystander, surface to surface (inf: none)
    free_width_m: float  # wall to wall across the person's heading, through the person
    formation_fits: bool  # a slot beside the person (either side) is clear of walls
    in_formation: bool
    velocity: tuple[float, float]  # executed by the drive
    command: tuple[float, float]  # commanded this step
    last_command: tuple[float, float]  # commanded the step before
    collision: str | None  # "obstacle", "bystander", "person" or None
    person_lost: bool  # rho beyond EnvConfig.rho_lost_m
    #: Who moved into whom on a collision: "robot" when the robot closed in faster than the
    #: other (always against a wall or a static obstacle), else what hit it; None: no contact.
    collision_mover: str | None = None
    #: (left, right): whether each side's slot is clear of walls.
    formation_fits_sides: tuple[bool, bool] = (True, True)
    #: A bystander's disc crosses the line from the person to the robot.
    bystander_between: bool = False
    #: (robot towards the nearest bystander, that bystander towards the robot) [m/s], the
    #: speeds of approach along the line between them over the last step (0: no bystanders).
    bystander_closing_mps: tuple[float, float] = (0.0, 0.0)


def reward_terms(state: StepState, weights: RewardConfig, robot: Any) -> dict[str, float]:
    """The reward's terms (keys: the fields of RewardConfig; the reward is their sum)."""
    e = state.zeta_error
    u_err_v = state.velocity[0] - state.u_desired[0]
    u_err_w = state.velocity[1] - state.u_desired[1]
    dv = (state.command[0] - state.last_command[0]) / robot.max_speed_mps
    dw = (state.command[1] - state.last_command[1]) / robot.max_turn_rate_radps
    w = weights
    return {
        "alive": w.alive,
        "rho": -w.rho * e[0] * e[0],
        "alpha": -w.alpha * e[1] * e[1],
        "beta": -w.beta * e[2] * e[2],
        "v": -w.v * u_err_v * u_err_v,
        "w": -w.w * u_err_w * u_err_w,
        "smoothness": -w.smoothness * (dv * dv + dw * dw),
        "collision": -w.collision if state.collision else 0.0,
        "lost": -w.lost if state.person_lost else 0.0,
    }


def is_terminated(state: StepState) -> bool:
    """An episode ends on a collision (obstacle, bystander or person) or when the person is
    lost."""
    return bool(state.collision is not None or state.person_lost)


class SideBySideEnv(gym.Env[dict[str, np.ndarray], np.ndarray]):
    """A differential-drive robot accompanies a walking person side by side.

    ## Description
    The person walks (a scripted, random or replayed motion obeying the non-holonomic walk
    model). The robot must hold the formation ``zeta_d = (rho_d, alpha_d, beta_d)`` beside them
    (paper: "MPC-Based Human-Accompanying Control Strategy ..."), track their velocity and
    avoid obstacles. ``beta_d`` and the desired velocity ``u_d`` are the exact equilibrium for
    the person's current velocity (on a curve the outer partner walks faster, and
    ``beta_d != 0`` when the controlled point is ahead of the axle).

    ## Action Space
    ``Box(-1, 1, (2,), float32)``: forward speed and turn rate as fractions of
    ``robot.max_speed_mps`` and ``robot.max_turn_rate_radps``. Out-of-range and infinite values
    are clipped to [-1, 1]; a wrong shape, a non-numeric value or NaN raises ``ValueError``
    before anything changes. The drive then applies acceleration limits and any actuation delay.

    ## Observation Space
    A ``Dict`` of the robot's own sensor readings (EMTM pose and status, LiDAR scan and its age,
    odometry twist); see :mod:`accompany_gym.observation`. ``observation="privileged"`` adds
    the true state.

    ## Rewards
    Per step, the sum of ``info["reward_terms"]`` whose keys are the fields of
    :class:`~accompany_gym.config.RewardConfig`: ``+alive``, minus weighted squared errors of
    rho, alpha, beta and of ``u - u_d``, minus a smoothness cost on the command change, minus
    ``collision`` on a collision and ``lost`` when the person is lost.

    ## Episode End
    Terminated on a collision with an obstacle or the person, or when ``rho > rho_lost_m``.
    Truncated by the registered time limit, or when a replayed track ends.

    ## Arguments
    ``gym.make(id, render_mode=None, config=None, noise_free=False, recording=None, path=None,
    person_id=None, random_track=None, **overrides)``: ``config`` an :class:`~accompany_gym.config.EnvConfig`
    or dict; ``overrides`` deep-merge onto the preset (e.g. ``lidar={"num_beams": 64}``);
    ``noise_free`` makes EMTM, LiDAR and odometry ideal (the paper's simulation); ``recording``
    (a shipped one, e.g. ``"biwi_hotel"``) or ``path`` (a file), ``person_id`` and
    ``random_track`` select the replayed walk (``SideBySideReplay-v0``).

    ## Version History
    * v0: initial release.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 30}  # noqa: RUF012 (gymnasium API)

    def __init__(
        self,
        render_mode: str | None = None,
        *,
        preset: str = "default",
        config: EnvConfig | Mapping[str, Any] | None = None,
        noise_free: bool = False,
        path: str | None = None,
        recording: str | None = None,
        person_id: int | None = None,
        random_track: bool | None = None,
        **overrides: Any,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        cfg = resolve_config(
            preset,
            config,
            overrides,
            {"recording": recording, "path": path, "person_id": person_id, "random_track": random_track},
            noise_free,
        )
        self.preset = PRESETS[preset]
        self.cfg = cfg
        self.render_mode = render_mode
        self.layout = ObservationLayout.from_config(cfg)
        self._obs_space = self.layout.space()
        self.observation_space = self._obs_space  # type: ignore[assignment]
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self._motion = make_motion(cfg.scenario.motion, cfg.scenario.motion_params)
        self._alpha_d = cfg.formation.alpha_d_rad
        self._d = cfg.robot.control_point_offset_m
        self._renderer: Any = None
        self._ready = False

    # ------------------------------------------------------------------ reset

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        sim_dt = self.cfg.sim_dt_s
        root = np.random.SeedSequence(int(self.np_random.integers(2**63)))
        rngs = dict(zip(_STREAMS, (np.random.default_rng(s) for s in root.spawn(len(_STREAMS)))))
        # Domain randomisation: this episode's sensors, drive, walking speed and crowd size.
        rand = self.cfg.randomize
        cfg = self.episode_cfg = (
            rand.apply(self.cfg, rngs["randomize"].uniform(size=len(rand.LIMITS)).tolist())
            if rand.enabled
            else self.cfg
        )

        motion = copy.deepcopy(self._motion)
        motion.reset(rngs["motion"], cfg.person, sim_dt)
        walker = Walker(motion, cfg.person, sim_dt)
        person = walker.state

        path = None
        obs_cfg = cfg.scenario.obstacles
        if (
            obs_cfg.on_path
            or obs_cfg.random_circles
            or obs_cfg.random_boxes
            or obs_cfg.random_moving
            or (cfg.crowd.count and not cfg.crowd.replay)
        ):
            path = _nominal_path(walker, cfg.scenario.duration_s)

        # Robot start: the formation plus an offset; +alpha offset = behind the slot.
        rho_d = cfg.formation.rho_d_m
        eq = equilibrium(rho_d, self._alpha_d, person.v, person.w, self._d)
        off = rngs["start"].uniform(cfg.scenario.start_offset_low, cfg.scenario.start_offset_high)
        side = 1.0 if self._alpha_d > 0 else -1.0
        zeta0 = (
            rho_d + float(off[0]),
            self._alpha_d + side * float(off[1]),
            eq.beta_d + float(off[2]),
        )
        robot_pose = robot_pose_from_zeta(person.pose, zeta0, self._d)
        v0, w0 = (eq.v_d, eq.w_d) if cfg.scenario.start_moving else (0.0, 0.0)
        v0, w0 = DiffDrive(cfg.robot, cfg.ctrl_dt_s).saturate(v0, w0)

        keep_clear = [
            (robot_pose[0], robot_pose[1], cfg.robot.radius_m + 0.3),
            (person.x, person.y, cfg.person.radius_m + 0.3),
        ]
        obstacles = build_obstacles(
            obs_cfg, path, rngs["obstacles"], keep_clear, cfg.person.radius_m
        )
        # Where the formation fits: the map's walls across the person's heading.
        self._walls = Walls(np.asarray(obs_cfg.segments_world, dtype=np.float64))
        # What the LiDAR sees of the walls' free ends (ObstacleConfig.wall_end_radius_m).
        posts = (
            wall_end_posts(obs_cfg.segments_world, obs_cfg.wall_end_radius_m)
            if obs_cfg.wall_end_radius_m > 0.0
            else []
        )
        self._wall_posts = (
            (np.array([p[:2] for p in posts]), np.array([p[2] for p in posts])) if posts else None
        )
        self.crowd: Crowd | ReplayCrowd | None = None
        if cfg.crowd.replay:
            track = getattr(motion, "track", None)
            assert track is not None  # EnvConfig checks the motion is a replay
            self.crowd = ReplayCrowd(
                cfg.crowd,
                motion.cfg,  # type: ignore[attr-defined]
                track,
                sim_dt,
                cfg.scenario.duration_s,
                (robot_pose[0], robot_pose[1], cfg.robot.radius_m),
            )
            if not self.crowd.count:  # nobody else in the recording's window
                self.crowd = None
        elif cfg.crowd.count:
            assert path is not None
            self.crowd = Crowd(
                cfg.crowd,
                rngs["crowd"],
                np.column_stack([path.x, path.y]),
                obstacles,
                (person.x, person.y, cfg.person.radius_m),
                (robot_pose[0], robot_pose[1], cfg.robot.radius_m),
                sim_dt,
            )
        if self.crowd is not None:
            # Bystanders are driven circles of the obstacle geometry: the LiDAR, the distances
            # (and so collisions and the robot's push-out) and the person's own avoidance see
            # them like any moving obstacle; pymunk does not need them (a contact ends the
            # episode).
            self._bystanders = np.array(
                [obstacles.add_driven_circle(x, y, cfg.crowd.radius_m) for x, y in self.crowd.positions],
                dtype=np.int64,
            )
            # Added last and together: a slice of the circles.
            self._bystander_span = (int(self._bystanders[0]), int(self._bystanders[-1]) + 1)
        self._legs = (
            Legs(cfg.crowd, self.crowd.positions)
            if self.crowd is not None and cfg.crowd.legs
            else None
        )

        self.world = World(
            obstacles,
            robot_pose,
            cfg.robot.radius_m,
            cfg.robot.mass_kg,
            person,
            cfg.person.radius_m,
        )
        self.walker = walker
        self.drive = DiffDrive(cfg.robot, cfg.ctrl_dt_s, v0, w0)
        self.emtm = EmtmSensor(cfg.emtm, rngs["emtm"])
        self.lidar = LidarSensor(cfg.lidar, rngs["lidar"])
        self.odometry = Odometry(cfg.odometry, rngs["odometry"])
        self.nominal_path = path
        self.t = 0.0
        self.steps = 0
        self.steps_in_formation = 0
        self.had_collision = False
        self.last_cmd = (v0, w0)
        self.emtm.warm_start(robot_pose, person.pose)
        self._lidar_update(warm=True)
        self._lidar_obs: np.ndarray | None = None
        self._lidar_obs_t = math.nan
        self._odom = self.odometry.measure(v0, w0, cfg.ctrl_dt_s)
        self._ready = True
        self._max_steps = cfg.max_steps
        self._centres_before: np.ndarray | None = None
        self._person_before: tuple[float, float] | None = None
        self._moving_circles = bool(np.any(self.world.obstacles.moving))
        state = self.state = self._step_state((v0, w0), (v0, w0), (v0, w0))
        info = self._info(state, {k: 0.0 for k in cfg.reward.to_dict()})
        if self.render_mode == "human":
            self.render()
        return self._observation(state), info

    # ------------------------------------------------------------------ step

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        a = _validate_action(action)
        rc = self.cfg.robot
        command = (a[0] * rc.max_speed_mps, a[1] * rc.max_turn_rate_radps)
        velocity = self._simulate(command)
        state = self.state = self._step_state(velocity, command, self.last_cmd)
        self.last_cmd = command
        terms = reward_terms(state, self.cfg.reward, rc)
        reward = float(sum(terms.values()))
        if state.collision:
            self.had_collision = True
        if state.in_formation:
            self.steps_in_formation += 1
        terminated = is_terminated(state)
        truncated = self.steps >= self._max_steps or bool(
            self.walker.motion.finished(self.walker.t)
        )
        info = self._info(state, terms)
        if self.render_mode == "human":
            self.render()
        return self._observation(state), reward, terminated, truncated, info

    def _simulate(self, command: tuple[float, float]) -> tuple[float, float]:
        """One control period: the drive, the person, physics and sensors; returns the
        executed (v [m/s], w [rad/s])."""
        cfg = self.cfg
        v, w = self.drive.apply(*command)
        sim_dt = cfg.sim_dt_s
        world = self.world
        obstacles = world.obstacles
        # Where the moving circles were: their displacement over the step tells who moved into
        # whom (a scene without them keeps None: nothing there moves).
        if self._moving_circles:
            self._centres_before = obstacles.centres.copy()
        self._person_before = (world.person.x, world.person.y)
        crowd = self.crowd
        companion = cfg.person.companion
        for _ in range(cfg.sim_substeps):
            person = world.person
            if companion:
                rx, ry, _ = world.robot_pose()
                self.walker.companion = (rx, ry, cfg.robot.radius_m)
            person_next = self.walker.step(obstacles)
            driven = None
            if crowd is not None:
                rx, ry, ryaw = world.robot_pose()
                driven = crowd.step(
                    sim_dt,
                    (person.x, person.y, person.v * math.cos(person.yaw), person.v * math.sin(person.yaw)),
                    (rx, ry, v * math.cos(ryaw), v * math.sin(ryaw)),
                )
            world.step(v, w, person_next, sim_dt, driven)
            if self._legs is not None and driven is not None:
                self._legs.step(driven, sim_dt)
            self.t = world.t
            self.emtm.update(self.t, world.robot_pose(), person_next.pose)
            self._lidar_update()
        self.steps += 1
        self._odom = self.odometry.measure(v, w, cfg.ctrl_dt_s)
        return v, w

    # ------------------------------------------------------------------ pieces

    def scan_circles(self) -> tuple[np.ndarray, np.ndarray]:
        """Every disc the LiDAR sees now: centres (N, 2) [m], radii (N,) [m] (obstacles, the
        person, the bystanders' bodies or, with ``crowd.legs``, their legs, and the posts at
        the walls' free ends, ``ObstacleConfig.wall_end_radius_m``)."""
        centres, radii = self.world.lidar_circles()
        if self._legs is not None:
            keep = np.ones(len(radii), dtype=bool)
            keep[self._bystanders] = False
            legs, leg_r = self._legs.circles(centres[self._bystanders])
            centres = np.concatenate([centres[keep], legs])
            radii = np.concatenate([radii[keep], leg_r])
        if self._wall_posts is not None:
            centres = np.concatenate([centres, self._wall_posts[0]])
            radii = np.concatenate([radii, self._wall_posts[1]])
        return centres, radii

    def _lidar_update(self, warm: bool = False) -> None:
        world = self.world
        if not warm and not self.lidar.clock.due(self.t):
            return
        centres, radii = self.scan_circles()
        if warm:
            self.lidar.warm_start(world.robot_pose(), centres, radii, world.obstacles.segments)
        else:
            self.lidar.update(self.t, world.robot_pose(), centres, radii, world.obstacles.segments)

    def _step_state(
        self,
        velocity: tuple[float, float],
        command: tuple[float, float],
        last_command: tuple[float, float],
    ) -> StepState:
        world = self.world
        person = world.person
        robot_pose = world.robot_pose()
        rho_d = self.cfg.formation.rho_d_m
        rx, ry, ryaw = robot_pose
        zeta, zeta_d, u_d, err, _ = formation_state_flat(
            person.x, person.y, person.yaw, person.v, person.w, rx, ry, ryaw, self._d, rho_d,
            self._alpha_d,
        )
        tol = self.cfg.formation_tolerance
        d_obs = world.robot_obstacle_distance()
        d_person = world.robot_person_distance()
        d_by, between, closing = math.inf, False, (0.0, 0.0)
        if self.crowd is not None:
            d_by, between, closing = self._bystander_terms(robot_pose, person, velocity[0])
        width, fits_left, fits_right = math.inf, True, True
        if len(self._walls):
            left, right = self._walls.across(person.x, person.y, person.yaw, WALL_RAY_M)
            width = left + right
            # The configured side's slot is zeta_d; the other side's at its own equilibrium.
            own_fits = self._slot_fits(
                person, left if self._alpha_d > 0 else right, self._alpha_d, zeta_d[2]
            )
            other_fits = self._slot_fits(person, right if self._alpha_d > 0 else left, -self._alpha_d)
            fits_left, fits_right = (
                (own_fits, other_fits) if self._alpha_d > 0 else (other_fits, own_fits)
            )
        collision = None
        if d_obs <= CONTACT_TOLERANCE_M:
            collision = "bystander" if d_by <= d_obs + 1e-12 else "obstacle"
        elif d_person <= CONTACT_TOLERANCE_M:
            collision = "person"
        mover = None
        if collision is not None:
            mover = self._collision_mover(collision, robot_pose, person, velocity[0])
        return StepState(
            zeta=zeta,
            zeta_desired=zeta_d,
            zeta_error=err,
            u_desired=u_d,
            robot_pose=robot_pose,
            person=person,
            min_obstacle_distance_m=d_obs,
            person_distance_m=d_person,
            bystander_distance_m=d_by,
            free_width_m=width,
            formation_fits=fits_left or fits_right,
            formation_fits_sides=(fits_left, fits_right),
            in_formation=abs(err[0]) <= tol[0] and abs(err[1]) <= tol[1] and abs(err[2]) <= tol[2],
            velocity=velocity,
            command=command,
            last_command=last_command,
            collision=collision,
            person_lost=zeta[0] > self.cfg.rho_lost_m,
            collision_mover=mover,
            bystander_between=between,
            bystander_closing_mps=closing,
        )

    def _circle_velocities(self, idx: np.ndarray) -> np.ndarray:
        """Velocities (K, 2) [m/s] of circles ``idx`` over the last control step (0 at reset)."""
        before = self._centres_before
        now = self.world.obstacles.centres
        if before is None or before.shape != now.shape:
            return np.zeros((len(idx), 2))
        return (now[idx] - before[idx]) / self.cfg.ctrl_dt_s

    def _bystander_terms(
        self, robot_pose: tuple[float, float, float], person: PersonState, v_robot: float
    ) -> tuple[float, bool, tuple[float, float]]:
        """Distance to the nearest bystander (surface to surface), whether one stands between
        the person and the robot, and the two speeds of approach with the nearest."""
        r_by = self.cfg.crowd.radius_m
        lo, hi = self._bystander_span
        c = self.world.obstacles.centres[lo:hi]
        rx, ry, yaw = robot_pose
        # One pass in plain Python (faster than numpy for tens of discs): the nearest, and
        # whether a disc meets the segment person -> robot.
        ex, ey = rx - person.x, ry - person.y
        inv = 1.0 / max(ex * ex + ey * ey, 1e-12)
        r2 = r_by * r_by
        best, k, between = math.inf, 0, False
        for i, (x, y) in enumerate(c.tolist()):
            dx, dy = x - rx, y - ry
            d2 = dx * dx + dy * dy
            if d2 < best:
                best, k = d2, i
            if not between:
                wx, wy = x - person.x, y - person.y
                t = (wx * ex + wy * ey) * inv
                t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
                gx, gy = wx - t * ex, wy - t * ey
                between = gx * gx + gy * gy < r2
        dxk, dyk = float(c[k, 0]) - rx, float(c[k, 1]) - ry
        dist_k = float(np.hypot(dxk, dyk))
        d_by = dist_k - r_by - self.cfg.robot.radius_m
        n = max(dist_k, 1e-9)
        nx, ny = dxk / n, dyk / n
        robot_app = v_robot * (math.cos(yaw) * nx + math.sin(yaw) * ny)
        vbx, vby = self._circle_velocities(np.array([lo + k]))[0]
        by_app = -(float(vbx) * nx + float(vby) * ny)
        return d_by, between, (robot_app, by_app)

    def _slot_fits(
        self, person: PersonState, room_m: float, alpha_rad: float, beta_rad: float | None = None
    ) -> bool:
        """Whether the slot on side ``alpha_rad`` fits among the walls: ``room_m`` [m] (the
        walls' distance on that side, across the person's heading) holds the robot at
        ``rho_d`` with ``FIT_MARGIN_M`` to spare, and no wall comes within that margin of the
        robot, at the slot's ``beta_rad`` (None: that side's equilibrium, computed only when
        there is room), on the straight line from the person to the slot."""
        clearance = self.cfg.robot.radius_m + FIT_MARGIN_M
        rho_d = self.cfg.formation.rho_d_m
        if room_m < rho_d + clearance:
            return False
        if beta_rad is None:
            beta_rad = equilibrium_values(rho_d, alpha_rad, person.v, person.w, self._d)[0]
        slot = robot_pose_from_zeta(person.pose, (rho_d, alpha_rad, beta_rad), self._d)
        return bool(self._walls.clear((person.x, person.y), (slot[0], slot[1]), clearance))

    def _collision_mover(
        self,
        collision: str,
        robot_pose: tuple[float, float, float],
        person: PersonState,
        v_robot: float,
    ) -> str:
        """Who moved into whom: "robot" when its speed of approach along the line of centres
        is at least the other's (walls and static obstacles never move), else ``collision``."""
        x, y, yaw = robot_pose
        if collision == "person":
            other = (person.x, person.y)
            before = self._person_before
            if before is None:  # at reset: their walk
                vo = (person.v * math.cos(person.yaw), person.v * math.sin(person.yaw))
            else:  # how they moved over the step (a walker the walls push sideways too)
                dt = self.cfg.ctrl_dt_s
                vo = ((person.x - before[0]) / dt, (person.y - before[1]) / dt)
        else:
            obs = self.world.obstacles
            if not obs.num_circles:
                return "robot"
            d_c = np.hypot(obs.centres[:, 0] - x, obs.centres[:, 1] - y) - obs.radii
            i = int(np.argmin(d_c))
            if not obs.moving[i] or obs.min_distance(x, y, 0.0) < float(d_c[i]) - 1e-9:
                return "robot"  # a static circle, or a wall or box nearer than any circle
            other = (float(obs.centres[i, 0]), float(obs.centres[i, 1]))
            v = self._circle_velocities(np.array([i]))[0]
            vo = (float(v[0]), float(v[1]))
        dx, dy = other[0] - x, other[1] - y
        n = max(math.hypot(dx, dy), 1e-9)
        nx, ny = dx / n, dy / n
        robot_app = v_robot * (math.cos(yaw) * nx + math.sin(yaw) * ny)
        other_app = -(vo[0] * nx + vo[1] * ny)
        return "robot" if robot_app >= other_app else collision

    def _info(self, state: StepState, reward_terms: dict[str, float]) -> dict[str, Any]:
        person = state.person
        steps = max(self.steps, 1)
        success = (
            not self.had_collision
        ) and self.steps_in_formation >= self.cfg.success_fraction * steps
        # The vectors are views of one float64 array made fresh each step (one conversion
        # instead of nine; no two share an element).
        drive = self.drive
        vec = np.array(
            (
                *state.zeta,
                *state.zeta_desired,
                *state.zeta_error,
                person.v,
                person.w,
                *person.pose,
                drive.v,
                drive.w,
                *state.robot_pose,
                *state.u_desired,
                *state.bystander_closing_mps,
            ),
            np.float64,
        )
        return {
            "zeta": vec[0:3],
            "zeta_desired": vec[3:6],
            "zeta_error": vec[6:9],
            "person_velocity": vec[9:11],
            "person_pose": vec[11:14],
            "robot_velocity": vec[14:16],
            "robot_pose": vec[16:19],
            "u_desired": vec[19:21],
            "min_obstacle_distance_m": float(state.min_obstacle_distance_m),
            "person_distance_m": float(state.person_distance_m),
            "bystander_distance_m": float(state.bystander_distance_m),
            "free_width_m": float(state.free_width_m),
            "formation_fits": bool(state.formation_fits),
            "formation_fits_sides": state.formation_fits_sides,
            "collision": state.collision is not None,
            "collision_with": state.collision,
            "collision_mover": state.collision_mover,
            "bystander_between": bool(state.bystander_between),
            "bystander_closing_mps": vec[21:23],
            "person_lost": bool(state.person_lost),
            "in_formation": bool(state.in_formation),
            "reward_terms": reward_terms,
            "is_success": bool(success),
            "t_s": self.t,
        }

    def _observation(self, state: StepState) -> dict[str, np.ndarray]:
        layout = self.layout
        latest, last_valid = self.emtm.read(self.t)
        scan, t_scan = self.lidar.read(self.t)
        if self._lidar_obs is None or t_scan != self._lidar_obs_t:
            assert scan is not None
            enc = scan.observed  # encoded with the scan (the same numbers, a test)
            self._lidar_obs = (
                encode_scan(scan.ranges, layout.lidar_max_range_m) if enc is None else enc
            )
            self._lidar_obs_t = t_scan
        obs = sensor_observation(
            layout, latest, last_valid, self._lidar_obs, t_scan, self._odom, self.t
        )
        if layout.privileged:
            obs.update(self._privileged(state))
        return obs

    def _privileged(self, state: StepState) -> dict[str, np.ndarray]:
        space = self._obs_space
        person = state.person

        def box(key: str, values: Any) -> np.ndarray:
            sp: spaces.Box = space[key]  # type: ignore[assignment]
            return np.clip(np.asarray(values, np.float32), sp.low, sp.high)

        x, y, yaw = state.robot_pose
        obs = self.world.obstacles
        near = np.tile(
            np.array([self.layout.lidar_max_range_m, 0.0], np.float32), (NUM_NEAREST_OBSTACLES, 1)
        )
        pts = _surface_points(obs, x, y)
        if len(pts):
            order = np.argsort(np.hypot(pts[:, 0] - x, pts[:, 1] - y))[:NUM_NEAREST_OBSTACLES]
            for k, i in enumerate(order):
                near[k] = world_to_body(float(pts[i, 0]), float(pts[i, 1]), x, y, yaw)
        return {
            "zeta": box("zeta", state.zeta),
            "zeta_desired": box("zeta_desired", state.zeta_desired),
            "person_velocity": box("person_velocity", (person.v, person.w)),
            "robot_velocity": box("robot_velocity", (self.drive.v, self.drive.w)),
            "nearest_obstacles": box("nearest_obstacles", near.reshape(-1)),
        }

    # ------------------------------------------------------------------ render / misc

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn(
                "render() called without a render_mode; pass render_mode='rgb_array' or 'human'"
            )
            return None
        if not self._ready:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            from accompany_gym.rendering import Renderer

            self._renderer = Renderer(self.render_mode, self.metadata["render_fps"])
        return self._renderer.draw(self)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None  # pygame surfaces do not pickle; a copy draws its own
        return state


def _validate_action(action: Any) -> tuple[float, float]:
    if (
        type(action) is np.ndarray
        and action.shape == (2,)
        and action.dtype.kind == "f"
        and action.dtype.itemsize <= 8  # tolist() gives Python floats (not long doubles)
    ):
        # What a policy gives: read the two numbers as they are (float32 -> float is exact).
        a0, a1 = action.tolist()
        if a0 == a0 and a1 == a1:
            return py_clamp(a0, -1.0, 1.0), py_clamp(a1, -1.0, 1.0)
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"action must be 2 numbers (speed, turn rate) in [-1, 1], got {action!r}"
        ) from exc
    if a.shape != (2,):
        raise ValueError(
            f"action must have shape (2,) = (speed, turn rate) in [-1, 1], got shape {a.shape}"
        )
    a0, a1 = float(a[0]), float(a[1])
    if a0 != a0 or a1 != a1:
        raise ValueError(f"action contains NaN: {a.tolist()}; give finite values in [-1, 1]")
    return py_clamp(a0, -1.0, 1.0), py_clamp(a1, -1.0, 1.0)


def _nominal_path(walker: Walker, horizon_s: float) -> NominalPath:
    """The person's walk without obstacles, previewed at 10 Hz.

    Motions tie their randomness to time, so the coarse preview follows the real walk to
    within about 0.2 m over 20 s; it only serves to place obstacles near the path.
    """
    fast = getattr(walker.motion, "nominal_path", None)
    if fast is not None and walker.limits.speed_scale == 1.0:  # a vectorised preview
        s, x, y, yaw = fast(horizon_s)
    else:
        s, x, y, yaw = walker.preview(horizon_s, 0.1)
    return NominalPath(np.asarray(s), np.asarray(x), np.asarray(y), np.asarray(yaw))


def _surface_points(obs: Any, x: float, y: float) -> np.ndarray:
    """Nearest surface point of every circle and segment to (x, y), (N, 2)."""
    pts = []
    if obs.num_circles:
        d = np.column_stack([x - obs.centres[:, 0], y - obs.centres[:, 1]])
        n = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        pts.append(obs.centres + d * (obs.radii / n)[:, None])
    if len(obs.segments):
        seg = obs.segments
        ex, ey = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
        len2 = np.maximum(ex * ex + ey * ey, 1e-12)
        t = np.clip(((x - seg[:, 0]) * ex + (y - seg[:, 1]) * ey) / len2, 0, 1)
        pts.append(np.column_stack([seg[:, 0] + t * ex, seg[:, 1] + t * ey]))
    return np.concatenate(pts) if pts else np.zeros((0, 2))

