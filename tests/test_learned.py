"""Learned agents: collection under both autoreset conventions, BC against random, bundles."""

from __future__ import annotations

import itertools
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import accompany_gym  # noqa: F401
from accompany_gym.observation import ObservationLayout
from agents import make_policy
from agents.learned import (
    PRETRAINED,
    BundleError,
    Demonstrations,
    FeatureSpec,
    LearnedPolicy,
    PolicyBundle,
)
from agents.learned.bc import BcConfig, train_bc
from agents.learned.bundle import PREV_ACTION
from agents.learned.collect import (
    ExpertLabelWrapper,
    collect,
    collect_from,
    collect_sb3,
    collect_single,
    make_vector_env,
)
from agents.learned.features import Featurizer

pytest.importorskip("torch")


def _meta(env):
    cfg = env.unwrapped.cfg
    return FeatureSpec.for_env(env), cfg.to_dict(), ObservationLayout.from_config(cfg).to_dict()


def test_gymnasium_next_step_autoreset_gives_one_row_per_observation():
    d = collect(
        ["SideBySideLine-v0"],
        2,
        23,
        0,
        vectorization="sync",
        progress=False,
        env_kwargs={"max_episode_steps": 5},
    )
    assert len(d) == 23 * 2
    # An episode of 5 steps has 6 observations (reset + 5); all complete ones are recorded.
    ids, counts = np.unique(d.episode, return_counts=True)
    assert np.all(counts[:-2] == 6)
    # Labels are the expert's: a fresh expert on the same reset observation agrees.
    env = gym.make("SideBySideLine-v0")
    expert = make_policy("mpc", env)
    obs, _ = env.reset(seed=0)  # sub-env 0 of the vector env is seeded with the master seed
    assert np.allclose(d.actions[0], expert.predict(obs)[0], atol=1e-6)


def test_sb3_same_step_autoreset_collects_the_same_way():
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv(
        [
            lambda: ExpertLabelWrapper(gym.make("SideBySideLine-v0", max_episode_steps=5))
            for _ in range(2)
        ]
    )
    venv.seed(0)
    d = collect_sb3(venv, 23)
    _, counts = np.unique(d.episode, return_counts=True)
    assert np.all(
        counts[:-2] == 6
    )  # the terminal observation is kept from terminal_observation's info


def test_single_env_loop_equals_the_one_env_vector_collection():
    """The pool workers' loop without a vector env gives the same rows, bit for bit, as a
    one-env SyncVectorEnv: resets, DART noise, and a learner driving some episodes."""

    def learner(f):
        return np.tile(np.float32([0.3, -0.2]), (len(f), 1))

    kw = {"max_episode_steps": 7}
    args = (40, 3, learner, 0.5, "mpc-bd")
    venv = make_vector_env(["SideBySide-v0"], 1, "sync", "mpc-bd", kw)
    try:
        ref = collect_from(venv, ["SideBySide-v0"], *args[:4], "mpc-bd", False, 0.05)
    finally:
        venv.close()
    reports: list[int] = []
    d = collect_single(
        "SideBySide-v0", *args, env_kwargs=kw, action_noise=0.05, report=reports.append
    )
    assert sum(reports) == 40  # the progress reports add up to the steps
    assert len(np.unique(d.episode)) >= 5  # several resets, both drivers
    assert np.array_equal(d.features, ref.features)
    assert np.array_equal(d.actions, ref.actions)
    assert np.array_equal(d.episode, ref.episode)


def test_pool_collection_with_a_progress_bar_gives_every_row(capsys):
    d = collect(
        ["SideBySideLine-v0"], 2, 300, 0, vectorization="pool", progress=True, expert="mpc-bd"
    )
    assert len(d) == 600 and len(np.unique(d.episode)) == 2
    assert "600/600" in capsys.readouterr().err  # the bar reached the total


def test_shared_tracker_gives_the_standalone_features():
    """The wrapper lets the featurizer read the expert's tracker; a standalone featurizer on
    the same observations gives the same features, bit for bit."""
    env = ExpertLabelWrapper(gym.make("SideBySide-v0"))
    assert env.shared_tracker
    alone = Featurizer(env.feature_spec)
    obs, info = env.reset(seed=4)
    alone.reset()
    for _ in range(300):
        assert np.array_equal(info["features"], alone(obs))
        action = info["expert_action"]
        alone.observe_action(action)
        obs, _, term, trunc, info = env.step(action)
        assert not (term or trunc)


