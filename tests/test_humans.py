"""Person motions: walk model, limits, the paper's scenarios, seeding, avoidance, replay."""

from __future__ import annotations

import math

import numpy as np
import pytest

from accompany_gym.config import PersonConfig
from accompany_gym.config_base import ConfigError
from accompany_gym.data import DATA_DIR, RECORDINGS, recording_path
from accompany_gym.geometry import wrap_angle
from accompany_gym.humans import MOTIONS, Walker, make_motion
from accompany_gym.humans.replay import ReplayMotion, load_tracks
from accompany_gym.world.obstacles import ObstacleSet

DATA = DATA_DIR / "ethucy"
DT = 1 / 30
LIM = PersonConfig()


def _roll(name, params=None, seconds=40.0, seed=0, obstacles=None, dt=DT):
    m = make_motion(name, params)
    m.reset(np.random.default_rng(seed), LIM, dt)
    w = Walker(m, LIM, dt)
    states = [w.state]
    for _ in range(int(seconds / dt)):
        states.append(w.step(obstacles))
        if m.finished(w.t):
            break
    return np.array([(s.x, s.y, s.yaw, s.v, s.w) for s in states])


SCRIPTED = ["line", "circle", "figure8", "turns", "stop_and_go", "random_walk", "waypoints"]


@pytest.mark.parametrize("name", SCRIPTED)
def test_motions_obey_the_walk_model_and_limits(name):
    tr = _roll(name)
    d = np.diff(tr[:, :2], axis=0)
    step = np.hypot(d[:, 0], d[:, 1])
    # Eq. 2 integrated exactly: the chord points along yaw + w dt / 2 and has length ~ v dt.
    moving = step > 1e-6
    chord_dir = np.arctan2(d[:, 1], d[:, 0])
    mid = tr[1:, 2] - tr[1:, 4] * DT / 2
    err = np.abs([wrap_angle(a) for a in chord_dir[moving] - mid[moving]])
    assert np.max(err) < 1e-6
    assert np.allclose(step, tr[1:, 3] * DT * np.sinc(tr[1:, 4] * DT / 2 / np.pi), atol=1e-9)
    assert np.all(tr[:, 3] >= 0) and np.max(tr[:, 3]) <= LIM.max_speed_mps + 1e-12
    assert np.max(np.abs(tr[:, 4])) <= LIM.max_turn_rate_radps + 1e-12
    assert np.max(np.abs(np.diff(tr[:, 3]))) <= LIM.max_accel_mps2 * DT + 1e-12


def test_random_walk_is_seeded():
    a = _roll("random_walk", seed=3)
    b = _roll("random_walk", seed=3)
    c = _roll("random_walk", seed=4)
    assert np.array_equal(a, b)
    assert not np.allclose(a[-1], c[-1])


def test_random_walk_does_not_depend_on_the_step():
    """Randomness is tied to time, so a coarse preview follows the fine walk closely."""
    for seed in range(5):
        fine = _roll("random_walk", seed=seed, seconds=20.0, dt=1 / 60)
        coarse = _roll("random_walk", seed=seed, seconds=20.0, dt=0.1)  # the env's preview step
        assert np.hypot(*(fine[-1, :2] - coarse[-1, :2])) < 0.3


def test_line_speed_steps_fig4a():
    tr = _roll("line", {"speed_mps": 1.0, "speed_changes": ((7.0, 1.4), (14.0, 0.6))}, seconds=20)
    t = np.arange(len(tr)) * DT
    assert np.allclose(tr[(t > 2) & (t < 6.9), 3], 1.0)
    assert np.allclose(tr[(t > 7.5) & (t < 13.9), 3], 1.4)
    assert np.allclose(tr[t > 14.5, 3], 0.6)
    assert np.allclose(tr[:, 1], 0.0) and np.allclose(tr[:, 2], 0.0)


def test_circle_fig4c_radius_and_speed_doubling():
    tr = _roll(
        "circle",
        {"radius_m": 3.0, "speed_mps": 0.5, "speed_changes": ((10.0, 1.0),), "direction": "cw"},
        seconds=25,
    )
    centre = np.array([0.0, -3.0])  # turning right from the origin heading +x
    r = np.hypot(tr[:, 0] - centre[0], tr[:, 1] - centre[1])
    assert np.max(np.abs(r - 3.0)) < 0.02
    t = np.arange(len(tr)) * DT
    assert np.allclose(tr[(t > 1) & (t < 9.9), 3], 0.5)
    assert np.allclose(tr[t > 11, 3], 1.0)
    assert np.allclose(tr[t > 14, 4], -1.0 / 3.0, atol=2e-3)


