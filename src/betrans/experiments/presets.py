"""The paper's experiments as named grids of runs (section "Results": Experiment, Analysis).

``expand(names, profile, seeds=None, root="runs")`` turns experiment names into ``RunSpec``s:
one ``TrainConfig`` (``experiment`` set to the experiment's name) and the folder it trains
into, ``root/<experiment>/<variant>/``; ``training.train`` adds ``<preset>-<method>-s<seed>/``.

Experiments (``EXPERIMENTS``):

* ``fixed``, ``noisy``, ``changing``, ``long-history``: the four panels of the paper's main
  figure -- the co-pass preset of that name, each of the five methods (oracle, sac, lili,
  rnn-lili, betrans); variant ``default``.
* ``sweep-travel-steps``: reward sparsity N (paper: 1..20; "31% longer to converge when N
  doubled from 5 to 10"), methods betrans, sac, oracle. Only N varies; K is held at the
  profile's ``travel_targets``, chosen so that every point keeps the paper's task difficulty
  K/N > 2 (full: K = 40, N = 1..19 -- N = 20 would need K > 40, beyond co-pass's 40
  targets; quick: K = 9, N = 2 and 4). Variant ``travel_steps=<N>``.
* ``sweep-targets``: number of targets K at fixed N (paper: 3..40; "all methods converged ...
  when the task difficulty ratio was less than 2"), including points with K/N < 2. Variant
  ``n_targets=<K>``.
* ``latent``: BeTrans with a continuous vs a discrete (Gumbel-softmax) latent on ``fixed``
  (the paper: "24-46% faster with discrete ... without noise"). Variant ``latent=<kind>``.

Profiles (``PROFILES``):

* ``full``: the paper's protocol -- 10 seeds, default co-pass (N=5, K=15, 5 passes), 200k env
  steps, default method settings, one SAC update per 8 env steps (the measured budget).
* ``paper``: the protocol that runs on one 2-core machine -- the paper's co-pass, methods,
  SAC and 10 seeds at 50k env steps (100k in ``noisy``, 200k in ``sweep-travel-steps``,
  which is GPU or Ray work), BeTrans 64 wide with 110 pre-training updates
  (docs/reproduce.md says why; docs/results.md what it measured).
* ``quick``: a smoke-scale grid that finishes on a 2-core machine in ~15 minutes with 2
  workers: 2 seeds, a tiny co-pass, short runs and small BeTrans/LILI networks. Every quick
  override lives in ``QUICK`` below and nowhere else.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from betrans import methods as registry
from betrans.envs.config import PRESETS
from betrans.registry import load_entry_points


def paper_methods() -> tuple[str, ...]:
    """The methods of the paper's comparison (oracle, baselines, BeTrans; betrans.methods)."""
    return tuple(registry.with_role(*registry.ROLES))


@dataclass(frozen=True)
class Profile:
    """How big a grid is: seeds, run length and the settings layered over ``TrainConfig``."""

    name: str
    """the profile's name, as in ``--profile``"""
    seeds: int
    """seeds per cell (0..seeds-1)"""
    train: dict[str, Any] = field(default_factory=dict)
    """TrainConfig fields (``env``, ``sac`` and ``latent`` excluded) for every run"""
    env: dict[str, Any] = field(default_factory=dict)
    """co-pass overrides for every run; a preset's own settings (e.g. long-history's passes=1,
    session_episodes=30) win over these"""
    sac: dict[str, Any] = field(default_factory=dict)
    """SACConfig overrides for every run"""
    latent: dict[str, dict[str, Any]] = field(default_factory=dict)
    """latent-source options per method"""
    per_method: dict[str, dict[str, Any]] = field(default_factory=dict)
    """per-method TrainConfig overrides (e.g. fewer steps for the slow methods)"""
    per_experiment: dict[str, dict[str, Any]] = field(default_factory=dict)
    """per-experiment TrainConfig overrides (e.g. a longer budget where learning is slower); over
    ``train`` and ``per_method``, under a variant's own overrides"""
    travel_steps: tuple[int, ...] = ()
    """points of the sweeps"""
    travel_targets: int = 40
    """K of every point of the travel-steps sweep (K / max N must stay > 2)"""
    n_targets: tuple[int, ...] = ()
    """points of the targets sweep (K, at the default N)"""
    sweep_methods: dict[str, tuple[str, ...] | None] = field(default_factory=dict)
    """methods of the sweeps (None: the paper's methods)"""


