"""Policies in the real-world scenes: bystanders, a corridor, a doorway. Outcomes and social
metrics over seeded episodes (the baseline the next expert must beat).

Run:  python -m eval.scenes                          (scripted, mpc, pid; 10 seeds each)
      python -m eval.scenes --policies mpc dagger --seeds 20 --markdown docs/results.md

For each scene and policy: the outcomes (CrowdNav's classes: success, collision with what,
person lost, timeout), the smallest distance to a bystander, the share of steps with a
bystander inside the robot's intimate (0.45 m) and personal (1.2 m) space, the share of steps
where the formation fits, and the in-formation share over those steps
(:mod:`accompany_gym.metrics`).
"""

from __future__ import annotations

import argparse
from collections import Counter
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from accompany_gym.metrics import episode_outcome
from eval.common import Episode, cli, fmt, rollout

SCENES = (
    "SideBySideCrowd-v0",
    "SideBySideCrossing-v0",
    "SideBySideCorridor-v0",
    "SideBySideDoorway-v0",
)
OUTCOMES = ("success", "collision:obstacle", "collision:bystander", "collision:person", "person_lost", "timeout")


def _run(job: tuple[str, str, int]) -> Episode:
    return rollout(*job)


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--policies", nargs="+", default=["scripted", "mpc", "pid"])
    p.add_argument("--scenes", nargs="+", default=list(SCENES))
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=100)
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args(argv)
    if a.seeds < 1:
        p.error(f"--seeds must be >= 1, got {a.seeds}")
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    jobs = [(env, pol, s) for env in a.scenes for pol in a.policies for s in seeds]
    with ProcessPoolExecutor(max_workers=a.workers) as pool:
        eps = list(pool.map(_run, jobs))
    print(f"\n### Scenes: seeds {seeds[0]}..{seeds[-1]}, default noisy sensors\n")
    print(
        "| scene | policy | success | collision obstacle / bystander / person | person lost | "
        "timeout | min bystander distance [m] | intimate | personal | formation fits | "
        "in formation where it fits |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    out: dict[str, dict[str, float]] = {}
    k = 0
    for env in a.scenes:
        for pol in a.policies:
            group = eps[k : k + len(seeds)]
            k += len(seeds)
            counts = Counter(episode_outcome(e.log) for e in group)
            m = {key: float(np.mean([e.metrics[key] for e in group])) for key in group[0].metrics}
            m["min_bystander_distance_m"] = float(
                np.min([e.metrics["min_bystander_distance_m"] for e in group])
            )
            m.update({f"n_{o}": float(counts[o]) for o in OUTCOMES})
            out[f"{env}/{pol}"] = m
            n = len(group)
            print(
                f"| {env} | {pol} | {counts['success']}/{n} | "
                f"{counts['collision:obstacle']} / {counts['collision:bystander']} / "
                f"{counts['collision:person']} | {counts['person_lost']} | {counts['timeout']} | "
                f"{fmt(m['min_bystander_distance_m'], 2)} | {fmt(100 * m['intimate_fraction'], 1)} % | "
                f"{fmt(100 * m['personal_fraction'], 1)} % | {fmt(100 * m['fits_fraction'], 0)} % | "
                f"{fmt(100 * m['in_formation_where_fits'], 0)} % |"
            )
    return out


if __name__ == "__main__":
    cli(main, "eval.scenes")
