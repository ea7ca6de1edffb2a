"""The adaptive formation (agents/formation.py): the supervisor's decisions on hand-made
sequences, the metrics that judge them, and the expert with it in closed loop."""

from __future__ import annotations

import itertools
import math

import gymnasium as gym
import numpy as np
import pytest

import accompany_gym  # noqa: F401
from accompany_gym.config_base import ConfigError
from accompany_gym.geometry import wrap_angle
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


def test_on_the_other_side_it_takes_that_side_and_keeps_it():
    s = _sup()
    d = s.update((1.0, -HALF_PI + 0.3, 0.0), (1.0, 0.0))
    assert d.alpha_d_rad == -HALF_PI and s.switches == 1
    assert s.events == [(1, "switch", -HALF_PI)]
    # Back on the first side at once: kept for side_hold_s, then switched back.
    for k in range(s.hold_side_steps):
        d = s.update((1.0, HALF_PI, 0.0), (1.0, 0.0))
        assert d.alpha_d_rad == (HALF_PI if k + 1 == s.hold_side_steps else -HALF_PI)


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
        # A pivot once the turn has lasted pivot_after_s (a swerve is none); no side then.
        assert d.mode == ("pivot" if k + 1 >= s.pivot_steps else "side")
        assert d.alpha_d_rad == HALF_PI
    assert s.pivot_steps == 6 and all(holds[s.pivot_steps - 1 :])
    d = s.update((1.0, -HALF_PI, 0.0), (0.3, 0.0))  # the turn is over
    assert (d.mode, d.alpha_d_rad, d.hold) == ("side", -HALF_PI, False)
    assert [e[1] for e in s.events] == ["pivot", "switch", "side"]


def test_pivot_outside_the_hold_band_closes_in():
    s = _sup()
    for _ in range(s.pivot_steps):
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
    with pytest.raises(ConfigError, match="rejoin_timer is one of fits, free; got 'soon'"):
        FormationConfig(rejoin_timer="soon")
    for name in (
        "rejoin_follow_distance_m", "rejoin_turn_rate_radps", "rejoin_follow_gain_per_s",
        "rejoin_movers_s", "mover_min_speed_mps", "rejoin_step_out_m",
    ):
        with pytest.raises(ConfigError, match=name):
            FormationConfig(**{name: -1.0})
    # 0 turns the movers check off: no tracker is asked for.
    assert FormationConfig().uses_movers and not FormationConfig(rejoin_movers_s=0.0).uses_movers
    assert FormationSupervisor(FormationConfig(rejoin_movers_s=0.0), 1.0, HALF_PI, DT).mover_times_s is None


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
    # For a fixed side, the in-formation share against the chosen side is the env's own, and
    # so is the success; the adaptive one succeeds on the side it chose, not on the first one.
    from accompany_gym.metrics import episode_outcome
    from eval.common import outcome

    assert fixed.metrics["in_formation_chosen"] == fixed.metrics["in_formation"]
    assert outcome(fixed) == episode_outcome(fixed.log) == "success"
    assert outcome(adaptive) == "success" and episode_outcome(adaptive.log) == "timeout"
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


def _brute_distance(points, a, b, n=4001):
    ts = np.linspace(0.0, 1.0, n)
    seg = np.column_stack([a[0] + ts * (b[0] - a[0]), a[1] + ts * (b[1] - a[1])])
    return float(np.hypot(seg[:, None, 0] - points[None, :, 0], seg[:, None, 1] - points[None, :, 1]).min())


def test_slot_fits_and_segment_clear_match_dense_sampling():
    from agents.formation import segment_clear, slot_fits

    rng = np.random.default_rng(7)
    person, u_h, times = (0.5, -0.3, 0.4), (1.0, 0.6), np.array([0.0, 0.5, 1.0, 1.5])
    checked = 0
    for _ in range(300):
        pts = rng.uniform(-2.5, 3.5, size=(5, 2))
        # Independently: the person walks the arc of the walk model, the slot rides along;
        # the smallest distance by sampling each segment densely.
        nearest = math.inf
        for t in times:
            th = person[2] + u_h[1] * t
            hx = person[0] + u_h[0] / u_h[1] * (math.sin(th) - math.sin(person[2]))
            hy = person[1] - u_h[0] / u_h[1] * (math.cos(th) - math.cos(person[2]))
            sx, sy = hx + math.cos(th + HALF_PI), hy + math.sin(th + HALF_PI)
            nearest = min(nearest, _brute_distance(pts, (hx, hy), (sx, sy)))
        if abs(nearest - 0.35) > 2e-3:  # sampling resolves the distance to < 1 mm
            checked += 1
            assert slot_fits(pts, person, u_h, 1.0, HALF_PI, 0.35, times) == (nearest > 0.35)
        a, b = tuple(pts[0]), tuple(pts[1])
        dist = _brute_distance(pts[2:], a, b)
        if abs(dist - 0.3) > 2e-3:
            assert segment_clear(pts[2:], a, b, 0.3) == (dist > 0.3)
    assert checked > 250
    assert slot_fits(np.zeros((0, 2)), person, u_h, 1.0, HALF_PI, 0.35, times)
    assert segment_clear(np.zeros((0, 2)), (0.0, 0.0), (1.0, 0.0), 0.3)


def test_a_wall_beside_switches_sides_and_one_across_makes_single_file():
    s = _sup()
    person = (0.0, -1.0, 0.0)  # the robot at the origin, on the person's left
    # A wall along the person's left 0.6 m away (through the slot): the right side is free.
    wall_left = np.column_stack([np.linspace(-2, 4, 61), np.full(61, -0.4)])
    d = s.update((1.0, HALF_PI, 0.0), (1.0, 0.0), wall_left, person)
    assert d.mode == "side" and d.alpha_d_rad == -HALF_PI
    # Walls on both sides 0.6 m from the person: neither fits, single file behind.
    s = _sup()
    both = np.vstack([wall_left, np.column_stack([np.linspace(-2, 4, 61), np.full(61, -1.6)])])
    for k in range(s.blocked_steps):  # blocked for blocked_after_s (a passer-by is not)
        d = s.update((1.0, HALF_PI, 0.0), (1.0, 0.0), both, person)
        assert d.mode == ("single-file" if k + 1 == s.blocked_steps else "side")
    assert (d.mode, d.alpha_d_rad, d.hold) == ("single-file", math.pi, False)
    assert s.switches == 0
    # The walls end: a side that fits and can be reached for rejoin_after_s rejoins.
    for k in range(s.rejoin_steps):
        d = s.update((1.0, math.pi, 0.0), (1.0, 0.0), np.zeros((0, 2)), person)
        assert d.mode == ("side" if k + 1 == s.rejoin_steps else "single-file")
    assert d.alpha_d_rad == HALF_PI and s.switches == 0  # a rejoin is no side switch


def test_single_file_does_not_rejoin_through_a_wall():
    s = _sup()
    person = (2.0, -1.0, 0.0)
    both = np.vstack([
        np.column_stack([np.linspace(-2, 6, 81), np.full(81, -0.4)]),
        np.column_stack([np.linspace(-2, 6, 81), np.full(81, -1.6)]),
    ])
    for _ in range(s.blocked_steps):
        d = s.update((1.0, HALF_PI, 0.0), (1.0, 0.0), both, person)
    assert d.mode == "single-file"
    # Past the person the way is open, but a wall stands between the robot and both slots
    # (the person has just gone through its door; the robot has not).
    wall = np.column_stack([np.full(41, 1.0), np.linspace(-2.5, 1.5, 41)])
    wall = wall[np.abs(wall[:, 1] + 1.0) > 0.3]
    for _ in range(3 * s.rejoin_steps):
        d = s.update((2.0, math.pi, 0.0), (1.0, 0.0), wall, person)
    assert d.mode == "single-file"
    # Through the door (the wall behind it now): it rejoins.
    for _ in range(s.rejoin_steps):
        d = s.update((1.0, math.pi, 0.0), (1.0, 0.0), wall - [3.0, 0.0], person)
    assert d.mode == "side"


