"""BC against DAgger (and the MPC expert) on the same held-out seeds, with paired tests.

Run:  python -m eval.bc_vs_dagger                 (the shipped networks, seeds 100-119, ~1 min)
      python -m eval.bc_vs_dagger --bc runs/.../policy.npz --dagger runs/.../policy.npz

Prints each policy's mean RMSE of rho and alpha (against the side each one chose: the scene
expert and its learners switch sides) on SideBySideFigure8-v0 (noisy sensors; another
scenario with --env) with its standard error, its gap to the expert (``--expert``, the shipped
networks' own: mpc-adaptive), collisions and mean episode length, then the paired per-seed difference BC - DAgger with a paired t-test and a Wilcoxon
signed-rank test (scipy).
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from eval.common import cli, rollout


def _run(job: tuple[str, str, int]) -> tuple[float, float, float, float]:
    env_id, policy, seed = job
    m = rollout(env_id, policy, seed).metrics
    return m["rmse_rho_m"], m["rmse_alpha_chosen_rad"], m["collisions"], m["steps"]


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--expert", default="mpc-adaptive", help="the expert the networks imitate")
    p.add_argument("--bc", default="bc")
    p.add_argument("--dagger", default="dagger")
    p.add_argument("--env", default="SideBySideFigure8-v0")
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=100, help="held out from training (0..)")
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args(argv)
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    names = {"expert": a.expert, "bc": a.bc, "dagger": a.dagger}
    res: dict[str, np.ndarray] = {}
    with ProcessPoolExecutor(a.workers) as pool:
        for key, pol in names.items():
            res[key] = np.array(list(pool.map(_run, [(a.env, pol, s) for s in seeds])))
    out: dict[str, dict[str, float]] = {}
    print(f"\n{a.env}, seeds {seeds[0]}..{seeds[-1]} (noisy sensors)\n")
    # An episode ends at a collision: its RMSE then covers only the steps before it, so read the
    # RMSE columns together with the collisions and the mean episode length.
    print(
        "| policy | rho RMSE [m] | vs expert | alpha RMSE [rad] | vs expert | collisions | mean steps |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    base = res["expert"].mean(axis=0)
    for key, r in res.items():
        m, se = r.mean(axis=0), r.std(axis=0, ddof=1) / np.sqrt(len(r))
        gap = 100 * (m[:2] / base[:2] - 1)
        out[key] = {
            "rho": float(m[0]),
            "alpha": float(m[1]),
            "rho_gap_pct": float(gap[0]),
            "alpha_gap_pct": float(gap[1]),
            "collisions": float(r[:, 2].sum()),
            "mean_steps": float(m[3]),
        }
        print(
            f"| {key if key != 'expert' else a.expert} | {m[0]:.5f} ± {se[0]:.5f} | {gap[0]:+.1f} % | {m[1]:.5f} ± {se[1]:.5f} | {gap[1]:+.1f} % | {int(r[:, 2].sum())} | {m[3]:.0f} |"
        )
    from scipy import stats

    print()
    for i, name in enumerate(("rho", "alpha")):
        d = res["bc"][:, i] - res["dagger"][:, i]
        t = stats.ttest_rel(res["bc"][:, i], res["dagger"][:, i])
        w = stats.wilcoxon(res["bc"][:, i], res["dagger"][:, i])
        out[f"paired_{name}"] = {
            "mean_diff": float(d.mean()),
            "dagger_better": int((d > 0).sum()),
            "t_p": float(t.pvalue),
            "wilcoxon_p": float(w.pvalue),
        }
        print(
            f"{name}: BC - DAgger per seed {d.mean():+.5f} on average; DAgger better on "
            f"{int((d > 0).sum())} of {len(d)} seeds; paired t-test p = {t.pvalue:.2g}, Wilcoxon p = {w.pvalue:.2g}"
        )
    return out


if __name__ == "__main__":
    cli(main, "eval.bc_vs_dagger")
