"""The reproduction's figures, each saved as PNG and SVG.

Drawn on ``matplotlib.figure.Figure`` objects (the Agg canvas, no pyplot state), so importing
this module never changes the caller's matplotlib backend; matplotlib itself is imported when a
figure is drawn (as in ``betrans.envs.render``), so the tables and verdicts never load it.

- ``learning_curves``: the paper's four panels (fixed, noisy, changing, long-history): mean
  held-out hit rate over seeds with a standard-error ribbon, Oracle dashed;
- ``sweep_travel_steps`` / ``sweep_targets``: time to converge and final hit rate against N
  or K (difficulty K/N on the top axis), with bootstrap intervals;
- ``latent``: BeTrans learning curves with discrete and continuous latents (claim 7; where
  the ``latent`` experiment has only discrete runs, the continuous runs the claim compares
  them with, ``claims.continuous_stand_in``);
- ``aggregate_iqm``: final-score IQM per method over the four experiments (stratified
  bootstrap intervals), and per experiment.
A panel whose runs are missing says "no runs".
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from betrans import methods as registry
from betrans.analysis import stats
from betrans.analysis.claims import continuous_stand_in
from betrans.analysis.measures import Measures, describe_variant
from betrans.analysis.runs import MAIN_EXPERIMENTS, Group, RunSet

#: curves of a method the registry does not know (e.g. a plugin's runs read elsewhere)
UNKNOWN_COLOUR = "tab:orange"
#: colours of variant labels the method gives none for
LABEL_COLOURS = ("tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")
TITLES = {
    "fixed": "1. Fixed behaviour",
    "noisy": "2. Noisy observations",
    "changing": "3. Changing behaviour",
    "long-history": "4. Long history",
}


def colour(method: str) -> str:
    """A method's colour (betrans.methods)."""
    m = registry.find(method)
    return m.colour if m is not None else UNKNOWN_COLOUR


def label_colour(method: str, label, i: int) -> str:
    """The colour of the ``i``-th variant label of ``method`` where labels are compared."""
    m = registry.find(method)
    given = m.label_colours if m is not None else {}
    return given.get(label, LABEL_COLOURS[i % len(LABEL_COLOURS)])


def _title(method: str) -> str:
    """A method's name in the figures (its title: ``BeTrans``)."""
    m = registry.find(method)
    return m.title if m is not None else method


def _style(g: Group) -> dict:
    m = registry.find(g.method)
    return {"color": colour(g.method), "linestyle": m.linestyle if m is not None else "-"}


def _figure(**kwargs):
    """A new ``matplotlib.figure.Figure`` (matplotlib imported here, at the first figure)."""
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def _save(fig, out_dir: Path, name: str) -> list[Path]:
    paths = [out_dir / f"{name}.png", out_dir / f"{name}.svg"]
    fig.savefig(paths[0], dpi=130, bbox_inches="tight")
    fig.savefig(paths[1], bbox_inches="tight")
    return paths


def _no_runs(ax, text: str = "no runs") -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")
    # hide this panel's ticks only (set_yticks would clear every panel sharing the axis)
    ax.tick_params(left=False, bottom=False, labelleft=False, labelbottom=False)
    ax.grid(False)


def _curve(ax, g: Group, label: str | None = None, colour: str | None = None) -> None:
    mean, se = stats.mean_se(g.curves)
    style = _style(g)
    if colour is not None:
        style["color"] = colour
    ax.plot(g.steps, mean, label=label or f"{g.name} (n={len(g.runs)})", lw=1.6, **style)
    ax.fill_between(g.steps, mean - se, mean + se, color=style["color"], alpha=0.18, lw=0)


def _steps_axis(ax) -> None:
    ax.ticklabel_format(axis="x", style="sci", scilimits=(3, 3))
    ax.grid(alpha=0.3)


def _seeds(groups: list[Group]) -> str:
    n = sorted({len(g.runs) for g in groups})
    return f"{n[0]} seeds" if len(n) == 1 else f"{n[0]}-{n[-1]} seeds"


def _shared_legend(fig, axes) -> None:
    """One legend below the panels, each label once."""
    seen: dict[str, object] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(lab, h)
    if seen:
        fig.legend(
            list(seen.values()), list(seen), loc="lower center", ncol=len(seen), frameon=False
        )


