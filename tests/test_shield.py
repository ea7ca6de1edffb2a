"""The braking shield against independent computations: stopping distances, closed loops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from accompany_gym.config import LidarConfig
from accompany_gym.sensors.lidar import RayCaster, beam_angles
from agents.mpc.shield import BrakingShield, ShieldConfig

LIDAR = LidarConfig(num_beams=360)
ANGLES = beam_angles(LIDAR)
DT = 1 / 30
A = 3.0
CFG = ShieldConfig()


def _shield(**kw):
    return BrakingShield(ShieldConfig(**kw), ANGLES, 10.0, 0.25, 0.2, DT, A, 6.0)


def _wall_scan(x_wall, pose=(0.0, 0.0, 0.0)):
    caster = RayCaster(ANGLES, 10.0)
    seg = np.array([[x_wall, -5.0, x_wall, 5.0]])
    r = caster.cast(pose, np.zeros((0, 2)), np.zeros(0), seg)
    return np.where(np.isfinite(r), r, 10.0).astype(np.float32)


def test_no_obstacle_no_person_keeps_the_command():
    s = _shield()
    v, w = s.filter(1.2, 0.3, 1.2, 0.3, np.full(360, 10.0, np.float32), None, (0.0, 0.0))
    assert (v, w) == (1.2, 0.3) and not s.active


@pytest.mark.parametrize("x_wall", [0.6, 0.8, 1.0, 1.3])
def test_speed_towards_a_wall_respects_the_stopping_distance(x_wall):
    s = _shield()
    v, _ = s.filter(1.5, 0.0, 1.5, 0.0, _wall_scan(x_wall), None, (0.0, 0.0))
    room = x_wall - 0.25 - CFG.obstacle_margin_m

    # Independent: one period at v, then braking at A (sampled at sim_dt_s, so allow one slice).
    def stop(u):
        return u * DT + u * u / (2 * A)

    hardest = 1.5 - A * DT  # it never brakes harder than the drive can in one step
    assert v >= hardest - 1e-12
    if stop(hardest) <= room:
        assert stop(v) <= room + v * CFG.sim_dt_s + 1e-9
    else:  # too late to stop in time: the hardest braking
        assert v == pytest.approx(hardest)
    assert s.active == (stop(1.5) > room)


def test_closed_loop_drive_at_a_wall_never_touches_it():
    s = _shield()
    x, v_prev = 0.0, 0.0
    for _ in range(300):
        v, _ = s.filter(1.5, 0.0, v_prev, 0.0, _wall_scan(4.0, (x, 0.0, 0.0)), None, (0.0, 0.0))
        v = min(max(v, v_prev - A * DT), v_prev + A * DT)  # the drive's limit
        x += v * DT
        v_prev = v
        assert 4.0 - x - 0.25 > 0.0
    assert 4.0 - x - 0.25 == pytest.approx(CFG.obstacle_margin_m, abs=0.06)  # stopped near it
    assert v_prev == pytest.approx(0.0, abs=0.11)


def test_inside_the_margin_it_may_move_away_but_not_closer():
    s = _shield()
    scan = _wall_scan(0.3)  # 0.05 m from the robot's surface, inside the margin
    v_back, _ = s.filter(-0.3, 0.0, 0.0, 0.0, scan, None, (0.0, 0.0))
    assert v_back == -0.3 and not s.active  # safe: passed on, the drive limits it
    v_fwd, _ = s.filter(0.5, 0.0, 0.0, 0.0, scan, None, (0.0, 0.0))
    assert v_fwd == 0.0


def test_person_crossing_ahead_makes_it_brake_and_a_person_beside_does_not():
    s = _shield()
    empty = np.full(360, 10.0, np.float32)
    # The person 0.7 m ahead, walking across the robot's path (heading +y) from its right.
    v, _ = s.filter(1.5, 0.0, 1.5, 0.0, empty, (0.7, -0.4, math.pi / 2), (0.8, 0.0))
    assert s.active and v < 1.5
    # The person 1 m to the left, walking alongside at the robot's speed: no reason to brake.
    v2, _ = s.filter(1.0, 0.0, 1.0, 0.0, empty, (0.0, 1.0, 0.0), (1.0, 0.0))
    assert not s.active and v2 == 1.0


def test_returns_from_the_person_are_not_obstacles():
    caster = RayCaster(ANGLES, 10.0)
    r = caster.cast((0.0, 0.0, 0.0), np.array([[0.6, 0.0]]), np.array([0.2]), np.zeros((0, 4)))
    scan = np.where(np.isfinite(r), r, 10.0).astype(np.float32)
    s = _shield()
    # Walking away ahead of the robot at its speed: the disc is the person, excluded.
    v, _ = s.filter(1.0, 0.0, 1.0, 0.0, scan, (0.6, 0.0, 0.0), (1.0, 0.0))
    assert v == 1.0
    # The same disc unknown (no person estimate): an obstacle, so it brakes.
    v, _ = s.filter(1.0, 0.0, 1.0, 0.0, scan, None, (0.0, 0.0))
    assert v < 1.0


def test_early_exit_gives_the_choice_of_scoring_every_candidate():
    """filter() scores the command alone first and stops when it is safe; the choice must be
    the one made from all candidates' scores (first safe, else the most clearance)."""
    rng = np.random.default_rng(7)
    s = _shield(evade_speed_mps=0.0)
    caster = RayCaster(ANGLES, 10.0)
    braked = kept = 0
    for _ in range(200):
        circles = rng.uniform([-1.5, -1.5], [3.0, 1.5], size=(3, 2))
        r = caster.cast((0.0, 0.0, 0.0), circles, rng.uniform(0.1, 0.4, 3), np.zeros((0, 4)))
        ranges = np.where(np.isfinite(r), r, 10.0).astype(np.float32)
        person = (rng.uniform(-1, 2), rng.uniform(-1.5, 1.5), rng.uniform(-math.pi, math.pi))
        vel = (rng.uniform(0, 1.5), rng.uniform(-0.5, 0.5))
        v_prev, w_prev = rng.uniform(-0.3, 1.5), rng.uniform(-1, 1)
        v_cmd, w_cmd = v_prev + rng.uniform(-0.2, 0.2), w_prev + rng.uniform(-0.3, 0.3)
        v, w = s.filter(v_cmd, w_cmd, v_prev, w_prev, ranges, person, vel)
        # The reference: every candidate scored, as before the early exit.
        v_lo, v_hi = v_prev - A * DT, v_prev + A * DT
        v_t = min(max(v_cmd, v_lo), v_hi)
        w_t = min(max(w_cmd, w_prev - 6.0 * DT), w_prev + 6.0 * DT)
        rr = ranges.astype(np.float64)
        px, py = rr * np.cos(ANGLES), rr * np.sin(ANGLES)
        keep = (rr < 10.0) & (rr > 0) & (np.hypot(px - person[0], py - person[1]) > 0.5)
        keep &= rr < abs(v_t) * DT + v_t * v_t / (2 * s.brake) + 0.25 + CFG.obstacle_margin_m + 0.2
        cands = np.linspace(v_t, min(max(0.0, v_lo), v_hi), CFG.candidates)
        score = s.scores(cands, w_t, px[keep], py[keep], person, vel)
        ok = np.flatnonzero(score >= 0)
        i = int(ok[0]) if len(ok) else int(np.argmax(score))
        # A safe command is passed on as it came (the drive limits it).
        assert (v, w) == ((v_cmd, w_cmd) if i == 0 else (float(cands[i]), float(w_t)))
        assert s.active == (i != 0)
        braked += i != 0
        kept += i == 0
    assert braked >= 10 and kept >= 10  # both branches exercised


