"""Zero-shot transfer: trained robots scored, without further training, on partners they were
not trained with (``betrans benchmark``).

Each robot (a run folder with its checkpoint, or a shipped ``pretrained:NAME``) plays the
greedy policy it was trained to, on held-out humans of each partner, exactly as ``betrans
evaluate --partner`` does (``training.evaluate``: the run's ``eval_seed`` and human sets, so
held-out human i is the same human whatever ``humans``). A partner is given as text, the
partner's name and its options: ``"alternator per=pass"``, ``"biased drift=false"``, or
``own`` for the partner the robot was trained with; values are JSON where they parse.

The table has one row per group of seeds (experiment, game settings, method and its
variant label, as ``analysis.runs`` groups them) and one column per partner; a cell is the
IQM of the seeds' hit rates with its 95% percentile-bootstrap interval over seeds
(``stats.iqm_ci``). Every robot x partner score is kept in ``OUT/transfer.json`` with the
``made`` record of when, by which commit and on which machine it was scored (as a run's
DONE keeps it, ``betrans.provenance``), written atomically after each robot, so an
interrupted benchmark goes on where it stopped, and a score is reused while its robot's
checkpoint and the evaluation settings are unchanged.
"""

from __future__ import annotations

import json
import re
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from betrans import __version__, provenance
from betrans.analysis import stats
from betrans.analysis.runs import Group, load_run
from betrans.options import parse_value
from betrans.rundir import (
    CHECKPOINT,
    CONFIG,
    DONE,
    atomic_write_text,
    config_key,
    file_sha256,
    read_config,
    read_json,
    short_digest,
)

#: the partners of the default table: the robot's own, the paper's human with each of its
#: settings changed, and the scripted partners whose next target depends on the history in
#: other ways (``betrans partners`` describes each)
PARTNERS = (
    "own",
    "biased drift=false",
    "biased stochastic=true",
    "biased lf_episodes=10",
    'biased population={"weights":[1,0,0]}',
    'biased population={"weights":[0,0,1]}',
    "lagged-follower",
    "alternator",
    "alternator per=pass",
    "miss-seeker",
)
OWN = "own"
TABLE_JSON = "transfer.json"
TABLE_MD = "transfer.md"
VERSION = 2  # of a score's key: a change of what a score means makes every score stale


@dataclass(frozen=True)
class PartnerSpec:
    """One column: ``label`` as given, the partner's ``name`` (None: the robot's own) and
    its options."""

    label: str
    name: str | None
    options: dict[str, Any] = field(default_factory=dict)


def parse_partner(text: str) -> PartnerSpec:
    """``"NAME KEY=VALUE ..."`` (``own``: the robot's own partner) as a ``PartnerSpec``,
    its options checked against the partner's (``partners.check_options``). ``ValueError``
    naming the partner spec for an unknown partner or a bad option."""
    from betrans import partners

    words = str(text).split()
    if not words:
        raise ValueError("--partner: an empty partner spec (give NAME [KEY=VALUE ...])")
    name, options = words[0], {}
    for word in words[1:]:
        key, eq, value = word.partition("=")
        if not eq or not key:
            raise ValueError(f"--partner {text!r}: expected KEY=VALUE after the name, got {word!r}")
        if key in options:
            raise ValueError(f"--partner {text!r}: option {key} is given twice")
        options[key] = parse_value(value)
    if name == OWN:
        if options:
            raise ValueError(
                f"--partner {text!r}: '{OWN}' (the robot's own partner) takes no options"
            )
        return PartnerSpec(" ".join(words), None, {})
    try:
        partners.check_options(name, options, convert=False)
    except ValueError as err:
        raise ValueError(f"--partner {text!r}: {err}") from None
    return PartnerSpec(" ".join(words), name, options)


def find_robots(specs: Iterable[str]) -> list[Path]:
    """The robots' run folders: each spec is a run folder, ``pretrained:NAME``, or a folder
    below which every finished run folder with a checkpoint counts (sorted). ``ValueError``
    naming the spec that holds none."""
    from betrans.play.robot import PREFIX, resolve_robot

    out: list[Path] = []
    for spec in specs:
        path = Path(spec)
        if spec.startswith(PREFIX) or (path / CONFIG).is_file():
            out.append(resolve_robot(spec, own_partner=False))
            continue
        if not path.is_dir():
            raise ValueError(f"robot {spec}: no such folder (nor pretrained:NAME)")
        found = []
        for c in sorted(path.rglob(CONFIG)):
            if (c.parent / CHECKPOINT).is_file() and (c.parent / DONE).is_file():
                try:
                    _describe(c.parent)
                except ValueError as err:  # one odd folder does not stop the benchmark
                    warnings.warn(f"{err}: skipped", stacklevel=2)
                    continue
                found.append(c.parent)
        if not found:
            raise ValueError(
                f"robot {spec}: no finished run folder with a {CHECKPOINT} below it (results "
                "exported without checkpoints hold no robot)"
            )
        out.extend(found)
    unique, seen = [], {}
    for p in dict.fromkeys(p.resolve() for p in out):
        key = config_key(read_config(p, values_only=True)["train"])
        if key in seen:  # a copied folder: one run, one seed (as ``runs.load_runs``)
            warnings.warn(f"robot {p}: the same run as {seen[key]}: skipped", stacklevel=2)
            continue
        seen[key] = p
        unique.append(p)
    return unique


