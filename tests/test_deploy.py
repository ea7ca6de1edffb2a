"""Deployment pipeline: sim -> bag -> pipeline equivalence, logs, sources, config, CLI."""

from __future__ import annotations

import json
import math
import re
import sys
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
from deploy_session import ConstPolicy, Session

import accompany_gym  # noqa: F401
from accompany_gym.config import EmtmConfig
from accompany_gym.config_base import ConfigError
from accompany_gym.deploy import (
    AmfitrackSource,
    DeployEmtmConfig,
    DeployRunner,
    EmtmConverter,
    EmtmPacket,
    NullActuator,
    ObservationPipeline,
    SafetyConfig,
)
from accompany_gym.deploy.__main__ import main as cli
from accompany_gym.deploy.bag import read_bag
from accompany_gym.deploy.config import DeployConfig, env_config_for
from accompany_gym.deploy.emtm import packet_from_amfiprot
from accompany_gym.deploy.log import LogError, TickLog, read_log
from accompany_gym.deploy.messages import TwistMsg, quaternion_from_yaw, yaw_from_quaternion
from accompany_gym.deploy.replay import load_log_session, shadow
from accompany_gym.deploy.ros2 import PAIR_WAIT_S, RosInbox
from accompany_gym.deploy.sim import record_sim
from accompany_gym.policy import PolicyTarget
from accompany_gym.sensors.emtm import LOST, TRACKING, UNCERTAIN
from agents import make_policy

# ----------------------------------------------------------------------------- equivalence


@pytest.mark.parametrize(
    "env_id, overrides, policy, cmd_tol",
    [
        # noisy sensors, frequent EMTM dropouts, random obstacles, 10 Hz LiDAR
        ("SideBySide-v0", {"emtm": {"dropout_start_prob": 0.03}}, "mpc-bd", 1e-5),
        (
            "SideBySideFigure8Obstacles-v0",
            {"emtm": {"transmitter_pose_robot": (0.1, -0.05, 0.3)}, "lidar": {"num_beams": 64}},
            "pid",
            1e-5,
        ),
        # The robust MPC, exact with DAQP (measured <= 1.5e-7 over 600 ticks; with OSQP's
        # 1e-5 tolerance a one-ulp sample age moved its command by up to 3e-3).
        ("SideBySide-v0", {"emtm": {"dropout_start_prob": 0.03}}, "mpc", 1e-5),
    ],
)
def test_sim_episode_recorded_and_replayed_gives_same_observations_and_commands(
    tmp_path, env_id, overrides, policy, cmd_tol
):
    env = gym.make(env_id, **overrides)
    rec = record_sim(env, make_policy(policy, env), tmp_path / "bag", seed=4, max_steps=240)
    session = read_bag(tmp_path / "bag")
    n = len(rec.times_s)
    assert len(session.ticks) == n and n > 100
    cfg = env.unwrapped.cfg
    run = shadow(session, make_policy(policy, PolicyTarget(cfg)), cfg)
    statuses = set()
    for res, obs, cmd in zip(run.results, rec.observations, rec.commands):
        assert res.observation is not None
        for k, v in obs.items():
            np.testing.assert_allclose(res.observation[k], v, atol=2e-6, rtol=0, err_msg=k)
        np.testing.assert_allclose(res.raw, cmd, atol=cmd_tol, rtol=0)
        statuses.add(int(np.argmax(obs["emtm_status"][:3])))
    assert run.report.compared == n and run.report.max_abs_dv_mps <= cmd_tol
    assert TRACKING in statuses
    if env_id == "SideBySide-v0":
        assert LOST in statuses  # lost samples travel as status-only messages