def test_the_adaptive_expert_passes_the_doorway_in_single_file():
    fixed = _run("mpc-ltv", "SideBySideDoorway-v0", 1001)
    adaptive = _run("mpc-adaptive", "SideBySideDoorway-v0", 1001)
    assert fixed.terminated and fixed.log.person_lost[-1]  # stuck at the wall beside the door
    assert not adaptive.terminated and adaptive.metrics["collisions"] == 0
    modes = adaptive.log.formation_mode
    assert "single-file" in modes and modes[-1] == "side"  # through the door, and beside again
    rho = adaptive.log.arrays()["zeta"][:, 0]
    assert rho.max() < 2.0  # never near the EMTM's range (the fixed side lost it past 4 m)
    assert abs(rho[-30:] - 1.0).max() < 0.1  # in the slot again at the end
    # Beside again within 3 s of the person being out (the bar; 4.0 s before the
    # rejoin timer overlapped the robot's way out), but only once the robot is out of the
    # door: every rejoin from single file with the robot past the wall (x = 12 m) by more
    # than its radius.
    assert adaptive.metrics["rejoin_time_s"] <= 3.0
    x = adaptive.log.arrays()["robot_pose"][:, 0]
    rejoins = [k for k in range(1, len(modes)) if modes[k] == "side" and modes[k - 1] == "single-file"]
    assert rejoins and all(x[k] > 12.0 + 0.25 + 0.25 for k in rejoins)


def test_footsteps_seek_the_robot_only_on_the_recent_path():
    """A person who walked out along y = 0 and back along y = 1 (a U-turn, as around a robot
    that switched sides): a robot beside the old leg is sent along the last
    ``follow_path_m`` of the path, towards the person, not along the old leg away from them;
    the pursuit point is the brute-force one of that stretch resampled every millimetre."""
    from agents.formation import Footsteps

    legs = [((0.0, 0.0), (6.0, 0.0)), ((6.0, 0.0), (6.0, 1.0)), ((6.0, 1.0), (3.0, 1.0))]
    walk = np.concatenate([
        np.column_stack([np.linspace(a[0], b[0], 2000), np.linspace(a[1], b[1], 2000)])
        for a, b in legs
    ])
    whole, recent = Footsteps(FormationConfig(follow_path_m=0.0)), Footsteps(FormationConfig())
    for x, y in walk:
        whole.extend((x, y, 0.0))
        recent.extend((x, y, 0.0))
    robot = (2.0, 0.1)
    assert whole.target(robot) == pytest.approx((2.8, 0.0), abs=0.01)  # along the old leg
    assert recent.target(robot) == pytest.approx((3.0, 1.0), abs=0.01)  # the person
    # Against the brute force on the last 4 m (the points kept, 5 cm apart, as the path).
    pts = np.array([*recent.points, recent.person_xy])
    dense = np.concatenate([
        np.column_stack([np.linspace(p[0], q[0], 200), np.linspace(p[1], q[1], 200)])
        for p, q in itertools.pairwise(pts)
    ])
    walked = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(dense, axis=0).T))])
    window = walked >= walked[-1] - 4.0
    rng = np.random.default_rng(5)
    for robot in rng.uniform((2.0, -1.0), (7.0, 2.0), size=(30, 2)):
        idx = np.flatnonzero(window)
        k = idx[int(np.argmin(np.hypot(dense[idx, 0] - robot[0], dense[idx, 1] - robot[1])))]
        want = dense[min(int(np.searchsorted(walked, walked[k] + 0.8)), len(dense) - 1)]
        assert recent.target(tuple(robot)) == pytest.approx(tuple(want), abs=0.02), robot
    with pytest.raises(ConfigError, match="follow_path_m"):
        FormationConfig(follow_path_m=-1.0)


def test_footsteps_pursue_the_persons_path():
    from agents.formation import Footsteps

    fs = Footsteps(FormationConfig())
    for k in range(31):  # the person walked along y = 0 from x = 0 to 3, then turned up
        fs.extend((0.1 * k, 0.0, 0.0))
        fs.extend((0.1 * k + 0.01, 0.0, 0.0))  # closer than 5 cm to the last: not kept
    for k in range(1, 11):
        fs.extend((3.01, 0.1 * k, HALF_PI))
    assert len(fs.points) == 41 and fs.person_xy == (3.01, 1.0)
    # Robot on the path at x = 1: the point 0.8 m further along it.
    assert fs.target((1.0, 0.02)) == pytest.approx((1.8, 0.0))
    # Near the corner the point turns it (0.3 m to go, then 0.5 m up the second leg).
    assert fs.target((2.7, 0.0)) == pytest.approx((3.01, 0.49), abs=0.02)
    # Nearer the person than the look-ahead: the person.
    assert fs.target((3.0, 0.9)) == pytest.approx((3.01, 1.0))
    # A gap in the footsteps (none kept while the estimate was lost): the point is 0.8 m along
    # the path from the robot's foot on the gap, not from the last footstep behind it; the
    # same as the nearest point of the path resampled every millimetre.
    gap = Footsteps(FormationConfig())
    for x in (0.0, 0.05, 0.1, 3.1, 3.15):
        gap.extend((x, 0.0, 0.0))
    gap.extend((3.2, 0.3, 0.0))
    dense = np.concatenate([
        np.column_stack([np.linspace(0.0, 3.15, 3151), np.zeros(3151)]),
        np.column_stack([np.linspace(3.15, 3.2, 400), np.linspace(0.0, 0.3, 400)]),
    ])
    walked = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(dense, axis=0).T))])
    for robot in ((1.7, 0.3), (2.9, -0.2), (0.02, 0.5), (3.3, 0.2)):
        k = int(np.argmin(np.hypot(dense[:, 0] - robot[0], dense[:, 1] - robot[1])))
        want = dense[min(int(np.searchsorted(walked, walked[k] + 0.8)), len(dense) - 1)]
        assert gap.target(robot) == pytest.approx(tuple(want), abs=2e-3), robot
    assert gap.target((1.7, 0.3))[0] > 1.7  # ahead of the robot (the footstep at 0.1 is behind)
    limits = (1.5, 2.0)
    v, w = fs.command((1.0, 0.0, 0.0), 1.0, 1.2, limits)  # behind on the path, facing along
    assert v == pytest.approx(1.0 + FormationConfig().follow_gain_per_s * 0.2) and w == pytest.approx(0.0)
    v, w = fs.command((1.0, 0.0, -HALF_PI), 1.0, 1.2, limits)  # facing away from the path: turn
    assert v == pytest.approx(0.0, abs=1e-12) and w == 2.0  # at full rate
    v, w = fs.command((1.0, 0.0, 0.9 * math.pi), 1.0, 1.2, limits)  # the way on is behind
    assert v == 0.0 and w == -2.0  # the short way round (the point is to its right)
    assert fs.safe(0.7) and not fs.safe(0.5)
    # A door jamb on the front right, 0.29 m away: on the path it would brush it; it turns
    # left first (clear_heading), and without returns it goes straight on.
    jamb = np.array([[0.2, -0.21]]) + np.column_stack([np.linspace(0, 2, 20), np.zeros(20)])
    v0, w0 = fs.command((1.0, 0.0, 0.0), 1.0, 1.2, limits, np.zeros((0, 2)))
    v1, w1 = fs.command((1.0, 0.0, 0.0), 1.0, 1.2, limits, jamb, 0.25)
    assert w0 == pytest.approx(0.0) and w1 > 0.1 and v1 < v0
    fs.reset()
    assert not fs.points


