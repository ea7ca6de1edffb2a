"""Benchmark: environment steps per second through ``gym.make``, and our LiDAR against pymunk.

Run:  python -m eval.bench_env            (about a minute on one core)
      python -m eval.bench_env --quick    (a few seconds; what the smoke test runs)

It prints, for 64 and 360 beams with 10 obstacles (7 discs, 2 boxes, 1 moving disc):
steps/s including resets (uniform random actions, so episodes end often), steps/s of the
steps alone, and the time per reset; the floor (a bare pymunk + numpy loop doing the same
physics and ray casts, :func:`bench_floor`) and our ratio to it, and the same floor casting
with the env's compiled caster; the crowd scenes; then the LiDAR scan time of our compiled
caster, of its numpy reference and of pymunk's per-beam ``segment_query_first`` on the same
scenes, with the compiled-to-pymunk ratio and the largest range difference between the two. Everything runs in this one process (one core).
"""

from __future__ import annotations

import argparse
import math
import time

import gymnasium as gym
import numpy as np
import pymunk

import accompany_gym  # noqa: F401
from accompany_gym.sensors.lidar import beam_angles
from eval.common import cli

OBSTACLES = {"random_circles": 7, "random_boxes": 2, "random_moving": 1}


def make_env(num_beams: int, env_id: str = "SideBySide-v0") -> gym.Env:
    if env_id != "SideBySide-v0":  # a crowd scene as registered (20 bystanders)
        return gym.make(env_id, lidar={"num_beams": num_beams})
    return gym.make(
        "SideBySide-v0",
        lidar={"num_beams": num_beams},
        scenario={"obstacles": OBSTACLES},
    )


