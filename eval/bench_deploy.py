"""Benchmark: the deployment loop's time per tick, and the safety layer's alone, at 360 beams.

Run:  python -m eval.bench_deploy          (about 30 s)
      python -m eval.bench_deploy --quick

A SideBySide-v0 episode (noisy sensors, random obstacles, 360-beam LiDAR at 10 Hz) is
recorded as a ROS 2 bag with the MPC driving, read back, and replayed through the whole
deployment tick: polling, the observation pipeline, the MPC (the robust default, built as
``python -m accompany_gym.deploy run`` builds it: each QP solve capped at half the policy budget), the
safety layer and the tick log (JSON lines to a temporary file). The safety layer is then timed alone on the same ticks.
Targets: safety layer <= 1 ms per tick at 360 beams; the whole tick well inside the 33 ms
control period.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import accompany_gym  # noqa: F401
from accompany_gym.deploy import (
    DeployRunner,
    NullActuator,
    ObservationPipeline,
    SafetyConfig,
    SafetyLayer,
)
from accompany_gym.deploy.bag import read_bag
from accompany_gym.deploy.log import TickLog
from accompany_gym.deploy.sim import record_sim
from accompany_gym.policy import PolicyTarget
from agents import make_policy
from eval.common import cli


def main(argv: list[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument(
        "--inline",
        action="store_true",
        help="call the policy inline (as replay does) instead of under its deadline in a worker",
    )
    args = p.parse_args(argv)
    steps = args.steps or (300 if args.quick else 1800)
    repeats = args.repeats or (1 if args.quick else 3)
    env = gym.make("SideBySide-v0")
    cfg = env.unwrapped.cfg
    with tempfile.TemporaryDirectory() as tmp:
        record_sim(env, make_policy("mpc", env), Path(tmp) / "bag", seed=0, max_steps=steps)
        session = read_bag(Path(tmp) / "bag")
        ticks_ms: list[float] = []
        policy_ms: list[float] = []
        health = []
        ranges = []
        for rep in range(repeats):
            pipe = ObservationPipeline(cfg)
            with TickLog(Path(tmp) / f"run{rep}.jsonl", {"policy": "mpc"}) as log:
                policy = make_policy(
                    "mpc",
                    PolicyTarget(cfg),
                    solver_time_limit_s=0.5 * SafetyConfig().policy_budget_s,
                )
                runner = DeployRunner(
                    policy,
                    session.sources(),
                    NullActuator(),
                    30.0,
                    pipe,
                    SafetyConfig(),
                    log,
                    enforce_budget=not args.inline,
                )
                for t in session.ticks:
                    t0 = time.perf_counter()
                    res = runner.tick(t)
                    ticks_ms.append((time.perf_counter() - t0) * 1e3)
                    policy_ms.append(res.policy_s * 1e3)
                    if rep == 0:
                        health.append(pipe.health(t))
                        ranges.append(res.observation["lidar_ranges"])
                runner.close()
        safety = SafetyLayer(SafetyConfig(), cfg.lidar, cfg.ctrl_dt_s, cfg.robot.radius_m)
        safe_ms = []
        for _ in range(repeats * 3):
            safety.reset()
            for k, (h, r) in enumerate(zip(health, ranges)):
                t0 = time.perf_counter()
                safety.filter((0.8, 0.2), h, r, session.ticks[k])
                safe_ms.append((time.perf_counter() - t0) * 1e3)
    n_beams = cfg.lidar.num_beams
    tk, pm, sm = np.array(ticks_ms), np.array(policy_ms), np.array(safe_ms)
    how = "inline" if args.inline else "in a worker thread under its deadline, as `run` does"
    print(
        f"session: {len(session.ticks)} ticks of SideBySide-v0, {n_beams} beams, x{repeats} repeats; "
        f"policy called {how}"
    )
    print(
        f"safety layer alone:      median {np.median(sm) * 1e3:7.1f} us   p99 {np.percentile(sm, 99) * 1e3:7.1f} us   (target <= 1000 us)"
    )
    print(
        f"whole tick (with MPC):   median {np.median(tk):7.3f} ms   p99 {np.percentile(tk, 99):7.3f} ms   max {tk.max():.3f} ms   (budget 33.3 ms)"
    )
    print(
        f"  of which the MPC:      median {np.median(pm):7.3f} ms   p99 {np.percentile(pm, 99):7.3f} ms"
    )
    print(
        f"  ratio budget / p99 tick: {33.333 / np.percentile(tk, 99):.0f}x; ticks over the 20 ms policy budget: {int((pm > 20).sum())} of {len(pm)}"
    )
    return {
        "safety_us_median": float(np.median(sm) * 1e3),
        "tick_ms_median": float(np.median(tk)),
        "tick_ms_p99": float(np.percentile(tk, 99)),
        "policy_ms_median": float(np.median(pm)),
        "ticks_over_budget": float((pm > 20).sum()),
    }


if __name__ == "__main__":
    cli(main, "eval.bench_deploy")