def test_single_file_is_not_in_formation():
    log = EpisodeLog()
    base = {
        "t_s": 0.0, "robot_velocity": np.zeros(2), "person_velocity": np.array([1.0, 0.0]),
        "u_desired": np.array([1.0, 0.0]), "robot_pose": np.zeros(3), "person_pose": np.zeros(3),
        "min_obstacle_distance_m": 1.0, "person_distance_m": 0.5, "collision": False,
        "zeta_desired": np.array([1.0, HALF_PI, 0.0]), "in_formation": False,
    }
    # Exactly in the single-file place behind the person, then exactly beside on the right.
    for alpha_c, zeta in ((math.pi, (1.0, math.pi, 0.0)), (-HALF_PI, (1.0, -HALF_PI, 0.0))):
        log.record_decision(alpha_c, "single-file" if alpha_c == math.pi else "side")
        log.append({**base, "zeta": np.array(zeta)})
    m = episode_metrics(log, 1.0, HALF_PI, 0.2, (0.2, 0.25, 0.35))
    assert m["in_formation_chosen"] == 0.5  # behind is no formation; beside on the right is


def _disc_cluster(cx, cy, r=0.25, n=9):
    """Returns of the near half of a disc seen from the origin (robot frame), as a cluster."""
    a0 = math.atan2(cy, cx) + math.pi
    a = a0 + np.linspace(-1.2, 1.2, n)
    return (cx + r * np.cos(a), cy + r * np.sin(a))


def test_static_returns_keep_a_wall_and_drop_a_walker():
    """The robot drives at 1 m/s past a wall (y = 1.5) while a walker crosses at 1.2 m/s: in
    the odometry frame the wall's returns persist scan to scan, the walker's do not."""
    from agents.formation import StaticReturns

    cfg = FormationConfig()
    st = StaticReturns(cfg)
    for k in range(12):  # 10 Hz scans
        t = 0.1 * k
        pose = (1.0 * t, 0.0, 0.0)
        wall_x = np.arange(-2.0, 4.0, 0.1) - pose[0] + 0.37 * k % 0.1  # beams slide along it
        wall = (wall_x, np.full_like(wall_x, 1.5))
        walker = _disc_cluster(3.0 - pose[0] + 0.0, -2.0 + 1.2 * t)
        structure, every = st.update(t, [wall, walker], pose)
        assert len(every) == len(wall_x) + len(walker[0])
        # Before a scan is old enough every wide cluster counts; the walker never does (it is
        # no wider than a pillar, and after 0.5 s it has not stayed where it was).
        assert len(structure) == len(wall_x)
        assert np.allclose(structure[:, 1], 1.5)
    st.reset()
    assert len(st.history) == 0


def test_a_pillar_in_the_open_is_no_narrow_place():
    """A static disc persists scan to scan but spans 0.5 m: the controller steps round it
    beside the person, so it is not structure for the slot test (structure_min_extent_m);
    with that limit at 0 it is."""
    from agents.formation import StaticReturns

    for limit, counted in ((1.5, False), (0.0, True)):
        st = StaticReturns(FormationConfig(structure_min_extent_m=limit))
        for k in range(8):
            t = 0.1 * k
            pose = (0.5 * t, 0.0, 0.0)
            pillar = _disc_cluster(3.0 - pose[0], 0.8)
            structure, every = st.update(t, [pillar], pose)
            assert len(every) == len(pillar[0])
            assert len(structure) == (len(every) if counted else 0)


def test_a_wall_the_beams_hit_sparsely_is_one_piece_and_two_pillars_are_two():
    from agents.formation import _wide_groups

    # A wall at y = 3 seen at a grazing angle: every return its own cluster, 0.5 m apart.
    wall = [np.array([[x, 3.0]]) for x in np.arange(0.0, 3.0, 0.5)]
    assert _wide_groups(wall, 0.7, 1.5) == [True] * len(wall)
    # Two pillars 2 m apart: neither piece spans 1.5 m.
    a = np.column_stack(_disc_cluster(2.0, -1.0))
    b = np.column_stack(_disc_cluster(2.0, 1.0))
    assert _wide_groups([a, b], 0.7, 1.5) == [False, False]
    # Across the seam of a full scan: the last and the first cluster join.
    assert _wide_groups([np.array([[1.0, 0.1]]), b, np.array([[1.0, -1.5], [1.0, -0.1]])],
                        0.7, 1.5) == [True, False, True]


def test_has_neighbour_matches_brute_force():
    from agents.formation import _has_neighbour

    rng = np.random.default_rng(3)
    a, b = rng.uniform(-3, 3, (200, 2)), rng.uniform(-3, 3, (150, 2))
    d = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1]).min(axis=1)
    got = _has_neighbour(a, b, 0.2**2)
    assert got.dtype == bool and got.any() and not got.all()
    np.testing.assert_array_equal(got, d <= 0.2)


def test_slot_obstacles_count_walkers_only_where_structure_confines():
    from agents.formation import slot_obstacles

    person = (0.0, 0.0, 0.0)  # walking along +x; the slot 1 m to its left
    walker = np.array([[0.5, 0.5]])
    far_wall = np.column_stack([np.linspace(-3, 3, 30), np.full(30, 4.0)])
    near_wall = np.column_stack([np.linspace(-3, 3, 30), np.full(30, 2.0)])
    open_ = slot_obstacles(far_wall, np.vstack([far_wall, walker]), person, 1.0, HALF_PI, 1.5)
    assert len(open_) == len(far_wall)  # in the open the walker is left to the MPC
    corridor = slot_obstacles(near_wall, np.vstack([near_wall, walker]), person, 1.0, HALF_PI, 1.5)
    assert len(corridor) == len(near_wall) + 1  # 1 m from the slot: the walker blocks it
    with pytest.raises(ConfigError, match="static_share"):
        FormationConfig(static_share=1.5)
    for name in ("rejoin_clear_m", "follow_clearance_m"):
        with pytest.raises(ConfigError, match=f"{name} must be >= 0"):
            FormationConfig(**{name: -0.1})


def test_a_passer_by_in_the_open_is_no_doorway():
    """SideBySideFrontal-v0 seed 1027: people walk head-on past the pair in the open. With the
    static filter the adaptive expert stays beside the person on its side all episode;
    slot-testing every return it changed side and fell into single file for the walkers
    (measured: 1 single file and 4 side switches; 3 single files before the rejoin watched
    the movers, which holds it in single file until the walkers are past)."""
    def run(static_filter):
        env = gym.make("SideBySideFrontal-v0")
        f = env.unwrapped.cfg
        sup = FormationSupervisor(
            FormationConfig(static_filter=static_filter), f.formation.rho_d_m,
            f.formation.alpha_d_rad, f.ctrl_dt_s, f.robot.radius_m,
        )
        pol = make_policy("mpc-adaptive", env, supervisor=sup)
        obs, _ = env.reset(seed=1027)
        pol.reset()
        while True:
            obs, _, term, trunc, info = env.step(pol.predict(obs)[0])
            if term or trunc:
                return sup, info

    filtered, info = run(True)
    assert filtered.events == [] and not info["collision"] and not info["person_lost"]
    every, _ = run(False)
    modes = [m for _, m, _ in every.events]
    assert modes.count("single-file") >= 1 and modes.count("switch") >= 3, every.events


