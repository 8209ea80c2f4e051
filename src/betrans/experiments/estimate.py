"""What a grid will cost, before it runs: measured unit costs times the work of each run.

For every distinct run configuration of a grid (seeds aside), ``unit_costs`` builds the
run's own ``Trainer`` and times, on this machine and its current load, the pieces a run is
made of: one collection step (the env, the latent source acting, the policy), one SAC update,
one round of the latent source's own training, its pre-training (sources with a
``pretrain_updates`` option, BeTrans: the random-action data collected once, then one warm
update times the run's count), and one evaluation. ``estimate`` multiplies them by
the run's counts (env steps, SAC updates from the update schedule, source rounds,
evaluations), adds what runs measured beyond those (``RUN_OVERHEAD``) and sums over the
grid. Where a source's work per SAC batch grows with what is
stored (LILI's and RNN-LILI's encoders read one history per distinct episode of a batch), its
late-run cost is measured apart (``LatentSource.late_sac_latents``). It is an estimate: other
costs at the start of a run (short sequences, a small buffer) can differ from later ones, and
workers share the machine.
"""

from __future__ import annotations

import collections
import dataclasses
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from betrans import methods
from betrans.experiments.grid import in_tasks
from betrans.rundir import cell_key

#: what runs cost beyond the sum of their measured unit costs (worker start-up, buffers that
#: grow, logging, checkpoints): the main job's 9 quick runs took 331 CPU s where their unit
#: costs, measured in CPU time, summed to 243 (1.36x; 2-core AMD EPYC, 2026-12-21), and the
#: quick grid on an idle 2-core Xeon took 13.7 min against an estimated 0.16 h (1.43x);
#: docs/reproduce.md, "How long it takes here"
RUN_OVERHEAD = 1.3


def median_time(fn: Callable[[], Any], reps: int, warmup: int = 1) -> float:
    """Median seconds per call of ``fn`` over ``reps`` calls after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2]


def unit_costs(cfg: Any, members: int = 1) -> dict[str, float]:
    """Seconds per collection step, SAC update, source round, pre-training (all of it) and
    evaluation of one run of ``cfg`` (a ``TrainConfig``), measured now; ``source_every``:
    the env steps between the source's rounds (0: it has none). With ``members`` > 1 the SAC
    update is a member's share of one stacked update of a population that size
    (``betrans.populations``)."""
    from betrans.training import Trainer, evaluate

    with tempfile.TemporaryDirectory() as tmp:
        tr = Trainer(cfg, Path(tmp))
        fill = max(2, min(512, cfg.buffer_size) // cfg.num_envs)
        t0 = time.perf_counter()
        for _ in range(fill):
            tr.collect_step()
        collect = (time.perf_counter() - t0) / fill
        sac = median_time(tr.sac_update, 5) if members == 1 else _population_update(tr, members)
        sac += _late_latents(tr)
        source_round = refresh_step = 0.0
        if tr.source.update_every:
            source_round = median_time(lambda: tr.source.update(tr.buffer, tr.rng), 2)
        share = refresh_share(tr.source)
        if share and tr.buffer.size:  # a round also re-encodes a share of the whole buffer
            t0 = time.perf_counter()
            tr.source.refresh(tr.buffer, 1.0)
            refresh_step = (time.perf_counter() - t0) / tr.buffer.size
        pre = _pretrain_seconds(cfg)
        one = dataclasses.replace(cfg, eval_episodes=1)
        per_episode = median_time(lambda: evaluate(one, tr.agent, tr.source), 1)
        episodes = cfg.eval_episodes or cfg.env_config().session_episodes
    return {
        "collect_step": collect,
        "sac_update": sac,
        "source_round": source_round,
        "source_every": float(tr.source.update_every or 0),
        "refresh_step": refresh_step,
        "refresh_share": share,
        "pretrain": pre,
        "evaluation": per_episode * episodes,
    }


def refresh_share(source: Any) -> float:
    """The share of the stored steps a latent source re-encodes after each of its rounds
    (``refresh_fraction``, BeTrans's; 0 for a source that keeps its latents). That work grows
    with the buffer, which a few hundred stored steps do not show."""
    share = getattr(getattr(source, "cfg", None), "refresh_fraction", 0.0)
    return float(share) if callable(getattr(source, "refresh", None)) and share else 0.0


def _population_update(trainer: Any, members: int) -> float:
    """Seconds of one member's share of a stacked SAC update of ``members`` copies, and of
    its own batch (sampled with its latents, as each member of a population samples its own:
    what ``tr.sac_update`` times for a solo run)."""
    import copy

    import torch

    from betrans.agents.population import PopulationSAC
    from betrans.agents.sac import Batch

    pop = PopulationSAC([copy.deepcopy(trainer.agent) for _ in range(members)])
    batches = [trainer.sample_batch() for _ in range(members)]
    stacked = Batch(*(torch.stack(part) for part in zip(*batches, strict=True)))
    sampling = median_time(trainer.sample_batch, 3)
    return median_time(lambda: pop.update(stacked), 3) / members + sampling


def _late_latents(trainer: Any) -> float:
    """Seconds a SAC batch's latents cost late in a run beyond what they cost now, where the
    source's work grows with the stored episodes (``LatentSource.late_sac_latents``: LILI
    and RNN-LILI encode one history per distinct episode of the batch, a few now and ~a batch
    later). Per member: a population encodes each member's batch apart."""
    n = trainer.cfg.sac.batch_size
    late = trainer.source.late_sac_latents(n)
    if late is None:
        return 0.0
    g, env = trainer.buffer.sample(trainer.rng, n)
    now = median_time(lambda: trainer.source.sac_latents(trainer.buffer, g, env), 3)
    return max(0.0, median_time(late, 3) - now)


