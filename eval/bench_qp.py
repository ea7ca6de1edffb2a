"""Benchmark: the MPC's QP backends, DAQP and OSQP, on the QPs the experts really solve.

Run:  python -m eval.bench_qp [--steps 3000] [--env SideBySide-v0]   (about 30 s)

The QPs are recorded from one collection run of each expert (``mpc-bd``: 11 variables, 31
rows; the robust ``mpc``: 22 variables, 94 rows whose safety rows change every step). Each
recorded problem is then solved by both backends, each in its own fresh instance, in the
recorded order (so OSQP warm-starts from the previous problem, as in the controller). Printed:
median and p99 solve time including the Python call, the ratio, solve failures, and how far
OSQP's answers are from DAQP's (DAQP is exact to its feasibility tolerance, OSQP to eps).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

import accompany_gym  # noqa: F401
from agents.learned.collect import make_labelled_env
from agents.mpc.qp import make_qp
from eval.common import cli

Problem = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]


def record(env_id: str, expert: str, steps: int, seed: int = 1) -> tuple[list[Problem], object]:
    """Every QP the expert solves while it drives ``steps`` steps (labels as in collection)."""
    env = make_labelled_env(env_id, expert)()
    pol = env.expert  # type: ignore[attr-defined]
    real = pol.qp
    problems: list[Problem] = []

    class Recorder:
        n, m = real.n, real.m

        def solve(self, p, q, lo, hi, a=None):  # type: ignore[no-untyped-def]
            problems.append(
                (p.copy(), q.copy(), lo.copy(), hi.copy(), None if a is None else a.copy())
            )
            return real.solve(p, q, lo, hi, a)

    pol.qp = Recorder()
    _, info = env.reset(seed=seed)
    for _ in range(steps):
        _, _, term, trunc, info = env.step(info["expert_action"])
        if term or trunc:
            _, info = env.reset()
    env.close()
    return problems, pol


def run(backend: object, problems: list[Problem]) -> tuple[np.ndarray, list, dict[str, int]]:
    """Solve times [s], solutions (None when failed) and the failures counted by status."""
    times, xs, fails = [], [], {}
    for p, q, lo, hi, a in problems:
        t0 = time.perf_counter()
        res = backend.solve(p, q, lo, hi, a)  # type: ignore[attr-defined]
        times.append(time.perf_counter() - t0)
        xs.append(res.x)
        if not res.ok:
            fails[res.status] = fails.get(res.status, 0) + 1
    return np.array(times), xs, fails


def main(argv: list[str] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--env", default="SideBySide-v0")
    a = ap.parse_args(argv)
    out: dict[str, float] = {}
    for expert in ("mpc-bd", "mpc"):
        problems, pol = record(a.env, expert, a.steps)
        cfg = pol.cfg  # type: ignore[attr-defined]
        a_con, mask = pol.qp_layout  # type: ignore[attr-defined]
        daqp = make_qp(dataclasses.replace(cfg, solver="daqp"), a_con.copy(), mask)
        osqp = make_qp(dataclasses.replace(cfg, solver="osqp"), a_con.copy(), mask)
        t_d, x_d, f_d = run(daqp, problems)
        t_o, x_o, f_o = run(osqp, problems)
        dx = [np.abs(u - v).max() for u, v in zip(x_d, x_o) if u is not None and v is not None]
        med_d, med_o = np.median(t_d) * 1e6, np.median(t_o) * 1e6
        print(
            f"{expert} ({len(problems)} QPs, {daqp.n} variables, {daqp.m} rows): "
            f"DAQP median {med_d:.1f} us (p99 {np.quantile(t_d, 0.99) * 1e6:.0f}, mean "
            f"{t_d.mean() * 1e6:.1f}), failed: {f_d or 'none'}; OSQP eps {cfg.eps_abs:g} median {med_o:.1f} us "
            f"(p99 {np.quantile(t_o, 0.99) * 1e6:.0f}, mean {t_o.mean() * 1e6:.1f}), failed: {f_o or 'none'}; "
            f"OSQP/DAQP mean time {t_o.mean() / t_d.mean():.1f}x; |x_osqp - x_daqp| median "
            f"{np.median(dx):.1e}, max {np.max(dx):.1e}"
        )
        out[f"{expert}_ratio"] = float(t_o.mean() / t_d.mean())
        out[f"{expert}_daqp_failed"] = float(sum(f_d.values()))
        out[f"{expert}_osqp_failed"] = float(sum(f_o.values()))
        out[f"{expert}_max_dx"] = float(np.max(dx)) if dx else float("nan")
    return out


if __name__ == "__main__":
    cli(main, "eval.bench_qp")
