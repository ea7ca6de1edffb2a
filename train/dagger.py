"""Behavioural cloning and DAgger from the MPC expert.

Run:  python -m train.dagger --install                                  (BC + 6 DAgger rounds, ~40 min on 2 cores)
      python -m train.dagger --rounds 0 --expert-steps 30000 --install  (BC only, ~13 min)
      python -m train.dagger --install            (also copy the bundle to agents/learned/pretrained/)
      python -m train.dagger --backend ray --n-envs 32 [--address HEAD:6379]
                                    (collection as 32 tasks on Ray; the same rows as locally)

Writes ``runs/<env>__<algo>__<seed>__<time>/`` with ``args.json``, ``demos.npz`` (the aggregated
data), ``policy.npz`` (the bundle), ``metrics.json`` and tensorboard events (``losses/``,
``dagger/``, ``eval/``).
"""

from __future__ import annotations

import argparse
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import gymnasium as gym

import accompany_gym  # noqa: F401
from accompany_gym.backends import add_arguments
from accompany_gym.observation import ObservationLayout
from agents.learned import PRETRAINED
from agents.learned.bc import BcConfig, DaggerConfig, dagger, delta_scale_problem, train_bc
from agents.learned.collect import collect
from agents.learned.features import FeatureSpec
from agents.learned.takeover import TakeoverConfig
from train.common import evaluate, run_dir, save_json, writer


@dataclass
class Args:
    """Arguments of the BC/DAgger run.

    Attributes:
        env_ids: training envs (sub-env i uses env_ids[i % len]); the first names the bundle.
        expert: the labelling policy.
        expert_steps: vector steps of expert-driven collection (rows = steps x n_envs).
        n_envs: parallel sub-environments (async workers).
        rounds: DAgger rounds after BC (0: BC only).
        steps_per_round: vector steps collected per DAgger round.
        epochs, hidden, lr, batch_size: the network and its training.
        delta_scale: the largest change of the normalised command the network can make in a
            step (``action = prev_action + delta_scale * tanh(net)``).
        eval_env, eval_seeds: held-out evaluation (seeds distinct from the training seeds).
        action_noise: std of the noise on the executed expert action during expert collection
            (DART; labels stay clean).
        seed: master seed.
        install: copy the final bundle to agents/learned/pretrained/<algo>.npz (the bundle it
            replaces is kept in the run folder as ``replaced_<algo>.npz``).
        out: root folder of the run directories (default runs/).
        progress: progress bars.
        backend, address: where the collection parts run ("local" or "ray"; see
            accompany_gym.backends); the rows are the same either way.
        shield_executed: in the DAgger rounds, the executed actions (the learner's, the
            expert's noisy ones) go through the braking shield the shipped networks run
            behind, so the rounds visit the states the deployed learner visits.
        takeover_rho_m: in the DAgger rounds the expert takes the learner's robot over from
            where the person's estimated distance exceeds this [m] until it is back within
            ``TakeoverConfig.handback_rho_m`` (None: never; agents/learned/takeover.py).
    """

    # The scenes the scene expert walks (crowds, narrow places, turns, traffic) and the
    # paper's 8 with and without obstacles, one worker each; the first names the bundle.
    env_ids: list[str] = field(
        default_factory=lambda: [
            "SideBySide-v0",
            "SideBySideCrowd-v0",
            "SideBySideDoorway-v0",
            "SideBySideCorridor-v0",
            "SideBySideCorner-v0",
            "SideBySideRoomEntrance-v0",
            "SideBySideTurns-v0",
            "SideBySideFrontal-v0",
            "SideBySideFigure8Obstacles-v0",
            "SideBySideFigure8-v0",
        ]
    )
    #: The scene expert; its learner's features carry its formation and 4 LiDAR tracks.
    expert: str = "mpc-adaptive"
    expert_steps: int = 6000
    n_envs: int = 10
    rounds: int = 6
    #: 6,000 x 10 envs + 6 rounds x 4,000 x 10 = 300,000 rows: the BC command's budget.
    steps_per_round: int = 4000
    epochs: int = 40
    hidden: tuple[int, ...] = (256, 256)
    lr: float = 1e-3
    batch_size: int = 512
    delta_scale: float = 0.25
    eval_env: str = "SideBySideDoorway-v0"
    eval_seeds: tuple[int, ...] = (100, 101, 102)
    action_noise: float = 0.05
    seed: int = 0
    install: bool = False
    out: str | None = None
    progress: bool = True
    backend: str = "local"
    address: str | None = None
    #: On in the recipe: the shipped DAgger was trained so (docs/results.md
    #: ``scene-dagger-shielded-100``: within its bar in every scene).
    shield_executed: bool = True
    takeover_rho_m: float | None = None