def _pretrain_seconds(cfg: Any) -> float:
    """Seconds of a run's pre-training (sources with a ``pretrain_updates`` option): its
    random-action data collected once, then its updates, each at the median cost of a warm
    update of a copy whose source makes one per call (3 calls; the first warms up)."""
    from betrans.training import build_robot, collect_random

    table = methods.get(cfg.method).option_table()
    if "pretrain_updates" not in table:
        return 0.0
    real = int(cfg.latent.get("pretrain_updates", table["pretrain_updates"].default) or 0)
    if not real:
        return 0.0
    probe = dataclasses.replace(cfg, latent={**cfg.latent, "pretrain_updates": 1})
    source = build_robot(probe)[0]
    request = source.pretrain_data()
    if request is None:  # no pre-training data asked for (pretrain_steps=0)
        return 0.0
    t0 = time.perf_counter()
    buffer = collect_random(probe.env_config(), request.steps, request.envs, request.seed)
    collect = time.perf_counter() - t0
    return collect + real * median_time(lambda: source.pretrain(buffer), 2)


def run_seconds(cfg: Any, costs: dict[str, float], start: int = 0) -> float:
    """Estimated seconds of one run of ``cfg`` from its unit costs; ``start``: the env step
    it resumes (or runs on) from, whose work before it is done (pre-training included)."""
    start = min(max(0, start), cfg.steps)
    every, per_round = cfg.update_schedule()
    learning = max(0, cfg.steps - max(start, cfg.learning_starts))
    sac_updates = learning // every * per_round
    collect = (cfg.steps - start) / cfg.num_envs * costs["collect_step"]
    # the source's own rounds, every ``source_every`` env steps (as the source reported it)
    # from learning_starts on (``Trainer.rounds_due``), as SAC's updates
    every_src = int(costs.get("source_every", 0))
    begin = max(start, cfg.learning_starts)
    rounds = (cfg.steps - begin) // every_src if every_src and cfg.steps > begin else 0
    # evaluations at every eval_every steps after start (the one at start is done)
    evaluations = cfg.steps // cfg.eval_every - start // cfg.eval_every + (start == 0)
    # the refresh after each round re-encodes a share of what is stored by then (round k comes
    # at env step begin + k * every_src; the buffer holds steps of all envs at once, up to
    # its capacity)
    capacity = max(1, cfg.buffer_size // cfg.num_envs)
    stored = sum(
        min(capacity, (begin + k * every_src) // cfg.num_envs) for k in range(1, rounds + 1)
    )
    refresh = costs.get("refresh_share", 0.0) * stored * costs.get("refresh_step", 0.0)
    return (
        collect
        + sac_updates * costs["sac_update"]
        + rounds * costs["source_round"]
        + refresh
        + (costs["pretrain"] if start == 0 else 0.0)
        + evaluations * costs["evaluation"]
    )


@dataclasses.dataclass
class Estimate:
    runs: int
    configs: int
    cpu_seconds: float  # one worker, everything in a row
    measured_s: float  # what measuring took
    #: seconds of each task (a run, or a population of a cell's seeds), in grid order
    tasks: list[float] = dataclasses.field(default_factory=list)
    #: seconds of one run of each cell (``rundir.cell_key`` of its config)
    per_run: dict[str, float] = dataclasses.field(default_factory=dict)
    #: the most seeds of a cell one task trains together
    population: int = 1
    #: the unit costs measured for each cell (``unit_costs``)
    units: dict[str, dict[str, float]] = dataclasses.field(default_factory=dict)

    def run_cost(self, cfg: Any) -> float:
        """Estimated seconds of one run of ``cfg`` (a ``TrainConfig``; 0 for a cell not
        measured): the grid's ``cost``, so that it starts the longest tasks first."""
        return self.per_run.get(cell_key(cfg.to_dict()), 0.0)

    def episode_cost(self, cfg: Any) -> float:
        """Measured seconds of one evaluation episode of ``cfg``'s cell (its ``eval_envs``
        humans at once; 0 for a cell not measured)."""
        episodes = cfg.eval_episodes or cfg.env_config().session_episodes
        evaluation = self.units.get(cell_key(cfg.to_dict()), {}).get("evaluation", 0.0)
        return evaluation / max(1, episodes)

    def wall_seconds(self, workers: int) -> float:
        """The grid's span with ``workers`` workers: its tasks, longest first, each handed
        to the worker free first (a task is not split, so a long one can set the span)."""
        workers = max(1, workers)
        if not self.tasks:
            return self.cpu_seconds / workers
        free = [0.0] * workers
        for t in sorted(self.tasks, reverse=True):
            free[free.index(min(free))] += t
        return max(free)

    def describe(self, workers: int) -> str:
        h = self.wall_seconds(workers) / 3600
        tasks = (
            f"{len(self.tasks)} tasks, one run each"
            if self.population == 1
            else f"{len(self.tasks)} tasks, each the seeds of a cell, up to {self.population}"
        )
        return (
            f"{self.runs} runs ({self.configs} distinct configurations; {tasks}); estimated "
            f"{self.cpu_seconds / 3600:.2f} h of one worker, about {h:.2f} h with {workers} "
            f"workers on this machine (unit costs measured in {self.measured_s:.0f} s under its "
            f"current load, x {RUN_OVERHEAD} for what runs cost beyond them)"
        )


def estimate(
    configs: Iterable[Any],
    progress: Callable[[str], None] | None = None,
    population: int = 1,
    starts: Iterable[int] | None = None,
) -> Estimate:
    """The cost of running every config (``TrainConfig``s; seeds share their unit costs),
    the seeds of a cell trained in populations of up to ``population`` members (one task
    each, as the grid hands them out); ``starts``: the env step each run resumes or runs on
    from (``rundir.steps_done``; default 0: every run from the start)."""
    configs = list(configs)
    starts = [0] * len(configs) if starts is None else list(starts)
    if len(starts) != len(configs):
        raise ValueError(f"starts: one per config ({len(configs)}), got {len(starts)}")
    t0 = time.perf_counter()
    keys = [cell_key(cfg.to_dict()) for cfg in configs]
    seeds = collections.Counter(keys)
    measured: dict[str, dict[str, float]] = {}
    runs: list[tuple[str, float]] = []  # (cell, seconds) of every run
    for cfg, key, start in zip(configs, keys, starts, strict=True):
        if key not in measured:
            if progress:
                progress(f"measuring {cfg.method} ({len(measured) + 1})")
            measured[key] = unit_costs(cfg, members=min(population, seeds[key]))
        runs.append((key, RUN_OVERHEAD * run_seconds(cfg, measured[key], start)))
    tasks = [sum(t for _, t in task) for task in in_tasks(runs, lambda run: run[0], population)]
    total = sum(tasks)
    return Estimate(
        len(configs),
        len(measured),
        total,
        time.perf_counter() - t0,
        tasks,
        dict(runs),
        population,
        measured,
    )
