"""The main job (``betrans main-job``, ``make run``): what the paper's question looks like
here, in minutes.

1. **The committed 10-seed results**: the report rebuilt from the kept run data
   (``results/paper``, no training), its summary (final IQM [95% CI] per experiment and
   method, a verdict per claim) checked against the block the README shows.
2. **A live comparison**: BeTrans against plain SAC and the Oracle on one preset
   (``changing``: the human's target changes within episodes) at the quick profile's scale
   (N=2, K=9, 3 passes, 10k env steps, the quick BeTrans), a few seeds, trained here; its
   learning curves, final hit rates and the robot figures of a typical BeTrans seed (not
   the probes: ``betrans probe`` adds them, ~15 s a run).
3. ``OUT/README.md``: both, with the times measured, and what to run next.

With ``quick_grid`` the live part is the whole quick grid instead (``betrans reproduce
--quick``: every experiment and method, 2 seeds).
"""

from __future__ import annotations

import os
import resource
import sys
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from betrans import __version__
from betrans.analysis import build_report, figures, load_runs
from betrans.analysis.report import SUMMARY
from betrans.analysis.robot_figures import EPISODES
from betrans.analysis.summary import block_of
from betrans.experiments.estimate import estimate
from betrans.experiments.grid import finished, run_grid
from betrans.experiments.presets import expand
from betrans.rundir import steps_done

#: the live comparison: the preset, the methods and the seeds (the quick profile's scale)
PRESET = "changing"
METHODS = ("oracle", "sac", "betrans")
SEEDS = 3
#: seeds a task trains together: with 3 seeds and 2 workers, tasks of 2 and 1 keep both
#: workers busy where one task of 3 BeTrans seeds would set the span alone
POPULATION = 2
RESULTS = Path("results/paper")
README = Path("README.md")
#: seconds of the live report's figures and tables (measured: 1.4 CPU s for the figures of
#: the 9 live runs, 2026-12-21), with loading and writing
FIGURES_S = 5.0


def live_specs(
    root: Path | str,
    seeds: int = SEEDS,
    quick_grid: bool = False,
    overrides: dict[str, Any] | None = None,
) -> list:
    """The runs of the live part: the quick profile's ``PRESET`` cell for ``METHODS``
    (``seeds`` seeds), or with ``quick_grid`` every experiment of the quick profile;
    ``overrides``: TrainConfig fields set in every run (``presets.expand``)."""
    if quick_grid:
        return expand(None, "quick", root=root, overrides=overrides)
    return expand(PRESET, "quick", seeds=seeds, root=root, methods=METHODS, overrides=overrides)


@dataclass
class Phase:
    name: str
    seconds: float  # wall
    #: CPU seconds of this process and of the worker processes that ended in the phase
    cpu: float = 0.0


