"""Populations of simulated humans: weights (w_c, w_lf, w_hf) from Continuous Bernoulli laws.

The paper (section "Human agent model") draws each simulated human's three component weights
from population-level Continuous Bernoulli distributions (Loaiza-Ganem & Cunningham, 2019).
One ``HumanPopulation`` holds the three distributions' parameters ``lam`` and samples weights
for a batch of new humans with inverse-CDF sampling in numpy.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from betrans.checks import is_real

COMPONENTS = ("w_c", "w_lf", "w_hf")


def continuous_bernoulli_icdf(u: np.ndarray, lam: float) -> np.ndarray:
    """Inverse CDF of the Continuous Bernoulli with parameter ``lam`` in (0, 1).

    F(x) = (lam^x (1-lam)^(1-x) + lam - 1) / (2 lam - 1); near lam = 1/2 the law is uniform
    and the closed form is numerically unstable, so the uniform limit is used there.
    """
    if abs(lam - 0.5) < 1e-4:
        return u
    return np.log1p(u * (2.0 * lam - 1.0) / (1.0 - lam)) / np.log(lam / (1.0 - lam))


def continuous_bernoulli_mean(lam: float) -> float:
    """Mean of the Continuous Bernoulli (1/2 at lam = 1/2)."""
    if abs(lam - 0.5) < 1e-4:
        return 0.5
    return lam / (2.0 * lam - 1.0) + 1.0 / (2.0 * np.arctanh(1.0 - 2.0 * lam))


@dataclass(frozen=True)
class HumanPopulation:
    """The population a simulated human is drawn from.

    ``lam_c``, ``lam_lf``, ``lam_hf`` are the Continuous Bernoulli parameters of the
    time-invariant, low-frequency and high-frequency weights; 0.5 makes a weight uniform on
    [0, 1], values towards 1 favour large weights. ``weights`` fixes every human's weights
    instead (for tests and ablations: ``weights=(1, 0, 0)`` is a purely time-invariant human).
    """

    lam_c: float = 0.5
    lam_lf: float = 0.5
    lam_hf: float = 0.5
    weights: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        for name in ("lam_c", "lam_lf", "lam_hf"):
            value = getattr(self, name)
            if not is_real(value) or not 0.0 < value < 1.0:
                raise ValueError(
                    f"population {name} must be a number in the open interval (0, 1), got {value!r}"
                )
            object.__setattr__(self, name, float(value))
        if self.weights is not None:
            w = self.weights
            ok = isinstance(w, tuple | list) or (isinstance(w, np.ndarray) and w.ndim == 1)
            ok = ok and len(w) == 3
            ok = ok and all(is_real(x) and 0.0 <= x <= 1.0 for x in w) and sum(w) > 0.0
            if not ok:
                raise ValueError(
                    "population weights must be three numbers (w_c, w_lf, w_hf) in [0, 1] "
                    f"with a positive sum, got {self.weights!r}"
                )
            object.__setattr__(self, "weights", tuple(float(x) for x in w))

    @classmethod
    def from_dict(cls, d: dict) -> HumanPopulation:
        """A population from its fields as a dict (JSON, ``--env population={...}``)."""
        valid = [f.name for f in fields(cls)]
        unknown = sorted(set(d) - set(valid))
        if unknown:
            raise ValueError(f"unknown population field(s) {unknown}; valid: {valid}")
        return cls(**d)

    @property
    def lams(self) -> tuple[float, float, float]:
        return (self.lam_c, self.lam_lf, self.lam_hf)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Weights of ``n`` new humans, shape (n, 3), columns (w_c, w_lf, w_hf)."""
        if self.weights is not None:
            return np.tile(np.asarray(self.weights, dtype=np.float64), (n, 1))
        u = rng.random((n, 3))
        return np.stack(
            [continuous_bernoulli_icdf(u[:, i], lam) for i, lam in enumerate(self.lams)], axis=1
        )
