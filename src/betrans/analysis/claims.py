"""The seven claims of the paper's "Analysis" section, each measured and given a verdict.

A claim is split into parts; each part is "holds", "fails", "unclear" (its interval does not
decide) or "missing" (its runs are absent). The verdict combines them: a group with fewer
than ``MIN_SEEDS`` seeds in any part -> "inconclusive (n seeds)" (one seed gives a zero-width
interval, not a decision); else any failing part -> "does not hold"; else any missing ->
"inconclusive (runs missing)"; else any unclear -> "inconclusive"; else "holds". The
measurements are reported whichever way they fall.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from betrans import methods as registry
from betrans.analysis import stats
from betrans.analysis.measures import (
    LATE,
    OPTIMUM,
    RISING,
    TOL,
    Interval,
    Measures,
    describe_variant,
    difficulty,
)
from betrans.analysis.runs import Group, variant_sort_key
from betrans.experiments.presets import paper_methods
from betrans.rundir import cell_key


def baselines() -> list[str]:
    """The paper's baselines (role "baseline" in betrans.methods: sac, lili, rnn-lili)."""
    return registry.with_role("baseline")


HOLDS, FAILS, UNCLEAR, MISSING = "holds", "fails", "unclear", "missing"
#: fewer seeds than this in a group a claim uses: its verdict is "inconclusive (n seeds)"
MIN_SEEDS = 5
#: claim 5's "31% longer", read as 31 +- 10 percentage points; claim 7's stated range
ABOUT_31 = (0.21, 0.41)
FASTER_24_46 = (0.24, 0.46)


@dataclass
class Claim:
    number: int
    title: str
    quote: str
    definition: str
    measured: list[str] = field(default_factory=list)
    parts: list[str] = field(default_factory=list)
    #: seeds of every group a part used
    seeds: list[int] = field(default_factory=list)
    #: for each part that does not hold or is undecided: what limits it (``limit_of``)
    limits: list[str] = field(default_factory=list)

    def limited(self, line: str) -> None:
        """Record what limits a part (once)."""
        if line not in self.limits:
            self.limits.append(line)

    def uses(self, *groups: Group | None) -> None:
        """Record the groups a part is measured on (their seed counts bound the verdict)."""
        self.seeds += [len(g.runs) for g in groups if g is not None]

    def add(self, part: str, line: str) -> None:
        self.parts.append(part)
        self.measured.append(f"{line} -> {part}")

    def add_note(self, line: str) -> None:
        """A measured line that is not a part of the verdict."""
        self.measured.append(line)

    @property
    def verdict(self) -> str:
        if not self.parts:
            return "inconclusive (runs missing)"
        if self.seeds and min(self.seeds) < MIN_SEEDS:  # too few to decide anything
            n = min(self.seeds)
            return f"inconclusive ({n} seed{'s' if n != 1 else ''})"
        if FAILS in self.parts:
            return "does not hold"
        if MISSING in self.parts:
            return "inconclusive (runs missing)"
        if UNCLEAR in self.parts:
            return "inconclusive"
        return "holds"


#: the three limits a part that does not hold can have (plus the seeds, when undecided)
BUDGET, METHOD, SEEDS = "the budget", "the method", "the seeds"
SLOWDOWN = "BeTrans's slow-down from N=5 to N=10"


def limit_of(m: Measures, g: Group) -> str:
    """What keeps ``g`` below the optimum band: the budget where the Oracle is below it too
    (the runs are too short to show it reachable) or where ``g`` still rises at the end,
    the seeds where its interval straddles the band, else the method (it has flattened
    below the band: more of the same would not get there)."""
    if not m.optimum_shown_reachable(g):
        return f"{BUDGET} (the Oracle is below the optimum band too)"
    if m.still_rising(g):
        return (
            f"{BUDGET} (still rising at the end: {m.late_gain(g).fmt()} over the last {LATE:.0%})"
        )
    if m.reaches(g) == "unclear":
        return f"{SEEDS} (its interval straddles the optimum band)"
    return f"{METHOD} (flat below the optimum band at the end)"