def test_clear_heading_turns_away_from_a_jamb_and_matches_a_dense_search():
    from agents.formation import clear_heading
    from agents.planning import min_dist2

    assert clear_heading(0.3, np.zeros((0, 2)), 0.4) == 0.3
    # A door jamb's corner 0.29 m away on the front right (the pinned robot of
    # SideBySideRoomEntrance-v0 seed 1001): straight on it would brush it; it turns left.
    jamb = np.array([[0.2, -0.21]]) + np.column_stack([np.linspace(0, 2, 20), np.zeros(20)])
    h = clear_heading(0.0, jamb, 0.4)
    assert 0.0 < h <= 1.2

    def dist(pts, heading, reach=0.6):
        ex, ey = reach * math.cos(heading), reach * math.sin(heading)
        return math.sqrt(min_dist2(pts[:, 0], pts[:, 1], ex, ey, reach * reach))

    need = min(0.4, float(np.min(np.hypot(jamb[:, 0], jamb[:, 1]))))
    assert dist(jamb, h) >= need - 1e-12 and dist(jamb, 0.0) < need
    # Brute force over the same grid: the clear heading of the smallest offset (ties: away
    # from the nearest return, here on the right, so left first).
    grid = sorted((k * 0.15 for k in range(-8, 9)), key=lambda o: (abs(o), -o))
    want = next(o for o in grid if dist(jamb, o) >= need - 1e-12)
    assert h == pytest.approx(want, abs=1e-12)
    # Walled in on every side: the wanted heading (the shield then stops the robot).
    ring = np.column_stack([0.3 * np.cos(np.linspace(0, 2 * math.pi, 60)), 0.3 * np.sin(np.linspace(0, 2 * math.pi, 60))])
    assert clear_heading(0.2, ring, 0.4) == 0.2


def test_single_file_rejoins_only_with_the_robot_clear_of_the_narrow_place():
    """A side fits and the line to it is clear, but a door frame is 0.3 m from the robot:
    no rejoin, and the robot closes up behind the person meanwhile; the robot past it (frame
    1 m away): rejoin at once, since the side has fitted for rejoin_after_s already (the
    wait for the person to be out overlapped the robot's way out)."""
    s = _sup()
    person = (1.0, 0.0, 0.0)
    s.mode, s.alpha_d, s._side_before = "single-file", math.pi, HALF_PI
    frame = np.array([[0.0, -0.55], [0.0, -0.6]])  # 0.3 m from the robot's surface
    for _ in range(60):
        d = s.update((1.0, math.pi, 0.0), (1.0, 0.0), frame, person)
        assert d.mode == "single-file" and d.closing
    far = frame + np.array([-1.0, -0.5])
    d = s.update((1.0, math.pi, 0.0), (1.0, 0.0), far, person)
    assert d.mode == "side" and not d.closing and d.alpha_d_rad == HALF_PI
    # The timer counts the side fitting: out of the frame before it is up, the robot waits
    # for it (rejoin_after_s of the side fitting, no more).
    s = _sup()
    s.mode, s.alpha_d, s._side_before = "single-file", math.pi, HALF_PI
    modes = []
    for k in range(2 * s.rejoin_steps):
        d = s.update((1.0, math.pi, 0.0), (1.0, 0.0), frame if k < 3 else far, person)
        modes.append(d.mode)
    assert modes.index("side") == s.rejoin_steps - 1
    # With the old rule (the timer counts only steps the robot can also get there), the
    # same sequence rejoins rejoin_after_s after the robot is out.
    s = _sup(rejoin_timer="free")
    s.mode, s.alpha_d, s._side_before = "single-file", math.pi, HALF_PI
    modes = []
    for k in range(2 * s.rejoin_steps + 5):
        d = s.update((1.0, math.pi, 0.0), (1.0, 0.0), frame if k < 5 else far, person)
        modes.append(d.mode)
    assert modes.index("side") == 5 + s.rejoin_steps - 1


def test_closing_up_and_swinging_out_to_rejoin():
    """While a side fits again the single-file pursuit closes up to rejoin_follow_distance_m
    at its own gain; out of single file the regulated side swings at the rejoin turn rate,
    a side switch at the side-change rate."""
    from agents.formation import AdaptiveFormation, Footsteps

    c = FormationConfig()
    assert c.rejoin_follow_distance_m < c.follow_distance_m
    fs = Footsteps(c)
    for k in range(20):
        fs.extend((0.1 * k, 0.0, 0.0))
    limits = (1.5, 2.0)
    v, w = fs.command((0.5, 0.0, 0.0), 1.0, 0.9, limits)
    assert v == pytest.approx(1.0 + c.follow_gain_per_s * (0.9 - c.follow_distance_m))
    v, w = fs.command((0.5, 0.0, 0.0), 0.8, 0.7, limits, closing=True)
    assert v == pytest.approx(0.8 + c.rejoin_follow_gain_per_s * (0.7 - c.rejoin_follow_distance_m))
    assert v > 0.8 + c.follow_gain_per_s * (0.7 - c.follow_distance_m) + 0.5
    assert w == pytest.approx(0.0)
    v, _ = fs.command((0.5, 0.0, 0.0), 1.0, 0.9, limits, closing=True)
    assert v == limits[0]  # capped at the robot's top speed

    af = AdaptiveFormation(_sup(), 1.0, HALF_PI, DT)
    af._follow(math.pi, HALF_PI)  # into single file: swings behind at the side-change rate
    assert af.alpha_d == pytest.approx(HALF_PI + c.side_change_rate_radps * DT)
    af.alpha_d = af.alpha_target = math.pi
    restart = af._follow(-HALF_PI, math.pi)  # out of it: at the rejoin rate
    assert restart is not None and wrap_angle(restart - math.pi) == pytest.approx(0.0)
    # The short way from behind to the right side: the bearing grows past -pi.
    assert af.alpha_d == pytest.approx(-math.pi + c.rejoin_turn_rate_radps * DT)
    n = 1
    while af.alpha_d != -HALF_PI:
        af._follow(-HALF_PI, af.alpha_d)
        n += 1
    assert n == math.ceil(HALF_PI / (c.rejoin_turn_rate_radps * DT) - 1e-9)
    af._follow(HALF_PI, -HALF_PI)  # a side switch: the side-change rate again
    assert abs(wrap_angle(af.alpha_d + HALF_PI)) == pytest.approx(c.side_change_rate_radps * DT)


def test_movers_clear_matches_dense_sampling_of_each_mover_walked_on():
    """Each mover walked on at its velocity against the slot segment at the same times
    (the person on the walk model's arc), distances by dense sampling; slow rows ignored."""
    from agents.formation import movers_clear

    rng = np.random.default_rng(11)
    person, u_h, times = (0.5, -0.3, 0.4), (1.0, 0.6), np.array([0.0, 0.5, 1.0, 1.5, 2.0])
    checked = 0
    for _ in range(300):
        m = np.column_stack([
            rng.uniform(-3.0, 4.0, size=(3, 2)), rng.uniform(-1.5, 1.5, size=(3, 2)),
            rng.uniform(0.1, 0.4, size=3), np.zeros(3),
        ])
        fast = np.hypot(m[:, 2], m[:, 3]) > 0.3
        margin = math.inf  # the smallest surface distance minus the clearance, fast rows only
        for t in times:
            th = person[2] + u_h[1] * t
            hx = person[0] + u_h[0] / u_h[1] * (math.sin(th) - math.sin(person[2]))
            hy = person[1] - u_h[0] / u_h[1] * (math.cos(th) - math.cos(person[2]))
            sx, sy = hx + math.cos(th + HALF_PI), hy + math.sin(th + HALF_PI)
            for row in m[fast]:
                at = np.array([[row[0] + row[2] * t, row[1] + row[3] * t]])
                margin = min(margin, _brute_distance(at, (hx, hy), (sx, sy)) - row[4] - 0.3)
        if abs(margin) > 2e-3:
            checked += 1
            assert movers_clear(m, person, u_h, 1.0, HALF_PI, 0.3, times, 0.3) == (margin > 0)
    assert checked > 250
    assert movers_clear(np.zeros((0, 6)), person, u_h, 1.0, HALF_PI, 0.3, times)
    # A walker standing on the slot is no mover (the scan's returns hold it); walking, it is.
    on_slot = np.array([[0.5 - math.sin(0.4), -0.3 + math.cos(0.4), 0.0, 0.0, 0.25, 0.0]])
    assert movers_clear(on_slot, person, u_h, 1.0, HALF_PI, 0.3, times, 0.3)
    on_slot[0, 2] = 0.5
    assert not movers_clear(on_slot, person, u_h, 1.0, HALF_PI, 0.3, times, 0.3)