FULL = Profile(
    name="full",
    seeds=10,
    # one SAC update per 8 env steps: measured to reach the final hit rates of one per 4
    # within 0.02 (Oracle and SAC, fixed and changing, default co-pass, 3 seeds; the table in
    # docs/training.md, benchmarks/bench_update_budget.py) at half the updates
    train={"steps": 200_000, "update_every": 8},
    travel_steps=(1, 2, 5, 10, 15, 19),
    travel_targets=40,  # K/N = 40 .. 2.1
    n_targets=(3, 5, 8, 10, 15, 25, 40),  # at N = 5: difficulty 0.6 .. 8
    sweep_methods={
        "sweep-travel-steps": ("oracle", "sac", "betrans"),
        "sweep-targets": None,
    },
)

#: The ONE place of the quick-profile overrides (budget: the whole quick grid in <= 15 min on
#: 2 cores with 2 workers; see docs/reproduce.md for the measured times).
QUICK = Profile(
    name="quick",
    seeds=2,
    train={
        "steps": 10_000,
        "travel_steps": 2,
        "n_targets": 9,
        "learning_starts": 500,
        "eval_every": 2_000,
        "eval_envs": 16,
        "buffer_size": 20_000,
    },
    env={"passes": 3},
    # batch 128 halves the update cost; the Oracle still reaches ~0.9-1.0 in 10k steps here
    sac={"batch_size": 128},
    latent={
        # the settings of BeTrans's learning check (betrans.testing), known to learn at
        # this scale: a small transformer fine-tuned every 100 env steps
        "betrans": {
            "n_layer": 1,
            "n_embd": 32,
            "n_head": 4,
            "pretrain_steps": 2_000,
            "pretrain_updates": 100,
            "update_every": 100,
            "updates_per_round": 5,
        },
        "lili": {"hidden": 32, "latent_dim": 4, "batch_size": 16, "update_every": 32},
        "rnn-lili": {"hidden": 32, "latent_dim": 4, "batch_size": 16, "update_every": 32},
    },
    travel_steps=(2, 4),
    travel_targets=9,  # K/N = 4.5 and 2.25
    n_targets=(3, 12),  # at N = 2: difficulty 1.5 and 6
    sweep_methods={
        "sweep-travel-steps": ("oracle", "sac", "betrans"),
        "sweep-targets": None,  # "all methods converged" at K/N < 2
    },
)