def test_bc_beats_random_with_a_clear_margin():
    data = collect(
        ["SideBySideLine-v0", "SideBySideFigure8-v0"],
        2,
        1500,
        0,
        vectorization="sync",
        progress=False,
    )
    held_out = collect(["SideBySideFigure8-v0"], 1, 600, 7, vectorization="sync", progress=False)
    env = gym.make("SideBySideFigure8-v0")
    spec, cfg, layout = _meta(env)
    bundle, log = train_bc(
        data, spec, "SideBySideFigure8-v0", cfg, layout, BcConfig(epochs=15, seed=0)
    )
    assert log.train_loss[-1] < log.train_loss[0]
    err_bc = np.sum((bundle.forward(held_out.features) - held_out.actions) ** 2, axis=1)
    rand = np.random.default_rng(0).uniform(-1, 1, held_out.actions.shape)
    err_rand = np.sum((rand - held_out.actions) ** 2, axis=1)
    # Paired bootstrap over held-out rows: the 99.9 % interval of the MSE gap excludes zero.
    rng = np.random.default_rng(1)
    diffs = err_rand - err_bc
    boot = [np.mean(diffs[rng.integers(0, len(diffs), len(diffs))]) for _ in range(1000)]
    assert np.percentile(boot, 0.05) > 0.1
    assert err_bc.mean() < 0.2 * err_rand.mean()


def _tiny_bundle(env, sectors=16):
    spec = FeatureSpec.for_env(env, sectors)
    rng = np.random.default_rng(0)
    sizes = [spec.size, 8, 2]
    return PolicyBundle(
        [rng.normal(size=(a, b)).astype(np.float32) for a, b in itertools.pairwise(sizes)],
        [rng.normal(size=b).astype(np.float32) for b in sizes[1:]],
        np.zeros(spec.size, np.float32),
        np.ones(spec.size, np.float32),
        spec,
        ObservationLayout.from_config(env.unwrapped.cfg).to_dict(),
        "SideBySideLine-v0",
        env.unwrapped.cfg.to_dict(),
        "bc",
    )


def test_bundle_round_trip_gives_identical_actions(tmp_path):
    env = gym.make("SideBySideLine-v0")
    b = _tiny_bundle(env)
    path = b.save(tmp_path / "p.npz")
    p1, p2 = LearnedPolicy(b, env), LearnedPolicy(PolicyBundle.load(path), env)
    obs, _ = env.reset(seed=0)
    for _ in range(50):
        a1, _ = p1.predict(obs)
        a2, _ = p2.predict(obs)
        assert np.array_equal(a1, a2)
        obs, *_ = env.step(a1)
    # Loading never unpickles: the file holds only plain arrays.
    with np.load(path, allow_pickle=False) as d:
        assert all(d[k].dtype != object for k in d.files)


def test_bundle_with_another_layout_is_refused(tmp_path):
    b = _tiny_bundle(gym.make("SideBySideLine-v0"))
    path = b.save(tmp_path / "p.npz")
    other = gym.make("SideBySideLine-v0", lidar={"num_beams": 64})
    with pytest.raises(BundleError, match="num_beams: bundle has 360, env gives 64"):
        make_policy(str(path), other)
    (tmp_path / "junk.npz").write_bytes(b"not a bundle")
    with pytest.raises(BundleError, match="is not an accompany-gym policy bundle"):
        make_policy(str(tmp_path / "junk.npz"), other)
    with pytest.raises(FileNotFoundError, match="no policy bundle"):
        make_policy(str(tmp_path / "missing.npz"), other)