def _expect_reach(m: Measures, claim: Claim, g: Group | None, name: str, want: bool) -> None:
    """A part: ``name`` reaches the optimum (want=True) or does not (want=False)."""
    if g is None:
        claim.add(MISSING, f"{name}: no complete runs")
        return
    claim.uses(g)
    r = m.reaches(g)
    line = (
        f"{name} ({len(g.runs)} seeds): final IQM {m.final(g).fmt()} vs optimum band "
        f">= {(1 - TOL) * OPTIMUM:.3f} (every pass intercepted; Oracle's final "
        f"{m.oracle_final(g):.3f}); reaches: {r}"
    )
    if not m.optimum_shown_reachable(g):
        line += " (the Oracle is below the band too: the runs are too short to tell)"
    elif m.cut_short(g):
        line += f" (still rising: {_rising(m, g)})"
    if r == "unclear":
        claim.add(UNCLEAR, line)
    else:
        claim.add(HOLDS if (r == "yes") == want else FAILS, line)
    if want and r != "yes":
        claim.limited(f"{name} does not reach the optimum: {limit_of(m, g)}")
    elif not want and r == "yes":
        claim.limited(f"{name} reaches the optimum, which the paper says it does not")
    elif not want and r == "unclear":
        claim.limited(f"{name}: {limit_of(m, g)}")


def _rising(m: Measures, g: Group) -> str:
    """Why a group that has not converged is not counted as never converging."""
    return (
        f"its mean curve rose {m.late_gain(g).fmt()} over the last {LATE:.0%} of its budget, "
        f"more than {RISING:.2f}: the budget was too short to tell"
    )


def _faster(m: Measures, claim: Claim, a: Group, b: Group | None, a_name: str, b_name: str):
    """A part: ``a`` converges before ``b`` (bootstrap: in >= 97.5% of paired resamples)."""
    if b is None:
        claim.add(MISSING, f"{b_name}: no complete runs")
        return
    claim.uses(a, b)
    ta, tb = m.time_distribution(a), m.time_distribution(b)
    p_less, p_more = float(np.mean(ta < tb)), float(np.mean(ta > tb))
    line = (
        f"time to converge: {a_name} {m.time(a).fmt(steps=True)} vs {b_name} "
        f"{m.time(b).fmt(steps=True)} env steps; bootstrap P({a_name} sooner) = {p_less:.2f}"
    )
    a_level = (1 + stats.CONFIDENCE) / 2
    if p_less >= a_level:
        claim.add(HOLDS, line)
        return
    if p_more >= a_level:
        claim.add(FAILS, line)
        claim.limited(f"{b_name} converges sooner than {a_name}: {METHOD}")
        return
    claim.add(UNCLEAR, line)
    late = [x for x, g in ((a_name, a), (b_name, b)) if np.isinf(m.time(g).point)]
    rising = [x for x, g in ((a_name, a), (b_name, b)) if m.still_rising(g)]
    if rising:
        claim.limited(
            f"{a_name} vs {b_name} undecided: {BUDGET} ({', '.join(rising)} still rising)"
        )
    elif len(late) == 2:
        claim.limited(f"{a_name} vs {b_name} undecided: {BUDGET} (neither converges within it)")
    else:
        claim.limited(f"{a_name} vs {b_name} undecided: {SEEDS} (their times overlap)")


