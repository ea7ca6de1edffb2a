"""Learned policies: features, demonstrations, BC and DAgger (torch), the policy bundle."""

from pathlib import Path

from agents.learned.bundle import BundleError, LearnedPolicy, PolicyBundle
from agents.learned.data import Demonstrations
from agents.learned.features import FeatureSpec, Featurizer
from agents.learned.rl import FeatureObservation, export_sb3

PRETRAINED = Path(__file__).resolve().parent / "pretrained"

__all__ = [
    "PRETRAINED",
    "BundleError",
    "Demonstrations",
    "FeatureObservation",
    "FeatureSpec",
    "Featurizer",
    "LearnedPolicy",
    "PolicyBundle",
    "export_sb3",
]
