"""Each stage key's type, default, enum and bounds are declared once, in its config dataclass (bounds as field
metadata, pointgs_stages.bounds): the schema's copy of every key must agree with the declaration, and the dataclass
must refuse what the declaration refuses and take what it allows."""

from __future__ import annotations

import dataclasses
import json
import typing
from pathlib import Path

import pytest
import yaml

from pointgs_stages.bounds import Bounds, bounded, bounds_of, check_bounds, schema_bounds
from pointgs_stages.errors import ConfigError
from pointgs_stages.pipeline import stages

REPO = Path(__file__).resolve().parents[1]
_JSON_TYPES = {int: "integer", float: "number", bool: "boolean", str: "string", list: "array", tuple: "array",
               dict: "object"}  # fmt: skip


def _schema() -> dict:
    with open(REPO / "workflow" / "schemas" / "config.schema.yaml") as fh:
        return yaml.safe_load(fh)


def declared_keys(cls: type, where: str):
    """``(where.key, dataclass field, type hint, owning class)`` of every key of a section, nested sections included."""
    hints = typing.get_type_hints(cls)
    for field in dataclasses.fields(cls):
        hint = hints[field.name]
        if dataclasses.is_dataclass(hint):
            yield from declared_keys(hint, f"{where}.{field.name}")
        else:
            yield f"{where}.{field.name}", field, hint, cls


def _schema_node(schema: dict, key: str) -> dict:
    node = schema
    for name in key.split("."):
        node = node["properties"][name]
    return node


