"""The reproduction report: report.md beside the figures, one verdict per claim."""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from betrans import __version__, provenance
from betrans import methods as registry
from betrans.analysis import figures as plots
from betrans.analysis import probe, stats, summary, transfer
from betrans.analysis.claims import CLAIMS, MIN_SEEDS, Claim, evaluate_claims
from betrans.analysis.measures import (
    LATE,
    OPTIMUM,
    RISING,
    TOL,
    WINDOW,
    Interval,
    Measures,
    describe_variant,
)
from betrans.analysis.robot_figures import robot_figures
from betrans.analysis.runs import MAIN_EXPERIMENTS, Group, RunSet, load_runs
from betrans.partners import describe
from betrans.rundir import RunFolderError, atomic_write_bytes, atomic_write_text, read_json

DEFINITIONS = f"""\
- **Score**: held-out hit rate = return / passes (1 = every pass intercepted), per
  evaluation the mean over the held-out episodes. **Final score** of a seed: its hit rate
  at the last evaluation.
- **Intervals**: {stats.CONFIDENCE:.0%} percentile bootstrap intervals, seeds as runs,
  resampled with replacement within each task (experiment); stratified across tasks for
  aggregates (rliable's definition, computed with numpy/scipy). Groups that are compared are
  resampled independently.
- **IQM**: interquartile mean, `scipy.stats.trim_mean(x, 0.25)` over seeds (and tasks).
- **The optimum**: the game's maximum, every pass intercepted (hit rate {OPTIMUM:.0f}); the
  optimum band is (1 - {TOL:.2f}) x {OPTIMUM:.0f} and up.
- **Oracle's final**: mean over seeds of the Oracle's last-evaluation hit rate in the same
  experiment and variant (else another experiment with the same N, K and env settings),
  shown beside the optimum. Where it is itself below the optimum band, the runs were too
  short to tell: "reaches" is then unclear.
- **Reaches the optimum**: yes when the whole interval of the final IQM is in the optimum
  band, no when the whole interval is below it, unclear otherwise.
- **Time to converge**: first env step from which the trailing moving average (over
  {WINDOW} evaluations) of the seed-mean hit-rate curve stays in the optimum band until the
  end of training; "not reached" if it never does. Interval: bootstrap over seeds (resample,
  recompute the mean curve and its time).
- **Late gain**: how much the seed-mean curve rose over the last {LATE:.0%} of the budget
  (its mean over the evaluations there minus its mean over the {LATE:.0%} before), with a
  bootstrap interval over seeds. **Still rising**: that whole interval above {RISING:.2f}.
  A group still rising that has not reached the optimum band is "unclear", not "no": its
  budget was too short to say it never converges.
- **Sooner**: A converges sooner than B when A's time is smaller in at least
  {(1 + stats.CONFIDENCE) / 2:.1%} of the independent bootstrap resamples.
- **Probability of improvement** P(X > Y): chance that a random seed of X has a higher
  final score than a random seed of Y, ties 1/2, averaged over tasks.
- **Verdicts**: inconclusive (n seeds) if any group a claim uses has fewer than
  {MIN_SEEDS} seeds; else does not hold if any part of a claim is contradicted by its
  interval; else inconclusive (runs missing) if any part lacks runs; else inconclusive if any
  interval does not decide; else holds. A claim with a target figure (claims 5 and 7) holds
  only with its point estimate inside the stated band and its interval excluding 0; an
  interval that merely overlaps the band is inconclusive.
"""


#: the summary beside report.md: the final-score table and one line per claim
SUMMARY = "summary.md"


def _partner_of(train: dict) -> str:
    """How the report names a run's partner: ``biased`` (the paper's simulated human) or
    the partner's name, with its options."""
    options = train.get("partner_options") or {}
    options = {k: v for k, v in options.items() if not isinstance(v, dict | list)}
    return describe(str(train.get("partner", "biased")), options)


