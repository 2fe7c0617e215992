"""The bounds of a stage's config keys, written once: as metadata of the config dataclass's fields.

A stage's config dataclass declares a bounded key as::

    iterations: int = bounded(1000, minimum=1)
    sample_fraction: float = bounded(0.02, exclusive_minimum=0, maximum=1)
    context_scales: list[float] = bounded(default_factory=lambda: [0.15, 0.4], items=True, exclusive_minimum=0)

and calls :func:`check_bounds` first in its ``__post_init__``, which also refuses a value outside a key's ``Literal``
choices (the choices' one declaration, which ``cli.config_from_dict`` reads as well). The same declaration gives
the JSON-schema keywords (:func:`schema_bounds`, ``minimum``, ``exclusiveMinimum``, ...) that
``workflow/schemas/config.schema.yaml`` must state for the key: ``tests/test_config_bounds.py`` compares, for every
stage section and every key, the schema's type, default, enum and bounds with the dataclass's and fails on any
difference. Cross-key rules (one key below another) and type checks stay in ``__post_init__``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from dataclasses import MISSING, dataclass
from typing import Any

from pointgs_stages.errors import ConfigError

_METADATA_KEY = "bounds"


@dataclass(frozen=True)
class Bounds:
    """Inclusive and exclusive bounds of a number (or, with ``items``, of every number in a list)."""

    minimum: float | None = None
    maximum: float | None = None
    exclusive_minimum: float | None = None
    exclusive_maximum: float | None = None
    items: bool = False

    def violation(self, value: Any) -> str | None:
        """Why ``value`` (a number; None passes) is out of bounds, e.g. ``"must be >= 1"``; None when it is in."""
        if value is None or isinstance(value, bool) or not isinstance(value, (int, float)):
            return None
        if math.isnan(value):
            return f"must be {self.text()}"
        low_ok = (self.minimum is None or value >= self.minimum) and (
            self.exclusive_minimum is None or value > self.exclusive_minimum
        )
        high_ok = (self.maximum is None or value <= self.maximum) and (
            self.exclusive_maximum is None or value < self.exclusive_maximum
        )
        return None if low_ok and high_ok else f"must be {self.text()}"

    def text(self) -> str:
        """``>= 1``, ``> 0``, ``in (0, 1]``: the bounds as a message says them."""
        low = (self.minimum, "[") if self.minimum is not None else (self.exclusive_minimum, "(")
        high = (self.maximum, "]") if self.maximum is not None else (self.exclusive_maximum, ")")
        if low[0] is not None and high[0] is not None:
            return f"in {low[1]}{_num(low[0])}, {_num(high[0])}{high[1]}"
        if low[0] is not None:
            return (">= " if low[1] == "[" else "> ") + _num(low[0])
        if high[0] is not None:
            return ("<= " if high[1] == "]" else "< ") + _num(high[0])
        return "a number"

    def schema(self) -> dict[str, float]:
        """The JSON-schema keywords of these bounds (of the items' schema when ``items``)."""
        pairs = (
            ("minimum", self.minimum), ("maximum", self.maximum),
            ("exclusiveMinimum", self.exclusive_minimum), ("exclusiveMaximum", self.exclusive_maximum),
        )  # fmt: skip
        return {name: value for name, value in pairs if value is not None}


def _num(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else str(value)


def bounded(
    default: Any = MISSING,
    *,
    default_factory: Any = MISSING,
    minimum: float | None = None,
    maximum: float | None = None,
    exclusive_minimum: float | None = None,
    exclusive_maximum: float | None = None,
    items: bool = False,
) -> Any:
    """A dataclass field with its default and its bounds (``items``: the bounds of every number of a list)."""
    bounds = Bounds(minimum, maximum, exclusive_minimum, exclusive_maximum, items)
    if not bounds.schema():
        raise TypeError("bounded() without a bound: declare a plain default instead")
    return dataclasses.field(default=default, default_factory=default_factory, metadata={_METADATA_KEY: bounds})


def bounds_of(field: dataclasses.Field) -> Bounds | None:
    """A field's declared bounds, or None."""
    return field.metadata.get(_METADATA_KEY)


def schema_bounds(field: dataclasses.Field) -> tuple[dict[str, float], dict[str, float]]:
    """``(the key's bounds, its items' bounds)`` as JSON-schema keywords; empty where none is declared."""
    bounds = bounds_of(field)
    if bounds is None:
        return {}, {}
    return ({}, bounds.schema()) if bounds.items else (bounds.schema(), {})


@functools.lru_cache(maxsize=None)
def _choices(cls: type) -> dict[str, tuple]:
    """Field name -> the values of its ``Literal`` type (``Optional[Literal]`` adds None), for a dataclass type."""
    found = {}
    for name, hint in typing.get_type_hints(cls).items():
        args = typing.get_args(hint)
        if typing.get_origin(hint) is typing.Literal:
            found[name] = args
        elif type(None) in args and any(typing.get_origin(a) is typing.Literal for a in args):
            found[name] = (None,) + next(typing.get_args(a) for a in args if typing.get_origin(a) is typing.Literal)
    return found


def check_bounds(config: Any, where: str) -> None:
    """Refuses a config dataclass whose keys lie outside their declared bounds or ``Literal`` choices.

    Args:
        config: the config dataclass instance (called from its ``__post_init__``).
        where: its section's name in messages (``"distill"``, ``"group.learned"``).

    Raises:
        ConfigError: ``config key distill.scales_per_iter must be >= 2, got 1``;
            ``config key cluster.method: 'x' is not one of ['affinity', 'vote']``.
    """
    for name, choices in _choices(type(config)).items():
        value = getattr(config, name)
        if value not in choices:
            named = [c for c in choices if c is not None]
            raise ConfigError(f"config key {where}.{name}: {value!r} is not one of {named}")
    for field in dataclasses.fields(config):
        bounds = bounds_of(field)
        if bounds is None:
            continue
        value = getattr(config, field.name)
        values = list(value) if bounds.items and isinstance(value, (list, tuple)) else [value]
        for item in values:
            why = bounds.violation(item)
            if why is not None:
                subject = "every item of config key" if bounds.items else "config key"
                raise ConfigError(f"{subject} {where}.{field.name} {why}, got {value!r}")
