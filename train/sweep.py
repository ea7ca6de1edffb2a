"""Hyperparameter sweeps of PPO/SAC on Ray Tune, with early stopping and the best trial exported.

Run:  pip install -e ".[ray]"
      python -m train.sweep --algo ppo --env-id SideBySide-v0          (8 trials, train/hyperparams/sweep.yaml)
      python -m train.sweep --algo ppo --env-id SideBySideLine-v0 --trials 4 --budget 20000
      python -m train.sweep ... --address HEAD:6379                    (on a running Ray cluster)

The search space is ``train/hyperparams/sweep.yaml`` (or ``--space FILE``): per algorithm and env
id, distributions over some of the env's hyperparameters in ``<algo>.yaml``. Each trial trains in
its own folder ``<sweep>/trial_<id>/`` (SB3's tensorboard events in ``sb3_1/``, our evaluations
under ``eval/``), and every ``eval_every_timesteps`` it exports its policy bundle and evaluates it
on the held-out seeds; the score is the mean time in formation minus the collisions per episode.
ASHA (``time_attr`` = env steps) stops trials that fall behind, never before
``grace_timesteps``. The best evaluation of any trial is exported as ``<sweep>/best_policy.npz``
(``agents.make_policy(PATH, env)`` loads it); ``<sweep>/sweep.json`` lists every trial.

One trial runs per CPU (torch on one thread each); the trials share the master seed, so they differ
only in their hyperparameters, and the sampled hyperparameters depend only on ``--seed``.
"""

from __future__ import annotations

import argparse
import math
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import yaml

from train.common import RUNS, save_json

HYPER = Path(__file__).resolve().parent / "hyperparams"
SPACE = HYPER / "sweep.yaml"
DISTRIBUTIONS = ("loguniform", "uniform", "randint", "choice")
METRIC = "score"


@dataclass
class SweepArgs:
    """Arguments of a sweep; ``None`` takes the value from the search-space file.

    Attributes:
        algo, env_id: what is tuned (picks the entry of the search-space file).
        space: the search-space YAML (default train/hyperparams/sweep.yaml).
        trials, budget, eval_every, grace: trials sampled; env steps per trial at most; steps
            between evaluations; steps before ASHA may stop a trial.
        workers: CPUs of a local Ray instance (trials at once); ignored with ``address``.
        concurrent: trials at once at most (default: as many as there are CPUs); 1 makes the
            order in which trials reach ASHA's rungs, and so which it stops, reproducible.
        address: a running Ray cluster to use (HEAD:6379).
        seed: the master seed (the trials' and the sampler's).
        out: root of the sweep folder (default runs/).
    """

    algo: str = "ppo"
    env_id: str = "SideBySide-v0"
    space: str | None = None
    trials: int | None = None
    budget: int | None = None
    eval_every: int | None = None
    grace: int | None = None
    workers: int = 2
    concurrent: int | None = None
    address: str | None = None
    seed: int = 0
    out: str | None = None


def load_space(path: Path, algo: str, env_id: str) -> dict[str, Any]:
    """The search-space entry, checked: every distribution known and well formed."""
    table = yaml.safe_load(Path(path).read_text()) or {}
    if algo not in table:
        raise KeyError(f"no {algo!r} section in {path}; it has: {sorted(table)}")
    if env_id not in table[algo]:
        raise KeyError(
            f"no search space for {env_id!r} under {algo!r} in {path}; known: {sorted(table[algo])}"
        )
    entry = dict(table[algo][env_id])
    for key in ("trials", "budget_timesteps", "eval_every_timesteps", "grace_timesteps"):
        if not isinstance(entry.get(key), int) or entry[key] < 1:
            raise ValueError(f"{path}: {algo}/{env_id}/{key} must be a positive integer, got {entry.get(key)!r}")
    search = entry.get("search") or {}
    if not isinstance(search, dict) or not search:
        raise ValueError(f"{path}: {algo}/{env_id}/search must map hyperparameters to distributions")
    for name, dist in search.items():
        if not (isinstance(dist, dict) and len(dist) == 1 and next(iter(dist)) in DISTRIBUTIONS):
            raise ValueError(
                f"{path}: {algo}/{env_id}/search/{name} must be one of "
                f"{', '.join('{' + d + ': ...}' for d in DISTRIBUTIONS)}, got {dist!r}"
            )
        kind, value = next(iter(dist.items()))
        if kind == "choice":
            if not isinstance(value, list) or not value:
                raise ValueError(f"{path}: {algo}/{env_id}/search/{name}: choice needs a non-empty list")
        elif not (isinstance(value, list) and len(value) == 2 and value[0] < value[1]):
            raise ValueError(
                f"{path}: {algo}/{env_id}/search/{name}: {kind} needs [low, high] with low < high, got {value!r}"
            )
        elif kind == "loguniform" and value[0] <= 0:
            raise ValueError(f"{path}: {algo}/{env_id}/search/{name}: loguniform needs low > 0")
    return entry


