"""Co-pass, the paper's ball-passing game: numpy core, gym env, vector env, PettingZoo view."""

from betrans.envs.config import PRESETS, CoPassConfig
from betrans.envs.copass import CoPassEnv, CoPassVectorEnv
from betrans.envs.core import N_ACTIONS, OBS_DIM, CoPassCore

ENV_ID = "betrans/CoPass-v0"


def register_envs() -> None:
    """Register ``betrans/CoPass-v0`` (single env and native vector entry point)."""
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="betrans.envs.copass:CoPassEnv",
            vector_entry_point="betrans.envs.copass:CoPassVectorEnv",
        )


__all__ = [
    "ENV_ID",
    "N_ACTIONS",
    "OBS_DIM",
    "PRESETS",
    "CoPassConfig",
    "CoPassCore",
    "CoPassEnv",
    "CoPassVectorEnv",
    "register_envs",
]
