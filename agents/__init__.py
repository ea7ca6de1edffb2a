"""Policies that map the env's observation to an action: the MPC expert and its variants, PID
baselines, the field's accompaniment baselines, a scripted pursuit and learned agents. All
follow :class:`agents.base.Policy`; :func:`make_policy` builds one by name from a registry
(:func:`register_policy` adds your own)."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from agents.base import ControllerSpec, Policy


@dataclass(frozen=True)
class PolicyEntry:
    """One registered name: what it is and how it is built.

    ``build(env, **kwargs)`` returns the policy for ``env``; ``mpc_config`` (MPC names only)
    gives the :class:`agents.mpc.MpcConfig` the name uses, so ``solver_time_limit_s`` can cap
    its solver."""

    description: str
    build: Callable[..., Any]
    mpc_config: Callable[[], Any] | None = None
    #: ``build`` takes ``solver_time_limit_s`` itself (a policy with an MPC inside it).
    takes_time_limit: bool = False


_REGISTRY: dict[str, PolicyEntry] = {}
#: Each name is one controller (``make_policy``); "mpc" is a second name of "mpc-robust".
POLICIES: dict[str, str] = {}


def register_policy(
    name: str,
    build: Callable[..., Any],
    description: str,
    mpc_config: Callable[[], Any] | None = None,
    takes_time_limit: bool = False,
) -> None:
    """Adds ``name`` to :func:`make_policy` (and to :data:`POLICIES`): ``build(env,
    **kwargs)`` must return a :class:`~agents.base.Policy` for the env. A name already taken
    raises ``ValueError`` (each name means one controller). ``takes_time_limit``: ``build``
    gets ``solver_time_limit_s`` (when one is asked) to pass on to the MPC it holds."""
    if name in POLICIES:  # "mpc", the alias, is taken too
        raise ValueError(f"a policy named {name!r} is registered already; pick another name")
    if name.endswith(".npz"):
        raise ValueError(f"{name!r} ends in .npz, which make_policy reads as a bundle path")
    _REGISTRY[name] = PolicyEntry(description, build, mpc_config, takes_time_limit)
    POLICIES[name] = description


def resolve(name: str, env: Any = None) -> str:
    """The controller a name builds: ``"mpc"``, the expert, is ``"mpc-robust"`` in every
    scenario; every other name is itself. (``env`` is accepted for compatibility: until
    0.9 the alias became ``"mpc-exact"`` when the scenario had no obstacles; with the braking
    shield passing safe commands on untouched the two track the paper's walks alike.)"""
    return "mpc-robust" if name == "mpc" else name


def make_policy(name: str, env: Any, **kwargs: Any) -> Policy:
    """Builds a policy for ``env`` (its robot limits, formation and control period).

    ``env`` is an env (``gym.make(...)``), a registered env id (``"SideBySide-v0"``: the
    config ``gym.make`` would use, no simulator built) or an
    :class:`accompany_gym.policy.PolicyTarget`.

    ``name`` is one of :data:`POLICIES` (each one controller; ``"mpc"``, the expert, is
    ``"mpc-robust"``, :func:`resolve`; the built policy's ``policy_name`` says so) or a bundle
    path (.npz). ``solver_time_limit_s`` caps each QP solve of an MPC in wall time (on a robot).
    """
    if isinstance(env, str):
        from accompany_gym.policy import PolicyTarget

        env = PolicyTarget.for_id(env)
    if not hasattr(env, "unwrapped") or not hasattr(env.unwrapped, "cfg"):
        raise TypeError(
            f"make_policy needs a SideBySide env, a registered env id or a PolicyTarget, got {env!r}"
        )
    resolved = resolve(name)
    entry = _REGISTRY.get(resolved)
    if entry is None and not resolved.endswith(".npz"):
        raise ValueError(
            f"unknown policy {name!r}; choose one of {', '.join(POLICY_NAMES)} or give a bundle "
            "path (.npz)"
        )
    # On a robot: cap every QP solve in wall time (its fallback then takes over); in
    # simulation it stays off, since a time cap makes episodes depend on the machine's speed.
    time_limit = float(kwargs.pop("solver_time_limit_s", 0.0))
    if time_limit > 0 and entry is not None and entry.mpc_config is not None:
        base = kwargs.get("config") or entry.mpc_config()
        kwargs = {**kwargs, "config": dataclasses.replace(base, time_limit_s=time_limit)}
    elif time_limit > 0 and entry is not None and entry.takes_time_limit:
        kwargs = {**kwargs, "solver_time_limit_s": time_limit}
    policy = _bundle(resolved, env, **kwargs) if entry is None else entry.build(env, **kwargs)
    policy.policy_name = resolved
    return policy


# ---------------------------------------------------------------------- the built-in names


def _mpc_config(name: str) -> Any:
    """The MpcConfig a ``make_policy`` name uses (before any ``config=`` override)."""
    from agents.mpc import MpcConfig

    if name == "mpc-paper":
        return MpcConfig(operating_point="paper")
    if name in _ROBUST:
        return MpcConfig(
            horizon_pred=40,
            horizon_ctrl=10,
            eps_abs=1e-5,
            eps_rel=1e-5,
            max_iter=20000,
            linearization="plan"
            if name in ("mpc-ltv", "mpc-track", "mpc-adaptive")
            else "operating-point",
        )
    return MpcConfig()


def _safety_config(name: str) -> Any:
    """The SafetyConfig a robust ``make_policy`` name uses (before any ``safety=`` override).

    ``mpc-track`` predicts every LiDAR track over the horizon with a radius growing with the
    velocity's uncertainty. The scene expert predicts only the tracks that cross its heading
    (steeper than 45 degrees), at their velocity, with no growth: among people walking the
    other way or the same way, predicting them (or growing their radius) made the plan hang
    back from walkers who step aside anyway, while a mover crossing the pair's path is what
    braking cannot escape (docs/experiments.md, "Predicting the movers that cross"). Past a
    point of an obstacle its rows keep the plan off a disc round it, not off the line along
    the heading (``round_past``: a plan that has passed a pillar may curve back to the slot;
    docs/experiments.md, "Passing a pillar"). The person's rows have a slack of their own
    (``person_slack``): an obstacle row it cannot meet no longer lets the plan come as much
    nearer the person (docs/experiments.md, "The person's own slack"). From a walker passing
    along its heading (the same way or oncoming) it keeps 0.15 m, not 0.25 m
    (``passer_margin_m``): one overtaking the pair between the robot and the person pushed the
    robot out of its slot by the whole margin (docs/experiments.md, "Passers-by between the
    robot and the person")."""
    from agents.mpc.safety import SafetyConfig

    if name == "mpc-track":
        return SafetyConfig(predict_motion=True)
    if name == "mpc-adaptive":
        return SafetyConfig(
            predict_motion=True,
            uncertainty_sigmas=0.0,
            predict_crossing_deg=45.0,
            round_past=True,
            person_slack=True,
            passer_margin_m=0.15,
        )
    return SafetyConfig()


#: The names with soft safety constraints in the QP.
_ROBUST = ("mpc-robust", "mpc-ltv", "mpc-track", "mpc-adaptive", "mpc-soft")


def _mpc(name: str) -> Callable[..., Any]:
    def build(env: Any, **kwargs: Any) -> Any:
        from agents.mpc import MpcPolicy

        if name == "mpc-bd":
            from agents.avoidance import BehaviouralAvoidance

            kwargs.setdefault("avoidance", BehaviouralAvoidance.for_env(env))
        if name in _ROBUST:
            from agents.mpc.shield import ShieldConfig

            # With solver="osqp", changing constraint rows slow OSQP down: the robust variant
            # runs it at a looser tolerance and a higher iteration cap (docs/experiments.md).
            # DAQP, the default, ignores eps and solves these exactly.
            kwargs.setdefault("safety", _safety_config(name))
            if name != "mpc-soft":
                # (ShieldConfig(dodge=True), stepping out of the way of what would hit the
                # robot standing, is not on for the scene expert: it cost successes and added
                # contacts of the robot's own in narrow places; docs/experiments.md, "The
                # shield's dodge".)
                kwargs.setdefault("shield", ShieldConfig())
        if name == "mpc-adaptive" and "supervisor" not in kwargs:
            from agents.formation import FormationConfig, FormationSupervisor

            spec = ControllerSpec.from_env(env)
            kwargs["supervisor"] = FormationSupervisor(
                FormationConfig(),
                spec.rho_d_m,
                spec.alpha_d_rad,
                spec.ctrl_dt_s,
                spec.robot_radius_m,
                spec.max_speed_mps,
            )
        if name in _ROBUST or name == "mpc-paper":
            kwargs.setdefault("config", _mpc_config(name))
        return MpcPolicy.for_env(env, **kwargs)

    return build


def _pid(feedforward: bool) -> Callable[..., Any]:
    def build(env: Any, **kwargs: Any) -> Any:
        from agents.pid import PidPolicy

        return PidPolicy.for_env(env, feedforward=feedforward, **kwargs)

    return build


def _navground(behavior: str) -> Callable[..., Any]:
    def build(env: Any, **kwargs: Any) -> Any:
        from agents.baselines import NavgroundBaseline

        return NavgroundBaseline.for_env(env, behavior=behavior, **kwargs)

    return build


def _dwa(env: Any, **kwargs: Any) -> Any:
    from agents.baselines import DwaPolicy

    return DwaPolicy.for_env(env, **kwargs)


def _scripted(env: Any, **kwargs: Any) -> Any:
    from agents.scripted import SlotPursuitPolicy

    return SlotPursuitPolicy.for_env(env, **kwargs)


def _shipped(name: str) -> Callable[..., Any]:
    def build(env: Any, **kwargs: Any) -> Any:
        # The shipped networks imitate a shielded expert and run behind its braking shield
        # (shield=None: the bare network).
        if "shield" not in kwargs:
            from agents.mpc.shield import ShieldConfig

            kwargs["shield"] = ShieldConfig()
        return _bundle(name, env, **kwargs)

    return build


def _takeover(env: Any, **kwargs: Any) -> Any:
    """The shipped DAgger with its expert taking over where the person is being lost
    (agents/learned/takeover.py). ``takeover=`` a TakeoverConfig, ``expert=`` the expert's
    name (default ``"mpc-adaptive"``, the one the shipped networks imitate), ``shield=`` as for
    ``"dagger"``."""
    from agents.learned.takeover import TakeoverPolicy

    config = kwargs.pop("takeover", None)
    expert = kwargs.pop("expert", "mpc-adaptive")
    time_limit = kwargs.pop("solver_time_limit_s", 0.0)  # the expert's QP, on a robot
    learner = _shipped("dagger")(env, **kwargs)
    return TakeoverPolicy(
        learner, make_policy(expert, env, solver_time_limit_s=time_limit), config
    )


def _bundle(name: str, env: Any, **kwargs: Any) -> Any:
    """A learned policy from a bundle: a shipped one by name, or a path; ``kwargs`` go to
    :class:`agents.learned.LearnedPolicy` (``shield=``)."""
    from pathlib import Path

    from agents.learned import PRETRAINED, LearnedPolicy, PolicyBundle

    shipped = name in ("bc", "dagger")
    path = PRETRAINED / f"{name}.npz" if shipped else Path(name)
    if not path.exists():
        hint = "train one with python -m train.dagger" if shipped else "check the path"
        raise FileNotFoundError(f"no policy bundle at {str(path)!r}; {hint}")
    return LearnedPolicy(PolicyBundle.load(path), env, make_base=make_policy, **kwargs)


POLICIES["mpc"] = "the expert: mpc-robust, in every scenario"
for _name, _description in (
    ("mpc-exact", "feed-forward + incremental MPC at the exact operating point (no avoidance)"),
    (
        "mpc-robust",
        "mpc-exact with obstacles and rho >= rho_min as soft QP constraints, the "
        "braking shield, a 40-step horizon",
    ),
    ("mpc-ltv", "mpc-robust linearised along its own plan (LTV-MPC, agents/mpc/ltv.py)"),
    (
        "mpc-track",
        "mpc-ltv with LiDAR tracks (agents/tracking.py) predicted over the horizon in "
        "its soft constraints",
    ),
    (
        "mpc-adaptive",
        "mpc-ltv with the adaptive formation (agents/formation.py): it switches "
        "sides when the person reverses, walks in single file where the pair does not fit and "
        "stands beside a standing person; LiDAR tracks crossing its heading predicted",
    ),
    ("mpc-paper", "the paper's MPC: operating point beta_d = 0, K_f = I"),
    ("mpc-bd", "mpc-exact + the paper's behavioural-dynamics avoidance (eqs. 11-13)"),
    ("mpc-soft", "mpc-robust without the braking shield"),
):
    register_policy(
        _name, _mpc(_name), _description, mpc_config=functools.partial(_mpc_config, _name)
    )
register_policy("pid", _pid(True), "PID on zeta with feed-forward")
register_policy("pid-noff", _pid(False), "PID on zeta without feed-forward")
register_policy("scripted", _scripted, "pursuit of the formation slot")
register_policy(
    "orca",
    _navground("ORCA"),
    "ORCA (navground) towards the moving formation slot (agents/baselines.py)",
)
register_policy(
    "social-force",
    _navground("SocialForce"),
    "social force (navground) towards the moving formation slot",
)
register_policy("dwa", _dwa, "the dynamic window approach towards the moving formation slot")
register_policy(
    "bc", _shipped("bc"), "the shipped behavioural-cloning network of mpc-adaptive, shielded"
)
register_policy(
    "dagger", _shipped("dagger"), "the shipped DAgger network of mpc-adaptive, behind the shield"
)
register_policy(
    "dagger-takeover",
    _takeover,
    "the shipped DAgger with mpc-adaptive beside it, driving from 2 m to 1.3 m of separation",
    takes_time_limit=True,
)
POLICY_NAMES = tuple(POLICIES)

__all__ = [
    "POLICIES",
    "POLICY_NAMES",
    "Policy",
    "PolicyEntry",
    "make_policy",
    "register_policy",
    "resolve",
]
