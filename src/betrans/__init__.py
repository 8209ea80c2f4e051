"""BeTrans: a behavioural transformer for robot collaboration with a non-stationary human."""

from betrans.envs import ENV_ID, CoPassConfig, CoPassEnv, CoPassVectorEnv, register_envs

__version__ = "0.8.0"

register_envs()

__all__ = ["ENV_ID", "CoPassConfig", "CoPassEnv", "CoPassVectorEnv", "__version__"]