#: The protocol that runs here: the paper's default co-pass and 10 seeds, at a step budget and
#: a BeTrans width that fit a 2-core machine (docs/results-0.5.md has what it measured and why
#: these numbers; ``full`` keeps the paper's sizes). Every departure from ``full`` is below.
PAPER = Profile(
    name="paper",
    seeds=10,
    # 50k env steps: the Oracle reaches 1.0 and SAC flattens by then on the default co-pass
    # (benchmarks/bench_population_runs.py, 3 seeds; the 10-seed curves in docs/results-0.5.md)
    train={"steps": 50_000, "update_every": 8},
    # noisy learns slower: run on from 50k, the Oracle's mean hit rate over seeds 0-2 was
    # 0.83 at 50k, 0.99 at 80k and 1.00 at 100k, while SAC stayed flat (docs/results-0.5.md,
    # "Where `noisy` flattens, measured")
    # the travel-steps sweep (K = 25) learns slower still: the Oracle's mean hit rate over seeds
    # 0-4 reached 0.998 at 70k (N = 5) and 0.987 at 100k (N = 10), and BeTrans took about
    # twice the Oracle's steps to converge in `fixed` (50k against 25k): 200k, the paper's own
    # budget (docs/results-0.5.md, "Where the travel-steps sweep flattens, measured")
    per_experiment={"noisy": {"steps": 100_000}, "sweep-travel-steps": {"steps": 200_000}},
    # BeTrans at a third of the paper's width: ~3.3x less CPU time per run (pre-training
    # ~217 s against ~810 s, docs/reproduce.md; the paper's n_embd=192 n_head=12 are the
    # ``full`` profile's), and 110 pre-training updates instead of 500: the default's 500 were
    # sized for windows of
    # 24 steps (~38 passes over the 10k pre-training steps); the window derived from the
    # human's history is 2 x 51 steps on the default co-pass, and 110 updates keep ~36 passes
    # and one token per step instead of the paper's five (``tokens_per_step=5``, the ``full``
    # profile's): the same hit rate and probe gains over 3 seeds of `fixed` and `changing`,
    # a member 2.8x cheaper (docs/betrans.md, "One token per step")
    latent={"betrans": {"n_embd": 64, "n_head": 4, "pretrain_updates": 110, "tokens_per_step": 1}},
    travel_steps=(5, 10),  # the claim's pair: "31% longer when N doubled from 5 to 10"
    travel_targets=25,  # K/N = 5 and 2.5
    n_targets=(5, 8, 15, 25),  # at N = 5: difficulty 1, 1.6, 3, 5
    sweep_methods={
        "sweep-travel-steps": ("oracle", "sac", "betrans"),
        "sweep-targets": None,
    },
)

PROFILES = {"full": FULL, "quick": QUICK, "paper": PAPER}


@dataclass(frozen=True)
class RunSpec:
    """One run of a grid: its config and the folder ``training.train`` writes it into."""

    config: Any  # TrainConfig (typed loosely so this module imports without torch)
    out: Path  # root/<experiment>/<variant>
    experiment: str
    variant: str

    @property
    def run_dir(self) -> Path:
        return self.out / self.config.run_name()

    @property
    def key(self) -> str:
        """A grid-unique name: <experiment>/<variant>/<preset>-<method>-s<seed>."""
        return f"{self.experiment}/{self.variant}/{self.config.run_name()}"


@dataclass(frozen=True)
class Variant:
    """One point of an experiment: its name, TrainConfig overrides and methods."""

    name: str
    overrides: dict[str, Any]
    methods: tuple[str, ...]


def check_difficulty(n_targets: int, travel_steps: int) -> None:
    """The paper keeps the task difficulty K/N > 2 in the travel-steps sweep."""
    if not n_targets > 2 * travel_steps:
        raise ValueError(
            f"travel_steps={travel_steps} with n_targets={n_targets} has difficulty K/N = "
            f"{n_targets / travel_steps:.2f}; the paper's travel-steps sweep keeps K/N > 2 "
            "(co-pass has at most 40 targets, so travel_steps <= 19)"
        )


def _main(preset: str) -> Callable[[Profile], list[Variant]]:
    def variants(p: Profile) -> list[Variant]:
        return [Variant("default", {"preset": preset}, paper_methods())]

    return variants


def _sweep_methods(p: Profile, experiment: str) -> tuple[str, ...]:
    chosen = p.sweep_methods[experiment]
    return paper_methods() if chosen is None else chosen


def _travel(p: Profile) -> list[Variant]:
    meths = _sweep_methods(p, "sweep-travel-steps")
    k = p.travel_targets
    for n in p.travel_steps:
        check_difficulty(k, n)
    return [
        Variant(f"travel_steps={n}", {"preset": "fixed", "travel_steps": n, "n_targets": k}, meths)
        for n in p.travel_steps
    ]


def _targets(p: Profile) -> list[Variant]:
    meths = _sweep_methods(p, "sweep-targets")
    return [
        Variant(f"n_targets={k}", {"preset": "fixed", "n_targets": k}, meths) for k in p.n_targets
    ]


