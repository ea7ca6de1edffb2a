"""The paper's evaluation, reproduced: Table I, the obstacle scenario, abrupt changes, figures.

Run:  python -m eval.table1                 (the README's main job; about 2 minutes on 2 cores)
      python -m eval.table1 --obstacle-seeds 10 --noisy-seeds 2   (quicker)

Conditions the paper leaves open are fixed as in the docs/model.md section 7 (and the registered
scenarios): robot on its slot circle 0.2 rad behind the slot at the equilibrium velocity,
1.0 m/s for 20 s on the line, the a = 8 m Bernoulli 8 at 0.8 +- 0.2 m/s (period 15 s) for one
lap, 30 Hz, |v| <= 1.5 m/s, |w| <= 2 rad/s, rho_d = 1 m, alpha_d = +pi/2, d = 0.2 m,
Np = 20, Nc = 5, q = (10, 10, 1), r = (1, 1), |du| <= (0.1, 0.1) per step, sigma = 1e5, M = 5.

Controllers: ``mpc-paper`` (operating point as printed: beta_d = 0, K_f = I, affine term
dropped, a13 sign fixed), ``mpc`` (exact equilibrium feed-forward and beta_d), ``pid`` (same
feed-forward) and ``pid-noff`` (no feed-forward). All read the sensor observation through the
same perception; "noise-free" makes the EMTM, LiDAR and odometry ideal, as in the paper's
simulation.
"""

from __future__ import annotations

import argparse
import json
import math
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from accompany_gym.metrics import reconvergence_times, recovery_time, settled
from eval.common import FIGURES, Episode, cli, fmt, rollout

PAPER = {  # Table I: rho, alpha, beta RMSE; v, w RMSV
    ("SideBySideLine-v0", "MPC"): (0.00, 0.02, 0.00, 0.08, 0.00),
    ("SideBySideLine-v0", "PID"): (0.14, 0.30, 0.00, 0.19, 0.00),
    ("SideBySideFigure8-v0", "MPC"): (0.03, 0.04, 0.01, 0.06, 0.00),
    ("SideBySideFigure8-v0", "PID"): (0.11, 0.15, 0.04, 0.11, 0.07),
}
POLICIES = ("mpc-paper", "mpc", "pid", "pid-noff")
METRICS = ("rmse_rho_m", "rmse_alpha_rad", "rmse_beta_rad", "rmsv_v_mps", "rmsv_w_radps")
RECOVERY_TOL = np.array([0.05, 0.05, 0.1])  # rho [m], alpha [rad], beta [rad] vs the exact target


def _run(args: tuple) -> Episode:
    return rollout(*args)