def _random_scene(rng, caster):
    circles = rng.uniform([-1.5, -1.5], [3.0, 1.5], size=(3, 2))
    r = caster.cast((0.0, 0.0, 0.0), circles, rng.uniform(0.1, 0.4, 3), np.zeros((0, 4)))
    ranges = np.where(np.isfinite(r), r, 10.0).astype(np.float32)
    person = (rng.uniform(-0.2, 1.2), rng.uniform(-0.8, 0.8), rng.uniform(-math.pi, math.pi))
    vel = (rng.uniform(0, 1.5), rng.uniform(-0.5, 0.5))
    return ranges, person, vel


def test_it_backs_away_only_when_no_forward_speed_is_safe_and_then_safely():
    """Against the shield's own scores, recomputed: an evasion happens only when every forward
    candidate fails, at the slowest reverse speed whose braking path is safe; without the
    evasion (evade_speed_mps=0) the same scenes give the most-clearance forward speed."""
    rng = np.random.default_rng(3)
    s, s0 = _shield(), _shield(evade_speed_mps=0.0)
    caster = RayCaster(ANGLES, 10.0)
    evaded = safe = 0
    for _ in range(400):
        ranges, person, vel = _random_scene(rng, caster)
        v_prev, w_prev = rng.uniform(-0.1, 0.1), rng.uniform(-1, 1)
        v_cmd, w_cmd = v_prev + rng.uniform(0.0, 0.3), w_prev + rng.uniform(-0.3, 0.3)
        v, w = s.filter(v_cmd, w_cmd, v_prev, w_prev, ranges, person, vel)
        v0, _ = s0.filter(v_cmd, w_cmd, v_prev, w_prev, ranges, person, vel)
        rr = ranges.astype(np.float64)
        px, py = rr * np.cos(ANGLES), rr * np.sin(ANGLES)
        keep = (rr < 10.0) & (np.hypot(px - person[0], py - person[1]) > 0.5)
        v_lo, v_hi = v_prev - A * DT, v_prev + A * DT
        v_t = min(max(v_cmd, v_lo), v_hi)
        w_t = min(max(w_cmd, w_prev - 6.0 * DT), w_prev + 6.0 * DT)
        stop = min(max(0.0, v_lo), v_hi)
        fwd = np.linspace(v_t, stop, CFG.candidates)
        fwd_ok = (s.scores(fwd, w_t, px[keep], py[keep], person, vel) >= 0).any()
        fwd_scores = s.scores(fwd, w_t, px[keep], py[keep], person, vel)
        rev = np.linspace(stop, max(v_lo, -0.5), CFG.candidates)[1:]
        rev_scores = s.scores(rev, w_t, px[keep], py[keep], person, vel)
        if v < min(stop, v_t) - 1e-12:  # backed away
            evaded += 1
            assert not fwd_ok and s.evasions == evaded
            assert v >= max(v_lo, -0.5) - 1e-12
            j = int(np.flatnonzero(rev == v)[0])
            if (rev_scores >= 0).any():  # the slowest safe one of the reverse candidates
                safe += 1
                assert rev_scores[j] >= 0 and not (rev_scores[:j] >= 0).any()
            else:  # none safe: the most clearance, more than any forward speed keeps
                assert rev_scores[j] == rev_scores.max() > fwd_scores.max()
        else:
            assert v == v0  # no evasion: the same choice as without it
            if not fwd_ok and max(v_lo, -0.5) < stop - 1e-9:
                assert not (rev_scores >= 0).any() and rev_scores.max() <= fwd_scores.max()
    assert evaded >= 3 and safe >= 1  # the branches were exercised