def test_the_rejoin_waits_for_someone_coming_down_the_way_to_pass():
    """In single file with the left side fitting (a wall 0.5 m right of the person closes
    the other) and the robot clear: a walker 4 m ahead coming at 1.3 m/s along the slot's
    line holds the rejoin (the slot 3 s ahead is where they will be); once they are past
    and walking away it rejoins at once. Without the movers check (rejoin_movers_s = 0) it
    rejoins with them still coming."""
    person = (1.0, 0.0, 0.0)
    coming = np.array([[5.0, 1.0, -1.3, 0.0, 0.25, 0.1]])
    past = np.array([[-0.5, 1.0, -1.3, 0.0, 0.25, 0.1]])
    wall = np.column_stack([np.linspace(-2.0, 6.0, 81), np.full(81, -0.5)])
    nothing = np.zeros((0, 2))  # nothing near the robot itself

    def run(cfg_kw, movers):
        s = _sup(**cfg_kw)
        s.mode, s.alpha_d, s._side_before = "single-file", math.pi, HALF_PI
        modes = []
        for k in range(2 * s.rejoin_steps):
            d = s.update((1.0, math.pi, 0.0), (1.0, 0.0), wall, person, nothing, movers(k))
            modes.append(d.mode)
            if d.mode == "single-file":
                assert d.closing and d.closing_side_rad == HALF_PI
            else:
                assert d.alpha_d_rad == HALF_PI
        return s, modes

    s, modes = run({}, lambda k: coming)
    assert modes == ["single-file"] * len(modes)
    s, modes = run({}, lambda k: coming if k < s.rejoin_steps + 4 else past)
    assert modes.index("side") == s.rejoin_steps + 4  # the first step they are past
    _, modes = run({"rejoin_movers_s": 0.0}, lambda k: coming)
    assert modes.index("side") == s.rejoin_steps - 1


def test_closing_up_steps_out_towards_the_side_where_there_is_room():
    """While a side fits again, the single-file pursuit point moves rejoin_step_out_m
    towards it (left: the robot turns left), half that where the full step would pass a
    return nearer than the robot's radius + follow_clearance_m, none where neither fits;
    not closing, it follows the footsteps straight."""
    from agents.formation import Footsteps

    c = FormationConfig()
    fs = Footsteps(c)
    for k in range(20):
        fs.extend((0.1 * k, 0.0, 0.0))
    pose, limits = (0.5, 0.0, 0.0), (1.5, 2.0)
    tx, ty = fs.target((0.5, 0.0))
    bx, by = tx - 0.5, ty
    assert by == pytest.approx(0.0)
    r = 0.25 + c.follow_clearance_m
    free = np.zeros((0, 2))
    assert Footsteps._step_out(bx, by, 0.4, free, r) == pytest.approx((bx, 0.4))
    assert Footsteps._step_out(bx, by, -0.4, free, r) == pytest.approx((bx, -0.4))
    # A return 0.7 m left of the straight line's end: the full step ends 0.3 m from it (less
    # than r = 0.4 m), half of it 0.5 m.
    post = np.array([[bx, 0.7]])
    assert Footsteps._step_out(bx, by, 0.4, post, r) == pytest.approx((bx, 0.2))
    wall = np.column_stack([np.linspace(0.0, 1.0, 21), np.full(21, 0.3)])
    assert Footsteps._step_out(bx, by, 0.4, wall, r) == pytest.approx((bx, by))
    _, w_straight = fs.command(pose, 1.0, 0.8, limits, free, 0.25, closing=False,
                               closing_side_rad=HALF_PI)
    _, w_left = fs.command(pose, 1.0, 0.8, limits, free, 0.25, closing=True,
                           closing_side_rad=HALF_PI)
    _, w_right = fs.command(pose, 1.0, 0.8, limits, free, 0.25, closing=True,
                            closing_side_rad=-HALF_PI)
    assert w_straight == pytest.approx(0.0) and w_left > 0.3 and w_right == pytest.approx(-w_left)


def test_in_the_corridor_the_robot_steps_out_of_the_footsteps_and_rejoins():
    """SideBySideCorridor-v0 seed 1003: the person walks about 0.3 m from the right wall, so
    a robot in their footsteps is never 0.5 m clear of it; with the rejoin of before
    (straight behind, no step out, movers where they are) it stayed in single file from
    t = 9.9 s to the end but for one 2 s spell beside the person (from 16.8 s; before the
    passer-by's margin, ``SafetyConfig.passer_margin_m``, not even that). Stepping out it
    rejoins beside the person (measured: at 24.2 s, in formation 26 % -> 52 % of the
    episode), and nobody is lost or touched."""
    def run(**kw):
        env = gym.make("SideBySideCorridor-v0")
        f = env.unwrapped.cfg
        sup = FormationSupervisor(
            FormationConfig(**kw), f.formation.rho_d_m, f.formation.alpha_d_rad, f.ctrl_dt_s,
            f.robot.radius_m,
        )
        pol = make_policy("mpc-adaptive", env, supervisor=sup)
        obs, _ = env.reset(seed=1003)
        pol.reset()
        n = inside = 0
        while True:
            obs, _, term, trunc, info = env.step(pol.predict(obs)[0])
            n += 1
            inside += info["in_formation"]
            if term or trunc:
                break
        assert not info["collision"] and not info["person_lost"]
        return [m for _, m, _ in sup.events if m in ("side", "single-file")], inside / n

    before, share_before = run(rejoin_step_out_m=0.0, rejoin_movers_s=0.0)
    assert before[0] == "single-file" and before[-1] == "single-file" and share_before < 0.3
    now, share_now = run()
    assert now[:2] == ["single-file", "side"] and share_now > share_before + 0.15


class _EmtmBlackout(gym.Wrapper):
    """The EMTM reports LOST from ``t0_s`` for ``span_s`` (the pose frozen at its last valid
    sample, its age growing): a receiver out of range or shielded by metal."""

    def __init__(self, env, t0_s, span_s):
        super().__init__(env)
        self.t0_s, self.span_s = t0_s, span_s

    def reset(self, **kw):
        self._frozen = None
        return self.env.reset(**kw)

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        t = info["t_s"]
        if self.t0_s <= t < self.t0_s + self.span_s:
            if self._frozen is None:
                self._frozen = (obs["emtm_pose"].copy(), float(obs["emtm_status"][4]), t)
            pose, age0, t_first = self._frozen
            obs = dict(obs)
            obs["emtm_pose"] = pose.copy()
            obs["emtm_status"] = np.array([0.0, 0.0, 1.0, 0.0, age0 + t - t_first], np.float32)
        return obs, r, term, trunc, info


