"""Find run folders below a root, load the complete ones and group seeds together.

A run folder is any folder holding ``config.json`` (see ``betrans.rundir``). It is complete
when ``DONE``, ``metrics.csv`` and ``returns.npz`` are all there, readable, are the files
the run finished with (the digest in ``DONE``: ``rundir.check_digest``), and agree with
each other (``check_results``); others are listed as incomplete (with the reason when a file
is garbled or a check fails) and never analysed, and so is a second copy of a run (the same
``train`` config). Scores are normalised hit rates: return / passes.
"""

from __future__ import annotations

import csv
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from betrans import methods as registry
from betrans.envs.config import PRESETS
from betrans.experiments.presets import MAIN_EXPERIMENTS  # noqa: F401 (the four panels)
from betrans.rundir import (
    CONFIG,
    DONE,
    MADE,
    METRICS,
    RETURNS,
    check_digest,
    config_key,
    read_config,
    read_done,
)

Variant = tuple[tuple[str, Any], ...]


@dataclass
class Run:
    """One complete run: its settings and its held-out hit rate at every evaluation."""

    path: Path
    experiment: str
    method: str
    #: the value of its method's label option (betrans: kind); None if the method has none
    variant_label: Any
    seed: int
    variant: Variant  # environment settings: preset, travel_steps, n_targets, env overrides
    passes: int
    steps: int  # training budget in env steps
    env_step: np.ndarray  # (E,)
    returns: np.ndarray  # (E, episodes) held-out returns
    #: its config.json "train" dict (two runs with the same one are copies of one run)
    train: dict[str, Any] = field(default_factory=dict, repr=False)
    #: the betrans version its config.json names (None in one that names none)
    version: str | None = None
    #: its DONE's ``made`` record: date, commit, command, machine (``betrans.provenance``;
    #: None for a run that finished before betrans recorded it)
    made: dict[str, Any] | None = field(default=None, repr=False)
    #: its wall time in seconds as DONE records it (a population member: its share)
    wall_s: float | None = None

    @property
    def hit_rate(self) -> np.ndarray:
        """(E,) mean held-out hit rate (return / passes) at each evaluation."""
        return self.returns.mean(axis=1) / self.passes

    @property
    def final(self) -> float:
        """Hit rate at the last evaluation."""
        return float(self.hit_rate[-1])


@dataclass
class Group:
    """The seeds of one (experiment, variant, method, variant label)."""

    experiment: str
    variant: Variant
    method: str
    variant_label: Any
    runs: list[Run] = field(default_factory=list)

    @property
    def params(self) -> dict[str, Any]:
        return dict(self.variant)

    @property
    def label(self) -> str:
        if self.variant_label is None:
            return self.method
        return f"{self.method} ({self.variant_label})"

    @property
    def name(self) -> str:
        """The method as every figure names it: its title (``BeTrans``), with the variant
        label only where it is not the method's default (``BeTrans (discrete)``)."""
        m = registry.find(self.method)
        if m is None:
            return self.label
        default = m.label_of({}) if m.label is not None else None
        if self.variant_label is None or self.variant_label == default:
            return m.title
        return f"{m.title} ({self.variant_label})"

    @property
    def seeds(self) -> list[int]:
        return sorted(r.seed for r in self.runs)

    @property
    def steps(self) -> np.ndarray:
        """Evaluation env steps common to every seed."""
        common = self.runs[0].env_step
        for r in self.runs[1:]:
            common = np.intersect1d(common, r.env_step)
        return np.asarray(common)

    @property
    def curves(self) -> np.ndarray:
        """(seeds, E) hit rate of every seed at the common evaluation steps."""
        steps = self.steps
        return np.stack([r.hit_rate[np.isin(r.env_step, steps)] for r in self.runs])

    @property
    def finals(self) -> np.ndarray:
        """(seeds,) hit rate at the last common evaluation."""
        return self.curves[:, -1]


@dataclass
class RunSet:
    """What a runs root holds."""

    root: Path
    groups: list[Group]
    incomplete: list[Path]  # run folders not analysed: no DONE, unreadable, invalid, copies
    problems: dict[Path, str]  # why, for those that are not merely unfinished

    @property
    def runs(self) -> list[Run]:
        return [r for g in self.groups for r in g.runs]

    @property
    def methods(self) -> list[str]:
        """The methods that have runs, in the registry's display order."""
        return registry.ordered(g.method for g in self.groups)

    def select(self, experiment: str, method: str | None = None, label: Any = "any") -> list[Group]:
        """Groups of ``experiment`` (and ``method``, and variant ``label`` if given)."""
        out = [g for g in self.groups if g.experiment == experiment]
        if method is not None:
            out = [g for g in out if g.method == method]
        if label != "any":
            out = [g for g in out if g.variant_label == label]
        return out

    def main_variant(self, experiment: str) -> Variant | None:
        """The variant of ``experiment`` with the most runs (the only one, normally)."""
        counts: dict[Variant, int] = {}
        for g in self.select(experiment):
            counts[g.variant] = counts.get(g.variant, 0) + len(g.runs)
        return max(counts, key=lambda v: counts[v]) if counts else None

    def group(
        self, experiment: str, method: str, variant: Variant | None = None, label: Any = "any"
    ) -> Group | None:
        """The one group of ``method`` in ``experiment`` (main variant unless given)."""
        variant = variant if variant is not None else self.main_variant(experiment)
        groups = [g for g in self.select(experiment, method, label) if g.variant == variant]
        if not groups:
            return None
        return max(groups, key=lambda g: len(g.runs))