def _ratio_interval(
    m: Measures, num: Group, den: Group, fn: Callable[[np.ndarray, np.ndarray], np.ndarray]
) -> tuple[float, float, float, float]:
    """``fn(t_num, t_den)`` of convergence times: point, interval and the fraction of
    resamples left out. A resample where one time is "not reached" (inf) keeps its limit
    (``fn`` of inf, e.g. an increase of +inf or -1), so the interval is over every resample
    but those where neither converged (nan: no ratio at all)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        point = float(fn(np.array([m.time(num).point]), np.array([m.time(den).point]))[0])
        ratios = fn(m.time_distribution(num), m.time_distribution(den))
    ok = ~np.isnan(ratios)
    if not ok.any():
        return point, np.nan, np.nan, 1.0
    lo, hi = stats.percentile_interval(ratios[ok])
    return point, lo, hi, float(1 - ok.mean())


def _fmt_ratio(point: float, lo: float, hi: float) -> str:
    """A ratio and its interval (inf where a time was not reached: an unbounded ratio)."""
    return f"{point:.2f} [{lo:.2f}, {hi:.2f}]"


def _speed_up(t_discrete: np.ndarray, t_continuous: np.ndarray) -> np.ndarray:
    """Claim 7's speed-up: 1 - T(discrete) / T(continuous)."""
    return 1 - t_discrete / t_continuous


def _ratio_part(
    m: Measures,
    claim: Claim,
    num: Group,
    den: Group,
    ratio: tuple[float, float, float, float],
    band: tuple[float, float],
    text: str,
    what: str = "the ratio",
) -> None:
    """A part on ``ratio`` (``_ratio_interval`` of T(num), T(den)) against ``band``, worded
    ``text``; ``what`` names the ratio where the part's limit is said."""
    if 0 in (m.time(num).point, m.time(den).point):
        claim.add(UNCLEAR, f"{text}: a time of 0 (in the band from the first evaluation) "
                  "leaves the ratio undefined")  # fmt: skip
        claim.limited(f"{what}: {BUDGET} (evaluations too sparse to time it)")
        return
    _in_band_part(claim, *ratio, band, text, what)


def _in_band_part(
    claim: Claim,
    point: float,
    lo: float,
    hi: float,
    excluded: float,
    band: tuple[float, float],
    line: str,
    what: str = "the ratio",
) -> None:
    """holds: the point estimate inside ``band`` and the interval excluding 0; fails: the
    interval misses ``band``; else unclear (an interval that merely overlaps the band). Either
    decision needs at most 2.5% of the resamples ``excluded`` (neither time reached there)."""
    if not np.isfinite(point):
        claim.add(FAILS, f"{line}: a convergence time is 'not reached'")
        claim.limited(f"{what}: {METHOD} (a convergence time is not reached, the curve flat)")
        return
    if np.isnan(lo) or np.isnan(hi):
        claim.add(UNCLEAR, line)
        claim.limited(f"{what}: {BUDGET} (no resample has both times reached)")
        return
    line = f"{line}; {excluded:.0%} of resamples had neither time reached (left out)"
    if excluded > (1 - stats.CONFIDENCE) / 2:
        claim.add(UNCLEAR, line)
        claim.limited(f"{what}: {BUDGET} (neither time is reached in {excluded:.0%} of resamples)")
    elif hi < band[0] or lo > band[1]:
        claim.add(FAILS, line)
        claim.limited(f"{what}: {METHOD} (its interval misses the stated band)")
    elif band[0] <= point <= band[1] and lo > 0:
        claim.add(HOLDS, line)
    else:
        claim.add(UNCLEAR, line)
        claim.limited(f"{what}: {SEEDS} (its interval overlaps the stated band)")


# ------------------------------------------------------------------------------ the claims
def claim1(m: Measures) -> Claim:
    c = Claim(
        1,
        "Fixed behaviour within episodes",
        "all approaches other than SAC ... converged to the optimal policy. Notably, BeTrans "
        "showed the fastest convergence.",
        "Experiment `fixed`: Oracle, LILI, RNN-LILI and BeTrans reach the optimum, SAC does "
        "not; BeTrans's time to converge is shorter than that of LILI, RNN-LILI and SAC.",
    )
    groups = {k: m.runs.group("fixed", k) for k in paper_methods()}
    for k in paper_methods():
        if k != "sac":
            _expect_reach(m, c, groups[k], k, want=True)
    _expect_reach(m, c, groups["sac"], "sac", want=False)
    if groups["betrans"] is None:
        return c
    for k in baselines():
        _faster(m, c, groups["betrans"], groups[k], "betrans", k)
    return c


