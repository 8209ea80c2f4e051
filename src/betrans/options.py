"""Typed options: one table of a dataclass's (or a constructor's) fields, their types,
defaults and one-line docs, shared by config validation, the CLI and the method registry.

``option_table(cls)`` reads a dataclass; ``signature_table(fn, skip)`` reads the keyword
parameters of a function (a ``LatentSource`` without an options dataclass), each documented
by its line in the function's ``Args:`` docstring section. ``coerce(spec,
value)`` turns a string (as the CLI gives it) into the field's type and checks a value that is
not a string against it, raising ``ValueError`` naming the field.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import json
import textwrap
import types
import typing
from dataclasses import dataclass
from typing import Any

_MISSING = dataclasses.MISSING


@dataclass(frozen=True)
class Option:
    """One field: its name, type, default (``MISSING`` if none) and one-line doc."""

    name: str
    type: Any
    default: Any = _MISSING
    doc: str = ""
    owner: str = ""  # what the option belongs to, for error messages ("SACConfig", "lili")

    @property
    def nested(self) -> bool:
        """A nested config dataclass (e.g. TrainConfig.sac)."""
        return inspect.isclass(self.type) and dataclasses.is_dataclass(self.type)

    @property
    def is_dict(self) -> bool:
        return _origin(self.type) is dict or self.type is dict

    def describe_type(self) -> str:
        return _type_name(self.type)


def _origin(tp: Any) -> Any:
    return typing.get_origin(tp)


def _args(tp: Any) -> tuple:
    return typing.get_args(tp)


def _is_union(tp: Any) -> bool:
    return _origin(tp) in (typing.Union, types.UnionType)


def _type_name(tp: Any) -> str:
    if _is_union(tp):
        return " | ".join(_type_name(a) for a in _args(tp))
    if tp is type(None):
        return "None"
    if _origin(tp) is typing.Literal:
        return " | ".join(repr(a) for a in _args(tp))
    if _origin(tp) is not None:
        return str(tp).replace("typing.", "")
    return getattr(tp, "__name__", str(tp))


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """Docs of a class's annotated attributes: the attribute docstring below a field, else
    the ``#`` comment lines right above it (joined into one line)."""
    try:
        lines, _ = inspect.getsourcelines(cls)
    except (OSError, TypeError):
        return {}
    src = textwrap.dedent("".join(lines))
    body = ast.parse(src).body[0].body  # type: ignore[attr-defined]
    src_lines = src.splitlines()
    docs: dict[str, str] = {}
    for i, node in enumerate(body):
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
            continue
        name = node.target.id
        nxt = body[i + 1] if i + 1 < len(body) else None
        if (
            isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[name] = " ".join(inspect.cleandoc(nxt.value.value).split())
            continue
        above: list[str] = []
        k = node.lineno - 2  # 0-based index of the line above the field
        while k >= 0 and src_lines[k].strip().startswith("#"):
            above.insert(0, src_lines[k].strip().lstrip("#").strip())
            k -= 1
        if not above:  # a trailing comment on the field's own line
            line = src_lines[node.lineno - 1]
            if "#" in line:
                above = [line.split("#", 1)[1].strip()]
        docs[name] = " ".join(above)
    return docs


@functools.cache
def option_table(cls: type, owner: str | None = None) -> dict[str, Option]:
    """The fields of dataclass ``cls`` as Options (types resolved, defaults made)."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    out = {}
    for f in dataclasses.fields(cls):
        if f.default is not _MISSING:
            default = f.default
        elif f.default_factory is not _MISSING:
            default = f.default_factory()
        else:
            default = _MISSING
        tp = hints.get(f.name, Any)
        out[f.name] = Option(f.name, tp, default, docs.get(f.name, ""), owner or cls.__name__)
    return out


def arg_docs(fn: Any) -> dict[str, str]:
    """The parameter docs of ``fn``'s docstring ``Args:`` section (``name: text``, continued
    on more indented lines), each joined into one line."""
    docs: dict[str, list[str]] = {}
    lines = (inspect.getdoc(fn) or "").splitlines()
    if "Args:" not in (line.strip() for line in lines):
        return {}
    start = [line.strip() for line in lines].index("Args:") + 1
    indent, name = None, None
    for line in lines[start:]:
        if not line.strip():
            continue
        depth = len(line) - len(line.lstrip())
        indent = depth if indent is None else indent
        if depth < indent:  # the section ended
            break
        head, sep, rest = line.strip().partition(":")
        if depth == indent and sep and head.isidentifier():
            name = head
            docs[name] = [rest.strip()]
        elif name is not None:
            docs[name].append(line.strip())
    return {k: " ".join(" ".join(v).split()) for k, v in docs.items()}


def signature_table(fn: Any, skip: int, owner: str) -> dict[str, Option]:
    """Keyword parameters of ``fn`` after its first ``skip`` parameters (``self`` counted),
    documented from its ``Args:`` docstring section (``arg_docs``)."""
    sig = inspect.signature(fn)
    try:
        hints = typing.get_type_hints(fn)
    except Exception:  # unresolvable annotations: fall back to the defaults' types
        hints = {}
    docs = arg_docs(fn)
    out = {}
    for p in list(sig.parameters.values())[skip:]:
        if p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
            continue
        default = _MISSING if p.default is p.empty else p.default
        tp = hints.get(p.name, Any if default in (_MISSING, None) else type(default))
        out[p.name] = Option(p.name, tp, default, docs.get(p.name, ""), owner)
    return out


def _bool(text: str) -> bool:
    low = text.strip().lower()
    if low in ("true", "1", "yes", "on"):
        return True
    if low in ("false", "0", "no", "off"):
        return False
    raise ValueError("expected true or false")


def parse_value(text: str) -> Any:
    """The value of command-line text: JSON where it parses (numbers, true/false, lists,
    objects), else the text itself. The one grammar of every ``KEY=VALUE`` option."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _from_text(tp: Any, text: str) -> Any:
    """Convert CLI text to type ``tp`` (raises ValueError/TypeError when it does not fit)."""
    if tp is Any:
        return parse_value(text)
    if _is_union(tp):
        members = _args(tp)
        if type(None) in members and text.strip().lower() in ("none", "null"):
            return None
        for m in members:
            if m is type(None):
                continue
            try:
                return _from_text(m, text)
            except (ValueError, TypeError):
                continue
        raise ValueError(f"expected {_type_name(tp)}")
    if tp is bool:
        return _bool(text)
    if tp is int:
        return int(text)
    if tp is float:
        return float(text)
    if tp is str:
        return text
    if _origin(tp) is typing.Literal:
        for a in _args(tp):
            if str(a) == text:
                return a
        raise ValueError(f"expected one of {list(_args(tp))}")
    value = json.loads(text)  # dicts, lists, tuples, nested dataclasses
    return check(tp, value)