def variant_sort_key(variant: Variant) -> tuple:
    """Sort variants by their values, numbers numerically."""
    return tuple(
        (k, 0, v, "") if isinstance(v, int | float) else (k, 1, 0, str(v)) for k, v in variant
    )


def _passes(train: dict[str, Any]) -> int:
    env = train.get("env") or {}
    if env.get("passes") is not None:
        return int(env["passes"])
    return int(PRESETS.get(train.get("preset", "fixed"), {}).get("passes", 5))


def _variant(train: dict[str, Any]) -> Variant:
    env = dict(train.get("env") or {})
    # the partner's options count as the game's settings do (the human's were in env before
    # 0.3.0: drift=false names the same variant either way); a partner other than the paper's
    # human is a setting too
    options = train.get("partner_options")
    env.update(options if isinstance(options, dict) else {})
    if train.get("partner", "biased") != "biased":
        env["partner"] = train["partner"]
    env.pop("population", None)  # the human population is the same object across a grid
    items = {
        "preset": train.get("preset", "fixed"),
        "travel_steps": int(train.get("travel_steps", 5)),
        "n_targets": int(train.get("n_targets", 15)),
        **{k: v for k, v in env.items() if isinstance(v, int | float | str | bool)},
    }
    return tuple(sorted(items.items()))


#: how far DONE's and metrics.csv's eval_return may be from the mean of returns.npz
RETURN_TOL = 1e-6


