"""The partner registry: who plays the human, as a configuration choice.

A partner is named by ``CoPassConfig.partner`` (``TrainConfig.partner``, ``--partner``):

* a registered name: ``biased`` (the paper's simulated human, the default), ``replay`` (a
  recorded human played back, ``betrans.datasets``), or a name a package registers under the
  ``betrans.partners`` entry-point group;
* or ``module:Class``: any importable class, a ``Partner`` (``reset(rng)``,
  ``choose(history)``; one per environment) or a ``VectorPartner`` (``choose_batch``).

Its options (``partner_options``, ``--partner-opt KEY=VALUE``) are typed and validated like a
method's: the fields of its options dataclass, or the keyword parameters of the class's
``__init__``. Parameters named ``n_targets`` or ``travel_steps`` are the game's: the co-pass
config fills them in. ``lf_episodes`` (the human's look-back, in episodes), when the partner
has it and it is not given, is the preset's (10 in long-history, 1 elsewhere).

Adding a partner (no edit to this package)::

    from betrans.partners import PartnerKind, register
    register(PartnerKind("strider", "mypkg.humans:Strider", summary="moves on every pass"))

or, for every command and every grid worker, an entry point in your package::

    [project.entry-points."betrans.partners"]
    strider = "mypkg.humans:PARTNER"   # a PartnerKind, or a callable returning one or a list

``module:Class`` needs no registration at all. A partner registered at runtime also reaches
the grid's worker processes: a pickled ``TrainConfig`` carries its entry.

Building a ``module:Class`` partner imports its module, and an import runs the module's
code. A name the user gives (``--partner``, a ``TrainConfig`` of their own) is theirs to
give; a name a run folder's ``config.json`` holds is not imported unless it is trusted
(``check_trusted``): ``--trust-partner``, the same ``--partner module:Class`` on the command
line (``trusting``), ``trust`` in Python, or ``$BETRANS_TRUST_PARTNER`` (``1``: every one;
else a comma-separated list of ``module:Class``).
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from betrans.humans.partner import Partner, PerEnvPartners, VectorPartner
from betrans.options import Option, check, coerce_all, signature_table
from betrans.options import option_table as dataclass_table
from betrans.registry import Registry, resolve

GROUP = "betrans.partners"
DEFAULT = "biased"
#: ``__init__`` parameters the co-pass config fills in (the game's, not the partner's options)
GAME_PARAMS = ("n_targets", "travel_steps")


@dataclass(frozen=True)
class PartnerKind:
    """One partner: the class that plays the human and its options."""

    name: str
    """Partner name, as in ``--partner``."""
    source: str
    """"module:Class" of the partner (a ``Partner`` or ``VectorPartner`` class), imported
    lazily."""
    options: str | None = None
    """"module:Dataclass" of its options; None: the keyword parameters of its ``__init__``."""
    summary: str = ""
    """One line for ``betrans partners`` and ``--help``."""

    def __post_init__(self) -> None:
        if not self.name or any(c in self.name for c in "/ ,="):
            raise ValueError(
                f"a partner name must be non-empty without '/', ' ', ',', '=': {self!r}"
            )
        for what, target in (("source", self.source), ("options", self.options)):
            if target is not None and target.count(":") != 1:
                raise ValueError(
                    f"partner {self.name!r}: {what} must be 'module:attr', got {target!r}"
                )


BIASED = PartnerKind(
    DEFAULT,
    "betrans.humans.biased:BiasedHuman",
    options="betrans.humans.biased:BiasedOptions",
    summary="the paper's simulated human: a preferred row, the robot's most intercepted row "
    "and its latest hit or miss, each offset so that the human keeps changing (drift=true, the "
    "default; drift=false: the first-wave human)",
)
REPLAY = PartnerKind(
    "replay",
    "betrans.datasets:ReplayPartner",
    summary="a recorded human (a dataset of betrans record or play) played back",
)
#: partners whose next target depends on history otherwise than the paper's human does
#: (``betrans.humans.scripted``): to check that what a method learns is not specific to it
SCRIPTED = (
    PartnerKind(
        "lagged-follower",
        "betrans.humans.scripted:LaggedFollower",
        summary="passes where the robot was `lag` arrivals ago, plus its own offset",
    ),
    PartnerKind(
        "alternator",
        "betrans.humans.scripted:Alternator",
        summary="two rows of its own, in turn, one per episode (or per pass)",
    ),
    PartnerKind(
        "miss-seeker",
        "betrans.humans.scripted:MissSeeker",
        summary="passes again where the robot last missed, else to its preferred row",
    ),
)
BUILTINS = (BIASED, REPLAY, *SCRIPTED)

_REGISTRY: Registry[PartnerKind] = Registry(
    "partner", PartnerKind, GROUP, BUILTINS, on_change=lambda: _table.cache_clear()
)


def register(kind: PartnerKind, replace: bool = False) -> PartnerKind:
    """Add ``kind`` to the registry (ValueError if another partner has its name, unless
    ``replace``). Returns it."""
    return _REGISTRY.register(kind, replace)


def unregister(name: str) -> None:
    """Remove a partner (tests)."""
    _REGISTRY.unregister(name)


def all_partners() -> list[PartnerKind]:
    return sorted(_REGISTRY.values(), key=lambda k: (k.name != DEFAULT, k.name))


def names() -> list[str]:
    return [k.name for k in all_partners()]


def find(name: str) -> PartnerKind | None:
    """The registered partner called ``name`` (None if there is none)."""
    return _REGISTRY.find(name)


def get(spec: str) -> PartnerKind:
    """The partner ``spec`` names: a registered name or ``module:Class``; ValueError listing
    the registered ones."""
    if not isinstance(spec, str) or not spec:
        raise ValueError(
            f"partner must be a name ({', '.join(names())}) or module:Class, got {spec!r}"
        )
    kind = find(spec)
    if kind is not None:
        return kind
    if spec.count(":") == 1 and all(spec.split(":")):
        return PartnerKind(spec.split(":")[1], spec)
    raise ValueError(f"partner must be one of {names()} or module:Class, got {spec!r}")


# ---------------------------------------------------------------------------- trust
#: the environment variable that trusts the ``module:Class`` partners run folders name: ``1``
#: (every one), or a comma-separated list of ``module:Class``
TRUST_ENV = "BETRANS_TRUST_PARTNER"
_EVERY = "*"
_TRUSTED: set[str] = set()  # module:Class trusted in this process (_EVERY: every one)


def imports_code(spec: Any) -> bool:
    """Whether partner ``spec`` is a ``module:Class`` (no registered name): building it
    imports that module, which runs the module's code."""
    return isinstance(spec, str) and spec.count(":") == 1 and find(spec) is None