def check(tp: Any, value: Any) -> Any:
    """``value`` if it fits ``tp`` (ints fit floats; lists fit tuples), else TypeError."""
    if tp is Any:
        return value
    if _is_union(tp):
        for m in _args(tp):
            try:
                return check(m, value)
            except TypeError:
                continue
        raise TypeError(f"expected {_type_name(tp)}")
    if tp is type(None):
        if value is None:
            return value
        raise TypeError("expected None")
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise TypeError("expected true or false")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise TypeError("expected an integer")
    if tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return value
        raise TypeError("expected a number")
    if tp is str:
        if isinstance(value, str):
            return value
        raise TypeError("expected a string")
    origin = _origin(tp)
    if origin is typing.Literal:
        if value in _args(tp):
            return value
        raise TypeError(f"expected one of {list(_args(tp))}")
    if origin in (tuple, list) or tp in (tuple, list):
        if isinstance(value, tuple | list):
            return value
        raise TypeError(f"expected {_type_name(tp)}")
    if origin is dict or tp is dict:
        if isinstance(value, dict):
            return value
        raise TypeError("expected a dict")
    if inspect.isclass(tp) and dataclasses.is_dataclass(tp):
        if isinstance(value, tp | dict):
            return value
        raise TypeError(f"expected {tp.__name__} or a dict of its fields")
    if inspect.isclass(tp) and not isinstance(value, tp):
        raise TypeError(f"expected {_type_name(tp)}")
    return value


def coerce(opt: Option, value: Any) -> Any:
    """``value`` as ``opt``'s type: strings converted, other values checked (kept as given,
    so a config written before stays byte-identical); ValueError names the field."""
    try:
        if isinstance(value, str) and opt.type is not str:
            return _from_text(opt.type, value)
        return check(opt.type, value)
    except (ValueError, TypeError, json.JSONDecodeError) as err:
        where = f"{opt.owner}.{opt.name}" if opt.owner else opt.name
        raise ValueError(f"{where}={value!r} is invalid: {_reason(err, opt)}") from None


