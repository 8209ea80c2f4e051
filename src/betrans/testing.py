"""The small run configurations the tests and the benchmarks share, so that the two cannot
drift apart: the tiny run (seconds to train) of the run-folder, checkpoint, grid and CLI
tests, a tiny run of each kind of latent source, and the configurations of the learning
checks (tests/learning/, minutes each) that benchmarks/bench_learning.py measures over seeds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from betrans.agents.sac import SACConfig
from betrans.envs.config import CoPassConfig
from betrans.envs.core import N_ACTIONS, OBS_DIM
from betrans.latents.betrans import BeTransLatent
from betrans.training import TrainConfig


def tiny(**changes: Any) -> TrainConfig:
    """The tiny Oracle run: fixed preset, N=2, K=9, 3 passes, 400 env steps, evaluated at
    0, 200 and 400 (checkpoints there) on 2 held-out humans x 2 episodes, SAC width 16."""
    base: dict[str, Any] = dict(
        method="oracle",
        preset="fixed",
        steps=400,
        travel_steps=2,
        n_targets=9,
        env={"passes": 3},
        learning_starts=100,
        eval_every=200,
        eval_envs=2,
        eval_episodes=2,
        sac=SACConfig(hidden=16, batch_size=16),
    )
    base.update(changes)
    return TrainConfig(**base)


def tiny_grid(root: Path) -> list[tuple[TrainConfig, Path]]:
    """The tiny grid: the tiny run of oracle and sac, seeds 0 and 1, in experiment "tiny",
    as ``run_grid``'s (config, folder) pairs, below ``root/tiny/default``."""
    out = Path(root) / "tiny" / "default"
    return [
        (tiny(method=m, seed=s, experiment="tiny"), out) for m in ("oracle", "sac") for s in (0, 1)
    ]


def run_cli(argv: list[str]) -> int:
    """``betrans`` with ``argv``: its exit status, argparse's own exits (a bad typed option,
    ``--help``) included."""
    from betrans.cli import main

    try:
        return main(argv)
    except SystemExit as stop:
        return stop.code


#: ``tiny()`` from the command line: ``betrans`` + TINY_ARGV + ``--out DIR``
TINY_ARGV = (
    "train --method oracle --preset fixed --steps 400 --travel-steps 2 --n-targets 9 "
    "--env passes=3 --learning-starts 100 --eval-every 200 --eval-envs 2 --eval-episodes 2 "
    "--sac hidden=16 --sac batch_size=16 --no-progress"
).split()

#: ``tiny(**changes)`` of each kind of latent source (resume and population tests)
METHOD_RUNS: dict[str, dict[str, Any]] = {
    "oracle-stochastic-noisy": dict(
        method="oracle", preset="changing", env={"passes": 3, "stochastic": True, "obs_noise": 1.0}
    ),
    "lili": dict(method="lili", env={"passes": 3, "session_episodes": 3}, latent={"hidden": 16}),
    "rnn-lili": dict(method="rnn-lili", env={"passes": 3}, latent={"hidden": 16}),
    "betrans": dict(
        method="betrans",
        preset="changing",
        latent=dict(
            n_layer=1,
            n_embd=16,
            n_head=2,
            pretrain_steps=400,
            pretrain_updates=5,
            update_every=100,
            updates_per_round=2,
            refresh_fraction=0.1,
        ),
    ),
}


#: the co-pass of the BeTrans latent source's own tests: changing preset, N=2, K=9, 3 passes,
#: sessions of 2 episodes
BETRANS_ENV = CoPassConfig(
    travel_steps=2, n_targets=9, preset="changing", passes=3, session_episodes=2
)
#: a 1-layer BeTrans of width 24, pre-trained briefly
BETRANS_TINY: dict[str, Any] = dict(
    n_layer=1, n_embd=24, n_head=2, pretrain_steps=800, pretrain_updates=20
)


