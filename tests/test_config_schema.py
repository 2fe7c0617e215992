"""The schema's stage sections are written from the stages' config dataclasses (workflow/scripts/config_schema.py)
and must match them: each key's type, default and bounds from its declaration, its description from its entry in the
dataclass docstring."""

from __future__ import annotations

import dataclasses
import typing

import yaml

from pointgs_stages.bounds import bounded
from pointgs_stages.pipeline import stages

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


def _stage_keys():
    """(dotted key, its dataclass, its schema node) of every stage key, nested sections' keys included."""
    schema = yaml.safe_load(_generator().SCHEMA.read_text())

    def walk(cls, node, prefix):
        hints = typing.get_type_hints(cls)
        for field in dataclasses.fields(cls):
            prop = node["properties"][field.name]
            yield prefix + field.name, cls, prop
            if dataclasses.is_dataclass(hints[field.name]):
                yield from walk(hints[field.name], prop, f"{prefix}{field.name}.")

    for section in stages.CONFIG_CLASSES:
        yield from walk(stages.config_class(section), schema["properties"][section], f"{section}.")


def test_every_stage_key_has_a_docstring_entry():
    """A key's description is written once, in its dataclass's docstring (``Attributes:``); the schema's and
    docs/CONFIG.md's are generated from it."""
    gen = _generator()
    missing = [key for key, cls, _ in _stage_keys() if not gen.attribute_docs(cls).get(key.rsplit(".", 1)[1])]
    assert not missing, f"stage keys without an entry in their dataclass docstring's Attributes section: {missing}"


def test_schema_descriptions_are_the_docstring_entries():
    gen = _generator()
    differ = [key for key, cls, prop in _stage_keys()
              if prop.get("description") != gen.attribute_docs(cls).get(key.rsplit(".", 1)[1])]  # fmt: skip
    assert not differ, (
        f"schema descriptions that differ from their docstring entries: {differ}; edit the docstring, then run "
        "python workflow/scripts/config_schema.py and python workflow/scripts/config_doc.py"
    )


@dataclasses.dataclass
class _Base:
    """A base.

    Attributes:
        count: the base's text, overridden below.
        fresh: whether it is
            fresh (an inherited entry, two lines).
    """

    count: int = 1
    fresh: bool = True


def test_attribute_docs_reads_the_entries_and_their_bases():
    gen = _generator()
    assert gen.attribute_docs(_Section) == {
        "count": "how many (see ``pointgs_stages.bounds``).",
        "fresh": "whether it is fresh (an inherited entry, two lines).",
        "share": "a share: of what, in", "mode": "", "lengths": "sizes", "inner": "nested.",
    }  # fmt: skip
    assert gen.attribute_docs(_Inner) == {"depth": "how deep."}


@dataclasses.dataclass
class _Inner:
    """Inner.

    Args:
        depth: how deep.
    """

    depth: int = bounded(2, minimum=1)


@dataclasses.dataclass
class _Section(_Base):
    """A section.

    Attributes:
        count: how many (see :mod:`~pointgs_stages.bounds`).
        share: a share: of what,
            in
        mode:
        lengths (list): sizes
        inner: nested.

    Raises:
        nothing: not an entry.
    """

    count: int = bounded(3, minimum=2)
    share: float | None = bounded(0.5, exclusive_minimum=0, maximum=1)
    mode: typing.Literal["a", "b"] = "a"
    lengths: list = bounded(default_factory=lambda: [1.0], exclusive_minimum=0, items=True)
    inner: _Inner = dataclasses.field(default_factory=_Inner)


def test_write_section_states_the_declaration_and_the_docstring():
    gen = _generator()
    node = {"properties": {
        "share": {"type": ["number", "null"], "default": 0.9, "minimum": 0, "description": "an old text"},
        "count": {"type": "integer", "default": 3, "minimum": 1, "description": "how many"},
        "mode": {"type": "string", "enum": ["a"], "default": "a", "description": "the mode"},
        "lengths": {"type": "array", "items": {"type": "number"}, "default": [1.0], "description": "sizes"},
        "gone": {"type": "integer", "default": 1, "description": "a key the dataclass lost"},
        "inner": {"type": "object", "description": "nested", "properties": {"depth": {"type": "integer"}}},
    }}  # fmt: skip
    gen.write_section(_Section, node, top=True)
    props = node["properties"]
    assert list(props) == ["share", "count", "mode", "lengths", "inner", "fresh"]  # the schema's order, new last
    assert props["share"] == {"type": ["number", "null"], "default": 0.5, "description": "a share: of what, in",
                              "exclusiveMinimum": 0, "maximum": 1}  # fmt: skip
    assert props["count"] == {"type": "integer", "default": 3, "minimum": 2,
                              "description": "how many (see ``pointgs_stages.bounds``)."}  # fmt: skip
    assert props["mode"] == {"type": "string", "enum": ["a", "b"], "default": "a", "description": ""}
    assert props["lengths"]["items"] == {"type": "number", "exclusiveMinimum": 0}
    assert props["fresh"] == {  # inherited, with its base class's entry
        "description": "whether it is fresh (an inherited entry, two lines).", "type": "boolean", "default": True}
    inner = props["inner"]
    assert inner["default"] == {"depth": 2} and inner["additionalProperties"] is False
    # a nested key: no default of its own; its description from the nested dataclass's docstring
    assert inner["properties"]["depth"] == {"type": "integer", "minimum": 1, "description": "how deep."}
