"""Perception, PID, behavioural-dynamics avoidance and the metrics."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import accompany_gym  # noqa: F401
from accompany_gym.geometry import wrap_angles
from accompany_gym.metrics import EpisodeLog, episode_metrics, reconvergence_times, recovery_time
from accompany_gym.perception import PersonTracker
from agents import make_policy
from agents.avoidance import AvoidanceConfig, BehaviouralAvoidance, ScanObstacle, scan_obstacles
from agents.base import Policy
from agents.pid import PidPolicy
from agents.scripted import SlotPursuitPolicy


def _track(env_id, window, n=600, **env_kw):
    env = gym.make(env_id, **env_kw)
    u = env.unwrapped
    tracker = PersonTracker(u.cfg.ctrl_dt_s, u.cfg.robot.control_point_offset_m, window=window)
    pol = SlotPursuitPolicy.for_env(env)
    obs, info = env.reset(seed=0)
    ez, ev = [], []
    for k in range(n):
        est = tracker.update(obs)
        if k > 10:
            ez.append(np.array(est.zeta) - info["zeta"])
            ev.append(np.array(est.person_velocity) - info["person_velocity"])
        obs, _, term, trunc, info = env.step(pol.predict(obs)[0])
        if term or trunc:
            break
    ez = np.array(ez)
    ez[:, 1:] = wrap_angles(ez[:, 1:])
    return np.sqrt(np.mean(ez**2, axis=0)), np.sqrt(np.mean(np.square(ev), axis=0))


def test_perception_is_exact_on_ideal_sensors():
    ez, ev = _track("SideBySideFigure8-v0", window=1, noise_free=True)
    assert np.all(ez < 1e-6)
    # Speed and turn rate lag by a sample or two: small but not zero on the time-varying 8.
    assert ev[0] < 0.005 and ev[1] < 0.005


def test_perception_latency_compensation_and_filtering_on_noisy_sensors():
    ez, ev = _track("SideBySideFigure8-v0", window=5)
    assert ez[0] < 0.015 and ez[1] < 0.02 and ez[2] < 0.02
    assert ev[0] < 0.05
    # Without latency compensation the 20 ms-old, filtered pose lags behind.
    ideal_but_late = {
        "latency_s": 0.1,
        "pos_noise_std_m": 0.0,
        "yaw_noise_std_rad": 0.0,
        "bias_amplitude_m": 0.0,
        "dropout_start_prob": 0.0,
    }
    env = gym.make("SideBySideLine-v0", emtm=ideal_but_late)
    obs, info = env.reset(seed=0)
    trk = {c: PersonTracker(1 / 30, 0.2, window=1, compensate_latency=c) for c in (True, False)}
    errs = {True: [], False: []}
    for _ in range(100):
        for c, t in trk.items():
            errs[c].append(abs(t.update(obs).zeta[1] - info["zeta"][1]))
        obs, *_, info = env.step(np.array([0.66, 0.0], np.float32))
    assert np.mean(errs[True][10:]) < 0.2 * np.mean(errs[False][10:])


def test_perception_holds_then_loses_then_recovers():
    t = PersonTracker(1 / 30, 0.2, window=3, lost_after_s=0.5)
    obs = {
        "emtm_pose": np.array([0.0, -1.0, 0.0], np.float32),
        "emtm_status": np.array([1, 0, 0, 1, 0.0], np.float32),
        "odom_twist": np.array([0.0, 0.0], np.float32),
    }
    assert not t.update(obs).velocity_valid
    assert t.update(obs).valid
    lost_obs = {**obs, "emtm_status": np.array([0, 0, 1, 0, 0.0], np.float32)}
    states = []
    for k in range(30):
        lost_obs["emtm_status"][4] = (k + 1) / 30
        e = t.update(lost_obs)
        states.append((e.valid, e.stale, e.lost))
    assert states[0] == (True, True, False)  # coasting
    assert states[-1] == (False, True, True)  # lost after 0.5 s
    e = t.update(obs)
    assert e.valid and not e.stale and not e.velocity_valid  # re-baselined
    bad = {**obs, "emtm_pose": np.array([np.nan, 0.0, 0.0], np.float32)}
    assert np.all(np.isfinite(t.update(bad).zeta))


def test_pid_converges_on_a_known_plant():
    """From a 0.3 m / 0.3 rad offset on the line, the PID with feed-forward settles."""
    env = gym.make(
        "SideBySideLine-v0",
        noise_free=True,
        observation="privileged",
        scenario={"start_offset_low": (0.3, 0.3, 0.2), "start_offset_high": (0.3, 0.3, 0.2)},
    )
    pol = PidPolicy.for_env(env, feedforward=True)
    obs, info = env.reset(seed=0)
    errs = []
    for _ in range(600):
        obs, _, term, trunc, info = env.step(pol.predict(obs)[0])
        errs.append(np.abs(info["zeta_error"]))
        assert not term
    errs = np.array(errs)
    assert errs[0].max() > 0.15
    assert np.all(errs[-150:] < np.array([0.01, 0.02, 0.01]))
    assert abs(pol.i_a) < pol.gains.integral_limit and abs(pol.i_r) < pol.gains.integral_limit


def test_pid_without_feedforward_is_as_bad_as_the_papers_pid():
    from eval.common import rollout

    ff = rollout("SideBySideLine-v0", "pid", 0, {"noise_free": True}).metrics
    noff = rollout("SideBySideLine-v0", "pid-noff", 0, {"noise_free": True}).metrics
    assert noff["rmse_alpha_rad"] > 5 * ff["rmse_alpha_rad"]
    assert 0.2 < noff["rmse_alpha_rad"] < 0.4  # the size of the paper's PID row (0.30)


def _avoid():
    return BehaviouralAvoidance(
        np.linspace(-math.pi, math.pi, 360, endpoint=False), 10.0, 0.25, 0.2, math.pi / 2
    )


def test_avoidance_turns_away_and_superposes():
    av = _avoid()
    left = ScanObstacle(1.5 * math.cos(0.3), 1.5 * math.sin(0.3), 0.3, 1.5, 5)
    right = ScanObstacle(1.5 * math.cos(-0.3), 1.5 * math.sin(-0.3), -0.3, 1.5, 5)
    far_person = (0.0, -10.0)
    a_left = av.accelerations([left], far_person)[0]
    a_right = av.accelerations([right], far_person)[0]
    assert a_left < 0 < a_right  # obstacle on the left -> turn right, and vice versa
    both = av.accelerations([left, right], far_person)
    assert both == pytest.approx([a_left, a_right])  # superposition: contributions add
    far = ScanObstacle(3.0, 0.0, 0.0, 3.0 + 0.25 + AvoidanceConfig().safe_distance_m, 5)
    behind = ScanObstacle(-1.0, 0.0, math.pi, 1.0, 5)
    assert av.accelerations([far, behind], far_person) == [0.0, 0.0]
    # Head-on: the tie-break passes on the side away from the person (on the right): turn left.
    ahead = ScanObstacle(1.5, 0.0, 0.0, 1.5, 5)
    assert av.accelerations([ahead], (0.0, -1.0))[0] > 0
    # An obstacle on the far side: eq. 11 turns right, between obstacle and person. With the
    # person 1 m away there is no room (gap < 2 R + 0.4): mirrored, the robot turns left round it.
    far_side = ScanObstacle(1.5 * math.cos(0.2), 1.5 * math.sin(0.2), 0.2, 1.5, 5)  # y = 0.30
    assert av.accelerations([far_side], (0.0, -1.0))[0] < 0  # 1.10 m of room: plain eq. 11
    assert av.accelerations([far_side], (0.0, -0.5))[0] > 0  # 0.60 m: passed on the far side
    # An obstacle on the person's side is passed away from the person anyway (turn left).
    near_side = ScanObstacle(1.5 * math.cos(-0.4), 1.5 * math.sin(-0.4), -0.4, 1.5, 5)
    assert av.accelerations([near_side], (0.0, -1.0))[0] > 0


def test_person_guard_fades_turns_towards_a_close_person():
    av = _avoid()
    av.w_ob = -1.0  # turning right, towards a person on the right
    assert av.person_guard((0.0, -1.5)) == 1.0
    assert av.person_guard((0.0, -0.5)) == 0.0  # surface distance 0.05 m
    assert 0.0 < av.person_guard((0.0, -0.9)) < 1.0
    av.w_ob = 1.0  # turning away is never reduced
    assert av.person_guard((0.0, -0.5)) == 1.0


def test_avoidance_damping_decays_after_the_pass():
    av = _avoid()
    obs = {
        "emtm_pose": np.array([0, -1, 0], np.float32),
        "emtm_status": np.array([1, 0, 0, 1, 0], np.float32),
        "odom_twist": np.array([1.0, 0.0], np.float32),
        "lidar_ranges": np.full(360, 10.0, np.float32),
    }
    obs["lidar_ranges"][200:205] = 1.2  # an obstacle ahead-left (0.35 rad)
    for _ in range(10):
        av.turn_rate(obs, 1 / 30)
    assert av.w_ob < -0.1
    obs["lidar_ranges"][:] = 10.0
    for _ in range(60):
        av.turn_rate(obs, 1 / 30)
    assert abs(av.w_ob) < 0.01  # the paper's undamped integral would stay turned


def test_scan_clustering_excludes_the_person_and_joins_the_seam():
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    ranges = np.full(360, 10.0)
    ranges[90:95] = 1.0  # beams around -pi/2: returns at ~(0, -1), the person's side
    ranges[0:3] = 2.0  # an obstacle behind, across the scan seam (beams -pi.. and ..pi)
    ranges[-3:] = 2.0
    far_person = scan_obstacles(ranges, angles, 10.0, (0.0, 5.0), 0.5, 0.3)
    assert len(far_person) == 2
    seam = min(far_person, key=lambda o: abs(o.range_m - 2.0))
    assert seam.n_returns == 6 and seam.range_m == 2.0  # one cluster, not two halves
    at_person = scan_obstacles(ranges, angles, 10.0, (0.0, -1.05), 0.5, 0.3)
    assert len(at_person) == 1 and at_person[0].range_m == 2.0  # the person's returns are gone


def test_cached_clustering_equals_clustering_every_call():
    """ScanClusterer reuses clusters while the scan and the person mask are unchanged: over a
    sequence of repeated and new scans with the person moving, each call equals a fresh one."""
    from agents.avoidance import ScanClusterer

    rng = np.random.default_rng(0)
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    sc = ScanClusterer(angles, 10.0, 0.5, 0.3)
    scan = np.full(360, 10.0, np.float32)
    reused = 0
    for k in range(300):
        if k % 3 == 0:  # a new scan every third step, as a 10 Hz LiDAR at 30 Hz control
            scan = np.full(360, 10.0, np.float32)
            for _ in range(4):
                i = int(rng.integers(0, 350))
                scan[i : i + int(rng.integers(2, 10))] = rng.uniform(0.5, 6.0)
            if k % 9 == 0:
                scan[:3] = scan[-3:] = 2.0
        person = None if k % 7 == 0 else (float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2)))
        before = sc._last
        got = sc(scan, person)
        reused += got is before
        assert got == sc.cluster(scan, person)
    assert 50 < reused < 250  # both the cached and the fresh path ran
    # A new scan with the same returns (mask) at other ranges is clustered anew.
    a = np.full(360, 10.0, np.float32)
    a[100:105] = 2.0
    b = a.copy()
    b[100:105] = 3.0
    assert sc(a, (0.0, 5.0))[0].range_m == 2.0 and sc(b, (0.0, 5.0))[0].range_m == 3.0


def test_cluster_outline_points_span_each_cluster_at_the_spacing():
    """ScanClusterer.representatives: per cluster its nearest return, then returns along it
    at least the spacing apart, and its last return; on a straight wall 1 m to the left the
    points lie on the wall, cover it end to end, and none is nearer another than half the
    spacing; a one-beam cluster is one point."""
    from agents.avoidance import ScanClusterer

    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    sc = ScanClusterer(angles, 10.0, 0.5, 0.3)
    ranges = np.full(360, 10.0)
    wall = (angles > math.radians(45)) & (angles < math.radians(135))
    ranges[wall] = 1.0 / np.sin(angles[wall])  # the line y = 1 from x = -1 to 1
    ranges[180] = 3.0  # a single return straight ahead (angle 0)
    clusters = sc(ranges.astype(np.float32), None)
    assert len(clusters) == 2
    pts = np.array(sc.representatives(0.4))
    on_wall = pts[np.abs(pts[:, 1] - 1.0) < 1e-3]
    ahead = pts[np.abs(pts[:, 1] - 1.0) >= 1e-3]
    assert len(ahead) == 1 and np.allclose(ahead, [[3.0, 0.0]], atol=1e-5)
    xs = np.sort(on_wall[:, 0])
    assert xs[0] < -0.95 and xs[-1] > 0.95  # both ends (the beams at 46 and 134 degrees)
    assert np.any(np.abs(xs) < 1e-3)  # the nearest return (straight left)
    assert np.all(np.diff(xs) >= 0.2 - 1e-9) and np.max(np.diff(xs)) <= 1.5 * 0.4 + 0.04
    # A spacing near the wall's length: its nearest return and its two ends only; far
    # longer, the ends are within half a spacing of the nearest return: that alone.
    assert len(sc.representatives(1.5)) == 1 + 3
    assert len(sc.representatives(1e9)) == 1 + 1


def test_all_policies_follow_the_protocol():
    env = gym.make("SideBySideLine-v0")
    obs, _ = env.reset(seed=0)
    for name in ("mpc", "mpc-paper", "mpc-bd", "pid", "pid-noff", "scripted"):
        pol = make_policy(name, env)
        assert isinstance(pol, Policy)
        action, state = pol.predict(obs, None, np.array([True]), True)
        assert env.action_space.contains(action) and state is None
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("magic", env)


def test_metrics_match_a_hand_computation():
    log = EpisodeLog()
    for k in range(4):
        log.append(
            {
                "t_s": k * 0.1,
                "zeta": [1.0 + 0.1 * k, math.pi / 2, 0.0],
                "zeta_desired": [1.0, math.pi / 2, 0.0],
                "robot_velocity": [1.0, 0.0],
                "person_velocity": [1.0 - 0.1 * k, 0.0],
                "u_desired": [1.0, 0.0],
                "robot_pose": [0, 0, 0],
                "person_pose": [0, 0, 0],
                "min_obstacle_distance_m": 2.0 - k,
                "person_distance_m": 0.5,
                "collision": k == 3,
                "in_formation": k < 2,
            }
        )
    m = episode_metrics(log, 1.0, math.pi / 2)
    assert m["rmse_rho_m"] == pytest.approx(math.sqrt((0 + 0.01 + 0.04 + 0.09) / 4))
    assert m["rmsv_v_mps"] == pytest.approx(math.sqrt((0 + 0.01 + 0.04 + 0.09) / 4))
    assert m["in_formation"] == 0.5 and m["collisions"] == 1 and m["min_clearance_m"] == -1.0
    t = np.arange(0, 5, 0.1)
    ok = t > 2.0
    assert recovery_time(t, ok, 1.0, hold_s=0.5) == pytest.approx(1.1, abs=1e-9)
    assert recovery_time(t, np.zeros_like(ok), 1.0) == math.inf
    clearance = np.where(np.abs(t - 1.2) < 0.35, 0.5 + np.abs(t - 1.2), 5.0)  # closest at 1.2 s
    assert reconvergence_times(t, clearance, ok, engage_m=2.0) == [pytest.approx(0.9, abs=1e-9)]


def test_scene_metrics_and_outcome_from_a_hand_made_log():
    from accompany_gym.metrics import EpisodeLog, episode_metrics, episode_outcome

    log = EpisodeLog()
    for k in range(10):
        log.append(
            {
                "t_s": k / 30, "zeta": [1.0, 1.5708, 0.0], "zeta_desired": [1.0, 1.5708, 0.0],
                "robot_velocity": [1.0, 0.0], "person_velocity": [1.0, 0.0],
                "u_desired": [1.0, 0.0], "robot_pose": [0, 1, 0], "person_pose": [0, 0, 0],
                "min_obstacle_distance_m": 2.0, "person_distance_m": 0.55,
                "collision": k == 9, "collision_with": "bystander" if k == 9 else None,
                "in_formation": k < 5, "bystander_distance_m": [2.0, 1.0, 0.3, 0.0][min(k, 3)],
                "formation_fits": k % 2 == 0, "person_lost": False, "is_success": False,
            }
        )
    m = episode_metrics(log, 1.0, 1.5708)
    assert m["min_bystander_distance_m"] == 0.0
    assert m["intimate_fraction"] == pytest.approx(8 / 10)  # 0.3 and the 7 zeros
    assert m["personal_fraction"] == pytest.approx(9 / 10)
    assert m["fits_fraction"] == pytest.approx(0.5)
    assert m["in_formation_where_fits"] == pytest.approx(3 / 5)  # steps 0, 2, 4 of 0..8
    assert episode_outcome(log) == "collision:bystander"


def test_the_controller_spec_is_the_envs_config_and_every_controller_is_built_from_it():
    """One description of the robot and the scene (agents.base.ControllerSpec): read from an
    env's config, and what the MPC, the PID and the baselines hold."""
    from accompany_gym.sensors.lidar import beam_angles
    from agents import make_policy
    from agents.base import ControllerSpec
    from agents.mpc import MpcPolicy
    from agents.mpc.safety import SafetyConfig

    env = gym.make("SideBySideCrowd-v0", robot={"radius_m": 0.3}, formation={"rho_d_m": 1.2})
    cfg = env.unwrapped.cfg
    spec = ControllerSpec.from_env(env)
    assert (spec.rho_d_m, spec.robot_radius_m) == (1.2, 0.3)
    assert spec.alpha_d_rad == cfg.formation.alpha_d_rad
    assert spec.max_speed_mps == cfg.robot.max_speed_mps
    assert spec.person_radius_m == cfg.person.radius_m
    np.testing.assert_array_equal(spec.lidar_angles, beam_angles(cfg.lidar))
    assert spec.tracker_sample_period_s == max(1.0 / cfg.emtm.rate_hz, cfg.sim_dt_s)
    assert spec.legs == cfg.crowd.legs and spec.privileged is False
    for name in ("mpc-adaptive", "pid", "orca", "dwa"):
        pol = make_policy(name, env)
        assert pol.spec.rho_d_m == 1.2 and pol.spec.robot_radius_m == 0.3, name
        assert pol.tracker.tau == spec.tracker_sample_period_s
    assert make_policy("mpc-adaptive", env).shield.r_robot == 0.3
    # Without a LiDAR model the parts that need one say what to do.
    bare = spec.replace(lidar_angles=None)
    with pytest.raises(ValueError, match="LiDAR's beam angles.*ControllerSpec.from_env"):
        MpcPolicy(bare, safety=SafetyConfig())
    plain = MpcPolicy(bare)  # no safety rows, no shield: needs no LiDAR
    assert plain.safety is None and plain.shield is None
    obs, _ = env.reset(seed=0)
    plain.reset()
    action, _ = plain.predict(obs)
    assert action.shape == (2,) and np.all(np.isfinite(action))