def claim2(m: Measures) -> Claim:
    c = Claim(
        2,
        "Adding noise to the observations",
        "BeTrans is robust in modelling behavioural dynamics even in the presence of "
        "significant levels of noise.",
        f"BeTrans's final IQM in `noisy` divided by its final IQM in `fixed`: robust when the "
        f"whole interval of the ratio is >= {1 - TOL:.2f} (loses under {TOL:.0%}) and BeTrans "
        f"reaches the optimum in `noisy` too; not robust when either is contradicted.",
    )
    fixed, noisy = m.runs.group("fixed", "betrans"), m.runs.group("noisy", "betrans")
    if fixed is None or noisy is None:
        missing = [n for n, g in (("fixed", fixed), ("noisy", noisy)) if g is None]
        c.add(MISSING, f"betrans: no complete runs in {', '.join(missing)}")
        return c
    c.uses(fixed, noisy)
    ratio = stats.bootstrap_distribution(
        lambda a, b: stats.iqm_tasks(a) / max(stats.iqm_tasks(b), 1e-12),
        [noisy.finals],
        [fixed.finals],
        reps=m.reps,
        seed=m.seed,
    )
    point = m.final(noisy).point / max(m.final(fixed).point, 1e-12)
    lo, hi = stats.percentile_interval(ratio)
    line = (
        f"betrans final IQM: noisy {m.final(noisy).fmt()}, fixed {m.final(fixed).fmt()}; "
        f"ratio {Interval(point, lo, hi).fmt()}"
    )
    if lo >= 1 - TOL:
        c.add(HOLDS, line)
    else:
        c.add(FAILS if hi < 1 - TOL else UNCLEAR, line)
        cause = (
            f"{BUDGET} (betrans still rising in noisy)"
            if m.still_rising(noisy)
            else f"{METHOD} (noise costs betrans more than {TOL:.0%})"
            if hi < 1 - TOL
            else f"{SEEDS} (the ratio's interval straddles {1 - TOL:.2f})"
        )
        c.limited(f"betrans's noisy/fixed ratio: {cause}")
    # robust means good under noise, not only as good as without: the optimum band too
    _expect_reach(m, c, noisy, "betrans (noisy)", want=True)
    return c


def claim3(m: Measures) -> Claim:
    c = Claim(
        3,
        "Changing behaviour within episodes",
        "BeTrans leverages its flexibility to converge to an optimal policy. This contrasts "
        "with LILI and RNN-LILI ... and SAC.",
        "Experiment `changing`: BeTrans reaches the optimum; LILI, RNN-LILI and SAC do not.",
    )
    _expect_reach(m, c, m.runs.group("changing", "betrans"), "betrans", want=True)
    for k in baselines():
        _expect_reach(m, c, m.runs.group("changing", k), k, want=False)
    return c