@pytest.mark.parametrize("reacquire_s", [6.0, 0.0])
def test_a_lost_person_estimate_is_followed_up_not_waited_for(reacquire_s):
    """The EMTM goes blind for 3 s while the person walks straight on at 1 m/s. With
    ``reacquire_s`` the robot walks on beside where they are predicted to be (``coasting``)
    and is back in the slot within 3 s of the EMTM's return, never touching them; with ``reacquire_s = 0`` it stops, and they walk away."""
    env = _EmtmBlackout(gym.make("SideBySideLine-v0", noise_free=True), 5.0, 3.0)
    cfg = env.unwrapped.cfg
    sup = FormationSupervisor(
        FormationConfig(reacquire_s=reacquire_s), cfg.formation.rho_d_m,
        cfg.formation.alpha_d_rad, cfg.ctrl_dt_s, cfg.robot.radius_m,
    )
    policy = make_policy("mpc-adaptive", env, supervisor=sup)
    obs, info = env.reset(seed=0)
    policy.reset(0)
    modes, speeds, rho_end_blind, back_at = [], [], None, None
    for _ in range(int(16.0 / cfg.ctrl_dt_s)):
        action, _ = policy.predict(obs)
        obs, _, term, trunc, info = env.step(action)
        t = info["t_s"]
        assert info["person_distance_m"] > 0.0
        if 5.5 <= t < 8.0:
            modes.append("coasting" if policy.stats.coasting else policy.stats.mode)
            speeds.append(info["robot_velocity"][0])
        if rho_end_blind is None and t >= 8.0:
            rho_end_blind = info["zeta"][0]
        if back_at is None and t >= 8.0 and abs(info["zeta"][0] - cfg.formation.rho_d_m) < 0.2:
            back_at = t
        if term or trunc:
            break
    if reacquire_s > 0:
        assert modes.count("coasting") > 0.5 * len(modes)
        assert float(np.mean(speeds)) > 0.7  # it kept walking with the person
        assert back_at is not None and back_at - 8.0 <= 3.0
    else:
        assert "coasting" not in modes and set(modes) >= {"person-lost"}
        assert float(np.mean(speeds[-30:])) < 0.05  # stood still
        assert rho_end_blind > 2.0


def test_the_lost_person_is_predicted_straight_on_at_their_last_speed_until_the_time_is_up():
    """LostPersonPredictor against the straight line worked out by hand: never seen -> None;
    after a sighting at t = 1 s, (2, 1) heading 30 deg at 1.2 m/s, at t = 3.5 s they are
    3 m further along the heading, still walking (1.2, 0); a backwards speed is not
    extrapolated (they are taken as standing); past reacquire_s -> None; bad input refused."""
    from agents.formation import LostPersonPredictor

    p = LostPersonPredictor(4.0)
    assert p.predict(0.5) is None and p.lost_for_s(0.5) == float("inf")
    yaw = math.radians(30.0)
    p.seen(1.0, (2.0, 1.0, yaw), 1.2)
    pose, u = p.predict(3.5)
    assert pose == pytest.approx((2.0 + 3.0 * math.cos(yaw), 1.0 + 3.0 * math.sin(yaw), yaw))
    assert u == (1.2, 0.0) and p.lost_for_s(3.5) == 2.5
    assert p.predict(5.0) is not None and p.predict(5.0 + 1e-9) is None
    p.seen(6.0, (0.0, 0.0, 0.0), -0.4)
    assert p.predict(7.0) == ((0.0, 0.0, 0.0), (0.0, 0.0))
    p.reset()
    assert p.predict(7.0) is None
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="reacquire_s"):
            LostPersonPredictor(bad)


def test_cut_off_from_the_slot_it_falls_in_behind_and_goes_back_to_its_side():
    """A box (not structure: only among every return) on the line from the robot to its
    slot while the robot has fallen behind: single file after cutoff_after_s, logged as a
    cut-off; back to the side it left (never the other) once the line is clear, or at once
    when it has caught up."""
    person = (0.0, -1.6, 0.0)  # the robot at the origin, 1.6 m on the person's left
    box = np.column_stack([np.linspace(-0.3, 0.3, 13), np.full(13, -0.3)])  # on the line to the slot
    none = np.zeros((0, 2))
    s = _sup()
    assert s.cutoff_steps == round(0.5 / DT)
    for k in range(s.cutoff_steps):
        d = s.update((1.6, HALF_PI, 0.0), (1.0, 0.0), none, person, near_xy=box)
        assert d.mode == ("single-file" if k + 1 == s.cutoff_steps else "side")
    assert s.cut_off and s.cutoffs == 1 and ("cut-off" in [m for _, m, _ in s.events])
    # The box still on the line: no rejoin, however long the side has fitted.
    for _ in range(3 * s.rejoin_steps):
        d = s.update((1.6, math.pi, 0.0), (1.0, 0.0), none, person, near_xy=box)
    assert d.mode == "single-file"
    # Line clear (the box behind the robot now) and the robot out of it: back to its side.
    for _ in range(s.rejoin_steps):
        d = s.update((1.6, math.pi, 0.0), (1.0, 0.0), none, person, near_xy=box + np.array([-2.0, 2.0]))
    assert d.mode == "side" and d.alpha_d_rad == HALF_PI
    # Caught up (rho within half the margin of rho_d): beside again at once, box or not.
    s = _sup()
    for _ in range(s.cutoff_steps):
        s.update((1.6, HALF_PI, 0.0), (1.0, 0.0), none, person, near_xy=box)
    d = s.update((1.1, math.pi, 0.0), (1.0, 0.0), none, person, near_xy=box)
    assert d.mode == "side" and d.alpha_d_rad == HALF_PI
    # Not fallen behind (rho within the margin), the box off the line, or the rule off: never.
    for kw, rho, pts in (({}, 1.25, box), ({}, 1.6, box + np.array([3.0, 0.0])), ({"cutoff_after_s": 0.0}, 1.6, box)):
        s = _sup(**kw)
        for _ in range(3 * max(s.cutoff_steps, 15)):
            d = s.update((rho, HALF_PI, 0.0), (1.0, 0.0), none, person, near_xy=pts)
        assert d.mode == "side" and s.cutoffs == 0 and not s.cut_off


def test_slot_speed_is_the_slots_speed_along_the_persons_walk():
    """slot_speed_mps against finite differences of the slot's world position while the
    person walks the exact unicycle (v_h, w_h)."""
    from accompany_gym.geometry import unicycle_step
    from agents.formation import slot_speed_mps

    rng = np.random.default_rng(4)
    h = 1e-6
    for _ in range(200):
        v, w = rng.uniform(-0.5, 2.0), rng.uniform(-2.0, 2.0)
        rho, a, yaw = rng.uniform(0.3, 2.0), rng.uniform(-math.pi, math.pi), rng.uniform(-3, 3)

        def slot(t, v=v, w=w, rho=rho, a=a, yaw=yaw):
            x, y, th = unicycle_step(0.0, 0.0, yaw, v, w, t)
            return np.array([x + rho * math.cos(th + a), y + rho * math.sin(th + a)])

        fd = np.linalg.norm(slot(h) - slot(0.0)) / h
        assert slot_speed_mps(v, w, rho, a) == pytest.approx(fd, rel=1e-5, abs=1e-6)