def main(args: Args) -> dict:
    algo = "dagger" if args.rounds > 0 else "bc"
    path = run_dir(args.env_ids[0], algo, args.seed, Path(args.out) if args.out else None)
    save_json(path / "args.json", asdict(args))
    tb = writer(path)
    env = gym.make(args.env_ids[0])
    # What the expert's decisions depend on is in the features (its formation, tracks).
    from agents import make_policy

    spec = FeatureSpec.for_expert(env, make_policy(args.expert, env))
    env_config = env.unwrapped.cfg.to_dict()
    layout = ObservationLayout.from_config(env.unwrapped.cfg).to_dict()
    t0 = time.perf_counter()
    demos = collect(
        args.env_ids,
        args.n_envs,
        args.expert_steps,
        args.seed,
        expert=args.expert,
        progress=args.progress,
        action_noise=args.action_noise,
        vectorization="pool",
        backend=args.backend,
        address=args.address,
    )
    t_collect = time.perf_counter() - t0
    bc_cfg = BcConfig(
        hidden=tuple(args.hidden),
        epochs=args.epochs,
        lr=args.lr,
        batch_size=args.batch_size,
        seed=args.seed,
        delta_scale=args.delta_scale,
    )
    if args.rounds > 0:
        cfg = DaggerConfig(
            rounds=args.rounds,
            steps_per_round=args.steps_per_round,
            n_envs=args.n_envs,
            backend=args.backend,
            address=args.address,
            shield_executed=args.shield_executed,
            takeover=None
            if args.takeover_rho_m is None
            else TakeoverConfig(takeover_rho_m=args.takeover_rho_m),
        )
        bundle, demos, history = dagger(
            args.env_ids,
            demos,
            spec,
            env_config,
            layout,
            bc_cfg,
            cfg,
            args.seed,
            tb,
            args.progress,
            expert=args.expert,
        )
    else:
        bundle, _log = train_bc(demos, spec, args.env_ids[0], env_config, layout, bc_cfg, tb)
        history = []
    bundle.summary.update(
        {
            "collect_seconds": round(t_collect, 1),
            "total_seconds": round(time.perf_counter() - t0, 1),
        }
    )
    policy_path = bundle.save(path / "policy.npz")
    demos.save(path / "demos.npz")
    metrics = {
        "learner": evaluate(str(policy_path), args.eval_env, list(args.eval_seeds), tb, 0, "eval"),
        "expert": evaluate(args.expert, args.eval_env, list(args.eval_seeds)),
        "history": history,
        "rows": len(demos),
        "seconds": round(time.perf_counter() - t0, 1),
    }
    save_json(path / "metrics.json", metrics)
    if tb is not None:
        tb.close()
    if args.install:
        PRETRAINED.mkdir(parents=True, exist_ok=True)
        shipped = PRETRAINED / f"{algo}.npz"
        if shipped.exists():  # keep what is replaced, in this run's folder
            backup = path / f"replaced_{algo}.npz"
            shutil.copy(shipped, backup)
            metrics["replaced"] = str(backup)
            print(f"installing over {shipped}; the previous bundle is kept at {backup}")
        shutil.copy(policy_path, shipped)
    lm, em = metrics["learner"], metrics["expert"]
    print(
        f"{algo}: {len(demos)} rows, {metrics['seconds']} s; on {args.eval_env} seeds {list(args.eval_seeds)}: "
        f"rho RMSE {lm['rmse_rho_m']:.4f} (expert {em['rmse_rho_m']:.4f}), alpha {lm['rmse_alpha_rad']:.4f} "
        f"(expert {em['rmse_alpha_rad']:.4f}), collisions {lm['collisions']:.0f}; run folder {path}"
    )
    return {"path": str(path), **metrics}