def test_damaged_bundles_are_refused_at_load_with_a_bundle_error(tmp_path):
    """Truncated and byte-flipped files, a tampered meta, NaN weights and wrong shapes: every
    one a BundleError naming the file, none a raw zip/EOF/KeyError, none loaded."""
    import json
    import zipfile

    good = _tiny_bundle(gym.make("SideBySideLine-v0")).save(tmp_path / "good.npz")
    raw = good.read_bytes()
    rng = np.random.default_rng(0)
    cases = {}
    for k, cut in enumerate(np.linspace(0.05, 0.995, 20)):
        cases[f"cut{k}"] = raw[: int(cut * len(raw))]
    for k in range(20):
        b = bytearray(raw)
        for i in rng.integers(0, len(b), 8):
            b[i] ^= 0xFF
        cases[f"flip{k}"] = bytes(b)
    with np.load(good) as data:
        arrays = {key: data[key] for key in data.files}
    meta = json.loads(arrays["meta"].tobytes())

    def with_(**changes):
        a = {**arrays, **changes}
        p = tmp_path / "tmp.npz"
        np.savez(p, **a)
        return p.read_bytes()

    def meta_bytes(m):
        return np.frombuffer(json.dumps(m).encode(), np.uint8)

    cases["nan_weight"] = with_(w0=np.full_like(arrays["w0"], np.nan))
    cases["inf_std"] = with_(feat_std=np.full_like(arrays["feat_std"], np.inf))
    cases["wrong_shape"] = with_(w1=arrays["w1"][:-1])
    cases["no_layers"] = with_(meta=meta_bytes({k: v for k, v in meta.items() if k != "layers"}))
    cases["deep_meta"] = with_(meta=np.frombuffer(b"[" * 100000 + b"]" * 100000, np.uint8))
    cases["bad_activation"] = with_(meta=meta_bytes({**meta, "activation": "sigmoid"}))
    cases["meta_list"] = with_(meta=meta_bytes([1, 2]))
    cases["not_utf8"] = with_(meta=np.frombuffer(b"\xff\xfe", np.uint8))
    refused = 0
    for name, blob in cases.items():
        p = tmp_path / f"{name}.npz"
        p.write_bytes(blob)
        try:
            PolicyBundle.load(p)
        except BundleError as exc:
            assert str(p) in str(exc), (name, exc)
            refused += 1
        else:  # a flip inside compressed-away padding may leave the arrays intact
            with zipfile.ZipFile(p) as z:
                assert z.testzip() is None, name
    assert refused >= len(cases) - 3, refused
    for name in ("nan_weight", "inf_std", "wrong_shape", "no_layers", "deep_meta", "meta_list"):
        with pytest.raises(BundleError):
            PolicyBundle.load(tmp_path / f"{name}.npz")


def test_demonstrations_save_load_and_split(tmp_path):
    d = Demonstrations(
        np.arange(20, dtype=np.float32).reshape(10, 2),
        np.zeros((10, 2), np.float32),
        np.repeat(np.arange(5), 2).astype(np.int64),
        {"k": 1},
    )
    back = Demonstrations.load(d.save(tmp_path / "d.npz"))
    assert np.array_equal(back.features, d.features) and back.meta == {"k": 1}
    tr, va = d.split(0.2, np.random.default_rng(0))
    assert len(tr) + len(va) == 10 and not set(tr.episode) & set(va.episode)
    with pytest.raises(ValueError, match="need features"):
        Demonstrations(np.zeros((3, 2)), np.zeros((2, 2)), np.zeros(3, np.int64))


def test_training_script_smoke(tmp_path, monkeypatch):
    import train.dagger
    from train.dagger import Args, main

    shipped = tmp_path / "pretrained"
    shipped.mkdir()
    (shipped / "dagger.npz").write_bytes(b"the previously shipped network")
    monkeypatch.setattr(train.dagger, "PRETRAINED", shipped)
    out = main(
        Args(
            env_ids=["SideBySideLine-v0"],
            expert_steps=150,
            n_envs=2,
            rounds=1,
            steps_per_round=100,
            epochs=2,
            eval_env="SideBySideLine-v0",
            eval_seeds=(100,),
            out=str(tmp_path),
            progress=False,
            install=True,
            delta_scale=0.1,
        )
    )
    run = Path(out["path"])
    # The network changes its command by at most delta_scale a step, whatever it is fed.
    bundle = PolicyBundle.load(run / "policy.npz")
    assert bundle.output == "delta" and bundle.delta_scale == 0.1
    x = np.random.default_rng(0).normal(scale=3.0, size=(500, bundle.feat_mean.size))
    x[:, PREV_ACTION] = np.clip(x[:, PREV_ACTION], -1.0, 1.0)
    step = np.abs(bundle.forward(x) - x[:, PREV_ACTION].astype(np.float32))
    assert step.max() <= 0.1 + 1e-6 and step.max() > 0.01
    # --install keeps what it replaces in the run folder.
    assert (run / "replaced_dagger.npz").read_bytes() == b"the previously shipped network"
    assert (shipped / "dagger.npz").read_bytes() == (run / "policy.npz").read_bytes()
    assert (
        (run / "policy.npz").exists()
        and (run / "demos.npz").exists()
        and (run / "metrics.json").exists()
    )
    assert list(run.glob("events.out.tfevents.*"))
    assert out["history"][-1]["round"] == 1


def test_the_recipe_drives_its_dagger_rounds_behind_the_shield_unless_told_not_to():
    """The shipped DAgger was trained with the rounds' executed actions shielded; the
    documented command (no flag) must do the same, and the flag must turn it off."""
    from train.dagger import parse

    assert parse([]).shield_executed is True
    assert parse(["--no-shield-executed"]).shield_executed is False
    assert parse(["--shield-executed"]).shield_executed is True


