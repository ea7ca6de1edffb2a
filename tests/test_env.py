"""The environments: API conformance, determinism, copies, bad input, episode logic."""

from __future__ import annotations

import copy
import math
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import accompany_gym
from accompany_gym.config import RewardConfig
from accompany_gym.config_base import ConfigError
from accompany_gym.data import recording_path
from accompany_gym.interaction import zeta_from_poses


def _csv(tmp_path_factory) -> str:
    p = tmp_path_factory.mktemp("replay") / "walk.csv"
    t = np.arange(0, 40, 0.25)
    p.write_text(
        "t,x,y\n" + "\n".join(f"{a:.3f},{1.0 * a:.4f},{0.4 * math.sin(0.2 * a):.4f}" for a in t)
    )
    return str(p)


@pytest.fixture(scope="module")
def replay_csv(tmp_path_factory):
    return _csv(tmp_path_factory)


def make(env_id, replay_csv=None, **kw):
    if env_id == "SideBySideReplay-v0":
        kw.setdefault("path", replay_csv)
    return gym.make(env_id, **kw)


ALL_IDS = list(accompany_gym.ENV_IDS)


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_gymnasium_check_env_with_warnings_as_errors(env_id, replay_csv):
    env = make(env_id, replay_csv, lidar={"num_beams": 32})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_sb3_check_env(env_id, replay_csv):
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    env = make(env_id, replay_csv, lidar={"num_beams": 32})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3.check_env(env.unwrapped, warn=True)


def test_vector_envs_sync_async_and_sb3_subproc():
    for mode in ("sync", "async"):
        venv = gym.make_vec(
            "SideBySide-v0", num_envs=2, vectorization_mode=mode, lidar={"num_beams": 16}
        )
        obs, _ = venv.reset(seed=0)
        assert obs["lidar_ranges"].shape == (2, 16)
        for _ in range(5):
            obs, rew, term, trunc, info = venv.step(venv.action_space.sample())
        assert rew.shape == (2,)
        venv.close()
    vec_env = pytest.importorskip("stable_baselines3.common.env_util")
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # Subprocesses start fresh: "module:id" makes gym.make import the package there first.
    # The crowd scene pickles its navground world as plain state to get there.
    for env_id in (
        "accompany_gym:SideBySide-v0",
        "accompany_gym:SideBySideCrowd-v0",
        "accompany_gym:SideBySideCrowdReplay-v0",
    ):
        venv = vec_env.make_vec_env(
            env_id,
            n_envs=2,
            seed=0,
            vec_env_cls=SubprocVecEnv,
            env_kwargs={"lidar": {"num_beams": 16}},
        )
        obs = venv.reset()
        for _ in range(5):
            obs, rew, done, info = venv.step(np.zeros((2, 2), np.float32))
        assert obs["lidar_ranges"].shape == (2, 16)
        assert all(np.isfinite(i["bystander_distance_m"]) == ("Crowd" in env_id) for i in info)
        assert all("collision_mover" in i and "bystander_between" in i for i in info)
        venv.close()


def _rollout(env, seed, n=200, actions=None):
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    out = [(obs, 0.0, False, False, info)]
    for k in range(n):
        a = actions[k] if actions is not None else rng.uniform(-1, 1, 2).astype(np.float32)
        step = env.step(a)
        out.append(step)
        if step[2] or step[3]:
            out.append(env.reset())
    return out


