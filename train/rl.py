"""RL with stable-baselines3 (PPO or SAC) on the learned-policy features.

Run:  python -m train.rl --algo ppo                      (budget from train/hyperparams/ppo.yaml)
      python -m train.rl --algo sac --total-timesteps 50000

Writes ``runs/<env>__<algo>__<seed>__<time>/`` with ``args.json``, ``hyperparams.json``,
``model.zip`` (SB3's own format; it holds pickles, load it only if you trust it),
``vecnormalize.npz`` (observation statistics, plain arrays), ``policy.npz`` (the actor exported
into the pickle-free bundle that ``agents.make_policy(PATH, env)`` loads), ``metrics.json`` and
tensorboard events (SB3's ``rollout/``, ``train/``; ours under ``eval/``).
"""

from __future__ import annotations

import argparse
import functools
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml

import accompany_gym  # noqa: F401
from accompany_gym.observation import ObservationLayout
from agents.learned.residual import ResidualAction
from agents.learned.rl import FeatureObservation, export_actor
from train.common import evaluate, run_dir, save_json

HYPER = Path(__file__).resolve().parent / "hyperparams"


@dataclass
class Args:
    """Arguments of an RL run (hyperparameters come from the YAML per env id).

    Attributes:
        algo: "ppo" or "sac".
        env_id: the training env (names the bundle and picks the YAML entry).
        also_env_ids: more training envs: sub-env i runs ``[env_id, *also_env_ids][i % n]``.
        total_timesteps: overrides the YAML budget when given.
        seed: master seed.
        threads: torch threads (1 is fastest on this 2-core machine).
        eval_env, eval_seeds: held-out evaluation of the exported policy.
        residual: a make_policy name: learn a correction on top of that policy (a residual
            policy, agents/learned/residual.py) instead of the whole action.
        residual_scale: the correction's range, a fraction of the action range.
        out: root of the run folders.
        vec_env: "dummy" (the sub-envs in this process, the recorded runs) or "subproc" (one
            process per sub-env: both cores busy while the learner waits).
    """

    algo: str = "ppo"
    env_id: str = "SideBySide-v0"
    also_env_ids: tuple[str, ...] = ()
    total_timesteps: int | None = None
    seed: int = 0
    threads: int = 1
    eval_env: str = "SideBySideFigure8-v0"
    eval_seeds: tuple[int, ...] = (100, 101, 102)
    residual: str | None = None
    residual_scale: float = 0.2
    out: str | None = None
    progress: bool = True
    vec_env: str = "dummy"


def hyperparams(algo: str, env_id: str, residual: bool = False) -> dict[str, Any]:
    """The YAML entry for ``env_id``; for a residual policy ``"<env_id> residual"`` if present
    (a correction on a working controller wants less exploration than learning from scratch)."""
    table = yaml.safe_load((HYPER / f"{algo}.yaml").read_text())
    if residual and f"{env_id} residual" in table:
        return dict(table[f"{env_id} residual"])
    if env_id not in table:
        raise KeyError(
            f"no {algo} hyperparameters for {env_id!r} in {HYPER / (algo + '.yaml')}; known: {sorted(table)}"
        )
    return dict(table[env_id])


def metrics_callback() -> Any:
    """Logs the reward terms and per-episode formation metrics to tensorboard."""
    from stable_baselines3.common.callbacks import BaseCallback

    class MetricsCallback(BaseCallback):
        def _on_training_start(self) -> None:
            n = self.training_env.num_envs
            self._acc = [self._fresh() for _ in range(n)]

        @staticmethod
        def _fresh() -> dict[str, Any]:
            return {
                "terms": {},
                "abs_err": np.zeros(3),
                "in_formation": 0,
                "collision": 0,
                "steps": 0,
            }

        def _on_step(self) -> bool:
            for i, (info, done) in enumerate(zip(self.locals["infos"], self.locals["dones"])):
                acc = self._acc[i]
                for k, v in info.get("reward_terms", {}).items():
                    acc["terms"][k] = acc["terms"].get(k, 0.0) + v
                if "zeta_error" in info:
                    acc["abs_err"] += np.abs(info["zeta_error"])
                    acc["in_formation"] += int(info["in_formation"])
                    acc["collision"] |= int(info["collision"])
                    acc["steps"] += 1
                if done and acc["steps"]:
                    n = acc["steps"]
                    for k, v in acc["terms"].items():
                        self.logger.record_mean(f"reward_terms/{k}", v / n)
                    for j, name in enumerate(("rho", "alpha", "beta")):
                        self.logger.record_mean(
                            f"episode/mean_abs_error_{name}", acc["abs_err"][j] / n
                        )
                    self.logger.record_mean("episode/in_formation", acc["in_formation"] / n)
                    self.logger.record_mean("episode/collision", acc["collision"])
                    self._acc[i] = self._fresh()
            return True

    return MetricsCallback()


