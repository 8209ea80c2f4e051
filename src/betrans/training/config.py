"""A run's configuration: ``TrainConfig`` (every field validated, older configs migrated on
load) and the limits it checks against; ``robot_config``, the config a run's robot is built
from."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from betrans import devices, methods, partners
from betrans.agents.sac import SACConfig
from betrans.checks import check_int
from betrans.envs.config import PRESETS, CoPassConfig, move_human_settings
from betrans.options import coerce_all, option_table
from betrans.rundir import CHECKPOINT, CONFIG, DONE, RunFolderError, read_config

#: the largest seed: numpy and torch take 64-bit seeds, and sources derive seed + small offsets
MAX_SEED = 2**62


#: what loading a checkpoint of another run or layout into this one raises


SCHEDULES = {"step": (4, 1), "paper": (1000, 5)}  # (env steps per round, updates per round)


#: CoPassConfig fields that TrainConfig sets itself (not through ``env``)
ENV_SET_DIRECTLY = ("travel_steps", "n_targets", "preset", "humans", "partner", "partner_options")


@dataclass
class TrainConfig:
    """Everything that defines one run."""

    method: str = "oracle"
    """which latent source conditions SAC: oracle, sac, lili, rnn-lili, betrans"""
    preset: str = "fixed"
    """co-pass experiment preset: fixed, noisy, changing, long-history"""
    seed: int = 0
    """seed of the run (env, networks, sampling)"""
    steps: int = 50_000
    """environment steps to train for (summed over the parallel environments)"""
    travel_steps: int = 5
    """co-pass travel steps N (paper: 1..20)"""
    n_targets: int = 15
    """co-pass number of targets K (paper: 3..40)"""
    env: dict[str, Any] = field(default_factory=dict)
    """further CoPassConfig fields (e.g. obs_noise, passes, session_episodes, ball_observed)"""
    partner: str = "biased"
    """who plays the human in training, held-out evaluation and pre-training: biased (the paper's
    simulated human), replay (a recorded one), module:Class, or a name registered under the
    betrans.partners entry points (`betrans partners` lists them)"""
    partner_options: dict[str, Any] = field(default_factory=dict)
    """options of the partner (biased: population, lf_episodes, stochastic, drift)"""
    pretrain_data: str = ""
    """a dataset of recorded play (betrans.datasets: a name under the datasets folder, or a folder)
    that the method pre-trains on instead of random-action steps; "" = random steps"""
    num_envs: int = 4
    """environments stepped together for collection"""
    learning_starts: int = 2_000
    """random-action steps before learning starts"""
    schedule: str = "step"
    """update schedule: "step" (CleanRL: one SAC update per 4 env steps) or "paper" (five batches
    every 1000 env steps, paper section "RL method")"""
    update_every: int | None = None
    """env steps (summed over the parallel environments) between SAC update rounds; None: the
    schedule's (step: 4, paper: 1000)"""
    updates_per_round: int | None = None
    """SAC updates per round; None: the schedule's (step: 1, paper: 5)"""
    buffer_size: int = 200_000
    """replay capacity in transitions"""
    eval_every: int = 5_000
    """evaluate on held-out humans every this many env steps"""
    eval_envs: int = 16
    """held-out humans evaluated in parallel (each for one session)"""
    eval_episodes: int | None = None
    """episodes per held-out human per evaluation (one session). None: the preset's
    session_episodes, the whole session (10; 30 in long-history, so that its human's full
    10-episode window is in force for most of the evaluation)"""
    eval_seed: int = 1_000_003
    """seed of the held-out human stream (the same humans at every evaluation)"""
    threads: int = 1
    """torch threads (set deliberately: 1 is fastest for these small networks)"""
    device: str = "cpu"
    """where the networks and the hot path's tensors live: cpu, cuda or cuda:N, and on the command
    line also auto (cuda where torch sees a GPU, else cpu); the game, the replay buffer and the
    random streams stay on the CPU (betrans.devices)"""
    sac: SACConfig = field(default_factory=SACConfig)
    """discrete SAC hyperparameters"""
    latent: dict[str, Any] = field(default_factory=dict)
    """options of the method's latent source (`betrans methods` lists them)"""
    experiment: str = ""
    """name of the experiment this run belongs to (set by the grid runner; for analysis only)"""
    init_from: str = ""
    """a finished run folder whose robot this run starts from instead of fresh networks: its
    SAC agent (networks, temperature, optimisers) and latent source, built as that run built
    them, trained on with this run's partner (the robot's adaptation to another partner);
    no pre-training, the policy acts from the first step, the replay buffer starts empty;
    "" = fresh networks (betrans.training.adaptation)"""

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
        if not isinstance(self.init_from, str):
            raise ValueError(f'init_from must be a run folder or "", got {self.init_from!r}')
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
        self.env, self.partner_options = move_human_settings(
            self.env, self.partner_options, self.partner, "env"
        )

    # a pickled config (a grid worker's) carries its method's and its partner's registry
    # entries, so a method or partner registered at runtime in the parent is known in the
    # worker too
    def __getstate__(self) -> dict[str, Any]:
        return {
            **self.__dict__,
            "_method_entry": methods.find(self.method),
            "_partner_entry": partners.find(self.partner),
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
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
        """The fields as config.json holds them; ``init_from`` only where set, so that the
        config (and every key made from it) of a run trained from fresh networks is the one it
        had before the field existed."""
        d = asdict(self)
        if not d["init_from"]:
            del d["init_from"]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown TrainConfig fields: {sorted(unknown)}")
        return cls(**d)

    def run_name(self) -> str:
        return f"{self.preset}-{self.method}-s{self.seed}"


def robot_config(train: dict[str, Any]) -> TrainConfig:
    """The config the robot of a run (its config dict ``train``) is built from, whatever the
    partner it meets: the run's game and the history length its partner had
    (``lf_episodes``), with the default simulated human as partner (so the run's own partner
    is neither imported nor checked for trust). An adapted run's robot is its
    ``init_from`` robot's, built as that run built it."""
    init = train.get("init_from")
    if init:
        return robot_config(robot_train(Path(init), "init_from"))
    lf = dict(train.get("partner_options") or {}).get("lf_episodes")
    return TrainConfig.from_dict(with_partner(train, partners.DEFAULT, {"lf_episodes": lf}))


def with_partner(train: dict[str, Any], partner: str, options: dict[str, Any] | None) -> dict:
    """A run's config dict ``train`` with its partner replaced by ``partner`` with
    ``options``: the human's settings an older config kept among the game's (``env``) go
    with the run's own partner."""
    env, _ = move_human_settings(dict(train.get("env") or {}), {})  # the run's partner's
    return {**train, "env": env, "partner": partner, "partner_options": dict(options or {})}


def robot_train(run_dir: Path, what: str) -> dict[str, Any]:
    """The config dict of the finished run ``run_dir`` a robot is taken from; ``ValueError``
    naming ``what`` and the folder if it holds no finished run with a checkpoint."""
    if not (run_dir / CONFIG).is_file() or not (run_dir / CHECKPOINT).is_file():
        raise ValueError(
            f"{what} {str(run_dir)!r}: not a run folder with its {CONFIG} and {CHECKPOINT} (a "
            "robot to adapt is a trained run, with its checkpoint)"
        )
    if not (run_dir / DONE).is_file():
        raise ValueError(f"{what} {str(run_dir)!r}: the run is not finished (no {DONE})")
    try:
        return read_config(run_dir, values_only=True)["train"]
    except RunFolderError as err:
        raise ValueError(f"{what} {str(run_dir)!r}: {err}") from None
