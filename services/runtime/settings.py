"""Typed settings on the command line (STYLE 3): the one bridge from a dataclass to argparse.

Each service and tool has one frozen dataclass of settings whose fields carry a commented
default (``rate: float = 1.0  # [-] real-time factor``). :func:`add_settings_args` turns the
fields into ``--kebab-case`` options whose help is that comment; :func:`settings_from_args`
builds the validated object back, so a misspelled option or a bad value fails at start-up.

Field types and their options:

- ``int``, ``float``, ``str``, ``pathlib.Path`` (and ``X | None = None``): ``--x VALUE``
- ``bool``: ``--x`` / ``--no-x``
- ``Literal["a", "b"]``: ``--x {a,b}``
- ``tuple[X, ...]``: ``--x V [V ...]``; ``tuple[X, X, X]``: ``--x V V V`` (given back as tuples)
- ``field(metadata={"choices": NAMES})`` on a ``str`` or ``tuple[str, ...]`` field: the
  allowed values, e.g. a registry's names (so the list is written once, in the registry)

Nested dataclasses and mappings have no option. Fields a class inherits (a shared mixin such
as :class:`benchmarks.report.ReportSettings`) come after its own, in the same group.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import io
import pathlib
import sys
import textwrap
import tokenize
import types
import typing
from typing import Any, Literal, TypeVar, get_args, get_origin

__all__ = ["add_settings_args", "field_comments", "settings_from_args"]

T = TypeVar("T")
_SCALARS: tuple[type, ...] = (int, float, str, pathlib.Path)


def _own_comments(cls: type) -> dict[str, str]:
    try:
        src = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    comments = {
        tok.start[0]: tok.string.lstrip("#").strip()
        for tok in tokenize.generate_tokens(io.StringIO(src).readline)
        if tok.type == tokenize.COMMENT
    }
    body = ast.parse(src).body[0]
    out = {}
    for node in getattr(body, "body", []):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            text = comments.get(node.end_lineno or node.lineno) or comments.get(node.lineno)
            if text:
                out[node.target.id] = text
    return out


def field_comments(cls: type) -> dict[str, str]:
    """The trailing comment of each field's declaration (its last line), inherited too."""
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if dataclasses.is_dataclass(klass):
            out.update(_own_comments(klass))
    return out


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    if get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def _tuple_shape(tp: Any) -> tuple[Any, int | str] | None:
    """``(element type, nargs)`` of a homogeneous tuple type, else None."""
    if get_origin(tp) is not tuple:
        return None
    args = get_args(tp)
    if len(args) == 2 and args[1] is Ellipsis:
        return args[0], "+"
    if args and all(a == args[0] for a in args):
        return args[0], len(args)
    return None


def _ordered_fields(cls: type) -> list[dataclasses.Field[Any]]:
    """The class's own fields first, then the inherited ones, each in declaration order."""
    own = inspect.get_annotations(cls)
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    return [f for f in fields if f.name in own] + [f for f in fields if f.name not in own]


def add_settings_args(
    parser: argparse.ArgumentParser, cls: type, *, title: str = "settings"
) -> None:
    """One option per field of the dataclass ``cls`` (nested dataclasses are skipped)."""
    hints = typing.get_type_hints(cls)
    helps = field_comments(cls)
    group = parser.add_argument_group(title)
    for f in _ordered_fields(cls):
        tp, _optional = _unwrap_optional(hints[f.name])
        if dataclasses.is_dataclass(tp):
            continue
        default = f.default if f.default is not dataclasses.MISSING else None
        if f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        flag = "--" + f.name.replace("_", "-")
        kwargs: dict[str, Any] = {
            "dest": f.name,
            "default": default,
            "help": f"{helps.get(f.name, '')} (default: {default})",
        }
        nargs: int | str | None = None
        shape = _tuple_shape(tp)
        if shape is not None:
            tp, nargs = shape
        if "choices" in f.metadata:
            kwargs["choices"] = list(f.metadata["choices"])
        if tp is bool and nargs is None:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif get_origin(tp) is Literal:
            kwargs["choices"] = list(get_args(tp))
        elif tp in _SCALARS:
            kwargs["type"] = tp
            if "choices" not in kwargs:
                kwargs["metavar"] = "PATH" if tp is pathlib.Path else tp.__name__.upper()
        else:
            continue  # a mapping or another type with no option
        if nargs is not None:
            kwargs["nargs"] = nargs
        group.add_argument(flag, **kwargs)


def settings_from_args(cls: type[T], args: argparse.Namespace) -> T:
    """The dataclass ``cls`` from parsed options; its ``__post_init__`` validates.

    A value it rejects ends the command the way argparse ends it on a bad value: the
    message on stderr and exit status 2 (build the dataclass directly to get the
    ValueError instead)."""
    hints = typing.get_type_hints(cls)
    values = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if not hasattr(args, f.name):
            continue
        v = getattr(args, f.name)
        if isinstance(v, list) and _tuple_shape(_unwrap_optional(hints[f.name])[0]):
            v = tuple(v)
        values[f.name] = v
    try:
        return cls(**values)
    except ValueError as exc:
        sys.stderr.write(f"{pathlib.Path(sys.argv[0]).name}: error: {exc}\n")
        raise SystemExit(2) from exc