def _reason(err: Exception, opt: Option) -> str:
    msg = str(err)
    if not msg.startswith("expected"):
        msg = f"expected {_type_name(opt.type)}"
    return msg


def coerce_all(table: dict[str, Option], values: dict[str, Any], what: str) -> dict[str, Any]:
    """Every value of ``values`` coerced; unknown names a ValueError listing the valid ones."""
    unknown = sorted(set(values) - set(table))
    if unknown:
        valid = ", ".join(sorted(table)) or "none"
        raise ValueError(f"unknown {what} {unknown}; valid: {valid}")
    return {k: coerce(table[k], v) for k, v in values.items()}


def check_fields(obj: Any) -> None:
    """ValueError naming the first field of dataclass ``obj`` whose value is not of its type."""
    for opt in option_table(type(obj)).values():
        value = getattr(obj, opt.name)
        try:
            check(opt.type, value)
        except TypeError as err:
            raise ValueError(f"{opt.owner}.{opt.name}={value!r} is invalid: {err}") from None


__all__ = [
    "Option",
    "check",
    "check_fields",
    "coerce",
    "coerce_all",
    "field_docs",
    "option_table",
    "signature_table",
]


# ---------------------------------------------------------------------------- the CLI's options
def parse_kv(text: str) -> tuple[str, Any]:
    """Parse KEY=VALUE with a JSON value when it parses (numbers, true/false, lists)."""
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    return key, parse_value(value)


#: dict-valued config fields and their KEY=VALUE flag (the rest: --NAME KEY=VALUE)
DICT_FLAGS = {"latent": "--latent-opt", "partner_options": "--partner-opt"}


def converter(opt: Option) -> Any:
    def convert(text: str) -> Any:
        try:
            return coerce(opt, text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err).split(" is invalid: ")[-1]) from None

    convert.__name__ = opt.describe_type()  # argparse names the type in its errors
    return convert


def help_text(text: str) -> str:
    return text.replace("%", "%%")


def add_config_options(
    p: argparse.ArgumentParser,
    cls: type,
    prefix: str = "",
    skip: tuple[str, ...] = (),
    choices: dict[str, list[str]] | None = None,
) -> None:
    """One option per field of dataclass ``cls``, typed, documented from the field's comment
    or docstring, default from the dataclass: ``--travel-steps 2``; a nested config
    dataclass gives ``--sac.batch-size 64``; a dict field ``--env KEY=VALUE`` (repeatable)."""
    choices = choices or {}
    title = f"{cls.__name__} fields" + (f" (--{prefix}NAME)" if prefix else "")
    group = p.add_argument_group(title)
    for opt in option_table(cls).values():
        if opt.name in skip:
            continue
        dest = prefix + opt.name
        if opt.nested:
            add_config_options(p, opt.type, f"{dest}.")
            continue
        if opt.is_dict:
            group.add_argument(
                DICT_FLAGS.get(dest, "--" + dest.replace("_", "-")),
                dest=dest,
                type=parse_kv,
                action="append",
                default=[],
                metavar="KEY=VALUE",
                help=help_text(f"{opt.doc} (repeatable)"),
            )
            continue
        group.add_argument(
            "--" + dest.replace("_", "-"),
            dest=dest,
            type=converter(opt),
            default=argparse.SUPPRESS,
            choices=choices.get(dest),
            metavar=None if dest in choices else opt.describe_type().upper().replace(" ", ""),
            help=help_text(f"{opt.doc} (default: {opt.default!r})"),
        )


def config_values(args: argparse.Namespace, cls: type, prefix: str = "") -> dict[str, Any]:
    """The values of ``cls``'s fields given on the command line (nested configs as dicts,
    dict fields from their KEY=VALUE pairs); fields not given are left out."""
    out: dict[str, Any] = {}
    for opt in option_table(cls).values():
        dest = prefix + opt.name
        if opt.nested:
            sub = config_values(args, opt.type, f"{dest}.")
            if sub:
                out[opt.name] = sub
        elif hasattr(args, dest):
            value = getattr(args, dest)
            out[opt.name] = dict(value) if opt.is_dict else value
    return out