def _distribution(dist: dict[str, Any]) -> Any:
    from ray import tune

    kind, value = next(iter(dist.items()))
    if kind == "choice":
        return tune.choice(list(value))
    return {"loguniform": tune.loguniform, "uniform": tune.uniform, "randint": tune.randint}[kind](
        *value
    )


def score(metrics: dict[str, float], episodes: int) -> float:
    """The sweep's objective: mean share of time in formation minus collisions per episode."""
    return float(metrics["in_formation"] - metrics["collisions"] / episodes)


def run_trial(config: dict[str, Any], context: dict[str, Any]) -> None:
    """One Tune trial: train with the base hyperparameters and the sampled ones in ``config``,
    exporting and evaluating the bundle every ``eval_every`` steps (a Tune checkpoint each)."""
    import torch
    from ray import tune

    from train import rl
    from train.common import evaluate, writer

    torch.set_num_threads(1)
    path = Path(context["root"]) / f"trial_{tune.get_context().get_trial_id()}"
    path.mkdir(parents=True, exist_ok=True)
    hp = {**context["base"], **config}
    save_json(path / "hyperparams.json", hp)
    args = rl.Args(algo=context["algo"], env_id=context["env_id"], seed=context["seed"], progress=False)
    n_envs = int(hp.pop("n_envs"))
    hp.pop("total_timesteps", None)
    venv = rl.make_venv(args, n_envs)
    model = rl.make_model(args, hp, venv, path)
    tb = writer(path / "eval")
    callback = rl.metrics_callback()
    seeds = list(context["eval_seeds"])
    t0 = time.perf_counter()
    while model.num_timesteps < context["budget"]:
        chunk = min(context["eval_every"], context["budget"] - model.num_timesteps)
        model.learn(
            chunk, reset_num_timesteps=model.num_timesteps == 0, tb_log_name="sb3",
            callback=callback,
        )
        done = int(model.num_timesteps)
        seconds = time.perf_counter() - t0
        checkpoint = path / f"checkpoint_{done:09d}"
        checkpoint.mkdir(exist_ok=True)
        rl.export_bundle(
            model, venv, args,
            {"total_timesteps": done, "train_seconds": round(seconds, 1), "n_envs": n_envs,
             "sweep_hyperparams": config},
            checkpoint,
        )
        m = evaluate(str(checkpoint / "policy.npz"), context["eval_env"], seeds, tb, done)
        value = score(m, len(seeds))
        if tb is not None:
            tb.add_scalar("eval/score", value, done)
            tb.flush()
        tune.report(
            {METRIC: value, "timesteps": done, "in_formation": m["in_formation"],
             "collisions": m["collisions"], "rmse_rho_m": m["rmse_rho_m"],
             "steps_per_s": done / seconds},
            checkpoint=tune.Checkpoint.from_directory(str(checkpoint)),
        )
    if tb is not None:
        tb.close()