def test_no_backing_away_without_eyes_behind():
    front = np.linspace(-math.pi / 2, math.pi / 2, 181)  # a 180-degree LiDAR
    s = BrakingShield(ShieldConfig(), front, 10.0, 0.25, 0.2, DT, A, 6.0)
    assert not s.sees_all_round and _shield().sees_all_round
    with pytest.raises(ValueError, match="evade_speed_mps"):
        ShieldConfig(evade_speed_mps=-0.1)


# ----------------------------------------------------------------------------- moving discs


def _disc_scan(cx, cy, r, pose=(0.0, 0.0, 0.0)):
    caster = RayCaster(ANGLES, 10.0)
    out = caster.cast(pose, np.array([[cx, cy]]), np.array([r]), np.zeros((0, 4)))
    return np.where(np.isfinite(out), out, 10.0).astype(np.float32)


def _brute_mover_clearance(v0, w0, mover, shield, horizon_s, h=1e-3):
    """Independent: the robot's braking path (one period at (v0, w0), then braking at the
    shield's rates, then standing) integrated at 1 ms, the disc moving at constant velocity
    with a radius grown by its velocity std times the time; the least surface gap [m]."""
    mx, my, mvx, mvy, mr, ms = mover
    x = y = yaw = 0.0
    v, w, t, best = v0, w0, 0.0, math.inf
    t_end = max(horizon_s, DT + abs(v0) / shield.brake)
    while t < t_end:
        if t >= DT:
            v = math.copysign(max(abs(v) - shield.brake * h, 0.0), v)
            w = math.copysign(max(abs(w) - shield.brake_w * h, 0.0), w)
        x += v * math.cos(yaw) * h
        y += v * math.sin(yaw) * h
        yaw += w * h
        t += h
        qx, qy = mx + mvx * t, my + mvy * t
        best = min(best, math.hypot(x - qx, y - qy) - (mr + ms * t) - 0.25)
    return best


def test_mover_clearance_matches_a_brute_force_rollout():
    """scores() for a moving disc (no static returns, no person) against a 1 ms rollout: the
    same least gap up to the shield's 50 ms sampling (at most 2 m/s of closing x 50 ms)."""
    rng = np.random.default_rng(11)
    s = _shield()
    for _ in range(60):
        mover = np.array([
            rng.uniform(-2, 3), rng.uniform(-2, 2), rng.uniform(-1, 1), rng.uniform(-1, 1),
            rng.uniform(0.1, 0.4), rng.uniform(0.0, 0.3),
        ])
        v0, w0 = rng.uniform(-0.5, 1.5), rng.uniform(-1.5, 1.5)
        score = s.scores(np.array([v0]), w0, np.zeros(0), np.zeros(0), None, (0, 0), mover[None])
        d_now = math.hypot(mover[0], mover[1]) - mover[4] - 0.25
        gap = _brute_mover_clearance(v0, w0, mover, s, CFG.motion_horizon_s)
        assert score[0] == pytest.approx(gap - min(CFG.obstacle_margin_m, d_now), abs=0.1)


def test_a_disc_coming_at_a_standing_robot_makes_it_back_away_and_never_touch():
    """Closed loop: the robot is told to stand still; a disc 2 m ahead comes at it at 0.4 m/s
    for 6 s. Seen as a moving track, the shield backs the robot away (at up to 0.5 m/s) and the
    disc never touches it; seen as static returns (predict_motion off), it stands and is hit."""

    def run(predict):
        s = _shield(predict_motion=predict)
        x, v_prev, gap_min = 0.0, 0.0, math.inf
        for k in range(180):
            cx = 2.0 - 0.4 * k * DT
            ranges = _disc_scan(cx - x, 0.0, 0.3)
            mover = np.array([[cx - x, 0.0, -0.4, 0.0, 0.3, 0.05]])
            v, _ = s.filter(0.0, 0.0, v_prev, 0.0, ranges, None, (0.0, 0.0), mover)
            v = min(max(v, v_prev - A * DT), v_prev + A * DT)
            x += v * DT
            v_prev = v
            gap_min = min(gap_min, (cx - 0.4 * DT) - x - 0.3 - 0.25)
        return gap_min, s.evasions

    gap, evasions = run(True)
    assert gap > 0.0 and evasions > 0
    gap_off, evasions_off = run(False)
    assert gap_off < 0.0 and evasions_off == 0


def test_a_disc_moving_away_does_not_stop_the_robot_but_static_returns_would():
    s = _shield(predict_motion=True)
    ranges = _disc_scan(0.75, 0.0, 0.3)  # 0.2 m gap: less than the robot's braking needs
    away = np.array([[0.75, 0.0, 1.5, 0.0, 0.3, 0.05]])
    v, _ = s.filter(1.0, 0.0, 1.0, 0.0, ranges, None, (0.0, 0.0), away)
    assert v == 1.0 and not s.active  # the disc's returns are the disc, and it leaves
    v_static, _ = s.filter(1.0, 0.0, 1.0, 0.0, ranges, None, (0.0, 0.0), None)
    assert v_static < 1.0
    slow = away.copy()
    slow[0, 2] = 0.1  # below min_moving_speed_mps: a static obstacle, its returns count
    v_slow, _ = s.filter(1.0, 0.0, 1.0, 0.0, ranges, None, (0.0, 0.0), slow)
    assert v_slow == v_static


