"""The schema's stage sections are written from the stages' config dataclasses (workflow/scripts/config_schema.py)
and must match them."""

from __future__ import annotations

import dataclasses
import typing

import yaml

from pointgs_stages.bounds import bounded

from helpers import load_script



def _generator():
    return load_script('workflow/scripts/config_schema.py')


def test_schema_is_up_to_date_with_the_dataclasses():
    """Fails when a stage's dataclass changed a key's type, default or bounds and the schema was not rewritten."""
    gen = _generator()
    assert gen.SCHEMA.read_text() == gen.generate(yaml.safe_load(gen.SCHEMA.read_text())), (
        "workflow/schemas/config.schema.yaml is out of date with the config dataclasses; run: "
        "python workflow/scripts/config_schema.py, then python workflow/scripts/config_doc.py"
    )


@dataclasses.dataclass
class _Inner:
    depth: int = bounded(2, minimum=1)


@dataclasses.dataclass
class _Section:
    count: int = bounded(3, minimum=2)
    share: float | None = bounded(0.5, exclusive_minimum=0, maximum=1)
    mode: typing.Literal["a", "b"] = "a"
    lengths: list = bounded(default_factory=lambda: [1.0], exclusive_minimum=0, items=True)
    fresh: bool = True
    inner: _Inner = dataclasses.field(default_factory=_Inner)


def test_write_section_states_the_declaration_and_keeps_the_descriptions():
    gen = _generator()
    node = {"properties": {
        "share": {"type": ["number", "null"], "default": 0.9, "minimum": 0, "description": "a share"},
        "count": {"type": "integer", "default": 3, "minimum": 1, "description": "how many"},
        "mode": {"type": "string", "enum": ["a"], "default": "a", "description": "the mode"},
        "lengths": {"type": "array", "items": {"type": "number"}, "default": [1.0], "description": "sizes"},
        "gone": {"type": "integer", "default": 1, "description": "a key the dataclass lost"},
        "inner": {"type": "object", "description": "nested", "properties": {"depth": {"type": "integer"}}},
    }}  # fmt: skip
    gen.write_section(_Section, node, top=True)
    props = node["properties"]
    assert list(props) == ["share", "count", "mode", "lengths", "inner", "fresh"]  # the schema's order, new last
    assert props["share"] == {"type": ["number", "null"], "default": 0.5, "description": "a share",
                              "exclusiveMinimum": 0, "maximum": 1}  # fmt: skip
    assert props["count"] == {"type": "integer", "default": 3, "minimum": 2, "description": "how many"}
    assert props["mode"] == {"type": "string", "enum": ["a", "b"], "default": "a", "description": "the mode"}
    assert props["lengths"]["items"] == {"type": "number", "exclusiveMinimum": 0}
    assert props["fresh"] == {"description": "", "type": "boolean", "default": True}
    inner = props["inner"]
    assert inner["default"] == {"depth": 2} and inner["additionalProperties"] is False
    assert inner["properties"]["depth"] == {"type": "integer", "minimum": 1}  # a nested key: no default of its own
