"""One training run: collect -> update the latent source -> update SAC -> evaluate.

A run is a pure function of its ``TrainConfig`` (seed included) that writes one run folder
(config.json, metrics.csv, returns.npz, tb/, checkpoint.pt, DONE; see ``betrans.rundir``).

Killing a run and starting the same command again resumes from the last checkpoint and ends
with the same metrics as an uninterrupted run (wall-clock columns aside). One process at a
time trains in a folder (it holds the folder's lock); a folder of another config is refused.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import pickle
import re
import sys
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from betrans import datasets, devices, methods, plain
from betrans.agents.sac import DiscreteSAC, SACConfig
from betrans.buffers import SequenceBuffer
from betrans.checks import check_int
from betrans.envs.config import PRESETS, CoPassConfig
from betrans.envs.copass import CoPassVectorEnv
from betrans.envs.core import N_ACTIONS, OBS_DIM
from betrans.latents import make_source
from betrans.latents.base import LatentSource, NoLatent
from betrans.options import coerce_all, option_table
from betrans.robots import RandomRobot
from betrans.rundir import (  # the run folder (its helpers are still importable from here)
    CHECKPOINT,
    CONFIG,
    DONE,
    METRICS,
    RETURNS,
    CheckpointError,
    RunFolderError,
    atomic_write_bytes,
    atomic_write_text,
    check_run,
    discard_unstarted,
    is_complete,
    locked,
    read_config,
    remove_stale_temps,
    run_dir_for,
    set_aside_checkpoint,
    write_done,
    write_metrics_csv,
)

#: the largest seed: numpy and torch take 64-bit seeds, and sources derive seed + small offsets
MAX_SEED = 2**62
#: what loading a checkpoint of another run or layout into this one raises
_MISFIT = (KeyError, IndexError, TypeError, ValueError, RuntimeError, AttributeError)
SCHEDULES = {"step": (4, 1), "paper": (1000, 5)}  # (env steps per round, updates per round)
#: CoPassConfig fields that TrainConfig sets itself (not through ``env``)
ENV_SET_DIRECTLY = ("travel_steps", "n_targets", "preset", "humans", "partner", "partner_options")


@dataclass
class TrainConfig:
    """Everything that defines one run."""

    # which latent source conditions SAC: oracle, sac, lili, rnn-lili, betrans
    method: str = "oracle"
    # co-pass experiment preset: fixed, noisy, changing, long-history
    preset: str = "fixed"
    # seed of the run (env, networks, sampling)
    seed: int = 0
    # environment steps to train for (summed over the parallel environments)
    steps: int = 50_000
    # co-pass travel steps N (paper: 1..20)
    travel_steps: int = 5
    # co-pass number of targets K (paper: 3..40)
    n_targets: int = 15
    # further CoPassConfig fields (e.g. obs_noise, passes, session_episodes, ball_observed)
    env: dict[str, Any] = field(default_factory=dict)
    # who plays the human in training, held-out evaluation and pre-training: biased (the
    # paper's simulated human), replay (a recorded one), module:Class, or a name registered
    # under the betrans.partners entry points (`betrans partners` lists them)
    partner: str = "biased"
    # options of the partner (biased: population, lf_episodes, stochastic, drift)
    partner_options: dict[str, Any] = field(default_factory=dict)
    # a dataset of recorded play (betrans.datasets: a name under the datasets folder, or a
    # folder) that the method pre-trains on instead of random-action steps; "" = random steps
    pretrain_data: str = ""
    # environments stepped together for collection
    num_envs: int = 4
    # random-action steps before learning starts
    learning_starts: int = 2_000
    # update schedule: "step" (CleanRL: one SAC update per 4 env steps) or "paper" (five
    # batches every 1000 env steps, paper section "RL method")
    schedule: str = "step"
    # env steps (summed over the parallel environments) between SAC update rounds; None: the
    # schedule's (step: 4, paper: 1000)
    update_every: int | None = None
    # SAC updates per round; None: the schedule's (step: 1, paper: 5)
    updates_per_round: int | None = None
    # replay capacity in transitions
    buffer_size: int = 200_000
    # evaluate on held-out humans every this many env steps
    eval_every: int = 5_000
    # held-out humans evaluated in parallel (each for one session)
    eval_envs: int = 16
    # episodes per held-out human per evaluation (one session). None: the preset's
    # session_episodes, the whole session (10; 30 in long-history, so that its human's full
    # 10-episode window is in force for most of the evaluation)
    eval_episodes: int | None = None
    # seed of the held-out human stream (the same humans at every evaluation)
    eval_seed: int = 1_000_003
    # torch threads (set deliberately: 1 is fastest for these small networks)
    threads: int = 1
    # where the networks and the hot path's tensors live: cpu, cuda or cuda:N, and on the
    # command line also auto (cuda where torch sees a GPU, else cpu); the game, the replay
    # buffer and the random streams stay on the CPU (betrans.devices)
    device: str = "cpu"
    # discrete SAC hyperparameters
    sac: SACConfig = field(default_factory=SACConfig)
    # options of the method's latent source (`betrans methods` lists them)
    latent: dict[str, Any] = field(default_factory=dict)
    # name of the experiment this run belongs to (set by the grid runner; for analysis only)
    experiment: str = ""

    def __post_init__(self) -> None:
        """Validate everything (method, options, types, ranges) before anything is written."""
        if isinstance(self.sac, dict):
            self.sac = SACConfig(**coerce_all(option_table(SACConfig), self.sac, "SAC option(s)"))
        if not isinstance(self.sac, SACConfig):
            raise ValueError(f"sac must be a SACConfig or a dict of its fields, got {self.sac!r}")
        method = methods.get(self.method)  # ValueError listing the registered methods
        for name in ("env", "latent", "partner_options"):
            if not isinstance(getattr(self, name), dict):
                raise ValueError(f"{name} must be a dict, got {getattr(self, name)!r}")
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {sorted(SCHEDULES)}, got {self.schedule!r}")
        for name in ("update_every", "updates_per_round"):
            if getattr(self, name) is not None:
                check_int(name, getattr(self, name), 1, 1_000_000)
        for name, lo in [
            ("steps", 1),
            ("num_envs", 1),
            ("learning_starts", 0),
            ("buffer_size", 1),
            ("eval_every", 1),
            ("eval_envs", 1),
            ("threads", 1),
            ("seed", 0),
            ("eval_seed", 0),
        ]:
            check_int(name, getattr(self, name), lo, MAX_SEED if "seed" in name else None)
        if self.eval_episodes is not None:
            check_int("eval_episodes", self.eval_episodes, 1)
        devices.check_name(self.device, "device")
        if not isinstance(self.pretrain_data, str):
            raise ValueError(
                f"pretrain_data must be a dataset name or folder, got {self.pretrain_data!r}"
            )
        self._move_human_settings()
        self.sac.validate()
        if self.buffer_size < self.sac.batch_size:
            raise ValueError(
                f"buffer_size must be >= sac.batch_size = {self.sac.batch_size} (a batch is drawn "
                f"from what the replay buffer holds), got {self.buffer_size}"
            )
        env_cfg = self.env_config()  # validates travel_steps, n_targets and the env overrides
        # checked, kept as given (config.json unchanged); make_source converts the strings
        method.check_options(self.latent, env_cfg)

    def _move_human_settings(self) -> None:
        """The simulated human's settings given among the game's (``env``, ``--env``, as
        before 0.3.0) become the partner's options, where the partner has them."""
        from betrans import partners
        from betrans.envs.config import HUMAN_KEYS

        moved = {k: self.env[k] for k in HUMAN_KEYS if k in self.env}
        if not moved:
            return
        table = partners.option_table(self.partner)
        for k in moved:
            if k not in table:
                raise ValueError(
                    f"env {k} is an option of the biased partner (--partner-opt {k}=...), and "
                    f"this run's partner {self.partner!r} has no such option (its options: "
                    f"{', '.join(sorted(table)) or 'none'})"
                )
            if k in self.partner_options:
                raise ValueError(f"{k} given twice: in env and in partner_options (--partner-opt)")
        self.env = {k: v for k, v in self.env.items() if k not in moved}
        self.partner_options = {**self.partner_options, **moved}

    # a pickled config (a grid worker's) carries its method's and its partner's registry
    # entries, so a method or partner registered at runtime in the parent is known in the
    # worker too
    def __getstate__(self) -> dict[str, Any]:
        from betrans import partners

        return {
            **self.__dict__,
            "_method_entry": methods.find(self.method),
            "_partner_entry": partners.find(self.partner),
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        from betrans import partners

        state = dict(state)
        entry = state.pop("_method_entry", None)
        if entry is not None and methods.find(entry.name) != entry:
            methods.register(entry, replace=True)
        kind = state.pop("_partner_entry", None)
        if kind is not None and partners.find(kind.name) != kind:
            partners.register(kind, replace=True)
        self.__dict__.update(state)

    def update_schedule(self) -> tuple[int, int]:
        """(env steps between SAC update rounds, updates per round)."""
        every, per_round = SCHEDULES[self.schedule]
        return self.update_every or every, self.updates_per_round or per_round

    def env_config(self, humans: str = "train") -> CoPassConfig:
        own = set(ENV_SET_DIRECTLY)
        allowed = {f.name for f in fields(CoPassConfig)} - own
        bad = sorted(set(self.env) - allowed)
        if bad:
            hints = [
                "humans is set by the trainer (train and eval streams) and cannot be overridden"
                if k == "humans"
                else "partner_options: set them with --partner-opt KEY=VALUE"
                if k == "partner_options"
                else f"{k}: set it directly (--{k.replace('_', '-')})"
                for k in bad
                if k in own
            ]
            raise ValueError(
                f"unknown co-pass option(s) {bad} in env; valid: {sorted(allowed)}"
                + (f" ({'; '.join(hints)})" if hints else "")
            )
        from betrans import partners

        table = {k: v for k, v in option_table(CoPassConfig).items() if k in allowed}
        kw = coerce_all(table, self.env, "co-pass option(s)")
        # typed here (strings as the CLI gives them), checked again by CoPassConfig
        options = partners.check_options(self.partner, self.partner_options)
        return CoPassConfig(
            travel_steps=self.travel_steps,
            n_targets=self.n_targets,
            preset=self.preset,
            humans=humans,
            partner=self.partner,
            partner_options=options,
            **kw,
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown TrainConfig fields: {sorted(unknown)}")
        return cls(**d)

    def run_name(self) -> str:
        return f"{self.preset}-{self.method}-s{self.seed}"


# ---------------------------------------------------------------------------- evaluation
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


# ---------------------------------------------------------------------------- the run
class Trainer:
    """The state of one run; ``run()`` drives it to the end, checkpointing as it goes."""

    def __init__(self, cfg: TrainConfig, run_dir: Path):
        self.cfg, self.run_dir = cfg, run_dir
        devices.check_available(cfg.device, "device (--device)")
        torch.set_num_threads(cfg.threads)
        self.rng = np.random.default_rng([cfg.seed, 7])
        self.gen = torch.Generator().manual_seed(cfg.seed)
        env_cfg = cfg.env_config()
        self.source, self.agent = build_robot(cfg, cfg.device)  # checked above
        if cfg.pretrain_data:  # checked before the run folder is made
            if self.source.pretrain_data() is None:
                raise ValueError(
                    f"method {cfg.method!r} does not pre-train (with these options): "
                    "pretrain_data (--pretrain-data) is for methods that do, e.g. betrans"
                )
            hint = (
                "--pretrain-data DIR/NAMESPACE/NAME-vN, the dataset's folder, or "
                f"${datasets.ENV_VAR}"
            )
            datasets.pretrain_recording(cfg.pretrain_data, env_cfg, hint=hint)  # all of it checked
        env = CoPassVectorEnv(cfg.num_envs, config=env_cfg)
        capacity = max(1, cfg.buffer_size // cfg.num_envs)
        self.buffer = SequenceBuffer(capacity, cfg.num_envs, OBS_DIM)
        self.rollout = Rollout(env, self.buffer, self.source, seed=cfg.seed)
        self.step = 0
        self.updates = 0
        self.update_credit = 0
        self.source_credit = 0
        self.next_eval = 0
        self.wall = 0.0
        self.rows: list[dict[str, Any]] = []
        self.returns: list[np.ndarray] = []
        self.train_returns: list[float] = []
        self.episode_return = np.zeros(cfg.num_envs)
        self.last_losses: dict[str, float] = {}
        self.pretrained = False

    # -- checkpointing: everything the loop needs to continue exactly, as tensors and plain
    # values (``betrans.plain``) so that loading runs no code from the file
    def state(self) -> dict[str, Any]:
        keep = ["step", "updates", "update_credit", "source_credit", "next_eval", "wall"]
        keep += ["rows", "returns", "train_returns", "episode_return", "last_losses"]
        keep += ["pretrained"]
        state = {
            "loop": {k: getattr(self, k) for k in keep},
            "rng": self.rng.bit_generator.state,
            "gen": self.gen.get_state(),
            "torch_rng": torch.get_rng_state(),
            "agent": self.agent.full_state(),
            "source": self.source.state_dict(),
            "buffer": self.buffer.state_dict(),
            "env": self.rollout.env.state_dict(),  # the env is rebuilt from the config
            "rollout": {"obs": self.rollout.obs, "info": self.rollout.info},
            "ctx": self.source.context_state(self.rollout.ctx),
        }
        return plain.encode(state, "checkpoint")

    def load(self, state: dict[str, Any]) -> None:
        """Restore ``state()`` (decoded: ``read_checkpoint`` gives it so)."""
        for k, v in state["loop"].items():
            setattr(self, k, v)
        self.rng.bit_generator.state = state["rng"]
        self.gen.set_state(state["gen"])
        torch.set_rng_state(state["torch_rng"])
        self.agent.load_full_state(state["agent"])
        self.source.load_state_dict(state["source"])
        self.buffer.load_state_dict(state["buffer"])
        self.rollout.env.load_state_dict(state["env"])
        self.rollout.obs = state["rollout"]["obs"]
        self.rollout.info = state["rollout"]["info"]
        self.rollout.ctx = self.source.load_context(self.rollout.ctx, state["ctx"])

    def load_checkpoint(self, path: Path) -> None:
        """Continue from the checkpoint at ``path``; ``CheckpointError`` (naming the file) if
        it is unreadable or does not fit this run."""
        state = read_checkpoint(path)
        try:
            self.load(state)
        except _MISFIT as err:
            raise CheckpointError(_unusable(path, "does not fit this run", err)) from None

    def save_checkpoint(self) -> None:
        buf = io.BytesIO()
        torch.save(self.state(), buf)
        atomic_write_bytes(self.run_dir / CHECKPOINT, buf.getvalue())

    # -- one SAC update on a sampled batch
    def sample_batch(self) -> tuple[torch.Tensor, ...]:
        """The next SAC batch (x, a, r, x_next, terminated), sampled with the run's rng and
        its latents from the source; counts the update it is for."""
        g, env = self.buffer.sample(self.rng, self.cfg.sac.batch_size)
        z, z_next = self.source.sac_latents(self.buffer, g, env)
        s = self.buffer.slot(g)
        b = self.buffer
        x = torch.cat([torch.from_numpy(b.obs[s, env]), z], dim=1)
        x_next = torch.cat([torch.from_numpy(b.next_obs[s, env]), z_next], dim=1)
        a = torch.from_numpy(b.action[s, env])
        r = torch.from_numpy(b.reward[s, env])
        terminated = torch.zeros_like(r)  # co-pass episodes end by time limit only
        self.updates += 1
        return x, a, r, x_next, terminated

    def sac_update(self) -> dict[str, float]:
        return self.agent.update(*self.sample_batch())

    def pretrain_once(self, writer: Any, progress: bool) -> None:
        """Pre-train the source (once per run: a resumed run has done it)."""
        if self.pretrained:
            return
        t0 = time.perf_counter()
        data = self.cfg.pretrain_data
        for k, v in pretrain(self.source, self.cfg.env_config(), progress, data).items():
            writer.add_scalar(f"pretrain/{k}", v, 0)
        self.wall += time.perf_counter() - t0
        self.pretrained = True

    def rounds_due(self) -> tuple[int, int]:
        """(SAC updates, source update rounds) due after the collect step just taken."""
        cfg = self.cfg
        if self.step < cfg.learning_starts:
            return 0, 0
        every, per_round = cfg.update_schedule()
        self.update_credit += cfg.num_envs
        sac, self.update_credit = divmod(self.update_credit, every)
        rounds = 0
        if self.source.update_every:
            self.source_credit += cfg.num_envs
            rounds, self.source_credit = divmod(self.source_credit, self.source.update_every)
        return sac * per_round, rounds

    def run(self, progress: bool = True, until: int | None = None) -> dict[str, Any]:
        """Train to ``cfg.steps``, or stop at ``until`` env steps and go on from there at the
        next call (the same numbers as one call: benchmarks interleave runs this way);
        returns the last evaluation's row."""
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        cfg = self.cfg
        stop = cfg.steps if until is None else min(until, cfg.steps)
        writer = SummaryWriter(str(self.run_dir / "tb"), purge_step=self.step or None)
        self.pretrain_once(writer, progress)
        bar = tqdm(
            total=cfg.steps,
            initial=self.step,
            disable=not progress,
            desc=cfg.run_name(),
            unit="step",
            dynamic_ncols=True,
        )
        t_start = time.perf_counter() - self.wall
        while True:
            if self.step >= self.next_eval:
                self.wall = time.perf_counter() - t_start
                row = self.evaluate_now(writer)
                bar.set_postfix(ret=f"{row['eval_return']:.2f}", hit=f"{row['eval_hit_rate']:.2f}")
                self.save_checkpoint()
            if self.step >= stop:
                break
            self.collect_step()
            sac, rounds = self.rounds_due()
            for _ in range(sac):
                self.last_losses.update(self.sac_update())
            self.update_source(rounds)
            bar.update(cfg.num_envs)
        self.wall = time.perf_counter() - t_start
        bar.close()
        writer.close()
        return self.rows[-1]

    def update_source(self, rounds: int) -> None:
        for _ in range(rounds):
            self.last_losses.update(self.source.update(self.buffer, self.rng))

    def collect_step(self) -> None:
        x = self.rollout.policy_input()
        action = self.random_action()
        if action is None:
            with torch.no_grad():
                action = self.agent.act(torch.from_numpy(x), generator=self.gen).numpy()
        self.take_step(action)

    def random_action(self) -> np.ndarray | None:
        """The random actions of a step before ``learning_starts``; None after it."""
        if self.step < self.cfg.learning_starts:
            return self.rng.integers(0, N_ACTIONS, size=self.cfg.num_envs)
        return None

    def take_step(self, action: np.ndarray) -> None:
        cfg = self.cfg
        reward, done = self.rollout.step(action)
        self.episode_return += reward
        if done:
            self.train_returns += self.episode_return.tolist()
            self.train_returns = self.train_returns[-100:]
            self.episode_return[:] = 0
        self.step += cfg.num_envs

    def evaluate_now(self, writer: Any) -> dict[str, Any]:
        cfg = self.cfg
        returns = evaluate(cfg, self.agent, self.source)
        scores = return_summary(returns, cfg.env_config().passes)
        row: dict[str, Any] = {
            "env_step": self.step,
            "wall_s": round(self.wall, 3),
            "updates": self.updates,
            **{f"eval_{k}": scores[k] for k in ("return", "return_se", "hit_rate")},
            "train_return": float(np.mean(self.train_returns)) if self.train_returns else np.nan,
        }
        row.update({k: float(v) for k, v in self.last_losses.items()})
        self.rows.append(row)
        self.returns.append(returns)
        for k, v in row.items():
            if k != "env_step":
                writer.add_scalar(k, v, self.step)
        self.write_results()
        self.next_eval += cfg.eval_every
        return row

    def write_results(self) -> None:
        """metrics.csv and returns.npz of every evaluation so far (atomically)."""
        write_metrics_csv(self.run_dir / METRICS, self.rows)
        buf = io.BytesIO()
        np.savez(buf, env_step=[r["env_step"] for r in self.rows], returns=np.stack(self.returns))
        atomic_write_bytes(self.run_dir / RETURNS, buf.getvalue())


class RunPolicy:
    """The greedy robot of a run folder (trained, or as initialised when ``trained=False``),
    as a ``policy(obs, info)`` for ``betrans.envs.render.record_rollout``; its ``on_step``
    keeps the history its latent source reads.

    ``partner`` (with ``partner_options``) replaces the run's partner in ``cfg``, for a
    robot that meets another: the run's own is then neither imported nor checked for trust.
    The robot is built as it was trained, from the game's settings and the history length
    its run had (``lf_episodes``, which sizes the latent's window), whatever the partner."""

    def __init__(
        self,
        run_dir: Path | str,
        trained: bool = True,
        num_envs: int = 1,
        partner: str | None = None,
        partner_options: dict[str, Any] | None = None,
    ):
        train = read_config(Path(run_dir), values_only=partner is not None)["train"]
        robot_cfg = None
        if partner is not None:
            from betrans.envs.config import HUMAN_KEYS  # the run's partner's, given in env
            from betrans.partners import DEFAULT as DEFAULT_PARTNER

            own = train
            env = {k: v for k, v in dict(train.get("env") or {}).items() if k not in HUMAN_KEYS}
            train = {**train, "env": env, "partner": partner}
            train["partner_options"] = dict(partner_options or {})
            # (``read_config`` moved a pre-0.3.0 run's lf_episodes from env to its options)
            lf = dict(own.get("partner_options") or {}).get("lf_episodes")
            robot_cfg = TrainConfig.from_dict(
                {**train, "partner": DEFAULT_PARTNER, "partner_options": {"lf_episodes": lf}}
            )
        self.cfg = TrainConfig.from_dict(train)
        env_cfg = self.cfg.env_config()
        self.source, self.agent = build_robot(robot_cfg or self.cfg)  # as the run began
        if trained:
            path = Path(run_dir) / CHECKPOINT
            state = read_checkpoint(path)
            try:
                self.agent.load_full_state(state["agent"])
                self.source.load_state_dict(state["source"])
            except _MISFIT as err:
                raise CheckpointError(_unusable(path, "does not fit this run", err)) from None
        capacity = 50 * env_cfg.episode_steps
        self.buffer = SequenceBuffer(capacity, num_envs, OBS_DIM)
        everyone = np.ones(num_envs, dtype=bool)
        self.buffer.origins(everyone, everyone)
        self.ctx = self.source.new_context(self.buffer)

    def __call__(self, obs: np.ndarray, info: dict) -> np.ndarray:
        z = self.source.act(obs, info, self.buffer, self.ctx)
        x = torch.from_numpy(np.concatenate([obs, z], axis=1, dtype=np.float32))
        with torch.no_grad():
            return self.agent.act(x, greedy=True).numpy()

    def on_step(self, obs, action, reward, next_obs, truncated, info, next_info) -> None:
        done = np.full(len(action), bool(truncated))
        self.buffer.add(obs, action, reward, next_obs, done, info["target"], next_info["target"])
        if truncated:  # the next episode of the same session (record_rollout continues it)
            self.buffer.origins(np.ones_like(done), np.zeros_like(done))


def evaluate_run(run_dir: Path | str, episodes: int | None = None) -> dict[str, float]:
    """The held-out evaluation of a run folder's trained robot, as at its last evaluation
    (the same humans, seed and settings): ``eval_return`` and ``eval_hit_rate``."""
    policy = RunPolicy(run_dir)
    returns = evaluate(policy.cfg, policy.agent, policy.source, episodes)
    scores = return_summary(returns, policy.cfg.env_config().passes)
    return {"eval_return": scores["return"], "eval_hit_rate": scores["hit_rate"]}


#: the files of a run folder an exported robot keeps besides its slim checkpoint
EXPORTED = (CONFIG, METRICS, RETURNS, DONE)


def export_robot(run_dir: Path | str, out: Path | str) -> Path:
    """Write ``out``: a run folder of ``run_dir``'s trained robot with what acting needs.

    It keeps config.json, metrics.csv, returns.npz and DONE and writes a checkpoint of the
    networks alone (no replay buffer, optimizer moments, latent store or env state), so it
    is a few hundred kB to a few MB; ``RunPolicy``, ``betrans play --robot`` and
    ``evaluate_run`` load it like any run folder. Training cannot resume from it."""
    run_dir, out = Path(run_dir), Path(out)
    if not (run_dir / DONE).is_file():
        raise RunFolderError(f"{run_dir} is not a finished run (no {DONE}): nothing to export")
    if out.resolve() == run_dir.resolve():
        raise RunFolderError(
            f"--out must be another folder than the run {run_dir} (the robot-only checkpoint "
            "would replace the one the run resumes from)"
        )
    policy = RunPolicy(run_dir)
    state = {
        "loop": {"exported_from": str(run_dir)},  # marks a robot-only checkpoint
        "agent": policy.agent.acting_state(),
        "source": policy.source.acting_state(),
    }
    out.mkdir(parents=True, exist_ok=True)
    for name in EXPORTED:
        if (run_dir / name).is_file():
            atomic_write_bytes(out / name, (run_dir / name).read_bytes())
    buf = io.BytesIO()
    torch.save(plain.encode(state, "exported robot"), buf)
    atomic_write_bytes(out / CHECKPOINT, buf.getvalue())
    return out


def _unusable(path: Path, what: str, err: BaseException) -> str:
    """One line: the file, what is wrong, the cause's first line, what to do."""
    cause = (str(err).strip().splitlines() or [""])[0][:200]
    cause = f"{type(err).__name__}: {cause}" if cause else type(err).__name__
    return (
        f"{path} {what} ({cause}); rerun `betrans train` with --restart to move it aside "
        "and train the run from the start"
    )


def _cause(err: Exception) -> Exception:
    """torch's error on a bad file, shortened to what went wrong: its weights-only errors
    begin with advice (load with weights_only=False) that must not be repeated here."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(err))
    found = re.search(r"unsupported (?:global: )?GLOBAL (\S+)", text, re.IGNORECASE)
    if found:
        return pickle.UnpicklingError(
            f"it would import {found.group(1)}: not only tensors and plain values (a crafted "
            "file, or a checkpoint of an older betrans, which pickled the env)"
        )
    found = re.search(r"WeightsUnpickler error:\s*(.+)", text)
    if found:
        return pickle.UnpicklingError(found.group(1).strip())
    if text.startswith("Weights only load failed"):
        return pickle.UnpicklingError("not only tensors and plain values")
    try:
        return type(err)(text.split(". ")[0]) if text else err
    except Exception:  # an exception type that takes other arguments
        return RuntimeError(text.split(". ")[0])


def read_checkpoint(path: Path | str) -> dict[str, Any]:
    """A run's checkpoint, decoded (``betrans.plain``). Loaded with ``weights_only=True``: a
    crafted file runs no code. ``CheckpointError`` naming the file if it is missing, empty,
    truncated, garbage, holds anything but tensors and plain values, or is no checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path} is missing (the run has not reached its first evaluation)")
    try:
        if path.stat().st_size == 0:
            raise CheckpointError(_unusable(path, "is empty", EOFError("0 bytes")))
        state = torch.load(path, map_location="cpu", weights_only=True)
    except CheckpointError:
        raise
    except Exception as err:  # torch raises many kinds on a bad file; all mean "unusable"
        raise CheckpointError(_unusable(path, "is corrupt or unsafe", _cause(err))) from None
    if not isinstance(state, dict) or not {"loop", "agent", "source"} <= set(state):
        what = f"a {type(state).__name__} without loop, agent and source"
        raise CheckpointError(_unusable(path, "is no betrans checkpoint", TypeError(what)))
    try:
        return plain.decode(state)
    except Exception as err:  # a malformed array entry
        raise CheckpointError(_unusable(path, "is no betrans checkpoint", err)) from None


def train(cfg: TrainConfig, out: Path | str, progress: bool = True, restart: bool = False) -> Path:
    """Train one run into ``out/<preset>-<method>-s<seed>``; resume or skip as needed.

    Raises ``betrans.rundir.RunFolderError`` (a ``ValueError``) if the folder holds another
    config or a garbled config.json or DONE, ``RunLockedError`` if another process is
    training in it, and ``CheckpointError`` if its checkpoint.pt cannot be loaded; with
    ``restart=True`` such a checkpoint is moved aside instead (``checkpoint.pt.corrupt-<time>``,
    its metrics.csv, returns.npz and tb/ deleted) and the run starts over."""
    run_dir = run_dir_for(cfg, out)
    if check_run(run_dir, config_of(cfg)["train"]):
        return run_dir  # finished, with this config
    # the latent source checks its own ranges when built: build the trainer (it writes
    # nothing; no pre-training yet) before anything is written, so a bad option leaves no
    # folder behind
    trainer: Trainer | None = Trainer(cfg, run_dir)
    made = not run_dir.exists()
    run_dir.mkdir(parents=True, exist_ok=True)
    with locked(run_dir), undone_on_failure(run_dir, made):
        trainer = open_run(trainer, restart)
        if trainer is not None:
            finish_run(trainer, trainer.run(progress=progress))
    return run_dir


@contextlib.contextmanager
def undone_on_failure(run_dir: Path, made: bool) -> Iterator[None]:
    """Hold (with the folder's lock) while a run is opened and trained: if it fails before
    its first checkpoint (a partner that raises on its first call, an error in
    pre-training), and the folder held no config.json before, remove what it wrote
    (``rundir.discard_unstarted``), so that no half-made folder refuses the next command.
    A run with a checkpoint is kept: it resumes from it."""
    fresh = not (run_dir / CONFIG).exists()
    try:
        yield
    except BaseException:
        if fresh and not (run_dir / CHECKPOINT).exists():
            discard_unstarted(run_dir, made)
        raise


def config_of(cfg: TrainConfig) -> dict[str, Any]:
    """What a run folder's config.json holds."""
    import betrans

    return {"betrans_version": betrans.__version__, "train": cfg.to_dict()}


def open_run(trainer: Trainer, restart: bool = False) -> Trainer | None:
    """Make ``trainer`` continue its run folder (call with the folder's lock held): None if
    another process finished the run meanwhile; else config.json written and the checkpoint,
    if any, loaded (or, with ``restart``, an unusable one moved aside and a fresh trainer
    returned)."""
    cfg, run_dir = trainer.cfg, trainer.run_dir
    config = config_of(cfg)
    if check_run(run_dir, config["train"]):  # another process finished it meanwhile
        return None
    if is_complete(run_dir):  # finished at a smaller budget: it runs on (rundir.runs_on)
        (run_dir / DONE).unlink()  # first: a kill before the new config.json leaves it unfinished
    remove_stale_temps(run_dir)
    ckpt = run_dir / CHECKPOINT
    if ckpt.exists() and (run_dir / CONFIG).exists():  # continued: keep who trained it
        old = read_config(run_dir, values_only=True)
        versions = list(old.get("trained_with") or [old.get("betrans_version")])
        versions += [] if config["betrans_version"] in versions else [config["betrans_version"]]
        if len(versions) > 1:
            config["trained_with"] = versions
    atomic_write_text(run_dir / CONFIG, json.dumps(config, indent=2, default=str))
    if ckpt.exists():
        try:
            trainer.load_checkpoint(ckpt)
        except CheckpointError:
            if not restart:
                raise
            aside = set_aside_checkpoint(run_dir)
            print(
                f"betrans: moved the unusable {ckpt} to {aside.name}; training from the start",
                file=sys.stderr,
            )
            trainer = Trainer(cfg, run_dir)  # a failed load may have changed the old one
        else:
            trainer.write_results()  # a kill may have left them behind the checkpoint
    return trainer


def finish_run(trainer: Trainer, final: dict[str, Any]) -> None:
    """Mark the run finished: DONE holds its last evaluation and the digest of its files."""
    write_done(trainer.run_dir, final)