def test_figure8_closes_after_one_lap_with_time_varying_speed_and_turn_rate():
    m = make_motion("figure8")
    lap = m.lap_time_s()
    tr = _roll("figure8", seconds=lap)
    assert np.hypot(*(tr[-1, :2] - tr[0, :2])) < 0.15
    assert tr[:, 3].min() < 0.62 and tr[:, 3].max() > 0.98  # 0.8 +- 0.2 m/s
    assert tr[:, 4].min() < -0.2 and tr[:, 4].max() > 0.2  # both lobes
    # Stays on the lemniscate x^2+y^2)^2 = a^2 (x^2 - y^2) within centimetres.
    a = 8.0
    x, y = tr[:, 0], tr[:, 1]
    implicit = (x**2 + y**2) ** 2 - a**2 * (x**2 - y**2)
    assert np.max(np.abs(implicit)) / a**3 < 0.02


def test_turns_fig8_reverse_direction_quickly():
    tr = _roll("turns", seconds=30)
    t = np.arange(len(tr)) * DT
    before = tr[np.argmin(np.abs(t - 9.0)), 2]
    after = tr[np.argmin(np.abs(t - 12.5)), 2]
    assert abs(wrap_angle(after - before)) > math.pi - 0.05
    assert tr[(t > 3) & (t < 8), 3].std() > 0.1  # continuous speed changes


def test_stop_and_go_stops():
    tr = _roll("stop_and_go", seconds=20)
    t = np.arange(len(tr)) * DT
    assert np.allclose(tr[(t > 7.0) & (t < 8.9), 3], 0.0)
    assert np.allclose(tr[(t > 2) & (t < 5.9), 3], 1.0)


def test_person_walks_around_an_obstacle_on_its_path():
    obs = ObstacleSet()
    obs.add_circle(6.0, 0.05, 0.4)
    tr = _roll("line", {"speed_mps": 1.2}, seconds=14, obstacles=obs)
    clearance = np.hypot(tr[:, 0] - 6.0, tr[:, 1] - 0.05) - 0.4 - LIM.radius_m
    assert clearance.min() > 0.05
    assert tr[-1, 0] > 14.0  # it got past and kept walking
    assert abs(wrap_angle(tr[-1, 2])) < 0.1  # back on its intended heading
    # Without the obstacle the same walk would have gone straight through it.
    free = _roll("line", {"speed_mps": 1.2}, seconds=14)
    assert (np.hypot(free[:, 0] - 6.0, free[:, 1] - 0.05) - 0.4 - LIM.radius_m).min() < 0


def test_a_person_squeezed_against_a_wall_walks_along_it_never_facing_into_it():
    # A wall on the right and an obstacle ahead-left: stepping round the obstacle turns the
    # person into the wall. Pressed against it they must walk along it, the way they go (a
    # body sliding sideways while facing the wall breaks eq. 2, which the robot's estimate
    # of the person's speed rests on), and leave it once past.
    obs = ObstacleSet()
    obs.add_segment(-5.0, -0.6, 30.0, -0.6)
    obs.add_circle(5.0, 0.3, 0.4)
    tr = _roll("line", {"speed_mps": 1.0}, seconds=14, obstacles=obs)
    assert (tr[:, 1] - LIM.radius_m).min() >= -0.6 - 1e-9  # never into the wall
    touching = tr[:, 1] - LIM.radius_m <= -0.6 + 1e-9
    assert touching.any()  # the scene does press the person against the wall
    assert np.sin(tr[touching, 2]).min() >= -1e-9  # ... never facing into it there
    assert touching.sum() * DT < 0.5  # ... and not left hugging it
    assert (np.hypot(tr[:, 0] - 5.0, tr[:, 1] - 0.3) - 0.4 - LIM.radius_m).min() > 0.0
    assert tr[-1, 0] > 12.0 and abs(wrap_angle(tr[-1, 2])) < 0.1  # past, on its heading
    assert np.max(np.abs(tr[:, 4])) <= LIM.max_turn_rate_radps + 1e-12


