"""The seeds of one experiment cell trained together: a population.

``train_population(configs, out)`` trains runs that differ only in their seed (the seeds of
one (experiment, variant, method) cell) in one process, in lock-step:

* each member is an ordinary run: its own ``Trainer`` (``betrans.training``) with its run
  folder, replay buffer, latent source, vector env, numpy and torch random streams and
  checkpoint, so a member's folder is the folder its solo run writes (same files; the report,
  ``betrans evaluate`` and resuming treat it alike) and a member already DONE is skipped;
* the members' SAC agents are stacked into one ``PopulationSAC``
  (``betrans.agents.population``): one batched forward pass acts for every member, and one
  backward and optimizer step per SAC update serves them all, each member on its own batch
  sampled with its own rng;
* everything else (env steps, latents, the source's own training, evaluation, checkpoints)
  runs per member, with that member's streams.

So member s follows the solo run of seed s up to float rounding (tests/test_populations.py
pins it for every method over 50 updates). A member's ``wall_s`` is its share of the
population's wall time (pre-training its own) -- the cost of that run when run in a
population.

A killed population resumes from its members' checkpoints: members whose checkpoints stand
at the same step continue as one population again; one whose checkpoint is at another step
(killed between two members' writes) continues on its own, which gives the same numbers.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from betrans.agents.population import PopulationSAC
from betrans.agents.sac import Batch
from betrans.checks import check_int
from betrans.rundir import (
    CHECKPOINT,
    RunLockedError,
    cell_key,
    check_run,
    locked,
    run_dir_for,
)
from betrans.training import (
    MAX_SEED,
    TrainConfig,
    Trainer,
    config_of,
    drive,
    finish_run,
    open_run,
    undone_on_failure,
)

#: the most members a population may have (``--population``)
MAX_MEMBERS = 1024


def parse_seeds(text: str, name: str = "--seeds", most: int | None = None) -> list[int]:
    """Seeds from "0-9", "0,3,5", "2" or a mix ("0-4,7"); ValueError naming ``name``, also
    when there are more than ``most`` (checked before a long range is spelled out)."""
    seeds: list[int] = []
    for part in str(text).replace(" ", "").split(","):
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise ValueError(
                f"{name} must be seeds like 0-9, 0,3,5 or 0-4,7 (integers >= 0), got {text!r}"
            )
        lo, hi = int(m.group(1)), int(m.group(2) if m.group(2) is not None else m.group(1))
        if hi < lo:
            raise ValueError(f"{name}: the range {part} is empty (write it low-high: {hi}-{lo})")
        if hi > MAX_SEED:
            raise ValueError(f"{name}: seeds must be in 0..{MAX_SEED}, got {hi}")
        if most is not None and len(seeds) + hi - lo + 1 > most:
            raise ValueError(f"{name}: at most {most} seeds, got {text!r}")
        seeds.extend(range(lo, hi + 1))
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"{name}: a seed is given twice in {text!r}")
    return seeds


def check_population(cfgs: Sequence[TrainConfig]) -> None:
    """ValueError unless ``cfgs`` are one or more configs differing only in distinct seeds."""
    if not cfgs:
        raise ValueError("a population needs at least one run, got none")
    key = cell_key(cfgs[0].to_dict())
    seeds = [c.seed for c in cfgs]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"the members of a population need distinct seeds, got {seeds}")
    for c in cfgs[1:]:
        if cell_key(c.to_dict()) != key:
            a, b = cfgs[0].to_dict(), c.to_dict()
            diff = sorted(k for k in a if k != "seed" and a[k] != b[k])
            raise ValueError(
                f"the members of a population may differ only in their seed; seed {c.seed} "
                f"differs from seed {cfgs[0].seed} in {diff}"
            )


# ---------------------------------------------------------------------------- memory
def _available_bytes() -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        import os

        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def member_bytes(trainer: Trainer) -> int:
    """The memory one member holds at most: its replay buffer's arrays, and its SAC agent's
    and latent source's tensors four times over (parameters, gradients, two Adam moments)."""
    arrays = [v for v in vars(trainer.buffer).values() if isinstance(v, np.ndarray)]
    total = sum(a.nbytes for a in arrays)
    tensors = [p for p in trainer.agent.parameters()]
    for v in vars(trainer.source).values():
        if isinstance(v, torch.nn.Module):
            tensors += list(v.parameters())
    return total + 4 * sum(t.numel() * t.element_size() for t in tensors)


