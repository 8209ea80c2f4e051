"""The report's summary: one table of final IQM [95% CI] per experiment and method, and the
verdict of each claim in one line (``summary.md`` beside ``report.md``).

The summary is the block a README shows between ``BEGIN`` and ``END``: ``splice`` puts it
there (``betrans report RUNS --readme README.md``) and ``block_of`` reads it back, so that a
README's numbers can be checked against what the runs give (``betrans main-job`` does).
"""

from __future__ import annotations

from pathlib import Path

from betrans import methods as registry
from betrans.analysis.claims import Claim
from betrans.analysis.measures import Measures
from betrans.analysis.runs import MAIN_EXPERIMENTS, RunSet

BEGIN = "<!-- begin: betrans report summary (generated; do not edit) -->"
END = "<!-- end: betrans report summary -->"


def shown_root(root: Path) -> str:
    """``root`` as the summary names it: relative to the current folder when below it."""
    try:
        return Path(root).resolve().relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return Path(root).as_posix()


def _row_names(runs: RunSet) -> dict[tuple, str]:
    """(experiment, variant) -> the row's name: the experiment, with the swept value where
    it has several variants (``sweep-targets K=5``)."""
    variants: dict[str, list] = {}
    for g in runs.groups:
        variants.setdefault(g.experiment, [])
        if g.variant not in variants[g.experiment]:
            variants[g.experiment].append(g.variant)
    names = {}
    for exp, vs in variants.items():
        for v in vs:
            if len(vs) == 1:
                names[exp, v] = exp
                continue
            p, first = dict(v), dict(vs[0])
            differ = [k for k in p if any(dict(o).get(k) != p[k] for o in vs)] or list(first)
            short = {"travel_steps": "N", "n_targets": "K"}
            names[exp, v] = f"{exp} " + ", ".join(f"{short.get(k, k)}={p[k]}" for k in differ)
    return names


def final_table(runs: RunSet, m: Measures) -> list[str]:
    """Markdown: a row per experiment (and swept value), a column per method, each cell the
    final held-out hit rate's IQM over seeds [95% bootstrap interval]; the seeds per cell
    in the row's last column ('-' where the method has no runs)."""
    if not runs.groups:
        return ["No complete runs."]
    rows = _row_names(runs)
    columns = registry.ordered(g.method for g in runs.groups)
    titles = [registry.find(k).title if registry.find(k) else k for k in columns]
    lines = [
        "| experiment | " + " | ".join(titles) + " | seeds |",
        "|---|" + "---|" * (len(columns) + 1),
    ]
    main = {e: i for i, e in enumerate(MAIN_EXPERIMENTS)}
    order = sorted(rows, key=lambda row: (main.get(row[0], len(main)), row[0]))
    for exp, variant in order:
        name = rows[exp, variant]
        cells, seeds = [], set()
        groups = [g for g in runs.groups if (g.experiment, g.variant) == (exp, variant)]
        for k in columns:
            gs = [g for g in groups if g.method == k]
            if not gs:
                cells.append("-")
                continue
            cells.append(
                "; ".join(
                    m.final(g).fmt()
                    + ("" if g.name == registry.find(k).title else f" ({g.variant_label})")
                    for g in gs
                )
            )
            seeds.update(len(g.runs) for g in gs)
        lo, hi = min(seeds), max(seeds)
        counts = str(lo) if lo == hi else f"{lo}-{hi}"
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {counts} |")
    return lines


def verdict_lines(claims: list[Claim]) -> list[str]:
    """One line per claim: its number, title and verdict."""
    return [f"- Claim {c.number}, {c.title.lower()}: **{c.verdict}**" for c in claims]


def versions(runs: RunSet) -> str:
    """The betrans versions that trained the runs, as their config.json records them
    (``Run.version``), with how many runs each: ``0.4.0 (110 runs), 0.5.0 (280 runs)``."""
    counts: dict[str, int] = {}
    for r in runs.runs:
        v = r.version or "unknown"
        counts[v] = counts.get(v, 0) + 1
    return ", ".join(f"{v} ({n} runs)" for v, n in sorted(counts.items()))


def summary_lines(runs: RunSet, m: Measures, claims: list[Claim]) -> list[str]:
    """The summary block's lines (without the markers)."""
    budgets = sorted({r.steps for r in runs.runs})
    shown = ", ".join(f"{b:,}" for b in budgets) or "none"
    return [
        f"Final held-out hit rate (1 = every pass intercepted), IQM over seeds [95% bootstrap "
        f"interval], from {len(runs.runs)} complete runs below `{shown_root(runs.root)}/` "
        f"(training budgets: {shown} env steps; trained by betrans {versions(runs)}):",
        "",
        *final_table(runs, m),
        "",
        "The paper's claims, measured on these runs (`report.md` says how):",
        "",
        *verdict_lines(claims),
    ]


def earlier_line(runs: RunSet, claims: list[Claim]) -> str:
    """The summary's line on the earlier runs of the same cells (``betrans report
    --before``): where they are, which versions trained them, their verdicts."""
    said = "; ".join(f"{c.number} {c.verdict}" for c in claims)
    return (
        f"Earlier runs of these cells, trained by betrans {versions(runs)}, are kept in "
        f"`{shown_root(runs.root)}/`; their verdicts, claim by claim: {said} (`report.md`, "
        '"Against the earlier runs").'
    )


def splice(text: str, block: str) -> str:
    """``text`` with what lies between its ``BEGIN`` and ``END`` lines replaced by
    ``block`` (ValueError when the markers are missing or out of order)."""
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        raise ValueError(f"no summary markers: a line {BEGIN!r} then a line {END!r}")
    return text[: start + len(BEGIN)] + "\n" + block.strip("\n") + "\n" + text[end:]


def block_of(text: str) -> str | None:
    """What lies between the markers of ``text`` (None without them)."""
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        return None
    return text[start + len(BEGIN) : end].strip("\n")


def write_readme(readme: Path | str, block: str) -> bool:
    """Put ``block`` between the markers of ``readme``; True if the file changed."""
    path = Path(readme)
    old = path.read_text()
    new = splice(old, block)
    if new != old:
        path.write_text(new)
    return new != old