def cpu_seconds() -> float:
    """CPU seconds (user + system) of this process and its ended children so far."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


@dataclass
class MainJob:
    out: Path
    results: Path = RESULTS
    readme: Path | None = README
    seeds: int = SEEDS
    workers: int | None = None
    quick_grid: bool = False
    progress: bool = True
    #: TrainConfig fields set in every live run (``live_specs``)
    overrides: dict[str, Any] | None = None
    phases: list[Phase] = field(default_factory=list)
    #: whether part 1 rebuilt the committed runs' report
    rebuilt: bool = False

    def _timed(self, name: str, fn: Any) -> Any:
        t0, c0 = time.perf_counter(), cpu_seconds()
        value = fn()
        self.phases.append(Phase(name, time.perf_counter() - t0, cpu_seconds() - c0))
        return value

    def run(self) -> int:
        start = time.perf_counter()
        workers = self.workers or os.cpu_count() or 1
        paper_dir = self.out / "paper-report"
        say(f"1/3: the committed results: rebuilding the report of {self.results} (no training)")
        if Path(self.results).is_dir():
            self._timed("report of the committed runs", lambda: build_report(
                self.results, paper_dir, max_probes=0))  # fmt: skip
            check = readme_check(self.readme, paper_dir)
            self.rebuilt = True
        else:
            check = f"no {self.results} here (run it in the repository's root): not rebuilt"
        say(f"     {check}")
        live = self.out / "live"  # --quick-grid then skips the runs already trained
        specs = live_specs(live, self.seeds, self.quick_grid, self.overrides)
        population = 10 if self.quick_grid else POPULATION

        todo = [sp for sp in specs if not finished(sp.run_dir, sp.config)]
        say(f"2/3: training {len(todo)} runs here ({len(specs) - len(todo)} already done); "
            "measuring unit costs for the estimate")  # fmt: skip
        est = self._timed("estimate", lambda: estimate_live(todo, population))
        grid_s, report_s = est.wall_seconds(workers), report_seconds(specs, est)
        left = grid_s + report_s
        say(
            f"     {est.describe(workers)}; with the report (~{report_s:.0f} s), about "
            f"{left / 60:.1f} min left ({time.perf_counter() - start:.0f} s so far)"
        )

        grid = self._timed("training", lambda: run_grid(
            specs, workers=workers, progress=self.progress, population=population,
            cost=est.run_cost))  # fmt: skip
        say(f"3/3: the report of the {len(specs)} runs trained here")
        self._timed("report of the runs trained here", lambda: live_report(live))
        total = time.perf_counter() - start
        path = write_overview(self, paper_dir, live, check, left, total, grid)
        say(f"main job: {total / 60:.1f} min in all (estimated {left / 60:.1f} min after the "
            f"first step); read {path}")  # fmt: skip
        return 0 if grid.ok else 1


def say(text: str) -> None:
    print(f"betrans: {text}", file=sys.stderr, flush=True)


def estimate_live(specs: list, population: int) -> Any:
    """The estimate of the runs still to do (each from the step its checkpoint holds)."""
    starts = [steps_done(s.run_dir) for s in specs]
    return estimate([s.config for s in specs], population=population, starts=starts)


def report_seconds(specs: list, est: Any) -> float:
    """Estimated seconds of the live part's report: the robot figures play
    ``2 x robot_figures.EPISODES`` episodes of one human (at most a measured evaluation
    episode's cost each); the figures and tables take a few seconds. The live runs are not
    probed (``betrans probe`` does it, ~15 s a BeTrans run here)."""
    robot = max((est.episode_cost(s.config) for s in specs), default=0.0)
    return FIGURES_S + 2 * EPISODES * robot


def live_report(root: Path) -> Path:
    """The live runs' report (figures, report.md, robot figures; no probes) and a one-panel
    learning-curve figure of the live preset (``live_curves.png``)."""
    report = build_report(root, root / "report", max_probes=0)
    runs = load_runs(root)
    exps = [e for e in figures.TITLES if any(g.experiment == e for g in runs.groups)]
    figures.learning_curves(runs, root / "report", experiments=exps, name="live_curves")
    return report


def readme_check(readme: Path | None, report_dir: Path) -> str:
    """Whether the README's summary block is what the committed runs give."""
    if readme is None or not Path(readme).is_file():
        return "no README to check the summary against"
    shown = block_of(Path(readme).read_text())
    built = (report_dir / SUMMARY).read_text().strip("\n")
    if shown is None:
        return f"{readme} has no summary block to check"
    if shown == built:
        return f"{readme}'s table and verdicts are what these runs give (checked)"
    return (
        f"{readme}'s summary DIFFERS from what these runs give: "
        f"`betrans report {_results_of(report_dir)} --out {report_dir} --readme {readme}` "
        "rewrites it"
    )


def _results_of(report_dir: Path) -> Path:
    """The runs a report folder was built from (its report.md's "Runs root")."""
    for line in (report_dir / "report.md").read_text().splitlines():
        if line.startswith("Runs root: `"):
            return Path(line.removeprefix("Runs root: `").rstrip("`"))
    return report_dir.parent


def _final_rows(root: Path) -> list[str]:
    """Markdown rows of the live runs: method, each seed's final hit rate, their mean."""
    runs = load_runs(root)
    rows = ["| method | seeds | final hit rate per seed | mean |", "|---|---|---|---|"]
    for g in runs.groups:
        finals = ", ".join(f"{f:.3f}" for f in g.finals)
        rows.append(f"| {g.name} | {len(g.runs)} | {finals} | {np.mean(g.finals):.3f} |")
    return rows


def write_overview(
    job: MainJob, paper_dir: Path, live: Path, check: str, left: float, total: float, grid: Any
) -> Path:
    """OUT/README.md: what the main job measured and where its figures are."""
    rel = lambda p: os.path.relpath(p, job.out)  # noqa: E731
    when = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    phases = "; ".join(f"{p.name} {p.seconds:.0f} s ({p.cpu:.0f} CPU s)" for p in job.phases)
    what = (
        "the quick grid (every experiment and method, 2 seeds)"
        if job.quick_grid
        else f"BeTrans, SAC and the Oracle on `{PRESET}`, {job.seeds} seeds"
    )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines = [
        "# The main job",
        "",
        f"betrans {__version__}, {when}, {os.cpu_count()} CPUs, load average {load:.1f} at "
        f"the end: {total / 60:.1f} min in all ({phases}; estimated {left / 60:.1f} min "
        "after the first step).",
        "",
        f"## 1. The committed 10-seed results (`{job.results}`, rebuilt)",
        "",
        check + ".",
        "",
        (paper_dir / SUMMARY).read_text().strip() if job.rebuilt else "",
        "",
        f"Every claim, with its measurements: [{rel(paper_dir / 'report.md')}]"
        f"({rel(paper_dir / 'report.md')}); the four-panel learning curves: "
        f"[{rel(paper_dir / 'learning_curves.png')}]({rel(paper_dir / 'learning_curves.png')}).",
        "",
        f"## 2. Trained here: {what}",
        "",
        f"{grid.counts().get('done', 0)} runs trained, {grid.counts().get('skipped', 0)} "
        f"already done, {len(grid.failed)} failed. Final held-out hit rate:",
        "",
        *_final_rows(live),
        "",
        "A few seeds of 10k env steps (the paper's runs: 200k) on a small co-pass (N=2, K=9, "
        "3 passes): this shows the question (how much of the gap between SAC, which cannot "
        "know its partner, and the Oracle, which is told the target, does BeTrans close?), "
        "not its answer; the 10-seed results above are that.",
        "",
    ]
    shown = live / "report"
    for name, what_it_is in (
        ("live_curves.png", "learning curves (mean over seeds, standard-error ribbon)"),
        ("traces.png", "the ball's traces, an untrained against the trained BeTrans"),
        ("snapshots.png", "four snapshots of one pass of the trained BeTrans"),
    ):
        if (shown / name).exists():
            lines += [f"- {what_it_is}: ![{name}]({rel(shown / name)})"]
    lines += [
        f"- the report of these runs: [{rel(shown / 'report.md')}]({rel(shown / 'report.md')})",
        "",
        "## Next",
        "",
        "- `betrans main-job --quick-grid`: the whole quick grid (every experiment and method, "
        "2 seeds; ~15-30 min on 2 cores): the pipeline, not the paper's verdicts.",
        "- `betrans reproduce --profile paper --experiments changing`: one experiment of "
        "`results/paper` anew (10 seeds, hours on 2 cores; docs/reproduce.md).",
        f"- `betrans probe {live}/{PRESET}/default/{PRESET}-betrans-s0`: what that "
        "robot's latent knows of the human's next target (~15 s a run).",
        "- `betrans play --robot pretrained:betrans-changing`: play the human yourself.",
    ]
    path = job.out / "README.md"
    path.write_text("\n".join(lines) + "\n")
    return path
