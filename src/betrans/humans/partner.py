"""The partner protocol: what co-pass asks of a human, and what it shows the human.

Co-pass asks its partner for a target (the row on the robot's side it will pass the ball to)
at each *choice moment*: at the first step of an episode, and, when the target may change
within an episode, at every robot hit or miss. The partner sees a ``PassHistory``: the
robot's row now, the rows the robot can still reach in time, and the record of every
arrival (target, robot row, hit) of its session so far.

Two forms plug in:

* ``Partner`` -- one human, one environment. A user-written class with ``reset(rng)`` and
  ``choose(history) -> int`` is all it takes; the env runs one copy per environment.
* ``VectorPartner`` -- one object serving a whole batch of environments with array
  operations (the built-in ``BiasedHuman`` is one). Use it when speed matters.

A training checkpoint saves the environment's state, so a ``VectorPartner`` that is
checkpointed needs ``state_dict()`` (arrays and plain values only) and
``load_state_dict(state, rng)`` (``rng``: the environment's human stream, the one its last
``reset`` was given). ``BiasedHuman`` has them; saving an environment whose partner lacks them
raises a ``TypeError`` naming it. A one-environment ``Partner`` may have them too; without
them ``PerEnvPartners`` saves its attributes, which must then be plain values, numpy arrays or
random generators (the ``rng`` of ``reset`` is restored as the environment's stream).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from betrans.plain import generator_from_state


@dataclass
class PassHistory:
    """What a batch of partners is shown at a choice moment (arrays over the environments).

    ``past_*`` hold the session's arrivals, oldest first, ``n_past`` columns of them (the
    record keeps the latest ``memory`` arrivals; ``n_arrivals`` counts them all).
    ``past_episode`` is the episode index, within the session, of each arrival.
    """

    n_targets: int
    travel_steps: int
    episode: int  # index of the current episode within the session
    pass_index: int  # index (0-based) of the pass whose target is being chosen
    robot_row: np.ndarray  # (B,) robot's row at this moment
    reach_lo: np.ndarray  # (B,) lowest row the robot can reach in time
    reach_hi: np.ndarray  # (B,) highest row the robot can reach in time
    past_target: np.ndarray  # (B, n_past)
    past_row: np.ndarray  # (B, n_past) robot row at each arrival
    past_hit: np.ndarray  # (B, n_past) bool
    past_episode: np.ndarray  # (n_past,)
    #: arrivals so far in the session, those the record no longer holds included (None:
    #: ``n_past``, a history built by hand)
    arrivals: int | None = None

    @property
    def n_past(self) -> int:
        return self.past_episode.shape[0]

    @property
    def n_arrivals(self) -> int:
        """Arrivals so far in the session (``n_past`` counts only those the record holds)."""
        return self.n_past if self.arrivals is None else self.arrivals

    def for_env(self, i: int) -> PassHistory:
        """The history of environment ``i`` alone (batch of one)."""
        s = slice(i, i + 1)
        return PassHistory(
            self.n_targets,
            self.travel_steps,
            self.episode,
            self.pass_index,
            self.robot_row[s],
            self.reach_lo[s],
            self.reach_hi[s],
            self.past_target[s],
            self.past_row[s],
            self.past_hit[s],
            self.past_episode,
            self.arrivals,
        )


@runtime_checkable
class Partner(Protocol):
    """One human for one environment."""

    def reset(self, rng: np.random.Generator) -> None:
        """Become a new human (a new session starts)."""

    def choose(self, history: PassHistory) -> int:
        """The target row (0..n_targets-1) of the next pass, given a batch-of-one history."""


@runtime_checkable
class VectorPartner(Protocol):
    """Humans for a whole batch of environments."""

    def reset(self, rng: np.random.Generator, n: int) -> None:
        """Draw ``n`` new humans (a new session starts in every environment)."""

    def choose_batch(self, history: PassHistory) -> tuple[np.ndarray, np.ndarray]:
        """Targets (B,) int and latent mixtures (B, n_targets) for every environment."""

    def describe(self) -> dict[str, np.ndarray]:
        """Ground truth for ``info``: at least ``weights`` (B, 3) and ``human_id`` (B,)."""


class PerEnvPartners:
    """Runs one user ``Partner`` per environment behind the ``VectorPartner`` interface."""

    def __init__(self, make: Callable[[], Partner] | Partner):
        if isinstance(make, Partner) and not isinstance(make, type):
            prototype = make
            self._make = lambda: copy.deepcopy(prototype)
        elif callable(make):
            self._make = make
        else:
            raise ValueError(
                "partner must be a Partner (reset(rng), choose(history) -> int), a "
                f"VectorPartner, or a zero-argument factory of Partners; got {make!r}"
            )
        self.partners: list[Any] = []
        self._ids = np.zeros(0, dtype=np.int64)
        self._rng: np.random.Generator | None = None

    def reset(self, rng: np.random.Generator, n: int) -> None:
        self._rng = rng
        self.partners = [self._make() for _ in range(n)]
        for p in self.partners:
            if not isinstance(p, Partner):
                raise ValueError(
                    f"the partner factory made a {type(p).__name__}, not a Partner "
                    "(reset(rng), choose(history) -> int)"
                )
            p.reset(rng)
        self._ids = rng.integers(0, 2**62, size=n)  # from the human stream: seeded, reproducible

    def choose_batch(self, history: PassHistory) -> tuple[np.ndarray, np.ndarray]:
        """Each partner's choice, as it returned it (not converted: the co-pass core checks
        every target, ``betrans.envs.core.checked_targets``), and their one-hot latents."""
        n, n_targets = len(self.partners), history.n_targets
        choices = [p.choose(history.for_env(i)) for i, p in enumerate(self.partners)]
        if all(type(c) is int or isinstance(c, np.integer) for c in choices):
            targets = np.asarray(choices)
        else:  # as they are, each in its own cell
            targets = np.empty(n, dtype=object)
            for i, c in enumerate(choices):
                targets[i] = c
        latent = np.zeros((n, n_targets))
        if targets.dtype.kind in "iu" and targets.shape == (n,):
            ok = np.flatnonzero((targets >= 0) & (targets < n_targets))
            latent[ok, targets[ok]] = 1.0
        return targets, latent

    def describe(self) -> dict[str, np.ndarray]:
        weights = np.array(
            [getattr(p, "weights", (np.nan, np.nan, np.nan)) for p in self.partners], dtype=float
        ).reshape(len(self.partners), 3)
        return {"weights": weights, "human_id": self._ids}

    # -- checkpoints: each partner's own state_dict(), or its attributes
    def state_dict(self) -> dict[str, Any]:
        return {"ids": self._ids, "partners": [self._save(p) for p in self.partners]}

    def _save(self, p: Any) -> dict[str, Any]:
        own = getattr(p, "state_dict", None)
        if callable(own):
            return {"own": own()}
        name = type(p).__name__
        return {"attrs": {k: self._plain(v, f"{name}.{k}") for k, v in vars(p).items()}}

    def _plain(self, v: Any, where: str) -> Any:
        if v is self._rng and v is not None:
            return {_RNG: "env"}
        if isinstance(v, np.random.Generator):
            return {_RNG: v.bit_generator.state}
        if isinstance(v, np.ndarray) and not v.dtype.hasobject:
            return v
        if isinstance(v, str | int | float | bool | np.generic | type(None)):
            return v
        if isinstance(v, list | tuple):
            items = [self._plain(x, f"{where}[{i}]") for i, x in enumerate(v)]
            return items if isinstance(v, list) else tuple(items)
        if isinstance(v, dict) and all(isinstance(k, str) for k in v) and _RNG not in v:
            return {k: self._plain(x, f"{where}[{k!r}]") for k, x in v.items()}
        raise TypeError(
            f"partner attribute {where} (a {type(v).__name__}) cannot be checkpointed: keep "
            "plain values, numpy arrays or generators, or give the partner state_dict() and "
            "load_state_dict(state, rng)"
        )

    def _restore(self, v: Any, rng: np.random.Generator | None) -> Any:
        if isinstance(v, dict) and _RNG in v:
            if v[_RNG] == "env":
                return rng
            return generator_from_state(v[_RNG])
        if isinstance(v, dict):
            return {k: self._restore(x, rng) for k, x in v.items()}
        if isinstance(v, list | tuple):
            items = [self._restore(x, rng) for x in v]
            return items if isinstance(v, list) else tuple(items)
        return v

    def load_state_dict(self, state: dict[str, Any], rng: np.random.Generator | None) -> None:
        self._rng = rng
        self._ids = np.array(state["ids"])
        self.partners = []
        for saved in state["partners"]:
            p = self._make()
            if "own" in saved:
                p.load_state_dict(saved["own"], rng)
            else:
                for k, v in saved["attrs"].items():
                    setattr(p, k, self._restore(v, rng))
            self.partners.append(p)


_RNG = "__partner_rng__"


def partner_name(partner: Any) -> str:
    """The class name of a partner (of the user's partners behind ``PerEnvPartners``)."""
    if isinstance(partner, PerEnvPartners):
        inner = partner.partners[0] if partner.partners else partner._make
        label = getattr(inner, "__name__", type(inner).__name__)
        return f"PerEnvPartners({label})"
    return type(partner).__name__


def as_vector_partner(partner: Any) -> VectorPartner:
    """Accept a ``VectorPartner``, a ``Partner`` instance or a factory of Partners."""
    if isinstance(partner, VectorPartner):
        return partner
    return PerEnvPartners(partner)