def _header(runs: RunSet) -> list[str]:
    n_runs = len(runs.runs)
    seeds = [len(g.runs) for g in runs.groups]
    budgets = sorted({r.steps for r in runs.runs})
    built = datetime.now(UTC).strftime("%Y-%m-%d %H:%M")
    commit = provenance.IMPORTED_COMMIT  # the code building this report
    lines = [
        "# BeTrans reproduction report",
        "",
        f"Runs root: `{runs.root}`",
        "",
        f"Built {built} UTC by betrans {__version__} ({_commit_text(commit)}); what trained "
        'each group, when and where: "Provenance" below.',
        "",
        f"- run folders found: {n_runs + len(runs.incomplete)} "
        f"({n_runs} complete, {len(runs.incomplete)} incomplete, invalid or duplicate and not "
        "analysed)",
        f"- groups (experiment x variant x method): {len(runs.groups)}",
    ]
    if seeds:
        lines.append(f"- seeds per group: {min(seeds)} to {max(seeds)}")
        lines.append(f"- training budgets (env steps): {', '.join(f'{b:,}' for b in budgets)}")
    who: dict[str, int] = {}
    for r in runs.runs:
        name = _partner_of(r.train)
        who[name] = who.get(name, 0) + 1
    if who:
        shown = ", ".join(f"{name} ({n} runs)" for name, n in sorted(who.items()))
        lines.append(f"- partners (who played the human): {shown}")
    experiments = sorted({g.experiment for g in runs.groups})
    lines.append(f"- experiments present: {', '.join(experiments) if experiments else 'none'}")
    if runs.incomplete:
        lines += ["", "Run folders not analysed (unfinished, unreadable, failing a check, copies):"]
        lines.append("")
        shown = runs.incomplete[:50]
        for p in shown:
            why = runs.problems.get(p, "no DONE marker (or files missing)")
            lines.append(f"- `{p.relative_to(runs.root) if p != runs.root else p}`: {why}")
        if len(runs.incomplete) > len(shown):
            lines.append(f"- ... and {len(runs.incomplete) - len(shown)} more")
    return lines


def _short(commit: str) -> str:
    """A commit as the report shows it: 7 hex digits, ``+dirty`` kept."""
    return commit[:7] + commit[40:]


def _commit_text(commit: str | None) -> str:
    return f"commit `{_short(commit)}`" if commit else "not a git checkout"


def _span(values: list[str]) -> str:
    """Distinct values in order, joined; the first and last of a sorted run of dates."""
    seen = list(dict.fromkeys(values))
    return ", ".join(seen) if len(seen) <= 3 else f"{seen[0]} ... {seen[-1]} ({len(seen)})"


@dataclass
class MadeSummary:
    """What a set of ``made`` records says, as the provenance tables show it."""

    dates: list[str]  # the UTC dates, sorted
    commits: list[str]
    machines: list[str]
    load: str  # the 1-min load's range, "-" where none was recorded
    commands: list[str]  # in order of first appearance


def summarise_made(made: list[dict]) -> MadeSummary:
    """The dates, commits, machines, load and commands of ``made`` records (a run's DONE
    ``made``, a transfer score's)."""
    loads = [v for x in made if (v := _load(x)) is not None]
    return MadeSummary(
        dates=sorted(str(x.get("finished", ""))[:10] for x in made),
        commits=sorted({_short(str(x.get("commit") or "no checkout")) for x in made}),
        machines=sorted({_machine(x.get("machine")) for x in made}),
        load=f"{min(loads):.1f}-{max(loads):.1f}" if loads else "-",
        commands=list(dict.fromkeys(c for x in made if (c := x.get("command")))),
    )