def learning_curves(
    runs: RunSet,
    out_dir: Path,
    experiments: tuple[str, ...] | list[str] = MAIN_EXPERIMENTS,
    name: str = "learning_curves",
) -> list[Path]:
    """A panel per experiment (the paper's four by default): mean held-out hit rate over
    seeds of each method, standard-error ribbons."""
    experiments = list(experiments) or list(MAIN_EXPERIMENTS)
    fig = _figure(figsize=(max(6.5, 4 * len(experiments)), 4.2))
    # not sharey: an empty first panel would hide the labels
    axes = fig.subplots(1, len(experiments), squeeze=False)[0]
    for ax, exp in zip(axes, experiments, strict=True):
        groups = [g for m in runs.methods if (g := runs.group(exp, m)) is not None]
        ax.set_title(TITLES.get(exp, exp) + (f" ({_seeds(groups)})" if groups else ""), fontsize=10)
        if not groups:
            _no_runs(ax)
            continue
        for g in groups:
            _curve(ax, g, g.name)
        _steps_axis(ax)
        ax.set_xlabel("env steps")
        ax.set_ylim(-0.03, 1.05)
    axes[0].set_ylabel("held-out hit rate (return / passes)")
    _shared_legend(fig, axes)
    fig.suptitle("Mean over seeds; ribbon = standard error", fontsize=9)
    fig.tight_layout(rect=(0, 0.07 if len(experiments) > 2 else 0.12, 1, 1))
    return _save(fig, out_dir, name)


def _sweep_series(runs: RunSet, experiment: str) -> dict[tuple, list[Group]]:
    """Groups of a sweep by (method, variant label), ordered along the sweep."""
    series: dict[tuple, list[Group]] = {}
    for g in runs.select(experiment):
        series.setdefault((g.method, g.variant_label), []).append(g)
    return series


def _over(c: float) -> Callable[[Any], np.ndarray]:
    """x -> c / x, for an axis of c / x: 0 (where the axis may reach) maps to inf, silently."""

    def f(x: Any) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return c / np.asarray(x, dtype=float)

    return f