def test_only_tracks_crossing_the_heading_are_predicted_with_predict_crossing_deg():
    """``predict_crossing_deg``: a disc whose velocity crosses the heading steeper than the
    angle is a mover (its returns are the disc: moving away across, it no longer stops the
    robot), one moving along the heading counts where it is (the same speed as with no
    tracks at all); the two velocity directions are the only difference."""
    ranges = _disc_scan(0.75, 0.0, 0.3)  # 0.2 m gap: less than the robot's braking needs
    v_static, _ = _shield().filter(1.0, 0.0, 1.0, 0.0, ranges, None, (0.0, 0.0), None)
    assert v_static < 1.0
    across = np.array([[0.75, 0.0, 0.3, 1.5, 0.3, 0.05]])  # leaving sideways, 79 deg
    along = np.array([[0.75, 0.0, 1.5, 0.3, 0.3, 0.05]])  # leaving ahead, 11 deg
    for movers, crossing in ((across, True), (along, False)):
        every = _shield(predict_motion=True)
        v_every, _ = every.filter(1.0, 0.0, 1.0, 0.0, ranges, None, (0.0, 0.0), movers)
        assert v_every == 1.0  # with every track predicted, both are leaving discs
        s = _shield(predict_motion=True, predict_crossing_deg=45.0)
        v, _ = s.filter(1.0, 0.0, 1.0, 0.0, ranges, None, (0.0, 0.0), movers)
        assert v == (1.0 if crossing else v_static), crossing
        assert s.active == (not crossing)
    for bad in (-1.0, 90.0, float("nan")):
        for name in ("predict_crossing_deg", "dodge_crossing_deg"):
            with pytest.raises(ValueError, match=name):
                ShieldConfig(**{name: bad})


def test_tracks_are_predicted_only_while_the_plan_breaks_its_rows_with_predict_above_slack():
    """``predict_above_slack_m``: a disc leaving ahead is a mover (the command kept) only when
    the plan's safety slack exceeds the threshold, or there is no plan (inf); below it, its
    returns count where they are, exactly as with no tracks."""
    ranges = _disc_scan(0.75, 0.0, 0.3)
    away = np.array([[0.75, 0.0, 1.5, 0.0, 0.3, 0.05]])
    v_static, _ = _shield().filter(1.0, 0.0, 1.0, 0.0, ranges, None, (0.0, 0.0), None)
    assert v_static < 1.0
    for slack, predicted in ((0.0, False), (0.29, False), (0.3, False), (0.31, True), (math.inf, True)):
        s = _shield(predict_motion=True, predict_above_slack_m=0.3)
        v, _ = s.filter(1.0, 0.0, 1.0, 0.0, ranges, None, (0.0, 0.0), away, None, slack)
        assert v == (1.0 if predicted else v_static), slack
    with pytest.raises(ValueError, match="predict_above_slack_m"):
        ShieldConfig(predict_above_slack_m=-0.1)


def test_motion_settings_are_validated():
    for name in ("min_moving_speed_mps", "motion_horizon_s", "mover_returns_m"):
        with pytest.raises(ValueError, match=name):
            ShieldConfig(**{name: -1.0})


def test_the_mpc_hands_its_lidar_tracks_to_the_shield():
    """With predict_motion the MPC builds a tracker and gives the shield the tracks in the
    robot frame: the scene's moving disc is among them, where it is and as fast as it moves
    (ground truth from the env); with it off (the default) there is no tracker at all."""
    import gymnasium as gym

    import accompany_gym  # noqa: F401
    from accompany_gym.geometry import world_to_body
    from agents import make_policy

    env = gym.make("SideBySide-v0", scenario={"obstacles": {"random_moving": 1}}, noise_free=True)
    assert make_policy("mpc-robust", env).obstacle_tracker is None
    policy = make_policy("mpc-robust", env, shield=ShieldConfig(predict_motion=True))
    obs, _ = env.reset(seed=13)  # the disc within 4 m of the robot from the start
    policy.reset(13)
    world = env.unwrapped.world
    i = int(np.flatnonzero(world.obstacles.moving)[0])
    speeds = []
    for _ in range(240):
        action, _ = policy.predict(obs)
        movers = policy._shield_input[3] if policy._shield_input is not None else None
        x, y, yaw = world.robot_pose()
        cx, cy = world.obstacles.centres[i]
        bx, by = world_to_body(float(cx), float(cy), x, y, yaw)
        if movers is not None and math.hypot(bx, by) < 4.0:
            d = np.hypot(movers[:, 0] - bx, movers[:, 1] - by)
            k = int(np.argmin(d))
            if d[k] < 0.3:  # the disc's track (its centre estimated from one side)
                speeds.append(math.hypot(movers[k, 2], movers[k, 3]))
        obs, _, term, trunc, _ = env.step(action)
        if term or trunc:
            break
    # (A constant-velocity filter lags where the shuttle turns round: the median.)
    true_speed = env.unwrapped.cfg.scenario.obstacles.moving_speed_mps
    assert len(speeds) >= 10
    assert float(np.median(speeds)) == pytest.approx(true_speed, abs=0.1)


def _odom_obs(v, w):
    """What the person tracker reads each step for odometry (no EMTM sample)."""
    return {
        "odom_twist": np.array([v, w], np.float32),
        "emtm_pose": np.zeros(3, np.float32),
        "emtm_status": np.array([0, 0, 1, 0, 5.0], np.float32),
    }