def claim4(m: Measures) -> Claim:
    c = Claim(
        4,
        "Longer historical dependencies",
        "there was a greater discrepancy between the performance of the BeTrans and the "
        "baseline methods.",
        "gap = BeTrans's final IQM minus the best baseline's (LILI, RNN-LILI, SAC) final IQM; "
        "widening = gap(`long-history`) - gap(`fixed`). Holds when the intervals of the "
        "widening and of gap(`long-history`) are both wholly > 0 (the discrepancy grows and "
        "favours BeTrans); does not hold when either is wholly <= 0. A baseline without "
        "`long-history` runs leaves that gap an upper bound: then only 'does not hold' is "
        "decided.",
    )
    names = ("betrans", *baselines())
    exps = ("fixed", "long-history")
    groups = {(e, k): m.runs.group(e, k) for e in exps for k in names}
    missing = [f"{k} in {e}" for (e, k), g in groups.items() if g is None]
    # a baseline missing in long-history only: its gap is an upper bound (a best baseline
    # can only be better with one more), so a gap or a widening wholly <= 0 is decided
    bound = [k for k in baselines() if groups["long-history", k] is None]
    if len(missing) > len(bound) or len(bound) == len(baselines()):
        c.add(MISSING, "no complete runs: " + ", ".join(missing))
        return c
    have = {"fixed": names, "long-history": [k for k in names if k not in bound]}
    order = [groups[e, k] for e in exps for k in have[e]]
    c.uses(*order)

    def gaps(*finals: list[np.ndarray]) -> tuple[float, float]:
        v = [stats.iqm_tasks(f) for f in finals]
        n = len(names)  # BeTrans, then the baselines, per experiment
        return v[0] - max(v[1:n]), v[n] - max(v[n + 1 :])

    finals = [[g.finals] for g in order]
    # both gaps over the same resamples, in one pass: (reps, 2)
    dist = stats.bootstrap_distribution(gaps, *finals, reps=m.reps, seed=m.seed)
    g1, g4 = gaps(*finals)
    without = f" (without {', '.join(bound)}: an upper bound)" if bound else ""
    for e in exps:
        c.measured.append(
            f"{e}: "
            + ", ".join(f"{k} {m.final(groups[e, k]).fmt()}" for k in have[e])
            + (f"; gap {g1:+.3f}" if e == "fixed" else f"; gap {g4:+.3f}{without}")
        )
    lo, hi = stats.percentile_interval(dist[:, 1] - dist[:, 0])
    _sign_part(c, "widening of the gap", Interval(g4 - g1, lo, hi), bound)
    # a gap that widens from behind (-0.05 to -0.01) is not BeTrans pulling ahead: it must lead
    lo, hi = stats.percentile_interval(dist[:, 1])
    _sign_part(c, "gap in long-history", Interval(g4, lo, hi), bound)
    return c


def _sign_part(claim: Claim, what: str, x: Interval, absent: Sequence[str] = ()) -> None:
    """A part on ``what``: holds when the interval of ``x`` is wholly > 0, fails when wholly
    <= 0; with runs ``absent`` (``x`` then an upper bound) only a failure is decided."""
    part = HOLDS if x.lo > 0 else FAILS if x.hi <= 0 else UNCLEAR
    if absent and part != FAILS:
        claim.add(MISSING, f"{what} {x.fmt()}, an upper bound: no runs of {', '.join(absent)}")
        return
    claim.add(part, f"{what} {x.fmt()}")
    if part == FAILS:
        claim.limited(f"{what}: {METHOD} (its interval is wholly <= 0)")
    elif part == UNCLEAR:
        claim.limited(f"{what}: {SEEDS} (its interval spans 0)")


def _pair(groups: list[Group], key: str, a, b) -> tuple[Group, Group] | None:
    """Two groups whose variants differ only in ``key`` (= a, = b)."""
    for ga in groups:
        if ga.params.get(key) != a:
            continue
        for gb in groups:
            rest_a = {k: v for k, v in ga.variant if k != key}
            rest_b = {k: v for k, v in gb.variant if k != key}
            if gb.params.get(key) == b and rest_a == rest_b:
                return ga, gb
    return None