def score_key(train: dict[str, Any], checkpoint: str, partner: PartnerSpec,
              humans: int | None, episodes: int | None, seed: int | None,
              adapt: int = 0) -> str:  # fmt: skip
    """What a score was computed from: the robot (its config ``train`` and the sha256
    ``checkpoint`` of its networks, wherever the folder lies), the partner, the evaluation
    settings (the run's own where None), the adaptation budget (``adapt`` env steps; 0, none,
    leaves the key as it was before adaptation existed) and the betrans that scored it."""
    doc = {
        "train": train,
        "checkpoint": checkpoint,
        "partner": partner.name,
        "options": partner.options,
        "humans": humans or train.get("eval_envs"),
        "episodes": episodes,
        "seed": seed,
        "v": VERSION,
        "betrans": __version__,
    }
    return short_digest({**doc, "adapt": adapt} if adapt else doc)


def adapted_folder(out: Path | str, run_dir: Path | str, partner: PartnerSpec, adapt: int) -> Path:
    """Where ``benchmark`` trains the robot of ``run_dir`` adapted to ``partner`` in ``adapt``
    env steps: ``OUT/adapted-STEPS/PARTNER/ROBOT``, PARTNER the label made a file name (and
    a digest of it), ROBOT a digest of the robot's config and checkpoint."""
    run_dir = Path(run_dir)
    train = read_config(run_dir, values_only=True)["train"]
    robot = short_digest({"train": train, "checkpoint": file_sha256(run_dir / CHECKPOINT)})
    name = re.sub(r"[^A-Za-z0-9=.-]+", "_", partner.label).strip("_")[:40]
    return Path(out) / f"adapted-{adapt}" / f"{name}-{short_digest(partner.label)[:6]}" / robot[:12]


def adapt_and_score(run_dir: Path | str, partner: PartnerSpec, adapt: int, out: Path | str,
                    humans: int | None = None, episodes: int | None = None,
                    seed: int | None = None) -> dict[str, Any]:  # fmt: skip
    """The robot of ``run_dir`` trained on for ``adapt`` env steps with ``partner``
    (``training.adapt``, into ``adapted_folder``; resumed there if interrupted), then scored
    against held-out humans of that partner as ``score`` scores: the score, with the
    adapted run's folder."""
    from betrans.training import adapt as train_adapted

    if partner.name is None:  # the robot's own partner, trained on
        train = read_config(Path(run_dir), values_only=True)["train"]
        name, options = train["partner"], dict(train.get("partner_options") or {})
    else:
        name, options = partner.name, partner.options
    try:
        adapted = train_adapted(
            run_dir, name, options, adapt, adapted_folder(out, run_dir, partner, adapt)
        )
    except ValueError as err:
        raise ValueError(f"--partner {partner.label!r} with robot {run_dir}: {err}") from None
    result = score(adapted, PartnerSpec(OWN, None, {}), humans, episodes, seed)
    return {**result, "adapted": str(adapted)}


def score(run_dir: Path | str, partner: PartnerSpec, humans: int | None = None,
          episodes: int | None = None, seed: int | None = None) -> dict[str, Any]:  # fmt: skip
    """The robot of ``run_dir`` against held-out humans of ``partner``: its hit rate and
    mean return, as ``betrans evaluate --partner`` gives them (defaults: the run's
    ``eval_envs`` humans, its evaluation episodes, its ``eval_seed``)."""
    from betrans.training import RunPolicy, eval_settings, evaluate, return_summary

    t0 = time.perf_counter()
    try:  # a partner's own checks run when it is built: name the partner and the robot
        policy = RunPolicy(run_dir, partner=partner.name, partner_options=partner.options)
        cfg = policy.cfg
        env_cfg, humans, episodes, seed = eval_settings(cfg, None, humans, episodes, seed)
        returns = evaluate(
            cfg, policy.agent, policy.source, episodes, env_cfg=env_cfg, envs=humans,
            seed=seed, set_size=cfg.eval_envs,
        )  # fmt: skip
    except ValueError as err:
        raise ValueError(f"--partner {partner.label!r} with robot {run_dir}: {err}") from None
    scores = return_summary(returns, env_cfg.passes)
    return {
        "hit_rate": scores["hit_rate"],
        "return": scores["return"],
        "humans": int(humans),
        "episodes": int(episodes),
        "seconds": round(time.perf_counter() - t0, 3),
    }