def bench_steps(
    num_beams: int, n_steps: int, seed: int = 0, repeats: int = 5, env_id: str = "SideBySide-v0"
) -> dict[str, float]:
    """Steps/s over ``repeats`` equal chunks; reports the median and the best chunk.

    Shared VMs are noisy (we have seen 40 % between identical runs); the best chunk is the
    machine's capability, the median what a run typically gets.
    """
    env = make_env(num_beams, env_id)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(n_steps, 2)).astype(np.float32)
    env.reset(seed=seed)
    for k in range(200):  # warm-up
        _, _, term, trunc, _ = env.step(actions[k])
        if term or trunc:
            env.reset()
    chunk = max(1, n_steps // repeats)
    rates, rates_no_reset = [], []
    t_reset_all = 0.0
    n_reset = 0
    for rep in range(repeats):
        t_reset = 0.0
        t0 = time.perf_counter()
        for k in range(rep * chunk, (rep + 1) * chunk):
            _, _, term, trunc, _ = env.step(actions[k])
            if term or trunc:
                r0 = time.perf_counter()
                env.reset()
                t_reset += time.perf_counter() - r0
                n_reset += 1
        total = time.perf_counter() - t0
        rates.append(chunk / total)
        rates_no_reset.append(chunk / (total - t_reset))
        t_reset_all += t_reset
    env.close()
    return {
        "steps_per_s": float(np.median(rates)),
        "steps_per_s_best": float(np.max(rates)),
        "steps_per_s_no_reset": float(np.median(rates_no_reset)),
        "resets": n_reset,
        "reset_ms": 1e3 * t_reset_all / max(n_reset, 1),
    }


def bench_lidar(num_beams: int, n_scenes: int, seed: int = 0) -> dict[str, float]:
    """Our caster (compiled, and its numpy reference) against pymunk's per-beam queries on
    the env's own scenes."""
    env = make_env(num_beams).unwrapped
    t_ours = t_numpy = t_pymunk = 0.0
    worst = 0.0
    for k in range(n_scenes):
        env.reset(seed=seed + k)
        world = env.world
        pose = world.robot_pose()
        centres, radii = world.lidar_circles()
        segments = world.obstacles.segments
        caster = env.lidar.caster
        reps = 20
        t0 = time.perf_counter()
        for _ in range(reps):
            ours = caster.cast(pose, centres, radii, segments)
        t_ours += (time.perf_counter() - t0) / reps
        t0 = time.perf_counter()
        for _ in range(reps):
            caster.cast_numpy(pose, centres, radii, segments)
        t_numpy += (time.perf_counter() - t0) / reps
        space = world.space
        robot_filter = pymunk.ShapeFilter(mask=pymunk.ShapeFilter.ALL_MASKS() ^ 0b0001)
        angles = beam_angles(env.cfg.lidar) + pose[2]
        rmax = env.cfg.lidar.max_range_m
        ends = [(pose[0] + rmax * math.cos(a), pose[1] + rmax * math.sin(a)) for a in angles]
        start = (pose[0], pose[1])
        t0 = time.perf_counter()
        ref = np.full(num_beams, np.inf)
        for i, end in enumerate(ends):
            hit = space.segment_query_first(start, end, 0.0, robot_filter)
            if hit is not None:
                ref[i] = hit.alpha * rmax
        t_pymunk += time.perf_counter() - t0
        both = np.isfinite(ours) & np.isfinite(ref)
        if np.any(np.isfinite(ours) != np.isfinite(ref)):
            worst = max(worst, math.inf)
        if np.any(both):
            worst = max(worst, float(np.max(np.abs(ours[both] - ref[both]))))
    return {
        "ours_us": 1e6 * t_ours / n_scenes,
        "numpy_us": 1e6 * t_numpy / n_scenes,
        "pymunk_us": 1e6 * t_pymunk / n_scenes,
        "speedup": t_pymunk / t_ours,
        "max_abs_diff_m": worst,
    }


def bench_floor(
    num_beams: int, n_steps: int, seed: int = 0, repeats: int = 5, compiled: bool = False
) -> dict[str, float]:
    """The floor: a bare pymunk + numpy loop doing the env's physics and ray casts.

    The same scene as ``make_env(num_beams)`` after ``reset(seed)``: a pymunk space with the
    obstacles as static shapes, the robot a dynamic disc driven by unicycle velocities from
    uniform random actions, the person a kinematic disc walking straight at 1 m/s, the moving
    disc shuttled; the LiDAR (our caster in numpy, :meth:`RayCaster.cast_numpy`; with
    ``compiled``, the env's own compiled caster) every third step (10 Hz at 30 Hz); the
    scan and the pose into a float32 vector. No person model, sensors' noise, reward, info or
    resets: what any env doing this physics and sensing must at least spend."""
    env = make_env(num_beams).unwrapped
    env.reset(seed=seed)
    cfg = env.cfg
    obs = env.world.obstacles
    caster = env.lidar.caster
    cast = caster.cast if compiled else caster.cast_numpy
    space = pymunk.Space()
    for (x, y), r in zip(obs.centres, obs.radii):
        space.add(pymunk.Circle(space.static_body, float(r), (float(x), float(y))))
    for x0, y0, x1, y1 in obs.segments:
        space.add(pymunk.Segment(space.static_body, (x0, y0), (x1, y1), 0.0))
    robot = pymunk.Body(30.0, pymunk.moment_for_circle(30.0, 0, 0.25))
    robot.position = env.world.robot_pose()[:2]
    space.add(robot, pymunk.Circle(robot, 0.25))
    person = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
    person.position = (env.world.person.x, env.world.person.y)
    space.add(person, pymunk.Circle(person, 0.2))
    moving = int(np.flatnonzero(obs.moving)[0]) if obs.moving.any() else None
    dt = cfg.ctrl_dt_s
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(n_steps, 2))
    centres = np.vstack([obs.centres, [[0.0, 0.0]]])
    radii = np.append(obs.radii, 0.2)
    segments = obs.segments
    yaw = 0.0
    chunk = max(1, n_steps // repeats)
    rates = []
    out = np.zeros(num_beams + 3, np.float32)
    for rep in range(repeats):
        t0 = time.perf_counter()
        for k in range(rep * chunk, (rep + 1) * chunk):
            v, w = 1.5 * actions[k, 0], 2.0 * actions[k, 1]
            robot.velocity = (v * math.cos(yaw), v * math.sin(yaw))
            robot.angular_velocity = w
            person.velocity = (1.0, 0.0)
            if moving is not None:
                centres[moving] = obs.shuttle_position(moving, k * dt)
            space.step(dt)
            x, y = robot.position
            yaw = robot.angle
            if k % 3 == 0:
                centres[-1] = person.position
                ranges = cast((x, y, yaw), centres, radii, segments)
                out[:num_beams] = np.minimum(ranges, cfg.lidar.max_range_m)
            out[-3:] = (x, y, yaw)
        rates.append(chunk / (time.perf_counter() - t0))
    return {"steps_per_s": float(np.median(rates)), "steps_per_s_best": float(np.max(rates))}


class _ContractOnly(gym.Env):
    """The Gymnasium contract alone: the env's observation and ``info`` (same keys, shapes and
    dtypes) built fresh each step from fixed numbers, the action checked; nothing simulated."""

    def __init__(self, num_beams: int) -> None:
        env = make_env(num_beams).unwrapped
        self._obs, self._info = env.reset(seed=0)
        self.observation_space = env.observation_space
        self.action_space = env.action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        return self._fresh()

    def _fresh(self) -> tuple[dict, dict]:
        obs = {k: v.copy() for k, v in self._obs.items()}
        info = {
            k: (v.copy() if isinstance(v, np.ndarray) else dict(v) if isinstance(v, dict) else v)
            for k, v in self._info.items()
        }
        return obs, info

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError("action must have shape (2,)")
        obs, info = self._fresh()
        return obs, 0.0, False, False, info


def bench_contract(num_beams: int, n_steps: int, repeats: int = 5) -> dict[str, float]:
    """Steps/s of :class:`_ContractOnly` behind the wrappers ``gym.make`` adds."""
    from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker

    env = OrderEnforcing(PassiveEnvChecker(_ContractOnly(num_beams)))
    env.reset(seed=0)
    action = np.zeros(2, np.float32)
    chunk = max(1, n_steps // repeats)
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(chunk):
            env.step(action)
        rates.append(chunk / (time.perf_counter() - t0))
    return {"steps_per_s": float(np.median(rates))}


#: The crowd scenes timed against SideBySide-v0 (the replay: everybody in its first window).
CROWD_SCENES = (
    "SideBySideCrowd-v0",
    "SideBySideCrossing-v0",
    "SideBySideFrontal-v0",
    "SideBySideCorner-v0",
    "SideBySideCrowdReplay-v0",
)


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="tiny budget (smoke test)")
    parser.add_argument("--steps", type=int, default=30000)
    args = parser.parse_args(argv)
    n_steps = 1000 if args.quick else args.steps
    n_scenes = 5 if args.quick else 50
    results: dict[str, dict[str, float]] = {}
    print(
        f"accompany-gym env benchmark (one process, numpy {np.__version__}, pymunk {pymunk.version})"
    )
    print(f"SideBySide-v0 with 10 obstacles, uniform random actions, {n_steps} steps per row")
    print("(median and best of 5 chunks; 'w/o resets' leaves out the time spent in reset())")
    print(
        f"{'beams':>6} {'steps/s':>9} {'best':>7} {'w/o resets':>11} {'resets':>7} {'ms/reset':>9}"
    )
    for beams in (64, 360):
        r = bench_steps(beams, n_steps)
        results[f"env_{beams}"] = r
        print(
            f"{beams:>6} {r['steps_per_s']:>9.0f} {r['steps_per_s_best']:>7.0f} "
            f"{r['steps_per_s_no_reset']:>11.0f} {r['resets']:>7.0f} {r['reset_ms']:>9.2f}"
        )
    print()
    print("The floor: a bare pymunk + numpy loop with the same physics and ray casts (no resets),")
    print("against the env's steps without resets, in this run; the floor casts with our caster")
    print("in numpy (the issue's floor), and, in the last two columns, with the env's compiled one:")
    print(
        f"{'beams':>6} {'floor steps/s':>14} {'env w/o resets':>15} {'ratio':>6} "
        f"{'compiled floor':>15} {'ratio':>6}"
    )
    for beams in (64, 360):
        f = bench_floor(beams, n_steps)
        fc = bench_floor(beams, n_steps, compiled=True)
        results[f"floor_{beams}"] = f
        results[f"floor_compiled_{beams}"] = fc
        ours = results[f"env_{beams}"]["steps_per_s_no_reset"]
        print(
            f"{beams:>6} {f['steps_per_s']:>14.0f} {ours:>15.0f} {ours / f['steps_per_s']:>5.2f}x "
            f"{fc['steps_per_s']:>15.0f} {ours / fc['steps_per_s']:>5.2f}x"
        )
    print()
    print("What a step may cost beyond the floor at the issue's targets (0.6x at 64 beams, 0.8x")
    print("at 360), and what the Gymnasium contract alone costs (the same observation and info")
    print("built fresh each step behind gym.make's wrappers, nothing simulated), in this run:")
    print(f"{'beams':>6} {'target':>7} {'budget [us]':>12} {'env now [us]':>13} {'contract [us]':>14}")
    for beams, target in ((64, 0.6), (360, 0.8)):
        floor_us = 1e6 / results[f"floor_{beams}"]["steps_per_s"]
        env_us = 1e6 / results[f"env_{beams}"]["steps_per_s_no_reset"]
        c = bench_contract(beams, n_steps)
        results[f"contract_{beams}"] = c
        budget = floor_us / target - floor_us
        print(
            f"{beams:>6} {target:>6.1f}x {budget:>12.1f} {env_us - floor_us:>13.1f} "
            f"{1e6 / c['steps_per_s']:>14.1f}"
        )
    print()
    print("Crowd scenes at 64 beams (bystanders on navground, one decision per physics step),")
    print("as a ratio to SideBySide-v0 at 64 beams in this run (target >= 0.5x and 4,000 steps/s):")
    print(f"{'env':>25} {'bystanders':>10} {'steps/s':>9} {'w/o resets':>11} {'ratio':>6}")
    base = results["env_64"]["steps_per_s"]
    for env_id in CROWD_SCENES:
        r = bench_steps(64, n_steps, env_id=env_id)
        results[f"crowd_{env_id}"] = r
        probe = make_env(64, env_id)
        probe.reset(seed=0)
        crowd = probe.unwrapped.crowd
        n = 0 if crowd is None else len(crowd.positions)
        print(
            f"{env_id:>25} {n:>10} {r['steps_per_s']:>9.0f} {r['steps_per_s_no_reset']:>11.0f} "
            f"{r['steps_per_s'] / base:>5.2f}x"
        )
    print()
    print(
        f"LiDAR scan time on {n_scenes} scenes: ours (compiled; numpy) vs pymunk "
        "segment_query_first per beam"
    )
    print(
        f"{'beams':>6} {'ours [us]':>10} {'numpy [us]':>11} {'pymunk [us]':>12} {'ratio':>7} "
        f"{'max |diff| [m]':>15}"
    )
    for beams in (64, 360):
        r = bench_lidar(beams, n_scenes)
        results[f"lidar_{beams}"] = r
        print(
            f"{beams:>6} {r['ours_us']:>10.1f} {r['numpy_us']:>11.1f} {r['pymunk_us']:>12.1f} "
            f"{r['speedup']:>6.1f}x "
            f"{r['max_abs_diff_m']:>15.2e}"
        )
    return results


if __name__ == "__main__":
    cli(main, "eval.bench_env")
