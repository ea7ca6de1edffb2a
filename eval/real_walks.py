"""Policies on real walks: random ETH/UCY tracks replayed as the person (SideBySideReplay-v0).

Run:  python -m eval.real_walks                      (the shipped ETH/UCY recordings, 10 tracks each)
      python -m eval.real_walks --data DIR --tracks 20 --policies mpc pid dagger

For each recording (``*.txt`` in ETH/UCY format, or ``*.csv``) and each seed, the env picks a
random walking track (seeded) and every policy drives the same episode; default noisy sensors,
no obstacles. Prints per recording and over all of them: the Table I RMSE of rho and alpha,
collisions (with the person), the in-formation fraction and the walked time. The walks are
short (8 s and more) and start with the robot at its slot, so the numbers weigh the
transients of real gait: speed changes, stops and turns.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from accompany_gym.backends import add_arguments, map_jobs
from accompany_gym.data import DATA_DIR
from eval.common import cli, rollout

DEFAULT_DATA = DATA_DIR / "ethucy"
ENV_ID = "SideBySideReplay-v0"


def _run(job: tuple[str, str, int]) -> tuple[float, float, float, float, float]:
    path, policy, seed = job
    ep = rollout(ENV_ID, policy, seed, {"path": path, "random_track": True})
    m = ep.metrics
    return (
        m["rmse_rho_m"],
        m["rmse_alpha_rad"],
        m["collisions"],
        m["in_formation"],
        m["steps"],
    )


def main(argv: list[str] | None = None) -> dict[str, dict[str, dict[str, float]]]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--data", default=str(DEFAULT_DATA), help="folder of recordings")
    p.add_argument("--policies", nargs="+", default=["mpc", "pid", "bc", "dagger"])
    p.add_argument("--tracks", type=int, default=10, help="random tracks (seeds) per recording")
    p.add_argument("--workers", type=int, default=2)
    add_arguments(p)
    a = p.parse_args(argv)
    if a.tracks < 1:
        p.error(f"--tracks must be >= 1, got {a.tracks}")
    data = Path(a.data)
    files = sorted([*data.glob("*.txt"), *data.glob("*.csv")]) if data.is_dir() else []
    files = [f for f in files if f.name.lower() != "readme.txt"]
    if not files:
        p.error(
            f"no recordings (*.txt ETH/UCY or *.csv t,x,y[,yaw]) in {str(data)!r}; "
            "give the folder with --data"
        )
    jobs = [(str(f), pol, s) for f in files for pol in a.policies for s in range(a.tracks)]
    results = map_jobs(_run, jobs, a.backend, a.workers, a.address)
    table: dict[tuple[str, str], list[tuple[float, ...]]] = {}
    for (path, pol, _seed), r in zip(jobs, results):
        table.setdefault((Path(path).name, pol), []).append(r)
        table.setdefault(("all", pol), []).append(r)
    out: dict[str, dict[str, dict[str, float]]] = {}
    print(f"\n{ENV_ID}: {a.tracks} random tracks per recording, default noisy sensors\n")
    print(
        "| recording | policy | rho RMSE [m] | alpha RMSE [rad] | collisions | in formation "
        "| walked [s] |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name in [*(f.name for f in files), "all"]:
        for pol in a.policies:
            r = np.array(table[(name, pol)])
            row = {
                "rho": float(r[:, 0].mean()),
                "alpha": float(r[:, 1].mean()),
                "collisions": float(r[:, 2].sum()),
                "in_formation": float(r[:, 3].mean()),
                "walked_s": float(r[:, 4].sum() / 30.0),
                "episodes": float(len(r)),
            }
            out.setdefault(name, {})[pol] = row
            print(
                f"| {name} | {pol} | {row['rho']:.3f} | {row['alpha']:.3f} | "
                f"{row['collisions']:.0f} / {len(r)} | {row['in_formation']:.2f} | "
                f"{row['walked_s']:.0f} |"
            )
    return out


if __name__ == "__main__":
    cli(main, "eval.real_walks")
