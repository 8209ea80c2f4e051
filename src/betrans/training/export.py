"""A finished run's robot: ``RunPolicy`` (its networks from the checkpoint, against its own
or another partner), its evaluation, and ``export_robot`` (the networks alone)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
import torch

from betrans import plain
from betrans.buffers import SequenceBuffer
from betrans.envs.core import OBS_DIM
from betrans.rundir import (  # the run folder (its helpers are still importable from here)
    CHECKPOINT,
    CONFIG,
    DONE,
    METRICS,
    RETURNS,
    CheckpointError,
    RunFolderError,
    atomic_write_bytes,
    read_config,
)
from betrans.training.config import TrainConfig, robot_config, with_partner
from betrans.training.evaluation import build_robot, evaluate, return_summary
from betrans.training.trainer import _MISFIT, _unusable, read_checkpoint


class RunPolicy:
    """The greedy robot of a run folder (trained, or as initialised when ``trained=False``),
    as a ``policy(obs, info)`` for ``betrans.envs.render.record_rollout``; its ``on_step``
    keeps the history its latent source reads.

    ``partner`` (with ``partner_options``) replaces the run's partner in ``cfg``, for a
    robot that meets another: the run's own is then neither imported nor checked for trust.
    The robot is built as it was trained, from the game's settings and the history length
    its run had (``lf_episodes``, which sizes the latent's window), whatever the partner."""

    def __init__(
        self,
        run_dir: Path | str,
        trained: bool = True,
        num_envs: int = 1,
        partner: str | None = None,
        partner_options: dict[str, Any] | None = None,
    ):
        train = read_config(Path(run_dir), values_only=partner is not None)["train"]
        # built as its run built it (an adapted run: as its init_from robot was)
        robot_cfg = robot_config(train) if partner is not None or train.get("init_from") else None
        if partner is not None:
            train = with_partner(train, partner, partner_options)
        self.cfg = TrainConfig.from_dict(train)
        env_cfg = self.cfg.env_config()
        self.source, self.agent = build_robot(robot_cfg or self.cfg)  # as the run began
        if trained:
            path = Path(run_dir) / CHECKPOINT
            state = read_checkpoint(path)
            try:
                self.agent.load_full_state(state["agent"])
                self.source.load_state_dict(state["source"])
            except _MISFIT as err:
                raise CheckpointError(_unusable(path, "does not fit this run", err)) from None
        capacity = 50 * env_cfg.episode_steps
        self.buffer = SequenceBuffer(capacity, num_envs, OBS_DIM)
        everyone = np.ones(num_envs, dtype=bool)
        self.buffer.origins(everyone, everyone)
        self.ctx = self.source.new_context(self.buffer)

    def __call__(self, obs: np.ndarray, info: dict) -> np.ndarray:
        z = self.source.act(obs, info, self.buffer, self.ctx)
        x = torch.from_numpy(np.concatenate([obs, z], axis=1, dtype=np.float32))
        with torch.no_grad():
            return self.agent.act(x, greedy=True).numpy()

    def on_step(self, obs, action, reward, next_obs, truncated, info, next_info) -> None:
        done = np.full(len(action), bool(truncated))
        self.buffer.add(obs, action, reward, next_obs, done, info["target"], next_info["target"])
        if truncated:  # the next episode of the same session (record_rollout continues it)
            self.buffer.origins(np.ones_like(done), np.zeros_like(done))


def evaluate_run(run_dir: Path | str, episodes: int | None = None) -> dict[str, float]:
    """The held-out evaluation of a run folder's trained robot, as at its last evaluation
    (the same humans, seed and settings): ``eval_return`` and ``eval_hit_rate``."""
    policy = RunPolicy(run_dir)
    returns = evaluate(policy.cfg, policy.agent, policy.source, episodes)
    scores = return_summary(returns, policy.cfg.env_config().passes)
    return {"eval_return": scores["return"], "eval_hit_rate": scores["hit_rate"]}


#: the files of a run folder an exported robot keeps besides its slim checkpoint
EXPORTED = (CONFIG, METRICS, RETURNS, DONE)


def export_robot(run_dir: Path | str, out: Path | str) -> Path:
    """Write ``out``: a run folder of ``run_dir``'s trained robot with what acting needs.

    It keeps config.json, metrics.csv, returns.npz and DONE and writes a checkpoint of the
    networks alone (no replay buffer, optimizer moments, latent store or env state), so it
    is a few hundred kB to a few MB; ``RunPolicy``, ``betrans play --robot`` and
    ``evaluate_run`` load it like any run folder. Training cannot resume from it."""
    run_dir, out = Path(run_dir), Path(out)
    if not (run_dir / DONE).is_file():
        raise RunFolderError(f"{run_dir} is not a finished run (no {DONE}): nothing to export")
    if out.resolve() == run_dir.resolve():
        raise RunFolderError(
            f"--out must be another folder than the run {run_dir} (the robot-only checkpoint "
            "would replace the one the run resumes from)"
        )
    policy = RunPolicy(run_dir)
    state = {
        "loop": {"exported_from": str(run_dir)},  # marks a robot-only checkpoint
        "agent": policy.agent.acting_state(),
        "source": policy.source.acting_state(),
    }
    out.mkdir(parents=True, exist_ok=True)
    for name in EXPORTED:
        if (run_dir / name).is_file():
            atomic_write_bytes(out / name, (run_dir / name).read_bytes())
    buf = io.BytesIO()
    torch.save(plain.encode(state, "exported robot"), buf)
    atomic_write_bytes(out / CHECKPOINT, buf.getvalue())
    return out
