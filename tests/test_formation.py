"""The adaptive formation (agents/formation.py): the supervisor's decisions on hand-made
sequences, the metrics that judge them, and the expert with it in closed loop."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import accompany_gym  # noqa: F401
from accompany_gym.config_base import ConfigError
from accompany_gym.metrics import EpisodeLog, episode_metrics
from agents import make_policy
from agents.formation import FormationConfig, FormationSupervisor

DT = 1 / 30
HALF_PI = math.pi / 2


def _sup(**kw) -> FormationSupervisor:
    return FormationSupervisor(FormationConfig(**kw), 1.0, HALF_PI, DT)


def test_walking_beside_keeps_the_side():
    s = _sup()
    for _ in range(300):
        d = s.update((1.0, HALF_PI + 0.2, 0.0), (1.0, 0.3))
    assert (d.mode, d.alpha_d_rad, d.hold) == ("side", HALF_PI, False)
    assert s.switches == 0 and s.events == []


def test_behind_the_person_never_switches_sides():
    s = _sup()
    for alpha in np.linspace(HALF_PI, math.pi, 60).tolist() + [-math.pi + 0.1] * 30:
        d = s.update((1.0, alpha, 0.0), (1.0, 0.0))
    assert d.alpha_d_rad == HALF_PI and s.switches == 0


def test_on_the_other_side_it_takes_that_side():
    s = _sup()
    d = s.update((1.0, -HALF_PI + 0.3, 0.0), (1.0, 0.0))
    assert d.alpha_d_rad == -HALF_PI and s.switches == 1
    assert s.events == [(1, "switch", -HALF_PI)]


def test_a_pivot_holds_then_goes_on_on_the_nearer_side():
    s = _sup()
    for _ in range(10):
        s.update((1.0, HALF_PI, 0.0), (0.3, 0.0))
    # The person turns about on the spot; the robot stands, so its bearing sweeps by -pi.
    n = round(math.pi / 3.0 / DT)
    holds = []
    for k in range(n):
        alpha = HALF_PI - 3.0 * DT * (k + 1)
        d = s.update((1.0, alpha, 0.0), (0.3, 3.0))
        holds.append(d.hold)
        assert d.mode == "pivot" and d.alpha_d_rad == HALF_PI  # no side while it turns
    assert all(holds)
    d = s.update((1.0, -HALF_PI, 0.0), (0.3, 0.0))  # the turn is over
    assert (d.mode, d.alpha_d_rad, d.hold) == ("side", -HALF_PI, False)
    assert [e[1] for e in s.events] == ["pivot", "switch", "side"]


def test_pivot_outside_the_hold_band_closes_in():
    s = _sup()
    d = s.update((2.0, HALF_PI, 0.0), (0.2, 2.0))
    assert d.mode == "pivot" and not d.hold  # 1 m too far: it walks to the slot


def test_standstill_after_the_timer_and_walking_on():
    s = _sup()
    k_stop = math.ceil(FormationConfig().stop_after_s / DT - 1e-9)
    modes = [s.update((1.05, HALF_PI, 0.0), (0.05, 0.0)).mode for _ in range(k_stop + 5)]
    assert modes[k_stop - 2] == "side" and modes[k_stop - 1] == "standstill"
    # Between the stop and walk thresholds it stays; above the walk speed it walks on.
    assert s.update((1.0, HALF_PI, 0.0), (0.25, 0.0)).mode == "standstill"
    d = s.update((1.0, HALF_PI, 0.0), (0.5, 0.0))
    assert d.mode == "side" and s.mode == "side"


def test_supervisor_config_errors():
    with pytest.raises(ConfigError, match="walk_speed_mps"):
        FormationConfig(stop_speed_mps=0.5, walk_speed_mps=0.3)
    with pytest.raises(ConfigError, match="hold_band_m"):
        FormationConfig(hold_band_m=0.0)
    with pytest.raises(ConfigError, match="alpha_d_rad"):
        FormationSupervisor(FormationConfig(), 1.0, 0.0, DT)


def test_decision_metrics_from_a_hand_made_log():
    log = EpisodeLog()
    info = {
        "t_s": 0.0, "zeta_desired": np.array([1.0, HALF_PI, 0.0]), "robot_velocity": np.zeros(2),
        "person_velocity": np.zeros(2), "u_desired": np.zeros(2), "robot_pose": np.zeros(3),
        "person_pose": np.zeros(3), "min_obstacle_distance_m": 1.0, "person_distance_m": 0.5,
        "collision": False, "in_formation": True,
    }
    alphas = [HALF_PI + 0.1, HALF_PI - 0.1, 0.0, -HALF_PI + 0.2]
    chosen = [HALF_PI, HALF_PI, HALF_PI, -HALF_PI]
    modes = ["side", "side", "pivot", "side"]
    for a, c, m in zip(alphas, chosen, modes):
        log.record_decision(c, m)
        log.append({**info, "zeta": np.array([1.0, a, 0.0])})
    m = episode_metrics(log, 1.0, HALF_PI)
    assert m["rmse_alpha_chosen_rad"] == pytest.approx(math.sqrt((0.01 + 0.01 + 0.04) / 3))
    assert m["side_switches"] == 1.0 and m["holding_fraction"] == 0.25
    bare = EpisodeLog()
    bare.append({**info, "zeta": np.array([1.0, 0.0, 0.0])})
    assert math.isnan(episode_metrics(bare, 1.0, HALF_PI)["rmse_alpha_chosen_rad"])


def _run(name: str, env_id: str, seed: int):
    from eval.common import rollout

    return rollout(env_id, name, seed)


def test_the_adaptive_expert_switches_sides_on_reversals_instead_of_running_round():
    fixed = _run("mpc-ltv", "SideBySideTurns-v0", 0)
    adaptive = _run("mpc-adaptive", "SideBySideTurns-v0", 0)
    assert not fixed.terminated and not adaptive.terminated
    # It keeps farther from the person than the fixed side does (0.19 m, surface to surface).
    assert adaptive.metrics["min_person_distance_m"] > 0.25
    assert adaptive.metrics["min_person_distance_m"] > fixed.metrics["min_person_distance_m"]
    assert fixed.metrics["side_switches"] == 0
    assert adaptive.metrics["side_switches"] == 2  # two reversals in the walk
    # Against the side it chose, outside the pivots it stood through.
    assert adaptive.metrics["rmse_alpha_chosen_rad"] <= 0.15
    assert adaptive.metrics["rmse_alpha_chosen_rad"] < 0.5 * fixed.metrics["rmse_alpha_chosen_rad"]
    assert 0.0 < adaptive.metrics["holding_fraction"] < 0.15
    # For a fixed side, the in-formation share against the chosen side is the env's own.
    assert fixed.metrics["in_formation_chosen"] == fixed.metrics["in_formation"]
    assert adaptive.metrics["in_formation_chosen"] > adaptive.metrics["in_formation"] + 0.2
    path = lambda ep: float(np.sum(np.hypot(*np.diff(ep.log.arrays()["robot_pose"][:, :2], axis=0).T)))  # noqa: E731
    assert path(adaptive) < path(fixed) - 2.0  # it does not run round the person


def test_the_adaptive_expert_stands_beside_a_standing_person():
    env = gym.make("SideBySideStopAndGo-v0")
    policy = make_policy("mpc-adaptive", env)
    obs, _ = env.reset(seed=0)
    policy.reset(0)
    speeds, modes = [], []
    while True:
        a, _ = policy.predict(obs)
        obs, _, term, trunc, info = env.step(a)
        speeds.append(float(info["robot_velocity"][0]))
        modes.append(policy.stats.formation)
        assert not info["collision"]
        if term or trunc:
            break
    modes_a = np.array(modes)
    standing = np.flatnonzero(modes_a == "standstill")
    assert len(standing) > 60  # three 3 s stands, each after the 0.5 s timer
    # Half a second into a stand, it has stopped.
    late = [k for k in standing if k - 15 in set(standing.tolist())]
    assert max(abs(speeds[k]) for k in late) < 0.05
    assert not term
