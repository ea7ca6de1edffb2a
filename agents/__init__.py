"""Policies that map the env's observation to an action: the MPC expert, PID baselines,
a scripted pursuit, and (later) learned agents. All follow :class:`agents.base.Policy`."""

from __future__ import annotations

import dataclasses
from typing import Any

from agents.base import Policy

#: Each name is one controller (``make_policy``); "mpc" is the one alias (see ``resolve``).
POLICIES: dict[str, str] = {
    "mpc": "the expert: mpc-robust when the scenario has obstacles, else mpc-exact",
    "mpc-exact": "feed-forward + incremental MPC at the exact operating point (no avoidance)",
    "mpc-robust": "mpc-exact with obstacles and rho >= rho_min as soft QP constraints, the "
    "braking shield, a 40-step horizon",
    "mpc-ltv": "mpc-robust linearised along its own plan (LTV-MPC, agents/mpc/ltv.py)",
    "mpc-track": "mpc-ltv with LiDAR tracks (agents/tracking.py) predicted over the horizon in "
    "its soft constraints",
    "mpc-adaptive": "mpc-ltv with the adaptive formation (agents/formation.py): it switches "
    "sides when the person reverses and stands beside a standing person",
    "mpc-paper": "the paper's MPC: operating point beta_d = 0, K_f = I",
    "mpc-bd": "mpc-exact + the paper's behavioural-dynamics avoidance (eqs. 11-13)",
    "mpc-soft": "mpc-robust without the braking shield",
    "pid": "PID on zeta with feed-forward",
    "pid-noff": "PID on zeta without feed-forward",
    "scripted": "pursuit of the formation slot",
    "orca": "ORCA (navground) towards the moving formation slot (agents/baselines.py)",
    "social-force": "social force (navground) towards the moving formation slot",
    "dwa": "the dynamic window approach towards the moving formation slot",
    "bc": "the shipped behavioural-cloning network",
    "dagger": "the shipped DAgger network",
}
POLICY_NAMES = tuple(POLICIES)
#: The names that build an MpcPolicy (a solver time cap applies to them).
_MPC = ("mpc-exact", "mpc-robust", "mpc-ltv", "mpc-track", "mpc-adaptive", "mpc-paper", "mpc-bd", "mpc-soft")
#: The names with soft safety constraints in the QP.
_ROBUST = ("mpc-robust", "mpc-ltv", "mpc-track", "mpc-adaptive", "mpc-soft")


def resolve(name: str, env: Any) -> str:
    """The controller a name builds for ``env``: the alias ``"mpc"`` becomes ``"mpc-robust"``
    when the scenario has obstacles, else ``"mpc-exact"``; every other name is itself."""
    if name != "mpc":
        return name
    if isinstance(env, str):
        from accompany_gym.policy import PolicyTarget

        env = PolicyTarget.for_id(env)
    return "mpc-robust" if _has_obstacles(env.unwrapped.cfg) else "mpc-exact"