def main(a: SweepArgs) -> dict[str, Any]:
    from train.rl import hyperparams

    space_path = Path(a.space) if a.space else SPACE
    entry = load_space(space_path, a.algo, a.env_id)
    trials = a.trials or entry["trials"]
    budget = a.budget or entry["budget_timesteps"]
    eval_every = min(a.eval_every or entry["eval_every_timesteps"], budget)
    grace = min(a.grace or entry["grace_timesteps"], budget)
    base = hyperparams(a.algo, a.env_id)
    base.update(entry.get("hyperparams") or {})
    known = set(hyperparams(a.algo, a.env_id))
    unknown = sorted((set(entry["search"]) | set(entry.get("hyperparams") or {})) - known)
    if unknown:
        raise KeyError(
            f"{space_path}: {unknown} are not {a.algo} hyperparameters of {a.env_id} in "
            f"{a.algo}.yaml: {sorted(known)}"
        )
    stamp = time.strftime("%Y%m%d-%H%M%S")
    root = ((Path(a.out) if a.out else RUNS) / f"{a.env_id}__{a.algo}-sweep__{a.seed}__{stamp}").resolve()
    root.mkdir(parents=True, exist_ok=True)
    context = {
        "root": str(root), "algo": a.algo, "env_id": a.env_id, "seed": a.seed, "base": base,
        "budget": budget, "eval_every": eval_every,
        "eval_env": entry.get("eval_env", a.env_id), "eval_seeds": list(entry.get("eval_seeds", [100])),
    }
    save_json(root / "sweep_args.json", {"args": asdict(a), "space": entry, "context": context})
    # Ray only now: a bad search space is reported without it.
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler
    from ray.tune.search.basic_variant import BasicVariantGenerator

    from accompany_gym.backends import ray_session

    param_space = {name: _distribution(d) for name, d in entry["search"].items()}
    with ray_session(a.workers, a.address):
        tuner = tune.Tuner(
            tune.with_resources(tune.with_parameters(run_trial, context=context), {"cpu": 1}),
            param_space=param_space,
            tune_config=tune.TuneConfig(
                metric=METRIC,
                mode="max",
                num_samples=trials,
                max_concurrent_trials=a.concurrent,
                search_alg=BasicVariantGenerator(random_state=a.seed),
                scheduler=ASHAScheduler(
                    time_attr="timesteps", max_t=budget, grace_period=grace, reduction_factor=2
                ),
            ),
            run_config=tune.RunConfig(
                name="tune", storage_path=str(root), verbose=0,
                checkpoint_config=tune.CheckpointConfig(
                    checkpoint_score_attribute=METRIC, checkpoint_score_order="max"
                ),
            ),
        )
        results = tuner.fit()
        errors = [str(r.error) for r in results if r.error is not None]
        if errors:
            raise RuntimeError(f"{len(errors)} trial(s) failed; the first: {errors[0]}")
        best = results.get_best_result(METRIC, "max", scope="all")
        checkpoint = best.get_best_checkpoint(METRIC, "max")
        if checkpoint is None:
            raise RuntimeError("the best trial kept no checkpoint")
        shutil.copy(Path(checkpoint.path) / "policy.npz", root / "best_policy.npz")
        rows = []
        for r in results:
            history = r.metrics_dataframe
            rows.append(
                {
                    "trial": r.metrics.get("trial_id"),
                    "hyperparams": {k: r.config[k] for k in param_space},
                    "timesteps": int(r.metrics["timesteps"]),
                    "best_score": float(history[METRIC].max()),
                    "last_score": float(r.metrics[METRIC]),
                    "stopped_early": int(r.metrics["timesteps"]) < budget,
                }
            )
    best_score = max(row["best_score"] for row in rows)
    out = {
        "path": str(root),
        "best_policy": str(root / "best_policy.npz"),
        "best_score": best_score,
        "best_hyperparams": {k: best.config[k] for k in param_space},
        "trials": rows,
    }
    save_json(root / "sweep.json", out)
    print(f"{a.algo} sweep on {a.env_id}: {trials} trials, up to {budget} steps each; score = time in "
          f"formation - collisions per episode on {context['eval_env']} seeds {context['eval_seeds']}")
    for row in sorted(rows, key=lambda r: -r["best_score"]):
        hp = ", ".join(f"{k}={_fmt(v)}" for k, v in row["hyperparams"].items())
        stop = " (stopped by ASHA)" if row["stopped_early"] else ""
        print(f"  {row['best_score']:+.3f} at {row['timesteps']} steps{stop}: {hp}")
    print(f"best: {out['best_policy']} (score {best_score:+.3f})")
    return out


def _fmt(v: Any) -> str:
    return f"{v:.3g}" if isinstance(v, float) and math.isfinite(v) else str(v)


def parse(argv: list[str] | None = None) -> SweepArgs:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    d = SweepArgs()
    p.add_argument("--algo", default=d.algo, choices=("ppo", "sac"))
    p.add_argument("--env-id", default=d.env_id)
    p.add_argument("--space", default=None, help=f"search-space YAML (default {SPACE})")
    p.add_argument("--trials", type=int, default=None)
    p.add_argument("--budget", type=int, default=None, help="env steps per trial at most")
    p.add_argument("--eval-every", type=int, default=None)
    p.add_argument("--grace", type=int, default=None)
    p.add_argument("--workers", type=int, default=d.workers)
    p.add_argument("--concurrent", type=int, default=None, help="trials at once at most")
    p.add_argument("--address", default=None)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--out", default=None)
    x = p.parse_args(argv)
    for name in ("trials", "budget", "eval_every", "grace", "workers", "concurrent"):
        value = getattr(x, name)
        if value is not None and value < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    return SweepArgs(**{k: getattr(x, k) for k in asdict(d)})


if __name__ == "__main__":
    main(parse())