def _provenance_table(runs: RunSet) -> list[str]:
    """Per group: the betrans version, the dates, commits and machines that trained its
    runs (their DONE's ``made``; "not recorded" for runs that finished before betrans kept
    it), the wall time per run, and the commands (listed below the table)."""
    commands: list[str] = []
    lines = [
        "| experiment | variant | method | seeds | betrans | trained (UTC) | commit | machine "
        "| load | wall per run (s, median) | command |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for g in runs.groups:
        made = [r.made for r in g.runs if r.made]
        if made:
            m = summarise_made(made)
            dates, commits, machines, load = m.dates, m.commits, m.machines, m.load
            for c in m.commands:
                if c not in commands:
                    commands.append(c)
            cmd = " ".join(f"[{commands.index(c) + 1}]" for c in m.commands) or "-"
            if len(made) < len(g.runs):
                dates.append(f"not recorded for {len(g.runs) - len(made)}")
        else:
            dates, commits, machines, load, cmd = ["not recorded"], ["-"], ["-"], "-", "-"
        walls = [r.wall_s for r in g.runs if r.wall_s is not None]
        wall = f"{float(np.median(walls)):.0f}" if walls else "-"
        lines.append(
            f"| {g.experiment} | {describe_variant(g.variant)} | {g.label} | {len(g.runs)} "
            f"| {_versions(g)} | {_span(dates)} | {', '.join(commits)} "
            f"| {'; '.join(machines)} | {load} | {wall} | {cmd} |"
        )
    if commands:
        lines += ["", "Commands:", ""]
        lines += [f"{i}. `{c}`" for i, c in enumerate(commands, 1)]
    return lines


def _version_key(v: str) -> tuple:
    parts = v.split(".")
    return tuple(int(p) if p.isdigit() else -1 for p in parts)


def _load(made: dict) -> float | None:
    m = made.get("machine")
    v = m.get("load_1min") if isinstance(m, dict) else None
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def _machine(m: Any) -> str:
    if not isinstance(m, dict):
        return "-"
    isa = m.get("isa") or []
    extra = f" ({', '.join(isa)})" if isa else ""
    return f"{m.get('cpu', '?')}{extra}, {m.get('cores', '?')} cores"


@dataclass
class Earlier:
    """Runs of the same cells measured before (``betrans report --before``): what the report
    sets beside its own, claim by claim and group by group."""

    runs: RunSet
    measures: Measures
    claims: list[Claim]


def _group_key(g: Group) -> tuple:
    return (g.experiment, g.variant, g.method, g.variant_label)


def _earlier_section(runs: RunSet, m: Measures, claims: list[Claim], e: Earlier) -> list[str]:
    """The verdicts then and now, and every group's final IQM then and now (groups both
    hold); the groups only the earlier runs hold are named."""
    root = summary.shown_root(e.runs.root)
    then = {c.number: c.verdict for c in e.claims}
    lines = [
        f"The earlier runs of these cells are kept in `{root}/` ({len(e.runs.runs)} complete "
        f"runs, trained by betrans {summary.versions(e.runs)}). The verdicts there and here, "
        "by the same rules:",
        "",
        "| claim | earlier | now |",
        "|---|---|---|",
    ]
    lines += [
        f"| {c.number}. {c.title} | {then.get(c.number, '-')} | {c.verdict} |" for c in claims
    ]
    lines += [
        "",
        "Final held-out hit rate, IQM over seeds [95% CI], of every group both hold (the "
        "change: now less earlier, in IQM):",
        "",
        "| experiment | variant | method | earlier: seeds, betrans | earlier | now: seeds, "
        "betrans | now | change |",
        "|---|---|---|---|---|---|---|---|",
    ]
    before = {_group_key(g): g for g in e.runs.groups}
    for g in runs.groups:
        old = before.get(_group_key(g))
        if old is None:
            continue
        a, b = e.measures.final(old), m.final(g)
        lines.append(
            f"| {g.experiment} | {describe_variant(g.variant)} | {g.label} "
            f"| {len(old.runs)}, {_versions(old)} | {a.fmt()} | {len(g.runs)}, {_versions(g)} "
            f"| {b.fmt()} | {b.point - a.point:+.3f} |"
        )
    now = {_group_key(g) for g in runs.groups}
    only = [g for g in e.runs.groups if _group_key(g) not in now]
    if only:
        lines += ["", f"Groups only the earlier runs hold ({len(only)}, not measured here):", ""]
        lines += [
            f"- {g.experiment}, {describe_variant(g.variant)}, {g.label}: {len(g.runs)} seeds, "
            f"betrans {_versions(g)}"
            for g in only
        ]
    return lines


def _versions(g: Group) -> str:
    return ", ".join(sorted({r.version or "?" for r in g.runs}, key=_version_key))


NOTE_HEADING = re.compile(r"## Claim (\d+)")  # a note's heading in a --notes file


def read_notes(path: Path | str) -> dict[int, str]:
    """The hand-written notes of ``betrans report --notes``: a markdown file whose
    ``## Claim N`` sections each hold the note set under claim N's verdict (what changed
    beside the earlier runs, and why). Text before the first such heading is the file's
    own preface and is left out."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ValueError(f"--notes: no such file: {path}") from None
    except OSError as err:
        raise ValueError(f"--notes: cannot read {path} ({err.strerror or err})") from None
    known = set(range(1, len(CLAIMS) + 1))  # the claims are numbered in their order
    notes: dict[int, list[str]] = {}
    current = None
    for line in text.splitlines():
        if line.startswith("## "):
            head = NOTE_HEADING.fullmatch(line.strip())
            if head is None:
                raise ValueError(
                    f"--notes: {path}: the heading {line.strip()!r} is not '## Claim N' "
                    f"(N one of {sorted(known)})"
                )
            current = int(head.group(1))
            if current not in known or current in notes:
                why = "given twice" if current in notes else f"not a claim ({sorted(known)})"
                raise ValueError(f"--notes: {path}: '## Claim {current}': {why}")
            notes[current] = []
        elif current is not None:
            notes[current].append(line)
    return {n: " ".join(" ".join(ls).split()) for n, ls in notes.items() if "".join(ls).strip()}


def _claim_section(c: Claim, note: str | None = None) -> list[str]:
    lines = [
        f"### Claim {c.number}: {c.title}",
        "",
        f"> {c.quote}",
        "",
        f"Measured: {c.definition}",
        "",
    ]
    lines += [f"- {m}" for m in c.measured] or ["- nothing measurable"]
    lines += ["", f"**Verdict (claim {c.number}): {c.verdict}**", ""]
    if note:
        lines += [f"What changed, and why: {note}", ""]
    if c.limits and c.verdict != "holds":
        lines += [
            "What limits it (the budget: the Oracle is below the optimum too, or the curve "
            "still rises; the method: it has flattened short of what the claim says; the "
            "seeds: an interval that 10 seeds leave undecided):",
            "",
        ]
        lines += [f"- {x}" for x in c.limits] + [""]
    return lines


def _final_table(runs: RunSet, m: Measures) -> list[str]:
    lines = [
        "| experiment | variant | method | seeds | final IQM [95% CI] | mean ± SE "
        "| reaches optimum | time to converge [95% CI] (env steps) | late gain [95% CI] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for g in runs.groups:
        mean, se = m.final_mean_se(g)
        lines.append(
            f"| {g.experiment} | {describe_variant(g.variant)} | {g.label} | {len(g.runs)} "
            f"| {m.final(g).fmt()} | {mean:.3f} ± {se:.3f} | {m.reaches(g)} "
            f"| {m.time(g).fmt(steps=True)} | {m.late_gain(g).fmt()}"
            f"{' (still rising)' if m.still_rising(g) else ''} |"
        )
    return lines


def _improvement_table(runs: RunSet, m: Measures) -> list[str]:
    # every other method: the Oracle and the baselines, then any other method with runs
    proposed = registry.playing("proposed")
    compared = {*registry.with_role("oracle", "baseline"), *runs.methods}
    others = [k for k in registry.ordered(compared) if k != proposed]
    lines = [
        "P(BeTrans > other method) on final scores, 95% stratified bootstrap interval; the last "
        "row pools the experiments where both have runs (tasks as strata).",
        "",
        "| experiment | " + " | ".join(f"vs {k}" for k in others) + " |",
        "|---|" + "---|" * len(others),
    ]
    for e in (*MAIN_EXPERIMENTS, "all"):
        cells = []
        for k in others:
            exps = MAIN_EXPERIMENTS if e == "all" else (e,)
            pairs = [
                (b.finals, o.finals)
                for x in exps
                if (b := runs.group(x, proposed)) and (o := runs.group(x, k))
            ]
            if not pairs:
                cells.append("no runs")
                continue
            xs, ys = [p[0] for p in pairs], [p[1] for p in pairs]
            ci = Interval(*stats.probability_of_improvement_ci(xs, ys, reps=m.reps, seed=m.seed))
            cells.append(ci.fmt(2) + (f" ({len(pairs)} tasks)" if e == "all" else ""))
        lines.append(f"| {e} | " + " | ".join(cells) + " |")
    return lines


def write_report(
    runs: RunSet,
    m: Measures,
    out_dir: Path,
    figs: dict[str, list[Path]] | None,
    probe_lines: list[str] | None = None,
    earlier: Earlier | None = None,
    notes: dict[int, str] | None = None,
    transfer_lines: list[str] | None = None,
) -> Path:
    """Write report.md (and the summary) from the measures; ``figs``: the figures written,
    by name, or None where they were left out; ``earlier``: runs of the same cells measured
    before, set beside these; ``notes``: a hand-written note per claim number
    (``read_notes``); ``transfer_lines``: the transfer section (``transfer_section``)."""
    claims = evaluate_claims(m)
    notes = notes or {}
    lines = _header(runs)
    lines += ["", "## Definitions", "", DEFINITIONS]
    lines += ["## Claims of the paper's Analysis section", ""]
    lines += ["| claim | verdict |", "|---|---|"]
    lines += [f"| {c.number}. {c.title} | {c.verdict} |" for c in claims]
    lines.append("")
    for c in claims:
        lines += _claim_section(c, notes.get(c.number))
    lines += ["## Final scores", ""]
    lines += _final_table(runs, m) if runs.groups else ["No complete runs."]
    lines += ["", "## Probability of improvement", ""]
    lines += _improvement_table(runs, m)
    if earlier is not None:
        lines += ["", "## Against the earlier runs", ""]
        lines += _earlier_section(runs, m, claims, earlier)
    lines += ["", "## Provenance: what trained each group", ""]
    lines += _provenance_table(runs) if runs.groups else ["No complete runs."]
    if probe_lines is not None:
        lines += ["", "## What each latent knows (probes of the next target)", ""]
        lines += probe_lines
    if transfer_lines is not None:
        lines += ["", "## Zero-shot transfer: the robots with partners they were not trained with"]
        lines += ["", *transfer_lines]
    lines += ["", "## Figures", ""]
    if figs is None:
        lines += ["Left out (`betrans report --no-figures`)."]
    for name, paths in (figs or {}).items():
        png, svg = (p.name for p in paths)
        lines += [f"### {name}", "", f"![{name}]({png}) ([svg]({svg}))", ""]
    path = out_dir / "report.md"
    atomic_write_text(path, "\n".join(lines).rstrip() + "\n")
    block = summary.summary_lines(runs, m, claims)
    if earlier is not None:
        block += ["", summary.earlier_line(earlier.runs, earlier.claims)]
    atomic_write_text(out_dir / SUMMARY, "\n".join(block) + "\n")
    return path


def _probe_section(
    runs: RunSet,
    out_dir: Path,
    max_probes: int | None,
    figure: bool = True,
    humans: int | None = None,
) -> tuple:
    """The probe table's lines (with how to read it) and the probe figure's paths (none
    without ``figure``), from the probes on ``humans`` held-out humans (default
    ``probe.HUMANS``)."""
    humans = probe.HUMANS if humans is None else humans
    results, notes = probe.probe_runs(runs, max_new=max_probes, humans=humans)
    text = PROBE_TEXT.format(humans=humans, episodes=probe.EPISODES)
    lines = [text, ""] + probe.probe_table(runs, results)
    lead = probe.lead_table(runs, results)
    if lead:
        lines += ["", LEAD_TEXT, "", *lead]
    if notes:
        lines += ["", "Runs not probed:", ""] + [f"- {n}" for n in notes]
    return lines, probe.probe_figure(runs, results, out_dir) if figure else []


LEAD_TEXT = """\
Does a seed's hit rate go with what its latent knows? Per method with at least five probed
seeds: its mean final hit rate less SAC's (same experiment and game; for a grid without SAC,
such as a control, SAC of the experiment named, same game and budget), and over its seeds
Spearman's rank correlation of the final hit rate with the trained gain in `start` and in
`miss`, with a 95% bootstrap interval (the seeds' pairs resampled). An interval above 0: the
seeds whose latent knows more of the human hit more."""

PROBE_TEXT = f"""\
Does the latent add knowledge of the human's next target (the target of the next arrival
still ahead) beyond what the state shows? On held-out humans ({{humans}} humans x
{{episodes}} episodes, played by the trained greedy robot), per phase, one MLP probe
({probe.HIDDEN} ReLU units, whitened inputs) is fit on half of the sessions and scored on the
other half for each input: the observation s alone (**[s]**, its accuracy shown), s with the
trained latent v, s with the same method's encoder as initialised from the run's seed (fed
the identical history), and s with the one-hot target of the previous pass (the rule "the
previous pass's target", given to the same probe). **gain**: accuracy of [s, x] minus that of
[s]. A latent that knows more of the human than the state has a **trained gain** above its
**untrained gain** (a random encoder of the history carries some of it too), and one that
anticipates as well as the rule reaches the **previous gain**. The Oracle's latent (the
one-hot target) is the maximal gain, 1 - [s]. **start**: the steps before the episode's
first serve, where the state shows nothing of the target in every preset; **miss**: the
human holds a new ball after a miss; **return** (the ball flies back) and **hit** (the step
before the human's hit): in the fixed, noisy and long-history presets the ball's row shows
the target after a hit, so the state decodes it there and a gain is near 0.
**clock**: the episode's step decoded from v by the same MLP (the majority class as
chance): a latent that is mostly a clock decodes it and gains nothing. Means over seeds;
'-' where a probe.json lacks a value (too few steps in a phase, or an older probe); every
probe of every run (linear and kNN probes of v alone included) in its run folder's
probe.json (docs/analysis.md)."""


TRANSFER_TEXT = """\
Every robot, trained with the partner of its run (the paper's human), plays held-out humans of
each partner below without further training (`betrans benchmark`, the greedy policy exactly as
`betrans evaluate --partner` plays it): a cell is the IQM over the seeds of the final held-out
hit rate [95% bootstrap CI over seeds]. **own**: the partner it trained with; `biased
KEY=VALUE`: the paper's human with that setting changed; `lagged-follower`, `alternator`,
`miss-seeker`: scripted partners whose next target depends on the history in other ways;
`replay dataset=NAME`: the actions of a recorded dataset played back (`betrans partners`
describes each)."""


def transfer_section(folder: Path | str) -> list[str]:
    """The transfer tables below ``folder`` (each ``transfer.json`` that ``betrans
    benchmark --out`` wrote), each with what scored it: the dates, commits, machines, load
    and commands of its scores' ``made`` records."""
    folder = Path(folder)
    found = sorted(folder.rglob(transfer.TABLE_JSON))
    if not found:
        return [f"No {transfer.TABLE_JSON} below `{folder}` (`betrans benchmark ... --out DIR`)."]
    lines = [TRANSFER_TEXT]
    for path in found:
        doc = read_json(path)
        if not isinstance(doc.get("robots"), dict) or not isinstance(doc.get("scores"), dict):
            raise RunFolderError(f"{path} is not a transfer table of `betrans benchmark`")
        doc["table"] = transfer.table(doc)
        scores = doc["scores"]
        used = [  # the scores of the table's robots, and the zero-shot ones of its gains
            scores[k]
            for r in doc["robots"].values()
            for k in [*r["keys"], *r.get("zero_keys", [])]
            if k in scores
        ]
        made = [x["made"] for x in used if isinstance(x, dict) and isinstance(x.get("made"), dict)]
        shown = summary.shown_root(path.parent)
        size = f"{len(doc['robots'])} robots x {len(doc['partners'])} partners"
        lines += ["", f"### `{shown}/`", ""]
        adapt = (doc.get("settings") or {}).get("adapt")
        if adapt:
            lines += [
                f"Adapted: each robot first trained on for {adapt} env steps with each partner "
                f"(`betrans benchmark --adapt {adapt}`: from its checkpoint, a new replay "
                "buffer, no pre-training), then scored; `own`: as many more steps with its "
                "own partner.",
                "",
            ]
        if made:
            w = summarise_made(made)
            unrecorded = len(used) - len(made)
            lines.append(
                f"{size}; scored {_span(w.dates)} UTC by commit "
                f"{', '.join(f'`{c}`' for c in w.commits)} on "
                f"{'; '.join(w.machines)} (load {w.load})"
                + (f"; {unrecorded} of {len(used)} scores without a record" if unrecorded else "")
                + "".join(f"; `{c}`" for c in w.commands)
            )
        else:
            lines.append(f"{size}; when and where they were scored is not recorded")
        lines += ["", transfer.format_table(doc)]
    return lines


def build_report(
    runs_root: Path | str,
    out_dir: Path | str,
    reps: int = stats.REPS,
    seed: int = 0,
    max_probes: int | None = None,
    figures: bool = True,
    before: Path | str | None = None,
    probe_humans: int | None = None,
    doc: Path | str | None = None,
    notes: Path | str | None = None,
    transfer_root: Path | str | None = None,
) -> Path:
    """Load the complete runs below ``runs_root``; write the figures (PNG + SVG) and
    ``report.md`` into ``out_dir``; return the report's path.

    ``reps`` bootstrap resamples (seeded by ``seed``) back every interval. Every complete
    run of a latent method with a checkpoint is probed (``betrans.analysis.probe``; its
    probe.json reused while fresh); ``max_probes`` caps the runs probed anew (0: none).
    ``figures=False``: the tables and verdicts only (no figure drawn, no robot played for
    the snapshots; seconds sooner). ``before``: the root of earlier runs of the same cells
    (say, those of an older version), whose verdicts and final scores the report sets beside
    these (nothing of them is probed or drawn). ``probe_humans``: the probes on that many
    held-out humans (``probe.probe_path``; default ``probe.HUMANS``), e.g. 512 where 128
    resolve a gain too coarsely. ``doc``: also write the report there, its figures' PNGs
    beside it (``write_doc``), e.g. ``docs/results.md``. ``notes``: a markdown file of a
    hand-written note per claim (``read_notes``), set under its verdict. ``transfer_root``:
    a folder holding transfer tables (``betrans benchmark --out``), shown as a section.
    """
    claim_notes = read_notes(notes) if notes is not None else None
    transfer_lines = transfer_section(transfer_root) if transfer_root is not None else None
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = load_runs(runs_root)
    for path, why in runs.problems.items():  # the report lists them too
        print(f"betrans report: left out {path}: {why}", file=sys.stderr)
    m = Measures(runs, reps=reps, seed=seed)
    figs = None
    if figures:
        with np.errstate(divide="ignore", invalid="ignore"):
            figs = plots.all_figures(runs, m, out_dir)
        figs.update(robot_figures(runs, out_dir))
    probe_lines, probe_paths = _probe_section(
        runs, out_dir, max_probes, figure=figures, humans=probe_humans
    )
    if probe_paths and figs is not None:
        figs["probe"] = probe_paths
    earlier = None
    if before is not None:
        old = load_runs(before)
        for path, why in old.problems.items():
            print(f"betrans report: left out {path}: {why}", file=sys.stderr)
        old_m = Measures(old, reps=reps, seed=seed)
        earlier = Earlier(old, old_m, evaluate_claims(old_m))
    path = write_report(runs, m, out_dir, figs, probe_lines, earlier, claim_notes, transfer_lines)
    if doc is not None:
        write_doc(path, Path(doc), figs or {})
    return path


def write_doc(report: Path, doc: Path, figs: dict[str, list[Path]]) -> Path:
    """The report as a document elsewhere (``doc``, e.g. docs/results.md): its text, with
    each figure's PNG copied to ``<doc's folder>/figures/<doc's stem>-<name>.png`` and linked
    from there (the SVGs stay beside report.md)."""
    text = report.read_text()
    folder = doc.parent / "figures"
    if figs:
        folder.mkdir(parents=True, exist_ok=True)
    for name, paths in figs.items():
        png, svg = paths
        target = folder / f"{doc.stem}-{png.name}"
        atomic_write_bytes(target, png.read_bytes())
        text = text.replace(
            f"![{name}]({png.name}) ([svg]({svg.name}))",
            f"![{name}]({target.relative_to(doc.parent).as_posix()})",
        )
    atomic_write_text(doc, text)
    return doc