def test_the_outer_slot_out_of_reach_takes_the_inner_side():
    """A brisk walker on a curve: the outer slot moves at v_h + |w_h| rho_d, above the
    robot's top speed, the inner one below: after outer_switch_after_s the robot takes the
    inner side. Not when the own side is the inner one, nor when both slots are out of reach
    (too fast a walker: no side helps), nor without the robot's top speed, nor with the rule
    off."""
    steps = round(FormationConfig().outer_switch_after_s / DT)
    # The robot's top speed 1.5 m/s, out of reach above 1.1 times that (1.65 m/s).
    cases = (
        # (u_h, supervisor kwargs, switches)
        ((1.4, -0.5), {}, True),  # right turn, robot on the left: outer (1.9 m/s vs 0.9)
        ((1.4, 0.5), {}, False),  # left turn: the left is the inner side
        ((1.9, -0.2), {}, False),  # both out of reach (2.1 and 1.7 m/s)
        ((1.4, -0.2), {}, False),  # 1.6 m/s: within the margin
        ((1.4, -0.05), {}, False),  # nearly straight: 1.45 m/s
        ((1.4, -0.5), {"max_speed_mps": math.inf}, False),
        ((1.4, -0.5), {"outer_switch_after_s": 0.0}, False),
    )
    for u_h, kw, switches in cases:
        vmax = kw.pop("max_speed_mps", 1.5)
        s = FormationSupervisor(FormationConfig(**kw), 1.0, HALF_PI, DT, 0.25, vmax)
        s._last_switch = -(10**9)
        modes = [s.update((1.0, HALF_PI, 0.0), u_h).alpha_d_rad for _ in range(steps + 1)]
        if switches:
            # Not before outer_switch_after_s; then the inner side, logged as a switch.
            assert modes[steps - 2] == HALF_PI and modes[-1] == -HALF_PI, (u_h, kw)
            assert s.switches == 1 and s.events[-1][1] == "switch"
        else:
            assert set(modes) == {HALF_PI} and s.switches == 0, (u_h, kw)


def test_only_returns_that_persisted_cut_the_robot_off():
    """cutoff_persisted_only: a bystander on the line to the slot (among every return, not
    among those that persisted) does not cut the robot off, however long; a box that
    persisted does; with the rule off (the default), every return counts (the passer-by
    too)."""
    person = (0.0, -1.6, 0.0)
    box = np.column_stack([np.linspace(-0.3, 0.3, 13), np.full(13, -0.3)])
    none = np.zeros((0, 2))
    on = {"cutoff_persisted_only": True}
    for kw, persisted, cut in (
        (on, none, False),  # walking by: nothing of it persisted
        (on, box, True),
        ({}, none, True),  # the default: every return counts
    ):
        s = _sup(**kw)
        for _ in range(3 * s.cutoff_steps):
            s.update((1.6, HALF_PI, 0.0), (1.0, 0.0), none, person, near_xy=box, persisted_xy=persisted)
        assert (s.cutoffs > 0) == cut and s.cut_off == cut, kw


def test_static_returns_persisted_are_the_returns_that_stayed_put():
    """StaticReturns.persisted: of the newest scan, the returns within static_radius_m of a
    return of the scan static_after_s earlier (odometry frame, the robot moving), whatever
    the cluster's extent; every return before such a scan exists."""
    from agents.formation import StaticReturns

    sr = StaticReturns(FormationConfig())
    post = (np.array([1.0, 1.02]), np.array([0.5, 0.5]))  # a small box: too short for structure
    walker = lambda t: (np.array([2.0, 2.02]), np.array([-1.0 + 1.2 * t, -1.0 + 1.2 * t]))  # noqa: E731
    pose = lambda t: (0.4 * t, 0.0, 0.0)  # noqa: E731 (the robot drives along x)
    for k in range(12):
        t = k / 10.0
        x0 = pose(t)[0]
        # Robot frame: the world points shifted by the robot's x.
        clusters = [(post[0] - x0, post[1]), (walker(t)[0] - x0, walker(t)[1])]
        structure, every = sr.update(t, clusters, pose(t))
        if t < 0.5 - 1e-9:
            assert len(sr.persisted) == 4  # no scan old enough yet: all of them
        else:
            np.testing.assert_allclose(sr.persisted, np.column_stack(clusters[0]))
        assert len(every) == 4 and len(structure) == 0  # neither is wide enough for structure


def test_a_cut_off_single_file_rejoins_only_its_own_side():
    """In a narrow place either side may be rejoined (the robot is behind the person); cut
    off beside them, the robot is still nearer its own, and the other is not offered."""
    person = (2.0, -2.0, 0.0)  # slots at (2, -1) (left, the side it left) and (2, -3)
    none = np.zeros((0, 2))
    # A box on the line to the left slot only (0.55 m off the line to the right one), 1.1 m
    # from the robot (clear of it by rejoin_clear_m).
    block_own = np.array([[1.0, -0.5], [1.05, -0.45], [0.95, -0.55]])
    for cut in (True, False):
        s = _sup()
        s.mode, s.alpha_d, s._side_before, s.cut_off = "single-file", math.pi, HALF_PI, cut
        for _ in range((3 if cut else 1) * s.rejoin_steps):
            d = s.update((2.8, math.pi, 0.0), (1.0, 0.0), none, person, near_xy=block_own)
        if cut:  # its own side blocked, the other not offered: it waits
            assert d.mode == "single-file"
        else:  # a narrow place's rule: the line is judged on structure only, and it rejoins
            assert d.mode == "side" and d.alpha_d_rad == HALF_PI


def test_arc_clear_matches_dense_sampling_of_the_arc():
    from agents.formation import _arc_clear

    rng = np.random.default_rng(11)
    for _ in range(300):
        bx, by = rng.uniform(-1.5, 1.5, 2)
        if bx * bx + by * by < 0.04:
            continue
        k = 2.0 * by / (bx * bx + by * by)
        pts = rng.uniform(-2, 2, (rng.integers(1, 6), 2))
        if np.min(np.hypot(pts[:, 0], pts[:, 1])) < 0.4:
            continue  # the robot starts clear (the "no nearer" rule is tested below)
        # The short arc, driven forwards to a point ahead and backwards to one behind.
        th = np.linspace(0.0, 1.0, 4001)
        if abs(k) < 1e-9:
            ax, ay = th * bx, th * by
        else:
            phi = 2.0 * math.atan2(by, bx) if bx > 0 else 2.0 * (math.atan2(by, bx) - math.copysign(math.pi, by))
            ax, ay = np.sin(phi * th) / k, (1.0 - np.cos(phi * th)) / k
        np.testing.assert_allclose([ax[-1], ay[-1]], [bx, by], atol=1e-9)
        d = np.min(np.hypot(ax[:, None] - pts[:, 0], ay[:, None] - pts[:, 1]))
        if abs(d - 0.3) < 0.02:
            continue  # the 5 cm samples decide near the limit
        assert _arc_clear(bx, by, k, pts, 0.3) == (d >= 0.3), (bx, by, pts)
    # Inside the clearance already: clear while it gets no nearer.
    behind = np.array([[-0.1, 0.2]])  # 0.22 m away, behind-left: the arc ahead leaves it
    assert _arc_clear(0.8, 0.3, 2 * 0.3 / 0.73, behind, 0.35)
    ahead = np.array([[0.25, 0.1]])  # 0.27 m away, ahead: the arc passes nearer
    assert not _arc_clear(0.8, 0.3, 2 * 0.3 / 0.73, ahead, 0.35)


