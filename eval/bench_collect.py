"""Benchmark: expert-labelled steps per second (env + MPC expert + features) for data collection.

Run:  python eval/bench_collect.py [--steps 3000] [--env SideBySide-v0]

Serial: one sub-env in a SyncVectorEnv in this process. Parallel: 2 AsyncVectorEnv workers (the
expert and the featurizer run inside each worker; the main process only steps the vector env).
The vector env is built and warmed up before timing, so worker start-up is not counted.
Target: >= 3,000 labelled steps/s per core.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import accompany_gym  # noqa: F401
from agents.learned.collect import collect_from, make_vector_env


def main(argv: list[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--env", default="SideBySide-v0")
    a = p.parse_args(argv)
    out = {}
    for mode, n_envs in (("sync", 1), ("async", 2)):
        venv = make_vector_env([a.env], n_envs, mode)
        try:
            collect_from(venv, [a.env], 50, 0, progress=False)  # warm-up
            t0 = time.perf_counter()
            d = collect_from(venv, [a.env], a.steps, 1, progress=False)
            dt = time.perf_counter() - t0
        finally:
            venv.close()
        out[f"{mode}_{n_envs}"] = len(d) / dt
        print(
            f"{a.env}: {n_envs} sub-env(s), {mode}: {len(d)} labelled steps in {dt:.1f} s = "
            f"{len(d) / dt:.0f} steps/s ({len(d) / dt / n_envs:.0f} per core)"
        )
    # Worker processes that each run a whole loop (no per-step messages); includes start-up.
    from agents.learned.collect import collect

    t0 = time.perf_counter()
    d = collect([a.env], 2, a.steps, 1, vectorization="pool", progress=False)
    dt = time.perf_counter() - t0
    out["pool_2"] = len(d) / dt
    print(
        f"{a.env}: 2 pool workers: {len(d)} labelled steps in {dt:.1f} s = {len(d) / dt:.0f} steps/s "
        f"({len(d) / dt / 2:.0f} per core; includes ~1-2 s of worker start-up)"
    )
    return out


if __name__ == "__main__":
    main()
