"""Shared pieces of the training scripts: run folders, tensorboard, evaluation."""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

RUNS = Path(__file__).resolve().parents[1] / "runs"


def run_dir(env_id: str, algo: str, seed: int, root: Path | None = None) -> Path:
    """``runs/<env>__<algo>__<seed>__<time>/``."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = (root or RUNS) / f"{env_id}__{algo}__{seed}__{stamp}"
    path.mkdir(parents=True, exist_ok=True)
    return path


def writer(path: Path) -> Any:
    """A tensorboard SummaryWriter (None when tensorboard is not installed)."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # pragma: no cover - the learn extra installs it
        return None
    return SummaryWriter(str(path))


def save_json(path: Path, obj: Any) -> None:
    path.write_text(
        json.dumps(
            obj,
            indent=1,
            default=lambda o: asdict(o) if hasattr(o, "__dataclass_fields__") else str(o),
        )
    )


def evaluate(
    policy: str, env_id: str, seeds: list[int], tb: Any = None, step: int = 0, tag: str = "eval"
) -> dict[str, float]:
    """Mean episode metrics of ``policy`` (a name or bundle path) on the seeded episodes."""
    import numpy as np

    from eval.common import rollout

    ms = [rollout(env_id, policy, s).metrics for s in seeds]
    out = {k: float(np.mean([m[k] for m in ms])) for k in ms[0]}
    out["collisions"] = float(sum(m["collisions"] for m in ms))
    if tb is not None:
        for k in ("rmse_rho_m", "rmse_alpha_rad", "rmse_beta_rad", "in_formation", "collisions"):
            tb.add_scalar(f"{tag}/{env_id}/{k}", out[k], step)
    return out
