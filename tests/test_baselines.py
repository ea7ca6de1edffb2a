"""The field's baselines (agents/baselines.py): the arc rollout against integration, the
outline of a cluster, DWA's choice against a brute-force search, and closed-loop behaviour
(holding the slot, going round an obstacle, reproducibility)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import accompany_gym  # noqa: F401
from accompany_gym.config_base import ConfigError
from agents import make_policy
from agents.baselines import (
    BaselineConfig,
    DwaConfig,
    DwaPolicy,
    NavgroundBaseline,
    Perceived,
    arc_rollout,
    outline,
)


def test_arc_rollout_matches_integrating_the_unicycle():
    v = np.array([0.0, 0.8, 1.2, 1.0, 0.5])
    w = np.array([0.0, 0.0, 1.5, -2.0, 1e-8])
    times = np.array([0.1, 0.5, 1.5])
    x, y = arc_rollout(v, w, times)
    h = 1e-4  # midpoint rule, independent of the closed form
    for i in range(len(v)):
        px = py = th = 0.0
        t = 0.0
        for j, t_end in enumerate(times):
            while t < t_end - 1e-12:
                mid = th + 0.5 * w[i] * h
                px += v[i] * math.cos(mid) * h
                py += v[i] * math.sin(mid) * h
                th += w[i] * h
                t += h
            assert x[i, j] == pytest.approx(px, abs=1e-6)
            assert y[i, j] == pytest.approx(py, abs=1e-6)


def test_outline_keeps_the_front_and_splits_long_walls():
    # A disc of radius 0.3 seen from the origin: its arc's nearest return is in the outline.
    ang = np.linspace(-0.25, 0.25, 9)
    centre = np.array([2.0, 0.0])
    pts = centre - 0.3 * np.column_stack([np.cos(4 * ang), np.sin(4 * ang)])
    (poly,) = outline(pts, 1.0)
    nearest = pts[np.argmin(np.hypot(pts[:, 0], pts[:, 1]))]
    assert any(np.allclose(p, nearest) for p in poly)
    assert np.allclose(poly[0], pts[0]) and np.allclose(poly[-1], pts[-1])
    # A straight 3.05 m wall sampled every 0.05 m: chunks of at most 1 m, 4 of them.
    wall = np.column_stack([np.full(62, 1.5), np.linspace(-1.5, 1.55, 62)])
    parts = outline(wall, 1.0)
    assert len(parts) == 4
    assert all(math.hypot(*(p[-1] - p[0])) <= 1.0 + 1e-9 for p in parts)
    assert outline(np.zeros((0, 2)), 1.0) == []


def _dwa() -> DwaPolicy:
    return make_policy("dwa", "SideBySideLine-v0")  # type: ignore[return-value]


def _scene(points: np.ndarray, moving=(), twist=(1.0, 0.0)) -> Perceived:
    person = (0.2, -1.0, 0.0)  # the person to the robot's right, both facing +x
    slot = (0.0, 0.0, 0.0)
    return Perceived(
        person=person,
        person_velocity=(1.0, 0.0),
        slot=slot,
        slot_velocity=(1.0, 0.0),
        static_points=np.asarray(points, dtype=np.float64).reshape(-1, 2),
        static_clusters=[np.asarray(points, dtype=np.float64).reshape(-1, 2)] if len(points) else [],
        moving=list(moving),
        twist=twist,
    )


def _brute_force_cost(p: DwaPolicy, scene: Perceived, v: float, w: float) -> float:
    """One candidate's cost by plain loops (Euler-free: the arc in closed form per time)."""
    c = p.dwa
    px, py, pyaw = scene.person
    v_h, w_h = scene.person_velocity
    slot_d, clear = [], math.inf
    for t in p.times:
        if abs(w) < 1e-6:
            x, y = v * t, 0.5 * v * w * t * t
        else:
            x, y = v * math.sin(w * t) / w, v * (1 - math.cos(w * t)) / w
        hx, hy = px + v_h * t, py  # w_h = 0 in these scenes
        sx, sy = hx + (scene.slot[0] - px), hy + (scene.slot[1] - py)
        slot_d.append(math.hypot(x - sx, y - sy))
        for qx, qy in scene.static_points:
            clear = min(clear, math.hypot(x - qx, y - qy) - p.r_robot)
        clear = min(clear, math.hypot(x - hx, y - hy) - p.r_robot - p.r_person)
        for mx, my, mvx, mvy, mr in scene.moving:
            clear = min(clear, math.hypot(x - mx - mvx * t, y - my - mvy * t) - p.r_robot - mr)
    margin = p.cfg.safety_margin_m
    if clear <= margin or v > math.sqrt(2 * p.a_max * max(clear - margin, 0.0)):
        return math.inf
    clear_cost = 1 / max(min(clear, c.clearance_cap_m), 1e-3) - 1 / c.clearance_cap_m
    speed = math.hypot(*scene.slot_velocity)
    return c.weight_slot * float(np.mean(slot_d)) + c.weight_speed * abs(v - speed) + (
        c.weight_clearance * clear_cost
    )


