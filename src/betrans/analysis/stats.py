"""Statistics over seeds: pure functions on arrays (no files, no plotting).

Seeds are runs and experiments (or sweep variants) are tasks, as in rliable (Agarwal et al.,
2021, "Deep RL at the edge of the statistical precipice"). Intervals are percentile bootstrap
intervals; the stratified bootstrap resamples runs with replacement *within* each task, so
every task keeps its number of runs. This is rliable's ``StratifiedBootstrap`` computed with
numpy and scipy (see docs/analysis.md for why rliable itself is not a dependency).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

#: default number of bootstrap resamples and the default confidence level
REPS = 2000
CONFIDENCE = 0.95

Tasks = Sequence[np.ndarray]  # one 1-D array of per-run scores per task


def mean_se(x: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard error (sample std with ddof=1 over sqrt(n)) along ``axis``.

    With a single run the standard error is 0 (no ribbon) rather than undefined.
    """
    x = np.asarray(x, dtype=float)
    n = x.shape[axis]
    mean = x.mean(axis=axis)
    if n < 2:
        return mean, np.zeros_like(mean)
    return mean, x.std(axis=axis, ddof=1) / np.sqrt(n)


def iqm(x: np.ndarray) -> float:
    """Interquartile mean of all values: the mean of the middle 50% (trim 25% each side).

    Equal to ``scipy.stats.trim_mean(x, 0.25)`` (int(n / 4) values cut from each end),
    written in numpy because the bootstrap calls it thousands of times.
    """
    x = np.sort(np.asarray(x, dtype=float).ravel())
    cut = int(0.25 * len(x))
    return float(x[cut : len(x) - cut].mean())


def iqm_tasks(tasks: Tasks) -> float:
    """IQM over the runs of every task pooled together (rliable's aggregate IQM)."""
    return iqm(np.concatenate([np.asarray(t, dtype=float).ravel() for t in tasks]))


def stratified_resample(tasks: Tasks, rng: np.random.Generator) -> list[np.ndarray]:
    """One stratified bootstrap resample: runs drawn with replacement within each task."""
    out = []
    for t in tasks:
        t = np.asarray(t, dtype=float)
        out.append(t[rng.integers(0, len(t), size=len(t))])
    return out


