"""Passing one pillar: how long a policy stays in formation while the pair walks past a single
static obstacle on or beside the robot's path.

Run:  python -m eval.pillar [--policies mpc-adaptive orca] [--offsets -0.6 -0.4 ... 0.6]
                            [--radius 0.3] [--seeds 2] [--markdown docs/experiments.md]

``SideBySideLine-v0`` (the person walks straight on at 1.0 m/s for 20 s, the robot 1 m on
their left) with one pillar of ``--radius`` placed 8 m along the person's path, its centre
``offset`` to the left of the robot's own path (0: on it; negative: between the robot and the
person; the person steers round what is in their way, ``PersonConfig.avoid_obstacles``).
Default noisy sensors. Figures per policy and offset (means over the seeds): the share of the
steps from 5 s to 12 s (the approach, the passage and the way back) in formation against the
side the controller chose (the env's tolerance, :func:`accompany_gym.metrics.episode_metrics`),
the largest |rho - rho_d| there, the lowest speed there, the smallest clearance to the pillar
over the episode and the episodes with a collision. The row "all" is the mean over offsets.
"""

from __future__ import annotations

import argparse

import numpy as np

import accompany_gym  # noqa: F401
from accompany_gym.backends import add_arguments, map_jobs
from accompany_gym.metrics import chosen_formation
from accompany_gym.scenarios import config_for_id
from eval.common import cli, fmt, rollout

ENV_ID = "SideBySideLine-v0"

OFFSETS = (-0.6, -0.4, -0.2, 0.0, 0.2, 0.4, 0.6)
#: The window judged [s]: the pillar is 8 m along the walk, reached at about 8 s.
WINDOW_S = (5.0, 12.0)


def episode(job: tuple[str, float, float, int]) -> dict[str, float]:
    """One walk past the pillar: the window's figures."""
    policy_name, offset_m, radius_m, seed = job
    env_kwargs = {"scenario": {"obstacles": {"on_path": ((8.0, 1.0 + offset_m, radius_m),)}}}
    cfg = config_for_id(ENV_ID, env_kwargs)
    a = rollout(ENV_ID, policy_name, seed, env_kwargs).log.arrays()
    _, ok = chosen_formation(
        a, cfg.formation.rho_d_m, cfg.robot.control_point_offset_m, cfg.formation_tolerance
    )
    t = a["t"]
    w = (t > WINDOW_S[0]) & (t < WINDOW_S[1])
    return {
        "in_formation": float(ok[w].mean()),
        "max_rho_error_m": float(np.max(np.abs(a["zeta"][w, 0] - cfg.formation.rho_d_m))),
        "min_speed_mps": float(np.min(a["robot_velocity"][w, 0])),
        "min_clearance_m": float(np.min(a["min_obstacle_distance_m"])),
        "collided": float(np.any(a["collision"])),
    }


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--policies", nargs="+", default=["mpc-adaptive", "orca"])
    p.add_argument("--offsets", nargs="+", type=float, default=list(OFFSETS))
    p.add_argument("--radius", type=float, default=0.3)
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--workers", type=int, default=2)
    add_arguments(p)
    a = p.parse_args(argv)
    if a.seeds < 1:
        p.error(f"--seeds must be >= 1, got {a.seeds}")
    if not 0.0 < a.radius <= 1.0:
        p.error(f"--radius is the pillar's radius in (0, 1] m, got {a.radius}")
    jobs = [(pol, off, a.radius, s) for pol in a.policies for off in a.offsets for s in range(a.seeds)]
    eps = map_jobs(episode, jobs, a.backend, a.workers, a.address)
    print(f"\n### One pillar of radius {a.radius} m beside the robot's path: seeds 0..{a.seeds - 1}\n")
    print(
        "| policy | offset [m] | in formation 5-12 s | max abs rho error [m] | lowest speed "
        "[m/s] | smallest clearance [m] | collisions |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    out: dict[str, dict[str, float]] = {}
    k = 0
    for pol in a.policies:
        per_offset = []
        for off in a.offsets:
            group = eps[k : k + a.seeds]
            k += a.seeds
            m = {key: float(np.mean([e[key] for e in group])) for key in group[0]}
            m["collided"] = float(sum(e["collided"] for e in group))
            m["min_clearance_m"] = float(min(e["min_clearance_m"] for e in group))
            out[f"{pol}/{off:+.1f}"] = m
            per_offset.append(m)
            print(
                f"| {pol} | {off:+.1f} | {fmt(100 * m['in_formation'], 0)} % | "
                f"{fmt(m['max_rho_error_m'], 2)} | {fmt(m['min_speed_mps'], 2)} | "
                f"{fmt(m['min_clearance_m'], 2)} | {int(m['collided'])} |"
            )
        share = float(np.mean([m["in_formation"] for m in per_offset]))
        out[f"{pol}/all"] = {"in_formation": share}
        print(f"| {pol} | all | {fmt(100 * share, 0)} % | | | | "
              f"{int(sum(m['collided'] for m in per_offset))} |")
    return out


if __name__ == "__main__":
    cli(main, "eval.pillar")
