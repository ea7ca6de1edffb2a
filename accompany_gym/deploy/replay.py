"""Shadow mode: run a policy on a recorded session, its commands beside the logged ones.

The session comes from a ROS bag (:func:`accompany_gym.deploy.bag.read_bag`) or from the run
loop's own log (:func:`load_log_session`). The readings go through the same pipeline, policy
call and safety layer as on the robot (:class:`~accompany_gym.deploy.runner.DeployRunner`,
with the recorded times as its clock); nothing is actuated. The report gives the divergence
between the shadow policy's raw command and the logged one, and the safety states.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from accompany_gym.config import EnvConfig
from accompany_gym.deploy.bag import BagSession
from accompany_gym.deploy.emtm import DeployEmtmConfig
from accompany_gym.deploy.lidar import DeployLidarConfig
from accompany_gym.deploy.log import read_log
from accompany_gym.deploy.pipeline import ObservationPipeline
from accompany_gym.deploy.runner import DeployRunner, NullActuator, TickResult
from accompany_gym.deploy.safety import SafetyConfig
from accompany_gym.policy import Policy


@dataclass
class ShadowReport:
    """Divergence of the shadow policy from the logged commands (SI units)."""

    ticks: int
    compared: int
    max_abs_dv_mps: float
    max_abs_dw_radps: float
    rms_dv_mps: float
    rms_dw_radps: float
    within_tolerance_fraction: float
    tolerance: tuple[float, float]
    safety_states: dict[str, int]
    policy_ms_p50: float
    policy_ms_p99: float
    faults: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def summary(self) -> str:
        return (
            f"{self.compared}/{self.ticks} ticks compared: |dv| max {self.max_abs_dv_mps:.4f} m/s "
            f"(rms {self.rms_dv_mps:.4f}), |dw| max {self.max_abs_dw_radps:.4f} rad/s "
            f"(rms {self.rms_dw_radps:.4f}); {100 * self.within_tolerance_fraction:.1f} % within "
            f"({self.tolerance[0]} m/s, {self.tolerance[1]} rad/s); policy {self.policy_ms_p50:.2f} ms "
            f"median, {self.policy_ms_p99:.2f} ms p99; safety states {self.safety_states}"
        )

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2))


@dataclass
class ShadowRun:
    report: ShadowReport
    results: list[TickResult]


def load_log_session(path: str | Path) -> tuple[dict[str, Any], BagSession]:
    """A run-loop log as a session: its header and the readings, ticks and raw commands."""
    header, ticks = read_log(path)
    readings = []
    times = []
    commands = []
    for rec in ticks:
        for r in rec["inputs"]:
            readings.append((r.arrival_s, r))
        if rec.get("phase") == "start":  # readings the run loop consumed before its first tick
            continue
        times.append(float(rec["t_s"]))
        raw = rec.get("raw")
        commands.append((math.nan, math.nan) if raw is None else (float(raw[0]), float(raw[1])))
    return header, BagSession(readings, times, commands)


def shadow(
    session: BagSession,
    policy: Policy,
    env_cfg: EnvConfig,
    emtm: DeployEmtmConfig | None = None,
    lidar: DeployLidarConfig | None = None,
    safety: SafetyConfig | None = None,
    tolerance: tuple[float, float] = (0.01, 0.01),
    enforce_budget: bool = False,
) -> ShadowRun:
    """Runs ``policy`` over ``session`` (see the module docstring)."""
    pipeline = ObservationPipeline(env_cfg, emtm, lidar)
    runner = DeployRunner(
        policy,
        session.sources(),
        NullActuator(),
        1.0 / env_cfg.ctrl_dt_s,
        pipeline,
        safety,
        enforce_budget=enforce_budget,
    )
    policy.reset()
    results = [runner.tick(t) for t in session.ticks]
    dv, dw = [], []
    for res, logged in zip(results, session.commands):
        if res.raw is None or not all(math.isfinite(c) for c in logged):
            continue
        dv.append(res.raw[0] - logged[0])
        dw.append(res.raw[1] - logged[1])
    a_dv, a_dw = np.abs(np.array(dv)), np.abs(np.array(dw))
    within = (a_dv <= tolerance[0]) & (a_dw <= tolerance[1])
    ms = np.array([r.policy_s * 1e3 for r in results if r.observation is not None] or [0.0])
    states: dict[str, int] = {}
    for r in results:
        states[r.safe.state] = states.get(r.safe.state, 0) + 1
    report = ShadowReport(
        ticks=len(results),
        compared=len(dv),
        max_abs_dv_mps=float(a_dv.max()) if len(dv) else math.nan,
        max_abs_dw_radps=float(a_dw.max()) if len(dw) else math.nan,
        rms_dv_mps=float(np.sqrt(np.mean(a_dv**2))) if len(dv) else math.nan,
        rms_dw_radps=float(np.sqrt(np.mean(a_dw**2))) if len(dw) else math.nan,
        within_tolerance_fraction=float(within.mean()) if len(dv) else math.nan,
        tolerance=tolerance,
        safety_states=states,
        policy_ms_p50=float(np.percentile(ms, 50)),
        policy_ms_p99=float(np.percentile(ms, 99)),
        faults=sorted({r.fault for r in results if r.fault}),
    )
    return ShadowRun(report, results)