def _latent(p: Profile) -> list[Variant]:
    return [
        Variant(f"latent={kind}", {"preset": "fixed", "latent": {"kind": kind}}, ("betrans",))
        for kind in ("continuous", "discrete")  # claim 7's two arms (gpt.LATENT_KINDS)
    ]


#: experiment name -> (one-line description, variants of a profile); the paper's below,
#: others through ``register_experiment`` or the ``betrans.experiments`` entry points
EXPERIMENTS: dict[str, tuple[str, Callable[[Profile], list[Variant]]]] = {
    "fixed": ("human target fixed within episodes, changes between them", _main("fixed")),
    "noisy": ("as fixed, Gaussian noise on the observed ball position", _main("noisy")),
    "changing": ("human target changes at every robot hit or miss", _main("changing")),
    "long-history": ("human target depends on the previous 10 episodes", _main("long-history")),
    "sweep-travel-steps": ("reward sparsity N at fixed K, difficulty K/N > 2", _travel),
    "sweep-targets": ("number of targets K at fixed N, difficulty below and above 2", _targets),
    "latent": ("BeTrans with a continuous vs a discrete (Gumbel-softmax) latent", _latent),
}
_PAPER_EXPERIMENTS = tuple(EXPERIMENTS)

MAIN_EXPERIMENTS = ("fixed", "noisy", "changing", "long-history")
EXPERIMENT_GROUP = "betrans.experiments"


def register_experiment(
    name: str,
    description: str,
    variants: Callable[[Profile], list[Variant]],
    replace: bool = False,
) -> None:
    """Make ``name`` an experiment of ``betrans reproduce --experiments`` and ``expand``:
    ``variants(profile)`` returns its points (a ``Variant`` each: folder name, TrainConfig
    overrides, methods). Runs land in ``<root>/<name>/<variant>/``; the report's tables show
    every experiment that has runs."""
    if not name or "/" in name or "," in name or name == "all":
        raise ValueError(f"an experiment name must be non-empty without '/' or ',': {name!r}")
    if not callable(variants):
        raise ValueError(f"experiment {name!r}: variants must be a function of the profile")
    if name in EXPERIMENTS and not replace:
        raise ValueError(f"experiment {name!r} exists; pass replace=True to redefine it")
    if name in _PAPER_EXPERIMENTS:
        raise ValueError(f"{name!r} is one of the paper's experiments and cannot be replaced")
    EXPERIMENTS[name] = (description, variants)


@functools.cache
def _load_entry_points() -> None:
    """Experiments of installed packages: entry points whose object is a callable that
    registers them (or a (name, description, variants) tuple, or a list of such)."""

    def take(obj: Any) -> None:
        for item in obj if isinstance(obj, list) else [obj]:
            if isinstance(item, tuple):
                register_experiment(*item, replace=True)
            else:
                item()

    load_entry_points(EXPERIMENT_GROUP, take, "experiment")


def experiment_names() -> list[str]:
    _load_entry_points()
    return list(EXPERIMENTS)


def parse_experiments(text: str | Iterable[str] | None) -> list[str]:
    """'fixed,noisy' (or a list; None or 'all': every experiment) -> validated names."""
    if text is None:
        return experiment_names()
    names = [s.strip() for s in text.split(",")] if isinstance(text, str) else list(text)
    names = [n for n in names if n]
    if names == ["all"] or not names:
        return experiment_names()
    known = experiment_names()
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown experiment(s) {unknown}; known: {known}")
    return list(dict.fromkeys(names))