def test_the_robot_pose_some_time_ago_is_on_the_dead_reckoned_path():
    """PersonTracker.robot_pose_at against a brute-force (midpoint-rule) integration of the
    same twists in slices of 0.33 ms or less, at ages that fall on and between control steps
    and beyond the history."""
    from accompany_gym.geometry import relative_pose
    from accompany_gym.perception import PersonTracker

    rng = np.random.default_rng(3)
    twists = [(float(rng.uniform(-0.5, 1.5)), float(rng.uniform(-2, 2))) for _ in range(60)]
    twists = [(float(np.float32(v)), float(np.float32(w))) for v, w in twists]
    trk = PersonTracker(DT, 0.2)
    trk.update(_odom_obs(0.0, 0.0))
    for v, w in twists:
        trk.update(_odom_obs(v, w))
    # Brute force: every step integrated in 100 slices (midpoint rule).
    poses = [(0.0, 0.0, 0.0)]
    x = y = th = 0.0
    for v, w in twists:
        h = DT / 100
        for _ in range(100):
            x += v * math.cos(th + w * h / 2) * h
            y += v * math.sin(th + w * h / 2) * h
            th += w * h
        poses.append((x, y, th))
    assert trk.robot[:2] == pytest.approx(poses[-1][:2], abs=1e-6)
    for steps_ago, frac in [(0, 0.0), (1, 0.0), (2, 0.0), (2, 0.4), (5, 0.75), (29, 0.5)]:
        k = len(twists) - steps_ago  # the pose after step k, then back by frac of a step
        v, w = twists[k - 1]
        bx, by, bth = poses[k - 1]
        h = (1.0 - frac) * DT  # forward from the pose after step k - 1
        for _ in range(1000):
            bx += v * math.cos(bth + w * h / 2000) * h / 1000
            by += v * math.sin(bth + w * h / 2000) * h / 1000
            bth += w * h / 1000
        got = trk.robot_pose_at((steps_ago + frac) * DT)
        assert got[:2] == pytest.approx((bx, by), abs=1e-6)
        assert math.remainder(got[2] - bth, 2 * math.pi) == pytest.approx(0.0, abs=1e-6)
    # Beyond the history (1 s): stepped back along the oldest twist kept.
    assert trk.robot_pose_at(2.0) != trk.robot_pose_at(1.0)
    # The scan's origin is that pose seen from now; a scan of now has none.
    assert trk.scan_origin(0.0) is None and trk.scan_origin(math.nan) is None
    o = trk.scan_origin(2 * DT)
    assert o == pytest.approx(relative_pose(trk.robot_pose_at(2 * DT), trk.robot))


@pytest.mark.parametrize("latency_steps", [0, 3, 6])
def test_a_10hz_scan_late_by_its_latency_still_stops_the_robot_clear_of_a_wall(latency_steps):
    """The controller runs at 30 Hz, the LiDAR at 10 Hz and (here) 0, 0.1 or 0.2 s late: the
    returns are moved to where they are now (the scan's origin from the dead-reckoned path),
    and the robot driving at a wall at full speed stops as clear of it as with a fresh scan
    every step. Without the move it stops on the wall (0 m left) or drives into it."""
    from accompany_gym.perception import PersonTracker

    def drive(compensate):
        s, trk = _shield(), PersonTracker(DT, 0.2)
        trk.update(_odom_obs(0.0, 0.0))
        xs, v_prev, scan, taken = [0.0], 0.0, None, 0
        for k in range(300):
            if k % 3 == 0:  # a new scan, taken latency_steps ago
                taken = max(0, len(xs) - 1 - latency_steps)
                scan = _wall_scan(4.0, (xs[taken], 0.0, 0.0))
            age = (len(xs) - 1 - taken) * DT
            origin = trk.scan_origin(age) if compensate else None
            v, _ = s.filter(1.5, 0.0, v_prev, 0.0, scan, None, (0.0, 0.0), None, origin)
            v = min(max(v, v_prev - A * DT), v_prev + A * DT)
            xs.append(xs[-1] + v * DT)
            v_prev = v
            trk.update(_odom_obs(v, 0.0))
        return min(4.0 - x - 0.25 for x in xs), v_prev

    clearance, v_end = drive(True)
    assert clearance == pytest.approx(CFG.obstacle_margin_m, abs=0.01) and v_end == 0.0
    stale, _ = drive(False)
    assert stale <= 0.001  # what the move prevents

# ---------------------------------------------------------------- the dodge


def _dodger(**kw):
    return BrakingShield(
        ShieldConfig(dodge=True, **kw), ANGLES, 10.0, 0.25, 0.2, DT, A, 6.0,
        max_speed_mps=1.5, max_turn_rate_radps=1.5,
    )


