"""Per-group measurements shared by the figures and the report, computed once and cached.

- final score: hit rate at the last evaluation, one value per seed; IQM over seeds with a
  bootstrap interval (seeds resampled), and mean +- standard error;
- Oracle's final: mean over seeds of the Oracle's last-evaluation hit rate in the same
  experiment and variant (else in another experiment with the same variant, else 1.0, the
  maximum hit rate);
- reaches the optimum: "yes" when the final IQM's interval lies wholly at or above
  (1 - TOL) x Oracle's final, "no" when it lies wholly below, "unclear" when it straddles;
- time to converge: ``stats.time_to_converge`` of the seed-mean curve (moving average over
  ``WINDOW`` evaluations, band TOL below Oracle's final), with a bootstrap interval over seeds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from betrans import methods as registry
from betrans.analysis import stats
from betrans.analysis.runs import Group, RunSet, Variant

#: relative band below the Oracle's final that counts as "the optimum"
#: below this Oracle final hit rate the run was too short to tell what the optimum is
MIN_ORACLE = 0.5
TOL = 0.05
#: evaluations in the trailing moving average used for convergence
WINDOW = 3


@dataclass(frozen=True)
class Interval:
    point: float
    lo: float
    hi: float

    def fmt(self, digits: int = 3, steps: bool = False) -> str:
        def one(v: float) -> str:
            if np.isinf(v):
                return "not reached"
            if np.isnan(v):
                return "n/a"
            return f"{v:,.0f}" if steps else f"{v:.{digits}f}"

        return f"{one(self.point)} [{one(self.lo)}, {one(self.hi)}]"


def describe_variant(variant: Variant) -> str:
    """Short text of a variant: preset, N, K, difficulty K/N, and any env overrides."""
    p = dict(variant)
    n, k = p.pop("travel_steps"), p.pop("n_targets")
    preset = p.pop("preset", None)
    extra = "".join(f", {key}={v}" for key, v in p.items())
    head = f"{preset}, " if preset else ""
    return f"{head}N={n}, K={k} (K/N={k / n:.2g}){extra}"


def difficulty(variant: Variant) -> float:
    p = dict(variant)
    return p["n_targets"] / p["travel_steps"]


class Measures:
    """Cached statistics of the groups of a ``RunSet``."""

    def __init__(self, runs: RunSet, reps: int = stats.REPS, seed: int = 0):
        self.runs = runs
        self.reps = reps
        self.seed = seed
        self._cache: dict[tuple, object] = {}

    def _cached(self, key: tuple, fn):
        if key not in self._cache:
            self._cache[key] = fn()
        return self._cache[key]

    def target(self, experiment: str, variant: Variant) -> tuple[float, str]:
        """Oracle's final hit rate for this experiment and variant, and where it came from."""
        oracle = registry.playing("oracle")
        g = self.runs.group(experiment, oracle, variant)
        if g is not None:
            return float(g.finals.mean()), f"Oracle ({experiment})"
        for other in self.runs.groups:
            if other.method == oracle and other.variant == variant:
                return float(other.finals.mean()), f"Oracle ({other.experiment})"
        return 1.0, "maximum (no Oracle runs)"

    def group_target(self, g: Group) -> float:
        return self.target(g.experiment, g.variant)[0]

    def final(self, g: Group) -> Interval:
        """IQM of the seeds' final hit rates with its bootstrap interval."""
        dist = self.final_distribution(g)
        return Interval(stats.iqm(g.finals), *stats.percentile_interval(dist))

    def final_mean_se(self, g: Group) -> tuple[float, float]:
        m, se = stats.mean_se(g.finals)
        return float(m), float(se)

    def reaches(self, g: Group) -> str:
        """ "yes" / "no" / "unclear": is the final IQM within TOL of the Oracle's final?"""
        target = self.group_target(g)
        if target < MIN_ORACLE:  # the Oracle itself did not learn: the optimum is unknown
            return "unclear"
        threshold = (1 - TOL) * target
        f = self.final(g)
        if f.lo >= threshold:
            return "yes"
        if f.hi < threshold:
            return "no"
        return "unclear"

    def time(self, g: Group) -> Interval:
        """Time to converge (env steps) with its bootstrap interval; inf = not reached."""
        point = stats.time_to_converge(
            g.steps, g.curves.mean(axis=0), self.group_target(g), TOL, WINDOW
        )
        return Interval(point, *stats.percentile_interval(self.time_distribution(g)))

    def _group_seed(self, g: Group) -> int:
        """A bootstrap seed of its own per group, so groups are resampled independently."""
        return self.seed + 1 + self.runs.groups.index(g)

    def time_distribution(self, g: Group) -> np.ndarray:
        """Bootstrap distribution of the time to converge (inf where a resample never does)."""
        stat = stats.mean_curve_time(g.steps, self.group_target(g), TOL, WINDOW)
        return self._cached(
            ("time_dist", id(g)),
            lambda: stats.bootstrap_distribution(
                stat, [g.curves], reps=self.reps, seed=self._group_seed(g)
            ),
        )

    def final_distribution(self, g: Group) -> np.ndarray:
        """Bootstrap distribution of the final IQM over seeds."""
        return self._cached(
            ("final_dist", id(g)),
            lambda: stats.bootstrap_distribution(
                stats.iqm_tasks, [g.finals], reps=self.reps, seed=self._group_seed(g)
            ),
        )