def test_a_person_whose_way_meets_the_wall_beside_a_door_slides_along_it_and_through():
    # A wall at y = 1.8 with a 1.2 m door at x = 11.4..12.6; the straight line to the next
    # waypoint (12, 5) meets the wall right of the door. The person slides along the wall
    # the way they mean to go and walks through (a walker facing into the wall stood there).
    obs = ObstacleSet()
    obs.add_segment(-10.0, 1.8, 11.4, 1.8)
    obs.add_segment(12.6, 1.8, 30.0, 1.8)
    for start_x in (13.4, 14.0, 10.6):
        pts = ((start_x, -2.0), (start_x, 0.0), (12.0, 5.0))
        tr = _roll("waypoints", {"points": pts}, seconds=20, obstacles=obs)
        assert (np.abs(tr[:, 1] - 1.8) >= LIM.radius_m - 1e-9)[np.abs(tr[:, 0] - 12.0) > 0.6].all()
        assert tr[-1, 1] > 4.5 and abs(tr[-1, 0] - 12.0) < 0.2, start_x


def test_every_motion_is_registered():
    assert set(SCRIPTED) | {"replay"} == set(MOTIONS)


def test_bad_motion_parameters():
    with pytest.raises(ConfigError, match="unknown key"):
        make_motion("line", {"speed": 2})
    m = make_motion("line", {"speed_mps": 2.5})
    with pytest.raises(ConfigError, match="outside"):
        m.reset(np.random.default_rng(0), LIM, DT)
    with pytest.raises(ConfigError, match="PersonConfig.max_speed_mps must be <= 2.0"):
        PersonConfig(max_speed_mps=3.0)


# ----------------------------------------------------------------------------- replay


def _write_csv(tmp_path, yaw=False, n=80, header=True):
    t = np.arange(n) * 0.25
    x = 1.1 * t
    y = 0.5 * np.sin(0.3 * t)
    rows = [t, x, y] + ([np.full(n, 0.1)] if yaw else [])
    p = tmp_path / "walk.csv"
    text = ("t,x,y" + (",yaw" if yaw else "") + "\n") if header else ""
    text += "\n".join(",".join(f"{v:.6f}" for v in r) for r in np.column_stack(rows))
    p.write_text(text)
    return p


def test_replay_csv_resampled_smoothly_with_heading_from_motion(tmp_path):
    path = _write_csv(tmp_path)
    tr = _roll("replay", {"path": str(path)}, seconds=30)
    assert len(tr) == pytest.approx(19.75 / DT, abs=2)
    # Follows the recording: x = 1.1 t.
    t = np.arange(len(tr)) * DT
    mid = (t > 2) & (t < 17)
    assert np.max(np.abs(tr[mid, 0] - 1.1 * t[mid])) < 0.02
    # Heading from the motion, and no jumps in speed (smooth resampling).
    vel_dir = np.arctan2(np.gradient(tr[:, 1]), np.gradient(tr[:, 0]))
    assert np.max(np.abs(np.array([wrap_angle(a) for a in vel_dir[mid] - tr[mid, 2]]))) < 0.02
    assert np.max(np.abs(np.diff(tr[mid, 3]))) < 0.01


def test_replay_csv_with_yaw_column_uses_it(tmp_path):
    path = _write_csv(tmp_path, yaw=True, header=False)
    tr = _roll("replay", {"path": str(path), "fmt": "csv"}, seconds=5)
    assert np.allclose(tr[:, 2], 0.1, atol=1e-9)


def test_replay_errors_are_clear(tmp_path):
    with pytest.raises(ConfigError, match="cannot read replay file"):
        make_motion("replay", {"path": str(tmp_path / "missing.txt")})
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y\n0,0,0\n1,a,b\n")
    with pytest.raises(ConfigError, match="not numbers"):
        make_motion("replay", {"path": str(bad)})
    short = tmp_path / "short.csv"
    short.write_text("t,x,y\n0,0,0\n0.5,0.5,0\n")
    m = make_motion("replay", {"path": str(short)})
    with pytest.raises(ConfigError, match="no walking track"):
        m.reset(np.random.default_rng(0), LIM, DT)
    assert make_motion("replay", {}).cfg.recording == "crowds_zara02"  # the default
    with pytest.raises(ConfigError, match="not both"):
        make_motion("replay", {"path": str(short), "recording": "biwi_hotel"})