@pytest.mark.parametrize(
    "env_id, seed",
    [("SideBySide-v0", 0), ("SideBySide-v0", 1), ("SideBySide-v0", 2),
     ("SideBySideFigure8Obstacles-v0", 0), ("SideBySideFigure8Obstacles-v0", 1)],
)
def test_whole_episode_record_sim_then_replay_agrees_on_every_tick(tmp_path, env_id, seed):
    """The README's round trip on whole default episodes: record-sim with a policy, replay the
    bag with the same policy. Every observation is bit-identical and every command equal
    (a 240-tick test once hid an EMTM quality gate that only deploy applied, and bag stamps in
    nanoseconds moved sample ages by 1e-9 s, enough to flip the MPC's choice after 1,600 ticks)."""
    env = gym.make(env_id)
    rec = record_sim(env, make_policy("mpc", env), tmp_path / "bag", seed=seed)
    assert rec.infos[-1]["t_s"] > 20.0  # a whole episode, not a prefix
    session = read_bag(tmp_path / "bag")
    cfg = env.unwrapped.cfg
    run = shadow(session, make_policy("mpc", PolicyTarget(cfg)), cfg)
    assert len(run.results) == len(rec.observations)
    for res, obs, cmd in zip(run.results, rec.observations, rec.commands):
        for k, v in obs.items():
            np.testing.assert_array_equal(res.observation[k], v, err_msg=f"{k} at {res.t_s}")
        assert res.raw == pytest.approx(cmd, abs=1e-12, rel=0)
    assert run.report.within_tolerance_fraction == 1.0


def test_replay_of_the_run_loops_own_log_reproduces_it(tmp_path):
    env = gym.make("SideBySideFigure8-v0")
    record_sim(env, make_policy("mpc", env), tmp_path / "bag", seed=1, max_steps=150)
    session = read_bag(tmp_path / "bag")
    cfg = env.unwrapped.cfg
    pipe = ObservationPipeline(cfg)
    header = {"env_config": cfg.to_dict(), "policy": "mpc"}
    with TickLog(tmp_path / "run.jsonl", header) as log:
        runner = DeployRunner(
            make_policy("mpc", PolicyTarget(cfg)),
            session.sources(),
            NullActuator(),
            30.0,
            pipe,
            log=log,
            enforce_budget=False,
        )
        first = [runner.tick(t) for t in session.ticks]
    hdr, ticks = read_log(tmp_path / "run.jsonl")
    assert hdr["policy"] == "mpc"
    logged = list(ticks)
    assert len(logged) == len(first)
    for rec, res in zip(logged, first):
        np.testing.assert_array_equal(rec["obs"]["lidar_ranges"], res.observation["lidar_ranges"])
        assert tuple(rec["cmd"]) == (res.safe.v_mps, res.safe.w_radps)
    _, again = load_log_session(tmp_path / "run.jsonl")
    run = shadow(again, make_policy("mpc", PolicyTarget(cfg)), cfg)
    assert run.report.compared == len(first) and run.report.max_abs_dv_mps == 0.0
    assert [r.safe.v_mps for r in run.results] == [r.safe.v_mps for r in first]


def test_log_reader_refuses_other_files_and_tolerates_a_cut_last_line(tmp_path):
    p = tmp_path / "x.jsonl"
    p.write_text('{"format": "something-else"}\n')
    with pytest.raises(LogError, match="not a deploy log"):
        read_log(p)
    with TickLog(tmp_path / "ok.jsonl", {"policy": "x"}) as log:
        log.tick({"t_s": 0.0, "inputs": [], "cmd": (0.0, 0.0)})
    with (tmp_path / "ok.jsonl").open("a") as f:
        f.write('{"t_s": 0.03, "inp')  # the run was killed mid-line
    _, ticks = read_log(tmp_path / "ok.jsonl")
    assert [t["t_s"] for t in ticks] == [0.0]


# ----------------------------------------------------------------------------- EMTM


def test_quaternion_yaw_matches_an_independent_rotation():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    for _ in range(200):
        q = rng.normal(size=4) * rng.uniform(0.1, 3.0)  # unnormalised on purpose
        fwd = Rotation.from_quat(q / np.linalg.norm(q)).apply([1.0, 0.0, 0.0])
        assert yaw_from_quaternion(*q) == pytest.approx(math.atan2(fwd[1], fwd[0]), abs=1e-9)
    for yaw in np.linspace(-3.1, 3.1, 13):
        assert yaw_from_quaternion(*quaternion_from_yaw(yaw)) == pytest.approx(yaw, abs=1e-12)
    with pytest.raises(ValueError, match="zero"):
        yaw_from_quaternion(0.0, 0.0, 0.0, 0.0)


def _amfi_payload(x_mm, y_mm, z_mm, yaw, state=1, distortion=0, frame=7):
    qx, qy, qz, qw = quaternion_from_yaw(yaw)
    emf = SimpleNamespace(
        pos_x=x_mm, pos_y=y_mm, pos_z=z_mm, quat_x=qx, quat_y=qy, quat_z=qz, quat_w=qw
    )
    return SimpleNamespace(emf=emf, sensor_state=state, metal_distortion=distortion, frame_id=frame)