def _float32_rewards(venv: Any) -> Any:
    """SB3's DummyVecEnv keeps rewards in a float32 buffer, its SubprocVecEnv passes float64:
    cast, so both feed VecNormalize (and the learner) the same numbers."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class Float32Rewards(VecEnvWrapper):
        def reset(self) -> Any:
            return self.venv.reset()

        def step_wait(self) -> Any:
            obs, rewards, dones, infos = self.venv.step_wait()
            return obs, np.asarray(rewards, dtype=np.float32), dones, infos

    return Float32Rewards(venv)


def _make_sub_env(
    env_id: str, residual: str | None, residual_scale: float, action_seed: int
) -> gym.Env:
    """One sub-env, built in its own process (``--vec-env subproc``), as make_vec_env would."""
    from stable_baselines3.common.monitor import Monitor

    env: gym.Env = FeatureObservation(gym.make(env_id))
    if residual is not None:
        env = ResidualAction(env, residual, residual_scale)
    env.action_space.seed(action_seed)
    return Monitor(env)


def make_venv(args: Args, n_envs: int) -> Any:
    """The normalised SB3 VecEnv of ``n_envs`` feature-observation sub-envs (sub-env i runs
    ``[env_id, *also_env_ids][i % n]``), in this process or one process each."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    env_ids = [args.env_id, *args.also_env_ids]
    made = [0]

    def make_env() -> gym.Env:
        # make_vec_env builds its sub-envs in rank order: the i-th call is sub-env i.
        env_id = env_ids[made[0] % len(env_ids)]
        made[0] += 1
        env = FeatureObservation(gym.make(env_id))
        if args.residual is not None:
            env = ResidualAction(env, args.residual, args.residual_scale)  # type: ignore[assignment]
        return env

    if args.vec_env == "subproc":
        from stable_baselines3.common.vec_env import SubprocVecEnv

        venv = SubprocVecEnv(
            [
                functools.partial(
                    _make_sub_env, env_ids[i % len(env_ids)], args.residual,
                    args.residual_scale, args.seed + i,
                )
                for i in range(n_envs)
            ]
        )
        venv.seed(args.seed)  # as make_vec_env: sub-env i resets first with seed + i
        built = [spec.id if spec else "?" for spec in venv.get_attr("spec")]
        venv = _float32_rewards(venv)
    elif args.vec_env == "dummy":
        venv = make_vec_env(
            make_env,
            n_envs=n_envs,
            seed=args.seed,
            vec_env_cls=DummyVecEnv,
        )
        built = [e.unwrapped.spec.id if e.unwrapped.spec else "?" for e in venv.envs]
    else:
        raise ValueError(f"vec_env must be 'dummy' or 'subproc', got {args.vec_env!r}")
    if built != [env_ids[i % len(env_ids)] for i in range(n_envs)]:
        raise RuntimeError(f"sub-envs were built as {built}, expected env_ids in rank order")
    return VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0)


def make_model(args: Args, hp: dict[str, Any], venv: Any, path: Path) -> Any:
    """The SB3 learner from the hyperparameters left in ``hp`` once ``n_envs`` and
    ``total_timesteps`` are taken out; tensorboard events go to ``path``."""
    from stable_baselines3 import PPO, SAC

    hp = dict(hp)
    net_arch = list(hp.pop("net_arch"))
    if args.algo == "ppo":
        log_std_init = float(hp.pop("log_std_init", 0.0))
        return PPO(
            "MlpPolicy",
            venv,
            seed=args.seed,
            verbose=0,
            tensorboard_log=str(path),
            policy_kwargs={
                "net_arch": {"pi": net_arch, "vf": net_arch},
                "log_std_init": log_std_init,
            },
            **hp,
        )
    if args.algo == "sac":
        return SAC(
            "MlpPolicy",
            venv,
            seed=args.seed,
            verbose=0,
            tensorboard_log=str(path),
            policy_kwargs={"net_arch": net_arch},
            **hp,
        )
    raise ValueError(f"--algo must be ppo or sac, got {args.algo!r}")


def algo_name(args: Args) -> str:
    return args.algo if args.residual is None else f"{args.algo}-residual-{args.residual}"


