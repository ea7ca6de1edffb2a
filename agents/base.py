"""The one policy protocol: SB3's ``predict`` signature plus ``reset``.

Every controller (MPC, PID, scripted, learned) implements it, so one evaluation loop and the
deployment wrapper serve all of them.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Policy(Protocol):
    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """A normalised action in [-1, 1]^2 for one observation, and the recurrent state."""
        ...

    def reset(self, seed: int | None = None) -> None:
        """Forgets everything about the previous episode."""
        ...