def test_the_training_script_refuses_a_step_bound_outside_the_action_range(capsys):
    from train.dagger import parse

    assert parse([]).delta_scale == 0.25 and parse(["--delta-scale", "0.1"]).delta_scale == 0.1
    for bad in ("0", "-0.1", "2.5", "nan"):
        with pytest.raises(SystemExit):
            parse(["--delta-scale", bad])
        assert "--delta-scale must be in (0, 2]" in capsys.readouterr().err
    # The same bound where the training is called from code, and the output's two kinds.
    for bad in (0.0, -0.1, 2.5, float("nan")):
        with pytest.raises(ValueError, match=r"delta_scale must be in \(0, 2\]"):
            BcConfig(delta_scale=bad)
    with pytest.raises(ValueError, match="output must be 'delta' or 'absolute'"):
        BcConfig(output="deltas")


def test_pretrained_bundle_is_small_and_loads():
    assert (PRETRAINED / "dagger.npz").stat().st_size < 1_000_000
    env = gym.make("SideBySideFigure8-v0")
    pol = make_policy("dagger", env)
    obs, _ = env.reset(seed=0)
    assert env.action_space.contains(pol.predict(obs)[0])


def test_a_bundle_keeps_the_rejoin_it_was_trained_with(tmp_path):
    """A bundle whose stored formation predates the rejoin fields computes its features with
    the rejoin of then (agents.formation.REJOIN_BEFORE_2026_12_21), not today's defaults; one
    that stores them keeps its own."""
    from agents.formation import REJOIN_BEFORE_2026_12_21, FormationConfig
    from agents.learned.bundle import PolicyBundle, _with_formation_defaults
    from agents.learned.features import FeatureSpec

    stored = PolicyBundle.load(PRETRAINED / "dagger.npz").feature_spec.to_dict()
    assert set(REJOIN_BEFORE_2026_12_21) <= set(stored["formation"])
    old = {**stored, "formation": {
        k: v for k, v in stored["formation"].items() if k not in REJOIN_BEFORE_2026_12_21
    }}
    cfg = FeatureSpec.from_dict(_with_formation_defaults(old)).formation
    assert cfg is not None
    for key, value in REJOIN_BEFORE_2026_12_21.items():
        assert getattr(cfg, key) == value
        assert getattr(FormationConfig(), key) != value  # today's default differs
    mine = {**stored, "formation": {**stored["formation"], "rejoin_turn_rate_radps": 7.0}}
    kept = _with_formation_defaults(mine)
    assert kept["formation"] == mine["formation"]  # nothing filled in
    assert FeatureSpec.from_dict(kept).formation.rejoin_turn_rate_radps == 7.0
    # Through the loader: the shipped bundle saved without the fields loads with the old
    # rejoin.
    import json

    with np.load(PRETRAINED / "dagger.npz") as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays["meta"].tobytes().decode("utf-8"))
    for key in REJOIN_BEFORE_2026_12_21:
        meta["feature_spec"]["formation"].pop(key, None)  # absent from bundles made before
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)
    np.savez(tmp_path / "old.npz", **arrays)
    loaded = PolicyBundle.load(tmp_path / "old.npz").feature_spec.formation
    assert loaded is not None and loaded.rejoin_timer == "free"
    assert loaded.rejoin_turn_rate_radps == 0.0


def test_the_shipped_bundles_compute_their_features_with_their_experts_formation(tmp_path):
    """The shipped BC and DAgger were labelled by the scene expert as it is now: their stored
    formation has every field the loader would otherwise fill in as it was before
    (agents.formation.FORMATION_BEFORE), and equals the formation mpc-adaptive runs with. The
    same bundle saved without those fields loads with each of them off, as it then was."""
    import json

    from agents.formation import FORMATION_BEFORE, FormationConfig
    from agents.learned.bundle import PolicyBundle

    expert = make_policy("mpc-adaptive", gym.make("SideBySide-v0")).supervisor.cfg
    assert expert == FormationConfig()
    for name in ("bc.npz", "dagger.npz"):
        with np.load(PRETRAINED / name) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(arrays["meta"].tobytes().decode("utf-8"))
        assert set(FORMATION_BEFORE) <= set(meta["feature_spec"]["formation"]), name
        assert PolicyBundle.load(PRETRAINED / name).feature_spec.formation == expert, name
        for key in FORMATION_BEFORE:
            meta["feature_spec"]["formation"].pop(key)
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)
        np.savez(tmp_path / name, **arrays)
        old = PolicyBundle.load(tmp_path / name).feature_spec.formation
        assert old is not None
        for key, value in FORMATION_BEFORE.items():
            assert getattr(old, key) == value, (name, key)
        assert old != expert