def claim5(m: Measures) -> Claim:
    c = Claim(
        5,
        "Reward sparsity (travel steps)",
        "It took BeTrans 31% longer to converge to an optimal policy when the number of "
        "timesteps ... doubled from 5 to 10.",
        "Experiment `sweep-travel-steps`, BeTrans: increase = T(N=10) / T(N=5) - 1 of the "
        "times to converge (each into the optimum band). 'About 31%' is read as 21-41% "
        "(31 +- 10 points): holds when the point estimate is in 21-41% and the interval is "
        "> 0; does not hold when the interval misses that range (or BeTrans never converges "
        "where the Oracle does); else inconclusive.",
    )
    groups = m.runs.select("sweep-travel-steps", "betrans")
    # the paper's 5 -> 10 when the grid has it, else the smallest doubling it has
    ns = sorted({g.params.get("travel_steps") for g in groups} - {None})
    doublings = [(2 * n, n) for n in ns if 2 * n in ns]
    doublings.sort(key=lambda d: d != (10, 5))
    pair = next((p for d in doublings if (p := _pair(groups, "travel_steps", *d))), None)
    if pair is None:
        c.add(MISSING, "no complete BeTrans runs at two travel steps N and 2N")
        return c
    g10, g5 = pair
    n2, n1 = g10.params["travel_steps"], g5.params["travel_steps"]
    a, b = f"N={n1}", f"N={n2}"
    if (n2, n1) != (10, 5):
        c.add_note(f"the grid has no N=5 and N=10; compared the doubling {a} -> {b} instead")
    c.uses(g5, g10)
    never = [n for n, g in ((a, g5), (b, g10)) if not np.isfinite(m.time(g).point)]
    short = [n for n, g in ((a, g5), (b, g10)) if not m.optimum_shown_reachable(g)]
    times = f"T({a}) {m.time(g5).fmt(steps=True)}, T({b}) {m.time(g10).fmt(steps=True)}"
    # not converged, no longer rising, where the Oracle shows the optimum reachable:
    # contradicts; not converged where the Oracle is short too, or still rising: undecided
    stalled = [
        n for n, g in ((a, g5), (b, g10))
        if n in never and n not in short and not m.still_rising(g)
    ]  # fmt: skip
    if stalled:
        c.add(FAILS, f"{times}: BeTrans does not converge at {', '.join(stalled)}")
        c.limited(f"{SLOWDOWN}: {METHOD} (BeTrans flat short of the optimum at "
                  f"{', '.join(stalled)})")  # fmt: skip
        return c
    if unknown := [n for n in never if n in short]:
        c.add(UNCLEAR, f"{times}: the Oracle is below the optimum band at {', '.join(unknown)}")
        c.limited(f"{SLOWDOWN}: {BUDGET} (the Oracle is below the optimum band too)")
        return c
    if never:
        rising = "; ".join(f"{n}: {_rising(m, g)}" for n, g in ((a, g5), (b, g10)) if n in never)
        c.add(UNCLEAR, f"{times}: BeTrans does not converge at {', '.join(never)} but is "
              f"still rising ({rising})")  # fmt: skip
        c.limited(f"{SLOWDOWN}: {BUDGET} (BeTrans still rising at {', '.join(never)})")
        return c
    ratio = _ratio_interval(m, g10, g5, lambda a, b: a / b - 1)
    text = f"{times} env steps; increase {_fmt_ratio(*ratio[:3])} (paper 0.31)"
    _ratio_part(m, c, g10, g5, ratio, ABOUT_31, text, SLOWDOWN)
    return c


def claim6(m: Measures) -> Claim:
    c = Claim(
        6,
        "Task difficulty",
        "All methods converged to the optimal policy when the task difficulty ratio was less "
        "than 2.",
        "Every group of the sweeps (`sweep-targets`, `sweep-travel-steps`) with K/N < 2: each "
        "method reaches the optimum of its variant. Methods absent at K/N < 2 leave it "
        "inconclusive.",
    )
    easy = [
        g
        for e in ("sweep-targets", "sweep-travel-steps")
        for g in m.runs.select(e)
        if difficulty(g.variant) < 2
    ]
    if not easy:
        c.add(MISSING, "no complete sweep runs with K/N < 2")
        return c
    for g in easy:
        name = f"{g.experiment} {describe_variant(g.variant)} {g.label}"
        _expect_reach(m, c, g, name, want=True)
    # a method swept at one easy point of an experiment but not at another leaves a gap too
    points = {(g.experiment, g.variant) for g in easy}
    for e, v in sorted(points, key=lambda p: (p[0], variant_sort_key(p[1]))):
        here = {g.method for g in easy if (g.experiment, g.variant) == (e, v)}
        swept = {g.method for g in easy if g.experiment == e}
        if gap := registry.ordered(swept - here):
            c.add(MISSING, f"{e} {describe_variant(v)}: no complete runs of {', '.join(gap)}")
    absent = registry.ordered(set(paper_methods()) - {g.method for g in easy})
    if absent:
        c.add(MISSING, f"methods without runs at K/N < 2: {', '.join(absent)}")
    return c


