"""Partners other than the paper's human, each depending on history in its own way.

They follow the partner protocol (``reset(rng)``, ``choose(history) -> int``; see
``betrans.humans.partner``) and are collaborative like the simulated human: every target lies
in the rows the robot can still reach. They exist to check that what the methods learn is not
specific to the paper's human: each makes the next target an exact
function of the session's history, through another part of it.

* ``LaggedFollower`` -- passes to where the robot was at an arrival ``lag`` passes ago
  (plus the human's own offset): a dependency a few passes long, across episode boundaries.
* ``Alternator`` -- two rows of its own, used in turn, one per episode (or per pass with
  ``per="pass"``): the next target depends on the count of episodes (passes) so far in the
  session, not on what the robot did.
* ``MissSeeker`` -- passes again to the row of the robot's latest miss (it insists where the
  robot failed), else to its own preferred row: a dependency on hits and misses.

All draw their parameters once per human from the ``rng`` of ``reset`` (the environment's
human stream: reproducible, and held-out humans differ from training humans).
"""

from __future__ import annotations

import numpy as np

from betrans.checks import check_int
from betrans.humans.partner import PassHistory


def _within_reach(row: int, history: PassHistory) -> int:
    return int(min(max(row, int(history.reach_lo[0])), int(history.reach_hi[0])))


class _Checkpointed:
    """``state_dict`` / ``load_state_dict`` over the plain attributes named in ``_STATE``
    (what a training checkpoint asks of a partner)."""

    _STATE: tuple[str, ...] = ()

    def state_dict(self) -> dict:
        return {k: getattr(self, k) for k in self._STATE}

    def load_state_dict(self, state: dict, rng: np.random.Generator | None = None) -> None:
        for k in self._STATE:
            v = state[k]
            setattr(self, k, tuple(v) if isinstance(v, list) else v)
        self._rng = rng


class LaggedFollower(_Checkpointed):
    """The robot's row at the arrival ``lag`` passes ago, shifted by the human's offset
    (drawn once per human from -2..2); the centre row before there is one."""

    _STATE = ("lag", "offset")

    def __init__(self, lag: int = 2):
        """
        Args:
            lag: how many arrivals back the robot's row is taken from, 1..100
        """
        self.lag = check_int("lag", lag, 1, 100)
        self.offset = 0

    def reset(self, rng: np.random.Generator) -> None:
        self.offset = int(rng.integers(-2, 3))

    def choose(self, history: PassHistory) -> int:
        if history.n_past >= self.lag:
            row = int(history.past_row[0, -self.lag]) + self.offset
        else:
            row = (history.n_targets - 1) // 2
        return _within_reach(row, history)


class Alternator(_Checkpointed):
    """Two rows of its own (drawn once per human, at least 2 apart), in turn: row A in even
    episodes (passes) of the session, row B in odd ones."""

    _STATE = ("per", "rows")

    def __init__(self, per: str = "episode"):
        """
        Args:
            per: "episode" (the row changes at each episode of the session) or "pass" (at
                each pass)
        """
        if per not in ("episode", "pass"):
            raise ValueError(f"per must be 'episode' or 'pass', got {per!r}")
        self.per = per
        self.rows: tuple[int, int] | None = None

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self.rows = None

    def _draw(self, k: int) -> tuple[int, int]:
        a = int(self._rng.integers(0, k))
        b = int(self._rng.choice([r for r in range(k) if abs(r - a) >= 2] or [a]))
        return a, b

    def choose(self, history: PassHistory) -> int:
        if self.rows is None:  # drawn at the first choice, when K is known
            self.rows = self._draw(history.n_targets)
        count = history.episode if self.per == "episode" else history.n_arrivals
        return _within_reach(self.rows[count % 2], history)


class MissSeeker(_Checkpointed):
    """The row of the robot's latest miss among the arrivals it is shown (the last
    ``history_memory`` episodes of the session), else its own preferred row (drawn once per
    human)."""

    _STATE = ("preference",)

    def __init__(self) -> None:
        self.preference = -1

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self.preference = -1

    def choose(self, history: PassHistory) -> int:
        if self.preference < 0:
            self.preference = int(self._rng.integers(0, history.n_targets))
        missed = np.flatnonzero(~history.past_hit[0])
        row = int(history.past_target[0, missed[-1]]) if missed.size else self.preference
        return _within_reach(row, history)


PARTNERS = {"lagged-follower": LaggedFollower, "alternator": Alternator, "miss-seeker": MissSeeker}
