"""The paper's simulated human: a time-invariant, a low- and a high-frequency component.

Each human has weights (w_c, w_lf, w_hf) drawn from a ``HumanPopulation`` and three
components, each a distribution over the K targets (one-hot here, so that the human is
deterministic given its history and a perfect robot can reach the maximum return):

* z_c  -- time-invariant: the human's preferred row, drawn once per human.
* z_lf -- low frequency: the row where the robot intercepted most often over the previous
  ``lf_episodes`` episodes of the session (1 in the paper's experiments 1-3, 10 in the
  long-history experiment 4), shifted by the human's own low-frequency offset ``lf_delta``;
  zero before any intercept. A human whose mixture is then empty (``weights=(0, 1, 0)`` in
  its first episode) passes straight to the robot's row.
* z_hf -- high frequency: the row of the robot's latest hit or miss (at an episode's start:
  its last one in the previous episode; before the session's first arrival, the robot's row
  at the choice moment: the centre, or one off it after its first move) shifted by the
  human's own offset ``delta``.

Both offsets are drawn once per human from +-1..+-2N. A shifted row that leaves the rows the
robot can still reach is reflected back inside at that edge (not clipped: clipping would pin
a drifting human to the edge). The offsets keep the human changing against a robot that
intercepts: without them z_lf repeats the intercepted row and the session becomes stationary
after its first episode (docs/copass.md, "Why the human drifts").

``drift=False`` is the first-wave human, one option away: z_lf unshifted, z_hf from the
robot's row at the choice moment (its reset row at an episode's start), clipped to the field.

The mixture p(z) = w_c z_c + w_lf z_lf + w_hf z_hf (paper eq. "mixture") is reported,
normalised, as ``info["latent"]``. The target is its argmax, clipped into the rows the robot
can still reach (the human is collaborative); ``stochastic=True`` samples it from p restricted
to those rows instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from betrans.checks import check_bool, check_int
from betrans.humans.partner import PassHistory
from betrans.humans.population import HumanPopulation


def reflect(row: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``row`` folded into [lo, hi] by reflection at the edges (a mirror, as often as needed:
    lo - 1 -> lo + 1, hi + 2 -> hi - 2); an empty span (lo == hi) gives lo."""
    span = hi - lo
    period = np.maximum(2 * span, 1)
    y = np.mod(row - lo, period)
    y = np.where(y > span, period - y, y)
    return np.where(span > 0, lo + y, lo)


@dataclass(frozen=True)
class BiasedOptions:
    """The options of the ``biased`` partner (``--partner-opt KEY=VALUE``): the simulated
    human's own settings, apart from the game's (``CoPassConfig``)."""

    population: HumanPopulation = field(default_factory=HumanPopulation)
    """the population the humans' weights (w_c, w_lf, w_hf) are drawn from: lam_c, lam_lf, lam_hf in
    (0, 1) or fixed weights, e.g. {"weights": [1, 0, 0]}"""
    lf_episodes: int | None = None
    """episodes z_lf looks back over, 1..1000 (None: the preset's, 10 in long-history, else 1)"""
    stochastic: bool = False
    """sample the target from the mixture instead of taking its argmax"""
    drift: bool = True
    """shift z_lf and z_hf by per-human offsets so that the human keeps changing; false: the
    first-wave human, which stops changing against a robot that intercepts"""

    def __post_init__(self) -> None:
        pop = self.population
        if isinstance(pop, dict):
            object.__setattr__(self, "population", HumanPopulation.from_dict(pop))
        if not isinstance(self.population, HumanPopulation):
            raise ValueError(f"population must be a HumanPopulation, got {pop!r}")
        if self.lf_episodes is not None:
            object.__setattr__(
                self, "lf_episodes", check_int("lf_episodes", self.lf_episodes, 1, 1000)
            )
        for name in ("stochastic", "drift"):
            object.__setattr__(self, name, check_bool(name, getattr(self, name)))


class BiasedHuman:
    """A batch of the paper's simulated humans (a ``VectorPartner``)."""

    def __init__(
        self,
        n_targets: int,
        travel_steps: int,
        population: HumanPopulation | None = None,
        lf_episodes: int = 1,
        stochastic: bool = False,
        drift: bool = True,
    ):
        if population is not None and not isinstance(population, HumanPopulation):
            raise ValueError(f"population must be a HumanPopulation or None, got {population!r}")
        self.n_targets = check_int("n_targets", n_targets, 1)
        self.travel_steps = check_int("travel_steps", travel_steps, 1)
        self.population = population or HumanPopulation()
        self.lf_episodes = check_int("lf_episodes", lf_episodes, 1)
        self.stochastic = check_bool("stochastic", stochastic)
        self.drift = check_bool("drift", drift)
        self.weights = np.zeros((0, 3))
        self.preference = np.zeros(0, dtype=np.int64)
        self.delta = np.zeros(0, dtype=np.int64)
        self.lf_delta = np.zeros(0, dtype=np.int64)
        self.human_id = np.zeros(0, dtype=np.int64)
        self._rng: np.random.Generator | None = None

    def reset(self, rng: np.random.Generator, n: int) -> None:
        self._rng = rng
        self.weights = self.population.sample(rng, n)
        self.preference = rng.integers(0, self.n_targets, size=n)
        self.delta = self._offsets(rng, n)
        # ids come from the human stream: the same seed gives the same ids, and train and
        # eval humans (separate streams) do not share them
        self.human_id = rng.integers(0, 2**62, size=n)
        # drawn last, so that drift=False draws the first-wave humans exactly
        self.lf_delta = self._offsets(rng, n) if self.drift else np.zeros(n, dtype=np.int64)

    def _offsets(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Per-human offsets, uniform on +-1..+-2N (never 0)."""
        magnitude = rng.integers(1, 2 * self.travel_steps + 1, size=n)
        return np.where(rng.random(n) < 0.5, -magnitude, magnitude)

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
            mode = counts[has].argmax(axis=1)
            if self.drift:
                mode = reflect(mode + self.lf_delta[has], h.reach_lo[has], h.reach_hi[has])
            z[rows[has], 1, mode] = 1.0
        if self.drift:
            # the row of the robot's latest hit or miss (before the first: its row now)
            base = h.past_row[:, -1] if h.n_past else h.robot_row
            z[rows, 2, reflect(base + self.delta, h.reach_lo, h.reach_hi)] = 1.0
        else:  # (np.minimum/np.maximum rather than np.clip: far cheaper on small arrays)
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
    _STATE = ("weights", "preference", "delta", "lf_delta", "human_id")

    def state_dict(self) -> dict[str, Any]:
        """The current humans as arrays (``betrans.plain``); the random stream they draw from
        is their environment's, restored by it."""
        return {**{k: getattr(self, k) for k in self._STATE}, "has_rng": self._rng is not None}

    def load_state_dict(self, state: dict[str, Any], rng: np.random.Generator | None) -> None:
        """Restore ``state_dict()``; ``rng``: the stream of the last ``reset`` (the core's)."""
        for k in self._STATE:
            if k == "lf_delta" and k not in state:  # saved before the human drifted
                state = {**state, k: np.zeros_like(np.asarray(state["delta"]))}
            setattr(self, k, np.array(state[k]))
        self._rng = rng if state["has_rng"] else None