def test_amfitrack_units_axes_and_extrinsics_fixture():
    cfg = DeployEmtmConfig(receiver_pose_person=(-0.15, 0.0, 0.0), latency_s=0.02)
    # Receiver 1 m ahead, 0.5 m right of the transmitter, 10 cm up, facing left (+y).
    p = packet_from_amfiprot(_amfi_payload(1000.0, -500.0, 100.0, math.pi / 2), 5.0, cfg)
    assert (
        p.position_m == pytest.approx((1.0, -0.5, 0.1))
        and p.frame_id == 7
        and p.sample_s == pytest.approx(4.98)
    )
    # Transmitter mounted 0.2 m ahead of the axle, turned backwards (yaw pi).
    geo = EmtmConfig(transmitter_pose_robot=(0.2, 0.0, math.pi))
    r, why = EmtmConverter(cfg, geo).convert(p)
    assert why is None and r.status == TRACKING
    # Person centre: 0.15 m ahead of the receiver along its heading -> (1.0, -0.35) at the
    # transmitter, yaw pi/2; in the robot frame rotated by pi and shifted by 0.2 m.
    assert (r.x_m, r.y_m) == pytest.approx((0.2 - 1.0, 0.35), abs=1e-12)
    assert r.yaw_rad == pytest.approx(-math.pi / 2, abs=1e-12)


def test_amfitrack_status_quality_and_bad_units():
    geo = EmtmConfig()
    conv = EmtmConverter(DeployEmtmConfig(), geo)

    def status(**kw):
        base = dict(
            position_m=(1.0, 0.0, 0.0),
            quaternion_xyzw=(0, 0, 0, 1),
            tracking=True,
            quality=1.0,
            metal_distortion=0.0,
            frame_id=1,
            arrival_s=1.0,
            latency_s=0.0,
        )
        r, why = conv.convert(EmtmPacket(**{**base, **kw}))
        return r.status, why

    assert status() == (TRACKING, None)
    assert status(tracking=False) == (LOST, "not tracking")
    assert status(quality=0.05) == (LOST, "quality too low")
    assert status(quality=0.3)[0] == UNCERTAIN
    assert status(metal_distortion=0.9)[0] == UNCERTAIN
    assert status(position_m=(3.0, 0.0, 0.0))[0] == UNCERTAIN  # beyond uncertain_range_m
    assert status(quaternion_xyzw=(0, 0, 0, 0)) == (LOST, "zero quaternion")
    assert status(position_m=(math.nan, 0.0, 0.0)) == (LOST, "non-finite pose")
    # millimetres read as metres: 1000 m away is refused with a hint
    wrong = packet_from_amfiprot(
        _amfi_payload(1000.0, 0.0, 0.0, 0.0), 0.0, DeployEmtmConfig(position_unit_m=1.0)
    )
    _, why = conv.convert(wrong)
    assert "position_unit_m" in why


def test_amfitrack_source_polls_a_device_and_explains_a_missing_library(monkeypatch):
    payloads = [_amfi_payload(800.0, 0.0, 0.0, 0.0, frame=i) for i in range(3)]

    class Device:
        def packet_available(self):
            return bool(payloads)

        def get_packet(self):
            return SimpleNamespace(payload=payloads.pop(0))

    src = AmfitrackSource(DeployEmtmConfig(), clock=lambda: 2.0, device=Device())
    got = src.poll()
    assert [p.frame_id for p in got] == [0, 1, 2] and got[0].position_m[0] == pytest.approx(0.8)
    monkeypatch.setitem(sys.modules, "amfiprot", None)
    with pytest.raises(ImportError, match="accompany-gym\\[amfitrack\\]"):
        AmfitrackSource(DeployEmtmConfig(), clock=lambda: 0.0)


# ----------------------------------------------------------------------------- ROS 2 inbox


def _stamp(t):
    return SimpleNamespace(sec=int(math.floor(t)), nanosec=round((t - math.floor(t)) * 1e9))