def test_to_a_waypoint_it_drives_the_clear_arc_turns_on_the_spot_or_backs_off():
    from agents.formation import Footsteps

    fs = Footsteps(FormationConfig())
    limits = (1.5, 2.0)
    # Open way ahead-left: along the arc to it (w = v * curvature).
    v, w = fs._to_waypoint((1.0, 0.5), 1.0, 2.0, limits, np.zeros((0, 2)), 0.33)
    assert v > 0 and w == pytest.approx(v * 2 * 0.5 / 1.25)
    # A post on that arc: on the spot first (the waypoint 0.46 rad off: slowed, not stopped).
    post = np.array([[0.55, 0.12]])
    v2, w2 = fs._to_waypoint((1.0, 0.5), 1.0, 2.0, limits, post, 0.33)
    assert 0 <= v2 < v and w2 > 0
    v3, w3 = fs._to_waypoint((0.2, 1.0), 1.0, 2.0, limits, np.array([[0.3, 0.3]]), 0.33)
    assert v3 == 0.0 and w3 == pytest.approx(2.0)
    # Just behind, the arc back clear: backwards along it.
    v4, w4 = fs._to_waypoint((-0.4, -0.3), 1.0, 2.0, limits, np.array([[0.35, 0.0]]), 0.33)
    assert v4 < 0 and w4 == pytest.approx(v4 * 2 * -0.3 / 0.25)


def test_cut_off_behind_a_box_the_expert_goes_round_and_keeps_the_person():
    """SideBySide-v0 seed 1043: the person walks past a box on the far side; the robot,
    beside them, ends up with the box between it and its slot. Without the cut-off (and
    with its safety rows along the heading past the box and one slack for the person's and
    the obstacles' rows, as before 2026-12-24) the MPC presses against the box (the braking
    shield holding it) until the person is lost, 10 s in; with it the robot plans its way
    round (agents/planning.py) and walks on with them. The cut-off still fires with its
    look-ahead: the robot is held at the box, not driving past it. The disc rows past a
    point (``round_past``) alone also got it round here, with one slack (with the person's
    own slack as well and no cut-off, the person is lost at the box again)."""
    import dataclasses

    from agents import _safety_config
    from agents.base import ControllerSpec
    from agents.formation import FormationSupervisor
    from eval.common import rollout

    def run(cfg: FormationConfig, round_past: bool, person_slack: bool = True):
        spec = ControllerSpec.from_env(gym.make("SideBySide-v0"))
        sup = FormationSupervisor(cfg, spec.rho_d_m, spec.alpha_d_rad, spec.ctrl_dt_s, spec.robot_radius_m)
        safety = dataclasses.replace(
            _safety_config("mpc-adaptive"), round_past=round_past, person_slack=person_slack
        )
        kw = {"supervisor": sup, "safety": safety}
        return rollout("SideBySide-v0", "mpc-adaptive", 1043, None, kw), sup

    without, sup0 = run(FormationConfig(cutoff_after_s=0.0), False, person_slack=False)
    assert without.log.person_lost[-1] and len(without.log.person_lost) < 12 * 30
    with_it, sup1 = run(FormationConfig(), True)  # the expert as shipped
    assert sup0.cutoffs == 0 and sup1.cutoffs >= 1
    assert not with_it.log.person_lost[-1] and with_it.metrics["collisions"] == 0
    assert len(with_it.log.person_lost) > 3 * len(without.log.person_lost)
    rows_only, _ = run(FormationConfig(cutoff_after_s=0.0), True, person_slack=False)
    assert not rows_only.log.person_lost[-1] and rows_only.metrics["collisions"] == 0


def test_the_cut_off_looks_ahead_only_for_a_robot_driving_on():
    """cutoff_lookahead_s: a box beside the robot on the line to its slot now, but clear of
    the line from where the robot will be (driving on at its odometry's speed) to where the
    slot will be, does not cut it off; the same box cuts off a robot held still (slower than
    half the person's speed), a wall along the whole way cuts off a driving robot too, and
    without the look-ahead (0) or without the robot's twist the line now decides."""
    person = (0.0, -1.6, 0.0)  # the robot at the origin, 1.6 m on the person's left
    box = np.column_stack([np.linspace(-0.3, 0.3, 13), np.full(13, -0.3)])  # on the line now
    wall = np.column_stack([np.linspace(-0.3, 2.5, 57), np.full(57, -0.3)])
    none = np.zeros((0, 2))
    for kw, pts, twist, cut in (
        ({}, box, (1.0, 0.0), False),  # driving past it
        ({}, box, (0.3, 0.0), True),  # held at it
        ({}, wall, (1.0, 0.0), True),  # blocked all along
        ({"cutoff_lookahead_s": 0.0}, box, (1.0, 0.0), True),
        ({}, box, None, True),
    ):
        s = _sup(**kw)
        for _ in range(3 * s.cutoff_steps):
            s.update((1.6, HALF_PI, 0.0), (1.0, 0.0), none, person, near_xy=pts, robot_twist=twist)
        assert (s.cutoffs > 0) == cut and s.cut_off == cut, (kw, len(pts), twist)


def test_compiled_static_returns_are_the_python_ones():
    """``StaticReturns.update`` (its per-cluster loops compiled) against ``update_python`` (the
    numpy code it replaced), bit for bit, over 300 sequences of 8 scans: walls broken into
    clusters a link apart (and linked over a full turn's seam), boxes, passers-by, the robot
    driving so that some returns persist and some do not, shares and extents that bite."""
    from agents.formation import StaticReturns

    rng = np.random.default_rng(41)
    kept_some = dropped_some = 0
    for k in range(300):
        cfg = FormationConfig(
            structure_min_extent_m=float(rng.choice([0.0, 0.8, 1.5, 3.0])),
            static_share=float(rng.choice([0.2, 0.5, 0.9])),
            structure_link_m=float(rng.choice([0.3, 0.7])),
        )
        fast, ref = StaticReturns(cfg), StaticReturns(cfg)
        # The world's points: wall pieces, boxes and walkers (who move between scans).
        pieces = []
        for _ in range(int(rng.integers(0, 6))):
            x0, y0, ang, length = *rng.uniform(-5, 5, 2), rng.uniform(-3, 3), rng.uniform(0.05, 4)
            n = int(rng.integers(1, 25))
            s = np.linspace(0.0, length, n)
            pieces.append((x0 + s * math.cos(ang), y0 + s * math.sin(ang), rng.random() < 0.3))
        pose = np.array([0.0, 0.0, 0.0])
        for step in range(8):
            t = 0.1 * step + (0.05 if k % 3 == 0 else 0.0)
            clusters = []
            for x, y, walker in pieces:
                if walker:
                    x, y = x + 0.8 * t, y - 0.3 * t
                c, s_ = math.cos(pose[2]), math.sin(pose[2])
                dx, dy = x - pose[0], y - pose[1]
                bx, by = c * dx + s_ * dy, -s_ * dx + c * dy
                if rng.random() < 0.3 and len(bx) > 3:  # a piece the beams break in two
                    cut = int(rng.integers(1, len(bx) - 1))
                    clusters += [(bx[:cut], by[:cut]), (bx[cut:], by[cut:])]
                else:
                    clusters.append((bx, by))
            if len(clusters) > 1 and k % 5 == 0:  # the last and the first touch (a full turn)
                clusters[-1] = (
                    np.append(clusters[-1][0], clusters[0][0][0] + 0.1),
                    np.append(clusters[-1][1], clusters[0][1][0]),
                )
            odom = (float(pose[0]), float(pose[1]), float(pose[2]))
            got = fast.update(t, clusters, odom)
            want = ref.update_python(t, clusters, odom)
            for g, w in zip((*got, fast.persisted), (*want, ref.persisted)):
                assert g.shape == w.shape and np.array_equal(g.view(np.int64), w.view(np.int64)), (k, step)
            kept_some += len(got[0]) > 0
            dropped_some += len(got[0]) < len(got[1])
            pose += rng.normal(scale=[0.05, 0.05, 0.05])
    assert kept_some > 300 and dropped_some > 300
