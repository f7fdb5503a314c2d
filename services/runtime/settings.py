"""Typed service settings on the command line (STYLE 3).

Each service has one frozen dataclass of settings whose fields carry a commented default
(``rate: float = 1.0  # [-] real-time factor``). :func:`add_settings_args` turns the fields
into ``--kebab-case`` options whose help is that comment; :func:`settings_from_args` builds
the validated object back, so a misspelled option or a bad value fails at start-up.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
import types
import typing
from typing import Any, Literal, TypeVar, get_args, get_origin

__all__ = ["add_settings_args", "field_comments", "settings_from_args"]

T = TypeVar("T")
_COMMENT = re.compile(r"^\s+(\w+)\s*:[^#=]*=.*?#\s*(.+)$")


def field_comments(cls: type) -> dict[str, str]:
    """The trailing comment of each field's line in the class source."""
    try:
        src = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    out = {}
    for line in src.splitlines():
        m = _COMMENT.match(line)
        if m:
            out[m.group(1)] = m.group(2).strip()
    return out


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    if get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def add_settings_args(
    parser: argparse.ArgumentParser, cls: type, *, title: str = "settings"
) -> None:
    """One option per field of the dataclass ``cls`` (nested dataclasses are skipped)."""
    hints = typing.get_type_hints(cls)
    helps = field_comments(cls)
    group = parser.add_argument_group(title)
    for f in dataclasses.fields(cls):
        tp, optional = _unwrap_optional(hints[f.name])
        if dataclasses.is_dataclass(tp):
            continue
        default = f.default if f.default is not dataclasses.MISSING else None
        if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            default = f.default_factory()  # type: ignore[misc]
        flag = "--" + f.name.replace("_", "-")
        help_text = f"{helps.get(f.name, '')} (default: {default})"
        if tp is bool:
            group.add_argument(
                flag,
                dest=f.name,
                action=argparse.BooleanOptionalAction,
                default=default,
                help=help_text,
            )
        elif get_origin(tp) is Literal:
            group.add_argument(
                flag, dest=f.name, choices=list(get_args(tp)), default=default, help=help_text
            )
        elif tp in (int, float, str):
            group.add_argument(
                flag,
                dest=f.name,
                type=tp,
                default=default,
                help=help_text,
                metavar=tp.__name__.upper(),
            )
        elif optional:
            continue


def settings_from_args(cls: type[T], args: argparse.Namespace) -> T:
    """The dataclass ``cls`` from parsed options; its ``__post_init__`` validates."""
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    values = {k: v for k, v in vars(args).items() if k in names}
    return cls(**values)