def parse(argv: list[str] | None = None) -> Args:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    d = Args()
    h = " (default %(default)s)"
    p.add_argument(
        "--env-ids",
        nargs="+",
        default=d.env_ids,
        help="training envs, sub-env i uses env i %% len; the first names the bundle" + h,
    )
    p.add_argument(
        "--expert", default=d.expert, help="the labelling policy (agents.make_policy name)" + h
    )
    p.add_argument(
        "--expert-steps",
        type=int,
        default=d.expert_steps,
        help="vector steps of expert-driven collection; rows = steps x n-envs" + h,
    )
    p.add_argument("--n-envs", type=int, default=d.n_envs, help="parallel sub-environments" + h)
    p.add_argument(
        "--rounds", type=int, default=d.rounds, help="DAgger rounds after BC; 0 = BC only" + h
    )
    p.add_argument(
        "--steps-per-round",
        type=int,
        default=d.steps_per_round,
        help="vector steps collected per DAgger round" + h,
    )
    p.add_argument("--epochs", type=int, default=d.epochs, help="training epochs per fit" + h)
    p.add_argument(
        "--hidden",
        type=int,
        nargs="+",
        default=list(d.hidden),
        help="hidden layer widths of the network" + h,
    )
    p.add_argument("--lr", type=float, default=d.lr, help="Adam learning rate" + h)
    p.add_argument("--batch-size", type=int, default=d.batch_size, help="minibatch rows" + h)
    p.add_argument(
        "--delta-scale",
        type=float,
        default=d.delta_scale,
        help="largest change of the normalised command a step, in (0, 2]" + h,
    )
    p.add_argument("--eval-env", default=d.eval_env, help="held-out evaluation env" + h)
    p.add_argument(
        "--eval-seeds",
        type=int,
        nargs="+",
        default=list(d.eval_seeds),
        help="held-out evaluation seeds, distinct from the training seeds" + h,
    )
    p.add_argument(
        "--action-noise",
        type=float,
        default=d.action_noise,
        help="std of the noise on the executed expert action (DART; labels stay clean)" + h,
    )
    p.add_argument("--seed", type=int, default=d.seed, help="master seed" + h)
    p.add_argument(
        "--install",
        action="store_true",
        help="copy the bundle to agents/learned/pretrained/<algo>.npz (the replaced one is kept in the run folder)",
    )
    p.add_argument("--out", default=None, help="root folder of the run directories (default runs/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument(
        "--shield-executed",
        action=argparse.BooleanOptionalAction,
        default=d.shield_executed,
        help="DAgger rounds: the learner drives behind the braking shield it is deployed with"
        " (default on; --no-shield-executed: the bare network drives)",
    )
    p.add_argument(
        "--takeover-rho-m",
        type=float,
        default=d.takeover_rho_m,
        help="DAgger rounds: the expert drives the learner's robot from where the person is "
        "estimated farther than this [m] until they are back within "
        f"{TakeoverConfig().handback_rho_m} m (default: never)",
    )
    add_arguments(p)
    a = p.parse_args(argv)
    problem = delta_scale_problem(a.delta_scale)
    if problem:
        p.error(f"--delta-scale {problem}")
    if a.takeover_rho_m is not None:
        try:
            TakeoverConfig(takeover_rho_m=a.takeover_rho_m)
        except ValueError as e:
            p.error(f"--takeover-rho-m: {e}")
    return Args(
        env_ids=a.env_ids,
        expert=a.expert,
        expert_steps=a.expert_steps,
        n_envs=a.n_envs,
        rounds=a.rounds,
        steps_per_round=a.steps_per_round,
        epochs=a.epochs,
        hidden=tuple(a.hidden),
        lr=a.lr,
        batch_size=a.batch_size,
        delta_scale=a.delta_scale,
        eval_env=a.eval_env,
        eval_seeds=tuple(a.eval_seeds),
        action_noise=a.action_noise,
        seed=a.seed,
        install=a.install,
        out=a.out,
        progress=not a.no_progress,
        backend=a.backend,
        address=a.address,
        shield_executed=a.shield_executed,
        takeover_rho_m=a.takeover_rho_m,
    )


if __name__ == "__main__":
    main(parse())