def is_trusted(spec: Any) -> bool:
    """Whether a run folder's config may name partner ``spec``: a registered name, or a
    ``module:Class`` trusted here (``trust``, ``trusting``, ``$BETRANS_TRUST_PARTNER``)."""
    if not imports_code(spec):
        return True
    env = os.environ.get(TRUST_ENV, "").strip()
    if env.lower() in ("1", "true", "yes", "all", _EVERY):
        return True
    allowed = _TRUSTED | {s.strip() for s in env.split(",")}
    return _EVERY in allowed or spec in allowed


def trust(*specs: str, every: bool = False) -> None:
    """Trust the ``module:Class`` partners ``specs`` (``every``: all of them) named by run
    folders, for the rest of this process."""
    _TRUSTED.update(specs)
    if every:
        _TRUSTED.add(_EVERY)


@contextmanager
def trusting(*specs: str, every: bool = False) -> Iterator[None]:
    """``trust`` for the ``with`` block only (the command line: one command's flags)."""
    before = set(_TRUSTED)
    trust(*(s for s in specs if imports_code(s)), every=every)
    try:
        yield
    finally:
        _TRUSTED.clear()
        _TRUSTED.update(before)


def check_trusted(spec: Any, where: Any) -> None:
    """ValueError unless partner ``spec``, which ``where`` (a run folder's config) names, is
    trusted (``is_trusted``): nothing is imported."""
    if not is_trusted(spec):
        raise ValueError(
            f"{where} names partner {spec!r}, a module:Class: betrans imports no module a run "
            "folder names (an import runs its code) unless you trust it: rerun with "
            f"--trust-partner, or give the same --partner {spec}, or set {TRUST_ENV}=1"
        )


def resolve_class(kind: PartnerKind) -> type:
    """The partner class ``kind`` names (imported); ValueError if it is no ``Partner`` or
    ``VectorPartner`` class (a function, an instance, another class)."""
    try:
        obj = resolve(kind.source)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"partner {kind.source!r} cannot be imported: {err}") from None
    if not inspect.isclass(obj):
        raise ValueError(
            f"partner {kind.source!r} is a {type(obj).__name__}, not a class: a partner is a "
            "Partner or VectorPartner class (betrans.humans.partner)"
        )

    if not issubclass(obj, Partner | VectorPartner):
        raise ValueError(
            f"partner {kind.source!r} is not a partner class: a Partner has reset(rng) and "
            "choose(history) -> int, a VectorPartner reset(rng, n), choose_batch(history) and "
            "describe() (betrans.humans.partner)"
        )
    return obj


def _options_class(kind: PartnerKind) -> type | None:
    if kind.options is None:
        return None
    return resolve(kind.options)


@functools.cache
def _table(kind: PartnerKind) -> dict[str, Option]:
    cls = _options_class(kind)
    owner = f"partner {kind.name}"
    if cls is not None:
        return dataclass_table(cls, owner)
    init = resolve_class(kind).__init__
    skip = 1 if inspect.isfunction(init) or inspect.ismethod(init) else 0
    table = signature_table(init, skip, owner) if init is not object.__init__ else {}
    return {k: v for k, v in table.items() if k not in GAME_PARAMS}