def test_shipped_dagger_passes_the_obstacles_and_holds_the_formation():
    """The property the README claims for the shipped DAgger (labelled by the scene expert,
    behind its shield): no collision on held-out seeds of the figure-8 with obstacles, the
    formation kept on the side it chose."""
    from eval.common import outcome, rollout

    successes = 0
    for seed in range(100, 106):  # measured: 5 successes, the other in formation 78 %
        ep = rollout("SideBySideFigure8Obstacles-v0", "dagger", seed)
        m = ep.metrics
        assert m["collisions"] == 0 and m["steps"] == 1540, (seed, m["collisions"], m["steps"])
        assert m["in_formation_chosen"] > 0.75
        successes += outcome(ep) == "success"
    assert successes >= 5


def test_the_shield_changes_the_network_only_where_its_command_is_unsafe():
    """The shipped DAgger runs behind the braking shield; shield=None is the bare network. On
    the same observations the two agree exactly wherever the shield passes the command on,
    and where it does not, the shielded one is slower or backs away, never faster."""
    from agents.mpc.shield import ShieldConfig

    env = gym.make("SideBySide-v0")
    shielded = make_policy("dagger", env)
    bare = make_policy("dagger", env, shield=None)
    assert shielded.shield is not None and bare.shield is None
    assert isinstance(shielded.shield.cfg, ShieldConfig)
    obs, _ = env.reset(seed=1002)
    shielded.reset()
    bare.reset()
    changed = 0
    for _ in range(600):
        a, _ = shielded.predict(obs)
        b = bare.bundle.forward(bare.featurizer(obs)).astype(np.float32)
        if shielded.shield.active:
            changed += 1
            assert a[0] < b[0] + 1e-6 or a[0] <= 0.0
        else:
            assert np.array_equal(a, b)
        bare.featurizer.observe_action(a)  # both follow what was really sent
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    assert changed >= 1


def test_rl_script_smoke_and_exported_actor_matches_sb3(tmp_path):
    from stable_baselines3 import PPO

    from agents.learned.rl import FeatureObservation
    from train.rl import Args, main

    out = main(
        Args(
            algo="ppo",
            env_id="SideBySideLine-v0",
            total_timesteps=1024,
            eval_env="SideBySideLine-v0",
            eval_seeds=(100,),
            out=str(tmp_path),
            progress=False,
        )
    )
    run = Path(out["path"])
    for name in ("model.zip", "vecnormalize.npz", "policy.npz", "metrics.json"):
        assert (run / name).exists(), name
    assert list(run.rglob("events.out.tfevents.*"))
    # The pickle-free export acts exactly like SB3's deterministic policy on normalised features.
    model = PPO.load(run / "model.zip", device="cpu")
    stats = np.load(run / "vecnormalize.npz")
    bundle = PolicyBundle.load(run / "policy.npz")
    env = FeatureObservation(gym.make("SideBySideLine-v0"))
    x, _ = env.reset(seed=0)
    for _ in range(20):
        norm = np.clip((x - stats["mean"]) / np.sqrt(stats["var"] + 1e-8), -10, 10).astype(
            np.float32
        )
        sb3_action, _ = model.predict(norm, deterministic=True)
        assert np.allclose(bundle.forward(x), sb3_action, atol=1e-5)
        x, *_ = env.step(sb3_action)


def test_rl_with_subprocess_envs_learns_the_same_policy_as_in_process(tmp_path):
    """``--vec-env subproc`` seeds its sub-envs as make_vec_env does and feeds float32
    rewards as DummyVecEnv does: the same weights, bit for bit."""
    from train.rl import Args, main

    weights = []
    for vec in ("dummy", "subproc"):
        out = main(
            Args(
                algo="ppo",
                env_id="SideBySideLine-v0",
                total_timesteps=512,
                eval_env="SideBySideLine-v0",
                eval_seeds=(100,),
                out=str(tmp_path / vec),
                progress=False,
                vec_env=vec,
            )
        )
        weights.append(PolicyBundle.load(Path(out["path"]) / "policy.npz"))
    a, b = weights
    assert all(np.array_equal(u, v) for u, v in zip(a.weights + a.biases, b.weights + b.biases))
    assert np.array_equal(a.feat_mean, b.feat_mean) and np.array_equal(a.feat_std, b.feat_std)


