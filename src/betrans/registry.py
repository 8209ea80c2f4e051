"""One registry of named plug-ins, shared by the methods and the partners; the one loader of
entry points (``load_entry_points``, the experiments' too) and the one ``module:attr``
resolver (``resolve``).

A ``Registry`` holds items (frozen dataclasses with a ``name``) of one type: the built-ins,
then, on first use, every entry point of its group (an item, a callable returning an item or
a list of items). A broken entry point warns and the others still load. ``register`` adds an
item at run time; registering another item under a taken name is a ValueError unless
``replace``.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable, Iterable
from importlib.metadata import entry_points
from typing import Any, Generic, TypeVar

T = TypeVar("T")


def resolve(target: str) -> Any:
    """The object ``"module:attr"`` names, its module imported (ImportError or
    AttributeError when there is none)."""
    module, attr = target.split(":")
    return getattr(importlib.import_module(module), attr)


def load_entry_points(
    group: str, take: Callable[[Any], None], what: str, find: Callable[..., Any] = entry_points
) -> None:
    """Load every entry point of ``group`` (as ``find`` lists them) and hand its object to
    ``take``; one that fails to load or to be taken warns (naming it as ``what``), and the
    others still load."""
    for ep in find(group=group):
        try:
            take(ep.load())
        except Exception as err:  # a broken plugin must not break the others
            warnings.warn(f"betrans: {what} entry point {ep.name!r} failed: {err}", stacklevel=3)


class Registry(Generic[T]):
    def __init__(
        self,
        what: str,
        kind: type,
        group: str,
        builtins: Iterable[T],
        on_change: Callable[[], None] | None = None,
    ):
        self.what, self.kind, self.group = what, kind, group
        self.builtins = tuple(builtins)
        self.on_change = on_change
        self.items: dict[str, T] = {}
        self.loaded = False
        #: how entry points are found (tests replace it)
        self.entry_points: Callable[..., Any] = entry_points

    def load(self) -> None:
        """The built-ins, then every entry point of the group (once)."""
        if self.loaded:
            return
        self.loaded = True
        for item in self.builtins:
            self.items.setdefault(item.name, item)

        def take(obj: Any) -> None:
            found = obj() if callable(obj) and not isinstance(obj, self.kind) else obj
            for item in [found] if isinstance(found, self.kind) else list(found):
                self._add(item, replace=False)

        load_entry_points(self.group, take, self.what, self.entry_points)

    def reset(self) -> None:
        """Forget everything registered; the next use loads again (tests)."""
        self.items.clear()
        self.loaded = False
        self._changed()

    def register(self, item: T, replace: bool = False) -> T:
        self.load()
        return self._add(item, replace)

    def _add(self, item: T, replace: bool) -> T:
        if not isinstance(item, self.kind):
            raise TypeError(f"expected a {self.kind.__module__}.{self.kind.__name__}, got {item!r}")
        old = self.items.get(item.name)
        if old is not None and old != item and not replace:
            raise ValueError(f"{self.what} {item.name!r} is already registered as {old!r}")
        self.items[item.name] = item
        self._changed()
        return item

    def _changed(self) -> None:
        if self.on_change is not None:
            self.on_change()

    def unregister(self, name: str) -> None:
        self.load()
        self.items.pop(name, None)
        self._changed()

    def find(self, name: str) -> T | None:
        self.load()
        return self.items.get(name)

    def values(self) -> list[T]:
        self.load()
        return list(self.items.values())