def test_shipped_recordings_are_named_and_unknown_names_list_them():
    for name in RECORDINGS:
        assert recording_path(name).stat().st_size > 100_000
    m = make_motion("replay", {"recording": "biwi_hotel"})
    assert m.tracks == load_tracks(DATA / "biwi_hotel.txt")
    with pytest.raises(ConfigError, match="unknown recording 'hotel'.*biwi_hotel"):
        make_motion("replay", {"recording": "hotel"})


def test_ethucy_tracks_load_with_detected_frame_step():
    hotel = load_tracks(DATA / "biwi_hotel.txt")
    eth = load_tracks(DATA / "biwi_eth.txt")
    assert len(hotel) > 300 and len(eth) > 300
    # 0.4 s per annotation whatever the frame step (10 in hotel, 6 in eth).
    for tracks in (hotel, eth):
        dts = np.concatenate([np.diff(tr.t) for tr in tracks if len(tr.t) > 2])
        assert np.median(dts) == pytest.approx(0.4)


def test_ethucy_replay_picks_longest_walking_track_and_stays_human():
    m = make_motion("replay", {"path": str(DATA / "biwi_eth.txt")})
    m.reset(np.random.default_rng(0), LIM, DT)
    assert isinstance(m, ReplayMotion) and m.track is not None
    walking = m._walking(LIM)
    assert m.track.duration_s == pytest.approx(max(tr.duration_s for tr in walking), abs=DT)
    assert np.max(m.track.v) <= LIM.max_speed_mps
    # Random track choice per reset is seeded.
    r = make_motion("replay", {"path": str(DATA / "biwi_hotel.txt"), "random_track": True})
    ids = []
    for seed in range(6):
        r.reset(np.random.default_rng(seed), LIM, DT)
        ids.append(r.track.person_id)
    r.reset(np.random.default_rng(0), LIM, DT)
    assert r.track.person_id == ids[0]
    assert len(set(ids)) > 1
    with pytest.raises(ConfigError, match="person_id 999999 is not in"):
        make_motion("replay", {"path": str(DATA / "biwi_hotel.txt"), "person_id": 999999})


def test_random_track_replay_never_fails_a_reset():
    """Some ETH tracks are faster than the person's limit: a random pick sets them aside and
    draws another (it used to raise on ~10 % of resets of biwi_eth), and stays seeded."""
    m = make_motion("replay", {"path": str(DATA / "biwi_eth.txt"), "random_track": True})
    ids = []
    for seed in range(40):
        m.reset(np.random.default_rng(seed), LIM, DT)
        assert np.max(m.track.v) <= LIM.max_speed_mps + 1e-9
        ids.append(m.track.person_id)
    m.reset(np.random.default_rng(7), LIM, DT)
    assert m.track.person_id == ids[7]


def test_random_track_replay_with_only_fast_tracks_says_what_to_change(tmp_path):
    t = np.arange(80) * 0.25
    fast = tmp_path / "fast.csv"  # 2.5 m/s, above the default 2 m/s limit
    fast.write_text("t,x,y\n" + "\n".join(f"{a:.6f},{2.5 * a:.6f},0" for a in t))
    m = make_motion("replay", {"path": str(fast), "random_track": True})
    with pytest.raises(ConfigError, match="every walking track .* is faster than"):
        m.reset(np.random.default_rng(0), LIM, DT)


@pytest.mark.parametrize("name", SCRIPTED)
def test_preview_is_the_same_walk_as_stepping(name):
    m = make_motion(name)
    m.reset(np.random.default_rng(0), LIM, 0.1)
    s, x, y, yaw = Walker(m, LIM, 0.1).preview(30.0, 0.1)
    w = Walker(m, LIM, 0.1)
    for k in range(1, len(x)):
        st = w.step(None)
        assert (st.x, st.y) == pytest.approx((x[k], y[k]), abs=1e-9)
        assert w.s == pytest.approx(s[k], abs=1e-9)


