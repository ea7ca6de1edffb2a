"""The expert taking over from a learner that is losing the person (agents/learned/takeover.py):
the gate's decisions against a hand-written sequence, its refusals, and a collection whose
executed actions are checked against the gate replayed on its own rows."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import accompany_gym  # noqa: F401
from accompany_gym.config_base import ConfigError
from agents import make_policy
from agents.learned.collect import collect, collect_single
from agents.learned.features import FeatureSpec
from agents.learned.takeover import E_RHO, VALID, TakeoverConfig, TakeoverGate


def _spec(coasting: bool = False) -> FeatureSpec:
    env = gym.make("SideBySide-v0")
    if not coasting:
        return FeatureSpec.for_env(env)
    return FeatureSpec.for_expert(env, make_policy("mpc-adaptive", env))


def _rows(spec: FeatureSpec, rho: list[float], valid: list[float]) -> np.ndarray:
    f = np.zeros((len(rho), spec.size), np.float32)
    f[:, E_RHO] = np.asarray(rho) - spec.rho_d_m
    f[:, VALID] = valid
    return f


def test_the_gate_takes_over_beyond_its_distance_and_hands_back_after_the_hold():
    spec = _spec()
    cfg = TakeoverConfig(takeover_rho_m=2.0, handback_rho_m=1.3, handback_hold_s=0.1)
    hold_steps = int(np.ceil(0.1 / spec.ctrl_dt_s - 1e-9))  # 3 steps at 30 Hz
    assert hold_steps == 3
    rho = [1.0, 1.9, 2.0, 2.1, 2.5, 1.9, 1.2, 1.2, 1.4, 1.2, 1.2, 1.2, 1.0, 2.01]
    # 2.0 is not beyond; 2.1 takes over; 1.4 breaks the calm; the third step within hands back.
    want = [0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 1]
    gate = TakeoverGate(cfg, spec)
    got = [bool(gate(row[None])[0]) for row in _rows(spec, rho, [1.0] * len(rho))]
    assert got == [bool(w) for w in want]
    assert gate.takeovers.tolist() == [2]


def test_the_gate_ignores_an_unknown_person_and_restarts_with_each_episode():
    spec = _spec()
    gate = TakeoverGate(TakeoverConfig(), spec, n=2)
    # Sub-env 0 has no estimate (its e_zeta is meaningless), sub-env 1 is far behind.
    f = _rows(spec, [3.0, 3.0], [0.0, 1.0])
    assert gate(f).tolist() == [False, True]
    gate.reset(np.array([False, True]))  # sub-env 1 starts a new episode: the learner drives
    assert gate(_rows(spec, [1.0, 1.0], [1.0, 1.0])).tolist() == [False, False]


def test_the_gate_reads_the_coasting_flag_of_a_scene_learners_features():
    spec = _spec(coasting=True)
    gate = TakeoverGate(TakeoverConfig(), spec)
    f = _rows(spec, [3.0], [0.0])
    assert not gate(f)[0]  # lost and not predicted
    f[0, spec.size - 2] = 1.0  # the person predicted beside where they walk
    assert gate(f)[0]


def test_a_takeover_that_cannot_hand_back_is_refused_with_what_is_allowed():
    with pytest.raises(ConfigError, match="handback_rho_m < takeover_rho_m"):
        TakeoverConfig(takeover_rho_m=1.2)
    with pytest.raises(ConfigError, match="handback_hold_s must be >= 0"):
        TakeoverConfig(handback_hold_s=-1.0)
    with pytest.raises(ConfigError, match="must exceed the formation's rho_d_m"):
        TakeoverGate(TakeoverConfig(takeover_rho_m=1.5, handback_rho_m=0.9), _spec())


def test_the_training_script_takes_the_takeover_distance_and_refuses_a_bad_one(capsys):
    from train.dagger import parse

    assert parse([]).takeover_rho_m is None  # the recipe as before unless asked
    assert parse(["--takeover-rho-m", "2.5"]).takeover_rho_m == 2.5
    with pytest.raises(SystemExit):
        parse(["--takeover-rho-m", "1.0"])
    assert "--takeover-rho-m" in capsys.readouterr().err


def _standing(f: np.ndarray) -> np.ndarray:
    """A learner that stands: the person walks away from it."""
    return np.zeros((len(f), 2), np.float32)


def test_in_a_collection_the_expert_drives_exactly_where_the_gate_says():
    """A standing learner loses the person (the rows without the takeover end in a few
    seconds); with the takeover the scene expert catches up, hands back, and the learner
    falls behind again. The executed action of each row (the next
    row's previous action) is the expert's label where the gate, replayed on the rows'
    features, says the expert drives, and the learner's elsewhere."""
    cfg = TakeoverConfig(takeover_rho_m=1.8, handback_rho_m=1.3, handback_hold_s=0.5)
    d = collect_single(
        "SideBySideLine-v0", 600, 3, learner=_standing, beta=0.0, expert="mpc-adaptive",
        takeover=cfg,
    )
    assert len(np.unique(d.episode)) == 1  # the person kept: one episode, no reset
    spec = _spec(coasting=True)
    replay = TakeoverGate(cfg, spec)
    drives = np.array([replay(row[None])[0] for row in d.features])
    assert replay.takeovers[0] >= 2  # taken over, handed back, taken over again
    assert 30 < drives.sum() < len(d) - 30
    assert d.meta["takeover_steps"] == int(drives.sum())
    executed = d.features[1:, 7:9]  # prev_action: the action applied at the row before
    np.testing.assert_array_equal(executed[drives[:-1]], np.clip(d.actions[:-1][drives[:-1]], -1, 1))
    assert np.all(executed[~drives[:-1]] == 0.0)
    # Without the takeover the standing learner loses the person within 4 s, again and again.
    plain = collect_single(
        "SideBySideLine-v0", 600, 3, learner=_standing, beta=0.0, expert="mpc-adaptive"
    )
    assert np.bincount(plain.episode).max() < 150


def test_a_pool_collection_with_the_takeover_gives_its_parts_rows():
    cfg = TakeoverConfig(takeover_rho_m=1.8)
    pooled = collect(
        ["SideBySideLine-v0"], 2, 200, 5, learner=_standing, beta=0.0, expert="mpc-bd",
        vectorization="pool", progress=False, takeover=cfg,
    )
    parts = [
        collect_single("SideBySideLine-v0", 200, 5 + 7919 * i, _standing, 0.0, "mpc-bd", takeover=cfg)
        for i in range(2)
    ]
    assert np.array_equal(pooled.actions, np.concatenate([p.actions for p in parts]))
    assert pooled.meta["takeover"] == cfg.to_dict()
    assert pooled.meta["takeover_steps"] == sum(p.meta["takeover_steps"] for p in parts) > 0


def _episode(policy, seed: int, record=None):
    env = gym.make("SideBySide-v0")
    obs, _ = env.reset(seed=seed)
    policy.reset(seed)
    actions = []
    while True:
        a, _ = policy.predict(obs)
        if record is not None:
            record(policy, a)
        actions.append(np.asarray(a).copy())
        obs, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            return np.array(actions)


def test_a_takeover_policy_that_never_takes_over_is_its_learner_bit_for_bit():
    env = gym.make("SideBySide-v0")
    never = TakeoverConfig(takeover_rho_m=99.0, handback_rho_m=98.0)
    p = make_policy("dagger-takeover", env, takeover=never)
    with_expert = _episode(p, 1001)
    alone = _episode(make_policy("dagger", env), 1001)
    assert p.stats.expert_steps == 0 and p.stats.takeovers == 0
    np.testing.assert_array_equal(with_expert, alone)


def test_the_takeover_policy_drives_as_its_gate_says_and_tells_each_the_action_applied():
    """Seed 1001 of SideBySide-v0: the shipped DAgger falls beyond 2 m once. The gate is
    replayed on the learner's recorded features; where it says so the action is the expert's
    (an independent copy fed the same observations and the actions applied), and the
    learner's previous-action feature is always the action applied the step before."""
    from agents.learned.bundle import PREV_ACTION

    env = gym.make("SideBySide-v0")
    p = make_policy("dagger-takeover", env)
    rows: list[tuple[np.ndarray, bool]] = []
    _ = _episode(p, 1001, lambda pol, a: rows.append((pol.learner.last_features.copy(),
                                                       pol.stats.expert_driving)))
    assert p.stats.takeovers >= 1 and 0 < p.stats.expert_steps < p.stats.steps
    replay = TakeoverGate(TakeoverConfig(), p.learner.featurizer.spec)
    want = [bool(replay(f[None])[0]) for f, _ in rows]
    assert want == [d for _, d in rows]

    # The executed actions against an independent expert told the same actions.
    env2 = gym.make("SideBySide-v0")
    copy = make_policy("mpc-adaptive", env2)
    actions = _episode(p, 1001)
    obs, _ = env2.reset(seed=1001)
    copy.reset(1001)
    for k, a in enumerate(actions):
        a_copy, _ = copy.predict(obs)
        if want[k]:
            np.testing.assert_array_equal(a, a_copy)
        else:
            copy.observe_action(a)
        if k > 0:
            np.testing.assert_allclose(rows[k][0][PREV_ACTION], np.clip(actions[k - 1], -1, 1))
        obs, *_ = env2.step(a)


def test_a_takeover_policy_needs_a_learner_whose_features_the_gate_reads():
    from agents.learned.takeover import TakeoverPolicy

    env = gym.make("SideBySide-v0")
    with pytest.raises(TypeError, match="needs a learned policy"):
        TakeoverPolicy(make_policy("pid", env), make_policy("mpc-adaptive", env))


def test_the_takeover_policy_passes_a_robots_solver_time_cap_on_to_its_expert():
    env = gym.make("SideBySide-v0")
    assert make_policy("dagger-takeover", env).expert.cfg.time_limit_s == 0.0
    p = make_policy("dagger-takeover", env, solver_time_limit_s=0.004)
    assert p.expert.cfg.time_limit_s == 0.004 and p.policy_name == "dagger-takeover"
