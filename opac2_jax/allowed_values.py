"""The allowed values of every numeric option, declared next to the option and checked in one place.

A domain is written as --help and the error message show it: intervals `[0, 1)`, `(0, inf)`, sets
`{1, 2}` or `{newton, cg}`, and alternatives joined by ` or ` (`-1 or [1, inf)`, `(-inf, inf) or
nan`). A dataclass field carries its domain as field metadata (`option(default, "[0, 1)")`, or
`{"domain": ...}` where this module cannot be imported, as in `envs_mjx.physics`); the fields of
`TrainConfig`, which tyro turns into flags, as `Annotated[type, within("[0, 1)")]`, which --help
shows after the default.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from typing import Any, Callable, Union


DOMAIN = "domain"  # the field-metadata key


class OutOfDomain(ValueError):
    """A value outside its option's domain; the message names the option, the value and the domain."""


@dataclasses.dataclass(frozen=True)
class _Interval:
    lo: float
    hi: float
    lo_closed: bool
    hi_closed: bool

    def __contains__(self, x: float) -> bool:
        above = x >= self.lo if self.lo_closed else x > self.lo
        below = x <= self.hi if self.hi_closed else x < self.hi
        return above and below


def _number(text: str) -> Union[int, float, str]:
    """'3' -> 3, '0.5' -> 0.5, 'inf' -> inf; any other word stays a word (a set of names)."""
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            continue
    return text


@functools.lru_cache(maxsize=None)
def _parse(text: str) -> tuple[Any, ...]:
    """The alternatives of a domain text: _Interval, a frozenset of values, or math.nan."""
    parts: list[Any] = []
    for alt in (a.strip() for a in text.split(" or ")):
        if alt == "nan":
            parts.append(math.nan)
        elif alt[:1] in "[(" and alt[-1:] in "])":
            lo, hi = (_number(x.strip()) for x in alt[1:-1].split(","))
            parts.append(_Interval(float(lo), float(hi), alt[0] == "[", alt[-1] == "]"))
        elif alt[:1] == "{" and alt[-1:] == "}":
            parts.append(frozenset(_number(x.strip()) for x in alt[1:-1].split(",")))
        else:
            parts.append(frozenset([_number(alt)]))
    return tuple(parts)


def contains(text: str, value: Any) -> bool:
    """Whether `value` lies in the domain written `text` (NaN only where the domain names nan)."""
    if isinstance(value, bool):  # True == 1, but a switch is no count
        return False
    for part in _parse(text):
        if isinstance(part, frozenset):
            if value in part:
                return True
        elif not isinstance(value, (int, float)):
            continue
        elif isinstance(part, float):  # nan
            if math.isnan(value):
                return True
        elif value in part:
            return True
    return False


def check(flag: str, value: Any, text: str, integer: bool = False, sep: str = " ") -> None:
    """OutOfDomain naming `flag` and `value` as the user wrote them (`flag` `sep` `value`) unless
    `value` lies in `text` (and, with `integer`, is a whole number)."""
    shown = f"{flag}{sep}{_shown(value)}"
    if integer and (isinstance(value, bool) or not isinstance(value, int)):
        raise OutOfDomain(f"{shown}: must be an integer in {text}")
    if not contains(text, value):
        raise OutOfDomain(f"{shown}: must be in {text}")


def _shown(value: Any) -> str:
    """A value as it was most likely typed: 0.0 as 0, 1e-05 as 1e-05."""
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


def option(default: Any, domain: str, **kw: Any) -> Any:
    """A dataclass field with `default` whose allowed values are `domain`."""
    return dataclasses.field(default=default, metadata={DOMAIN: domain, **kw.pop("metadata", {})}, **kw)


@dataclasses.dataclass(frozen=True)
class Within:
    """The domain of a command-line option; called by tyro, it is the --help hint after the help text.

    `text` is the domain, or a function that finds it (for a flag whose domain is declared elsewhere,
    read only when --help is shown); `hint` formats it with the default."""

    text: Union[str, Callable[[], str]]
    hint: str = "(default: {default}; allowed: {domain})"

    def resolve(self) -> str:
        return self.text if isinstance(self.text, str) else self.text()

    def __call__(self, default_label: str) -> str:
        return self.hint.format(default=default_label, domain=self.resolve())


def within(text: Union[str, Callable[[], str]], hint: str = Within.hint) -> Any:
    """`Annotated[int, within("[1, inf)")]`: the option's domain, checked by `check_fields`, shown by --help."""
    import tyro  # only the command line needs it

    return tyro.conf.arg(help_behavior_hint=Within(text, hint))


def domain_of(cls: type, name: str) -> str | None:
    """The domain declared for field `name` of dataclass `cls` (field metadata or `within`), or None."""
    field = next(f for f in dataclasses.fields(cls) if f.name == name)
    if DOMAIN in field.metadata:
        return field.metadata[DOMAIN]
    hint = _hints(cls)[name]
    for meta in getattr(hint, "__metadata__", ()):
        marker = getattr(meta, "help_behavior_hint", None)
        if isinstance(marker, Within):
            return marker.resolve()
    return None


@functools.lru_cache(maxsize=None)
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls, include_extras=True)


def value_type(cls: type, name: str) -> type:
    """The field's type without Annotated and Optional: int, float, bool, str, tuple, ..."""
    hint = _hints(cls)[name]
    if typing.get_origin(hint) is typing.Annotated:
        hint = typing.get_args(hint)[0]
    if typing.get_origin(hint) in (Union, types.UnionType):
        hint = next(a for a in typing.get_args(hint) if a is not type(None))
    return typing.get_origin(hint) or hint


def is_numeric(cls: type, name: str) -> bool:
    """Whether the field holds a number (or a tuple of numbers), so it must declare a domain."""
    return value_type(cls, name) in (int, float, tuple)


def check_fields(obj: Any, flag: Callable[[str], str] = lambda name: name) -> None:
    """Check every field of dataclass instance `obj` that declares a domain (None means "unset"
    and is skipped; a tuple is checked element by element); `flag` names a field in the message."""
    for field in dataclasses.fields(obj):
        text = domain_of(type(obj), field.name)
        value = getattr(obj, field.name)
        if text is None or value is None:
            continue
        kind = value_type(type(obj), field.name)
        for v in value if isinstance(value, tuple) else (value,):
            check(flag(field.name), v, text, integer=kind is int)