def percentile_interval(samples: np.ndarray, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The percentile interval of bootstrap ``samples`` (+inf allowed: "not reached")."""
    s = np.asarray(samples, dtype=float)
    a = (1 - confidence) / 2
    # "lower"/"higher" pick order statistics, so +inf never meets inf - inf = nan
    return float(np.quantile(s, a, method="lower")), float(np.quantile(s, 1 - a, method="higher"))


def bootstrap_distribution(
    statistic: Callable[..., float],
    *groups: Tasks,
    reps: int = REPS,
    seed: int = 0,
) -> np.ndarray:
    """``statistic(*resampled_groups)`` over ``reps`` stratified resamples of every group.

    Each group is a list of tasks, each task an array of per-run values (or a 2-D array whose
    first axis is the runs, e.g. learning curves of shape (seeds, evaluations)); groups are
    resampled independently of one another. A statistic that returns a tuple of k numbers
    gives an array of shape (reps, k): several statistics over the same resamples.
    """
    rng = np.random.default_rng(seed)
    return np.array(
        [statistic(*(stratified_resample(g, rng) for g in groups)) for _ in range(reps)],
        dtype=float,
    )


def bootstrap_ci(
    statistic: Callable[..., float],
    *groups: Tasks,
    reps: int = REPS,
    confidence: float = CONFIDENCE,
    seed: int = 0,
) -> tuple[float, float, float]:
    """Point estimate and stratified percentile-bootstrap interval: ``(point, lo, hi)``."""
    point = float(statistic(*(list(map(np.asarray, g)) for g in groups)))
    dist = bootstrap_distribution(statistic, *groups, reps=reps, seed=seed)
    lo, hi = percentile_interval(dist, confidence)
    return point, lo, hi


def paired_cluster_ci(
    a: np.ndarray,
    b: np.ndarray,
    cluster: np.ndarray,
    reps: int = REPS,
    confidence: float = CONFIDENCE,
    seed: int = 0,
) -> tuple[float, float, float]:
    """``mean(a) - mean(b)`` of two paired per-item scores (e.g. 0/1 correctness of two
    probes on the same held-out steps) with its percentile-bootstrap interval over
    ``cluster`` (the items of a cluster are resampled together: steps of one session are not
    independent): ``(point, lo, hi)``. ``reps`` resamples of the clusters with replacement;
    each resample's difference is of the items it holds, so clusters weigh by their size."""
    a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    if a.shape != b.shape or a.shape != np.shape(np.ravel(cluster)) or not len(a):
        raise ValueError("paired_cluster_ci needs a, b and cluster of one non-zero length")
    ids, inv = np.unique(np.ravel(cluster), return_inverse=True)
    diff = np.bincount(inv, weights=a - b, minlength=len(ids))
    size = np.bincount(inv, minlength=len(ids)).astype(float)
    rng = np.random.default_rng(seed)
    draw = rng.integers(0, len(ids), size=(reps, len(ids)))
    dist = diff[draw].sum(axis=1) / size[draw].sum(axis=1)
    lo, hi = percentile_interval(dist, confidence)
    return float(diff.sum() / size.sum()), lo, hi


def iqm_ci(
    tasks: Tasks, reps: int = REPS, confidence: float = CONFIDENCE, seed: int = 0
) -> tuple[float, float, float]:
    """Aggregate IQM over tasks with its stratified bootstrap interval: ``(iqm, lo, hi)``."""
    return bootstrap_ci(iqm_tasks, tasks, reps=reps, confidence=confidence, seed=seed)


def probability_of_improvement(x_tasks: Tasks, y_tasks: Tasks) -> float:
    """P(X > Y) averaged over tasks, ties counting 1/2 (rliable's Mann-Whitney form).

    Within a task every run of X is compared with every run of Y.
    """
    if len(x_tasks) != len(y_tasks):
        raise ValueError("x and y need the same tasks")
    per_task = []
    for x, y in zip(x_tasks, y_tasks, strict=True):
        x = np.asarray(x, dtype=float).ravel()[:, None]
        y = np.asarray(y, dtype=float).ravel()[None, :]
        per_task.append(float(np.mean((x > y) + 0.5 * (x == y))))
    return float(np.mean(per_task))


def probability_of_improvement_ci(
    x_tasks: Tasks, y_tasks: Tasks, reps: int = REPS, confidence: float = CONFIDENCE, seed: int = 0
) -> tuple[float, float, float]:
    """P(X > Y) with a stratified bootstrap interval (X and Y resampled independently)."""
    return bootstrap_ci(
        probability_of_improvement, x_tasks, y_tasks, reps=reps, confidence=confidence, seed=seed
    )


def _rank_pearson(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Spearman's correlation along the last axis of paired arrays: the Pearson
    correlation of their ranks (ties at their mean rank); NaN where a side is constant."""
    from scipy.stats import rankdata

    rx, ry = rankdata(x, axis=-1), rankdata(y, axis=-1)
    rx, ry = rx - rx.mean(-1, keepdims=True), ry - ry.mean(-1, keepdims=True)
    den = np.sqrt((rx**2).sum(-1) * (ry**2).sum(-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, (rx * ry).sum(-1) / den, np.nan)


def rank_correlation(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation of paired values (ties at their mean rank, as
    ``scipy.stats.spearmanr``); NaN when either side is constant."""
    return float(_rank_pearson(np.ravel(x), np.ravel(y)))


def rank_correlation_ci(
    x: np.ndarray, y: np.ndarray, reps: int = REPS, confidence: float = CONFIDENCE, seed: int = 0
) -> tuple[float, float, float]:
    """Spearman's rank correlation of paired per-run values (e.g. each seed's hit-rate lead
    and its latent's probe gain) with its percentile-bootstrap interval, the pairs resampled
    with replacement: ``(rho, lo, hi)``. Resamples with a constant side have no correlation
    and are left out of the interval. ``ValueError`` for fewer than 3 pairs or unequal
    lengths."""
    x, y = np.asarray(x, dtype=float).ravel(), np.asarray(y, dtype=float).ravel()
    if len(x) != len(y) or len(x) < 3:
        raise ValueError(
            f"rank_correlation_ci needs >= 3 pairs of equal length, got {len(x)}, {len(y)}"
        )
    draw = np.random.default_rng(seed).integers(0, len(x), size=(reps, len(x)))
    dist = _rank_pearson(x[draw], y[draw])
    dist = dist[np.isfinite(dist)]
    if not len(dist):
        return rank_correlation(x, y), float("nan"), float("nan")
    lo, hi = percentile_interval(dist, confidence)
    return rank_correlation(x, y), lo, hi


def moving_average(y: np.ndarray, window: int = 3) -> np.ndarray:
    """Trailing moving average: point i is the mean of evaluations max(0, i-window+1)..i."""
    y = np.asarray(y, dtype=float)
    c = np.concatenate([[0.0], np.cumsum(y)])
    i = np.arange(1, len(y) + 1)
    start = np.maximum(0, i - window)
    return (c[i] - c[start]) / (i - start)


def time_to_converge(
    steps: np.ndarray, curve: np.ndarray, target: float, tol: float = 0.05, window: int = 3
) -> float:
    """First env step from which the smoothed curve stays >= (1 - tol) * target; inf if never.

    ``curve`` is one score per evaluation at ``steps``; smoothing is ``moving_average``.
    "Stays" means at every later evaluation too, so a curve that reaches the band and then
    drops out of it has converged only if (and where) it comes back for good.
    """
    steps = np.asarray(steps, dtype=float)
    smooth = moving_average(curve, window)
    threshold = target - tol * abs(target)
    ok = smooth >= threshold - 1e-9  # the running sums' rounding must not move the band
    if len(ok) == 0 or not ok[-1]:
        return float("inf")
    bad = np.flatnonzero(~ok)
    first = 0 if len(bad) == 0 else bad[-1] + 1
    return float(steps[first])


def mean_curve_time(
    steps: np.ndarray, target: float, tol: float = 0.05, window: int = 3
) -> Callable[[Tasks], float]:
    """Statistic: time to converge of the seed-mean curve of one task of (seeds, evals) curves."""

    def stat(tasks: Tasks) -> float:
        (curves,) = tasks
        return time_to_converge(steps, np.asarray(curves).mean(axis=0), target, tol, window)

    return stat


def late_gain(steps: np.ndarray, tail: float = 0.2) -> Callable[[Tasks], float]:
    """Statistic: how much the seed-mean curve of one task of (seeds, evals) curves rose over
    the last ``tail`` of the budget: its mean over the evaluations after ``(1 - tail)`` of
    the last step, minus its mean over those in the ``tail`` before that (e.g. at 50k steps,
    evaluations every 5k: the mean of 45k and 50k minus that of 35k and 40k). NaN when either
    span has no evaluation."""
    steps = np.asarray(steps, dtype=float)
    end = steps[-1] if len(steps) else 0.0
    last = steps > (1 - tail) * end
    before = (steps > (1 - 2 * tail) * end) & ~last

    def stat(tasks: Tasks) -> float:
        (curves,) = tasks
        c = np.asarray(curves, dtype=float).mean(axis=0)
        if not last.any() or not before.any():
            return float("nan")
        return float(c[last].mean() - c[before].mean())

    return stat


def convergence_ci(
    steps: np.ndarray,
    curves: np.ndarray,
    target: float,
    tol: float = 0.05,
    window: int = 3,
    reps: int = REPS,
    confidence: float = CONFIDENCE,
    seed: int = 0,
) -> tuple[float, float, float]:
    """Time to converge of the seed-mean curve with a bootstrap interval over seeds.

    ``curves`` has shape (seeds, evaluations). Resamples that never converge count as +inf,
    so an upper bound of inf reads "not reached in some resamples".
    """
    stat = mean_curve_time(steps, target, tol, window)
    return bootstrap_ci(stat, [np.asarray(curves)], reps=reps, confidence=confidence, seed=seed)