def _sweep(runs: RunSet, m: Measures, out_dir: Path, experiment: str, key: str) -> list[Path]:
    """Time to converge and final hit rate against the swept value; where no series
    converges at any point within its budget, the final hit rate alone (its title says so)."""
    series = _sweep_series(runs, experiment)
    xlabel = {"travel_steps": "travel steps N", "n_targets": "targets K"}[key]
    if not series:
        fig = _figure(figsize=(11, 4.2))
        for ax, what in zip(
            fig.subplots(1, 2), ("time to converge", "final hit rate"), strict=True
        ):
            ax.set_title(f"{experiment}: {what}", fontsize=10)
            _no_runs(ax)
        fig.tight_layout()
        return _save(fig, out_dir, experiment.replace("-", "_"))
    groups = [g for gs in series.values() for g in gs]
    budget = max(g.steps[-1] for g in groups)
    times = {id(g): m.time(g) for g in groups}
    any_reached = any(np.isfinite(t.point) for t in times.values())
    if any_reached:
        fig = _figure(figsize=(11, 4.2))
        ax_t, ax_f = fig.subplots(1, 2)
    else:
        fig = _figure(figsize=(6.5, 4.4))
        ax_t, ax_f = None, fig.subplots(1, 1)
    xs = sorted({g.params[key] for g in groups})
    span = max(xs) - min(xs) + 1
    # the points with a margin (a sweep of one point is not drawn at the axes' edge)
    pad = max(1.0, 0.08 * span)
    left, right = min(xs) - pad, max(xs) + pad
    for i, ((_method, _kind), gs) in enumerate(series.items()):
        gs = sorted(gs, key=lambda g: g.params[key])
        x = np.array([g.params[key] for g in gs], dtype=float)
        x = x + (i - (len(series) - 1) / 2) * 0.01 * span  # keep overlapping bars readable
        style = _style(gs[0])
        f = [m.final(g) for g in gs]
        ax_f.plot(x, [v.point for v in f], marker="o", label=gs[0].name, **style)
        ax_f.vlines(x, [v.lo for v in f], [v.hi for v in f], color=style["color"], alpha=0.6)
        if ax_t is None:
            continue
        t = [times[id(g)] for g in gs]
        tp = np.array([v.point for v in t])
        reached = np.isfinite(tp)
        # the line joins converged points only; "not reached" is an x on the budget line
        ax_t.plot(x, np.where(reached, tp, np.nan), marker="o", **style)
        lo = np.minimum([v.lo for v in t], budget)
        hi = np.minimum([v.hi for v in t], budget)
        ax_t.vlines(x[reached], lo[reached], hi[reached], color=style["color"], alpha=0.6)
        if (~reached).any():
            ax_t.scatter(
                x[~reached],
                np.full((~reached).sum(), budget),
                marker="x",
                s=50,
                color=style["color"],
                zorder=3,
            )
    ax_f.set_ylabel("final hit rate (IQM over seeds)")
    ax_f.set_ylim(-0.03, 1.05)
    if ax_t is not None:
        from matplotlib.lines import Line2D

        ax_t.axhline(budget, color="0.5", lw=0.8, ls=":")
        # the budget and the "not reached" marker in a legend: text on the line would
        # cover the markers drawn on it
        ax_t.legend(
            [Line2D([], [], color="0.5", lw=0.8, ls=":", marker="x", ms=6, mfc="0.5")],
            [f"training budget, {budget:,.0f} (x: not reached)"],
            fontsize=7,
            loc="lower right",
        )
        ax_t.set_ylim(bottom=0, top=budget * 1.08)
        ax_t.set_ylabel("time to converge (env steps)")
        ax_t.set_title("Time to converge", fontsize=10)
        ax_f.set_title("Final hit rate", fontsize=10)
    else:
        ax_f.set_title(
            f"Final hit rate (no method converged at any point\nwithin its {budget:,.0f} env "
            "steps: no time to converge to draw)",
            fontsize=9,
        )
    other = "n_targets" if key == "travel_steps" else "travel_steps"
    fixed = sorted({g.params[other] for g in groups})
    for ax in (a for a in (ax_t, ax_f) if a is not None):
        ax.set_xlabel(xlabel)
        ax.set_xticks(xs)
        ax.set_xlim(left, right)
        ax.grid(alpha=0.3)
        if len(fixed) != 1:
            continue
        c = fixed[0]
        if key == "n_targets":
            top = ax.secondary_xaxis("top", functions=(lambda k, c=c: k / c, lambda d, c=c: d * c))
            top.set_ticks([x / c for x in xs])
            if 2 * c > left:
                ax.axvspan(left, min(2 * c, right), color="0.92", zorder=0)
                ax.text(
                    left,
                    0.02,
                    " K/N < 2",
                    transform=ax.get_xaxis_transform(),
                    fontsize=7,
                    color="0.4",
                )
        else:
            top = ax.secondary_xaxis("top", functions=(_over(c), _over(c)))  # its own inverse
            top.set_ticks([c / x for x in xs])
        from matplotlib.ticker import FormatStrFormatter

        top.xaxis.set_major_formatter(FormatStrFormatter("%.3g"))
        top.set_xlabel("difficulty K/N", fontsize=8)
        top.tick_params(labelsize=7)
    _shared_legend(fig, (ax_f,))
    symbol = "K" if other == "n_targets" else "N"
    note = ", ".join(f"{symbol}={v}" for v in fixed)
    fig.suptitle(f"{experiment} ({note}; bars = 95% bootstrap intervals over seeds)", fontsize=10)
    fig.tight_layout(rect=(0, 0.07 if ax_t is not None else 0.1, 1, 1))
    return _save(fig, out_dir, experiment.replace("-", "_"))


def sweep_travel_steps(runs: RunSet, m: Measures, out_dir: Path) -> list[Path]:
    return _sweep(runs, m, out_dir, "sweep-travel-steps", "travel_steps")


def sweep_targets(runs: RunSet, m: Measures, out_dir: Path) -> list[Path]:
    return _sweep(runs, m, out_dir, "sweep-targets", "n_targets")