def test_ros_inbox_turns_messages_into_readings_with_latency():
    ros_t = [100.05]
    inbox = RosInbox(lambda: ros_t[0], steady=lambda: 7.0)
    hdr = SimpleNamespace(stamp=_stamp(100.0), frame_id="emtm_transmitter")
    kv = [
        SimpleNamespace(key="status", value="uncertain"),
        SimpleNamespace(key="quality", value="0.4"),
    ]
    inbox.on_emtm_status(
        SimpleNamespace(header=hdr, status=[SimpleNamespace(values=kv, message="uncertain")])
    )
    q = quaternion_from_yaw(0.5)
    pose = SimpleNamespace(
        position=SimpleNamespace(x=0.1, y=1.0, z=0.0),
        orientation=SimpleNamespace(x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    inbox.on_emtm_pose(SimpleNamespace(header=hdr, pose=pose))
    scan = SimpleNamespace(
        header=hdr,
        angle_min=-math.pi,
        angle_increment=math.pi / 2,
        range_min=0.05,
        range_max=10.0,
        ranges=[1.0, float("inf"), float("nan"), 2.0],
    )
    inbox.on_scan(scan)
    twist = SimpleNamespace(linear=SimpleNamespace(x=0.4), angular=SimpleNamespace(z=-0.1))
    inbox.on_odom(SimpleNamespace(twist=SimpleNamespace(twist=twist)))
    out = inbox.poll(7.0)
    assert [type(r).__name__ for r in out] == ["EmtmPacket", "ScanMsg", "TwistMsg"]
    e, s, o = out
    assert e.status == "uncertain" and e.quality == pytest.approx(0.4)
    assert e.latency_s == pytest.approx(0.05, abs=1e-6) and e.arrival_s == 7.0
    assert s.ranges.shape == (4,) and np.isinf(s.ranges[1]) and np.isnan(s.ranges[2])
    assert (o.v_mps, o.w_radps) == (0.4, -0.1)
    assert inbox.poll(7.0) == []


def test_ros_inbox_pairs_pose_and_status_in_either_order_and_never_holds_a_pose_back():
    steady = [7.0]
    inbox = RosInbox(lambda: 100.05, steady=lambda: steady[0])
    q = quaternion_from_yaw(0.2)
    pose = SimpleNamespace(
        position=SimpleNamespace(x=0.3, y=1.0, z=0.0),
        orientation=SimpleNamespace(x=q[0], y=q[1], z=q[2], w=q[3]),
    )

    def status(t, name, quality):
        kv = [SimpleNamespace(key="status", value=name), SimpleNamespace(key="quality", value=quality)]
        return SimpleNamespace(
            header=SimpleNamespace(stamp=_stamp(t)), status=[SimpleNamespace(values=kv, message=name)]
        )

    def pose_at(t):
        return SimpleNamespace(header=SimpleNamespace(stamp=_stamp(t)), pose=pose)

    # The pose first, its status 3 ms later: paired, with the pose's arrival time.
    inbox.on_emtm_pose(pose_at(100.0))
    assert inbox.poll(7.0) == []  # waiting for its status
    steady[0] = 7.003
    inbox.on_emtm_status(status(100.0, "uncertain", "0.4"))
    (e,) = inbox.poll(7.003)
    assert e.status == "uncertain" and e.quality == pytest.approx(0.4) and e.arrival_s == 7.0
    # A pose whose status never comes goes on without it after PAIR_WAIT_S.
    inbox.on_emtm_pose(pose_at(100.1))
    assert inbox.poll(7.003 + 0.5 * PAIR_WAIT_S) == []
    (e,) = inbox.poll(7.003 + 1.01 * PAIR_WAIT_S)
    assert e.status is None and math.isnan(e.quality)
    # The status first: paired at once.
    inbox.on_emtm_status(status(100.2, "tracking", "0.9"))
    inbox.on_emtm_pose(pose_at(100.2))
    (e,) = inbox.poll(7.003)
    assert e.status == "tracking" and e.quality == pytest.approx(0.9)


# ----------------------------------------------------------------------------- config, runner, CLI


def test_deploy_config_round_trip_and_clear_errors(tmp_path):
    cfg = DeployConfig(policy="pid", safety=SafetyConfig(max_speed_mps=0.8))
    p = tmp_path / "deploy.json"
    p.write_text(json.dumps(cfg.to_dict()))
    assert DeployConfig.load(p) == cfg
    p.write_text(json.dumps({"safety": {"max_sped_mps": 1.0}}))
    with pytest.raises(ConfigError, match="Did you mean 'max_speed_mps'"):
        DeployConfig.load(p)
    with pytest.raises(ConfigError, match="transport"):
        DeployConfig(transport="serial")
    with pytest.raises(ConfigError, match="unknown env id"):
        env_config_for("NoSuchEnv-v0")
    assert env_config_for("SideBySide-v0", {"lidar": {"num_beams": 64}}).lidar.num_beams == 64


def test_runner_refuses_bad_setups_with_what_to_do():
    cfg = Session().env_config()
    with pytest.raises(ValueError, match="control period"):
        DeployRunner(ConstPolicy(), [], NullActuator(), 20.0, ObservationPipeline(cfg))
    with pytest.raises(TypeError, match="predict"):
        DeployRunner(object(), [], NullActuator(), 30.0, ObservationPipeline(cfg))
    runner = DeployRunner(
        ConstPolicy(), [], NullActuator(), 30.0, ObservationPipeline(cfg), clock=lambda: 0.0
    )
    with pytest.raises(TimeoutError, match="no LiDAR scan and no odometry"):
        runner.start(timeout_s=-1.0, sleep=lambda dt: None)


def test_cli_record_sim_and_replay(tmp_path, capsys):
    bag = tmp_path / "ep"
    assert (
        cli(
            [
                "record-sim",
                "--env",
                "SideBySideLine-v0",
                "--seed",
                "3",
                "--out",
                str(bag),
                "--steps",
                "90",
            ]
        )
        == 0
    )
    report = tmp_path / "rep.json"
    assert cli(["replay", str(bag), "--policy", "mpc", "--report", str(report)]) == 0
    data = json.loads(report.read_text())
    assert data["compared"] == 90 and data["max_abs_dv_mps"] <= 1e-5
    again = ["replay", str(bag), "--policy", "pid-noff", "--report", str(report)]
    assert cli(again) == 2  # an earlier report is not overwritten silently
    assert "exists" in capsys.readouterr().err and json.loads(report.read_text()) == data
    assert cli([*again, "--force"]) == 0
    assert json.loads(report.read_text())["max_abs_dv_mps"] > 1e-3  # another policy diverges
    assert cli(["replay", str(tmp_path / "missing"), "--policy", "mpc"]) == 2
    assert "no bag at" in capsys.readouterr().err
    assert cli(["record-sim", "--out", str(bag)]) == 2  # exists: not overwritten
    assert "exists" in capsys.readouterr().err


def test_cli_errors_are_one_line_not_tracebacks(tmp_path, capsys):
    """What a newcomer mistypes: an unknown env id, a file that is no bag, a negative seed,
    a deploy config that is no JSON: each one "error:" line and exit code 2."""
    junk = tmp_path / "notabag"
    junk.write_text("hello")
    bad_cfg = tmp_path / "robot.json"
    bad_cfg.write_text("{not json")
    cases = [
        (["record-sim", "--env", "Nope-v0", "--out", str(tmp_path / "b")], "unknown env id"),
        (["replay", str(junk), "--policy", "mpc"], "cannot read .* as a ROS 1 .bag"),
        (["replay", str(tmp_path), "--policy", "mpc"], "cannot read .* as a ROS 1 .bag"),
        (["run", "--config", str(bad_cfg)], "not valid JSON"),
    ]
    for argv, message in cases:
        assert cli(argv) == 2, argv
        err = capsys.readouterr().err
        assert re.search(message, err) and "Traceback" not in err, (argv, err)
    with pytest.raises(SystemExit) as exit_info:
        cli(["record-sim", "--seed", "-1", "--out", str(tmp_path / "c")])
    assert exit_info.value.code == 2
    assert "a seed is an integer >= 0" in capsys.readouterr().err


def test_the_shipped_example_config_is_valid():
    from importlib.resources import files

    path = files("accompany_gym.deploy") / "example_config.json"
    cfg = DeployConfig.load(str(path))
    assert cfg.transport == "ros2" and set(cfg.direct) == {"lidar", "odom", "actuator"}
    assert cfg.env_config().lidar.num_beams == 360


@pytest.mark.parametrize(
    "text, suffix, message",
    [
        ("null", ".json", "a mapping of settings, got NoneType"),
        ("[]", ".json", "a mapping of settings, got list"),
        ("0", ".yaml", "a mapping of settings, got int"),
        ("a: [1, 2", ".yaml", "not valid YAML"),
        ('{"safety": {"stop_length_m": 0.0}}', ".json", "a smaller zone stops nothing"),
        ('{"safety": {"person_exclusion_m": 50}}', ".json", "obstacles beside the person"),
        ('{"safety": {"lidar_timeout_s": 100}}', ".json", "at most 2"),
        ('{"env_id": "Nope-v0"}', ".json", "unknown env id"),
    ],
)
def test_deploy_config_files_that_would_switch_protections_off_are_refused(
    tmp_path, text, suffix, message
):
    path = tmp_path / f"robot{suffix}"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        DeployConfig.load(path)
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00{")
    with pytest.raises(ConfigError, match="not a UTF-8 text file"):
        DeployConfig.load(tmp_path / "bin.json")


@pytest.mark.parametrize("ros1", [False, True], ids=["ros2", "ros1"])
def test_a_damaged_bag_keeps_what_it_holds_and_says_what_was_lost(tmp_path, ros1):
    """After a power cut the truncated bag is exactly the file one needs: cut anywhere from
    5 % to 99.4 %, it reads as the readings stored before the cut (none invented, each one the
    whole bag's), with a note of the damage; never a traceback."""
    from accompany_gym.deploy.synthetic import Session

    whole_path = tmp_path / ("whole.bag" if ros1 else "whole")
    Session(duration_s=8.0).write_bag(whole_path, ros1=ros1)
    whole = read_bag(whole_path)
    assert whole.damage is None
    blob_path = whole_path if ros1 else next(whole_path.glob("*.db3"))
    blob = blob_path.read_bytes()
    everything = {(round(t, 9), type(r).__name__) for t, r in whole.readings}
    kept = []
    for k, frac in enumerate(np.linspace(0.05, 0.994, 12)):
        cut = tmp_path / f"cut{k}"
        if ros1:
            cut = cut.with_suffix(".bag")
            cut.write_bytes(blob[: int(frac * len(blob))])
        else:  # the folder as a power cut leaves it: no metadata.yaml, the database cut
            cut.mkdir()
            (cut / blob_path.name).write_bytes(blob[: int(frac * len(blob))])
        s = read_bag(cut)
        assert s.damage, frac
        n = len(s.readings)
        kept.append(n)
        got = {(round(t, 9), type(r).__name__) for t, r in s.readings}
        assert got <= everything and len(got) == n, frac  # nothing invented, nothing twice
    assert kept == sorted(kept) and kept[-1] >= 0.95 * len(whole.readings), kept
    assert kept[len(kept) // 2] >= 0.3 * len(whole.readings), kept


def test_a_bag_with_one_very_late_message_ends_at_the_silence(tmp_path):
    """One message 10^6 s after the rest used to ask for 3e7 replay ticks (out of memory)."""
    from accompany_gym.deploy.bag import BagWriter
    from accompany_gym.deploy.synthetic import Session

    s = Session(duration_s=2.0)
    with BagWriter(tmp_path / "late") as w:
        for t, r in s.readings():
            if isinstance(r, TwistMsg):
                w.odom(t, r.v_mps, r.w_radps)
        w.odom(1e6, 0.0, 0.0)
    session = read_bag(tmp_path / "late")
    assert "silence of" in session.damage and len(session.ticks) < 100


def test_a_live_log_with_its_start_phase_replays_exactly(tmp_path):
    """The readings start() consumes while waiting for the first scan are logged too (as a
    "start" record), so replaying a real run's log gives its commands on every tick (it used
    to diverge on the first ticks)."""
    env = gym.make("SideBySideFigure8-v0")
    record_sim(env, make_policy("mpc", env), tmp_path / "bag", seed=2, max_steps=120)
    session = read_bag(tmp_path / "bag")
    cfg = env.unwrapped.cfg
    now = [0.0]

    def sleep(dt):
        now[0] += dt

    with TickLog(tmp_path / "run.jsonl", {"env_config": cfg.to_dict()}) as log:
        runner = DeployRunner(
            make_policy("mpc", PolicyTarget(cfg)),
            session.sources(),
            NullActuator(),
            30.0,
            ObservationPipeline(cfg),
            log=log,
            clock=lambda: now[0],
            enforce_budget=False,
        )
        now[0] = -0.05  # the loop starts before the first scan arrives
        runner.start(timeout_s=2.0, sleep=sleep)
        live = []
        for t in session.ticks[1:]:  # the first tick after start: the scan came during start
            now[0] = t
            live.append(runner.tick(t))
    _, again = load_log_session(tmp_path / "run.jsonl")
    assert len(again.ticks) == len(live)
    run = shadow(again, make_policy("mpc", PolicyTarget(cfg)), cfg)
    assert [r.raw for r in run.results] == [r.raw for r in live]
