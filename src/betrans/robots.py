"""Scripted robots for tests and baselines: oracle, reactive, stay and random.

Each works on a batch: ``act(obs, info) -> actions (B,)`` with the vector env's arrays.
"""

from __future__ import annotations

import numpy as np

from betrans.envs.config import CoPassConfig
from betrans.envs.copass import CoPassVectorEnv


class ScriptedRobot:
    """Base: decodes the robot's observation back into field units."""

    def __init__(self, config: CoPassConfig, seed: int | None = None):
        self.cfg = config
        self.rng = np.random.default_rng(seed)

    def rows(self, obs: np.ndarray) -> np.ndarray:
        return np.rint((obs[..., 4] + 1.0) * (self.cfg.n_targets - 1) / 2.0).astype(np.int64)

    @staticmethod
    def towards(row: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The action (0 down, 1 stay, 2 up) that moves ``row`` one step towards ``goal``."""
        return (1 + np.sign(goal - row)).astype(np.int64)

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        raise NotImplementedError


class OracleRobot(ScriptedRobot):
    """Reads the true target from ``info`` and moves towards it (stays while none is set)."""

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        row = self.rows(obs)
        target = np.asarray(info["target"])
        return np.where(target >= 0, self.towards(row, target), 1)


class ReactiveRobot(ScriptedRobot):
    """Only watches the ball: waits at the centre, follows the landing row once it is hit."""

    def landing(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where an incoming ball will arrive, and whether the ball is incoming."""
        n, k = self.cfg.travel_steps, self.cfg.n_targets
        col = (obs[..., 0] + 1.0) * n / 2.0
        ball_row = (obs[..., 1] + 1.0) * (k - 1) / 2.0
        vy = obs[..., 3] * (k - 1) / n
        return np.clip(np.rint(ball_row + vy * col), 0, k - 1), obs[..., 2] < -0.5

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        landing, incoming = self.landing(obs)
        return self.towards(self.rows(obs), np.where(incoming, landing, self.cfg.centre))


class StayRobot(ReactiveRobot):
    """No memory either, but stays where it is instead of going back to the centre: follows
    an incoming ball, otherwise stays on its row (after a hit, the row the human is likely to
    pass to again). The best trivial rule where the target rarely moves within an episode."""

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        landing, incoming = self.landing(obs)
        row = self.rows(obs)
        return np.where(incoming, self.towards(row, landing), 1)


class RandomRobot(ScriptedRobot):
    """Uniformly random moves."""

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        return self.rng.integers(0, 3, size=np.shape(obs)[:-1])


ROBOTS = {
    "oracle": OracleRobot,
    "reactive": ReactiveRobot,
    "stay": StayRobot,
    "random": RandomRobot,
}


def hit_rate(
    config: CoPassConfig,
    robot: str,
    episodes: int,
    num_envs: int = 16,
    seed: int = 0,
    partner: object | None = None,
) -> float:
    """Share of passes a scripted robot intercepts over ``episodes`` episodes per env, against
    the configured simulated human or ``partner`` (see ``betrans.humans.partner``)."""
    env = CoPassVectorEnv(num_envs, config=config, partner=partner)
    bot = ROBOTS[robot](config, seed)
    obs, info = env.reset(seed=seed)
    hits = 0.0
    for _ in range(episodes * config.episode_steps):
        obs, r, _, _, info = env.step(bot.act(obs, info))
        hits += float(r.sum())
    return hits / (episodes * config.passes * num_envs)


def targets_played(
    config: CoPassConfig,
    robot: str = "oracle",
    num_envs: int = 64,
    episodes: int | None = None,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """The human's target at every step of one session per environment, against a scripted
    robot: ``targets`` (episodes, episode_steps - 1, num_envs), the target in force after
    steps 1 .. T-1 of each episode (the last step's info is the next episode's reset), and
    the humans' ``weights`` (num_envs, 3). ``episodes`` defaults to ``session_episodes``."""
    episodes = config.session_episodes if episodes is None else episodes
    env = CoPassVectorEnv(num_envs, config=config)
    bot = ROBOTS[robot](config, seed)
    obs, info = env.reset(seed=seed)
    weights = np.asarray(info["weights"]).copy()
    steps = config.episode_steps
    targets = np.zeros((episodes, steps - 1, num_envs), dtype=np.int64)
    for e in range(episodes):
        for t in range(steps):
            obs, _, _, _, info = env.step(bot.act(obs, info))
            if t < steps - 1:
                targets[e, t] = info["target"]
    return targets, weights


def drift_figures(targets: np.ndarray) -> dict[str, float]:
    """How much a session's humans change, from ``targets_played``: the share of humans whose
    episode target (its first pass's) changes at least once, and in at least half of the
    episode transitions; distinct targets per episode and per session (means over humans)."""
    first = targets[:, 0, :]  # the target set at step 1 of each episode, (E, B)
    changes = (first[1:] != first[:-1]).mean(axis=0) if len(first) > 1 else np.zeros(0)
    per_episode = [[len(np.unique(ep[:, b])) for b in range(ep.shape[1])] for ep in targets]
    flat = targets.reshape(-1, targets.shape[2])
    per_session = [len(np.unique(flat[:, b])) for b in range(flat.shape[1])]
    return {
        "changes_ever": float((changes > 0).mean()) if changes.size else 0.0,
        "changes_half": float((changes >= 0.5).mean()) if changes.size else 0.0,
        "distinct_per_episode": float(np.mean(per_episode)),
        "distinct_per_session": float(np.mean(per_session)),
    }
