"""One training run: collect -> update the latent source -> update SAC -> evaluate.

A run is a pure function of its ``TrainConfig`` (seed included) that writes one run folder
(config.json, metrics.csv, returns.npz, tb/, checkpoint.pt, DONE; see ``betrans.rundir``).

Killing a run and starting the same command again resumes from the last checkpoint and ends
with the same metrics as an uninterrupted run (wall-clock columns aside). One process at a
time trains in a folder (it holds the folder's lock); a folder of another config is refused.

Modules: ``config`` (TrainConfig), ``evaluation`` (rollout, evaluation, recorded play,
pre-training data), ``trainer`` (the loop and the run folder), ``export`` (a finished run's
robot), ``adaptation`` (a trained robot trained on with another partner). Everything is
importable from ``betrans.training``."""

from __future__ import annotations

from betrans.rundir import (  # the run folder (its helpers are still importable from here)
    CHECKPOINT,
    CONFIG,
    DONE,
    METRICS,
    RETURNS,
    CheckpointError,
    RunFolderError,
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
from betrans.training.adaptation import adapt, adapted_config
from betrans.training.config import ENV_SET_DIRECTLY, MAX_SEED, SCHEDULES, TrainConfig, robot_config
from betrans.training.evaluation import (
    Act,
    PlayedStep,
    Rollout,
    build_robot,
    collect_random,
    collect_robot,
    eval_settings,
    evaluate,
    greedy,
    human_set_seeds,
    play_sessions,
    pretrain,
    record_dataset,
    return_summary,
)
from betrans.training.export import EXPORTED, RunPolicy, evaluate_run, export_robot
from betrans.training.trainer import (
    Solo,
    Trainer,
    config_of,
    drive,
    finish_run,
    open_run,
    read_checkpoint,
    train,
    undone_on_failure,
)

__all__ = [
    "Solo",
    "drive",
    "CHECKPOINT",
    "CONFIG",
    "DONE",
    "METRICS",
    "RETURNS",
    "CheckpointError",
    "RunFolderError",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_run",
    "discard_unstarted",
    "is_complete",
    "locked",
    "read_config",
    "remove_stale_temps",
    "run_dir_for",
    "set_aside_checkpoint",
    "write_done",
    "write_metrics_csv",
    "Act",
    "adapt",
    "adapted_config",
    "robot_config",
    "ENV_SET_DIRECTLY",
    "EXPORTED",
    "MAX_SEED",
    "PlayedStep",
    "Rollout",
    "RunPolicy",
    "SCHEDULES",
    "TrainConfig",
    "Trainer",
    "build_robot",
    "collect_random",
    "collect_robot",
    "config_of",
    "eval_settings",
    "evaluate",
    "evaluate_run",
    "export_robot",
    "finish_run",
    "greedy",
    "human_set_seeds",
    "open_run",
    "play_sessions",
    "pretrain",
    "read_checkpoint",
    "record_dataset",
    "return_summary",
    "train",
    "undone_on_failure",
]