def make_policy(name: str, env: Any, **kwargs: Any) -> Policy:
    """Builds a policy for ``env`` (its robot limits, formation and control period).

    ``env`` is an env (``gym.make(...)``), a registered env id (``"SideBySide-v0"``: the
    config ``gym.make`` would use, no simulator built) or an
    :class:`accompany_gym.policy.PolicyTarget`.

    ``name`` is one of :data:`POLICIES` (each one controller; the alias ``"mpc"`` resolves per
    scenario, :func:`resolve`; the built policy's ``policy_name`` says which) or a bundle path
    (.npz). ``solver_time_limit_s`` caps each QP solve of an MPC in wall time (on a robot).
    """
    from agents.mpc import MpcConfig, MpcPolicy

    if isinstance(env, str):
        from accompany_gym.policy import PolicyTarget

        env = PolicyTarget.for_id(env)
    if not hasattr(env, "unwrapped") or not hasattr(env.unwrapped, "cfg"):
        raise TypeError(
            f"make_policy needs a SideBySide env, a registered env id or a PolicyTarget, got {env!r}"
        )
    resolved = resolve(name, env)

    # On a robot: cap every QP solve in wall time (its fallback then takes over); in
    # simulation it stays off, since a time cap makes episodes depend on the machine's speed.
    time_limit = float(kwargs.pop("solver_time_limit_s", 0.0))
    if time_limit > 0 and resolved in _MPC:
        base = kwargs.get("config") or _mpc_config(resolved, MpcConfig)
        kwargs = {**kwargs, "config": dataclasses.replace(base, time_limit_s=time_limit)}

    policy: Any
    if resolved in ("mpc-exact", "mpc-bd"):
        if resolved == "mpc-bd":
            from agents.avoidance import BehaviouralAvoidance

            kwargs.setdefault("avoidance", BehaviouralAvoidance.for_env(env))
        policy = MpcPolicy.for_env(env, **kwargs)
    elif resolved in _ROBUST:
        from agents.mpc.safety import SafetyConfig
        from agents.mpc.shield import ShieldConfig

        # With solver="osqp", changing constraint rows slow OSQP down: the robust variant runs
        # it at a looser tolerance and a higher iteration cap (docs/experiments.md). DAQP, the
        # default, ignores eps and solves these exactly.
        kwargs.setdefault("config", _mpc_config(resolved, MpcConfig))
        kwargs.setdefault("safety", SafetyConfig(predict_motion=resolved == "mpc-track"))
        if resolved != "mpc-soft":
            kwargs.setdefault("shield", ShieldConfig())
        if resolved == "mpc-adaptive" and "supervisor" not in kwargs:
            from agents.formation import FormationConfig, FormationSupervisor

            f = env.unwrapped.cfg
            kwargs["supervisor"] = FormationSupervisor(
                FormationConfig(), f.formation.rho_d_m, f.formation.alpha_d_rad, f.ctrl_dt_s,
                f.robot.radius_m,
            )
        policy = MpcPolicy.for_env(env, **kwargs)
    elif resolved == "mpc-paper":
        kwargs.setdefault("config", _mpc_config(resolved, MpcConfig))
        policy = MpcPolicy.for_env(env, **kwargs)
    elif resolved in ("pid", "pid-noff"):
        from agents.pid import PidPolicy

        policy = PidPolicy.for_env(env, feedforward=resolved == "pid", **kwargs)
    elif resolved in ("orca", "social-force"):
        from agents.baselines import NavgroundBaseline

        behavior = "ORCA" if resolved == "orca" else "SocialForce"
        policy = NavgroundBaseline.for_env(env, behavior=behavior, **kwargs)
    elif resolved == "dwa":
        from agents.baselines import DwaPolicy

        policy = DwaPolicy.for_env(env, **kwargs)
    elif resolved == "scripted":
        from agents.scripted import SlotPursuitPolicy

        policy = SlotPursuitPolicy.for_env(env, **kwargs)
    elif resolved in ("bc", "dagger") or resolved.endswith(".npz"):
        from pathlib import Path

        from agents.learned import PRETRAINED, LearnedPolicy, PolicyBundle

        path = PRETRAINED / f"{resolved}.npz" if resolved in ("bc", "dagger") else Path(resolved)
        if not path.exists():
            hint = (
                "train one with python -m train.dagger"
                if resolved in ("bc", "dagger")
                else "check the path"
            )
            raise FileNotFoundError(f"no policy bundle at {str(path)!r}; {hint}")
        policy = LearnedPolicy(PolicyBundle.load(path), env, make_base=make_policy)
    else:
        raise ValueError(
            f"unknown policy {name!r}; choose one of {', '.join(POLICY_NAMES)} or give a bundle "
            "path (.npz)"
        )
    policy.policy_name = resolved
    return policy


def _mpc_config(name: str, mpc_config: Any) -> Any:
    """The MpcConfig a ``make_policy`` name uses (before any ``config=`` override)."""
    if name == "mpc-paper":
        return mpc_config(operating_point="paper")
    if name in _ROBUST:
        return mpc_config(
            horizon_pred=40, horizon_ctrl=10, eps_abs=1e-5, eps_rel=1e-5, max_iter=20000,
            linearization="plan"
            if name in ("mpc-ltv", "mpc-track", "mpc-adaptive")
            else "operating-point",
        )
    return mpc_config()


def _has_obstacles(cfg: Any) -> bool:
    o = cfg.scenario.obstacles
    return bool(
        o.circles_world
        or o.segments_world
        or o.boxes_world
        or o.on_path
        or o.random_circles
        or o.random_boxes
        or o.random_moving
    )


__all__ = ["POLICIES", "POLICY_NAMES", "Policy", "make_policy", "resolve"]