def latent(runs: RunSet, m: Measures, out_dir: Path) -> list[Path]:
    groups = runs.select("latent", "betrans")
    variants = sorted({g.variant for g in groups}, key=str) or [None]
    # the labels the method names colours for first (discrete, continuous), then the others
    known = list(registry.get("betrans").label_colours)
    kinds = known + sorted({g.variant_label for g in groups} - set(known), key=str)
    fig = _figure(figsize=(5 * len(variants), 3.8))
    axes = fig.subplots(1, len(variants), squeeze=False)
    for ax, v in zip(axes[0], variants, strict=True):
        ax.set_title(
            "Claim 7: BeTrans, continuous vs discrete latent"
            + (f"\n{describe_variant(v)}" if v else ""),
            fontsize=10,
        )
        shown = False
        for i, kind in enumerate(kinds):
            g = runs.group("latent", "betrans", v, label=kind) if v else None
            where = ""
            if g is None and kind == "continuous" and v:  # the runs the claim compares with
                discrete = runs.group("latent", "betrans", v, label="discrete")
                g = continuous_stand_in(m, discrete) if discrete is not None else None
                where = f"; the `{g.experiment}` runs" if g is not None else ""
            if g is not None:
                t = m.time(g)
                when = f"converged at {t.point:,.0f}" if np.isfinite(t.point) else "not converged"
                c = label_colour("betrans", kind, i)
                _curve(ax, g, f"{kind} (n={len(g.runs)}; {when}{where})", c)
                if np.isfinite(t.point):
                    ax.axvline(t.point, color=c, ls=":", lw=1)
                shown = True
        if not shown:
            _no_runs(ax)
            continue
        _steps_axis(ax)
        ax.set_xlabel("env steps")
        ax.set_ylabel("held-out hit rate")
        ax.set_ylim(-0.03, 1.05)
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return _save(fig, out_dir, "latent")


def aggregate_iqm(runs: RunSet, m: Measures, out_dir: Path) -> list[Path]:
    fig = _figure(figsize=(11, 3.6))
    ax_a, ax_e = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 2]})
    methods = [k for k in runs.methods if any(runs.group(e, k) for e in MAIN_EXPERIMENTS)]
    if not methods:
        _no_runs(ax_a)
        _no_runs(ax_e)
    for i, k in enumerate(methods):
        tasks = [g.finals for e in MAIN_EXPERIMENTS if (g := runs.group(e, k)) is not None]
        point, lo, hi = stats.iqm_ci(tasks, reps=m.reps, seed=m.seed)
        ax_a.errorbar(
            point, i, xerr=[[point - lo], [hi - point]], fmt="o", color=colour(k), capsize=4
        )
        ax_a.text(1.08, i, f"{len(tasks)}/4", va="center", fontsize=7, color="0.4")
        labelled = False
        for j, e in enumerate(MAIN_EXPERIMENTS):
            g = runs.group(e, k)
            if g is None:
                continue
            f = m.final(g)
            y = j + (i - (len(methods) - 1) / 2) * 0.15
            ax_e.errorbar(
                f.point,
                y,
                xerr=[[f.point - f.lo], [f.hi - f.point]],
                fmt="o",
                ms=4,
                color=colour(k),
                capsize=2,
                label=None if labelled else g.name,
            )
            labelled = True
    if methods:
        ax_a.set_yticks(range(len(methods)), [_title(k) for k in methods])
        ax_a.set_xlim(-0.03, 1.15)
        ax_a.set_xlabel("IQM of final hit rate (all experiments)")
        ax_a.set_title("Aggregate (tasks used at right)", fontsize=9)
        ax_a.grid(axis="x", alpha=0.3)
        ax_a.invert_yaxis()
        ax_e.set_yticks(range(4), [TITLES[e] for e in MAIN_EXPERIMENTS])
        ax_e.set_xlim(-0.03, 1.05)
        ax_e.set_xlabel("IQM of final hit rate over seeds")
        ax_e.set_title("Per experiment, 95% stratified bootstrap intervals", fontsize=9)
        ax_e.grid(axis="x", alpha=0.3)
        ax_e.invert_yaxis()
        _shared_legend(fig, (ax_e,))
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return _save(fig, out_dir, "aggregate_iqm")


def all_figures(runs: RunSet, m: Measures, out_dir: Path) -> dict[str, list[Path]]:
    """Every figure, by name; paths of the PNG and SVG files."""
    out_dir.mkdir(parents=True, exist_ok=True)
    return {
        "learning_curves": learning_curves(runs, out_dir),
        "sweep_travel_steps": sweep_travel_steps(runs, m, out_dir),
        "sweep_targets": sweep_targets(runs, m, out_dir),
        "latent": latent(runs, m, out_dir),
        "aggregate_iqm": aggregate_iqm(runs, m, out_dir),
    }