def test_residual_policy_zero_correction_is_the_base_and_its_bundle_replays_the_wrapper(tmp_path):
    from agents.learned.residual import ResidualAction
    from agents.learned.rl import FeatureObservation
    from train.rl import Args, main

    # A zero correction drives exactly like the base MPC.
    env = ResidualAction(FeatureObservation(gym.make("SideBySideFigure8-v0")), "mpc", 0.2)
    ref_env = gym.make("SideBySideFigure8-v0")
    ref = make_policy("mpc", ref_env)
    env.reset(seed=3)
    ref_obs, _ = ref_env.reset(seed=3)
    for _ in range(60):
        _, _, _, _, info = env.step(np.zeros(2))
        a, _ = ref.predict(ref_obs)
        ref_obs, *_ = ref_env.step(a)
        assert np.allclose(info["applied_action"], a, atol=1e-5)  # float32 round trip
    # A (tiny) residual PPO run; its bundle, loaded by path, applies base + scale * net.
    out = main(
        Args(
            algo="ppo",
            env_id="SideBySideLine-v0",
            total_timesteps=1024,
            eval_env="SideBySideLine-v0",
            eval_seeds=(100,),
            residual="mpc",
            residual_scale=0.3,
            also_env_ids=("SideBySideCircle-v0",),  # sub-env 1 (main checks the order)
            out=str(tmp_path),
            progress=False,
        )
    )
    bundle = PolicyBundle.load(Path(out["path"]) / "policy.npz")
    assert bundle.residual == {"base": "mpc", "scale": 0.3} and bundle.algo == "ppo-residual-mpc"
    line = gym.make("SideBySideLine-v0")
    pol = make_policy(str(Path(out["path"]) / "policy.npz"), line)
    wrapped = ResidualAction(FeatureObservation(gym.make("SideBySideLine-v0")), "mpc", 0.3)
    x, _ = wrapped.reset(seed=5)
    obs, _ = line.reset(seed=5)
    pol.reset()
    for _ in range(40):
        a, _ = pol.predict(obs)
        x, _, _, _, info = wrapped.step(bundle.forward(x))
        assert np.allclose(a, info["applied_action"], atol=1e-6)
        obs, *_ = line.step(a)


def test_rl_hyperparameters_per_env_and_for_residuals():
    from train.rl import hyperparams

    plain = hyperparams("ppo", "SideBySide-v0")
    residual = hyperparams("ppo", "SideBySide-v0", residual=True)
    assert residual["log_std_init"] < plain["log_std_init"]  # a correction explores less
    # Without a residual entry the env's own entry serves.
    assert hyperparams("ppo", "SideBySideLine-v0", residual=True) == hyperparams(
        "ppo", "SideBySideLine-v0"
    )
    with pytest.raises(KeyError, match="no ppo hyperparameters for 'Nope-v0'"):
        hyperparams("ppo", "Nope-v0")