def test_the_policy_registry_takes_new_names_and_refuses_taken_ones():
    from agents import POLICIES, make_policy, register_policy
    from agents.scripted import SlotPursuitPolicy

    with pytest.raises(ValueError, match="unknown policy 'nope'.*mpc-adaptive"):
        make_policy("nope", "SideBySide-v0")
    for taken in ("mpc", "mpc-ltv", "pid"):
        with pytest.raises(ValueError, match="registered already"):
            register_policy(taken, lambda env, **kw: None, "x")
    with pytest.raises(ValueError, match=r"\.npz"):
        register_policy("mine.npz", lambda env, **kw: None, "x")
    built = []

    def build(env, **kwargs):
        built.append(kwargs)
        return SlotPursuitPolicy.for_env(env)

    register_policy("test-slow-pursuit", build, "a test's own controller")
    try:
        pol = make_policy("test-slow-pursuit", "SideBySide-v0", lookahead=1.0)
        assert pol.policy_name == "test-slow-pursuit" and built == [{"lookahead": 1.0}]
        assert POLICIES["test-slow-pursuit"] == "a test's own controller"
    finally:
        from agents import _REGISTRY

        del _REGISTRY["test-slow-pursuit"], POLICIES["test-slow-pursuit"]


def _groups_numpy(clusterer, r, x, y, valid):
    """``ScanClusterer._groups`` as it was in numpy (the reference of its compiled kernel)."""
    idx = valid.nonzero()[0]
    if len(idx) == 0:
        return idx, []
    px, py = x[idx], y[idx]
    jump = np.hypot(px[1:] - px[:-1], py[1:] - py[:-1]) > clusterer.gap
    jump |= (idx[1:] - idx[:-1]) > 1
    starts = np.concatenate([[0], jump.nonzero()[0] + 1])
    ends = np.concatenate([starts[1:], [len(idx)]])
    groups = [list(range(s, e)) for s, e in zip(starts, ends)]
    if (
        clusterer.full_circle
        and len(groups) > 1
        and idx[0] == 0
        and idx[-1] == len(r) - 1
        and math.hypot(px[0] - px[-1], py[0] - py[-1]) <= clusterer.gap
    ):
        groups[0] = groups[-1] + groups[0]
        groups.pop()
    return idx, groups


