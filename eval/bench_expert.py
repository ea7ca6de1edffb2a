"""Benchmark: the scene experts' control steps per second among obstacles, on recorded
observations (the simulator excluded).

Run:  python -m eval.bench_expert           (about a minute)
      python -m eval.bench_expert --quick

Observations are recorded once from `SideBySide-v0` with 10 obstacles (7 discs, 2 boxes, 1
moving disc; the scene of `eval.bench_env`) and the default noisy sensors, the robot driven by
`mpc-ltv`; each policy is then timed on the same observations (perception, tracker,
supervisor, QP, shield: everything ``predict`` does), reset at each episode start, one pass at
a time, the policies' passes interleaved (this VM's speed drifts by tens of percent within a
minute: interleaving puts a slow spell on every row alike). The target of the scene expert
(issue 12): at least 2,000 steps/s on one core with 10 tracked obstacles. Printed: steps/s
(median of the passes), the median and p99 step time, and the ratio to the target.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import accompany_gym  # noqa: F401
from agents import make_policy
from eval.bench_env import OBSTACLES
from eval.common import cli

POLICIES = ("mpc-robust", "mpc-ltv", "mpc-track", "mpc-adaptive", "orca", "dwa")
TARGET_STEPS_PER_S = 2000.0


def _env() -> gym.Env:
    return gym.make("SideBySide-v0", scenario={"obstacles": OBSTACLES})


def record(n: int, seed: int = 0) -> tuple[list[dict], list[bool]]:
    """``n`` observations and whether each starts an episode."""
    env = _env()
    pol = make_policy("mpc-ltv", env)
    obs, _ = env.reset(seed=seed)
    pol.reset(seed)
    out, starts = [], []
    start = True
    for _ in range(n):
        out.append(obs)
        starts.append(start)
        obs, _, term, trunc, _ = env.step(pol.predict(obs)[0])
        start = bool(term or trunc)
        if start:
            obs, _ = env.reset()
            pol.reset()
    return out, starts


def bench(name: str, observations: list[dict], starts: list[bool], repeats: int) -> dict[str, float]:
    """One policy alone: ``repeats`` passes over the observations."""
    return bench_all([name], observations, starts, repeats)[name]


def bench_all(
    names: list[str], observations: list[dict], starts: list[bool], repeats: int
) -> dict[str, dict[str, float]]:
    """Every policy of ``names`` timed over the same observations, the passes interleaved
    (pass 1 of each policy, then pass 2 of each, ...), so that a slow spell of the machine
    falls on all of them alike and the ratios between rows hold; each policy's steps/s is the
    median of its passes."""
    pols = {name: make_policy(name, _env()) for name in names}
    times: dict[str, list[float]] = {name: [] for name in names}
    rates: dict[str, list[float]] = {name: [] for name in names}
    for _ in range(repeats):
        for name, pol in pols.items():
            r0 = time.perf_counter()
            for obs, start in zip(observations, starts):
                if start:
                    pol.reset()
                t0 = time.perf_counter()
                pol.predict(obs)
                times[name].append(time.perf_counter() - t0)
            rates[name].append(len(observations) / (time.perf_counter() - r0))
    out = {}
    for name in names:
        t = np.array(times[name])
        out[name] = {
            "steps_per_s": float(np.median(rates[name])),
            "median_us": 1e6 * float(np.median(t)),
            "p99_us": 1e6 * float(np.percentile(t, 99)),
        }
    return out


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="tiny budget (smoke test)")
    args = parser.parse_args(argv)
    n, repeats = (150, 1) if args.quick else (1800, 5)
    observations, starts = record(n)
    print(
        f"Scene experts on {n} recorded observations of SideBySide-v0 with 10 obstacles "
        f"x {repeats}, the policies' passes interleaved (one process, one core); target {TARGET_STEPS_PER_S:,.0f} steps/s"
    )
    print(f"{'policy':>14} {'steps/s':>8} {'median us':>10} {'p99 us':>8} {'vs target':>10}")
    results = bench_all(list(POLICIES), observations, starts, repeats)
    for name, r in results.items():
        print(
            f"{name:>14} {r['steps_per_s']:>8.0f} {r['median_us']:>10.0f} {r['p99_us']:>8.0f} "
            f"{r['steps_per_s'] / TARGET_STEPS_PER_S:>9.2f}x"
        )
    return results


if __name__ == "__main__":
    cli(main, "eval.bench_expert")