def _read_metrics(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(env_step, eval_return) of every row of ``metrics.csv``; ValueError if it is garbled."""
    file = path / METRICS
    try:
        with open(file, newline="") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
            header = reader.fieldnames or []
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise ValueError(f"{file} is unreadable (not a csv file?): {err}") from None
    missing = [k for k in ("env_step", "eval_return") if k not in header]
    if missing:
        raise ValueError(f"{file} has no column {', '.join(missing)} (header: {header})")
    steps, rets = [], []
    for i, row in enumerate(rows, start=1):
        if None in row or None in row.values():  # more or fewer fields than the header
            raise ValueError(f"{file} row {i} does not match its header (truncated?)")
        try:
            steps.append(float(row["env_step"]))
            rets.append(float(row["eval_return"]))
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{file} row {i} is garbled: {type(err).__name__}: {err}") from None
    return np.asarray(steps), np.asarray(rets)


def check_results(
    path: Path, done: dict[str, Any], env_step: np.ndarray, returns: np.ndarray, passes: int
) -> None:
    """Raise ValueError unless a finished run's results are sound: every held-out return is
    finite and in [0, passes]; DONE (the final metrics row) has the last evaluation's step and
    mean return; metrics.csv has one row per evaluation of returns.npz, with the same steps
    and mean returns."""
    if not np.all(np.isfinite(env_step)):
        raise ValueError(f"{path / RETURNS}: env_step is not finite")
    bad = ~np.isfinite(returns) | (returns < 0) | (returns > passes)
    if bad.any():
        e, k = np.argwhere(bad)[0]
        raise ValueError(
            f"{path / RETURNS}: return {returns[e, k]!r} (evaluation {e}, episode {k}) is not "
            f"in [0, passes={passes}]"
        )
    means = returns.mean(axis=1)
    final = {}
    for key in ("env_step", "eval_return"):
        v = done.get(key)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"{path / DONE} has no valid {key!r} (got {v!r})")
        final[key] = float(v)
    if final["env_step"] != env_step[-1]:
        raise ValueError(
            f"{path / DONE}: env_step {final['env_step']:g} is not the last evaluation's "
            f"({env_step[-1]:g}) in {RETURNS}"
        )
    if abs(final["eval_return"] - means[-1]) > RETURN_TOL:
        raise ValueError(
            f"{path / DONE}: eval_return {final['eval_return']!r} is not the last evaluation's "
            f"mean return ({means[-1]!r}) in {RETURNS}"
        )
    m_step, m_return = _read_metrics(path)
    if len(m_step) != len(env_step):
        raise ValueError(
            f"{path / METRICS} has {len(m_step)} rows, {RETURNS} {len(env_step)} evaluations"
        )
    wrong = np.flatnonzero((m_step != env_step) | ~(np.abs(m_return - means) <= RETURN_TOL))
    if len(wrong):
        i = wrong[0]
        raise ValueError(
            f"{path / METRICS} row {i + 1} (env_step {m_step[i]:g}, eval_return {m_return[i]!r})"
            f" disagrees with {RETURNS} (env_step {env_step[i]:g}, mean return {means[i]!r})"
        )


#: the config.json ``train`` fields every run config has, and their types
REQUIRED = {"method": str, "preset": str, "seed": int, "steps": int}


def _check_train(path: Path, train: dict[str, Any]) -> None:
    for key, kind in REQUIRED.items():
        v = train.get(key)
        if isinstance(v, bool) or not isinstance(v, kind):
            got = "nothing" if key not in train else repr(v)
            raise ValueError(
                f"{path / CONFIG}: train.{key} must be a {kind.__name__}, got {got} (not the "
                "config of a betrans run)"
            )


def load_run(path: Path) -> Run:
    """Load one complete run folder (raises on a missing, malformed, edited or inconsistent
    file)."""
    doc = read_config(path, values_only=True)
    train = doc["train"]  # its partner is a name here
    done = read_done(path)
    check_digest(path, done)
    _check_train(path, train)
    method = train["method"]
    entry = registry.find(method)  # None: a method not registered here; no label then
    label = entry.label_of(train.get("latent")) if entry is not None else None
    try:
        with np.load(path / RETURNS) as z:
            env_step = np.asarray(z["env_step"], dtype=float)
            returns = np.asarray(z["returns"], dtype=float)
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise ValueError(f"{path / RETURNS} is unreadable: {type(err).__name__}: {err}") from None
    if returns.ndim != 2 or len(env_step) != len(returns) or len(env_step) == 0:
        raise ValueError(f"returns.npz: env_step {env_step.shape} vs returns {returns.shape}")
    passes = _passes(train)
    if passes < 1:
        raise ValueError(f"{path / CONFIG}: passes must be >= 1, got {passes}")
    if returns.shape[1] == 0:
        raise ValueError(f"{path / RETURNS} holds no episodes")
    check_results(path, done, env_step, returns, passes)
    return Run(
        path=path,
        experiment=train.get("experiment") or train.get("preset", "fixed"),
        method=method,
        variant_label=label,
        seed=int(train.get("seed", 0)),
        variant=_variant(train),
        passes=passes,
        steps=int(train.get("steps", env_step[-1])),
        env_step=env_step,
        returns=returns,
        train=train,
        version=None if (v := doc.get("betrans_version")) is None else str(v),
        made=made if isinstance(made := done.get(MADE), dict) else None,
        wall_s=float(w) if isinstance(w := done.get("wall_s"), int | float) else None,
    )


def _rel(path: Path, root: Path) -> str:
    try:
        return str(path.relative_to(root))
    except ValueError:
        return str(path)


def load_runs(root: Path | str) -> RunSet:
    """Every run folder below ``root``, the complete ones loaded and grouped by seed."""
    root = Path(root)
    groups: dict[tuple, Group] = {}
    incomplete: list[Path] = []
    problems: dict[Path, str] = {}
    seen: dict[str, Path] = {}  # a config's first run folder (sorted order)
    for config in sorted(root.rglob(CONFIG)):
        path = config.parent
        needed = [DONE, METRICS, RETURNS]
        if not all((path / f).exists() for f in needed):
            incomplete.append(path)
            continue
        try:
            run = load_run(path)
        except (OSError, KeyError, TypeError, ValueError) as e:
            incomplete.append(path)
            problems[path] = f"{type(e).__name__}: {e}"
            continue
        first = seen.setdefault(config_key(run.train), path)
        if first != path:  # a copied folder, or the same run under two roots: one seed
            incomplete.append(path)
            problems[path] = f"duplicate of {_rel(first, root)} (the same train config)"
            continue
        key = (run.experiment, run.variant, run.method, run.variant_label)
        if key not in groups:
            groups[key] = Group(run.experiment, run.variant, run.method, run.variant_label)
        groups[key].runs.append(run)
    ordered = sorted(
        groups.values(),
        key=lambda g: (
            g.experiment,
            variant_sort_key(g.variant),
            registry.sort_key(g.method),
            str(g.variant_label),
        ),
    )
    for g in ordered:
        g.runs.sort(key=lambda r: r.seed)
    return RunSet(root=root, groups=ordered, incomplete=incomplete, problems=problems)