def test_random_walk_vectorised_preview_follows_the_walk():
    for seed in range(5):
        m = make_motion("random_walk")
        m.reset(np.random.default_rng(seed), LIM, 1 / 30)
        s, x, y, _ = m.nominal_path(20.0)
        walk = _roll("random_walk", seed=seed, seconds=20.0, dt=1 / 30)
        # Compare at equal times (the preview's grid is 0.1 s).
        k = np.arange(0, len(walk), 3)[: len(x)]
        gap = np.hypot(walk[k, 0] - x[: len(k)], walk[k, 1] - y[: len(k)])
        assert gap.max() < 0.5


def test_tiny_replay_files_cannot_ask_for_huge_walks_and_encodings_are_handled(tmp_path):
    """A 22-byte CSV spanning 10^7 s used to ask for GiBs; an ETH frame gap became a
    400,000 s walk; UTF-16, Latin-1 or binary files raised UnicodeDecodeError."""
    huge = tmp_path / "huge.csv"
    huge.write_text("t,x,y\n0,0,0\n1e7,1,1\n")
    with pytest.raises(ConfigError, match="a gap of 10000000.0 s"):
        load_tracks(huge)
    long = tmp_path / "long.csv"
    long.write_text("t,x,y\n" + "\n".join(f"{k},{0.5 * k},0" for k in range(4000)))
    with pytest.raises(ConfigError, match="spans 3999 s, more than max_duration_s"):
        load_tracks(long)
    # ETH/UCY: person 1 walks 20 s, leaves for 40,000 s, comes back for 4 s.
    rows = [(10 * k, 1, 0.5 * k * 0.4, 0.0) for k in range(51)]
    rows += [(10 * (51 + 100_000 + k), 1, 100.0 + 0.4 * k, 0.0) for k in range(10)]
    eth = tmp_path / "gap.txt"
    eth.write_text("\n".join(" ".join(str(v) for v in r) for r in rows))
    (track,) = load_tracks(eth)
    assert track.gaps == 1 and track.duration_s == pytest.approx(20.0)
    text = "t,x,y,yaw\n" + "\n".join(f"{0.25 * k},{0.3 * k},0,0" for k in range(40))
    ref = load_tracks(_write(tmp_path / "plain.csv", text.encode()))[0]
    for name, raw in (
        ("utf16.csv", text.encode("utf-16")),
        ("latin1.csv", ("# caf\u00e9 \u00e0 Z\u00fcrich\n" + text).encode("latin-1")),
        ("bom.csv", text.encode("utf-8-sig")),
    ):
        got = load_tracks(_write(tmp_path / name, raw))[0]
        assert np.array_equal(got.xy, ref.xy), name
    with pytest.raises(ConfigError, match="is binary, not text"):
        load_tracks(_write(tmp_path / "bin.csv", bytes(range(256))))


def _write(path, raw: bytes):
    path.write_bytes(raw)
    return path


def test_every_replayed_track_obeys_the_walk_model_limits():
    """Every track of every shipped recording, as the replay motion plays it: the turn rate
    within 3 rad/s and the turn acceleration within 12 rad/s^2 (a walker who stood and walked
    off used to turn at up to 12 rad/s); tracks a reset may pick are also within the speed and
    acceleration limits (the others are set aside, and refused by person_id)."""
    from accompany_gym.humans.replay import _resample_cached, _within_speed_limit

    worst_w = worst_dw = 0.0
    usable = 0
    for name in RECORDINGS:
        for tr in load_tracks(recording_path(name)):
            if tr.duration_s < 2 * DT:
                continue
            r = _resample_cached(tr, DT, 0.4, LIM)
            worst_w = max(worst_w, float(np.abs(r.w).max()))
            worst_dw = max(worst_dw, float(np.abs(np.diff(r.w)).max() / DT) if len(r.w) > 1 else 0.0)
            if _within_speed_limit(r, LIM):
                usable += 1
                assert r.v.max() <= LIM.max_speed_mps + 1e-9
                assert np.abs(np.gradient(r.v, DT)).max() <= LIM.max_accel_mps2 + 1e-9
            # The heading follows the motion: within 0.3 rad whenever the person walks steadily.
            steady = r.v > 0.5
            if steady.sum() > 60:
                err = np.abs(np.angle(np.exp(1j * (np.unwrap(r.yaw) - np.unwrap(np.arctan2(np.gradient(r.y), np.gradient(r.x)))))))
                assert np.median(err[steady]) < 0.3, (name, tr.person_id)
    assert worst_w <= LIM.max_turn_rate_radps + 1e-9, worst_w
    assert worst_dw <= LIM.max_turn_accel_radps2 + 1e-6, worst_dw
    assert usable > 1000


