"""Policies that map the env's observation to an action: the MPC expert, PID baselines,
a scripted pursuit, and (later) learned agents. All follow :class:`agents.base.Policy`."""

from __future__ import annotations

import dataclasses
from typing import Any

from agents.base import Policy

POLICY_NAMES = (
    "mpc",
    "mpc-paper",
    "mpc-bd",
    "mpc-soft",
    "pid",
    "pid-noff",
    "scripted",
    "bc",
    "dagger",
)


def make_policy(name: str, env: Any, **kwargs: Any) -> Policy:
    """Builds a policy for ``env`` (its robot limits, formation and control period).

    ``env`` is an env (``gym.make(...)``), a registered env id (``"SideBySide-v0"``: the
    config ``gym.make`` would use, no simulator built) or an
    :class:`accompany_gym.policy.PolicyTarget`.

    Names: ``"mpc"`` (exact feed-forward; when the scenario has obstacles, the robust variant:
    obstacles and rho >= rho_min as soft constraints in the QP plus the braking shield),
    ``"mpc-paper"`` (the paper's operating point: beta_d = 0, K_f = I), ``"mpc-bd"`` (exact
    MPC + the paper's eqs. 11-13 avoidance), ``"mpc-soft"`` (the soft constraints alone,
    without the shield), ``"pid"`` (with feed-forward), ``"pid-noff"`` (without),
    ``"scripted"`` (slot pursuit); ``"bc"``, ``"dagger"`` (the shipped networks) or a bundle
    path.
    """
    from agents.mpc import MpcConfig, MpcPolicy

    if isinstance(env, str):
        from accompany_gym.policy import PolicyTarget

        env = PolicyTarget.for_id(env)
    if not hasattr(env, "unwrapped") or not hasattr(env.unwrapped, "cfg"):
        raise TypeError(
            f"make_policy needs a SideBySide env, a registered env id or a PolicyTarget, got {env!r}"
        )

    # On a robot: cap every QP solve in wall time (its fallback then takes over); in
    # simulation it stays off, since a time cap makes episodes depend on the machine's speed.
    robust = name == "mpc-soft" or (name == "mpc" and _has_obstacles(env.unwrapped.cfg))
    time_limit = float(kwargs.pop("solver_time_limit_s", 0.0))
    if time_limit > 0 and name.startswith("mpc"):
        base = kwargs.get("config") or _mpc_config(name, robust, MpcConfig)
        kwargs = {**kwargs, "config": dataclasses.replace(base, time_limit_s=time_limit)}

    if name == "mpc-bd" or (name == "mpc" and not robust):
        if name == "mpc-bd":
            from agents.avoidance import BehaviouralAvoidance

            kwargs.setdefault("avoidance", BehaviouralAvoidance.for_env(env))
        return MpcPolicy.for_env(env, **kwargs)
    if name in ("mpc", "mpc-soft"):
        from agents.mpc.safety import SafetyConfig
        from agents.mpc.shield import ShieldConfig

        # With solver="osqp", changing constraint rows slow OSQP down: the robust variant runs
        # it at a looser tolerance and a higher iteration cap (docs/experiments.md). DAQP, the
        # default, ignores eps and solves these exactly.
        kwargs.setdefault("config", _mpc_config(name, robust, MpcConfig))
        kwargs.setdefault("safety", SafetyConfig())
        if name == "mpc":
            kwargs.setdefault("shield", ShieldConfig())
        return MpcPolicy.for_env(env, **kwargs)
    if name == "mpc-paper":
        kwargs.setdefault("config", _mpc_config(name, robust, MpcConfig))
        return MpcPolicy.for_env(env, **kwargs)
    if name in ("pid", "pid-noff"):
        from agents.pid import PidPolicy

        return PidPolicy.for_env(env, feedforward=name == "pid", **kwargs)
    if name == "scripted":
        from agents.scripted import SlotPursuitPolicy

        return SlotPursuitPolicy.for_env(env, **kwargs)
    if name in ("bc", "dagger") or name.endswith(".npz"):
        from pathlib import Path

        from agents.learned import PRETRAINED, LearnedPolicy, PolicyBundle

        path = PRETRAINED / f"{name}.npz" if name in ("bc", "dagger") else Path(name)
        if not path.exists():
            hint = (
                "train one with python -m train.dagger"
                if name in ("bc", "dagger")
                else "check the path"
            )
            raise FileNotFoundError(f"no policy bundle at {str(path)!r}; {hint}")
        return LearnedPolicy(PolicyBundle.load(path), env, make_base=make_policy)
    raise ValueError(
        f"unknown policy {name!r}; choose one of {', '.join(POLICY_NAMES)} or give a bundle path (.npz)"
    )


def _mpc_config(name: str, robust: bool, mpc_config: Any) -> Any:
    """The MpcConfig a ``make_policy`` name uses (before any ``config=`` override)."""
    if name == "mpc-paper":
        return mpc_config(operating_point="paper")
    if robust:
        return mpc_config(
            horizon_pred=40, horizon_ctrl=10, eps_abs=1e-5, eps_rel=1e-5, max_iter=20000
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


__all__ = ["POLICY_NAMES", "Policy", "make_policy"]
