"""Benchmark: environment steps per second through ``gym.make``, and our LiDAR against pymunk.

Run:  python -m eval.bench_env            (about a minute on one core)
      python -m eval.bench_env --quick    (a few seconds; what the smoke test runs)

It prints, for 64 and 360 beams with 10 obstacles (7 discs, 2 boxes, 1 moving disc):
steps/s including resets (uniform random actions, so episodes end often), steps/s of the
steps alone, and the time per reset; the floor (a bare pymunk + numpy loop doing the same
physics and ray casts, :class:`_FloorRunner`) and our ratio to it, and the same floor casting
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


class _EnvRunner:
    """Steps an env with seeded uniform random actions, a chunk at a time (resets included,
    timed apart). ``numpy_caster``: the env casts its LiDAR with the numpy reference instead
    of the compiled loop (the same ranges; the env before the loop)."""

    def __init__(
        self, num_beams: int, n_steps: int, seed: int, env_id: str, numpy_caster: bool
    ) -> None:
        self.env = make_env(num_beams, env_id)
        self.numpy_caster = numpy_caster
        rng = np.random.default_rng(seed)
        self.actions = rng.uniform(-1, 1, size=(n_steps + 200, 2)).astype(np.float32)
        self.k = 0
        self.resets = 0
        self.reset_s = 0.0
        self._reset(seed)
        self.run(200)  # warm-up
        self.resets = 0
        self.reset_s = 0.0

    def _reset(self, seed: int | None = None) -> None:
        self.env.reset(seed=seed)
        if self.numpy_caster:  # the caster is built on reset: switch this one's method
            caster = self.env.unwrapped.lidar.caster
            caster.cast = caster.cast_numpy  # type: ignore[method-assign]

    def run(self, n: int) -> tuple[float, float]:
        """``n`` steps; returns (total, of which in reset) [s]."""
        env, actions = self.env, self.actions
        t_reset = 0.0
        t0 = time.perf_counter()
        for _ in range(n):
            _, _, term, trunc, _ = env.step(actions[self.k % len(actions)])
            self.k += 1
            if term or trunc:
                r0 = time.perf_counter()
                self._reset()
                t_reset += time.perf_counter() - r0
                self.resets += 1
        total = time.perf_counter() - t0
        self.reset_s += t_reset
        return total, t_reset


def bench_steps(
    num_beams: int,
    n_steps: int,
    seed: int = 0,
    repeats: int = 5,
    env_id: str = "SideBySide-v0",
) -> dict[str, float]:
    """Steps/s over ``repeats`` equal chunks; reports the median and the best chunk.

    Shared VMs are noisy (we have seen 40 % between identical runs); the best chunk is the
    machine's capability, the median what a run typically gets.
    """
    runner = _EnvRunner(num_beams, n_steps, seed, env_id, numpy_caster=False)
    chunk = max(1, n_steps // repeats)
    rates, rates_no_reset = [], []
    for _ in range(repeats):
        total, t_reset = runner.run(chunk)
        rates.append(chunk / total)
        rates_no_reset.append(chunk / (total - t_reset))
    runner.env.close()
    return {
        "steps_per_s": float(np.median(rates)),
        "steps_per_s_best": float(np.max(rates)),
        "steps_per_s_no_reset": float(np.median(rates_no_reset)),
        "resets": runner.resets,
        "reset_ms": 1e3 * runner.reset_s / max(runner.resets, 1),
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


class _FloorRunner:
    """The floor: a bare pymunk + numpy loop doing the env's physics and ray casts, a chunk
    at a time.

    The same scene as ``make_env(num_beams)`` after ``reset(seed)``: a pymunk space with the
    obstacles as static shapes, the robot a dynamic disc driven by unicycle velocities from
    uniform random actions, the person a kinematic disc walking straight at 1 m/s, the moving
    disc shuttled; the LiDAR (our caster in numpy, :meth:`RayCaster.cast_numpy`; with
    ``compiled``, the env's own compiled caster) every third step (10 Hz at 30 Hz); the
    scan and the pose into a float32 vector. No person model, sensors' noise, reward, info or
    resets: what any env doing this physics and sensing must at least spend."""

    def __init__(self, num_beams: int, n_steps: int, seed: int, compiled: bool) -> None:
        env = make_env(num_beams).unwrapped
        env.reset(seed=seed)
        self.max_range_m = env.cfg.lidar.max_range_m
        self.dt = env.cfg.ctrl_dt_s
        self.obs = obs = env.world.obstacles
        caster = env.lidar.caster
        self.cast = caster.cast if compiled else caster.cast_numpy
        self.space = space = pymunk.Space()
        for (x, y), r in zip(obs.centres, obs.radii):
            space.add(pymunk.Circle(space.static_body, float(r), (float(x), float(y))))
        for x0, y0, x1, y1 in obs.segments:
            space.add(pymunk.Segment(space.static_body, (x0, y0), (x1, y1), 0.0))
        self.robot = pymunk.Body(30.0, pymunk.moment_for_circle(30.0, 0, 0.25))
        self.robot.position = env.world.robot_pose()[:2]
        space.add(self.robot, pymunk.Circle(self.robot, 0.25))
        self.person = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.person.position = (env.world.person.x, env.world.person.y)
        space.add(self.person, pymunk.Circle(self.person, 0.2))
        self.moving = int(np.flatnonzero(obs.moving)[0]) if obs.moving.any() else None
        rng = np.random.default_rng(seed)
        self.actions = rng.uniform(-1, 1, size=(n_steps, 2))
        self.centres = np.vstack([obs.centres, [[0.0, 0.0]]])
        self.radii = np.append(obs.radii, 0.2)
        self.segments = obs.segments
        self.yaw = 0.0
        self.out = np.zeros(num_beams + 3, np.float32)
        self.num_beams = num_beams
        self.k = 0

    def run(self, n: int) -> float:
        """``n`` steps; returns the time they took [s]."""
        robot, person, space, cast = self.robot, self.person, self.space, self.cast
        actions, centres, radii, segments = self.actions, self.centres, self.radii, self.segments
        obs, moving, dt, out, nb = self.obs, self.moving, self.dt, self.out, self.num_beams
        yaw = self.yaw
        t0 = time.perf_counter()
        for _ in range(n):
            k = self.k
            self.k += 1
            a = actions[k % len(actions)]
            v, w = 1.5 * a[0], 2.0 * a[1]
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
                out[:nb] = np.minimum(ranges, self.max_range_m)
            out[-3:] = (x, y, yaw)
        self.yaw = yaw
        return time.perf_counter() - t0


#: Interleaved blocks of :func:`bench_paired`: short blocks (about 0.2 s each at 30,000 steps),
#: so that a slow spell of the VM (they last about a second here) falls on the env and the
#: floor alike; with 5 blocks of a second each, single blocks' ratios ranged 0.60-0.79 at 64
#: beams and 0.67-1.09 at 360 in one run (2026-12-23).
PAIRED_BLOCKS = 25


def bench_paired(
    num_beams: int, n_steps: int, seed: int = 0, blocks: int = PAIRED_BLOCKS
) -> dict[str, float]:
    """The env and the floor (numpy caster), then the env with the numpy caster and the floor
    with the compiled one, in interleaved blocks of ``n_steps // blocks`` steps each, so that a
    slow spell of the VM hits all four alike; per block the env's rate without resets over
    each of the others, and the medians over the blocks (with the quartiles of the floor
    ratio: its spread from block to block)."""
    env = _EnvRunner(num_beams, n_steps, seed, "SideBySide-v0", numpy_caster=False)
    env_np = _EnvRunner(num_beams, n_steps, seed, "SideBySide-v0", numpy_caster=True)
    floor = _FloorRunner(num_beams, n_steps, seed, compiled=False)
    floor_c = _FloorRunner(num_beams, n_steps, seed, compiled=True)
    floor_c.run(50)  # the compiled caster's first call (loading it) is no step
    chunk = max(1, n_steps // blocks)
    rows: dict[str, list[float]] = {"env": [], "env_numpy": [], "floor": [], "floor_compiled": []}
    for _ in range(blocks):
        total, t_reset = env.run(chunk)
        rows["env"].append(chunk / (total - t_reset))
        rows["floor"].append(chunk / floor.run(chunk))
        total, t_reset = env_np.run(chunk)
        rows["env_numpy"].append(chunk / (total - t_reset))
        rows["floor_compiled"].append(chunk / floor_c.run(chunk))
    e = np.array(rows["env"])
    out = {f"{k}_steps_per_s": float(np.median(v)) for k, v in rows.items()}
    ratios = e / np.array(rows["floor"])
    out["ratio"] = float(np.median(ratios))
    out["ratio_q25"], out["ratio_q75"] = (float(q) for q in np.quantile(ratios, [0.25, 0.75]))
    out["ratio_compiled_floor"] = float(np.median(e / np.array(rows["floor_compiled"])))
    out["speedup_vs_numpy_caster"] = float(np.median(e / np.array(rows["env_numpy"])))
    return out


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
    print("against the env's steps without resets; the floor casts with our caster in numpy (the")
    print("issue's floor), and with the env's compiled one; the env also with the numpy caster (the")
    print(
        f"env before its compiled loop). {PAIRED_BLOCKS} interleaved blocks, per-block ratios, "
        "medians (the floor"
    )
    print("ratio's quartiles over the blocks beside it):")
    print(
        f"{'beams':>6} {'env':>7} {'floor':>7} {'ratio':>7} {'quartiles':>12} "
        f"{'compiled floor':>15} {'ratio':>6} {'env, numpy caster':>18} {'speed-up':>9}"
    )
    for beams in (64, 360):
        r = bench_paired(beams, n_steps)
        results[f"paired_{beams}"] = r
        results[f"floor_{beams}"] = {"steps_per_s": r["floor_steps_per_s"]}
        print(
            f"{beams:>6} {r['env_steps_per_s']:>7.0f} {r['floor_steps_per_s']:>7.0f} "
            f"{r['ratio']:>6.3f}x {r['ratio_q25']:>6.3f}-{r['ratio_q75']:.3f} "
            f"{r['floor_compiled_steps_per_s']:>15.0f} "
            f"{r['ratio_compiled_floor']:>5.2f}x {r['env_numpy_steps_per_s']:>18.0f} "
            f"{r['speedup_vs_numpy_caster']:>8.2f}x"
        )
    print()
    print("What a step may cost beyond the floor at the issue's targets (0.6x at 64 beams, 0.8x")
    print("at 360), and what the Gymnasium contract alone costs (the same observation and info")
    print("built fresh each step behind gym.make's wrappers, nothing simulated), in this run:")
    print(f"{'beams':>6} {'target':>7} {'budget [us]':>12} {'env now [us]':>13} {'contract [us]':>14}")
    for beams, target in ((64, 0.6), (360, 0.8)):
        floor_us = 1e6 / results[f"paired_{beams}"]["floor_steps_per_s"]
        env_us = 1e6 / results[f"paired_{beams}"]["env_steps_per_s"]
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
