"""Ways for the robot to know its partner: the latent sources SAC is conditioned on.

``make_source(method, ...)`` builds one by name; see ``betrans.latents.base`` for the seam.
"""

from __future__ import annotations

import importlib
from typing import Any

from betrans.latents.base import LatentSource, NoLatent, OracleLatent

# method name -> "module:class"; imported lazily so plain SAC never loads the transformer
_SOURCES = {
    "betrans": "betrans.latents.betrans:BeTransLatent",
    "oracle": "betrans.latents.base:OracleLatent",
    "sac": "betrans.latents.base:NoLatent",
    "lili": "betrans.latents.lili:LILILatent",
    "rnn-lili": "betrans.latents.lili:RNNLILILatent",
}


def methods() -> list[str]:
    """The method names ``make_source`` knows."""
    return list(_SOURCES)


def register_source(name: str, target: str) -> None:
    """Make ``name`` a method: ``target`` is "module:Class" of a ``LatentSource``."""
    _SOURCES[name] = target


def make_source(
    method: str, obs_dim: int, n_actions: int, env_cfg: Any, options: dict, seed: int
) -> LatentSource:
    if method not in _SOURCES:
        raise ValueError(f"method must be one of {methods()}, got {method!r}")
    module, cls = _SOURCES[method].split(":")
    source_cls = getattr(importlib.import_module(module), cls)
    return source_cls(obs_dim, n_actions, env_cfg, seed=seed, **(options or {}))


__all__ = ["LatentSource", "NoLatent", "OracleLatent", "make_source", "methods", "register_source"]