def _score_robot(run_dir: str, partners: list[PartnerSpec], todo: list[tuple[int, int]],
                 humans: Any, episodes: Any, seed: Any, trusted: tuple[str, ...],
                 out: str = "") -> list[dict]:  # fmt: skip
    """One robot's scores (a worker's task): per ``(i, adapt)`` of ``todo``, its score on
    partner i, adapted to it first for ``adapt`` env steps where > 0."""
    from betrans import partners as registry
    from betrans.analysis.probe import torch_threads

    with (
        torch_threads(1),
        registry.trusting(*(t for t in trusted if t != "*"), every="*" in trusted),
    ):
        return [
            adapt_and_score(run_dir, partners[i], adapt, out, humans, episodes, seed)
            if adapt
            else score(run_dir, partners[i], humans, episodes, seed)
            for i, adapt in todo
        ]


def _describe(run_dir: Path) -> dict[str, Any]:
    try:
        run = load_run(run_dir)
    except (OSError, KeyError, TypeError, ValueError) as err:
        raise ValueError(f"robot {run_dir}: not a readable finished run ({err})") from None
    group = Group(run.experiment, run.variant, run.method, run.variant_label)
    return {
        "experiment": run.experiment,
        "preset": dict(run.variant).get("preset"),
        "variant": [list(kv) for kv in run.variant],
        "method": run.method,
        "name": group.name,
        "seed": run.seed,
    }


