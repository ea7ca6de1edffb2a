"""One evaluation loop for every policy: the same seeded episodes, the same metrics."""

from __future__ import annotations

import contextlib
import datetime
import io
import os
import re
import shlex
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import gymnasium as gym
import numpy as np

import accompany_gym  # noqa: F401
from accompany_gym.metrics import EpisodeLog, episode_metrics, episode_outcome
from agents import make_policy

FIGURES = Path(__file__).resolve().parent / "figures"


@dataclass
class Episode:
    env_id: str
    policy: str
    seed: int
    metrics: dict[str, float]
    log: EpisodeLog
    policy_step_s: list[float] = field(default_factory=list)
    solve_s: list[float] = field(default_factory=list)
    fallbacks: int = 0
    terminated: bool = False


def rollout(
    env_id: str,
    policy_name: str,
    seed: int,
    env_kwargs: dict[str, Any] | None = None,
    policy_kwargs: dict[str, Any] | None = None,
) -> Episode:
    """Runs one episode of ``policy_name`` on ``env_id`` with ``seed``; returns its metrics."""
    env = gym.make(env_id, **(env_kwargs or {}))
    policy = make_policy(policy_name, env, **(policy_kwargs or {}))
    cfg = env.unwrapped.cfg
    obs, info = env.reset(seed=seed)
    policy.reset(seed)
    log = EpisodeLog()
    step_s: list[float] = []
    solve_s: list[float] = []
    terminated = False
    while True:
        t0 = time.perf_counter()
        action, _ = policy.predict(obs)
        step_s.append(time.perf_counter() - t0)
        stats = getattr(policy, "stats", None)
        if stats is not None:
            solve_s.append(stats.solve_time_s)
        obs, _, terminated, truncated, info = env.step(action)
        if stats is not None and hasattr(stats, "alpha_d"):
            log.record_decision(stats.alpha_d, stats.formation)
        log.append(info)
        if terminated or truncated:
            break
    env.close()
    m = episode_metrics(
        log, cfg.formation.rho_d_m, cfg.formation.alpha_d_rad,
        cfg.robot.control_point_offset_m, cfg.formation_tolerance,
    )
    # The env's success rule (no collision, in formation for success_fraction of the steps),
    # judged against the side the controller chose: the env's own for a fixed side.
    m["success_chosen"] = float(
        m["collisions"] == 0
        and not log.person_lost[-1]
        and m["in_formation_chosen"] >= cfg.success_fraction
    )
    m["policy_ms_mean"] = 1e3 * float(np.mean(step_s))
    m["policy_ms_p99"] = 1e3 * float(np.percentile(step_s, 99))
    fallbacks = int(getattr(getattr(policy, "stats", None), "fallbacks", 0))
    return Episode(env_id, policy_name, seed, m, log, step_s, solve_s, fallbacks, bool(terminated))


def outcome(ep: Episode) -> str:
    """How the episode ended, in CrowdNav's classes (:func:`accompany_gym.metrics.episode_outcome`),
    success judged against the side the controller chose (``success_chosen``)."""
    o = episode_outcome(ep.log)
    if o in ("success", "timeout") and "success_chosen" in ep.metrics:
        return "success" if ep.metrics["success_chosen"] else "timeout"
    return o


def fmt(x: float, nd: int = 3) -> str:
    if x != x:
        return "-"
    if x == float("inf"):
        return "inf"
    return f"{x:.{nd}f}"


# ----------------------------------------------------------------------------- generated docs

REPO = Path(__file__).resolve().parents[1]


def _provenance() -> str:
    """``commit abc1234`` (``+ local changes`` when the tree is dirty), or "" outside git."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
            check=True,
        ).stdout.strip()
        # The scripts' own outputs (docs pages, figures) do not count as local changes.
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
             ":(exclude)docs", ":(exclude)eval/figures"], cwd=REPO,
            capture_output=True, text=True, check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""
    return f"commit {head}" + (" + local changes" if dirty else "")


def write_section(path: str | Path, name: str, body: str, command: str) -> None:
    """Puts ``body`` between ``<!-- begin NAME -->`` and ``<!-- end NAME -->`` in ``path``.

    The section starts with the command that made it and when, so that no number in the docs
    is typed by hand; the rest of the page is kept. A page without the markers gets the
    section appended.
    """
    p = Path(path)
    text = p.read_text() if p.exists() else ""
    stamp = f"{datetime.date.today().isoformat()}, {_provenance()}".rstrip(", ")
    block = (
        f"<!-- begin {name} -->\n"
        f"*Generated by `{command}` ({stamp}); do not edit by hand.*\n\n"
        f"{body.strip()}\n"
        f"<!-- end {name} -->"
    )
    pattern = re.compile(rf"<!-- begin {re.escape(name)} -->.*?<!-- end {re.escape(name)} -->", re.S)
    if pattern.search(text):
        text = pattern.sub(lambda _m: block, text)
    else:
        text = text.rstrip("\n") + ("\n\n" if text else "") + block + "\n"
    p.write_text(text)


class _Tee(io.TextIOBase):
    def __init__(self, out: Any) -> None:
        self.out = out
        self.buf = io.StringIO()

    def write(self, s: str) -> int:
        self.out.write(s)
        return self.buf.write(s)

    def flush(self) -> None:
        self.out.flush()


_CLI_HELP = """
options of every eval script:
  --markdown FILE       also write the printed tables into FILE (e.g. docs/results.md), in the
                        section named after the script, headed by the exact command
  --section NAME        with --markdown: the section's name instead of the script's"""


def cli(main: Callable[[list[str] | None], Any], module: str, argv: Sequence[str] | None = None) -> Any:
    """Runs a script's ``main`` with two more options: ``--markdown FILE`` also writes what the
    script prints (its tables) into FILE's section named after the script (or ``--section
    NAME``), headed by the exact command (see :func:`write_section`)."""
    args = list(sys.argv[1:] if argv is None else argv)
    opts: dict[str, str] = {}
    for flag in ("--markdown", "--section"):
        if flag in args:
            i = args.index(flag)
            if i + 1 >= len(args):
                raise SystemExit(f"{module}: {flag} needs a value, e.g. --markdown docs/results.md")
            opts[flag] = args[i + 1]
            del args[i : i + 2]
    if "-h" in args or "--help" in args:
        try:
            return main(args)  # argparse prints the script's own options and exits
        finally:
            print(_CLI_HELP)
    target = opts.get("--markdown")
    if target is None:
        if "--section" in opts:
            raise SystemExit(f"{module}: --section names a part of the --markdown file; give both")
        return main(args)
    tee = _Tee(sys.stdout)
    with contextlib.redirect_stdout(tee):
        result = main(args)
    command = " ".join(["python -m", module, *map(shlex.quote, args)])
    section = opts.get("--section", module.rsplit(".", 1)[-1])
    body = tee.buf.getvalue().replace(f"{REPO}{os.sep}", "")  # paths relative to the checkout
    if not any(line.startswith("|") for line in body.splitlines()):  # aligned text, not tables
        body = "```text\n" + body.strip("\n") + "\n```"
    write_section(target, section, body, command)
    print(f"wrote the tables into {target}")
    return result