@pytest.mark.parametrize(
    "points, moving",
    [
        (np.zeros((0, 2)), ()),
        (np.array([[1.2, 0.0], [1.2, 0.1], [1.2, -0.1], [1.25, 0.2]]), ()),
        (np.array([[0.9, 0.4], [3.0, -0.5]]), ((1.5, 0.8, 0.0, -1.0, 0.25),)),
    ],
)
def test_dwa_costs_and_choice_equal_a_brute_force_search(points, moving):
    p = _dwa()
    scene = _scene(points, moving)
    v, w = p.candidates(scene.twist)
    cost = p.costs(scene, v, w)
    brute = np.array([_brute_force_cost(p, scene, float(a), float(b)) for a, b in zip(v, w)])
    assert np.array_equal(np.isinf(cost), np.isinf(brute))
    fin = np.isfinite(cost)
    np.testing.assert_allclose(cost[fin], brute[fin], rtol=1e-9, atol=1e-12)
    k = int(np.argmin(brute))
    assert p.command(scene) == (float(v[k]), float(w[k]))


def test_dwa_window_respects_the_acceleration_limits_and_brakes_at_a_wall():
    p = _dwa()
    v, w = p.candidates((1.0, 0.5))
    reach_v = p.a_max * p.dt * p.dwa.window_steps
    reach_w = p.alpha_max * p.dt * p.dwa.window_steps
    assert v.min() >= 1.0 - reach_v - 1e-12 and v.max() <= 1.0 + reach_v + 1e-12
    assert w.min() >= 0.5 - reach_w - 1e-12 and w.max() <= 0.5 + reach_w + 1e-12
    assert v.min() >= 0.0 and v.max() <= p.v_max
    # A wall right ahead, closer than the robot can stop from 1 m/s: nothing admissible,
    # it brakes at the limit.
    wall = np.column_stack([np.full(21, 0.3), np.linspace(-1.0, 1.0, 21)])
    v_cmd, w_cmd = p.command(_scene(wall))
    assert v_cmd == pytest.approx(1.0 - p.a_max * p.dt) and w_cmd == 0.0


def _episode(name: str, env_id: str, seed: int, **kwargs) -> tuple[list[dict], list[np.ndarray]]:
    env = gym.make(env_id, **kwargs)
    policy = make_policy(name, env)
    obs, info = env.reset(seed=seed)
    policy.reset(seed)
    infos, actions = [], []
    while True:
        a, _ = policy.predict(obs)
        actions.append(a)
        obs, _, term, trunc, info = env.step(a)
        infos.append(info)
        if term or trunc:
            return infos, actions


@pytest.mark.parametrize("name", ["orca", "social-force", "dwa"])
def test_baselines_hold_the_slot_on_a_straight_walk_and_reproduce(name):
    infos, actions = _episode(name, "SideBySideLine-v0", 3)
    assert not any(i["collision"] or i["person_lost"] for i in infos)
    late = infos[len(infos) // 3 :]
    rho_err = np.array([abs(i["zeta_error"][0]) for i in late])
    alpha_err = np.array([abs(i["zeta_error"][1]) for i in late])
    # Social force is repelled by the person: it holds the side, farther out.
    assert np.median(rho_err) < (0.3 if name == "social-force" else 0.1)
    assert np.median(alpha_err) < 0.2
    _, again = _episode(name, "SideBySideLine-v0", 3)
    assert all(np.array_equal(a, b) for a, b in zip(actions, again)) and len(actions) == len(again)


@pytest.mark.parametrize("name", ["orca", "dwa"])
def test_baselines_go_round_an_obstacle_in_the_robots_way(name):
    # The robot walks at y = +1 beside the person (y = 0); a disc sits on its line.
    infos, _ = _episode(
        name, "SideBySideLine-v0", 0, scenario={"obstacles": {"circles_world": [(6.0, 1.0, 0.3)]}}
    )
    assert not any(i["collision"] for i in infos)
    assert min(i["min_obstacle_distance_m"] for i in infos) < 0.6  # it passed it, near
    assert not any(i["person_lost"] for i in infos)
    assert infos[-1]["person_pose"][0] > 8.0  # and kept walking with the person


def test_baseline_configs_and_names():
    with pytest.raises(ConfigError, match="slot_gain_per_s"):
        BaselineConfig(slot_gain_per_s=0.0)
    with pytest.raises(ConfigError, match="num_w"):
        DwaConfig(num_w=1)
    with pytest.raises(ValueError, match="ORCA"):
        NavgroundBaseline.for_env(gym.make("SideBySideLine-v0"), behavior="HL")
    env = gym.make("SideBySide-v0")
    obs, _ = env.reset(seed=0)
    for name in ("orca", "social-force", "dwa"):
        p = make_policy(name, env)
        assert p.policy_name == name
        a, state = p.predict(obs, None, np.array([True]), True)
        assert env.action_space.contains(a) and state is None