def claim7(m: Measures) -> Claim:
    c = Claim(
        7,
        "Continuous and discrete latent variables",
        "The RL policy learned 24-46% faster with discrete than continuous variables for the "
        "custom environment without noise.",
        "Experiment `latent`, BeTrans: speed-up = 1 - T(discrete) / T(continuous) of the times "
        "to converge, per variant. Holds when the point estimate is in [24%, 46%] and the "
        "interval is > 0; does not hold when the interval misses that range (or discrete "
        "never converges); else inconclusive. Where `latent` has only discrete runs, the "
        "continuous BeTrans runs of another experiment with the same config but for its name "
        "stand in.",
    )
    groups = m.runs.select("latent", "betrans")
    variants = sorted({g.variant for g in groups}, key=str)
    pairs = []
    for v in variants:
        d = m.runs.group("latent", "betrans", v, label="discrete")
        k = m.runs.group("latent", "betrans", v, label="continuous")
        if d is not None and k is None:
            k = continuous_stand_in(m, d)
        if d is not None and k is not None:
            pairs.append((v, d, k))
    if not pairs:
        c.add(MISSING, "no variant with complete discrete and continuous BeTrans runs")
        return c
    for v, d, k in pairs:
        c.uses(d, k)
        where = "" if k.experiment == "latent" else f" (the `{k.experiment}` experiment's runs)"
        head = (
            f"{describe_variant(v)}: T(discrete) {m.time(d).fmt(steps=True)}, T(continuous) "
            f"{m.time(k).fmt(steps=True)}{where} env steps; speed-up"
        )
        ratio = _ratio_interval(m, d, k, _speed_up)
        line = f"{head} {_fmt_ratio(*ratio[:3])}"
        what = f"the discrete latent's speed-up ({describe_variant(v)})"
        if np.isfinite(m.time(d).point) and not np.isfinite(m.time(k).point):
            c.add(UNCLEAR, f"{line}: continuous never converged, the speed-up is unmeasured")
            c.limited(f"{what}: {BUDGET} (the continuous latent never converges within it)")
            continue
        if not np.isfinite(m.time(d).point) and not m.optimum_shown_reachable(d):
            c.add(UNCLEAR, f"{line}: the Oracle is below the optimum band: runs too short")
            c.limited(f"{what}: {BUDGET} (the Oracle is below the optimum band too)")
            continue
        if not np.isfinite(m.time(d).point) and m.still_rising(d):
            why = _rising(m, d)
            c.add(UNCLEAR, f"{line}: discrete never converged but is still rising ({why})")
            c.limited(f"{what}: {BUDGET} (the discrete latent still rising)")
            continue
        _ratio_part(m, c, d, k, ratio, FASTER_24_46, line, what)
    return c


def _arms(g: Group) -> set[str]:
    """The cell keys (``rundir.cell_key``: configs without the seed) of a group's runs, also
    without the experiment's name and the latent kind."""
    out = set()
    for r in g.runs:
        train = {k: v for k, v in r.train.items() if k != "experiment"}
        train["latent"] = {k: v for k, v in (r.train.get("latent") or {}).items() if k != "kind"}
        out.add(cell_key(train))
    return out


def continuous_stand_in(m: Measures, discrete: Group) -> Group | None:
    """Where the `latent` experiment has discrete BeTrans runs but no continuous ones, the
    continuous BeTrans runs of another experiment (e.g. `fixed`) stand in for them if they
    are the same runs: every config equal to the discrete ones' but for the experiment's
    name, the seed and the latent kind (continuous, BeTrans's default)."""
    arms = _arms(discrete)
    if len(arms) != 1:
        return None
    for g in m.runs.groups:
        same = (g.method, g.variant_label, g.variant) == ("betrans", "continuous", discrete.variant)
        if same and g.experiment != "latent" and _arms(g) == arms:
            return g
    return None


CLAIMS = (claim1, claim2, claim3, claim4, claim5, claim6, claim7)


def evaluate_claims(m: Measures) -> list[Claim]:
    """Every claim, measured on the runs behind ``m``."""
    return [fn(m) for fn in CLAIMS]