def test_a_companion_waits_for_a_robot_held_back_and_resumes_when_it_rejoins():
    import gymnasium as gym

    import accompany_gym  # noqa: F401

    def walk(companion):
        env = gym.make(
            "SideBySideLine-v0", person={"companion": companion}, scenario={"start_moving": False}
        )
        env.reset(seed=0)
        xs, paces = [], []
        for k in range(360):
            action = (0.0, 0.0) if k < 180 else (0.7, 0.0)  # held back 6 s, then catching up
            *_, info = env.step(np.array(action, np.float32))
            xs.append(info["person_pose"][0])
            paces.append(env.unwrapped.walker.pace)
        return np.array(xs), np.array(paces)

    xs, paces = walk(True)
    alone, _ = walk(False)
    # Held back: the companion slows to a stop as the robot falls 2 m behind, and waits.
    assert 1.2 < xs[179] < 3.0 and abs(xs[179] - xs[120]) < 0.1 and paces[179] < 0.05
    assert alone[179] > 5.0  # the indifferent walker walks on
    # The robot comes back: the companion walks again.
    assert xs[-1] > xs[179] + 1.0 and paces[-1] > 0.5


def test_a_companion_steps_around_a_robot_in_its_way():
    walker_cfg = PersonConfig(companion=True)
    m = make_motion("line", {"speed_mps": 1.0})
    m.reset(np.random.default_rng(0), walker_cfg, DT)
    w = Walker(m, walker_cfg, DT)
    w.companion = (3.0, 0.05, 0.25)  # a robot standing on the person's line, ahead
    closest = min(
        math.hypot(w.step().x - 3.0, w.state.y - 0.05) for _ in range(180)
    )
    assert closest > 0.25 + walker_cfg.radius_m  # passed without touching


def _walk_step_python(st, intended, v_i, w_ff, yaw_i, dt, lim, obstacles, companion):
    """The walk step as it was written in plain Python before it was compiled (math.hypot,
    the builtins min/max): the reference the compiled step must reproduce bit for bit. Also
    returns whether a wall pushed the person (how often the test reaches that branch)."""
    pushed = False
    intended = wrap_angle(intended + w_ff * dt) if yaw_i is None else yaw_i
    w_avoid, avoiding = 0.0, False
    if (obstacles is not None or companion is not None) and lim.avoid_obstacles:
        margin = lim.radius_m + lim.avoid_clearance_m
        reach = lim.avoid_lookahead_m
        c, s = math.cos(st.yaw), math.sin(st.yaw)
        circles = []
        if obstacles is not None:
            circles = [*zip(obstacles.centres[:, 0].tolist(), obstacles.centres[:, 1].tolist(),
                            obstacles.radii.tolist()), *map(tuple, obstacles.box_circles.tolist())]
        if companion is not None:
            circles.append(companion)
        for ox, oy, r in circles:
            dx, dy = ox - st.x, oy - st.y
            fwd = dx * c + dy * s
            if fwd <= 0.0:
                continue
            need = r + margin
            dist = math.hypot(dx, dy)
            gap = dist - need
            if gap > reach:
                continue
            lat = -dx * s + dy * c
            theta_clear = math.asin(min(1.0, need / dist))
            p = math.atan2(lat, fwd)
            if abs(p) >= theta_clear:
                continue
            avoiding = True
            side = -1.0 if p >= 0.0 else 1.0
            w_avoid += side * 4.0 * (theta_clear - abs(p)) * (0.5 + max(0.0, 1.0 - gap / reach))
    if avoiding:
        w_cmd = w_ff + w_avoid
    else:
        w_cmd = w_ff + lim.heading_gain_per_s * wrap_angle(intended - st.yaw)
    v_cmd = min(max(v_i, 0.0), lim.max_speed_mps)
    w_cmd = min(max(w_cmd, -lim.max_turn_rate_radps), lim.max_turn_rate_radps)
    dv, dw = lim.max_accel_mps2 * dt, lim.max_turn_accel_radps2 * dt
    v = min(max(v_cmd, st.v - dv), st.v + dv)
    w = min(max(w_cmd, st.w - dw), st.w + dw)
    half = 0.5 * w * dt
    sinc = math.sin(half) / half if abs(half) > 1e-6 else 1.0 - half * half / 6.0
    chord = v * dt * sinc
    x, y = st.x + chord * math.cos(st.yaw + half), st.y + chord * math.sin(st.yaw + half)
    yaw = wrap_angle(st.yaw + w * dt)
    if obstacles is not None:
        xw, yw = obstacles.push_out_of_walls(x, y, lim.radius_m)  # the compiled sweep
        nx, ny = xw - x, yw - y
        push = math.hypot(nx, ny)
        if push > 0.0:
            pushed = True
            nx, ny = nx / push, ny / push
            hx, hy = math.cos(yaw), math.sin(yaw)
            tx, ty = -ny, nx
            along = hx * tx + hy * ty
            meant = tx * math.cos(intended) + ty * math.sin(intended)
            if hx * nx + hy * ny < 0.0 and abs(along) >= 0.25 and along * meant > 0.0:
                if along < 0.0:
                    tx, ty = -tx, -ty
                yaw = math.atan2(ty, tx)
                w_max = lim.max_turn_rate_radps
                w = min(max(wrap_angle(yaw - st.yaw) / dt, -w_max), w_max)
            x, y = xw, yw
    return (x, y, yaw, v, w), intended, avoiding, pushed


