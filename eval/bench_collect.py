"""Benchmark: expert-labelled steps per second (env + MPC expert + features) for data collection.

Run:  python eval/bench_collect.py [--steps 3000] [--env SideBySide-v0]

Serial: one env in this process. Parallel: 2 async workers (the expert and the featurizer run
inside each worker, the main process only steps the vector env). Target: >= 3,000 labelled
steps/s per core.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import accompany_gym  # noqa: F401
from agents.learned.collect import collect


def main(argv: list[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--env", default="SideBySide-v0")
    a = p.parse_args(argv)
    out = {}
    for mode, n_envs in (("sync", 1), ("async", 2)):
        collect(
            [a.env], n_envs, 50, 0, vectorization=mode, progress=False
        )  # warm-up (imports, workers)
        t0 = time.perf_counter()
        d = collect([a.env], n_envs, a.steps, 1, vectorization=mode, progress=False)
        dt = time.perf_counter() - t0
        out[f"{mode}_{n_envs}"] = len(d) / dt
        print(
            f"{a.env}: {n_envs} env(s), {mode}: {len(d)} labelled steps in {dt:.1f} s = "
            f"{len(d) / dt:.0f} steps/s ({len(d) / dt / n_envs:.0f} per core; includes worker start-up)"
        )
    return out


if __name__ == "__main__":
    main()