def _equal(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    return a == b


@pytest.mark.parametrize(
    "env_id",
    [
        "SideBySide-v0",
        "SideBySideFigure8Obstacles-v0",
        "SideBySideReplay-v0",
        "SideBySideCrowd-v0",
        "SideBySideCrossing-v0",
        "SideBySideFrontal-v0",
        "SideBySideOvertaking-v0",
        "SideBySideCorridor-v0",
        "SideBySideDoorway-v0",
        "SideBySideCorner-v0",
        "SideBySideRoomEntrance-v0",
        "SideBySideCrowdReplay-v0",
    ],
)
def test_same_seed_gives_bit_identical_episodes(env_id, replay_csv):
    a = _rollout(make(env_id, replay_csv), seed=7)
    b = _rollout(make(env_id, replay_csv), seed=7)
    assert _equal(a, b)
    c = _rollout(make(env_id, replay_csv), seed=8)
    if "Replay" not in env_id:  # a single replayed track differs only in sensor noise
        assert not _equal(a[1][0], c[1][0])
    assert not np.array_equal(a[50][0]["lidar_ranges"], c[50][0]["lidar_ranges"])


def test_sensor_noise_stream_does_not_change_the_walk():
    e1 = make("SideBySide-v0")
    e2 = make("SideBySide-v0", emtm={"pos_noise_std_m": 0.05}, lidar={"range_noise_std_m": 0.0})
    _, i1 = e1.reset(seed=3)
    _, i2 = e2.reset(seed=3)
    for _ in range(100):
        _, _, _, _, i1 = e1.step(np.zeros(2, np.float32))
        _, _, _, _, i2 = e2.step(np.zeros(2, np.float32))
    assert np.array_equal(i1["person_pose"], i2["person_pose"])


@pytest.mark.parametrize(
    "env_id",
    [
        "SideBySideFigure8Obstacles-v0",
        "SideBySideCrowd-v0",
        "SideBySideFrontal-v0",
        "SideBySideCorner-v0",
        "SideBySideCrowdReplay-v0",
    ],
)
def test_pickle_after_reset_and_deepcopy_mid_episode_continue_identically(env_id):
    env = make(env_id)
    env.reset(seed=1)
    clone = pickle.loads(pickle.dumps(env))
    actions = np.random.default_rng(0).uniform(-1, 1, (150, 2)).astype(np.float32)
    ra = [env.step(a) for a in actions[:50]]
    rb = [clone.step(a) for a in actions[:50]]
    assert _equal(ra, rb)
    mid = copy.deepcopy(env)
    ra = [env.step(a) for a in actions[50:]]
    rb = [mid.step(a) for a in actions[50:]]
    assert _equal(ra, rb)


def test_reset_rebuilds_the_world():
    env = make("SideBySide-v0").unwrapped
    env.reset(seed=0)
    space = env.world.space
    env.reset(seed=0)
    assert env.world.space is not space


def test_observation_layout_and_info_contract():
    env = make("SideBySidePrivileged-v0")
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for key in (
        "zeta",
        "zeta_desired",
        "person_velocity",
        "robot_velocity",
        "min_obstacle_distance_m",
        "collision",
        "reward_terms",
        "is_success",
    ):
        assert key in info
    obs, r, term, trunc, info = env.step(np.zeros(2, np.float32))
    assert set(info["reward_terms"]) == set(RewardConfig().to_dict())
    assert r == pytest.approx(sum(info["reward_terms"].values()))
    assert np.allclose(obs["zeta"], info["zeta"], atol=1e-6)
    u = env.unwrapped
    truth = zeta_from_poses(
        tuple(info["person_pose"]), tuple(info["robot_pose"]), u.cfg.robot.control_point_offset_m
    )
    assert np.allclose(info["zeta"], truth)
    for k, sp in env.observation_space.spaces.items():
        assert (
            sp.dtype == np.float32 and np.all(np.isfinite(sp.low)) and np.all(np.isfinite(sp.high))
        ), k


def test_noise_free_emtm_reading_is_the_true_relative_pose():
    env = make("SideBySideLine-v0", noise_free=True)
    obs, info = env.reset(seed=0)
    for _ in range(10):
        obs, *_, info = env.step(np.array([0.6, 0.0], np.float32))
    # With no latency the reading is the person in the robot frame at this step.
    from accompany_gym.geometry import relative_pose

    rel = relative_pose(tuple(info["person_pose"]), tuple(info["robot_pose"]))
    assert np.allclose(obs["emtm_pose"], rel, atol=1e-5)
    assert obs["emtm_status"][0] == 1.0 and obs["emtm_status"][4] == pytest.approx(0.0)


def test_the_person_appears_in_the_lidar_scan():
    env = make("SideBySideLine-v0", noise_free=True)
    obs, info = env.reset(seed=0)
    rel = np.array(info["person_pose"][:2]) - np.array(info["robot_pose"][:2])
    yaw = info["robot_pose"][2]
    bearing = math.atan2(rel[1], rel[0]) - yaw
    beams = env.unwrapped.lidar.caster.angles
    k = int(np.argmin(np.abs(np.angle(np.exp(1j * (beams - bearing))))))
    expected = np.hypot(*rel) - env.unwrapped.cfg.person.radius_m
    assert obs["lidar_ranges"][k] == pytest.approx(expected, abs=0.02)


def test_lidar_updates_at_its_rate_and_reports_age():
    env = make("SideBySideLine-v0")
    env.reset(seed=0)
    ages = []
    for _ in range(12):
        obs, *_ = env.step(np.zeros(2, np.float32))
        ages.append(float(obs["lidar_age"][0]))
    # 10 Hz scans at 30 Hz control: ages cycle 1/30, 2/30, 0 ...
    assert max(ages) == pytest.approx(2 / 30, abs=1e-6) and min(ages) == pytest.approx(
        0.0, abs=1e-6
    )


def test_collision_terminates_with_penalty():
    env = make("SideBySideLine-v0", scenario={"obstacles": {"circles_world": [(1.5, 1.0, 0.3)]}})
    env.reset(seed=0)
    for _ in range(200):
        obs, r, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
        if term:
            break
    assert term and info["collision"] and info["collision_with"] == "obstacle"
    assert info["reward_terms"]["collision"] == -RewardConfig().collision


def test_person_lost_terminates():
    env = make("SideBySideLine-v0")
    env.reset(seed=0)
    for _ in range(400):
        obs, r, term, trunc, info = env.step(np.array([0.0, 0.0], np.float32))
        if term:
            break
    assert term and info["person_lost"] and info["zeta"][0] > 4.0
    assert info["reward_terms"]["lost"] == -RewardConfig().lost


def test_time_limits_match_the_scenarios(replay_csv):
    assert gym.make("SideBySideLine-v0").unwrapped.cfg.max_steps == 600
    env = make("SideBySideReplay-v0", replay_csv)
    env.reset(seed=0)
    n = 0
    while True:
        n += 1
        *_, term, trunc, info = env.step(np.array([0.66, 0.0], np.float32))
        if term or trunc:
            break
    assert trunc and n == pytest.approx(39.75 * 30, abs=2)  # the track's length


def test_replay_env_on_a_shipped_recording():
    env = gym.make("SideBySideReplay-v0", recording="biwi_hotel")
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert "biwi_hotel person" in env.unwrapped.walker.motion.describe()
    by_path = gym.make("SideBySideReplay-v0", path=str(recording_path("biwi_hotel")))
    obs2, _ = by_path.reset(seed=0)
    assert all(np.array_equal(obs[k], obs2[k]) for k in obs)
    with pytest.raises(ConfigError, match="unknown recording 'nope'"):
        gym.make("SideBySideReplay-v0", recording="nope")


def test_bad_actions_get_clear_errors_or_clipping():
    env = make("SideBySideLine-v0")
    env.reset(seed=0)
    before = env.unwrapped.world.robot_pose()
    for bad, msg in (
        (np.zeros(3), r"shape \(2,\)"),
        (np.array([np.nan, 0.0]), "NaN"),
        ("fast", "2 numbers"),
        ([[0.1, 0.2]], r"shape \(2,\)"),
        (None, r"shape \(2,\)|2 numbers"),
    ):
        with pytest.raises(ValueError, match=msg):
            env.step(bad)
    assert env.unwrapped.world.robot_pose() == before  # nothing changed half-way
    obs, *_, info = env.step(np.array([np.inf, -1e9], np.float32))
    assert info["robot_velocity"][0] > 0 and np.all(np.isfinite(info["robot_velocity"]))


def test_fuzz_hostile_steps_run_clean():
    env = make("SideBySide-v0", lidar={"num_beams": 16})
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    hostile = [
        np.array([np.inf, -np.inf]),
        np.array([1e30, -1e30]),
        np.array([-1.0, 1.0]),
        np.zeros(2),
    ]
    n_err = 0
    for _ in range(100_000):
        kind = rng.integers(10)
        if kind == 0:
            a = hostile[rng.integers(len(hostile))]
        elif kind == 1:
            a = [np.zeros(1), np.array([np.nan, 1.0]), "x", np.ones((2, 2))][rng.integers(4)]
        else:
            a = rng.uniform(-3, 3, 2)
        try:
            obs, r, term, trunc, info = env.step(a)
        except ValueError:
            n_err += 1
            continue
        assert math.isfinite(r)
        assert np.isfinite(obs["lidar_ranges"]).all() and np.isfinite(obs["emtm_pose"]).all()
        if term or trunc:
            env.reset()
    assert 0 < n_err < 20_000


def test_config_errors_through_gym_make():
    with pytest.raises(ConfigError, match="num_beams"):
        gym.make("SideBySide-v0", lidar={"num_beam": 3})
    with pytest.raises(ConfigError, match="radius_m"):
        gym.make("SideBySide-v0", person={"radius_m": -1.0})
    with pytest.raises(ConfigError, match="only apply to the replay scenario"):
        gym.make("SideBySideLine-v0", path="x.csv")
    with pytest.raises(ConfigError, match="recording=NAME or path=FILE, not both"):
        gym.make("SideBySideReplay-v0", recording="biwi_eth", path="x.csv")
    with pytest.raises(ValueError, match="render_mode"):
        gym.make("SideBySide-v0", render_mode="ascii")


def test_render_rgb_array(monkeypatch):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("SDL_AUDIODRIVER", "dummy")
    env = make("SideBySideFigure8Obstacles-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    frame = env.render()
    assert frame.shape == (640, 640, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # not a blank canvas
    clone = copy.deepcopy(env)  # a rendering env still copies
    assert clone.render().shape == frame.shape
    env.close()


@pytest.mark.parametrize("ctrl_hz", [30, 20])
def test_episode_length_is_the_scenario_duration_at_any_control_rate(ctrl_hz):
    """The line is 20 s long: 600 steps at 30 Hz, 400 at 20 Hz (a step count fixed at 30 Hz
    made the 20 Hz episode 1.5 times longer)."""
    env = gym.make("SideBySideLine-v0", ctrl_dt_s=1.0 / ctrl_hz)
    env.reset(seed=0)
    steps = 0
    while True:
        *_, term, trunc, info = env.step(np.array([0.66, 0.0], np.float32))
        steps += 1
        if term or trunc:
            break
    assert trunc and not term
    assert steps == 20 * ctrl_hz and info["t_s"] == pytest.approx(20.0)


def test_deploy_reads_the_same_config_as_gym_make_without_building_an_env(monkeypatch):
    from accompany_gym.deploy.config import env_config_for
    from accompany_gym.envs import side_by_side

    kw = {"lidar": {"num_beams": 64}, "noise_free": True, "recording": "biwi_eth"}
    made = gym.make("SideBySideReplay-v0", **kw).unwrapped.cfg

    def no_env(*a, **k):
        raise AssertionError("env_config_for built an env")

    monkeypatch.setattr(side_by_side.SideBySideEnv, "__init__", no_env)
    assert env_config_for("SideBySideReplay-v0", kw) == made
    with pytest.raises(ConfigError, match="noise_free must be True or False"):
        env_config_for("SideBySide-v0", {"noise_free": "yes"})


def test_record_video_writes_an_episode(tmp_path):
    """Gymnasium's RecordVideo works with the `video` extra (moviepy) on a headless machine."""
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(
        gym.make("SideBySideLine-v0", render_mode="rgb_array", lidar={"num_beams": 16}),
        str(tmp_path),
        episode_trigger=lambda k: True,
        disable_logger=True,
    )
    env.reset(seed=0)
    for _ in range(30):
        env.step(np.array([0.66, 0.0], np.float32))
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000
