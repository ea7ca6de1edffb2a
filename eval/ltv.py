"""How well the MPC's prediction model predicts the motion its own plans cause, by distance from
the formation: the operating-point model (the paper's, ``mpc-robust``) against the model
linearised along the plan (``mpc-ltv``, agents/mpc/ltv.py).

Run:  python -m eval.ltv [--env SideBySide-v0] [--seeds 8] [--first-seed 300]   (about a minute)

For every solved step of the closed loop (each controller drives its own episodes; default noisy
sensors), the plan the QP returned is predicted by both models from the controller's own state
estimate and person velocity, and compared with an RK4 rollout of eq. 3 under the same inputs
(the person walking on at the estimated velocity): the error of the controlled point's position
relative to the person (rho, alpha as a point, metres), RMS over the horizon. Both models judge
the same plan, so the comparison is paired; the states are binned by the slot distance at the
step. Then the outcomes of the robust, the LTV and the tracking MPC on the same seeds in three
scenes (random obstacles with one moving; a crossing crowd; oncoming people).
"""

from __future__ import annotations

import argparse
import itertools
from collections import Counter

import gymnasium as gym
import numpy as np

import accompany_gym  # noqa: F401
from accompany_gym.backends import add_arguments, map_jobs
from accompany_gym.metrics import episode_outcome, slot_distance
from agents import make_policy
from agents.mpc.ltv import PlanLinearizer, nonlinear_rollout, shifted_plan
from agents.mpc.model import augment, operating_point
from agents.mpc.problem import Condenser
from eval.common import cli, fmt, rollout

BINS_M = (0.0, 0.25, 0.75, np.inf)
CONTROLLERS = ("mpc-robust", "mpc-ltv")
#: The outcome table's controllers and scenes.
OUTCOME_CONTROLLERS = ("mpc-robust", "mpc-ltv", "mpc-track")
OUTCOME_ENVS = ("SideBySide-v0", "SideBySideCrossing-v0", "SideBySideFrontal-v0")


def _points(zeta: np.ndarray) -> np.ndarray:
    return np.stack([zeta[:, 0] * np.cos(zeta[:, 1]), zeta[:, 0] * np.sin(zeta[:, 1])], axis=1)


def prediction_errors(job: tuple[str, str, int, int]) -> np.ndarray:
    """(n, 3): slot distance, operating-point model error, plan model error [m] per solved step."""
    env_id, name, seed, max_steps = job
    env = gym.make(env_id)
    policy = make_policy(name, env)
    cfg, tau, d = policy.cfg, policy.dt, policy.d
    lin = PlanLinearizer(cfg.horizon_pred, cfg.horizon_ctrl, d, tau)
    lti = Condenser(cfg.horizon_pred, cfg.horizon_ctrl)
    obs, _ = env.reset(seed=seed)
    previous_plan = None
    rows = []
    for _ in range(max_steps):
        action, _ = policy.predict(obs)
        st = policy.stats
        if st.mode == "mpc" and st.prediction is not None:
            _, plan, _, delta, _, zeta_op = st.prediction
            e0, ut_prev = delta[:3], delta[3:]
            du = plan.reshape(-1, 2)
            ut = lin.nominal_inputs(ut_prev, du)
            try:
                truth = nonlinear_rollout(
                    tuple(zeta_op + e0), np.asarray(st.u_d) + ut, st.u_h, d, tau, substeps=10
                )
            except (FloatingPointError, ZeroDivisionError):
                truth = None
            if truth is not None:
                op = operating_point(policy.rho_d, policy.alpha_d, st.u_h, d, tau, cfg.operating_point)
                th, ph, g = lti.condense(*augment(op.A, op.B, op.c))
                p_lti = (th @ plan + ph @ delta + g).reshape(-1, 3) + zeta_op
                th, ph, g = lin.condense(
                    e0, ut_prev, shifted_plan(previous_plan, cfg.horizon_ctrl), tuple(zeta_op),
                    st.u_d, st.u_h,
                )
                p_ltv = (th @ plan + ph @ delta + g).reshape(-1, 3) + zeta_op
                true_pts = _points(truth)
                err = [
                    float(np.sqrt(np.mean(np.sum((_points(p) - true_pts) ** 2, axis=1))))
                    for p in (p_lti, p_ltv)
                ]
                dist = float(slot_distance((zeta_op + e0)[None], np.asarray(zeta_op)[None])[0])
                rows.append((dist, *err))
            previous_plan = plan.copy()
        else:
            previous_plan = None
        obs, _, term, trunc, _ = env.step(action)
        if term or trunc:
            break
    env.close()
    return np.array(rows).reshape(-1, 3)


