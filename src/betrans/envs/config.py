"""Co-pass settings: every knob the paper varies, validated, and the four experiment presets."""

from __future__ import annotations

import json
from dataclasses import InitVar, asdict, dataclass, field, is_dataclass, replace
from typing import Any

from betrans import partners
from betrans.checks import check_bool, check_int, is_real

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

#: the simulated human's own settings: options of the ``biased`` partner since betrans 0.3.0
#: (``partner_options``); before, fields of the co-pass config (still accepted as arguments)
HUMAN_KEYS = ("population", "lf_episodes", "stochastic", "drift")
#: preset keys that are the human's (the default of the partner's option of that name)
_PRESET_HUMAN = ("lf_episodes",)

#: Paper's noise: variance 1 unit in x (columns) and 0.5 unit in y (rows).
NOISE_VARIANCE = (1.0, 0.5)


@dataclass(frozen=True)
class CoPassConfig:
    """All settings of one co-pass game (see docs/copass.md) and who plays the human.

    ``preset`` fills ``target_changes``, ``obs_noise`` (and, for long-history, ``passes`` and
    ``session_episodes``) unless they are given explicitly, and the human's look-back
    ``lf_episodes`` unless the partner's options give it.

    ``partner`` names the human (``betrans.partners``: ``biased``, the paper's simulated human,
    by default; ``module:Class``; a registered name) and ``partner_options`` its options. The
    simulated human's settings ``population``, ``lf_episodes``, ``stochastic`` and ``drift``
    are ``biased`` options; as arguments here they still work (they go to
    ``partner_options``) and read back as properties of the options in force.
    """

    travel_steps: int = 5
    """N: steps the ball needs between the paddles (paper: 1..20)"""
    n_targets: int = 15
    """K: target rows on the robot's side (paper: 3..40)"""
    passes: int | None = None
    """human passes per episode (default 5)"""
    preset: str = "fixed"
    """the paper's setting: fixed, noisy, changing or long-history (docs/copass.md)"""
    target_changes: str | None = None
    """when the human picks a new target: "episode" or "pass" (None: the preset's)"""
    obs_noise: float | None = None
    """scale of the paper's observation noise (0 = none)"""
    ball_observed: bool = True
    """False hides the ball from the robot"""
    session_episodes: int | None = None
    """consecutive episodes with the same human (default 10)"""
    humans: str = "train"
    """random stream of the humans: "train" or the held-out "eval" """
    history_memory: int = 10
    """episodes of arrivals a partner is shown"""
    partner: str = partners.DEFAULT
    """who plays the human: biased (the paper's simulated human), module:Class or a name registered
    under betrans.partners (betrans.partners)"""
    partner_options: dict[str, Any] = field(default_factory=dict)
    """the partner's options (biased: population, lf_episodes, stochastic, drift)"""
    population: InitVar[Any] = None
    """a setting of the biased human (a partner option since 0.3.0), still accepted as an
    argument: it goes to partner_options"""
    lf_episodes: InitVar[Any] = None
    """as ``population``"""
    stochastic: InitVar[Any] = None
    """as ``population``"""
    drift: InitVar[Any] = None
    """as ``population``"""

    def __post_init__(self, population, lf_episodes, stochastic, drift) -> None:
        if not isinstance(self.preset, str) or self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        defaults = {"passes": 5, "session_episodes": 10, **PRESETS[self.preset]}
        for key, value in defaults.items():
            if key not in _PRESET_HUMAN and getattr(self, key) is None:
                object.__setattr__(self, key, value)
        for name, lo, hi in [
            ("travel_steps", 1, 20),
            ("n_targets", 3, 40),
            ("passes", 1, 1000),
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
        object.__setattr__(self, "ball_observed", check_bool("ball_observed", self.ball_observed))
        if not isinstance(self.partner_options, dict):
            raise ValueError(f"partner_options must be a dict, got {self.partner_options!r}")
        given = dict(population=population, lf_episodes=lf_episodes, stochastic=stochastic)
        given["drift"] = drift
        given = {k: v for k, v in given.items() if v is not None}
        _, options = move_human_settings(given, self.partner_options, self.partner, "argument")
        typed = partners.check_options(self.partner, options, convert=False)
        object.__setattr__(self, "partner_options", typed)
        lf = self.partner_settings().get("lf_episodes")
        if isinstance(lf, int) and lf > self.history_memory:
            # the partner sees only history_memory episodes: its z_lf would be cut short
            raise ValueError(
                f"lf_episodes={lf} reads more episodes than co-pass shows the partner "
                f"(history_memory={self.history_memory}); give history_memory >= {lf}"
            )

    def partner_settings(self) -> dict[str, Any]:
        """Every option of the partner in force (defaults, the preset's look-back, given)."""
        return partners.settings(
            self.partner, self.partner_options, {"lf_episodes": self.lf_episodes}
        )

    def __hash__(self) -> int:  # partner_options is a dict: hash the config's JSON form
        return hash(json.dumps(self.to_dict(), sort_keys=True, default=str))

    def canonical(self) -> dict[str, Any]:
        """``to_dict()`` with every partner option in force: two configs of the same game and
        human compare equal in this form, however their options were given."""
        settings = {
            k: asdict(v) if is_dataclass(v) else v for k, v in self.partner_settings().items()
        }
        return {**self.to_dict(), "partner_options": settings}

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
        """A config from ``to_dict()`` (or one of before 0.3.0, with the human's fields)."""
        d = upgrade_dict(d)
        options = dict(d.get("partner_options") or {})
        pop = options.get("population")
        if isinstance(pop, dict) and pop.get("weights") is not None:
            options["population"] = {**pop, "weights": tuple(pop["weights"])}
        return cls(**{**d, "partner_options": options})

    def replace(self, **changes: Any) -> CoPassConfig:
        """A copy with ``changes``; a new ``preset`` re-derives the fields it fills; the
        human's settings (``drift=...``) go to the partner's options."""
        if "preset" in changes and changes["preset"] != self.preset:
            derived = {"passes", "session_episodes", *PRESETS[self.preset]} - set(_PRESET_HUMAN)
            changes = {**{k: None for k in derived}, **changes}
        options = changes.get("partner_options", self.partner_options)
        changes, options = move_human_settings(changes, options)
        changes["partner_options"] = options
        # (dataclasses.replace would pass the properties' values as the InitVar arguments)
        return replace(self, **changes, **dict.fromkeys(HUMAN_KEYS))


def _lf_episodes(self: CoPassConfig) -> int:
    """Episodes of history the human reads: the partner's ``lf_episodes`` option when it is
    given, else the preset's (10 in long-history, 1 elsewhere); the methods size their
    look-back from it."""
    given = self.partner_options.get("lf_episodes")
    return int(given) if given is not None else int(PRESETS[self.preset]["lf_episodes"])


def _human_setting(name: str) -> property:
    def get(self: CoPassConfig) -> Any:
        return self.partner_settings().get(name)

    get.__doc__ = f"The partner's ``{name}`` option in force (None if it has none)."
    return property(get)


# read-only views of the biased human's settings (fields before 0.3.0); set after the class
# is made, so that the dataclass keeps their InitVar arguments
for _name in ("population", "stochastic", "drift"):
    setattr(CoPassConfig, _name, _human_setting(_name))
CoPassConfig.lf_episodes = property(_lf_episodes)  # type: ignore[assignment]


def upgrade_dict(d: dict[str, Any]) -> dict[str, Any]:
    """A ``CoPassConfig.to_dict()`` of before 0.3.0 (the human's settings among the game's) in
    the current layout: those settings moved into ``partner_options`` of ``biased``."""
    if "partner" in d or not any(k in d for k in HUMAN_KEYS):
        return dict(d)
    d, moved = move_human_settings(d, {})
    if moved.get("lf_episodes") is not None:
        preset = d.get("preset", "fixed")
        if moved["lf_episodes"] == PRESETS.get(preset, {}).get("lf_episodes"):
            moved.pop("lf_episodes")  # the preset's: left to the preset, as before
    d["partner"] = partners.DEFAULT
    d["partner_options"] = {k: v for k, v in moved.items() if v is not None}
    return d


def move_human_settings(
    game: dict[str, Any],
    options: dict[str, Any],
    partner: str | None = None,
    where: str = "env",
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The simulated human's settings given among the game's (``HUMAN_KEYS``: co-pass
    fields before 0.3.0, still accepted as arguments and in ``--env``) moved into the
    partner's options: ``(game without them, options with them)``, new dicts.

    With ``partner``, each moved setting must be one of its options and not in ``options``
    already (a one-line ValueError saying so, the setting named as given ``where``: "env",
    "argument"); without (an old config, whose partner was the simulated human, or a
    ``replace``), the moved settings win."""
    moved = {k: game[k] for k in HUMAN_KEYS if k in game}
    rest = {k: v for k, v in game.items() if k not in moved}
    if partner is not None and moved:
        table = partners.option_table(partner)
        for k in moved:
            if k not in table:
                raise ValueError(
                    f"{where} {k} is an option of the biased partner (--partner-opt {k}=...), "
                    f"not of co-pass, and this run's partner {partner!r} has no such option "
                    f"(its options: {', '.join(sorted(table)) or 'none'})"
                )
            if k in options:
                raise ValueError(
                    f"{k} given twice: {where} {k}={moved[k]!r} and partner_options "
                    f"{k}={options[k]!r} (--partner-opt)"
                )
    return rest, {**options, **moved}