@pytest.mark.parametrize("fan", ["full", "front"])
def test_compiled_scan_clusters_are_the_numpy_ones(fan):
    """The clusters of ``ScanClusterer`` (their split compiled) against the numpy code it
    replaced, index for index, on 500 random scans of discs and walls: a full turn (clusters
    over its seam, a scan with every beam a return) or a front fan, the person's returns
    excluded; and the clusters' nearest points (``__call__``) follow from them."""
    from accompany_gym.config import LidarConfig
    from accompany_gym.sensors.lidar import RayCaster, beam_angles
    from agents.avoidance import ScanClusterer

    lidar = LidarConfig(num_beams=360, max_range_m=8.0)
    angles = beam_angles(lidar) if fan == "full" else beam_angles(lidar)[90:270]
    caster = RayCaster(angles, lidar.max_range_m)
    rng = np.random.default_rng(51 if fan == "full" else 52)
    seams = 0
    for k in range(500):
        discs = rng.uniform([-5, -5, 0.05], [5, 5, 0.6], size=(int(rng.integers(0, 10)), 3))
        if fan == "full" and k % 3 == 0:
            discs = np.vstack([discs, [-rng.uniform(0.6, 3.0), 0.0, 0.4]])  # over the seam
        walls = rng.uniform(-6, 6, size=(int(rng.integers(0, 3)), 4))
        if k % 50 == 0:  # a closed room: every beam a return
            walls = np.array([[-3, -3, 3, -3], [3, -3, 3, 3], [3, 3, -3, 3], [-3, 3, -3, -3.0]])
        ranges = caster.cast((0.0, 0.0, 0.0), discs[:, :2].copy(), discs[:, 2].copy(), walls)
        ranges = np.minimum(ranges, lidar.max_range_m).astype(np.float32)
        cl = ScanClusterer(angles, lidar.max_range_m, 0.55, float(rng.choice([0.2, 0.3, 0.5])))
        person = None if k % 4 == 0 else (float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2)))
        r = np.asarray(ranges, dtype=np.float64)
        x, y, valid = cl._points(r, person)
        idx, groups = cl._groups(r, x, y, valid)
        idx0, groups0 = _groups_numpy(cl, r, x, y, valid)
        assert np.array_equal(idx, idx0)
        assert [g.tolist() for g in groups] == groups0, k
        seams += any(g[0] > g[-1] for g in groups0 if len(g) > 1)
        obstacles = cl(ranges, person)
        assert [o.n_returns for o in obstacles] == [len(g) for g in groups0]
    assert fan == "front" or seams > 50