def _closed_loop_dodge(
    shield, disc0, disc_v, r_disc=0.3, steps=150, wall_y=None, person_xy=None, out=None
):
    """Closed loop in the world frame: the MPC asks the robot to stand still; a disc starts
    at ``disc0`` and moves at ``disc_v`` regardless; the robot executes the shield's command
    within the drive's limits (exact unicycle over each period). Returns the least surface
    gap to the disc and to the wall ``y = wall_y`` (if any) over the run, and the dodges.
    ``person_xy``: a person standing there (world frame), seen exactly; ``out`` (a dict) then
    gets the least surface gap to them and the robot's distance from them at the end."""
    from accompany_gym.geometry import unicycle_step, world_to_body

    x = y = yaw = 0.0
    v_prev = w_prev = 0.0
    gap_disc = gap_wall = gap_person = math.inf
    caster = RayCaster(ANGLES, 10.0)
    segs = np.zeros((0, 4)) if wall_y is None else np.array([[-10.0, wall_y, 10.0, wall_y]])
    for k in range(steps):
        cx, cy = disc0[0] + disc_v[0] * k * DT, disc0[1] + disc_v[1] * k * DT
        r = caster.cast((x, y, yaw), np.array([[cx, cy]]), np.array([r_disc]), segs)
        ranges = np.where(np.isfinite(r), r, 10.0).astype(np.float32)
        bx, by = world_to_body(cx, cy, x, y, yaw)
        bvx, bvy = world_to_body(disc_v[0], disc_v[1], 0.0, 0.0, yaw)
        mover = np.array([[bx, by, bvx, bvy, r_disc, 0.05]])
        person = None
        if person_xy is not None:
            px, py = world_to_body(person_xy[0], person_xy[1], x, y, yaw)
            person = (px, py, -yaw)
        v, w = shield.filter(0.0, 0.0, v_prev, w_prev, ranges, person, (0.0, 0.0), mover)
        v = min(max(v, v_prev - A * DT), v_prev + A * DT)
        w = min(max(w, w_prev - 6.0 * DT), w_prev + 6.0 * DT)
        x, y, yaw = unicycle_step(x, y, yaw, v, w, DT)
        v_prev, w_prev = v, w
        cx, cy = disc0[0] + disc_v[0] * (k + 1) * DT, disc0[1] + disc_v[1] * (k + 1) * DT
        gap_disc = min(gap_disc, math.hypot(cx - x, cy - y) - r_disc - 0.25)
        if wall_y is not None:
            gap_wall = min(gap_wall, abs(y - wall_y) - 0.25)
        if person_xy is not None:
            gap_person = min(gap_person, math.hypot(person_xy[0] - x, person_xy[1] - y) - 0.45)
    if out is not None and person_xy is not None:
        out["gap_person"] = gap_person
        out["end_person"] = math.hypot(person_xy[0] - x, person_xy[1] - y)
    return gap_disc, gap_wall, shield.dodges


@pytest.mark.parametrize("turns", [1, 5])
@pytest.mark.parametrize(
    "disc0, disc_v",
    [
        ((1.5, 0.0), (-0.5, 0.0)),  # head-on along the heading
        ((0.0, 1.2), (0.0, -0.5)),  # from the side, across the heading
        ((-1.2, 0.6), (0.45, -0.2)),  # from behind, at an angle
        ((0.8, 0.9), (-0.3, -0.4)),  # diagonally ahead
    ],
)
def test_a_disc_that_never_yields_is_dodged_where_braking_is_hit(disc0, disc_v, turns):
    """The dodge steps out of a disc's way that would hit a standing robot (by its speed
    alone, or with the turn grid); without it the shield (static returns) is hit."""
    gap, _, dodges = _closed_loop_dodge(_dodger(dodge_turns=turns), disc0, disc_v)
    assert dodges > 0 and gap > 0.0
    gap_brake, _, _ = _closed_loop_dodge(_shield(), disc0, disc_v)
    assert gap_brake < 0.0


@pytest.mark.parametrize("turns", [1, 5])
def test_the_dodge_keeps_clear_of_a_wall_beside_it(turns):
    """A disc comes from the left with a wall 0.6 m to the right: the dodge may not escape
    into the wall (it is in the scan), so it goes ahead or back, clear of both."""
    gap, gap_wall, dodges = _closed_loop_dodge(
        _dodger(dodge_turns=turns), (0.0, 1.2), (0.0, -0.5), wall_y=-0.6
    )
    assert dodges > 0
    assert gap > 0.0 and gap_wall > 0.0


def test_the_dodge_leaves_the_command_alone_when_standing_is_safe():
    s = _dodger()
    ranges = np.full(360, 10.0, np.float32)
    passing = np.array([[2.0, 1.5, 0.0, 0.5, 0.3, 0.05]])  # moves away sideways
    slow = np.array([[0.9, 0.0, -0.1, 0.0, 0.3, 0.05]])  # slower than min_moving_speed_mps
    for movers in (passing, slow, np.zeros((0, 6))):
        assert s.filter(0.8, 0.2, 0.8, 0.2, ranges, None, (0.0, 0.0), movers) == (0.8, 0.2)
        assert not s.active
    assert s.dodges == 0


def test_the_dodge_needs_the_robot_limits_and_valid_settings():
    with pytest.raises(ValueError, match="max_speed_mps"):
        BrakingShield(ShieldConfig(dodge=True), ANGLES, 10.0, 0.25, 0.2, DT, A, 6.0)
    for name in ("dodge_trigger_s", "dodge_horizon_s"):
        with pytest.raises(ValueError, match=name):
            ShieldConfig(**{name: 0.0})
    with pytest.raises(ValueError, match="dodge_speeds"):
        ShieldConfig(dodge_speeds=1)


