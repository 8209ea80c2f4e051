"""One run driven to its end: the ``Trainer`` loop (collect, update the latent source and
SAC, evaluate, checkpoint) and ``train``, which opens, resumes and finishes a run folder."""

from __future__ import annotations

import contextlib
import io
import json
import pickle
import re
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from betrans import datasets, devices, plain, provenance
from betrans.agents.sac import Batch
from betrans.buffers import SequenceBuffer
from betrans.envs.copass import CoPassVectorEnv
from betrans.envs.core import N_ACTIONS, OBS_DIM
from betrans.rundir import (  # the run folder (its helpers are still importable from here)
    CHECKPOINT,
    CONFIG,
    DONE,
    METRICS,
    RETURNS,
    CheckpointError,
    atomic_write_bytes,
    atomic_write_text,
    check_run,
    discard_unstarted,
    is_complete,
    locked,
    read_config,
    remove_stale_temps,
    run_dir_for,
    set_aside_checkpoint,
    write_done,
    write_metrics_csv,
)
from betrans.training.config import TrainConfig, robot_config
from betrans.training.evaluation import Rollout, build_robot, evaluate, pretrain, return_summary

#: what a checkpoint that does not fit the robot built from its config raises on load
_MISFIT = (KeyError, IndexError, TypeError, ValueError, RuntimeError, AttributeError)