def tiny_betrans(seed: int = 0, env: CoPassConfig = BETRANS_ENV, **options: Any) -> Any:
    """A tiny BeTrans latent source on ``env``; ``options`` over BETRANS_TINY."""
    return BeTransLatent(OBS_DIM, N_ACTIONS, env, seed=seed, **(BETRANS_TINY | options))


# ---------------------------------------------------------------------------- learning checks
def sac_learning(method: str, **changes: Any) -> TrainConfig:
    """The Oracle and plain-SAC learning check: fixed preset, N=2, K=9, one pass per episode
    (every pass an episode's first, so that only prediction wins it), 10k env steps."""
    return TrainConfig(
        **{
            **dict(
                method=method,
                preset="fixed",
                steps=10_000,
                travel_steps=2,
                n_targets=9,
                env={"passes": 1},
                learning_starts=1000,
                eval_every=5000,
            ),
            **changes,
        }
    )


#: the LILI learning check's TrainConfig fields (fixed, N=2, K=9, 2 passes, 10k env steps,
#: on the first-wave human)
LILI_LEARNING: dict[str, Any] = dict(
    preset="fixed",
    travel_steps=2,
    n_targets=9,
    env={"passes": 2, "drift": False},
    num_envs=8,
    steps=10_000,
    learning_starts=1_000,
    eval_every=10_000,
    eval_envs=16,
    eval_episodes=10,
    seed=0,
    sac={"hidden": 64},
)


def lili_learning(method: str, seed: int = 0) -> TrainConfig:
    """The LILI learning check's run of ``method`` (sac, lili or rnn-lili)."""
    return TrainConfig(method=method, **{**LILI_LEARNING, "seed": seed})


BETRANS_LEARNING_STEPS = 8000
#: the BeTrans learning check's transformer (1 layer of width 32) and its training
BETRANS_LEARNING_LATENT: dict[str, Any] = dict(
    n_layer=1,
    n_embd=32,
    n_head=4,
    pretrain_steps=2000,
    pretrain_updates=100,
    update_every=100,
    updates_per_round=5,
    refresh_fraction=0.1,
)


def betrans_learning(
    method: str,
    seed: int = 0,
    steps: int = BETRANS_LEARNING_STEPS,
    drift: bool = False,
    **latent: Any,
) -> TrainConfig:
    """The BeTrans learning check's run (changing preset, N=2, K=9, 5 passes, 8k env steps,
    the first-wave human); ``drift`` and ``steps`` make the long check's run on the drifting
    human; ``latent``: BeTrans options over BETRANS_LEARNING_LATENT."""
    return TrainConfig(
        method=method,
        preset="changing",
        seed=seed,
        steps=steps,
        travel_steps=2,
        n_targets=9,
        env={"passes": 5, "drift": drift},
        num_envs=4,
        learning_starts=1000,
        eval_every=steps,
        eval_envs=16,
        eval_episodes=4,
        buffer_size=20_000,
        # batch 128 (the quick profile's) halves SAC's share of the check's time
        sac={"batch_size": 128},
        latent={**BETRANS_LEARNING_LATENT, **latent} if method == "betrans" else {},
    )


def transfer_doc(own_hits: list[float]) -> dict[str, Any]:
    """A transfer table as ``betrans benchmark`` keeps it (``transfer.json``), crafted: one
    SAC robot in ``fixed`` per hit rate (seeds 0, 1, ...), each with the score ``own<seed>``
    on its own partner and the key ``alt<seed>`` of an unscored ``alternator`` column."""
    seeds = range(len(own_hits))
    return {
        "partners": ["own", "alternator"],
        "robots": {
            f"r{s}": {
                "experiment": "fixed",
                "preset": "fixed",
                "variant": [["preset", "fixed"]],
                "method": "sac",
                "name": "SAC",
                "seed": s,
                "keys": [f"own{s}", f"alt{s}"],
            }
            for s in seeds
        },
        "scores": {f"own{s}": {"hit_rate": h} for s, h in zip(seeds, own_hits, strict=True)},
    }