def benchmark(robots: Sequence[Path], partners: Sequence[PartnerSpec], out: Path | str,
              humans: int | None = None, episodes: int | None = None, seed: int | None = None,
              workers: int = 1, trusted: tuple[str, ...] = (),
              on_robot: Callable[[Path, int], None] | None = None,
              adapt: int = 0) -> dict[str, Any]:  # fmt: skip
    """Score every robot on every partner; write and return ``OUT/transfer.json``: the
    scores (per robot: its group and, per partner label, the score) and the table. Scores
    already in the file for the same robot checkpoint and settings are reused. ``workers``
    processes score robots at the same time; ``on_robot(run_dir, scored)`` after each.
    ``adapt`` > 0: each robot is first trained on for that many env steps with each partner
    (``adapt_and_score``; the adapted runs below OUT), and the adapted robot is scored; its
    zero-shot score is kept beside (``zero_keys``), so that the table gives the gain."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        kept = read_json(out / TABLE_JSON).get("scores", {})
    except (OSError, ValueError):
        kept = {}
    kept = kept if isinstance(kept, dict) else {}
    partners = list(partners)
    doc: dict[str, Any] = {
        "partners": [p.label for p in partners],
        "settings": {"humans": humans, "episodes": episodes, "seed": seed}
        | ({"adapt": adapt} if adapt else {}),
        "robots": {},
        "scores": kept,
    }
    tasks = []
    budgets = (adapt, 0) if adapt else (0,)  # the adapted scores, and the zero-shot beside
    for run_dir in robots:
        train = read_config(Path(run_dir), values_only=True)["train"]
        digest = file_sha256(Path(run_dir) / CHECKPOINT)
        keys = {
            (i, a): score_key(train, digest, p, humans, episodes, seed, a)
            for a in budgets
            for i, p in enumerate(partners)
        }
        info = {**_describe(run_dir), "keys": [keys[i, adapt] for i in range(len(partners))]}
        if adapt:
            info["zero_keys"] = [keys[i, 0] for i in range(len(partners))]
        doc["robots"][str(run_dir)] = info
        todo = [job for job, k in keys.items() if k not in kept]
        if todo:
            tasks.append((run_dir, keys, todo))
        elif on_robot is not None:
            on_robot(run_dir, 0)

    def done(run_dir: Path, keys: dict, todo: list[tuple[int, int]], results: list[dict]) -> None:
        made = provenance.made()  # when, by what and where this robot's scores were made
        for job, result in zip(todo, results, strict=True):
            kept[keys[job]] = {"partner": partners[job[0]].label, **result, "made": made}
        _write(out, doc)
        if on_robot is not None:
            on_robot(run_dir, len(todo))

    args = (humans, episodes, seed, tuple(trusted), str(out))
    if workers <= 1 or len(tasks) <= 1:
        for run_dir, keys, todo in tasks:
            done(run_dir, keys, todo, _score_robot(str(run_dir), partners, todo, *args))
    else:
        from concurrent.futures import as_completed

        from betrans.experiments.grid import worker_pool

        with worker_pool(min(workers, len(tasks))) as pool:
            futures = {
                pool.submit(_score_robot, str(r), partners, todo, *args): (r, keys, todo)
                for r, keys, todo in tasks
            }
            failed = None  # the robots that finish are kept, whichever fails
            for fut in as_completed(futures):
                try:
                    done(*futures[fut], fut.result())
                except Exception as err:  # noqa: BLE001 -- re-raised once the rest are kept
                    failed = failed or err
            if failed is not None:
                raise failed
    return _write(out, doc)


def table(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """The rows of the transfer table: per group of seeds, its description and per partner
    ``(iqm, lo, hi, n)`` of the seeds' hit rates (None where no seed was scored); in a table
    of adapted robots (``zero_keys``) also ``gains``, per partner the same of the seeds'
    adapted minus zero-shot hit rates (paired: the seeds with both)."""
    groups: dict[tuple, dict[str, Any]] = {}
    scores = doc["scores"]
    for info in doc["robots"].values():
        key = (info["experiment"], json.dumps(info["variant"]), info["name"])
        row = groups.setdefault(
            key,
            {k: info[k] for k in ("experiment", "preset", "method", "name")}
            | {"seeds": [], "hits": [[] for _ in doc["partners"]]},
        )
        row["seeds"].append(info["seed"])
        for i, k in enumerate(info["keys"]):
            if k in scores:
                row["hits"][i].append(scores[k]["hit_rate"])
        if "zero_keys" in info:
            gains = row.setdefault("gain", [[] for _ in doc["partners"]])
            for i, (k, z) in enumerate(zip(info["keys"], info["zero_keys"], strict=True)):
                if k in scores and z in scores:
                    gains[i].append(scores[k]["hit_rate"] - scores[z]["hit_rate"])
    rows = []
    for key in sorted(groups):
        row = groups[key]
        row["cells"] = [_iqm_cell(h) for h in row.pop("hits")]
        if "gain" in row:
            row["gains"] = [_iqm_cell(g) for g in row.pop("gain")]
        row["seeds"] = sorted(row["seeds"])
        rows.append(row)
    return rows


def _iqm_cell(values: list[float]) -> list[float] | None:
    """``[iqm, lo, hi, n]`` of the values over seeds; None for none."""
    if not values:
        return None
    point, lo, hi = stats.iqm_ci([np.asarray(values)])
    return [point, lo, hi, len(values)]


def _write(out: Path, doc: dict[str, Any]) -> dict[str, Any]:
    doc["table"] = table(doc)
    atomic_write_text(out / TABLE_JSON, json.dumps(doc, indent=2))
    atomic_write_text(out / TABLE_MD, format_table(doc) + "\n")
    return doc


def _cell(cell: Any, sign: str = "") -> str:
    if cell is None:
        return "-"
    point, lo, hi, n = cell
    return f"{point:{sign}.3f}" if n < 2 else f"{point:{sign}.3f} [{lo:{sign}.3f}, {hi:{sign}.3f}]"


def format_table(doc: dict[str, Any]) -> str:
    """The table as markdown: a row per group of seeds, a column per partner, cells the
    IQM [95% CI] of the seeds' held-out hit rates; for adapted robots a second table, the
    gain over their zero-shot scores."""
    head = ["experiment", "preset", "robot", "seeds", *doc["partners"]]
    rows = doc.get("table", [])
    lines = _markdown(head, rows, "cells", "")
    if any("gains" in row for row in rows):
        adapt = (doc.get("settings") or {}).get("adapt")
        lines += ["", f"Gain of the {adapt} adaptation steps over the zero-shot score (adapted "
                  "minus zero-shot hit rate, paired over seeds):", ""]  # fmt: skip
        lines += _markdown(head, [r for r in rows if "gains" in r], "gains", "+")
    return "\n".join(lines)


def _markdown(head: list[str], rows: list[dict], cells: str, sign: str) -> list[str]:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        lines.append(
            "| "
            + " | ".join(
                [
                    row["experiment"] or "-",
                    row["preset"] or "-",
                    row["name"],
                    str(len(row["seeds"])),
                ]
                + [_cell(c, sign) for c in row[cells]]
            )  # fmt: skip
            + " |"
        )
    return lines