class Trainer:
    """The state of one run; ``run()`` drives it to the end, checkpointing as it goes."""

    def __init__(self, cfg: TrainConfig, run_dir: Path):
        self.cfg, self.run_dir = cfg, run_dir
        devices.check_available(cfg.device, "device (--device)")
        torch.set_num_threads(cfg.threads)
        self.rng = np.random.default_rng([cfg.seed, 7])
        self.gen = torch.Generator().manual_seed(cfg.seed)
        env_cfg = cfg.env_config()
        # an adapted run's robot is built as its init_from run built it, then loaded from it
        robot_cfg = robot_config(cfg.to_dict()) if cfg.init_from else cfg
        self.source, self.agent = build_robot(robot_cfg, cfg.device)  # checked above
        if cfg.init_from:
            self.start_from(Path(cfg.init_from), robot_cfg.method)
        if cfg.pretrain_data:  # checked before the run folder is made
            if self.source.pretrain_data() is None:
                raise ValueError(
                    f"method {cfg.method!r} does not pre-train (with these options): "
                    "pretrain_data (--pretrain-data) is for methods that do, e.g. betrans"
                )
            hint = (
                "--pretrain-data DIR/NAMESPACE/NAME-vN, the dataset's folder, or "
                f"${datasets.ENV_VAR}"
            )
            datasets.pretrain_recording(cfg.pretrain_data, env_cfg, hint=hint)  # all of it checked
        env = CoPassVectorEnv(cfg.num_envs, config=env_cfg)
        capacity = max(1, cfg.buffer_size // cfg.num_envs)
        self.buffer = SequenceBuffer(capacity, cfg.num_envs, OBS_DIM)
        self.rollout = Rollout(env, self.buffer, self.source, seed=cfg.seed)
        self.step = 0
        self.updates = 0
        self.update_credit = 0
        self.source_credit = 0
        self.next_eval = 0
        self.wall = 0.0
        self.rows: list[dict[str, Any]] = []
        self.returns: list[np.ndarray] = []
        self.train_returns: list[float] = []
        self.episode_return = np.zeros(cfg.num_envs)
        self.last_losses: dict[str, float] = {}
        self.pretrained = bool(cfg.init_from)  # an adapted robot was pre-trained in its run

    # -- checkpointing: everything the loop needs to continue exactly, as tensors and plain
    # values (``betrans.plain``) so that loading runs no code from the file
    def state(self) -> dict[str, Any]:
        keep = ["step", "updates", "update_credit", "source_credit", "next_eval", "wall"]
        keep += ["rows", "returns", "train_returns", "episode_return", "last_losses"]
        keep += ["pretrained"]
        state = {
            "loop": {k: getattr(self, k) for k in keep},
            "rng": self.rng.bit_generator.state,
            "gen": self.gen.get_state(),
            "torch_rng": torch.get_rng_state(),
            "agent": self.agent.full_state(),
            "source": self.source.state_dict(),
            "buffer": self.buffer.state_dict(),
            "env": self.rollout.env.state_dict(),  # the env is rebuilt from the config
            "rollout": {"obs": self.rollout.obs, "info": self.rollout.info},
            "ctx": self.source.context_state(self.rollout.ctx),
        }
        return plain.encode(state, "checkpoint")

    def load(self, state: dict[str, Any]) -> None:
        """Restore ``state()`` (decoded: ``read_checkpoint`` gives it so)."""
        for k, v in state["loop"].items():
            setattr(self, k, v)
        self.rng.bit_generator.state = state["rng"]
        self.gen.set_state(state["gen"])
        torch.set_rng_state(state["torch_rng"])
        self.agent.load_full_state(state["agent"])
        self.source.load_state_dict(state["source"])
        self.buffer.load_state_dict(state["buffer"])
        self.rollout.env.load_state_dict(state["env"])
        self.rollout.obs = state["rollout"]["obs"]
        self.rollout.info = state["rollout"]["info"]
        self.rollout.ctx = self.source.load_context(self.rollout.ctx, state["ctx"])

    def start_from(self, run_dir: Path, method: str) -> None:
        """Load the robot of the finished run ``run_dir`` (``init_from``), a ``method`` robot,
        into this run's agent and source (built by ``robot_config``, which checked the
        folder): an adapted robot (``betrans.training.adaptation``). ``ValueError`` naming
        init_from for a robot of another method, one shipped without what trains it, or a
        checkpoint that does not fit."""
        if method != self.cfg.method:
            raise ValueError(
                f"init_from {str(run_dir)!r} is a {method!r} robot; this run's method "
                f"is {self.cfg.method!r} (a robot is adapted with its own method)"
            )
        path = run_dir / CHECKPOINT
        state = read_checkpoint(path)
        if "model" not in state["agent"]:
            raise ValueError(
                f"init_from {str(run_dir)!r} holds only its actor (an exported robot): adapting "
                "needs the run's critics and optimisers, its training checkpoint"
            )
        try:
            self.agent.load_full_state(state["agent"])
            self.source.load_state_dict(self.source.fresh_state(state["source"]))
        except _MISFIT as err:
            raise ValueError(
                f"init_from {str(run_dir)!r}: its {CHECKPOINT} does not fit the robot its "
                f"config builds ({_first_line(err)})"
            ) from None

    def load_checkpoint(self, path: Path) -> None:
        """Continue from the checkpoint at ``path``; ``CheckpointError`` (naming the file) if
        it is unreadable or does not fit this run."""
        state = read_checkpoint(path)
        try:
            self.load(state)
        except _MISFIT as err:
            raise CheckpointError(_unusable(path, "does not fit this run", err)) from None

    def save_checkpoint(self) -> None:
        buf = io.BytesIO()
        torch.save(self.state(), buf)
        atomic_write_bytes(self.run_dir / CHECKPOINT, buf.getvalue())

    def evaluate_and_save(self, writer: Any) -> dict[str, Any]:
        """The evaluation due now and the checkpoint after it; the evaluation's row."""
        row = self.evaluate_now(writer)
        self.save_checkpoint()
        return row

    # -- one SAC update on a sampled batch
    def sample_batch(self) -> Batch:
        """The next SAC batch, sampled with the run's rng and
        its latents from the source; counts the update it is for."""
        g, env = self.buffer.sample(self.rng, self.cfg.sac.batch_size)
        z, z_next = self.source.sac_latents(self.buffer, g, env)
        s = self.buffer.slot(g)
        b = self.buffer
        x = torch.cat([torch.from_numpy(b.obs[s, env]), z], dim=1)
        x_next = torch.cat([torch.from_numpy(b.next_obs[s, env]), z_next], dim=1)
        a = torch.from_numpy(b.action[s, env])
        r = torch.from_numpy(b.reward[s, env])
        terminated = torch.zeros_like(r)  # co-pass episodes end by time limit only
        self.updates += 1
        return Batch(x, a, r, x_next, terminated)

    def sac_update(self) -> dict[str, float]:
        return self.agent.update(self.sample_batch())

    def pretrain_once(self, writer: Any, progress: bool) -> None:
        """Pre-train the source (once per run: a resumed run has done it)."""
        if self.pretrained:
            return
        t0 = time.perf_counter()
        data = self.cfg.pretrain_data
        for k, v in pretrain(self.source, self.cfg.env_config(), progress, data).items():
            writer.add_scalar(f"pretrain/{k}", v, 0)
        self.wall += time.perf_counter() - t0
        self.pretrained = True

    def rounds_due(self) -> tuple[int, int]:
        """(SAC updates, source update rounds) due after the collect step just taken."""
        cfg = self.cfg
        if self.step < cfg.learning_starts:
            return 0, 0
        every, per_round = cfg.update_schedule()
        self.update_credit += cfg.num_envs
        sac, self.update_credit = divmod(self.update_credit, every)
        rounds = 0
        if self.source.update_every:
            self.source_credit += cfg.num_envs
            rounds, self.source_credit = divmod(self.source_credit, self.source.update_every)
        return sac * per_round, rounds

    def run(self, progress: bool = True, until: int | None = None) -> dict[str, Any]:
        """Train to ``cfg.steps``, or stop at ``until`` env steps and go on from there at the
        next call (the same numbers as one call: benchmarks interleave runs this way);
        returns the last evaluation's row."""
        stop = self.cfg.steps if until is None else min(until, self.cfg.steps)
        drive(Solo(self), stop, progress, self.cfg.run_name())
        return self.rows[-1]

    def update_source(self, rounds: int) -> None:
        for _ in range(rounds):
            self.last_losses.update(self.source.update(self.buffer, self.rng))

    def collect_step(self) -> None:
        """One step in every environment, as the loop takes it (the estimate times it)."""
        collect(Solo(self))

    def random_action(self) -> np.ndarray | None:
        """The random actions of a step before ``learning_starts``; None after it, and
        always for an adapted robot (``init_from``: it acts with its policy from the start)."""
        if self.step < self.cfg.learning_starts and not self.cfg.init_from:
            return self.rng.integers(0, N_ACTIONS, size=self.cfg.num_envs)
        return None

    def take_step(self, action: np.ndarray) -> None:
        cfg = self.cfg
        reward, done = self.rollout.step(action)
        self.episode_return += reward
        if done:
            self.train_returns += self.episode_return.tolist()
            self.train_returns = self.train_returns[-100:]
            self.episode_return[:] = 0
        self.step += cfg.num_envs

    def evaluate_now(self, writer: Any) -> dict[str, Any]:
        cfg = self.cfg
        returns = evaluate(cfg, self.agent, self.source)
        scores = return_summary(returns, cfg.env_config().passes)
        row: dict[str, Any] = {
            "env_step": self.step,
            "wall_s": round(self.wall, 3),
            "updates": self.updates,
            **{f"eval_{k}": scores[k] for k in ("return", "return_se", "hit_rate")},
            "train_return": float(np.mean(self.train_returns)) if self.train_returns else np.nan,
        }
        row.update({k: float(v) for k, v in self.last_losses.items()})
        self.rows.append(row)
        self.returns.append(returns)
        for k, v in row.items():
            if k != "env_step":
                writer.add_scalar(k, v, self.step)
        self.write_results()
        self.next_eval += cfg.eval_every
        return row

    def write_results(self) -> None:
        """metrics.csv and returns.npz of every evaluation so far (atomically)."""
        write_metrics_csv(self.run_dir / METRICS, self.rows)
        buf = io.BytesIO()
        np.savez(buf, env_step=[r["env_step"] for r in self.rows], returns=np.stack(self.returns))
        atomic_write_bytes(self.run_dir / RETURNS, buf.getvalue())


# ---------------------------------------------------------------------------- the loop
class Solo:
    """The crew of one run: its ``Trainer`` and its own SAC agent (a population's crew,
    ``populations.PopulationTrainer``, stacks its members' agents). ``drive`` asks a crew for
    what differs between the two; everything else each member does itself."""

    def __init__(self, trainer: Trainer):
        self.members = [trainer]

    def pretrain(self, writers: list[Any], progress: bool) -> None:
        self.members[0].pretrain_once(writers[0], progress)

    def policy_inputs(self) -> list[np.ndarray]:
        return [self.members[0].rollout.policy_input()]

    def act(self, xs: list[np.ndarray]) -> list[np.ndarray]:
        t = self.members[0]
        with torch.no_grad():
            return [t.agent.act(torch.from_numpy(xs[0]), generator=t.gen).numpy()]

    def sac_updates(self, n: int) -> None:
        t = self.members[0]
        for _ in range(n):
            t.last_losses.update(t.sac_update())

    def source_updates(self, rounds: int) -> None:
        self.members[0].update_source(rounds)

    def evaluate(self, writers: list[Any]) -> list[dict[str, Any]]:
        """Each member's evaluation and checkpoint; their rows."""
        return [self.members[0].evaluate_and_save(writers[0])]


def collect(crew: Any) -> None:
    """One step in every environment of every member: random actions before
    ``learning_starts``, else the crew's policy."""
    xs = crew.policy_inputs()
    actions = [t.random_action() for t in crew.members]
    if actions[0] is None:
        actions = crew.act(xs)
    for t, a in zip(crew.members, actions, strict=True):
        t.take_step(a)


def drive(crew: Any, stop: int, progress: bool, desc: str) -> None:
    """The training loop, for one run (``Solo``) or a population's members in lock-step:
    pre-train once, then until ``stop`` env steps: evaluate and checkpoint when due, collect a
    step in every environment (random actions before ``learning_starts``), then the SAC
    updates and latent-source rounds due. Each member's ``wall`` is its share of the time."""
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    members = crew.members
    lead, cfg = members[0], members[0].cfg
    writers = [SummaryWriter(str(t.run_dir / "tb"), purge_step=t.step or None) for t in members]
    crew.pretrain(writers, progress)
    bar = tqdm(
        total=cfg.steps,
        initial=lead.step,
        disable=not progress,
        desc=desc,
        unit="step",
        dynamic_ncols=True,
    )
    walls, t0 = [t.wall for t in members], time.perf_counter()

    def clock() -> None:
        share = (time.perf_counter() - t0) / len(members)
        for t, wall in zip(members, walls, strict=True):
            t.wall = wall + share

    while True:
        if lead.step >= lead.next_eval:
            clock()
            rows = crew.evaluate(writers)
            hit = np.mean([r["eval_hit_rate"] for r in rows])
            ret = {"ret": f"{rows[0]['eval_return']:.2f}"} if len(rows) == 1 else {}
            bar.set_postfix(**ret, hit=f"{hit:.2f}")
        if lead.step >= stop:
            break
        collect(crew)
        dues = [t.rounds_due() for t in members]  # every member's credit moves; all agree
        sac, rounds = dues[0]
        crew.sac_updates(sac)
        if rounds:
            crew.source_updates(rounds)
        bar.update(cfg.num_envs)
    clock()
    bar.close()
    for w in writers:
        w.close()


def read_checkpoint(path: Path | str) -> dict[str, Any]:
    """A run's checkpoint, decoded (``betrans.plain``). Loaded with ``weights_only=True``: a
    crafted file runs no code. ``CheckpointError`` naming the file if it is missing, empty,
    truncated, garbage, holds anything but tensors and plain values, or is no checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path} is missing (the run has not reached its first evaluation)")
    try:
        if path.stat().st_size == 0:
            raise CheckpointError(_unusable(path, "is empty", EOFError("0 bytes")))
        state = torch.load(path, map_location="cpu", weights_only=True)
    except CheckpointError:
        raise
    except Exception as err:  # torch raises many kinds on a bad file; all mean "unusable"
        raise CheckpointError(_unusable(path, "is corrupt or unsafe", _cause(err))) from None
    if not isinstance(state, dict) or not {"loop", "agent", "source"} <= set(state):
        what = f"a {type(state).__name__} without loop, agent and source"
        raise CheckpointError(_unusable(path, "is no betrans checkpoint", TypeError(what)))
    try:
        return plain.decode(state)
    except Exception as err:  # a malformed array entry
        raise CheckpointError(_unusable(path, "is no betrans checkpoint", err)) from None


def _unusable(path: Path, what: str, err: BaseException) -> str:
    """One line: the file, what is wrong, the cause's first line, what to do."""
    return (
        f"{path} {what} ({_first_line(err)}); rerun `betrans train` with --restart to move it "
        "aside and train the run from the start"
    )


def _first_line(err: BaseException) -> str:
    """The error's type and the first line of its message (at most 200 characters)."""
    cause = (str(err).strip().splitlines() or [""])[0][:200]
    return f"{type(err).__name__}: {cause}" if cause else type(err).__name__


def _cause(err: Exception) -> Exception:
    """torch's error on a bad file, shortened to what went wrong: its weights-only errors
    begin with advice (load with weights_only=False) that must not be repeated here."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(err))
    found = re.search(r"unsupported (?:global: )?GLOBAL (\S+)", text, re.IGNORECASE)
    if found:
        return pickle.UnpicklingError(
            f"it would import {found.group(1)}: not only tensors and plain values (a crafted "
            "file, or a checkpoint of an older betrans, which pickled the env)"
        )
    found = re.search(r"WeightsUnpickler error:\s*(.+)", text)
    if found:
        return pickle.UnpicklingError(found.group(1).strip())
    if text.startswith("Weights only load failed"):
        return pickle.UnpicklingError("not only tensors and plain values")
    try:
        return type(err)(text.split(". ")[0]) if text else err
    except Exception:  # an exception type that takes other arguments
        return RuntimeError(text.split(". ")[0])


def train(cfg: TrainConfig, out: Path | str, progress: bool = True, restart: bool = False) -> Path:
    """Train one run into ``out/<preset>-<method>-s<seed>``; resume or skip as needed.

    Raises ``betrans.rundir.RunFolderError`` (a ``ValueError``) if the folder holds another
    config or a garbled config.json or DONE, ``RunLockedError`` if another process is
    training in it, and ``CheckpointError`` if its checkpoint.pt cannot be loaded; with
    ``restart=True`` such a checkpoint is moved aside instead (``checkpoint.pt.corrupt-<time>``,
    its metrics.csv, returns.npz and tb/ deleted) and the run starts over."""
    run_dir = run_dir_for(cfg, out)
    if check_run(run_dir, config_of(cfg)["train"]):
        return run_dir  # finished, with this config
    # the latent source checks its own ranges when built: build the trainer (it writes
    # nothing; no pre-training yet) before anything is written, so a bad option leaves no
    # folder behind
    trainer: Trainer | None = Trainer(cfg, run_dir)
    made = not run_dir.exists()
    run_dir.mkdir(parents=True, exist_ok=True)
    with locked(run_dir), undone_on_failure(run_dir, made):
        trainer = open_run(trainer, restart)
        if trainer is not None:
            finish_run(trainer, trainer.run(progress=progress))
    return run_dir


@contextlib.contextmanager
def undone_on_failure(run_dir: Path, made: bool) -> Iterator[None]:
    """Hold (with the folder's lock) while a run is opened and trained: if it fails before
    its first checkpoint (a partner that raises on its first call, an error in
    pre-training), and the folder held no config.json before, remove what it wrote
    (``rundir.discard_unstarted``), so that no half-made folder refuses the next command.
    A run with a checkpoint is kept: it resumes from it."""
    fresh = not (run_dir / CONFIG).exists()
    try:
        yield
    except BaseException:
        if fresh and not (run_dir / CHECKPOINT).exists():
            discard_unstarted(run_dir, made)
        raise


def config_of(cfg: TrainConfig) -> dict[str, Any]:
    """What a run folder's config.json holds."""
    import betrans

    return {"betrans_version": betrans.__version__, "train": cfg.to_dict()}


def open_run(trainer: Trainer, restart: bool = False) -> Trainer | None:
    """Make ``trainer`` continue its run folder (call with the folder's lock held): None if
    another process finished the run meanwhile; else config.json written and the checkpoint,
    if any, loaded (or, with ``restart``, an unusable one moved aside and a fresh trainer
    returned)."""
    cfg, run_dir = trainer.cfg, trainer.run_dir
    config = config_of(cfg)
    if check_run(run_dir, config["train"]):  # another process finished it meanwhile
        return None
    if is_complete(run_dir):  # finished at a smaller budget: it runs on (rundir.runs_on)
        (run_dir / DONE).unlink()  # first: a kill before the new config.json leaves it unfinished
    remove_stale_temps(run_dir)
    ckpt = run_dir / CHECKPOINT
    if ckpt.exists() and (run_dir / CONFIG).exists():  # continued: keep who trained it
        old = read_config(run_dir, values_only=True)
        versions = list(old.get("trained_with") or [old.get("betrans_version")])
        versions += [] if config["betrans_version"] in versions else [config["betrans_version"]]
        if len(versions) > 1:
            config["trained_with"] = versions
    atomic_write_text(run_dir / CONFIG, json.dumps(config, indent=2, default=str))
    if ckpt.exists():
        try:
            trainer.load_checkpoint(ckpt)
        except CheckpointError:
            if not restart:
                raise
            aside = set_aside_checkpoint(run_dir)
            print(
                f"betrans: moved the unusable {ckpt} to {aside.name}; training from the start",
                file=sys.stderr,
            )
            trainer = Trainer(cfg, run_dir)  # a failed load may have changed the old one
        else:
            trainer.write_results()  # a kill may have left them behind the checkpoint
    return trainer


def finish_run(trainer: Trainer, final: dict[str, Any]) -> None:
    """Mark the run finished: DONE holds its last evaluation, where, when and by what it was
    made (``betrans.provenance``) and the digest of its files."""
    write_done(trainer.run_dir, final, made=provenance.made())
