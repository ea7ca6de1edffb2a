"""Behavioural cloning and DAgger on torch (written here; no dependency on ``imitation``).

* :func:`train_bc` regresses the expert's action on the features with an MLP (MSE, Adam),
  validating on held-out *episodes*; it returns a :class:`PolicyBundle` (numpy inference).
* :func:`dagger` starts from expert data (round 0 = BC), then in each round lets the learner
  drive (the expert with probability ``beta_r = beta0 * decay^r`` per episode), labels every
  visited state with the expert, aggregates and retrains.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.learned.bundle import PolicyBundle
from agents.learned.collect import DEFAULT_EXPERT, collect
from agents.learned.data import Demonstrations
from agents.learned.features import FeatureSpec
from agents.learned.takeover import TakeoverConfig


@dataclass(frozen=True)
class BcConfig:
    hidden: tuple[int, ...] = (128, 128)
    epochs: int = 40
    batch_size: int = 512
    lr: float = 1e-3
    weight_decay: float = 0.0
    val_fraction: float = 0.1
    seed: int = 0
    threads: int = 1
    #: "delta": predict the change of the command from the previous action (default);
    #: "absolute": predict the action itself.
    output: str = "delta"
    #: With "delta": the largest change a step, action = prev_action + delta_scale * tanh(net).
    delta_scale: float = 0.25

    def __post_init__(self) -> None:
        if self.output not in ("delta", "absolute"):
            raise ValueError(f"BcConfig.output must be 'delta' or 'absolute', got {self.output!r}")
        problem = delta_scale_problem(self.delta_scale)
        if problem:
            raise ValueError(f"BcConfig.delta_scale {problem}")


def delta_scale_problem(value: float) -> str | None:
    """What is wrong with ``value`` as a step bound (None: nothing): it must lie in (0, 2],
    the actions being normalised to [-1, 1]."""
    if 0.0 < value <= 2.0:
        return None
    return f"must be in (0, 2] (the action is normalised to [-1, 1]), got {value}"


@dataclass
class TrainLog:
    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    seconds: float = 0.0


def _torch(threads: int) -> Any:
    import torch

    torch.set_num_threads(threads)  # more threads than cores is much slower (docs/performance.md)
    return torch


def train_bc(
    data: Demonstrations,
    spec: FeatureSpec,
    env_id: str,
    env_config: dict[str, Any],
    obs_layout: dict[str, Any],
    cfg: BcConfig = BcConfig(),
    writer: Any = None,
    algo: str = "bc",
    global_step: int = 0,
) -> tuple[PolicyBundle, TrainLog]:
    torch = _torch(cfg.threads)
    t0 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    train, val = data.split(cfg.val_fraction, rng)
    mean = train.features.mean(axis=0)
    std = train.features.std(axis=0) + 1e-3
    xt = torch.as_tensor((train.features - mean) / std, dtype=torch.float32)
    yt = torch.as_tensor(train.actions, dtype=torch.float32)
    xv = torch.as_tensor((val.features - mean) / std, dtype=torch.float32)
    yv = torch.as_tensor(val.actions, dtype=torch.float32)
    layers: list[Any] = []
    size = spec.size
    for h in cfg.hidden:
        layers += [torch.nn.Linear(size, h), torch.nn.Tanh()]
        size = h
    layers += [torch.nn.Linear(size, 2), torch.nn.Tanh()]
    net = torch.nn.Sequential(*layers)
    from agents.learned.bundle import PREV_ACTION

    pt = torch.as_tensor(train.features[:, PREV_ACTION], dtype=torch.float32)
    pv = torch.as_tensor(val.features[:, PREV_ACTION], dtype=torch.float32)

    def predict(x: Any, prev: Any) -> Any:
        out = net(x)
        if cfg.output == "delta":
            return torch.clamp(prev + cfg.delta_scale * out, -1.0, 1.0)
        return out

    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    log = TrainLog()
    n = len(xt)
    gen = torch.Generator().manual_seed(cfg.seed)
    for epoch in range(cfg.epochs):
        perm = torch.randperm(n, generator=gen)
        total = 0.0
        for k in range(0, n, cfg.batch_size):
            idx = perm[k : k + cfg.batch_size]
            loss = torch.mean((predict(xt[idx], pt[idx]) - yt[idx]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        log.train_loss.append(total / n)
        with torch.no_grad():
            log.val_loss.append(
                float(torch.mean((predict(xv, pv) - yv) ** 2)) if len(xv) else float("nan")
            )
        if writer is not None:
            writer.add_scalar("losses/train_mse", log.train_loss[-1], global_step + epoch)
            writer.add_scalar(
                "losses/val_action_mse_vs_expert", log.val_loss[-1], global_step + epoch
            )
    log.seconds = time.perf_counter() - t0
    linear = [m for m in net if isinstance(m, torch.nn.Linear)]
    bundle = PolicyBundle(
        weights=[m.weight.detach().numpy().T.copy() for m in linear],
        biases=[m.bias.detach().numpy().copy() for m in linear],
        feat_mean=mean.astype(np.float32),
        feat_std=std.astype(np.float32),
        feature_spec=spec,
        obs_layout=obs_layout,
        env_id=env_id,
        env_config=env_config,
        algo=algo,
        output=cfg.output,
        delta_scale=cfg.delta_scale,
        summary={
            "rows": len(data),
            "train_mse": log.train_loss[-1],
            "val_mse": log.val_loss[-1],
            "epochs": cfg.epochs,
            "hidden": list(cfg.hidden),
            "train_seconds": round(log.seconds, 2),
        },
    )
    return bundle, log


@dataclass(frozen=True)
class DaggerConfig:
    rounds: int = 4
    steps_per_round: int = 1500
    n_envs: int = 2
    beta0: float = 0.5
    beta_decay: float = 0.5
    vectorization: str = "pool"
    #: where the pool's parts run: "local" (this machine) or "ray" (address: a cluster).
    backend: str = "local"
    address: str | None = None
    #: the learner's (and the expert's noisy) executed actions through the braking shield the
    #: shipped networks run behind: the rounds visit the states the shielded learner visits.
    shield_executed: bool = False
    #: The expert takes over the learner's episodes while the person is being lost and hands
    #: back once the robot is near again (:mod:`agents.learned.takeover`; None: never): the
    #: rounds then hold the expert's own catch-ups from the learner's states.
    takeover: TakeoverConfig | None = None


def dagger(
    env_ids: list[str],
    initial: Demonstrations,
    spec: FeatureSpec,
    env_config: dict[str, Any],
    obs_layout: dict[str, Any],
    bc_cfg: BcConfig = BcConfig(),
    cfg: DaggerConfig = DaggerConfig(),
    seed: int = 0,
    writer: Any = None,
    progress: bool = True,
    expert: str | None = None,
) -> tuple[PolicyBundle, Demonstrations, list[dict[str, Any]]]:
    """BC on ``initial``, then ``cfg.rounds`` rounds: the learner drives (mixed with the expert
    with probability beta per episode, and with ``cfg.takeover`` the expert driving where the
    person is being lost), ``expert`` (default: DEFAULT_EXPERT) labels, data aggregate."""
    data = initial
    bundle, log = train_bc(
        data, spec, env_ids[0], env_config, obs_layout, bc_cfg, writer, "dagger", 0
    )
    history = [{"round": 0, "rows": len(data), "val_mse": log.val_loss[-1], "beta": 1.0}]
    for r in range(1, cfg.rounds + 1):
        beta = cfg.beta0 * cfg.beta_decay ** (r - 1)
        new = collect(
            env_ids,
            cfg.n_envs,
            cfg.steps_per_round,
            seed + 1000 * r,
            expert=expert or DEFAULT_EXPERT,
            learner=bundle.forward,
            beta=beta,
            vectorization=cfg.vectorization,
            progress=progress,
            backend=cfg.backend,
            address=cfg.address,
            shield_executed=cfg.shield_executed,
            takeover=cfg.takeover,
        )
        # How far the learner's actions are from the expert's on the states it visits itself.
        on_policy_mse = float(np.mean((bundle.forward(new.features) - new.actions) ** 2))
        data = data.concat(new)
        bundle, log = train_bc(
            data,
            spec,
            env_ids[0],
            env_config,
            obs_layout,
            bc_cfg,
            writer,
            "dagger",
            r * bc_cfg.epochs,
        )
        history.append(
            {
                "round": r,
                "rows": len(data),
                "val_mse": log.val_loss[-1],
                "beta": beta,
                "on_policy_mse_before_retraining": on_policy_mse,
                **(
                    {"takeover_steps": int(new.meta.get("takeover_steps", 0))}
                    if cfg.takeover is not None
                    else {}
                ),
            }
        )
        if writer is not None:
            writer.add_scalar("dagger/on_policy_action_mse", on_policy_mse, r)
            writer.add_scalar("dagger/rows", len(data), r)
    bundle.summary["dagger_rounds"] = history
    return bundle, data, history