def check_memory(trainer: Trainer, members: int, available: int | None = None) -> None:
    """ValueError (naming --seeds / --population) if ``members`` members like ``trainer``
    would not fit the memory available now (estimated by ``member_bytes``)."""
    available = _available_bytes() if available is None else available
    if available is None:
        return
    each = member_bytes(trainer)
    need = members * each
    if need > available:
        gib = 2**30
        raise ValueError(
            f"--seeds/--population: a population of {members} members needs about "
            f"{need / gib:.1f} GiB ({each / gib:.2f} GiB each, mostly the "
            f"replay buffer of buffer_size={trainer.cfg.buffer_size}), more than the "
            f"{available / gib:.1f} GiB available: train fewer seeds together (--population) "
            "or lower --buffer-size"
        )


# ---------------------------------------------------------------------------- the loop
class PopulationTrainer:
    """Members (``Trainer``s at the same step, of configs differing only in seed) trained in
    lock-step with their SAC agents stacked; ``run()`` drives them to the end."""

    def __init__(self, members: Sequence[Trainer], torch_states: Sequence[torch.Tensor]):
        self.members = list(members)
        check_population([t.cfg for t in self.members])
        steps = {t.step for t in self.members}
        if len(steps) != 1:
            raise ValueError(f"population members must stand at the same step, got {steps}")
        # each member's torch RNG state (torch's global generator is swapped in around every
        # piece of that member's work, as its solo run would have it)
        self.torch_states = list(torch_states)
        self.agent = PopulationSAC([t.agent for t in self.members])

    @contextlib.contextmanager
    def _member_rng(self, i: int) -> Iterator[None]:
        torch.set_rng_state(self.torch_states[i])
        try:
            yield
        finally:
            self.torch_states[i] = torch.get_rng_state()

    def _each(self, fn: Any) -> list[Any]:
        """``fn(i, trainer)`` for every member, with that member's torch RNG."""
        out = []
        for i, t in enumerate(self.members):
            with self._member_rng(i):
                out.append(fn(i, t))
        return out

    def pretrain(self, writers: list[Any], progress: bool) -> None:
        self._each(lambda i, t: t.pretrain_once(writers[i], False))

    def policy_inputs(self) -> list[np.ndarray]:
        return self._each(lambda i, t: t.rollout.policy_input())

    def act(self, xs: list[np.ndarray]) -> list[np.ndarray]:
        generators = [t.gen for t in self.members]
        return list(self.agent.act(torch.from_numpy(np.stack(xs)), generators=generators).numpy())

    def sac_updates(self, n: int) -> None:
        for _ in range(n):
            batches = self._each(lambda i, t: t.sample_batch())
            stacked = Batch(*(torch.stack(part) for part in zip(*batches, strict=True)))
            losses = self.agent.update(stacked)
            for i, t in enumerate(self.members):
                t.last_losses.update({k: float(v[i]) for k, v in losses.items()})

    def source_updates(self, rounds: int) -> None:
        self._each(lambda i, t: t.update_source(rounds))

    def evaluate(self, writers: list[Any]) -> list[dict[str, Any]]:
        """Each member's evaluation and checkpoint, as its solo run makes them, its agent a
        copy of its slot of the stacked agent; their rows."""
        for i, t in enumerate(self.members):
            t.agent = self.agent.member(i)
        return self._each(lambda i, t: t.evaluate_and_save(writers[i]))

    def run(self, progress: bool = True) -> list[dict[str, Any]]:
        cfg = self.members[0].cfg
        seeds = ",".join(str(t.cfg.seed) for t in self.members)
        drive(self, cfg.steps, progress, f"{cfg.preset}-{cfg.method} seeds {seeds}")
        return [t.rows[-1] for t in self.members]


