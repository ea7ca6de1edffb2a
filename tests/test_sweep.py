"""train/sweep.py: a Ray Tune sweep runs end to end, stops trials early, exports the best
evaluation as a bundle make_policy loads; the search-space file is checked before Ray starts.

The sweep test needs ``pip install -e ".[ray]"`` (CI installs it and runs ``-m ray``)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import accompany_gym  # noqa: F401
from train import sweep

SPACE = """
ppo:
  SideBySideLine-v0:
    trials: 4
    budget_timesteps: 1024
    eval_every_timesteps: 256
    grace_timesteps: 256
    eval_env: SideBySideLine-v0
    eval_seeds: [100]
    hyperparams: {n_steps: 128, batch_size: 64, n_epochs: 2}
    search:
      learning_rate: {loguniform: [1.0e-4, 1.0e-2]}
      log_std_init: {uniform: [-2.0, 0.0]}
"""


@pytest.mark.ray
def test_a_four_trial_sweep_runs_stops_early_and_exports_a_loadable_bundle(tmp_path):
    if os.environ.get("ACCOMPANY_GYM_REQUIRE_RAY") != "1":
        pytest.importorskip("ray.tune", reason="sweeps need: pip install -e '.[ray]'")
    from agents import make_policy

    space = tmp_path / "space.yaml"
    space.write_text(SPACE)
    runs = []
    for k in range(2):
        args = sweep.SweepArgs(
            algo="ppo", env_id="SideBySideLine-v0", space=str(space), out=str(tmp_path / f"r{k}"),
            budget=1024 if k == 0 else 256, concurrent=1 if k == 0 else None,
        )
        runs.append(sweep.main(args))
    out = runs[0]
    root = Path(out["path"])
    assert len(out["trials"]) == 4
    # Each trial trained with its own sampled hyperparameters and logged to its own folder.
    lrs = {t["hyperparams"]["learning_rate"] for t in out["trials"]}
    assert len(lrs) == 4 and all(1e-4 <= lr <= 1e-2 for lr in lrs)
    for t in out["trials"]:
        folder = root / f"trial_{t['trial']}"
        assert list((folder / "sb3_1").glob("events.out.tfevents.*")), folder
        assert list((folder / "eval").glob("events.out.tfevents.*")), folder
        hp = json.loads((folder / "hyperparams.json").read_text())
        assert hp["learning_rate"] == t["hyperparams"]["learning_rate"]
        assert hp["n_steps"] == 128  # the file's fixed override of ppo.yaml
    # ASHA (reduction factor 2, rungs at 256 and 512 steps; trials one at a time, so the order
    # they reach the rungs is fixed) stops at least one of the 4 trials.
    assert any(t["stopped_early"] for t in out["trials"])
    assert any(t["timesteps"] == 1024 for t in out["trials"])
    # The export is the best evaluation of any trial, and a policy make_policy runs.
    assert out["best_score"] == max(t["best_score"] for t in out["trials"])
    env = gym.make("SideBySideLine-v0")
    policy = make_policy(out["best_policy"], env)
    assert policy.bundle.summary["sweep_hyperparams"] == out["best_hyperparams"]
    obs, _ = env.reset(seed=0)
    for _ in range(10):
        action, _ = policy.predict(obs)
        assert env.action_space.contains(np.asarray(action, dtype=np.float32))
        obs, *_ = env.step(action)
    # The sampled hyperparameters depend on the seed only (the second sweep, a shorter budget).
    sampled = [sorted(t["hyperparams"].items()) for t in out["trials"]]
    again = [sorted(t["hyperparams"].items()) for t in runs[1]["trials"]]
    assert sorted(sampled) == sorted(again)


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "space.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "edit, match",
    [
        (("learning_rate: {loguniform: [1.0e-4, 1.0e-2]}", "learning_rate: {normal: [0, 1]}"),
         "must be one of"),
        (("learning_rate: {loguniform: [1.0e-4, 1.0e-2]}", "learning_rate: {uniform: [1, 0]}"),
         "low < high"),
        (("learning_rate: {loguniform: [1.0e-4, 1.0e-2]}", "learning_rate: {loguniform: [0, 1]}"),
         "low > 0"),
        (("trials: 4", "trials: 0"), "positive integer"),
        (("log_std_init: {uniform: [-2.0, 0.0]}", "log_std_init: {choice: []}"), "non-empty"),
    ],
)
def test_a_bad_search_space_says_what_is_wrong(tmp_path, edit, match):
    path = _write(tmp_path, SPACE.replace(*edit))
    with pytest.raises(ValueError, match=match):
        sweep.load_space(path, "ppo", "SideBySideLine-v0")


def test_a_missing_entry_names_what_the_file_has(tmp_path):
    path = _write(tmp_path, SPACE)
    with pytest.raises(KeyError, match="known: \\['SideBySideLine-v0'\\]"):
        sweep.load_space(path, "ppo", "SideBySide-v0")
    with pytest.raises(KeyError, match="no 'sac' section"):
        sweep.load_space(path, "sac", "SideBySideLine-v0")


@pytest.mark.parametrize(
    "edit",
    [
        ("log_std_init: {uniform", "log_std_init_typo: {uniform"),
        ("{n_steps: 128,", "{n_step: 128,"),
    ],
)
def test_a_search_space_naming_a_hyperparameter_the_env_lacks_is_refused(tmp_path, edit):
    path = _write(tmp_path, SPACE.replace(*edit))
    args = sweep.SweepArgs(algo="ppo", env_id="SideBySideLine-v0", space=str(path), out=str(tmp_path))
    with pytest.raises(KeyError, match="are not ppo hyperparameters of SideBySideLine-v0"):
        sweep.main(args)


def test_the_shipped_search_spaces_are_valid_and_name_real_hyperparameters():
    import yaml

    from train.rl import hyperparams

    table = yaml.safe_load(sweep.SPACE.read_text())
    for algo, entries in table.items():
        for env_id in entries:
            entry = sweep.load_space(sweep.SPACE, algo, env_id)
            base = hyperparams(algo, env_id)
            assert set(entry["search"]) <= set(base), (algo, env_id)


def test_the_score_rewards_formation_and_charges_collisions():
    assert sweep.score({"in_formation": 0.8, "collisions": 1.0}, 2) == pytest.approx(0.3)
    assert sweep.score({"in_formation": 0.8, "collisions": 0.0}, 2) == pytest.approx(0.8)
