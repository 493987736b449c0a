"""One check for every string option typed as a ``Literal``: the config dataclasses, ``SteerOptions``, the CLIs.

A field is declared once as ``Literal["a", "b"]`` (draccus decodes and checks those in ``config.json`` and on the
command line); code that builds configs in Python goes through :func:`check_literal`, so a bad value gets the
same message wherever it comes from. Stdlib only: every layer may import it.
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from typing import Any, Literal, get_args, get_origin


def literal_values(literal_type: Any) -> tuple[str, ...]:
    """The allowed values of a ``Literal[...]`` type (``Optional[Literal[...]]`` too, without ``None``)."""
    if get_origin(literal_type) is Literal:
        return tuple(get_args(literal_type))
    values: list[str] = []
    for arg in get_args(literal_type):
        if get_origin(arg) is Literal:
            values.extend(get_args(arg))
    if not values:
        raise TypeError(f"{literal_type!r} is not a Literal type")
    return tuple(values)


def check_literal(value: Any, literal_type: Any, name: str) -> None:
    """Raise ``ValueError`` naming ``name``, the bad value and the allowed ones unless ``value`` is allowed."""
    allowed = literal_values(literal_type)
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, allowed))}; got {value!r}")


@functools.cache
def _literal_fields(cls: type) -> tuple[tuple[str, Any], ...]:
    """The ``Literal``-typed fields of the dataclass ``cls`` and their types; resolved once per class, since
    ``typing.get_type_hints`` evaluates every annotation again (milliseconds, on each steering call)."""
    hints = typing.get_type_hints(cls)
    fields = [(f.name, hints.get(f.name)) for f in dataclasses.fields(cls)]
    return tuple((name, hint) for name, hint in fields if hint is not None and (
        get_origin(hint) is Literal or any(get_origin(a) is Literal for a in get_args(hint))))


def check_literal_fields(obj: Any, prefix: str = "") -> None:
    """:func:`check_literal` on every ``Literal``-typed field of the dataclass ``obj`` (``prefix`` names it)."""
    for name, hint in _literal_fields(type(obj)):
        value = getattr(obj, name)
        if value is None and type(None) in get_args(hint):
            continue
        check_literal(value, hint, f"{prefix}{name}")