def test_your_own_sb3_model_exports_as_a_bundle_that_acts_like_it(tmp_path):
    """docs/learning.md's recipe: PPO on FeatureObservation(env), export_sb3, make_policy."""
    from stable_baselines3 import PPO

    from agents.learned import FeatureObservation, export_sb3

    env = gym.make("SideBySideLine-v0")
    fenv = FeatureObservation(env)
    model = PPO("MlpPolicy", fenv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(64)
    path = export_sb3(model, env).save(tmp_path / "mine.npz")
    policy = make_policy(str(path), gym.make("SideBySideLine-v0"))
    x, _ = fenv.reset(seed=0)
    policy.reset(0)
    for _ in range(30):
        ours, _ = policy.predict(fenv.last_observation)
        theirs, _ = model.predict(x, deterministic=True)
        np.testing.assert_allclose(ours, theirs, atol=1e-5)
        x, *_ = fenv.step(theirs)
    with pytest.raises(ValueError, match="exports PPO and SAC"):
        export_sb3(object(), env)


@pytest.mark.parametrize(
    "env_id, seed, steps", [("SideBySideDoorway-v0", 1001, 700), ("SideBySideCorridor-v0", 1003, 780)]
)
def test_a_scene_experts_learner_sees_its_decisions_and_a_standalone_featurizer_agrees(
    env_id, seed, steps
):
    """Features of mpc-adaptive's learner (version 3): the formation block is the expert's
    own decision (mode, side, the bearing it regulates to) and a featurizer on its own, fed
    the same observations, gives the same vector bit for bit, through a doorway where the
    expert walks in single file, and down a corridor where it rejoins once the people coming
    the other way (its own tracker's movers) are past."""
    from agents.learned.features import MODES

    env = ExpertLabelWrapper(gym.make(env_id), expert="mpc-adaptive")
    spec = env.feature_spec
    assert spec.version == 3 and spec.formation is not None and spec.tracks == 4
    assert spec.size == 12 + 16 + 12 + 20 + 2 and env.shared_formation
    alone = Featurizer(spec)
    k = 12 + spec.lidar_sectors
    obs, info = env.reset(seed=seed)
    alone.reset()
    modes = set()
    for _ in range(steps):
        f = info["features"]
        assert f.shape == (spec.size,) and np.array_equal(f, alone(obs))
        st = env.expert.stats
        if st.mode not in ("warming-up", "person-lost"):
            onehot = f[k : k + 4]
            assert onehot.sum() == 1.0 and MODES[int(np.argmax(onehot))] == st.formation
            assert f[k + 8] == np.float32(np.cos(st.alpha_d))
            assert f[k + 9] == np.float32(np.sin(st.alpha_d))
            modes.add(st.formation)
        action = info["expert_action"]
        alone.observe_action(action)
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            break
    assert {"side", "single-file"} <= modes  # both kinds of decision were compared


def test_a_learner_sees_the_person_the_expert_coasts_beside_when_the_estimate_is_lost():
    """Version 3: while the person's estimate is lost (SideBySide-v0, seed 1002: the EMTM
    loses them and the expert coasts), the features hold the coasting flag, the time lost over
    reacquire_s, and zeta's error against the predicted person, the one the expert regulates
    to (its own predictor, built apart, gives the same pose bit for bit); that person is where
    the real one is (zeta against the env's truth); a standalone featurizer agrees bit for bit
    over the whole episode; a version-2 featurizer sees nothing there."""

    from accompany_gym.geometry import wrap_angle
    from accompany_gym.interaction import equilibrium, zeta_error, zeta_from_poses

    env = ExpertLabelWrapper(gym.make("SideBySide-v0"), expert="mpc-adaptive")
    spec = env.feature_spec
    assert spec.version == 3 and spec.coasting and spec.size == 12 + 16 + 12 + 20 + 2
    # The wrapper's featurizer reads the expert's own predictor (collection runs it once).
    assert env.shared_lost_person and env.featurizer.lost_person is env.expert.lost_person
    old = FeatureSpec.from_dict({**spec.to_dict(), "version": 2, "coasting": False})
    alone, v2 = Featurizer(spec), Featurizer(old)
    reacquire_s = spec.formation.reacquire_s
    obs, info = env.reset(seed=1002)
    alone.reset()
    v2.reset()
    coasted, rho_err, alpha_err = 0, [], []
    while True:
        f = info["features"]
        assert np.array_equal(f, alone(obs))
        g = v2(obs)
        est = env.featurizer.tracker.last_estimate
        t_s = env.expert.stats.steps * spec.ctrl_dt_s
        if est.valid:
            assert f[-2] == 0.0 and f[-1] == 0.0 and env.featurizer.coasting_person is None
        elif env.expert.stats.coasting:
            coasted += 1
            pred = env.featurizer.coasting_person
            assert pred == env.expert.lost_person.predict(t_s)
            (pose, (v, w)) = pred
            zeta = zeta_from_poses(pose, est.robot_pose_odom, spec.control_point_offset_m)
            eq = equilibrium(spec.rho_d_m, spec.alpha_d_rad, v, w, spec.control_point_offset_m)
            np.testing.assert_allclose(
                f[:3], zeta_error(zeta, (spec.rho_d_m, spec.alpha_d_rad, eq.beta_d)), atol=1e-5
            )
            assert env.expert.stats.u_h == (v, w)
            assert f[3] == np.float32(eq.v_d / spec.max_speed_mps)
            lost = env.featurizer.lost_person.lost_for_s(t_s)
            assert f[-2] == 1.0 and f[-1] == pytest.approx(min(lost / reacquire_s, 1.0), abs=1e-6)
            assert f[9] == 0.0  # the estimate itself stays invalid
            assert not g[:3].any()  # version 2 saw nothing of it
            true = info["zeta"]
            rho_err.append(abs(zeta[0] - true[0]))
            alpha_err.append(abs(wrap_angle(zeta[1] - true[1])))
        else:
            assert not f[:5].any() and f[-2] == 0.0
        action = info["expert_action"]
        alone.observe_action(action)
        v2.observe_action(action)
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            break
    assert coasted > 40  # measured: 52 steps (66 before the shield moved stale scans)
    # Measured: medians 0.014 m and 0.120 rad (the person followed in the LiDAR scan; 0.010 m
    # and 0.064 rad on the episode before the shield moved stale scans; over seeds 1000..1014
    # the alpha median is 0.217 rad, 0.240 before). The straight line from the last estimate is
    # off by ~0.6 m (docs/controllers.md, coasting).
    assert np.median(rho_err) < 0.1 and np.median(alpha_err) < 0.15


def test_track_features_follow_the_bystanders_ground_truth():
    """The track block against the env's truth in a crowd: the nearest track's position (robot
    frame) lies near a real bystander and its velocity matches theirs (robot axes)."""
    import math

    from agents.learned.features import TRACK_RANGE_M

    env = gym.make("SideBySideCrowd-v0")
    u = env.unwrapped
    spec = FeatureSpec.for_env(env, tracks=4)
    assert spec.version == 2 and spec.formation is None and spec.size == 12 + 16 + 20
    feat = Featurizer(spec)
    policy = make_policy("scripted", env)
    obs, _ = env.reset(seed=3)
    feat.reset()
    pos_err, vel_err = [], []
    k = 12 + spec.lidar_sectors
    for step in range(400):
        f = feat(obs)
        if step >= 30 and f[k + 4] == 1.0:  # a track, after the tracker's warm-up
            x, y, yaw = u.world.robot_pose()
            bx, by = f[k] * TRACK_RANGE_M, f[k + 1] * TRACK_RANGE_M
            c, s = math.cos(yaw), math.sin(yaw)
            wx, wy = x + c * bx - s * by, y + s * bx + c * by
            centres = u.world.obstacles.centres[u._bystanders]
            d = np.hypot(centres[:, 0] - wx, centres[:, 1] - wy)
            j = int(np.argmin(d))
            pos_err.append(d[j])
            if d[j] < 0.5:
                vb = u._circle_velocities(u._bystanders)[j]
                vx = (c * vb[0] + s * vb[1]) / spec.max_speed_mps
                vy = (-s * vb[0] + c * vb[1]) / spec.max_speed_mps
                vel_err.append(math.hypot(f[k + 2] - vx, f[k + 3] - vy) * spec.max_speed_mps)
        action, _ = policy.predict(obs)
        feat.observe_action(action)
        obs, _, term, trunc, _ = env.step(action)
        if term or trunc:
            break
    assert len(pos_err) > 200
    assert np.median(pos_err) < 0.2  # measured 0.06 m (seed 3)
    assert len(vel_err) > 150 and np.median(vel_err) < 0.2  # measured 0.06 m/s


class _FullAhead:
    """A network that asks for full speed straight ahead, whatever it sees."""

    def __call__(self, features):
        f = np.asarray(features)
        return np.tile(np.array([1.0, 0.0], np.float32), (len(f), 1)) if f.ndim == 2 else (
            np.array([1.0, 0.0], np.float32)
        )


def test_the_shield_stops_a_network_asking_full_speed_into_a_wall():
    """The doorway, seed 0: the robot beside the person drives at the wall beside the door.
    Behind the shield a network asking for full speed ahead tick after tick stops short of it
    and stays stopped (the braking path starts from the odometry's speed: from the last
    command, at a standstill full speed was taken as the speed reached, every slower candidate
    looked out of reach, and the robot crept into the wall, a contact of its own at step 259)."""
    env = gym.make("SideBySideDoorway-v0")
    pol = make_policy("dagger", env)
    pol.bundle.forward = _FullAhead()
    obs, _ = env.reset(seed=0)
    pol.reset()
    braked = 0
    for _ in range(900):
        a, _ = pol.predict(obs)
        braked += pol.shield.active
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    assert not info["collision"], info.get("collision_with")
    assert braked > 100 and a[0] == 0.0  # it had to hold the robot, and held it
    assert info["person_lost"]  # (the person walked on through the door)


def test_collection_can_execute_the_actions_the_shielded_learner_would_send():
    """ExpertLabelWrapper(shield_executed=True) puts every executed action through the same
    shield as LearnedPolicy: the same network's actions, shielded in the collection worker,
    are bit for bit those the shipped policy sends on the same episode."""
    from agents.learned.collect import ExpertLabelWrapper

    class Sent(gym.Wrapper):
        def __init__(self, env):
            super().__init__(env)
            self.sent = []

        def step(self, action):
            self.sent.append(np.array(action, np.float32))
            return self.env.step(action)

    inner = Sent(gym.make("SideBySideFigure8Obstacles-v0"))
    labelled = ExpertLabelWrapper(inner, "mpc-adaptive", slim_info=True, shield_executed=True)
    env = gym.make("SideBySideFigure8Obstacles-v0")
    pol = make_policy("dagger", env)
    pol.bundle.forward = _FullAhead()
    obs, _ = env.reset(seed=0)
    pol.reset()
    labelled.reset(seed=0)
    mine = []
    for _ in range(150):
        a, _ = pol.predict(obs)
        mine.append(a)
        obs, _, term, trunc, _ = env.step(a)
        _, _, term2, trunc2, _ = labelled.step(np.array([1.0, 0.0], np.float32))
        assert (term, trunc) == (term2, trunc2)
        if term or trunc:
            break
    assert len(mine) > 100
    assert np.array_equal(np.array(mine), np.array(inner.sent))
    assert labelled.executed_shield.shield.activations > 0
