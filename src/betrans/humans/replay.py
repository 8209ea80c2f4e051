"""A human who repeats recorded choices: the playback behind the partner ``replay``.

``RecordedHuman(sessions, name)`` is a ``VectorPartner`` that plays given sessions back. Each
environment plays one session: the first reset gives environment i session i, later resets
the following ones (after the last, the first again). At each choice moment the target is the
one the session holds for that moment (episode of the session, and pass in the "pass" mode);
a moment the session does not have is a ValueError saying so. It does not react to the robot.

The sessions usually come from a Minari recording (``betrans.datasets.ReplayPartner`` reads
one); any list of per-episode choices works, e.g. a hand-written schedule of targets.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


class RecordedHuman:
    """Sessions of recorded choices played back (a ``VectorPartner``)."""

    def __init__(
        self,
        sessions: Sequence[dict[str, Any]],
        name: str = "a recording",
        n_targets: int | None = None,
    ) -> None:
        """
        Args:
            sessions: one dict per session: ``choices`` (a list over its episodes of the
                targets set at that episode's choice moments, in order), optionally
                ``human_id`` (int) and ``weights`` (the human's (w_c, w_lf, w_hf))
            name: what the errors call the recording (``dataset NAME`` for a dataset's)
            n_targets: the game's K; every choice must lie in 0..K-1
        """
        if not sessions:
            raise ValueError(f"{name}: a recorded human needs at least one session, got 0")
        self.name = name
        self.sessions = [
            {
                "choices": [np.asarray(c, dtype=np.int64).reshape(-1) for c in s["choices"]],
                "human_id": int(s.get("human_id", i)),
                "weights": np.asarray(s.get("weights", [np.nan] * 3), dtype=float).reshape(-1)[:3],
            }
            for i, s in enumerate(sessions)
        ]
        if n_targets is not None:
            for i, s in enumerate(self.sessions):
                for e, c in enumerate(s["choices"]):
                    if ((c < 0) | (c >= n_targets)).any():
                        raise ValueError(
                            f"{name}: session {i}, episode {e} has a target outside "
                            f"0..{n_targets - 1} (n_targets={n_targets})"
                        )
        self.cursor = 0
        self.assigned = np.zeros(0, dtype=np.int64)

    def reset(self, rng: np.random.Generator, n: int) -> None:
        m = len(self.sessions)
        self.assigned = (self.cursor + np.arange(n)) % m
        self.cursor = int((self.cursor + n) % m)

    def choose_batch(self, h: Any) -> tuple[np.ndarray, np.ndarray]:
        n = len(self.assigned)
        targets = np.empty(n, dtype=np.int64)
        for i, s in enumerate(self.assigned):
            eps = self.sessions[s]["choices"]
            if h.episode >= len(eps) or h.pass_index >= len(eps[h.episode]):
                held = (
                    f"{len(eps[h.episode])} choices in that episode"
                    if h.episode < len(eps)
                    else f"that session holds {len(eps)} episodes"
                )
                raise ValueError(
                    f"{self.name}: the recording has no choice for episode {h.episode}, "
                    f"choice {h.pass_index} of its session {s} ({held}): play it with the "
                    "co-pass settings it was recorded with (`betrans evaluate --dataset` does; "
                    "session_episodes at most its session length)"
                )
            targets[i] = eps[h.episode][h.pass_index]
        if (targets < 0).any() or (targets >= h.n_targets).any():
            raise ValueError(
                f"{self.name}: a recorded target is outside 0..{h.n_targets - 1} "
                "(recorded with another n_targets?)"
            )
        latent = np.zeros((n, h.n_targets))
        latent[np.arange(n), targets] = 1.0
        return targets, latent

    def describe(self) -> dict[str, np.ndarray]:
        ids = np.array([self.sessions[s]["human_id"] for s in self.assigned], dtype=np.int64)
        w = np.array([self.sessions[s]["weights"] for s in self.assigned], dtype=float)
        return {"weights": w.reshape(len(self.assigned), 3), "human_id": ids}

    def state_dict(self) -> dict[str, Any]:
        return {"cursor": self.cursor, "assigned": self.assigned}

    def load_state_dict(self, state: dict[str, Any], rng: Any) -> None:
        self.cursor = int(state["cursor"])
        self.assigned = np.array(state["assigned"], dtype=np.int64)