def table1(noise_free: bool, seeds: list[int], pool: ProcessPoolExecutor) -> dict:
    jobs = [
        (env_id, pol, seed, {"noise_free": noise_free})
        for env_id in ("SideBySideLine-v0", "SideBySideFigure8-v0")
        for pol in POLICIES
        for seed in seeds
    ]
    eps = list(pool.map(_run, jobs))
    out: dict = {}
    title = (
        "noise-free sensing (as in the paper)"
        if noise_free
        else f"default noisy EMTM/LiDAR/odometry, mean of {len(seeds)} seeds"
    )
    print(f"\n### Table I, {title}\n")
    print(
        "| trajectory | method | rho [m] | alpha [rad] | beta [rad] | v [m/s] | w [rad/s] | beta vs exact beta_d | v vs exact u_d | paper (rho/alpha/beta/v/w) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for env_id in ("SideBySideLine-v0", "SideBySideFigure8-v0"):
        for pol in POLICIES:
            sel = [e for e in eps if e.env_id == env_id and e.policy == pol]
            mean = {k: float(np.mean([e.metrics[k] for e in sel])) for k in sel[0].metrics}
            out[f"{env_id}/{pol}"] = mean
            paper = PAPER[(env_id, "MPC" if pol.startswith("mpc") else "PID")]
            name = "Linear" if "Line" in env_id else "8-shaped"
            cells = " | ".join(fmt(mean[k]) for k in METRICS)
            print(
                f"| {name} | {pol} | {cells} | {fmt(mean['rmse_beta_exact_rad'])} | "
                f"{fmt(mean['rmsv_v_exact_mps'])} | {'/'.join(f'{x:.2f}' for x in paper)} |"
            )
    return out


def obstacles(seeds: list[int], pool: ProcessPoolExecutor) -> dict:
    out: dict = {}
    print(
        f"\n### Figure-8 with obstacles (Figs. 5, 7), {len(seeds)} seeds, default noisy sensors\n"
    )
    print(
        "| controller | collisions (obstacle / person) | min clearance [m] | min person distance [m] | max abs rho error [m] | re-convergence [s] median / max | rho RMSE [m] | solver fallbacks | policy ms/step |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for pol in ("mpc-bd", "mpc-soft", "mpc"):
        eps = list(pool.map(_run, [("SideBySideFigure8Obstacles-v0", pol, s, {}) for s in seeds]))
        n_obs = sum(1 for e in eps if e.terminated and e.metrics["min_clearance_m"] <= 1e-3)
        n_per = sum(1 for e in eps if e.terminated and e.metrics["min_person_distance_m"] <= 1e-3)
        rec = []
        for e in eps:
            a = e.log.arrays()
            err = a["zeta"] - a["zeta_desired"]
            err[:, 1:] = np.mod(err[:, 1:] + math.pi, 2 * math.pi) - math.pi
            rec += reconvergence_times(
                a["t"], a["min_obstacle_distance_m"], settled(err, np.array([0.1, 0.1, 0.2]))
            )
        finite = [r for r in rec if math.isfinite(r)]
        out[pol] = {
            "collisions_obstacle": n_obs,
            "collisions_person": n_per,
            "min_clearance_m": min(e.metrics["min_clearance_m"] for e in eps),
            "min_person_distance_m": min(e.metrics["min_person_distance_m"] for e in eps),
            "max_abs_rho_error_m": max(e.metrics["max_abs_rho_error_m"] for e in eps),
            "reconvergence_median_s": float(np.median(finite)) if finite else math.inf,
            "reconvergence_max_s": max(rec) if rec else math.nan,
            "unrecovered_passes": len(rec) - len(finite),
            "fallbacks": sum(e.fallbacks for e in eps),
            "policy_ms": float(np.mean([e.metrics["policy_ms_mean"] for e in eps])),
        }
        o = out[pol]
        print(
            f"| {pol} | {o['collisions_obstacle']} / {o['collisions_person']} | {fmt(o['min_clearance_m'], 2)} | "
            f"{fmt(o['min_person_distance_m'], 2)} | {fmt(o['max_abs_rho_error_m'], 2)} | "
            f"{fmt(o['reconvergence_median_s'], 2)} / {fmt(o['reconvergence_max_s'], 2)} | "
            f"{fmt(float(np.mean([e.metrics['rmse_rho_m'] for e in eps])))} | {o['fallbacks']} | {fmt(o['policy_ms'], 2)} |"
        )
    return out


EVENTS = {
    "SideBySideSpeedSteps-v0": (7.0, 14.0),
    "SideBySideCircle-v0": (10.0,),
    "SideBySideTurns-v0": (10.0, 20.0),
}


def abrupt(pool: ProcessPoolExecutor) -> dict:
    out: dict = {}
    print(
        "\n### Abrupt changes (Figs. 4a, 4c, 8), noise-free, seed 0: recovery time after each event\n"
    )
    print(
        "(recovered: |rho - rho_d| <= 0.05 m, |alpha - alpha_d| <= 0.05 rad, |beta - beta_d| <= 0.1 rad for 0.5 s)\n"
    )
    print(
        "| scenario | controller | events [s] | recovery [s] | peak abs alpha error [rad] | collisions |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    jobs = [(env_id, pol, 0, {"noise_free": True}) for env_id in EVENTS for pol in ("mpc", "pid")]
    for e in pool.map(_run, jobs):
        a = e.log.arrays()
        err = a["zeta"] - a["zeta_desired"]
        err[:, 1:] = np.mod(err[:, 1:] + math.pi, 2 * math.pi) - math.pi
        ok = settled(err, RECOVERY_TOL)
        rec = [recovery_time(a["t"], ok, t_ev) for t_ev in EVENTS[e.env_id]]
        out[f"{e.env_id}/{e.policy}"] = {
            "recovery_s": rec,
            "peak_alpha_rad": float(np.max(np.abs(err[:, 1]))),
        }
        print(
            f"| {e.env_id} | {e.policy} | {', '.join(str(x) for x in EVENTS[e.env_id])} | "
            f"{', '.join(fmt(r, 2) for r in rec)} | {fmt(float(np.max(np.abs(err[a['t'] > 1.0, 1]))), 3)} | "
            f"{int(e.metrics['collisions'])} |"
        )
    return out


def figures(pool: ProcessPoolExecutor) -> list[Path]:
    """The paper's figures: trajectories with person-robot lines, zeta and velocities over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    FIGURES.mkdir(parents=True, exist_ok=True)
    paths = []
    cases = [
        ("SideBySideSpeedSteps-v0", "mpc", "fig4a_speed_steps"),
        ("SideBySideCircle-v0", "mpc", "fig4c_circle"),
        ("SideBySideFigure8Obstacles-v0", "mpc", "fig5_figure8_obstacles"),
        ("SideBySideTurns-v0", "mpc", "fig8_turns"),
    ]
    eps = list(pool.map(_run, [(c[0], c[1], 0, {}) for c in cases]))
    for (env_id, _pol, name), e in zip(cases, eps):
        a = e.log.arrays()
        fig = plt.figure(figsize=(12, 7))
        ax = fig.add_subplot(1, 2, 1)
        ax.plot(a["person_pose"][:, 0], a["person_pose"][:, 1], "r-", lw=1.5, label="person")
        ax.plot(a["robot_pose"][:, 0], a["robot_pose"][:, 1], "b-", lw=1.5, label="robot")
        for k in range(0, len(a["t"]), 60):
            ax.plot(
                [a["person_pose"][k, 0], a["robot_pose"][k, 0]],
                [a["person_pose"][k, 1], a["robot_pose"][k, 1]],
                "g--",
                lw=0.8,
            )
        if "Obstacles" in env_id:
            import gymnasium as gym

            env = gym.make(env_id)
            env.reset(seed=0)
            obs = env.unwrapped.world.obstacles
            for (cx, cy), r in zip(obs.centres, obs.radii):
                ax.add_patch(plt.Circle((cx, cy), r, color="0.5"))
                ax.add_patch(
                    plt.Circle((cx, cy), r + 0.25 + 2.0, color="k", fill=False, ls="--", lw=0.6)
                )
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.legend(loc="best")
        ax.set_title(f"{env_id}: trajectories (green: person-robot line every 2 s)")
        t = a["t"]
        zd = a["zeta_desired"]
        for i, (lab, unit) in enumerate((("rho", "m"), ("alpha", "rad"), ("beta", "rad"))):
            axz = fig.add_subplot(5, 2, 2 * i + 2)
            axz.plot(t, a["zeta"][:, i], "b-", lw=1)
            axz.plot(t, zd[:, i], "k:", lw=1)
            axz.set_ylabel(f"{lab} [{unit}]")
        for j, (lab, lim) in enumerate((("v [m/s]", 1.5), ("w [rad/s]", 2.0))):
            axv = fig.add_subplot(5, 2, 8 + 2 * j)
            axv.plot(t, a["robot_velocity"][:, j], "b-", lw=1, label="robot")
            axv.plot(t, a["person_velocity"][:, j], "r:", lw=1, label="person")
            axv.axhline(lim, color="k", ls=":", lw=0.6)
            axv.axhline(-lim if j else 0, color="k", ls=":", lw=0.6)
            axv.set_ylabel(lab)
        axv.set_xlabel("t [s]")
        fig.tight_layout()
        path = FIGURES / f"{name}.png"
        fig.savefig(path, dpi=80)
        plt.close(fig)
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--obstacle-seeds", type=int, default=100)
    parser.add_argument("--noisy-seeds", type=int, default=5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args(argv)
    results: dict = {}
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results["table1_noise_free"] = table1(True, [0], pool)
        results["table1_noisy"] = table1(False, list(range(args.noisy_seeds)), pool)
        results["obstacles"] = obstacles(list(range(args.obstacle_seeds)), pool)
        results["abrupt"] = abrupt(pool)
        if not args.no_figures:
            paths = figures(pool)
            print("\nfigures: " + ", ".join(str(p) for p in paths))
    if args.json:
        args.json.write_text(json.dumps(results, indent=1, default=float))
    return results


if __name__ == "__main__":
    cli(main, "eval.table1")
