"""``python -m accompany_gym.deploy``: record-sim, replay (shadow mode), run (on the robot).

Policies are built by name with ``agents.make_policy`` (``mpc``, ``pid``, ``dagger``, ... or a
bundle path): the command line is the one place in ``accompany_gym`` that imports ``agents``,
and only when a policy is asked for.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from pathlib import Path
from typing import Any


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a seed is an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"a seed is an integer >= 0, got {value}")
    return value


def _make_policy(name: str, target: Any, **kwargs: Any) -> Any:
    try:
        agents = importlib.import_module("agents")
    except ImportError as exc:
        raise SystemExit(
            f"building a policy needs the agents package (pip install -e .): {exc}"
        ) from exc
    return agents.make_policy(name, target, **kwargs)


def _record_sim(args: argparse.Namespace) -> int:
    import gymnasium as gym

    import accompany_gym  # noqa: F401
    from accompany_gym.deploy.sim import record_sim
    from accompany_gym.scenarios import config_for_id

    config_for_id(args.env)  # an unknown id: a ConfigError listing the registered ones
    if Path(args.out).exists() and not args.force:
        raise FileExistsError(f"{args.out} exists; choose another --out or pass --force")
    if Path(args.out).exists():
        import shutil

        shutil.rmtree(args.out) if Path(args.out).is_dir() else Path(args.out).unlink()
    env = gym.make(args.env, noise_free=args.noise_free)
    policy = _make_policy(args.policy, env)
    rec = record_sim(env, policy, args.out, seed=args.seed, max_steps=args.steps, env_id=args.env)
    print(
        f"wrote {args.out}: {len(rec.times_s)} control ticks ({rec.times_s[-1]:.1f} s) of {args.env} seed {args.seed} with {args.policy}"
    )
    return 0


def _replay(args: argparse.Namespace) -> int:
    from accompany_gym.config import EnvConfig
    from accompany_gym.deploy.bag import read_bag
    from accompany_gym.deploy.config import DeployConfig, env_config_for
    from accompany_gym.deploy.replay import load_log_session, shadow
    from accompany_gym.policy import PolicyTarget

    dcfg = DeployConfig.load(args.config) if args.config else DeployConfig()
    src = Path(args.session)
    if src.is_file() and src.suffix in (".jsonl", ".log"):
        header, session = load_log_session(src)
        env_cfg = EnvConfig.from_dict(header["env_config"])
    else:
        session = read_bag(src, dcfg.topics, dcfg.rate_hz)
        if session.damage:
            print(f"warning: {src} is damaged; {session.damage}", file=sys.stderr)
        if args.env:
            env_cfg = env_config_for(args.env, dcfg.env_overrides)
        elif "env_config" in session.custom:
            env_cfg = EnvConfig.from_dict(json.loads(session.custom["env_config"]))
        else:
            env_cfg = dcfg.env_config()
    policy = _make_policy(args.policy, PolicyTarget(env_cfg))
    run = shadow(
        session,
        policy,
        env_cfg,
        dcfg.emtm,
        dcfg.lidar,
        dcfg.safety,
        tolerance=(args.tol_v, args.tol_w),
    )
    print(run.report.summary())
    out = (
        Path(args.report)
        if args.report
        else src.with_name(src.name.rstrip("/") + f".shadow-{Path(args.policy).stem}.json")
    )
    if out.exists() and not args.force:
        raise FileExistsError(
            f"{out} exists (an earlier report); pass --report FILE for another one or --force "
            "to overwrite it"
        )
    run.report.save(out)
    print(f"saved the divergence report to {out}")
    return 0


def _import(path: str, what: str) -> Any:
    mod, _, attr = path.partition(":")
    if not mod or not attr:
        raise SystemExit(f"direct.{what} must be 'package.module:function', got {path!r}")
    return getattr(importlib.import_module(mod), attr)


def _run(args: argparse.Namespace) -> int:
    from accompany_gym.deploy.config import DeployConfig
    from accompany_gym.deploy.log import TickLog
    from accompany_gym.deploy.pipeline import ObservationPipeline
    from accompany_gym.deploy.runner import DeployRunner
    from accompany_gym.policy import PolicyTarget

    dcfg = DeployConfig.load(args.config)
    env_cfg = dcfg.env_config()
    target = PolicyTarget(env_cfg, dcfg.env_id)
    # A bundle for another layout is refused here. On the robot, MPC solves are capped in wall
    # time at half the policy budget (a capped solve falls back to the shifted plan).
    policy = _make_policy(
        dcfg.policy, target, solver_time_limit_s=0.5 * dcfg.safety.policy_budget_s
    )
    duration = args.duration if args.duration is not None else dcfg.duration_s
    log_path = Path(dcfg.log_dir) / time.strftime("deploy_%Y%m%d_%H%M%S.jsonl")
    header = {
        "env_id": dcfg.env_id,
        "env_config": env_cfg.to_dict(),
        "deploy_config": dcfg.to_dict(),
        "policy": dcfg.policy,
        "layout": target.layout.to_dict(),
    }

    def build(sources: list[Any], actuator: Any, cfg: DeployConfig = dcfg) -> DeployRunner:
        log = TickLog(log_path, {**header, "deploy_config": cfg.to_dict()}, cfg.log_observations)
        pipe = ObservationPipeline(env_cfg, cfg.emtm, cfg.lidar)
        return DeployRunner(policy, sources, actuator, cfg.rate_hz, pipe, cfg.safety, log)

    print(f"logging every tick to {log_path}", flush=True)
    if dcfg.transport == "ros2":
        from accompany_gym.deploy.ros2 import spin

        spin(lambda inbox, act, cfg: build([inbox], act, cfg), dcfg, duration or 0.0, args.ros_args)
        return 0
    if args.ros_args:
        raise SystemExit("--ros-args only apply to transport 'ros2'")
    from accompany_gym.deploy.emtm import AmfitrackSource

    for key in ("lidar", "odom", "actuator"):
        if key not in dcfg.direct:
            raise SystemExit(
                f"transport 'direct' needs direct.{key} = 'package.module:function' in {args.config}"
            )
    emtm = AmfitrackSource(dcfg.emtm, time.monotonic)
    lidar = _import(dcfg.direct["lidar"], "lidar")(dcfg)
    odom = _import(dcfg.direct["odom"], "odom")(dcfg)
    actuator = _import(dcfg.direct["actuator"], "actuator")(dcfg)

    class _Emtm:
        def poll(self, now_s: float) -> list[Any]:
            return emtm.poll()

    runner = build([_Emtm(), lidar, odom], actuator)
    try:
        runner.start()
        runner.run(duration_s=duration or None)
    finally:
        emtm.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m accompany_gym.deploy", description=__doc__.splitlines()[0]
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record-sim", help="a simulated episode as a ROS 2 bag")
    r.add_argument("--env", default="SideBySide-v0", help="env id (default SideBySide-v0)")
    r.add_argument("--seed", type=_seed, default=0, help="episode seed (an integer >= 0)")
    r.add_argument("--out", required=True, help="the bag directory to create")
    r.add_argument("--policy", default="mpc", help="the policy that drives (default mpc)")
    r.add_argument("--steps", type=int, default=None, help="stop after this many control steps")
    r.add_argument("--noise-free", action="store_true", help="ideal sensors")
    r.add_argument("--force", action="store_true", help="replace an existing --out")
    r.set_defaults(fn=_record_sim)
    s = sub.add_parser("replay", help="shadow mode: a policy on a recorded bag or deploy log")
    s.add_argument("session", help="a ROS 1/2 bag or a deploy log (.jsonl)")
    s.add_argument("--policy", required=True, help="a policy name or a bundle path")
    s.add_argument("--config", default=None, help="deploy config (topics, EMTM, LiDAR, safety)")
    s.add_argument("--env", default=None, help="env id of the layout (default: from the bag)")
    s.add_argument("--report", default=None, help="where to save the divergence report (JSON)")
    s.add_argument("--tol-v", type=float, default=0.01, help="speed tolerance [m/s]")
    s.add_argument("--tol-w", type=float, default=0.01, help="turn-rate tolerance [rad/s]")
    s.add_argument("--force", action="store_true", help="overwrite an existing report")
    s.set_defaults(fn=_replay)
    u = sub.add_parser("run", help="run a policy on the robot")
    u.add_argument("--config", required=True, help="deploy config file (JSON or YAML)")
    u.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    u.epilog = (
        "Anything after --ros-args goes to the ROS 2 node (transport 'ros2'), e.g. "
        "--ros-args -p rate_hz:=30 -p scan_topic:=/front/scan -r __node:=deploy"
    )
    u.set_defaults(fn=_run)
    p.add_argument(
        "--traceback", action="store_true", help="show the Python traceback of an error"
    )
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if "--ros-args" in argv:  # ROS 2's own arguments, passed through to rclpy untouched
        k = argv.index("--ros-args")
        argv, ros_args = argv[:k], argv[k:]
    args = p.parse_args(argv)
    args.ros_args = ros_args
    try:
        return int(args.fn(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # every failure is one "error:" line (--traceback for details)
        if args.traceback:
            raise
        kind = "" if isinstance(exc, (ValueError, OSError)) else f"{type(exc).__name__}: "
        print(f"error: {kind}{exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
