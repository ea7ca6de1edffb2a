"""How well the scene expert knows where a lost person is: its coasting prediction against
the env's ground truth.

Run:  python -m eval.coasting [--scenes SideBySide-v0 SideBySideCorridor-v0] [--seeds 100]
                             [--first-seed 1000] [--markdown docs/controllers.md]

``mpc-adaptive`` on each scene; on every step it coasts (the person's estimate lost, the robot
walking on beside where they are predicted to be, ``agents.formation.LostPersonPredictor``)
the predicted person's position, in the robot's frame, is compared with the real one (the
env's truth, in the robot's frame too, so odometry drift does not count). Figures: the share
of coasting steps whose prediction comes from the LiDAR scan filter
(``agents.tracking.PersonScanTracker``), the median and 90th-percentile error of the
prediction, and the same for the straight line from the last estimate at its speed (the rule
before the scan filter, worked out here from the predictor's last sighting) on the same steps.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import gymnasium as gym
import numpy as np

import accompany_gym  # noqa: F401
from accompany_gym.backends import add_arguments, map_jobs
from accompany_gym.geometry import relative_pose
from agents import make_policy
from eval.common import cli, fmt

SCENES = ("SideBySide-v0", "SideBySideCrowd-v0", "SideBySideCorridor-v0")


def episode(job: tuple[str, int]) -> dict[str, Any]:
    """One episode's coasting steps: (prediction error, straight-line error, from the scan)."""
    env_id, seed = job
    env = gym.make(env_id)
    policy: Any = make_policy("mpc-adaptive", env)
    obs, info = env.reset(seed=seed)
    policy.reset(seed)
    rows: list[tuple[float, float, bool]] = []
    while True:
        action, _ = policy.predict(obs)
        st = policy.stats
        lp = policy.lost_person
        if st.coasting and lp is not None and lp.last is not None:
            t_s = st.steps * policy.dt
            pose, _ = lp.predict(t_s)
            robot = policy.tracker.last_estimate.robot_pose_odom
            true = relative_pose(tuple(info["person_pose"]), tuple(info["robot_pose"]))
            bx, by, _ = relative_pose(pose, robot)
            t0, (hx, hy, hyaw), v = lp.last
            s = max(v, 0.0) * (t_s - t0)
            lx, ly, _ = relative_pose((hx + s * math.cos(hyaw), hy + s * math.sin(hyaw), hyaw), robot)
            scan = lp.scan is not None and lp.scan.last_hit_s >= t0 - lp.SCAN_FRESH_S
            rows.append(
                (math.hypot(bx - true[0], by - true[1]), math.hypot(lx - true[0], ly - true[1]), scan)
            )
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    return {"rows": rows, "lost": bool(info["person_lost"])}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", nargs="+", default=list(SCENES))
    p.add_argument("--seeds", type=int, default=100)
    p.add_argument("--first-seed", type=int, default=1000)
    p.add_argument("--workers", type=int, default=2)
    add_arguments(p)
    args = p.parse_args(argv)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    print(
        f"### The expert's coasting prediction against the truth: mpc-adaptive, seeds "
        f"{seeds[0]}..{seeds[-1]}\n"
    )
    print(
        "| scene | coasting steps | from the scan | error [m] (median / p90) | "
        "straight line [m] (median / p90) | people lost |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for env_id in args.scenes:
        results = map_jobs(
            episode, [(env_id, s) for s in seeds], args.backend, args.workers, args.address
        )
        rows = [r for res in results for r in res["rows"]]
        lost = sum(res["lost"] for res in results)
        if not rows:
            print(f"| {env_id} | 0 | - | - | - | {lost} |")
            continue
        e, line, scan = (np.array(c) for c in zip(*rows))
        print(
            f"| {env_id} | {len(e)} | {100 * scan.mean():.0f} % | "
            f"{fmt(float(np.median(e)))} / {fmt(float(np.percentile(e, 90)))} | "
            f"{fmt(float(np.median(line)))} / {fmt(float(np.percentile(line, 90)))} | {lost} |"
        )


if __name__ == "__main__":
    cli(main, "eval.coasting")
