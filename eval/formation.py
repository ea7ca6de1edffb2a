"""The adaptive formation against the fixed side: reversals, stops, random walks and the
five real walkers (SideBySideReplay-v0, every shipped recording).

Run:  python -m eval.formation                    (mpc-ltv vs mpc-adaptive, 10 seeds)
      python -m eval.formation --seeds 20 --markdown docs/controllers.md

Per policy and scene: outcomes (CrowdNav's classes; success judged on the side the
controller chose: no collision and in formation against that side for the env's
``success_fraction`` of the steps), the in-formation share against the chosen side, alpha's RMSE against the side the
controller chose over the steps it held a side (``rmse_alpha_chosen_rad``: for a fixed side,
the configured one), the share of steps it stood for a pivoting or standing person, side
switches per episode, rho's RMSE, the closest the robot came to the person (surface to
surface) and the robot's path length (running round a person shows as a longer path).
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np

from accompany_gym.backends import add_arguments, map_jobs
from accompany_gym.data import RECORDINGS
from eval.common import Episode, cli, fmt, outcome, rollout

SCENES = ("SideBySideTurns-v0", "SideBySideStopAndGo-v0", "SideBySide-v0", "SideBySideReplay-v0")


def _run(job: tuple[str, str, int]) -> tuple[Episode, float]:
    env, policy, seed = job
    kwargs = None
    if env == "SideBySideReplay-v0":  # seed k: recording k mod 5, a random track of it
        names = list(RECORDINGS)
        kwargs = {"recording": names[seed % len(names)], "random_track": True}
    elif "Replay" in env:  # the replayed crowd: a random track of its recording per seed
        kwargs = {"random_track": True}
    ep = rollout(env, policy, seed, kwargs)
    xy = ep.log.arrays()["robot_pose"][:, :2]
    return ep, float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--policies", nargs="+", default=["mpc-ltv", "mpc-adaptive"])
    p.add_argument("--scenes", nargs="+", default=list(SCENES))
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=1000)
    p.add_argument("--workers", type=int, default=2)
    add_arguments(p)
    a = p.parse_args(argv)
    if a.seeds < 1:
        p.error(f"--seeds must be >= 1, got {a.seeds}")
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    jobs = [(env, pol, s) for env in a.scenes for pol in a.policies for s in seeds]
    results = map_jobs(_run, jobs, a.backend, a.workers, a.address)
    out: dict[str, dict[str, float]] = {}
    rows = []
    k = 0
    for env in a.scenes:
        for pol in a.policies:
            group = results[k : k + len(seeds)]
            k += len(seeds)
            eps = [g[0] for g in group]
            counts = Counter(outcome(e) for e in eps)
            mean = {key: float(np.mean([e.metrics[key] for e in eps])) for key in eps[0].metrics}
            mean["path_m"] = float(np.mean([g[1] for g in group]))
            mean["min_person_distance_m"] = float(
                np.min([e.metrics["min_person_distance_m"] for e in eps])
            )
            out[f"{env}/{pol}"] = mean
            n = len(eps)
            collisions = n - counts["success"] - counts["person_lost"] - counts["timeout"]
            rows.append(
                f"| {env} | {pol} | {counts['success']}/{n} | {collisions} | "
                f"{counts['person_lost']} | {counts['timeout']} | "
                f"{fmt(100 * mean['in_formation_chosen'], 1)} % | {fmt(mean['rmse_alpha_chosen_rad'])} | {fmt(100 * mean['holding_fraction'], 1)} % | "
                f"{fmt(mean['side_switches'], 1)} | {fmt(mean['rmse_rho_m'])} | "
                f"{fmt(mean['min_person_distance_m'], 2)} | {fmt(mean['path_m'], 1)} |"
            )
    print(f"\n### Adaptive formation: seeds {seeds[0]}..{seeds[-1]}, default noisy sensors\n")
    print(
        "| scene | policy | success | collisions | person lost | timeout | "
        "in formation (chosen side) | alpha RMSE vs chosen side [rad] | holding | side switches | rho RMSE [m] | "
        "closest to the person [m] | path [m] |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    print("\n".join(rows))
    return out


if __name__ == "__main__":
    cli(main, "eval.formation")