class _Intent:
    """A motion whose intent is set from outside, one step at a time."""

    kinematic = False

    def __init__(self):
        self.value = (0.0, 0.0, None)

    def start(self):
        from accompany_gym.humans import PersonState

        return PersonState(0.0, 0.0, 0.0, 0.0, 0.0)

    def intent(self, t, s, state):
        return self.value


@pytest.mark.parametrize("scene", ["open", "walls and boxes", "companion", "nothing"])
def test_the_compiled_walk_step_is_the_python_step_bit_for_bit(scene):
    """Random states and intents (speeds beyond the limits, headings given or not) near
    circles, boxes, walls and a companion's robot, against the walk step in plain Python."""
    from accompany_gym.humans import PersonState

    rng = np.random.default_rng(len(scene))
    lim = PersonConfig(companion=scene == "companion")
    obs = None
    if scene != "nothing":
        obs = ObstacleSet()
        for _ in range(6):
            obs.add_circle(*rng.uniform(-3, 3, 2), rng.uniform(0.1, 0.6))
        if scene == "walls and boxes":
            obs.add_box(1.0, 1.0, 1.0, 0.6, 0.4)
            obs.add_segment(-4, -1.0, 4, -1.0)
            obs.add_segment(-4, 1.5, 4, 1.5)
    motion = _Intent()
    walker = Walker(motion, lim, DT)
    checked = avoided = slid = 0
    for _ in range(3000):
        st = PersonState(*rng.uniform(-3, 3, 2).tolist(), float(rng.uniform(-4, 4)),
                         float(rng.uniform(0, 2.2)), float(rng.uniform(-3, 3)))
        yaw_i = None if rng.random() < 0.5 else float(rng.uniform(-4, 4))
        motion.value = (float(rng.uniform(-0.5, 2.5)), float(rng.uniform(-2, 2)), yaw_i)
        intended = float(rng.uniform(-3.2, 3.2))
        companion = (*rng.uniform(-2, 2, 2).tolist(), 0.25) if lim.companion else None
        walker.state, walker.intended_yaw, walker.companion = st, intended, companion
        new = walker.step(obs)
        v_i = motion.value[0] * (walker.pace * lim.speed_scale)  # a companion's pace
        ref, ref_intended, ref_avoiding, pushed = _walk_step_python(
            st, intended, v_i, motion.value[1], yaw_i, DT, lim, obs, companion
        )
        assert (new.x, new.y, new.yaw, new.v, new.w) == ref
        assert walker.intended_yaw == ref_intended and walker.avoiding == ref_avoiding
        checked += 1
        avoided += ref_avoiding
        slid += pushed
    assert checked == 3000 and (avoided > 100 or scene == "nothing")
    assert slid > 100 or scene != "walls and boxes", slid
