"""Demonstration data: a frozen container saved and loaded without pickle."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Demonstrations:
    """Expert-labelled states.

    Attributes:
        features: (N, F) float32, the learner's features of each visited observation.
        actions: (N, 2) float32, the expert's normalised action for that observation.
        episode: (N,) int64, an episode id per row (splits must not cut episodes).
        meta: JSON-safe description (env ids, expert, feature spec, seeds, DAgger round).
    """

    features: np.ndarray
    actions: np.ndarray
    episode: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.features)
        if self.features.ndim != 2 or self.actions.shape != (n, 2) or self.episode.shape != (n,):
            raise ValueError(
                f"Demonstrations: need features (N, F), actions (N, 2), episode (N,); got "
                f"{self.features.shape}, {self.actions.shape}, {self.episode.shape}"
            )

    def __len__(self) -> int:
        return len(self.features)

    def concat(self, other: Demonstrations) -> Demonstrations:
        """Aggregates (DAgger); episode ids of ``other`` are shifted to stay unique."""
        shift = int(self.episode.max()) + 1 if len(self) else 0
        return Demonstrations(
            np.concatenate([self.features, other.features]),
            np.concatenate([self.actions, other.actions]),
            np.concatenate([self.episode, other.episode + shift]),
            {**self.meta, "aggregated": self.meta.get("aggregated", 1) + 1},
        )

    def split(
        self, val_fraction: float, rng: np.random.Generator
    ) -> tuple[Demonstrations, Demonstrations]:
        """Train/validation split by whole episodes."""
        eps = np.unique(self.episode)
        n_val = max(1, int(round(val_fraction * len(eps)))) if len(eps) > 1 else 0
        val_eps = set(rng.choice(eps, n_val, replace=False).tolist()) if n_val else set()
        mask = np.array([e in val_eps for e in self.episode.tolist()])
        return self._subset(~mask), self._subset(mask)

    def _subset(self, mask: np.ndarray) -> Demonstrations:
        return Demonstrations(
            self.features[mask], self.actions[mask], self.episode[mask], dict(self.meta)
        )

    def save(self, path: str | os.PathLike[str]) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as fh:
            np.savez_compressed(
                fh,
                features=self.features,
                actions=self.actions,
                episode=self.episode,
                meta=np.frombuffer(json.dumps(self.meta).encode("utf-8"), dtype=np.uint8),
            )
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Demonstrations:
        with np.load(path, allow_pickle=False) as d:
            return cls(
                d["features"],
                d["actions"],
                d["episode"],
                json.loads(d["meta"].tobytes().decode("utf-8")),
            )