def json_type(hint) -> tuple[set[str], list | None]:
    """The JSON types a hint allows, and its enum (a Literal's values) or None."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is typing.Literal:
        return set(), list(args)
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        kinds, enum = set(), None
        for arg in args:
            if arg is type(None):
                kinds.add("null")
            else:
                sub, sub_enum = json_type(arg)
                kinds |= sub
                enum = sub_enum if sub_enum is not None else enum
        return kinds, enum
    if origin in (list, tuple, dict):
        return {_JSON_TYPES[origin]}, None
    if hint is typing.Any:
        return set(), None
    return {_JSON_TYPES[hint]}, None


def _all_keys():
    for section in sorted(stages.CONFIG_CLASSES):
        yield from declared_keys(stages.config_class(section), section)


ALL_KEYS = list(_all_keys())


@pytest.mark.parametrize("key,field,hint,owner", ALL_KEYS, ids=[k[0] for k in ALL_KEYS])
def test_schema_states_the_declaration(key, field, hint, owner):
    """The schema's type, enum, default and bounds of every key are its dataclass field's."""
    prop = _schema_node(_schema(), key)
    kinds, enum = json_type(hint)
    stated = prop.get("type", [])
    stated = set(stated if isinstance(stated, list) else [stated])
    if enum is not None:  # a Literal: the schema may name its values' type beside the enum
        kinds |= {_JSON_TYPES[type(value)] for value in enum} & stated
    assert stated == kinds, f"{key}: schema type {stated} != declared {kinds}"
    assert prop.get("enum") == enum, f"{key}: schema enum {prop.get('enum')} != declared {enum}"
    default = field.default_factory() if field.default_factory is not dataclasses.MISSING else field.default
    if key.count(".") == 1 or "default" in prop:  # a nested section's keys take their defaults from the section's
        assert prop.get("default") == json.loads(json.dumps(default)), key
    own, items = schema_bounds(field)
    names = ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum")
    assert {k: prop[k] for k in names if k in prop} == own, f"{key}: schema bounds differ from the declaration"
    stated_items = prop.get("items", {}) if isinstance(prop.get("items"), dict) else {}
    assert {k: stated_items[k] for k in names if k in stated_items} == items, f"{key}: items' bounds differ"


def _build(owner: type, **values):
    config = owner(**values)
    if hasattr(config, "validate"):  # partition checks when its stage runs, not when built
        config.validate()
    return config


def _edge_values(bounds: Bounds, is_int: bool) -> tuple[list, list]:
    """(values the bounds allow at their edges, values just outside them)."""
    step = 1 if is_int else 1e-6
    inside, outside = [], []
    if bounds.minimum is not None:
        inside.append(bounds.minimum)
        outside.append(bounds.minimum - step)
    if bounds.exclusive_minimum is not None:
        inside.append(bounds.exclusive_minimum + step)
        outside.append(bounds.exclusive_minimum)
    if bounds.maximum is not None:
        inside.append(bounds.maximum)
        outside.append(bounds.maximum + step)
    if bounds.exclusive_maximum is not None:
        inside.append(bounds.exclusive_maximum - step)
        outside.append(bounds.exclusive_maximum)
    cast = int if is_int else float
    return [cast(v) for v in inside], [cast(v) for v in outside]


BOUNDED = [k for k in ALL_KEYS if bounds_of(k[1]) is not None]
#: Keys bound to another key of their section (a cross-key rule of ``__post_init__``): the value the other takes
#: while one is probed at its edge.
COMPANIONS = {"partition.max_piece_m": lambda value: {"min_piece_m": value}}


@pytest.mark.parametrize("key,field,hint,owner", BOUNDED, ids=[k[0] for k in BOUNDED])
def test_dataclass_keeps_the_declared_bounds(key, field, hint, owner):
    """Just outside a declared bound the dataclass refuses the key; at the bound it takes it, so no check of its own
    holds a bound of another value."""
    bounds = bounds_of(field)
    default = field.default_factory() if field.default_factory is not dataclasses.MISSING else field.default
    is_int = isinstance(default[0] if bounds.items else default, int)
    inside, outside = _edge_values(bounds, is_int)
    for value in outside:
        with pytest.raises((ConfigError, ValueError)):
            _build(owner, **{field.name: [value] if bounds.items else value})
    for value in inside:
        others = COMPANIONS.get(key, lambda value: {})(value)
        _build(owner, **{field.name: [value] if bounds.items else value}, **others)


def test_the_vote_stage_names_every_rasterizer_backend():
    """vote.backend's Literal (and so the schema's enum) is splat.BACKENDS."""
    from pointgs_stages.ablation.vote import VoteConfig
    from pointgs_stages.splat import BACKENDS

    assert typing.get_args(typing.get_type_hints(VoteConfig)["backend"]) == BACKENDS


def test_check_bounds_messages():
    @dataclasses.dataclass
    class Section:
        count: int = bounded(3, minimum=2)
        share: float = bounded(0.5, exclusive_minimum=0, maximum=1)
        lengths: list = bounded(default_factory=lambda: [1.0], exclusive_minimum=0, items=True)
        free: int = -5
        mode: typing.Literal["a", "b"] = "a"
        maybe: typing.Optional[typing.Literal["x"]] = None

        def __post_init__(self):
            check_bounds(self, "demo")

    Section()
    with pytest.raises(ConfigError, match=r"^config key demo.count must be >= 2, got 1$"):
        Section(count=1)
    with pytest.raises(ConfigError, match=r"^config key demo.share must be in \(0, 1\], got 0.0$"):
        Section(share=0.0)
    with pytest.raises(ConfigError, match=r"every item of config key demo.lengths must be > 0, got \[1.0, 0.0\]"):
        Section(lengths=[1.0, 0.0])
    with pytest.raises(ConfigError, match=r"^config key demo.mode: 'c' is not one of \['a', 'b'\]$"):
        Section(mode="c")
    Section(maybe="x")
    with pytest.raises(ConfigError, match="demo.maybe"):
        Section(maybe="y")
    assert schema_bounds(dataclasses.fields(Section)[1]) == ({"maximum": 1, "exclusiveMinimum": 0}, {})
    assert schema_bounds(dataclasses.fields(Section)[2]) == ({}, {"exclusiveMinimum": 0})
    with pytest.raises(TypeError):
        bounded(1)
