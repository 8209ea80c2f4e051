"""Which robot ``betrans play`` loads: a run folder, or ``pretrained:NAME``.

``pretrained:NAME`` names a run folder shipped as package data in
``src/betrans/pretrained/NAME/`` (the layout of any run folder: ``config.json``,
``checkpoint.pt``, ...). The robot is the run's greedy policy (``RunPolicy``); the latent it
acts on is read from its latent source as it acts, for the page's latent bar.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from betrans.rundir import CHECKPOINT, CONFIG, RunFolderError, read_config

PREFIX = "pretrained:"


def pretrained_root() -> Path:
    """The folder of the shipped robots (``betrans/pretrained`` in the installed package)."""
    return Path(str(resources.files("betrans") / "pretrained"))


def pretrained_names(root: Path | None = None) -> list[str]:
    """The shipped robots: the sub-folders of ``root`` that hold a ``config.json``."""
    root = pretrained_root() if root is None else root
    if not root.is_dir():
        return []
    return sorted(d.name for d in root.iterdir() if d.is_dir() and (d / CONFIG).is_file())


def resolve_robot(spec: str, root: Path | None = None, own_partner: bool = True) -> Path:
    """The run folder of ``--robot``: ``spec`` itself, or ``pretrained:NAME`` in ``root``
    (default ``pretrained_root()``). ``ValueError`` (one line, naming ``--robot``) when it
    is no run folder or the name is not shipped (the message lists the shipped names), or
    names an untrusted partner when ``own_partner`` (the robot meets the run's partner)."""
    if spec.startswith(PREFIX):
        name = spec[len(PREFIX) :]
        names = pretrained_names(root)
        if name not in names:
            shipped = ", ".join(names) if names else "none are shipped yet"
            raise ValueError(
                f"--robot {spec}: no pretrained robot {name!r} (available: {shipped}); "
                "or give a run folder: --robot RUN_DIR"
            )
        run_dir = (pretrained_root() if root is None else root) / name
    else:
        run_dir = Path(spec)
    if not run_dir.is_dir():
        raise ValueError(f"--robot {spec}: no such folder")
    if not (run_dir / CONFIG).is_file():
        raise ValueError(
            f"--robot {spec}: not a run folder (no {CONFIG}; `betrans train` writes one)"
        )
    try:
        read_config(run_dir, values_only=not own_partner)
    except RunFolderError as err:
        raise ValueError(f"--robot {spec}: {err}") from None
    if not (run_dir / CHECKPOINT).is_file():
        raise ValueError(
            f"--robot {spec}: the run has no {CHECKPOINT} yet (it has not reached its first "
            "evaluation); train it further or choose another"
        )
    return run_dir


class Robot:
    """The greedy robot of a run folder, one environment, with the latent it last acted on.

    ``act(obs, info)`` -> action (int) and ``latent`` (the (dim,) vector the source gave,
    None before the first act); ``on_step`` records the step as ``RunPolicy.on_step``.
    """

    def __init__(self, run_dir: Path, spec: str | None = None):
        from betrans.training import RunPolicy

        try:
            self.policy = RunPolicy(run_dir, trained=True, num_envs=1)
        except (ValueError, KeyError, TypeError) as err:  # a config of another version
            first = (str(err).strip().splitlines() or [type(err).__name__])[0]
            raise ValueError(f"--robot {spec or run_dir}: cannot load its robot: {first}") from None
        self.run_dir = Path(run_dir)
        self.method = self.policy.cfg.method
        self.env_config = self.policy.cfg.env_config()
        self.latent_dim = int(self.policy.source.dim)
        self.latent: np.ndarray | None = None
        source_act = self.policy.source.act

        def tapped(*args: Any) -> np.ndarray:  # the latent the policy conditions on
            z = source_act(*args)
            self.latent = np.asarray(z, dtype=np.float64)[0].copy()
            return z

        self.policy.source.act = tapped  # this instance only; RunPolicy is left as it is

    def act(self, obs: np.ndarray, info: dict) -> int:
        return int(np.asarray(self.policy(obs, info)).reshape(-1)[0])

    def on_step(self, obs, action, reward, next_obs, truncated, info, next_info) -> None:
        self.policy.on_step(obs, action, reward, next_obs, truncated, info, next_info)
