"""Per-group measurements shared by the figures and the report, computed once and cached.

- final score: hit rate at the last evaluation, one value per seed; IQM over seeds with a
  bootstrap interval (seeds resampled), and mean +- standard error;
- the optimum: the game's maximum, every pass intercepted (hit rate ``OPTIMUM`` = 1), not
  the Oracle's own mean; the optimum band is (1 - TOL) x OPTIMUM and up;
- Oracle's final: mean over seeds of the Oracle's last-evaluation hit rate in the same
  experiment and variant (else in another experiment with the same variant), shown beside
  the optimum. Where it is itself below the optimum band the runs were too short to tell
  whether anything reaches the optimum ("unclear");
- reaches the optimum: "yes" when the final IQM's interval lies wholly in the optimum band,
  "no" when it lies wholly below, "unclear" when it straddles;
- time to converge: ``stats.time_to_converge`` of the seed-mean curve (moving average over
  ``WINDOW`` evaluations, into the optimum band), with a bootstrap interval over seeds;
- late gain: how much the seed-mean curve rose over the last ``LATE`` of the budget
  (``stats.late_gain``), with a bootstrap interval over seeds. A group is *still rising*
  when that interval lies wholly above ``RISING``: where such a group has not reached the
  optimum, its budget was too short to say it never does, so "reaches" is "unclear" rather
  than "no" (and a claim that needs its time to converge is inconclusive, not contradicted).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from betrans import methods as registry
from betrans.analysis import stats
from betrans.analysis.runs import Group, RunSet, Variant

#: the game's maximum hit rate: every pass intercepted
OPTIMUM = 1.0
#: relative band below the optimum that counts as reaching it
TOL = 0.05
#: evaluations in the trailing moving average used for convergence
WINDOW = 3
#: share of the budget over which the late gain is measured (and the share before it)
LATE = 0.2
#: a group whose late gain's whole interval is above this is still rising (as much as the
#: optimum band is wide: more than noise, and enough to change where it ends)
RISING = TOL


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
        """Oracle's final hit rate for this experiment and variant, and where it came from
        (the optimum, 1.0, where there are no Oracle runs)."""
        oracle = registry.playing("oracle")
        g = self.runs.group(experiment, oracle, variant)
        if g is not None:
            return float(g.finals.mean()), f"Oracle ({experiment})"
        for other in self.runs.groups:
            if other.method == oracle and other.variant == variant:
                return float(other.finals.mean()), f"Oracle ({other.experiment})"
        return OPTIMUM, "maximum (no Oracle runs)"

    def oracle_final(self, g: Group) -> float:
        """The Oracle's final hit rate beside ``g`` (``target``)."""
        return self.target(g.experiment, g.variant)[0]

    def optimum_shown_reachable(self, g: Group) -> bool:
        """False where the Oracle beside ``g`` is itself below the optimum band: its runs
        were too short to tell whether anything reaches the optimum."""
        return self.oracle_final(g) >= (1 - TOL) * OPTIMUM

    def final(self, g: Group) -> Interval:
        """IQM of the seeds' final hit rates with its bootstrap interval."""
        dist = self.final_distribution(g)
        return Interval(stats.iqm(g.finals), *stats.percentile_interval(dist))

    def final_mean_se(self, g: Group) -> tuple[float, float]:
        m, se = stats.mean_se(g.finals)
        return float(m), float(se)

    def reaches(self, g: Group) -> str:
        """ "yes" / "no" / "unclear": is the final IQM within TOL of the optimum?"""
        if not self.optimum_shown_reachable(g):  # the Oracle did not get there either
            return "unclear"
        threshold = (1 - TOL) * OPTIMUM
        f = self.final(g)
        if f.lo >= threshold:
            return "yes"
        if f.hi < threshold:
            return "unclear" if self.cut_short(g) else "no"
        return "unclear"

    def cut_short(self, g: Group) -> bool:
        """Wholly below the optimum band at its end but still rising: its budget ended too
        soon to say that it never gets there."""
        return self.final(g).hi < (1 - TOL) * OPTIMUM and self.still_rising(g)

    def late_gain(self, g: Group) -> Interval:
        """Rise of the seed-mean curve over the last ``LATE`` of the budget, with its
        bootstrap interval over seeds (NaN where the curve is too short to tell)."""
        stat = stats.late_gain(g.steps, LATE)
        dist = self._cached(
            ("late_dist", id(g)),
            lambda: stats.bootstrap_distribution(
                stat, [g.curves], reps=self.reps, seed=self._group_seed(g)
            ),
        )
        point = stat([g.curves])
        if not np.isfinite(point):
            return Interval(point, np.nan, np.nan)
        return Interval(point, *stats.percentile_interval(dist))

    def still_rising(self, g: Group) -> bool:
        """True when the late gain's whole interval is above ``RISING``: the group was still
        learning when its budget ended."""
        lo = self.late_gain(g).lo
        return bool(np.isfinite(lo) and lo > RISING)

    def time(self, g: Group) -> Interval:
        """Time to converge (env steps) with its bootstrap interval; inf = not reached."""
        point = stats.time_to_converge(g.steps, g.curves.mean(axis=0), OPTIMUM, TOL, WINDOW)
        return Interval(point, *stats.percentile_interval(self.time_distribution(g)))

    def _group_seed(self, g: Group) -> int:
        """A bootstrap seed of its own per group, so groups are resampled independently.

        It comes from what the group is (experiment, variant, method, label), not from where
        it stands among the others, so a group's intervals stay put when runs of other
        groups are added to the root."""
        key = repr((g.experiment, tuple(g.variant), g.method, g.variant_label))
        return self.seed + 1 + zlib.crc32(key.encode())

    def time_distribution(self, g: Group) -> np.ndarray:
        """Bootstrap distribution of the time to converge (inf where a resample never does)."""
        stat = stats.mean_curve_time(g.steps, OPTIMUM, TOL, WINDOW)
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
