"""Co-pass settings: every knob the paper varies, validated, and the four experiment presets."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

from betrans.checks import check_bool, check_int, is_real
from betrans.humans.population import HumanPopulation

#: The paper's experiments (section "Experiment"): how the simulated human behaves.
PRESETS: dict[str, dict[str, Any]] = {
    # 1. the target is constant within an episode and changes between episodes
    "fixed": {"target_changes": "episode", "obs_noise": 0.0, "lf_episodes": 1},
    # 2. as fixed, plus Gaussian noise on the observed ball position (variance 1 col, 0.5 row)
    "noisy": {"target_changes": "episode", "obs_noise": 1.0, "lf_episodes": 1},
    # 3. the target is chosen anew at every robot hit or miss
    "changing": {"target_changes": "pass", "obs_noise": 0.0, "lf_episodes": 1},
    # 4. z_lf depends on the previous 10 episodes; short episodes so the history fits a window
    "long-history": {
        "target_changes": "episode",
        "obs_noise": 0.0,
        "lf_episodes": 10,
        "passes": 1,
        "session_episodes": 30,
    },
}

#: Paper's noise: variance 1 unit in x (columns) and 0.5 unit in y (rows).
NOISE_VARIANCE = (1.0, 0.5)


@dataclass(frozen=True)
class CoPassConfig:
    """All settings of one co-pass game (see docs/copass.md).

    ``preset`` fills ``target_changes``, ``obs_noise`` and ``lf_episodes`` (and, for
    long-history, ``passes`` and ``session_episodes``) unless they are given explicitly.
    """

    travel_steps: int = 5  # N: steps the ball needs between the paddles (paper: 1..20)
    n_targets: int = 15  # K: target rows on the robot's side (paper: 3..40)
    passes: int | None = None  # human passes per episode (default 5)
    preset: str = "fixed"
    target_changes: str | None = None  # "episode" or "pass"
    obs_noise: float | None = None  # scale of the paper's observation noise (0 = none)
    ball_observed: bool = True  # False hides the ball from the robot
    lf_episodes: int | None = None  # episodes z_lf looks back over
    session_episodes: int | None = None  # consecutive episodes with the same human (default 10)
    population: HumanPopulation = field(default_factory=HumanPopulation)
    stochastic: bool = False  # sample the target from the mixture instead of its argmax
    # shift z_lf and z_hf by per-human offsets so the human keeps changing (docs/copass.md);
    # False: the first-wave human, which stops changing against a robot that intercepts
    drift: bool = True
    humans: str = "train"  # random stream of the humans: "train" or held-out "eval"
    history_memory: int = 10  # episodes of arrivals a partner is shown

    def __post_init__(self) -> None:
        if not isinstance(self.preset, str) or self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        defaults = {"passes": 5, "session_episodes": 10, **PRESETS[self.preset]}
        for key, value in defaults.items():
            if getattr(self, key) is None:
                object.__setattr__(self, key, value)
        for name, lo, hi in [
            ("travel_steps", 1, 20),
            ("n_targets", 3, 40),
            ("passes", 1, 1000),
            ("lf_episodes", 1, 1000),
            ("session_episodes", 1, None),
            ("history_memory", 1, 1000),
        ]:
            object.__setattr__(self, name, check_int(name, getattr(self, name), lo, hi))
        if not isinstance(self.target_changes, str) or self.target_changes not in (
            "episode",
            "pass",
        ):
            raise ValueError(
                f"target_changes must be 'episode' or 'pass', got {self.target_changes!r}"
            )
        noise = self.obs_noise
        if not is_real(noise) or not noise >= 0:
            raise ValueError(f"obs_noise must be a finite number >= 0, got {noise!r}")
        object.__setattr__(self, "obs_noise", float(noise))
        if not isinstance(self.humans, str) or self.humans not in ("train", "eval"):
            raise ValueError(f"humans must be 'train' or 'eval', got {self.humans!r}")
        if isinstance(self.population, dict):
            object.__setattr__(self, "population", HumanPopulation.from_dict(self.population))
        if not isinstance(self.population, HumanPopulation):
            raise ValueError(f"population must be a HumanPopulation, got {self.population!r}")
        for name in ("ball_observed", "stochastic", "drift"):
            object.__setattr__(self, name, check_bool(name, getattr(self, name)))

    @property
    def episode_steps(self) -> int:
        """Steps per episode: N+1 before the serve, then 2N per pass, less the last return."""
        return 2 * self.travel_steps * self.passes + 1

    @property
    def difficulty(self) -> float:
        """The paper's task difficulty ratio K / N."""
        return self.n_targets / self.travel_steps

    @property
    def centre(self) -> int:
        return (self.n_targets - 1) // 2

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CoPassConfig:
        d = dict(d)
        if isinstance(d.get("population"), dict):
            pop = dict(d["population"])
            if pop.get("weights") is not None:
                pop["weights"] = tuple(pop["weights"])
            d["population"] = HumanPopulation.from_dict(pop)
        return cls(**d)

    def replace(self, **changes: Any) -> CoPassConfig:
        """A copy with ``changes``; a new ``preset`` re-derives the fields it fills."""
        if "preset" in changes and changes["preset"] != self.preset:
            derived = {"passes", "session_episodes", *PRESETS[self.preset]}
            changes = {**{k: None for k in derived}, **changes}
        return replace(self, **changes)