def option_table(spec: str | PartnerKind) -> dict[str, Option]:
    """The options of partner ``spec``: name -> Option (type, default, doc)."""
    kind = spec if isinstance(spec, PartnerKind) else get(spec)
    return _table(kind)


def check_options(
    spec: str, options: dict[str, Any] | None, convert: bool = True
) -> dict[str, Any]:
    """``options`` of partner ``spec``, typed and validated (strings converted when
    ``convert``, as the CLI gives them); ValueError naming a bad option and its valid values.
    Only the given options are returned (the defaults stay implicit)."""
    kind = get(spec)
    options = dict(options or {})
    table = option_table(kind)
    what = f"partner option(s) of {kind.name!r}"
    if options and not table:
        raise ValueError(f"partner {kind.name!r} takes no options, got {sorted(options)}")
    if convert:
        typed = coerce_all(table, options, what)
    else:
        unknown = sorted(set(options) - set(table))
        if unknown:
            raise ValueError(f"unknown {what} {unknown}; valid: {', '.join(sorted(table))}")
        typed = {}
        checked = _options_class(kind) is None  # else its dataclass checks the values
        for k, v in options.items():
            opt = table[k]
            if not checked or (opt.nested and isinstance(v, dict)):
                typed[k] = v
                continue
            try:
                typed[k] = check(opt.type, v)
            except TypeError as err:
                raise ValueError(f"partner {kind.name!r}: {k}={v!r} is invalid: {err}") from None
    for k, v in list(typed.items()):  # nested option dataclasses (the biased human's population)
        opt = table[k]
        if opt.nested and isinstance(v, dict):
            if convert:
                sub = dataclass_table(opt.type, k)
                typed[k] = opt.type(**coerce_all(sub, v, f"{k} option(s)"))
            else:
                from_dict = getattr(opt.type, "from_dict", None)
                typed[k] = from_dict(v) if from_dict else opt.type(**v)
    cls = _options_class(kind)
    if cls is not None:
        try:
            made = cls(**typed)  # its __post_init__ checks the ranges
        except TypeError as err:
            raise ValueError(f"{what}: {err}") from None
        typed = {k: getattr(made, k) for k in typed}
    return typed


def settings(spec: str, options: dict[str, Any], defaults: dict[str, Any]) -> dict[str, Any]:
    """Every option of partner ``spec`` in force: its defaults, ``defaults`` (the game's, for
    options left at None or not given) and ``options``."""
    table = option_table(spec)
    out = {k: (None if o.default is dataclasses.MISSING else o.default) for k, o in table.items()}
    for k, v in defaults.items():
        if k in out and out[k] is None:
            out[k] = v
    out.update({k: v for k, v in options.items() if v is not None or k not in defaults})
    return out


def build(cfg: Any) -> Any:
    """The ``VectorPartner`` that ``cfg`` (a ``CoPassConfig``) names, with its options; a
    ``Partner`` class runs one instance per environment (``PerEnvPartners``)."""
    kind = get(cfg.partner)
    cls = resolve_class(kind)
    kw = settings(cfg.partner, cfg.partner_options, {"lf_episodes": cfg.lf_episodes})
    params = _init_params(cls)
    for name in GAME_PARAMS:
        if name in params:
            kw[name] = getattr(cfg, name)
    kw = {k: v for k, v in kw.items() if k in params or _takes_kwargs(cls)}
    if hasattr(cls, "choose_batch"):
        return _make(kind, cls, kw)
    _make(kind, cls, kw)  # fail here, once, on bad options
    return PerEnvPartners(functools.partial(_make, kind, cls, kw))


def _make(kind: PartnerKind, cls: type, kw: dict[str, Any]) -> Any:
    try:
        return cls(**kw)
    except (TypeError, ValueError) as err:
        first = (str(err).splitlines() or [""])[0]
        raise ValueError(f"partner {kind.name!r}: {first}") from None


def _init_params(cls: Any) -> set[str]:
    try:
        return set(inspect.signature(cls).parameters)
    except (TypeError, ValueError):
        return set()


def _takes_kwargs(cls: Any) -> bool:
    try:
        params = inspect.signature(cls).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(p.kind is p.VAR_KEYWORD for p in params)


def describe(spec: str, options: dict[str, Any]) -> str:
    """``name`` or ``name(key=value, ...)``: how reports and the CLI show a partner."""
    if not options:
        return spec
    shown = ", ".join(f"{k}={v}" for k, v in sorted(options.items()))
    return f"{spec}({shown})"


__all__ = [
    "BUILTINS",
    "DEFAULT",
    "GROUP",
    "TRUST_ENV",
    "PartnerKind",
    "all_partners",
    "build",
    "check_options",
    "check_trusted",
    "describe",
    "find",
    "get",
    "imports_code",
    "is_trusted",
    "names",
    "option_table",
    "register",
    "settings",
    "trust",
    "trusting",
    "unregister",
]