def _closed_loop_person(shield, person0, person_v, steps=120):
    """The MPC asks the robot to stand; the person walks straight at constant velocity
    (world frame = the robot's start frame), seen exactly; the least surface gap."""
    from accompany_gym.geometry import unicycle_step, world_to_body

    x = y = yaw = 0.0
    v_prev = w_prev = 0.0
    gap = math.inf
    heading = math.atan2(person_v[1], person_v[0])
    speed = math.hypot(*person_v)
    free = np.full(360, 10.0, np.float32)
    for k in range(steps):
        hx, hy = person0[0] + person_v[0] * k * DT, person0[1] + person_v[1] * k * DT
        bx, by = world_to_body(hx, hy, x, y, yaw)
        person = (bx, by, heading - yaw)
        v, w = shield.filter(0.0, 0.0, v_prev, w_prev, free, person, (speed, 0.0), None)
        v = min(max(v, v_prev - A * DT), v_prev + A * DT)
        w = min(max(w, w_prev - 6.0 * DT), w_prev + 6.0 * DT)
        x, y, yaw = unicycle_step(x, y, yaw, v, w, DT)
        v_prev, w_prev = v, w
        hx, hy = person0[0] + person_v[0] * (k + 1) * DT, person0[1] + person_v[1] * (k + 1) * DT
        gap = min(gap, math.hypot(hx - x, hy - y) - 0.45)
    return gap, shield.dodges


def test_a_person_walking_into_the_standing_robot_is_dodged_only_with_dodge_person():
    """The person crosses the robot's place from its left at 0.8 m/s: with ``dodge_person``
    the robot gets out of the way by its speed; without it the shield lets it stand (its
    braking path is safe) and the person walks into it."""
    gap, dodges = _closed_loop_person(_dodger(), (0.0, 1.3), (0.0, -0.8))
    assert dodges > 0 and gap > 0.0
    gap_off, dodges_off = _closed_loop_person(_dodger(dodge_person=False), (0.0, 1.3), (0.0, -0.8))
    assert dodges_off == 0 and gap_off < 0.0


def test_the_dodge_stands_down_near_a_wall_with_dodge_clear():
    """``dodge_clear_m``: a static return within it (the wall 0.35 m from the robot's
    surface) keeps the dodge off, and the disc from the side hits the braking robot; in the
    open the same setting dodges it."""
    gap, _, _ = _closed_loop_dodge(_dodger(dodge_clear_m=1.0), (0.0, 1.2), (0.0, -0.5), wall_y=-0.6)
    assert gap < 0.0  # (once the disc has passed through, nothing threatens: dodges after)
    gap_open, _, dodges_open = _closed_loop_dodge(_dodger(dodge_clear_m=1.0), (0.0, 1.2), (0.0, -0.5))
    assert dodges_open > 0 and gap_open > 0.0


def test_compiled_scores_are_the_numpy_scores_bit_for_bit():
    """Without moving discs the shield scores its candidates in one compiled loop; the scores
    are :meth:`BrakingShield.scores`' (numpy) to the last bit: speeds forwards, backwards and
    zero, turn rates straight (|w| <= 1e-6 for the person's walk), slow and at the limit,
    returns none, few and many, near and inside the margins, the person absent, standing,
    walking straight and turning; the shield's choice over a closed loop is the same too."""
    rng = np.random.default_rng(5)
    seen = {"no returns": 0, "no person": 0, "straight person": 0, "unsafe": 0, "safe": 0}
    seen["returns by the path"] = 0
    for trial in range(800):
        s = _shield(person_margin_m=float(rng.choice([0.0, 0.08, 0.3])))
        k = int(rng.integers(1, 8))
        cands = rng.uniform(-0.6, 1.5, k)
        if trial % 6 == 0:
            cands[0] = 0.0
        w_t = float(rng.choice([0.0, rng.uniform(-2, 2), 1e-7]))
        n = int(rng.choice([0, 1, 5, 40]))
        px, py = rng.uniform(-3, 3, n), rng.uniform(-3, 3, n)
        if n and trial % 2:  # returns right by the paths: the scores then show their last bits
            x, y, _, _ = s._paths(cands, w_t)
            pick = rng.integers(0, x.size, n)
            px = x.ravel()[pick] + rng.normal(0, 1e-4, n)
            py = y.ravel()[pick] + rng.normal(0, 1e-4, n)
            seen["returns by the path"] += 1
        person = None
        velocity = (0.0, 0.0)
        if trial % 5:
            person = (float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2)), float(rng.uniform(-4, 4)))
            velocity = (float(rng.uniform(0, 1.6)), float(rng.choice([0.0, 5e-7, rng.uniform(-1.5, 1.5)])))
        ref = s.scores(cands, w_t, px, py, person, velocity)
        ours = s._scores(cands, w_t, px, py, person, velocity, None)
        assert ours.tobytes() == ref.tobytes(), (trial, ref, ours)
        seen["no returns"] += n == 0
        seen["no person"] += person is None
        seen["straight person"] += person is not None and abs(velocity[1]) <= 1e-6
        seen["unsafe"] += int(np.sum(ref < 0))
        seen["safe"] += int(np.sum(ref >= 0))
    assert min(seen.values()) >= 50, seen


def test_the_plan_slack_gate_keeps_the_scene_expert_off_a_walker_crossing_its_heading():
    """``SideBySideCrossing-v0`` with the companion person, seed 1049: the scene expert's plan
    broke its safety rows by 0.6-0.9 m while it drove at 1.5 m/s at a walker crossing its
    heading; the shield, checking the returns where they were, let it on until no braking could
    stop in time (a contact of the robot's own at step 178). Predicting the tracks while the
    plan's slack exceeds 0.3 m, it stops short (no contact through step 230). Both with the
    rows' margin of before the passer-by's (``SafetyConfig.passer_margin_m`` None), with which
    the recorded contact happens; with it the expert does not meet the walker there."""
    import dataclasses

    from scene_episodes import first_contact

    from agents import _safety_config

    companion = {"person": {"companion": True}}
    rows = dataclasses.replace(_safety_config("mpc-adaptive"), passer_margin_m=None)
    gate = ShieldConfig(predict_motion=True, predict_above_slack_m=0.3)
    kw = {"env_kwargs": companion, "safety": rows}
    assert first_contact("SideBySideCrossing-v0", 1049, 230, **kw) == (178, "bystander", "robot")
    assert first_contact("SideBySideCrossing-v0", 1049, 230, shield=gate, **kw) is None


