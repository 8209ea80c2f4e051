"""The paper's experiments as grids of training runs, and the runner that executes them.

* ``presets``: named experiments (``fixed``, ``noisy``, ``changing``, ``long-history``,
  ``sweep-travel-steps``, ``sweep-targets``, ``latent``) in a ``quick`` and a ``full``
  profile, expanded into ``RunSpec``s (a ``TrainConfig`` and its output folder);
* ``grid``: ``run_grid`` runs RunSpecs on local processes or a Ray cluster, skipping finished
  runs, resuming half-written ones and reporting failures without stopping the others.

See docs/reproduce.md.
"""

from betrans.experiments.grid import GridResult, RunResult, run_grid
from betrans.experiments.presets import (
    EXPERIMENTS,
    PROFILES,
    RunSpec,
    expand,
    experiment_names,
    parse_experiments,
)

__all__ = [
    "EXPERIMENTS",
    "PROFILES",
    "GridResult",
    "RunResult",
    "RunSpec",
    "expand",
    "experiment_names",
    "parse_experiments",
    "run_grid",
]