def train_population(
    cfgs: Sequence[TrainConfig],
    out: Path | str,
    progress: bool = True,
    restart: bool = False,
    population: int | None = None,
) -> list[Path]:
    """Train the runs ``cfgs`` (differing only in seed) into ``out``, at most ``population``
    members together (None: all); resume or skip each as ``betrans.training.train`` does.
    Returns the run folders, in the order of ``cfgs``.

    ValueError if the configs differ in more than the seed, if ``population`` is not in
    1..MAX_MEMBERS, or if the population would not fit the memory available (estimated
    before anything starts); ``RunLockedError`` naming the members that another process is
    training, raised once the others have trained (those folders are left to it); the
    run-folder errors of ``train`` otherwise."""
    cfgs = list(cfgs)
    check_population(cfgs)
    if population is not None:
        check_int("population", population, 1, MAX_MEMBERS)
    size = population or len(cfgs)
    dirs = [run_dir_for(c, out) for c in cfgs]
    todo = [c for c, d in zip(cfgs, dirs, strict=True) if not check_run(d, config_of(c)["train"])]
    busy: list[tuple[Path, RunLockedError]] = []
    for start in range(0, len(todo), size):
        busy += _train_members(todo[start : start + size], out, progress, restart)
    if busy:  # the others trained; the caller learns which folders were another's
        if len(busy) == 1:
            raise busy[0][1]
        others = ", ".join(d.name for d, _ in busy[1:])
        raise RunLockedError(f"{busy[0][1]}; so are {others}")
    return dirs


def _train_members(
    cfgs: list[TrainConfig], out: Path | str, progress: bool, restart: bool
) -> list[tuple[Path, RunLockedError]]:
    # built (and validated) before anything is written; each member's torch RNG state is
    # taken right after building it (build_robot seeds torch), as its solo run has it
    trainers, built = [], []
    for c in cfgs:
        trainers.append(Trainer(c, run_dir_for(c, out)))
        built.append(torch.get_rng_state())
        if len(trainers) == 1:
            check_memory(trainers[0], len(cfgs))
    busy: list[tuple[Path, RunLockedError]] = []  # members another process trains: left to it
    with contextlib.ExitStack() as stack:
        opened: dict[int, list[tuple[Trainer, torch.Tensor]]] = {}  # by step
        for t, state in zip(trainers, built, strict=True):
            made = not t.run_dir.exists()
            t.run_dir.mkdir(parents=True, exist_ok=True)
            try:
                stack.enter_context(locked(t.run_dir))
            except RunLockedError as err:
                busy.append((t.run_dir, err))
                continue
            stack.enter_context(undone_on_failure(t.run_dir, made))  # no half-made folder
            had_checkpoint = (t.run_dir / CHECKPOINT).exists()
            resumed = open_run(t, restart)
            if resumed is None:  # another process finished it meanwhile
                continue
            if had_checkpoint or resumed is not t:  # loaded (its RNG too) or rebuilt
                state = torch.get_rng_state()
            opened.setdefault(resumed.step, []).append((resumed, state))
        # members at the same step continue together; a straggler (killed between two
        # members' checkpoint writes) continues on its own (the same numbers either way)
        for group in opened.values():
            members = [t for t, _ in group]
            if len(members) == 1:
                torch.set_rng_state(group[0][1])
                final = [members[0].run(progress=progress)]
            else:
                final = PopulationTrainer(members, [s for _, s in group]).run(progress)
            for t, row in zip(members, final, strict=True):
                finish_run(t, row)
    return busy