def _outcome(job: tuple[str, str, int]) -> tuple[str, float]:
    env_id, name, seed = job
    ep = rollout(env_id, name, seed)
    return episode_outcome(ep.log), ep.metrics["in_formation"]


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="SideBySide-v0")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--first-seed", type=int, default=300)
    p.add_argument("--outcome-seeds", type=int, default=40, help="episodes per controller and scene")
    p.add_argument("--outcome-envs", nargs="+", default=list(OUTCOME_ENVS))
    p.add_argument("--max-steps", type=int, default=1500)
    p.add_argument("--workers", type=int, default=2)
    add_arguments(p)
    a = p.parse_args(argv)
    seeds = range(a.first_seed, a.first_seed + a.seeds)
    out: dict[str, dict[str, float]] = {}
    print(f"### Prediction error of the plan, {a.env} seeds {seeds[0]}..{seeds[-1]} "
          "(controlled point relative to the person, RMS over the horizon, mean over steps)\n")
    print("| closed loop of | slot distance | steps | operating-point model | plan model | ratio |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name in CONTROLLERS:
        parts = map_jobs(
            prediction_errors, [(a.env, name, s, a.max_steps) for s in seeds], a.backend,
            a.workers, a.address, progress=False,
        )
        rows = np.concatenate(parts)
        for lo, hi in itertools.pairwise(BINS_M):
            sel = rows[(rows[:, 0] >= lo) & (rows[:, 0] < hi)]
            label = f"{lo:.2f}-{hi:.2f} m" if np.isfinite(hi) else f"> {lo:.2f} m"
            if len(sel) == 0:
                print(f"| {name} | {label} | 0 | - | - | - |")
                continue
            m_lti, m_ltv = float(np.mean(sel[:, 1])), float(np.mean(sel[:, 2]))
            out[f"{name}/{label}"] = {"steps": float(len(sel)), "lti_m": m_lti, "ltv_m": m_ltv}
            print(f"| {name} | {label} | {len(sel)} | {fmt(m_lti, 4)} | {fmt(m_ltv, 4)} | "
                  f"{m_lti / m_ltv:.1f}x |")
    outcome_seeds = range(a.first_seed, a.first_seed + a.outcome_seeds)
    print(f"\n### Outcomes, seeds {outcome_seeds[0]}..{outcome_seeds[-1]}\n")
    print("| scene | controller | success | person lost | collisions | timeout | in formation |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for env_id in a.outcome_envs:
        for name in OUTCOME_CONTROLLERS:
            res = map_jobs(_outcome, [(env_id, name, s) for s in outcome_seeds], a.backend,
                           a.workers, a.address, progress=False)
            c = Counter(r[0] for r in res)
            coll = sum(v for k, v in c.items() if k.startswith("collision"))
            inf = float(np.mean([r[1] for r in res]))
            out[f"{env_id}/{name}/outcomes"] = {
                "success": c["success"], "person_lost": c["person_lost"], "collisions": coll,
                "timeout": c["timeout"], "in_formation": inf,
            }
            print(f"| {env_id} | {name} | {c['success']} | {c['person_lost']} | {coll} | "
                  f"{c['timeout']} | {100 * inf:.1f} % |")
    return out


if __name__ == "__main__":
    cli(main, "eval.ltv")
