"""The paper's simulated human: a time-invariant, a low- and a high-frequency component.

Each human has weights (w_c, w_lf, w_hf) drawn from a ``HumanPopulation`` and three
components, each a distribution over the K targets (one-hot here, so that the human is
deterministic given its history and a perfect robot can reach the maximum return):

* z_c  -- time-invariant: the human's preferred row, drawn once per human.
* z_lf -- low frequency: the row where the robot intercepted most often over the previous
  ``lf_episodes`` episodes of the session (1 in the paper's experiments 1-3, 10 in the
  long-history experiment 4); zero before any intercept.  A human whose mixture is then
  empty (``weights=(0, 1, 0)`` in its first episode) passes straight to the robot's row.
* z_hf -- high frequency: the robot's row at the choice moment (its latest hit or miss, or
  the episode's first step) shifted by the human's own offset ``delta`` (drawn once per
  human from +-1..+-2N).

The mixture p(z) = w_c z_c + w_lf z_lf + w_hf z_hf (paper eq. "mixture") is reported,
normalised, as ``info["latent"]``. The target is its argmax, clipped into the rows the robot
can still reach (the human is collaborative); ``stochastic=True`` samples it from p restricted
to those rows instead.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from betrans.checks import check_bool, check_int
from betrans.humans.partner import PassHistory
from betrans.humans.population import HumanPopulation


class BiasedHuman:
    """A batch of the paper's simulated humans (a ``VectorPartner``)."""

    def __init__(
        self,
        n_targets: int,
        travel_steps: int,
        population: HumanPopulation | None = None,
        lf_episodes: int = 1,
        stochastic: bool = False,
    ):
        if population is not None and not isinstance(population, HumanPopulation):
            raise ValueError(f"population must be a HumanPopulation or None, got {population!r}")
        self.n_targets = check_int("n_targets", n_targets, 1)
        self.travel_steps = check_int("travel_steps", travel_steps, 1)
        self.population = population or HumanPopulation()
        self.lf_episodes = check_int("lf_episodes", lf_episodes, 1)
        self.stochastic = check_bool("stochastic", stochastic)
        self.weights = np.zeros((0, 3))
        self.preference = np.zeros(0, dtype=np.int64)
        self.delta = np.zeros(0, dtype=np.int64)
        self.human_id = np.zeros(0, dtype=np.int64)
        self._rng: np.random.Generator | None = None

    def reset(self, rng: np.random.Generator, n: int) -> None:
        self._rng = rng
        self.weights = self.population.sample(rng, n)
        self.preference = rng.integers(0, self.n_targets, size=n)
        reach = 2 * self.travel_steps
        magnitude = rng.integers(1, reach + 1, size=n)
        self.delta = np.where(rng.random(n) < 0.5, -magnitude, magnitude)
        # ids come from the human stream: the same seed gives the same ids, and train and
        # eval humans (separate streams) do not share them
        self.human_id = rng.integers(0, 2**62, size=n)

    def components(self, h: PassHistory) -> np.ndarray:
        """The three components (B, 3, K): z_c, z_lf, z_hf."""
        n, k = self.weights.shape[0], self.n_targets
        rows = np.arange(n)
        z = np.zeros((n, 3, k))
        z[rows, 0, self.preference] = 1.0
        recent = h.past_episode >= h.episode - self.lf_episodes  # (M,) previous episodes only
        recent &= h.past_episode < h.episode
        if recent.any():
            hit = h.past_hit[:, recent]
            flat = (h.past_row[:, recent] + k * rows[:, None]).ravel()
            counts = np.bincount(flat, weights=hit.ravel(), minlength=n * k).reshape(n, k)
            has = counts.max(axis=1) > 0
            z[rows[has], 1, counts[has].argmax(axis=1)] = 1.0
        # (np.minimum/np.maximum rather than np.clip: far cheaper on small arrays)
        z[rows, 2, np.minimum(np.maximum(h.robot_row + self.delta, 0), k - 1)] = 1.0
        return z

    def choose_batch(self, h: PassHistory) -> tuple[np.ndarray, np.ndarray]:
        p = np.einsum("bc,bck->bk", self.weights, self.components(h))  # (B, K)
        mass = p.sum(axis=1, keepdims=True)
        empty = mass[:, 0] <= 0.0
        if empty.any():  # nothing to go on (a pure z_lf human before any intercept):
            idle = np.flatnonzero(empty)  # pass straight to the robot
            p[idle, h.robot_row[idle]] = 1.0
            mass[idle] = 1.0
        latent = p / mass
        target = np.minimum(np.maximum(latent.argmax(axis=1), h.reach_lo), h.reach_hi)
        if self.stochastic:
            cols = np.arange(self.n_targets)
            inside = (cols >= h.reach_lo[:, None]) & (cols <= h.reach_hi[:, None])
            q = np.where(inside, latent, 0.0)
            mass = q.sum(axis=1)
            ok = mass > 0
            cdf = np.cumsum(q[ok] / mass[ok, None], axis=1)
            u = self._rng.random(int(ok.sum()))
            pick = (cdf <= u[:, None]).sum(axis=1)  # inverse CDF: first row with cdf > u
            target[ok] = np.minimum(np.maximum(pick, h.reach_lo[ok]), h.reach_hi[ok])
        return target.astype(np.int64), latent

    def describe(self) -> dict[str, np.ndarray]:
        return {"weights": self.weights, "human_id": self.human_id}

    # the humans drawn at the last reset (checkpoints; their population follows the config)
    _STATE = ("weights", "preference", "delta", "human_id")

    def state_dict(self) -> dict[str, Any]:
        """The current humans as arrays (``betrans.plain``); the random stream they draw from
        is their environment's, restored by it."""
        return {**{k: getattr(self, k) for k in self._STATE}, "has_rng": self._rng is not None}

    def load_state_dict(self, state: dict[str, Any], rng: np.random.Generator | None) -> None:
        """Restore ``state_dict()``; ``rng``: the stream of the last ``reset`` (the core's)."""
        for k in self._STATE:
            setattr(self, k, np.array(state[k]))
        self._rng = rng if state["has_rng"] else None
