"""The paper's controller: model -> problem -> QP -> controller (feed-forward + incremental MPC)."""

from agents.mpc.controller import MpcPolicy, StepStats
from agents.mpc.problem import MpcConfig

__all__ = ["MpcConfig", "MpcPolicy", "StepStats"]
