"""Playing a robot: the rollout of the latent source and SAC in the vectorised game, the
held-out evaluation (``evaluate``), recorded sessions, and the data BeTrans pre-trains on."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from betrans import datasets, devices
from betrans.agents.sac import DiscreteSAC
from betrans.buffers import SequenceBuffer
from betrans.envs.config import CoPassConfig
from betrans.envs.copass import CoPassVectorEnv
from betrans.envs.core import N_ACTIONS, OBS_DIM
from betrans.latents import make_source
from betrans.latents.base import LatentSource, NoLatent
from betrans.robots import RandomRobot
from betrans.training.config import TrainConfig

#: ``act(x, obs, info) -> actions``: a robot's actions from its [observation, latent] input
#: ``x`` (and, for scripted robots, the observation and the ground-truth info)
Act = Any


def play_sessions(
    env_cfg: CoPassConfig,
    source: Any,
    act: Act,
    envs: int,
    episodes: int,
    seed: int,
    on_step: Any = None,
) -> np.ndarray:
    """Play ``episodes`` episodes (one session of humans) in ``envs`` environments of
    ``env_cfg`` (reset with ``seed``), the robot acting by ``act`` on the latents of
    ``source``; returns (envs * episodes,) returns, human-major. ``on_step(step)`` is called
    after every step with a ``PlayedStep`` (the recorder of ``betrans.datasets``)."""
    env = CoPassVectorEnv(envs, config=env_cfg)
    buffer = SequenceBuffer(episodes * env_cfg.episode_steps + 1, envs, OBS_DIM)
    rollout = Rollout(env, buffer, source, seed=seed)
    returns = np.zeros((episodes, envs))
    for e in range(episodes):
        for _ in range(env_cfg.episode_steps):
            x = rollout.policy_input()
            obs, info = rollout.obs, rollout.info
            action = np.asarray(act(x, obs, info), dtype=np.int64).reshape(envs)
            reward, done = rollout.step(action)
            returns[e] += reward
            if on_step is not None:
                on_step(PlayedStep(obs, action, reward, rollout.last_obs, done, info,
                                   rollout.last_info, rollout.z, rollout.env.core))  # fmt: skip
    return returns.T.reshape(-1)  # human-major: all episodes of human 0, then human 1, ...


def record_dataset(
    env_cfg: CoPassConfig,
    source: Any,
    act: Act,
    episodes: int,
    session: int,
    seed: int,
    name: str,
    root: str | Path | None = None,
    robot: str = "",
) -> Path:
    """Play ``episodes`` episodes of ``env_cfg`` (``ceil(episodes / session)`` humans in
    parallel, ``session`` episodes each, reset with ``seed``), the robot acting by ``act`` on
    ``source``'s latents (``play_sessions``), and write them as the Minari dataset ``name``
    (``betrans.datasets``) under ``root``."""
    ident = datasets.dataset_id(name)  # a bad name fails before anything is played
    root = datasets.datasets_root(root)  # absolute, once
    if (root / ident).exists():
        raise ValueError(f"dataset {ident} already exists in {root}")
    humans = max(1, math.ceil(episodes / session))
    rec = datasets.Recorder(robot=robot, seed=seed, limit=episodes)
    play_sessions(env_cfg, source, act, humans, session, seed, rec.on_step)
    return rec.write(name, root)


@dataclass
class PlayedStep:
    """One step of ``play_sessions`` for every environment: what the robot saw and did, the
    reward, the observation and info after it (the episode's last ones when ``done``), the
    latent it acted on and the game (``core``: its partner, config)."""

    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    done: bool
    info: dict[str, Any]
    next_info: dict[str, Any]
    latent: np.ndarray
    core: Any

    def first(self, k: int) -> PlayedStep:
        """This step of the first ``k`` environments alone (``core`` stays whole)."""
        n = len(self.action)

        def cut(v: Any) -> Any:
            if isinstance(v, dict):
                return {key: cut(x) for key, x in v.items()}
            if isinstance(v, np.ndarray) and v.ndim and v.shape[0] == n:
                return v[:k]
            return v

        return PlayedStep(
            *(cut(v) for v in (self.obs, self.action, self.reward, self.next_obs)),
            self.done, cut(self.info), cut(self.next_info), cut(self.latent), self.core,
        )  # fmt: skip


def greedy(agent: DiscreteSAC) -> Act:
    """The ``act`` of a SAC agent's greedy policy."""

    def act(x: np.ndarray, obs: np.ndarray, info: dict) -> np.ndarray:
        with torch.no_grad():
            return agent.act(torch.from_numpy(x), greedy=True).numpy()

    return act


def evaluate(
    cfg: TrainConfig,
    agent: DiscreteSAC,
    source: Any,
    episodes: int | None = None,
    *,
    env_cfg: CoPassConfig | None = None,
    envs: int | None = None,
    seed: int | None = None,
    on_step: Any = None,
    set_size: int | None = None,
    act: Act | None = None,
) -> np.ndarray:
    """Greedy returns (envs * episodes,) on held-out humans, one session each: by default
    the run's partner from the evaluation stream, ``eval_envs`` humans, ``eval_episodes``
    episodes (a session), reset with ``eval_seed``; ``env_cfg``, ``envs`` and ``seed``
    replace them (``betrans evaluate`` against another partner or a recording).

    ``set_size``: the humans played together (default ``envs``: one set). With it the
    humans are the first ``envs`` of sets of ``set_size`` (``human_set_seeds``): the first
    set reset with ``seed``, so ``set_size=cfg.eval_envs`` makes held-out human i the same
    human, and its returns the same, whatever ``envs`` (the first ``eval_envs`` are
    training's evaluation). ``act``: the robot instead of ``agent``'s greedy policy (e.g. with
    its input changed, ``benchmarks/bench_latent_use.py``)."""
    env_cfg, envs, episodes, seed = eval_settings(cfg, env_cfg, envs, episodes, seed)
    size = set_size or envs
    act, out = act or greedy(agent), []
    for start, set_seed in zip(range(0, envs, size), human_set_seeds(seed), strict=False):
        k = min(size, envs - start)
        step = on_step
        if on_step is not None and k < size:
            step = lambda s, k=k: on_step(s.first(k))  # noqa: E731
        returns = play_sessions(env_cfg, source, act, size, episodes, set_seed, step)
        out.append(returns.reshape(size, episodes)[:k].reshape(-1))
    return np.concatenate(out)


def eval_settings(
    cfg: TrainConfig,
    env_cfg: CoPassConfig | None = None,
    envs: int | None = None,
    episodes: int | None = None,
    seed: int | None = None,
) -> tuple[CoPassConfig, int, int, int]:
    """The game, humans, episodes and seed of a held-out evaluation (``evaluate``): those
    given, else the run's partner from the evaluation stream, ``eval_envs`` humans,
    ``eval_episodes`` episodes (or a session) and ``eval_seed``."""
    env_cfg = env_cfg if env_cfg is not None else cfg.env_config(humans="eval")
    episodes = episodes or cfg.eval_episodes or env_cfg.session_episodes
    return env_cfg, envs or cfg.eval_envs, episodes, cfg.eval_seed if seed is None else seed


def return_summary(returns: np.ndarray, passes: int) -> dict[str, float]:
    """Of played episodes' returns: ``return`` (their mean), ``return_se`` (its standard
    error; NaN for one episode) and ``hit_rate`` (the mean return over the ``passes`` of an
    episode)."""
    mean = float(returns.mean())
    se = float(returns.std(ddof=1) / np.sqrt(len(returns))) if len(returns) > 1 else float("nan")
    return {"return": mean, "return_se": se, "hit_rate": mean / passes}


def human_set_seeds(seed: int) -> Iterator[int]:
    """The reset seeds of the successive sets of held-out humans of ``evaluate``: ``seed``,
    then seeds drawn from it and the set's index."""
    yield seed
    j = 1
    while True:
        yield int(np.random.SeedSequence([seed, j]).generate_state(2, np.uint64)[0] >> 2)
        j += 1


def build_robot(cfg: TrainConfig, device: str | None = None) -> tuple[Any, DiscreteSAC]:
    """The run's latent source and SAC agent, initialised from its seed (torch is seeded;
    drawn on the CPU, so the same on every device), then moved to ``device`` (default: the
    run's, where this machine has it, else the CPU)."""
    torch.manual_seed(cfg.seed)
    source = make_source(cfg.method, OBS_DIM, N_ACTIONS, cfg.env_config(), cfg.latent, cfg.seed)
    if cfg.sac.latent_init != "zero":
        agent = DiscreteSAC(OBS_DIM + source.dim, N_ACTIONS, cfg.sac, latent_from=OBS_DIM)
    else:
        with torch.random.fork_rng(devices=[]):  # drawn as the plain SAC run of this seed
            torch.manual_seed(cfg.seed)
            agent = DiscreteSAC(OBS_DIM + source.dim, N_ACTIONS, cfg.sac, latent_from=OBS_DIM)
    device = devices.usable(cfg.device) if device is None else device
    return source.to(device), agent.to(device)


class Rollout:
    """A vector env, the buffer that records it, and the latent source acting on it."""

    def __init__(self, env: CoPassVectorEnv, buffer: SequenceBuffer, source: Any, seed: int):
        self.env, self.buffer, self.source = env, buffer, source
        self.obs, self.info = env.reset(seed=seed)
        everyone = np.ones(env.num_envs, dtype=bool)
        buffer.origins(everyone, everyone)
        self.ctx = source.new_context(buffer)
        self.z = None
        self.last_obs, self.last_info = self.obs, self.info  # after the last step (pre-reset)

    def policy_input(self) -> np.ndarray:
        """[observation, latent] of the live environments (the latent asked once per step)."""
        self.z = self.source.act(self.obs, self.info, self.buffer, self.ctx)
        return np.concatenate([self.obs, self.z], axis=1, dtype=np.float32)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        next_obs, reward, _, truncated, info = self.env.step(action)
        done = bool(truncated[0])
        final_obs = info["final_obs"] if done else next_obs
        final_target = info["final_info"]["target"] if done else info["target"]
        self.buffer.add(
            self.obs, action, reward, final_obs, truncated, self.info["target"], final_target
        )
        if done:
            new_session = np.asarray(info["episode"]) == 0
            self.buffer.origins(np.ones_like(new_session), new_session)
        self.last_obs = final_obs
        self.last_info = info["final_info"] if done else info
        self.obs, self.info = next_obs, info
        return reward, done


def collect_random(env_cfg: CoPassConfig, steps: int, n_envs: int, seed: int) -> SequenceBuffer:
    """``steps`` random-action co-pass steps (summed over ``n_envs`` environments, rounded up
    to whole lock-steps) in a buffer: envs reset with ``seed``, actions drawn from a numpy
    generator seeded with ``seed``, no latent."""
    return collect_robot(env_cfg, RandomRobot(env_cfg, seed), steps, n_envs, seed)


def collect_robot(
    env_cfg: CoPassConfig, robot: Any, steps: int, n_envs: int, seed: int, eps: float = 0.0
) -> SequenceBuffer:
    """``steps`` co-pass steps (summed over ``n_envs`` environments, rounded up to whole
    lock-steps) of a scripted robot's play (``betrans.robots``: ``robot.act(obs, info)``)
    in a buffer, each move replaced by a random one with probability ``eps``; envs reset
    with ``seed``, the random moves drawn from a generator seeded with ``seed``."""
    per_env = max(1, math.ceil(steps / n_envs))
    env = CoPassVectorEnv(n_envs, config=env_cfg)
    buffer = SequenceBuffer(per_env, n_envs, OBS_DIM)
    rollout = Rollout(env, buffer, NoLatent(OBS_DIM, N_ACTIONS, env_cfg), seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(per_env):
        a = robot.act(rollout.obs, rollout.info)
        if eps > 0:
            noisy = rng.random(n_envs) < eps
            a = np.where(noisy, rng.integers(0, N_ACTIONS, size=n_envs), a)
        rollout.step(a)
    return buffer


def pretrain(
    source: LatentSource, env_cfg: CoPassConfig, progress: bool = False, data: str = ""
) -> dict[str, float]:
    """Pre-train ``source`` on the data it asks for (``pretrain_data``): random-action steps
    from environments configured by ``env_cfg``, or, with ``data`` (a dataset name or folder,
    ``betrans.datasets``), the recorded play of that dataset instead; returns its final
    losses ({} if it asks none)."""
    request = source.pretrain_data()
    if request is None:
        return {}
    t0 = time.perf_counter()
    what = f"dataset {data}" if data else f"{request.steps} random-action steps"
    _say(progress, f"pre-training the latent source on {what}")
    if data:
        buffer = datasets.pretrain_buffer(data, env_cfg, request.steps)
    else:
        buffer = collect_random(env_cfg, request.steps, request.envs, request.seed)
    _say(progress, f"pre-training data ready: {buffer.size * buffer.num_envs} transitions")
    losses = source.pretrain(buffer, progress=progress)
    _say(progress, f"pre-trained in {time.perf_counter() - t0:.0f} s")
    return losses


def _say(progress: bool, message: str) -> None:
    """A progress line on stderr (with the run's progress bar)."""
    if progress:
        print(f"betrans: {message}", file=sys.stderr, flush=True)
