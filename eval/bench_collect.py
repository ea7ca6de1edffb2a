"""Benchmark: expert-labelled steps per second (env + MPC expert + features) for data collection.

Run:  python -m eval.bench_collect [--steps 3000] [--env SideBySide-v0] [--expert mpc-bd mpc]
      (about 30 s; both experts by default: the paper's MPC ``mpc-bd`` and the robust ``mpc``
      that labels the shipped networks)

Serial: one sub-env in a SyncVectorEnv in this process, and the same loop without the vector env
(``collect_single``, what the pool workers run). Parallel: 2 AsyncVectorEnv workers (the expert and
the featurizer run inside each worker; the main process only steps the vector env; built and
warmed up before timing), and 2 pool workers each running a whole loop (timed including process
start-up, and by the workers' own loop time). Target: >= 3,000 labelled steps/s per core.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import accompany_gym  # noqa: F401
from agents.learned.collect import (
    DEFAULT_EXPERT,
    collect,
    collect_from,
    collect_single,
    make_vector_env,
)
from eval.common import cli

TARGET_PER_CORE = 3000


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--env", default="SideBySide-v0")
    p.add_argument(
        "--expert",
        nargs="+",
        default=["mpc-bd", DEFAULT_EXPERT],
        help="the labelling policies to time (default: %(default)s)",
    )
    a = p.parse_args(argv)
    results = {name: bench(a.env, name, a.steps) for name in a.expert}
    print(f"\nper core, each pool worker's own loop (target >= {TARGET_PER_CORE:,}):")
    for name, r in results.items():
        verdict = "met" if r["pool_2_per_core"] >= TARGET_PER_CORE else "NOT met"
        print(f"  {name}: {r['pool_2_per_core']:.0f} steps/s per core: {verdict}")
    return results


def bench(env_id: str, expert: str, steps: int) -> dict[str, float]:
    print(f"expert: {expert}")
    out = {}
    for mode, n_envs in (("sync", 1), ("async", 2)):
        venv = make_vector_env([env_id], n_envs, mode, expert)
        try:
            collect_from(venv, [env_id], 50, 0, expert=expert, progress=False)  # warm-up
            t0 = time.perf_counter()
            d = collect_from(venv, [env_id], steps, 1, expert=expert, progress=False)
            dt = time.perf_counter() - t0
        finally:
            venv.close()
        out[f"{mode}_{n_envs}"] = len(d) / dt
        print(
            f"{env_id}: {n_envs} sub-env(s), {mode}: {len(d)} labelled steps in {dt:.1f} s = "
            f"{len(d) / dt:.0f} steps/s ({len(d) / dt / n_envs:.0f} per core)"
        )
    collect_single(env_id, 50, 0, expert=expert)  # warm-up
    t0 = time.perf_counter()
    d = collect_single(env_id, steps, 1, expert=expert)
    dt = time.perf_counter() - t0
    out["single_1"] = len(d) / dt
    print(
        f"{env_id}: 1 env, no vector env: {len(d)} labelled steps in {dt:.1f} s = "
        f"{len(d) / dt:.0f} steps/s"
    )
    # Worker processes that each run a whole loop (no per-step messages).
    t0 = time.perf_counter()
    d = collect([env_id], 2, steps, 1, vectorization="pool", expert=expert, progress=False)
    dt = time.perf_counter() - t0
    out["pool_2"] = len(d) / dt
    print(
        f"{env_id}: 2 pool workers: {len(d)} labelled steps in {dt:.1f} s = {len(d) / dt:.0f} steps/s "
        f"({len(d) / dt / 2:.0f} per core; includes ~1-2 s of worker start-up)"
    )
    per_core = [steps / s for s in d.meta["worker_loop_s"]]
    out["pool_2_per_core"] = float(np.mean(per_core))
    print(
        f"{env_id}: 2 pool workers, each worker's own loop: "
        + ", ".join(f"{r:.0f}" for r in per_core)
        + f" steps/s per core (mean {np.mean(per_core):.0f}; both cores busy)"
    )
    return out


if __name__ == "__main__":
    cli(main, "eval.bench_collect")
