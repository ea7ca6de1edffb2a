"""MPC, PID and learned policies on the same seeded episodes of every scenario: one table.

Run:  python -m eval.compare                               (shipped bc/dagger, 3 seeds)
      python -m eval.compare --extra ppo=runs/<run>/policy.npz --seeds 5
      python -m eval.compare --backend ray [--address HEAD:6379]   (on Ray; the same table)

Columns: the Table I metrics (RMSE of rho, alpha, beta against the paper's nominal; RMSV of
u - u_h), collisions, in-formation fraction and the policy's compute time per step. A box plot
of the per-episode rho and alpha RMSE goes to eval/figures/compare.png, the paths of the
person and of every policy's robot on the first seed of each scenario to
eval/figures/compare_trajectories.png.
"""

from __future__ import annotations

import argparse

import numpy as np

from accompany_gym.backends import add_arguments, map_jobs
from eval.common import FIGURES, Episode, cli, fmt, rollout

SCENARIOS = (
    "SideBySideLine-v0",
    "SideBySideFigure8-v0",
    "SideBySideSpeedSteps-v0",
    "SideBySideCircle-v0",
    "SideBySideTurns-v0",
    "SideBySideFigure8Obstacles-v0",
    "SideBySide-v0",
)


def _run(job: tuple) -> Episode:
    return rollout(*job)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--policies", nargs="+", default=["mpc", "pid", "bc", "dagger"])
    p.add_argument(
        "--extra",
        nargs="*",
        default=[],
        help="NAME=PATH of more bundles (e.g. ppo=runs/.../policy.npz)",
    )
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument(
        "--first-seed", type=int, default=100, help="held out from training (which uses 0..)"
    )
    p.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--no-figure", action="store_true")
    p.add_argument(
        "--no-timing", action="store_true",
        help="leave out the ms/step column (a measurement: the rest is a function of the seeds)",
    )
    add_arguments(p)
    a = p.parse_args(argv)
    policies = {name: name for name in a.policies}
    for item in a.extra:
        name, _, path = item.partition("=")
        policies[name] = path
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    jobs = [(env_id, pol, s) for env_id in a.scenarios for pol in policies.values() for s in seeds]
    eps = map_jobs(_run, jobs, a.backend, a.workers, a.address)
    by = {(e.env_id, e.policy, e.seed): e for e in eps}
    print(
        f"\n### Policies on the same seeded episodes (seeds {seeds[0]}..{seeds[-1]}, default noisy sensors)\n"
    )
    timing = not a.no_timing
    print(
        "| scenario | policy | rho [m] | alpha [rad] | beta [rad] | v [m/s] | w [rad/s] | collisions | in formation | steps |"
        + (" ms/step |" if timing else "")
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |" + (" --- |" if timing else ""))
    table: dict = {}
    for env_id in a.scenarios:
        for name, pol in policies.items():
            ms = [by[(env_id, pol, s)].metrics for s in seeds]
            mean = {k: float(np.mean([m[k] for m in ms])) for k in ms[0]}
            mean["collisions"] = float(sum(m["collisions"] for m in ms))
            table[f"{env_id}/{name}"] = mean
            print(
                f"| {env_id} | {name} | {fmt(mean['rmse_rho_m'])} | {fmt(mean['rmse_alpha_rad'])} | "
                f"{fmt(mean['rmse_beta_rad'])} | {fmt(mean['rmsv_v_mps'])} | {fmt(mean['rmsv_w_radps'])} | "
                f"{int(mean['collisions'])} | {fmt(mean['in_formation'], 2)} | {mean['steps']:.0f} |"
                + (f" {fmt(mean['policy_ms_mean'], 3)} |" if timing else "")
            )
    if not a.no_figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(12, 4))
        for ax, key, label in (
            (axes[0], "rmse_rho_m", "rho RMSE [m]"),
            (axes[1], "rmse_alpha_rad", "alpha RMSE [rad]"),
        ):
            data = [[e.metrics[key] for e in eps if e.policy == pol] for pol in policies.values()]
            ax.boxplot(data, tick_labels=list(policies))
            ax.set_yscale("log")
            ax.set_ylabel(label)
            ax.set_title(f"per episode, {len(a.scenarios)} scenarios x {len(seeds)} seeds")
        fig.tight_layout()
        FIGURES.mkdir(parents=True, exist_ok=True)
        fig.savefig(FIGURES / "compare.png", dpi=80)
        plt.close(fig)
        # Trajectories: the first seed of each scenario, the person and every policy's robot.
        n = len(a.scenarios)
        cols = min(n, 4)
        rows = (n + cols - 1) // cols
        fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.0 * rows), squeeze=False)
        colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        for ax, env_id in zip(axes.flat, a.scenarios):
            for i, (name, pol) in enumerate(policies.items()):
                arr = by[(env_id, pol, seeds[0])].log.arrays()
                if i == 0:
                    ax.plot(
                        arr["person_pose"][:, 0],
                        arr["person_pose"][:, 1],
                        "k-",
                        lw=2.0,
                        label="person",
                    )
                c = colours[i % len(colours)]
                ax.plot(
                    arr["robot_pose"][:, 0], arr["robot_pose"][:, 1], "-", c=c, lw=1.0, label=name
                )
                hit = np.flatnonzero(arr["collision"])
                if len(hit):
                    ax.plot(*arr["robot_pose"][hit[0], :2], "x", c=c, ms=10, mew=2)
            ax.set_title(f"{env_id}, seed {seeds[0]}", fontsize=9)
            ax.set_aspect("equal", adjustable="datalim")
        for ax in list(axes.flat)[n:]:
            ax.axis("off")
        axes.flat[0].legend(fontsize=7, loc="best")
        fig.suptitle("robot paths (x: first collision)", fontsize=10)
        fig.tight_layout()
        fig.savefig(FIGURES / "compare_trajectories.png", dpi=70)
        plt.close(fig)
        print(f"\nfigures: {FIGURES / 'compare.png'}, {FIGURES / 'compare_trajectories.png'}")
    return table


if __name__ == "__main__":
    cli(main, "eval.compare")
