"""A trained robot adapted to another partner: a run that starts from the robot of a finished
run (``TrainConfig.init_from``) and trains on with its own partner.

The robot is built exactly as its run built it (``config.robot_config``: the game's
settings and the history length, ``lf_episodes``, that size a latent's window, whatever the
new partner's), then its SAC agent (networks, targets, temperature, optimisers) and its
latent source are loaded from that run's checkpoint (``trainer.Trainer.start_from``). What
the source kept of the old replay buffer (BeTrans's latent store) is dropped: the adapted
run's buffer starts empty, so the old partner's experience is not replayed. The source is
not pre-trained again, and the policy acts from the first step (a trained robot needs no
random-action warm-up); SAC's and the source's updates begin after the run's
``learning_starts`` steps, as in any run.

``adapted_config`` gives the config ``betrans benchmark --adapt`` trains: the robot's own,
with the partner replaced, ``steps`` the adaptation budget, ``learning_starts`` a fifth of it
(at most the robot's), an evaluation every fifth; ``adapt`` trains it into a folder (and
resumes it there, as any run).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from betrans.training.config import TrainConfig, robot_train, with_partner
from betrans.training.trainer import train


def adapted_config(robot_dir: Path | str, partner: str, options: dict[str, Any] | None,
                   steps: int) -> TrainConfig:  # fmt: skip
    """The run that adapts the robot of ``robot_dir`` to ``partner`` (with ``options``) in
    ``steps`` env steps: the robot's config with the partner replaced, ``init_from`` the
    robot's folder, ``learning_starts`` min(the robot's, steps // 5), an evaluation every
    steps // 5 (at least 1) env steps, a replay buffer of what the run stores."""
    robot_dir = Path(robot_dir).resolve()
    train = with_partner(robot_train(robot_dir, "robot"), partner, options)
    fifth = max(1, steps // 5)
    train.update(
        steps=int(steps),
        init_from=str(robot_dir),
        learning_starts=min(int(train.get("learning_starts", 0)), fifth),
        eval_every=fifth,
    )
    # a buffer no larger than what the run stores (it never wraps: the same run, a smaller
    # checkpoint), and at least a SAC batch
    batch = int(dict(train.get("sac") or {}).get("batch_size", 1))
    envs = int(train.get("num_envs", 1))
    train["buffer_size"] = max(batch, min(int(train["buffer_size"]), steps + envs))
    return TrainConfig.from_dict(train)


def adapt(robot_dir: Path | str, partner: str, options: dict[str, Any] | None, steps: int,
          out: Path | str, progress: bool = False) -> Path:  # fmt: skip
    """Train ``adapted_config`` into ``out`` (resumed there if interrupted, skipped if
    finished); its run folder."""
    return train(adapted_config(robot_dir, partner, options, steps), out, progress=progress)