def test_the_expert_takes_its_trackers_settings_from_tracker_config():
    """``tracker_config`` reaches every LiDAR tracker the scene expert builds (the rows' and
    the formation's own), whose tracks then carry both models; without it the default; a
    wrong type or a tracker given as well is refused with what to do."""
    import gymnasium as gym

    import accompany_gym  # noqa: F401
    from agents import make_policy
    from agents.tracking import MultiTargetTracker, TrackerConfig

    env = gym.make("SideBySide-v0")
    imm = TrackerConfig(manoeuvre_accel_std_mps2=6.0)
    pol = make_policy("mpc-adaptive", env, tracker_config=imm)
    assert pol.obstacle_tracker.cfg is imm and pol.formation.obstacle_tracker.cfg is imm
    assert make_policy("mpc-adaptive", env).obstacle_tracker.cfg == TrackerConfig()
    obs, _ = env.reset(seed=3)
    pol.reset(3)
    seen = []
    for _ in range(300):
        obs, *_ = env.step(pol.predict(obs)[0])
        seen += [t.manoeuvre_probability for t in pol.obstacle_tracker.confirmed]
    assert seen and 0.0 < min(seen) and max(seen) < 1.0  # the tracks carry both models
    with pytest.raises(TypeError, match="TrackerConfig"):
        make_policy("mpc-adaptive", env, tracker_config={"manoeuvre_accel_std_mps2": 6.0})
    own = MultiTargetTracker(np.zeros(4), 10.0)
    with pytest.raises(ValueError, match="either obstacle_tracker or tracker_config"):
        make_policy("mpc-adaptive", env, tracker_config=imm, obstacle_tracker=own)


def test_the_dodge_s_person_gap_at_the_hold_s_end_is_the_closed_form():
    """``_person_gap_at_hold``: a robot already at its command (no ramp) driving straight
    ends the hold at (v T, 0), or on the arc of radius v / w; the person walking straight or
    on an arc is where the unicycle's closed form puts them."""
    s = _dodger(dodge_choice="person")
    T = s.cfg.dodge_horizon_s
    for v, w in ((0.8, 0.0), (-0.4, 0.0), (0.6, 0.9), (1.2, -1.5)):
        for person, (vh, wh) in (((1.0, 1.2, 0.3), (0.9, 0.0)), ((-0.5, 2.0, -1.0), (1.1, 0.7))):
            x, y, t = s._dodge_paths(v, w, np.array([v]), np.array([w]))
            got = float(s._person_gap_at_hold(x, y, t, person, (vh, wh))[0])
            t_end = math.ceil(T / s.cfg.sim_dt_s - 1e-9) * s.cfg.sim_dt_s
            if w == 0.0:
                rx, ry = v * t_end, 0.0
            else:
                rx, ry = v / w * math.sin(w * t_end), v / w * (1.0 - math.cos(w * t_end))
            hx, hy, hyaw = person
            if wh == 0.0:
                qx, qy = hx + vh * t_end * math.cos(hyaw), hy + vh * t_end * math.sin(hyaw)
            else:
                qx = hx + vh / wh * (math.sin(hyaw + wh * t_end) - math.sin(hyaw))
                qy = hy - vh / wh * (math.cos(hyaw + wh * t_end) - math.cos(hyaw))
            # The path is integrated in sim_dt_s steps (heading at each step's start): within
            # the Euler error of a few centimetres, not the closed form to the last bit.
            assert got == pytest.approx(math.hypot(rx - qx, ry - qy), abs=0.05)
    with pytest.raises(ValueError, match="dodge_choice"):
        ShieldConfig(dodge_choice="nearest")


@pytest.mark.parametrize("person", [(1.2, 1.3), (2.0, 1.0), (1.0, 0.9), (0.5, 1.2)])
def test_the_dodge_by_the_person_ends_nearer_them(person):
    """A disc comes head-on; the person stands ahead on the left, out of its way. Nearest
    the command (stand), the dodge backs away in front of the disc; by the person it takes
    the dodge that ends its hold nearest them: both keep clear of the disc and of the
    person, the second ends nearer the person (0.20-0.29 m in these four layouts)."""
    disc0, disc_v = (1.6, 0.0), (-0.45, 0.0)
    by_cmd: dict = {}
    by_person: dict = {}
    g_cmd, _, n_cmd = _closed_loop_dodge(
        _dodger(dodge_turns=5), disc0, disc_v, steps=90, person_xy=person, out=by_cmd
    )
    g_per, _, n_per = _closed_loop_dodge(
        _dodger(dodge_turns=5, dodge_choice="person"), disc0, disc_v, steps=90,
        person_xy=person, out=by_person,
    )
    assert n_cmd > 0 and n_per > 0
    assert min(g_cmd, g_per) > 0.0 and min(by_cmd["gap_person"], by_person["gap_person"]) > 0.0
    assert by_person["end_person"] < by_cmd["end_person"] - 0.15