def test_the_person_trackers_window_average_is_the_mean_and_the_circular_mean():
    """The EMTM window's average (one pass over samples that keep their heading's cosine and
    sine) against numpy: the mean time and position, the circular mean heading, also across
    the +-pi seam, where a plain mean of the angles would point the other way."""
    rng = np.random.default_rng(7)
    for window in (1, 3, 5):
        t = PersonTracker(1 / 30, 0.2, window=window)
        samples = []
        for k in range(12):
            yaw = float(np.pi - 0.05 + rng.uniform(0.0, 0.1))  # straddles the seam
            yaw = yaw - 2 * np.pi if yaw > np.pi else yaw
            sample = (k / 30, float(rng.normal()), float(rng.normal()), yaw)
            samples.append(sample)
            t._raw.append((*sample[:3], math.cos(yaw), math.sin(yaw)))
            last = np.array(samples[-window:])
            got = t._average()
            np.testing.assert_allclose(got[:3], last[:, :3].mean(axis=0), rtol=0, atol=1e-12)
            want_yaw = math.atan2(np.sin(last[:, 3]).sum(), np.cos(last[:, 3]).sum())
            assert abs(math.remainder(got[3] - want_yaw, 2 * math.pi)) < 1e-12
            assert abs(math.remainder(got[3] - math.pi, 2 * math.pi)) < 0.06
