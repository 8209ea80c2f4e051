"""The method registry: every way for the robot to know its partner, declared once.

A ``Method`` names its ``LatentSource`` class ("module:Class", imported only when a run of
it is built, so plain SAC never loads the transformer), how tables and figures show it, its
options and which option (if any) is its *variant label* (BeTrans: ``kind``). Everything that
lists or checks methods reads it from here: the CLI's ``--method`` choices, ``TrainConfig``
validation, the experiment presets, the analysis' grouping, the figures' colours and order,
and the report's method lists.

Adding a method (no edit to this package)::

    from betrans.methods import Method, register
    register(Method("mine", "mypkg.latent:MyLatent", display="Mine", colour="tab:olive"))

or, to have it everywhere (the CLI, grid workers), an entry point in your package::

    [project.entry-points."betrans.methods"]
    mine = "mypkg.latent:METHOD"      # a Method, or a callable returning one or a list

A method registered at runtime also reaches the grid's worker processes: a pickled
``TrainConfig`` carries its method's entry and registers it on arrival.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from betrans.options import Option, coerce_all, option_table, signature_table
from betrans.registry import Registry, resolve

GROUP = "betrans.methods"
#: the roles a method plays in the paper's comparison (claims and the report use them)
ROLES = ("oracle", "baseline", "proposed")


@dataclass(frozen=True)
class Method:
    """One method: its latent source, how it is shown and its options."""

    name: str
    """Method name, as in ``--method`` and in run folders ``<preset>-<name>-s<seed>``."""
    source: str
    """"module:Class" of its ``LatentSource``, imported lazily."""
    display: str = ""
    """Name for people (default: ``name``)."""
    summary: str = ""
    """One line for ``--help``."""
    order: int = 100
    """Position in tables and legends (smaller first; the paper's five are 0..40)."""
    colour: str = "tab:orange"
    """Matplotlib colour of its curves."""
    linestyle: str = "-"
    """Matplotlib line style of its curves (the Oracle, an upper bound, is dashed)."""
    options: str | None = None
    """"module:Dataclass" of its options (``--latent-opt``); None: the keyword parameters of
    the source's ``__init__`` after (obs_dim, n_actions, env_cfg, seed)."""
    label: str | None = None
    """The option whose value labels a run's variant of the method (BeTrans: ``kind``)."""
    label_colours: dict[str, str] = field(default_factory=dict, hash=False)
    """Colours of the label's values where they are compared side by side."""
    role: str | None = None
    """Its role in the paper's comparison: "oracle", "baseline", "proposed"; None if none."""

    def __post_init__(self) -> None:
        if not self.name or any(c in self.name for c in "/ ,"):
            raise ValueError(f"a method name must be non-empty without '/', ' ' or ',': {self!r}")
        for what, target in (("source", self.source), ("options", self.options)):
            if target is not None and target.count(":") != 1:
                raise ValueError(
                    f"method {self.name!r}: {what} must be 'module:attr', got {target!r}"
                )
        if self.role is not None and self.role not in ROLES:
            raise ValueError(f"method {self.name!r}: role must be one of {ROLES} or None")

    @property
    def title(self) -> str:
        return self.display or self.name

    def source_class(self) -> type:
        return resolve(self.source)

    def option_table(self) -> dict[str, Option]:
        """Its options: name -> Option (type, default, doc)."""
        return _option_table(self.name, self.source, self.options)

    def check_options(self, options: dict[str, Any], env_cfg: Any = None) -> dict[str, Any]:
        """``options`` with strings converted to each option's type; ValueError for an
        unknown option (listing the valid ones), a value of the wrong type, or (with
        ``env_cfg``) a value the options dataclass's ``validate`` rejects."""
        table = self.option_table()
        if options and not table:
            raise ValueError(f"method {self.name!r} takes no latent options, got {sorted(options)}")
        out = coerce_all(table, dict(options or {}), f"latent options of {self.name!r}")
        if self.options is not None:
            cls = resolve(self.options)
            try:
                opts = cls(**out)
            except TypeError as err:  # a required field missing
                raise ValueError(f"latent options of {self.name!r}: {err}") from None
            validate = getattr(opts, "validate", None)
            if callable(validate) and env_cfg is not None:
                # validate's parameters are read from the env config by name (skipped when
                # it needs something the env config does not have)
                params = inspect.signature(validate).parameters
                if all(hasattr(env_cfg, p) for p in params):
                    validate(**{p: getattr(env_cfg, p) for p in params})
        return out

    def label_of(self, options: dict[str, Any] | None) -> Any:
        """The variant label of a run with these options (None if the method has none)."""
        if self.label is None:
            return None
        options = options or {}
        if self.label in options:
            return options[self.label]
        opt = self.option_table().get(self.label)
        return None if opt is None else opt.default


@functools.cache
def _option_table(name: str, source: str, options: str | None) -> dict[str, Option]:
    if options is not None:
        return option_table(resolve(options), name)
    cls = resolve(source)
    # (self, obs_dim, n_actions, env_cfg, seed): the options come after
    return signature_table(cls.__init__, 5, name)


# ---------------------------------------------------------------------------- built-ins
ORACLE = Method(
    "oracle",
    "betrans.latents.base:OracleLatent",
    display="Oracle",
    summary="one-hot of the human's true target (an upper bound)",
    order=0,
    # not black: its standard-error ribbon would be the grey of SAC's
    colour="tab:brown",
    linestyle="--",
    role="oracle",
)
SAC = Method(
    "sac",
    "betrans.latents.base:NoLatent",
    display="SAC",
    summary="no latent: plain discrete SAC",
    order=10,
    colour="tab:gray",
    role="baseline",
)
LILI = Method(
    "lili",
    "betrans.latents.lili:LILILatent",
    options="betrans.latents.lili:LILIConfig",
    display="LILI",
    summary="MLP VAE over the previous episode",
    order=20,
    colour="tab:blue",
    role="baseline",
)
RNN_LILI = Method(
    "rnn-lili",
    "betrans.latents.lili:RNNLILILatent",
    options="betrans.latents.lili:LILIConfig",
    display="RNN-LILI",
    summary="LILI with a recurrent encoder",
    order=30,
    colour="tab:green",
    role="baseline",
)
BETRANS = Method(
    "betrans",
    "betrans.latents.betrans:BeTransLatent",
    display="BeTrans",
    summary="causal transformer over the recent steps, a look-back that spans the human's "
    "history (the paper's method)",
    order=40,
    colour="tab:red",
    options="betrans.latents.betrans:BeTransConfig",
    label="kind",
    label_colours={"discrete": "tab:red", "continuous": "tab:purple"},
    role="proposed",
)
BUILTINS = (ORACLE, SAC, LILI, RNN_LILI, BETRANS)

_REGISTRY: Registry[Method] = Registry(
    "method", Method, GROUP, BUILTINS, on_change=lambda: _option_table.cache_clear()
)


def register(method: Method, replace: bool = False) -> Method:
    """Add ``method`` to the registry (ValueError if another method has its name, unless
    ``replace``). Returns it."""
    return _REGISTRY.register(method, replace)


def unregister(name: str) -> None:
    """Remove a method (tests; a run of it can no longer be built)."""
    _REGISTRY.unregister(name)


def get(name: str) -> Method:
    """The method called ``name``; ValueError listing the known ones."""
    method = _REGISTRY.find(name)
    if method is None:
        raise ValueError(f"method must be one of {names()}, got {name!r}")
    return method


def find(name: str) -> Method | None:
    """The method called ``name``, None if it is not registered (e.g. a plugin's old runs)."""
    return _REGISTRY.find(name)


def all_methods() -> list[Method]:
    """Every registered method, in display order."""
    return sorted(_REGISTRY.values(), key=lambda m: (m.order, m.name))


def names() -> list[str]:
    """Every registered method's name, in display order."""
    return [m.name for m in all_methods()]


def with_role(*roles: str) -> list[str]:
    """Names of the methods playing one of ``roles`` in the paper, in display order."""
    return [m.name for m in all_methods() if m.role in roles]


def playing(role: str) -> str:
    """The method that plays ``role`` ("oracle", "proposed") in the paper's comparison."""
    names = with_role(role)
    if not names:
        raise ValueError(f"no registered method plays the role {role!r}")
    return names[0]


def sort_key(name: str) -> tuple:
    """Order of a method name in tables and legends (unregistered ones last, by name)."""
    m = find(name)
    return (0, m.order, name) if m is not None else (1, 0, name)


def ordered(method_names: Iterable[str]) -> list[str]:
    """``method_names`` (deduplicated) in display order."""
    return sorted(set(method_names), key=sort_key)


def make_source(
    method: str, obs_dim: int, n_actions: int, env_cfg: Any, options: dict, seed: int
) -> Any:
    """The ``LatentSource`` of ``method`` with these options."""
    m = get(method)
    typed = m.check_options(options or {})
    return m.source_class()(obs_dim, n_actions, env_cfg, seed=seed, **typed)


__all__ = [
    "BUILTINS",
    "GROUP",
    "Method",
    "all_methods",
    "find",
    "get",
    "make_source",
    "names",
    "ordered",
    "register",
    "sort_key",
    "unregister",
    "with_role",
]