def make_config(
    profile: Profile, method: str, seed: int, overrides: dict[str, Any], experiment: str
) -> Any:
    """The TrainConfig of one run: TrainConfig defaults < profile (its ``train``, then
    ``per_method``, then ``per_experiment``) < variant overrides."""
    from betrans.agents.sac import SACConfig
    from betrans.training import TrainConfig

    kw: dict[str, Any] = copy.deepcopy(profile.train)
    kw.update(copy.deepcopy(profile.per_method.get(method, {})))
    kw.update(copy.deepcopy(profile.per_experiment.get(experiment, {})))
    over = copy.deepcopy(overrides)
    latent = {**profile.latent.get(method, {}), **over.pop("latent", {})}
    # an option of other methods only (a swept latent.kind on betrans,sac) is not this one's;
    # an option no method has stays, for TrainConfig to reject
    own = registry.get(method).option_table()
    if set(latent) - set(own):
        others = {k for m in registry.all_methods() if m.name != method for k in m.option_table()}
        latent = {k: v for k, v in latent.items() if k in own or k not in others}
    env_over = over.pop("env", {})
    sac = {**profile.sac, **over.pop("sac", {})}
    kw.update(over)
    preset = kw.get("preset", "fixed")
    env = {k: v for k, v in profile.env.items() if k not in PRESETS[preset]}
    env.update(env_over)
    return TrainConfig(
        method=method,
        seed=seed,
        env=env,
        sac=SACConfig(**sac),
        latent=latent,
        experiment=experiment,
        **kw,
    )


def expand(
    names: str | Iterable[str] | None = None,
    profile: str | Profile = "quick",
    seeds: int | Iterable[int] | None = None,
    root: str | Path = "runs",
    methods: Iterable[str] | None = None,
    overrides: dict[str, Any] | None = None,
    variants: Iterable[str] | None = None,
) -> list[RunSpec]:
    """RunSpecs of the named experiments (default: all) under ``root``.

    ``seeds``: a count (seeds 0..S-1) or explicit seeds; default the profile's. ``methods``:
    keep only these methods (default: each experiment's own). ``variants``: keep only the
    points of these names (e.g. ``n_targets=5``; default: every point). ``overrides``: TrainConfig
    fields set in every run (``partner``, ``partner_options``: who plays the human); a dict
    field is merged into each variant's."""
    p = PROFILES[profile] if isinstance(profile, str) else profile
    if isinstance(profile, str) and profile not in PROFILES:
        raise ValueError(f"profile must be one of {sorted(PROFILES)}, got {profile!r}")
    chosen = seed_list(p.seeds if seeds is None else seeds)
    keep = None if methods is None else set(methods)
    if keep is not None:
        bad = sorted(keep - set(registry.names()))
        if bad:
            raise ValueError(f"unknown method(s) {bad}; known: {registry.names()}")
    points = [(name, v) for name in parse_experiments(names) for v in EXPERIMENTS[name][1](p)]
    if variants is not None:
        wanted = set(variants)
        known = list(dict.fromkeys(v.name for _, v in points))
        bad = sorted(wanted - set(known))
        if bad or not wanted:
            raise ValueError(
                f"variant: unknown point(s) {bad or '(none given)'} of the chosen experiments; "
                f"known: {known}"
            )
        points = [(name, v) for name, v in points if v.name in wanted]
    specs: list[RunSpec] = []
    for name, v in points:
        out = Path(root) / name / v.name
        for method in v.methods:
            if keep is not None and method not in keep:
                continue
            over = _merge(v.overrides, overrides or {})
            for seed in chosen:
                cfg = make_config(p, method, seed, over, name)
                specs.append(RunSpec(cfg, out, name, v.name))
    return specs


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in extra.items():
        out[k] = {**out.get(k, {}), **v} if isinstance(v, dict) else v
    return out


def seed_list(seeds: int | Iterable[int]) -> list[int]:
    """Seeds from a count S (0..S-1) or an iterable of seeds (duplicates dropped, order kept)."""
    if isinstance(seeds, bool):
        raise ValueError(f"seeds must be a count >= 1 or a list of seeds, got {seeds!r}")
    if isinstance(seeds, int):
        if seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {seeds}")
        return list(range(seeds))
    out = list(seeds)
    if not out or any(not isinstance(s, int) or isinstance(s, bool) or s < 0 for s in out):
        raise ValueError(f"seeds must be non-negative integers, got {out!r}")
    return list(dict.fromkeys(out))
