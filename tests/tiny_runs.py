"""The tiny run shared by the run-folder, checkpoint and hardening tests (seconds to train),
and a way to stop it at a checkpoint as a kill would."""

from betrans.agents.sac import SACConfig
from betrans.training import TrainConfig, Trainer


def tiny(**kw) -> TrainConfig:
    base = dict(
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
    base.update(kw)
    return TrainConfig(**base)


# the same run as tiny(), from the command line
ARGV = (
    "train --method oracle --preset fixed --steps 400 --travel-steps 2 --n-targets 9 "
    "--env passes=3 --learning-starts 100 --eval-every 200 --eval-envs 2 --eval-episodes 2 "
    "--sac hidden=16 --sac batch_size=16 --no-progress"
).split()


# tiny runs of each kind of latent source (resume and population tests)
METHOD_RUNS = {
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


def crash_at_checkpoint(monkeypatch, n):
    """Make the n-th checkpoint of the next train() the last thing it does."""
    original = Trainer.save_checkpoint
    calls = {"n": 0}

    def save(self):
        original(self)
        calls["n"] += 1
        if calls["n"] == n:
            raise KeyboardInterrupt

    monkeypatch.setattr(Trainer, "save_checkpoint", save)
    return original
