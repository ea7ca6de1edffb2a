"""Benchmark: MPC control steps per second (perception + build + QP update/solve) and the
breakdown, on observations recorded from real episodes.

Run:  python -m eval.bench_mpc           (about 20 s)
      python -m eval.bench_mpc --quick

Observations are recorded once from `SideBySideFigure8-v0` (noisy sensors) driven by the MPC;
the controller is then timed alone on them, so the figures exclude the simulator. Target: at
least 5,000 steps/s on one core (25x the paper's ~200 Hz), with the p99 step time; both QP
backends (DAQP, the default, and OSQP).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import accompany_gym  # noqa: F401
from agents import make_policy
from agents.mpc import MpcConfig
from eval.common import cli


def record(env_id: str, n: int, seed: int = 0) -> list[dict]:
    env = gym.make(env_id)
    pol = make_policy("mpc", env)
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(n):
        out.append(obs)
        obs, _, term, trunc, _ = env.step(pol.predict(obs)[0])
        if term or trunc:
            obs, _ = env.reset()
            pol.reset()
    return out


def bench(observations: list[dict], config: MpcConfig, repeats: int) -> dict[str, float]:
    env = gym.make("SideBySideFigure8-v0")
    pol = make_policy("mpc", env, config=config)
    parts = {"perception": [], "build": [], "qp": [], "solve": [], "total": []}
    iters = []
    rates = []
    for _ in range(repeats):
        pol.reset()
        r0 = time.perf_counter()
        for obs in observations:
            t0 = time.perf_counter()
            pol.command(obs)
            total = time.perf_counter() - t0
            st = pol.stats
            if st.mode != "mpc":
                continue
            parts["total"].append(total)
            parts["perception"].append(st.perception_s)
            parts["build"].append(st.build_s)
            parts["qp"].append(st.qp_s)
            parts["solve"].append(st.solve_time_s)
            iters.append(st.iters)
        rates.append(len(observations) / (time.perf_counter() - r0))
    tot = np.array(parts["total"])
    res = {f"{k}_us_median": 1e6 * float(np.median(v)) for k, v in parts.items()}
    res["total_us_p99"] = 1e6 * float(np.percentile(tot, 99))
    res["steps_per_s"] = 1.0 / float(np.mean(tot))
    res["steps_per_s_best_repeat"] = float(np.max(rates))
    res["iters_median"] = float(np.median(iters))
    res["fallbacks"] = float(pol.stats.fallbacks)
    return res


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    n, repeats = (200, 1) if args.quick else (1540, 5)
    observations = record("SideBySideFigure8-v0", n)
    print(f"MPC benchmark on {n} recorded observations x {repeats} (one process, one core)")
    print(
        f"{'Np/Nc':>7} {'steps/s':>8} {'median us':>10} {'p99 us':>8} {'perception':>11} {'build':>7} {'QP upd+solve':>15} {'(QP solve)':>13} {'iters':>6}"
    )
    results = {}
    for solver in ("daqp", "osqp"):
        print(f"solver {solver}:")
        for n_p, n_c in ((10, 3), (20, 5), (40, 10)):
            cfg = MpcConfig(horizon_pred=n_p, horizon_ctrl=n_c, solver=solver)
            r = bench(observations, cfg, repeats)
            results[f"{n_p}/{n_c}" + ("" if solver == "daqp" else " osqp")] = r
            print(
                f"{n_p:>3}/{n_c:<3} {r['steps_per_s']:>8.0f} {r['total_us_median']:>10.0f} {r['total_us_p99']:>8.0f} "
                f"{r['perception_us_median']:>11.0f} {r['build_us_median']:>7.0f} {r['qp_us_median']:>15.0f} "
                f"{r['solve_us_median']:>13.0f} {r['iters_median']:>6.0f}"
            )
    r = results["20/5"]
    print(
        f"\ndefault (Np 20, Nc 5): {r['steps_per_s']:.0f} steps/s = {r['steps_per_s'] / 200:.1f}x the paper's ~200 Hz; target 5,000"
    )
    return results


if __name__ == "__main__":
    cli(main, "eval.bench_mpc")