def export_bundle(model: Any, venv: Any, args: Args, summary: dict[str, Any], path: Path) -> Path:
    """The actor and the observation statistics as ``path/policy.npz`` (the pickle-free
    bundle ``agents.make_policy(PATH, env)`` loads)."""
    rms = venv.obs_rms
    env = gym.make(args.env_id)
    spec = FeatureObservation(env).feature_spec
    bundle = export_actor(
        model,
        rms.mean,
        rms.var,
        spec,
        args.env_id,
        env.unwrapped.cfg.to_dict(),
        ObservationLayout.from_config(env.unwrapped.cfg).to_dict(),
        args.algo,
        summary,
    )
    if args.residual is not None:
        bundle.algo = algo_name(args)
        bundle.residual = {"base": args.residual, "scale": args.residual_scale}
    return Path(bundle.save(path / "policy.npz"))


def main(args: Args) -> dict[str, Any]:
    import torch

    torch.set_num_threads(args.threads)
    hp = hyperparams(args.algo, args.env_id, args.residual is not None)
    if args.total_timesteps is not None:
        hp["total_timesteps"] = args.total_timesteps
    name = algo_name(args)
    path = run_dir(args.env_id, name, args.seed, Path(args.out) if args.out else None)
    save_json(path / "args.json", asdict(args))
    save_json(path / "hyperparams.json", hp)
    n_envs = int(hp.pop("n_envs"))
    total = int(hp.pop("total_timesteps"))
    venv = make_venv(args, n_envs)
    model = make_model(args, hp, venv, path)
    t0 = time.perf_counter()
    try:
        import rich  # noqa: F401
        import tqdm  # noqa: F401

        bar = args.progress
    except ImportError:
        bar = False
    model.learn(
        total_timesteps=total, tb_log_name="sb3", progress_bar=bar, callback=metrics_callback()
    )
    seconds = time.perf_counter() - t0
    model.save(path / "model.zip")
    rms = venv.obs_rms
    np.savez(path / "vecnormalize.npz", mean=rms.mean, var=rms.var, count=np.array(rms.count))
    policy_path = export_bundle(
        model,
        venv,
        args,
        {"total_timesteps": total, "train_seconds": round(seconds, 1), "n_envs": n_envs},
        path,
    )
    metrics = {
        "learner": evaluate(str(policy_path), args.eval_env, list(args.eval_seeds)),
        "expert": evaluate("mpc", args.eval_env, list(args.eval_seeds)),
        "total_timesteps": total,
        "train_seconds": round(seconds, 1),
        "steps_per_s": round(total / seconds, 1),
    }
    save_json(path / "metrics.json", metrics)
    lm, em = metrics["learner"], metrics["expert"]
    print(
        f"{name}: {total} steps in {seconds:.0f} s ({total / seconds:.0f} steps/s); on {args.eval_env}: "
        f"rho RMSE {lm['rmse_rho_m']:.3f} (MPC {em['rmse_rho_m']:.3f}), alpha {lm['rmse_alpha_rad']:.3f} "
        f"(MPC {em['rmse_alpha_rad']:.3f}), in formation {lm['in_formation']:.2f}, collisions "
        f"{lm['collisions']:.0f}, steps {lm['steps']:.0f}; run folder {path}"
    )
    return {"path": str(path), **metrics}


def parse(argv: list[str] | None = None) -> Args:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    d = Args()
    p.add_argument("--algo", default=d.algo, choices=("ppo", "sac"))
    p.add_argument("--env-id", default=d.env_id)
    p.add_argument(
        "--also-env-ids", nargs="+", default=[], help="more training envs, one per sub-env"
    )
    p.add_argument("--total-timesteps", type=int, default=None)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--threads", type=int, default=d.threads)
    p.add_argument("--eval-env", default=d.eval_env)
    p.add_argument("--eval-seeds", type=int, nargs="+", default=list(d.eval_seeds))
    p.add_argument(
        "--residual", default=None, help="learn a correction on top of this policy (e.g. mpc)"
    )
    p.add_argument("--residual-scale", type=float, default=d.residual_scale)
    p.add_argument("--out", default=None)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument(
        "--vec-env", default=d.vec_env, choices=("dummy", "subproc"),
        help="sub-envs in this process (dummy) or one process each (subproc)",
    )
    a = p.parse_args(argv)
    return Args(
        algo=a.algo,
        env_id=a.env_id,
        also_env_ids=tuple(a.also_env_ids),
        total_timesteps=a.total_timesteps,
        seed=a.seed,
        threads=a.threads,
        eval_env=a.eval_env,
        eval_seeds=tuple(a.eval_seeds),
        residual=a.residual,
        residual_scale=a.residual_scale,
        out=a.out,
        progress=not a.no_progress,
        vec_env=a.vec_env,
    )


if __name__ == "__main__":
    main(parse())
