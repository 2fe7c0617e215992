"""Writes the stage sections of workflow/schemas/config.schema.yaml from the stages' config dataclasses.

    python workflow/scripts/config_schema.py            # rewrites the schema's stage keys from the dataclasses
    python workflow/scripts/config_schema.py --check    # exit status 1 when the schema differs from them

Each stage's config dataclass (its record in pointgs_stages.pipeline.stages names it) declares its keys, their
types (``int``, ``float | None``, ``Literal[...]``), defaults and bounds (``pointgs_stages.bounds.bounded``). This
script writes those into the schema's section of the stage: ``type``, ``enum``, ``default`` and ``minimum``,
``maximum``, ``exclusiveMinimum``, ``exclusiveMaximum`` (of the items, for a list's bounds), for every key and
nested section, and each key's ``description`` from the key's entry in the ``Attributes:`` (or ``Args:``) section
of its dataclass's docstring, or of a base class's for an inherited key: the one place a key's description is
written (whitespace folded, a Sphinx role such as :mod: written as a literal). The schema keeps what the
dataclasses do not say: the stage sections' own descriptions, the top-level keys and what a list's or mapping's
items look like. A key without a docstring entry gets an empty description (tests/test_config_schema.py and
tests/test_workflow.py refuse that: write one); a key the dataclass lost is dropped. Then regenerate docs/CONFIG.md
with workflow/scripts/config_doc.py. tests/test_config_schema.py fails while the schema is stale.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import re
import sys
import typing
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "src"))

from pointgs_stages.bounds import schema_bounds  # noqa: E402
from pointgs_stages.pipeline import stages  # noqa: E402

SCHEMA = REPO / "workflow" / "schemas" / "config.schema.yaml"
BOUND_KEYS = ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum")
_JSON_TYPES = {int: "integer", float: "number", bool: "boolean", str: "string", list: "array", tuple: "array",
               dict: "object"}  # fmt: skip


def json_type(hint) -> tuple[list[str], list | None]:
    """The JSON types a type hint allows (in the hint's order, ``null`` last) and its ``Literal`` values or None."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is typing.Literal:
        return [], list(args)
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        kinds, enum = [], None
        for arg in args:
            if arg is not type(None):
                sub, sub_enum = json_type(arg)
                kinds += [k for k in sub if k not in kinds]
                enum = sub_enum if sub_enum is not None else enum
        return kinds + (["null"] if type(None) in args else []), enum
    if origin in (list, tuple, dict):
        return [_JSON_TYPES[origin]], None
    if hint is typing.Any:
        return [], None
    return [_JSON_TYPES[hint]], None


_SECTION = re.compile(r"(Attributes|Args):\s*")
_ENTRY = re.compile(r"(\w+)(?: \([^)]*\))?:(?:\s+(.*))?")
_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")


def _docstring_entries(doc: str | None) -> dict[str, str]:
    """The ``name: text`` entries of a Google-style docstring's ``Attributes:`` and ``Args:`` sections."""
    entries: dict[str, list[str]] = {}
    section_indent = name = None
    entry_indent = 0
    for line in inspect.cleandoc(doc or "").splitlines():
        indent = len(line) - len(line.lstrip())
        if _SECTION.fullmatch(line.strip()):
            section_indent, name = indent, None
        elif section_indent is None or not line.strip():
            continue
        elif indent <= section_indent:
            section_indent = name = None
        elif (entry := _ENTRY.fullmatch(line.strip())) and (name is None or indent <= entry_indent):
            name, entry_indent = entry.group(1), indent
            entries[name] = [entry.group(2) or ""]
        elif name is not None:
            entries[name].append(line.strip())
    return {key: " ".join(" ".join(parts).split()) for key, parts in entries.items()}


def attribute_docs(cls: type) -> dict[str, str]:
    """Each key's description: its entry in the docstring of ``cls`` or, for an inherited field, of the nearest base
    class that documents it, whitespace folded and each Sphinx role (:mod:, :class:, ...) written as a literal."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        docs.update(_docstring_entries(klass.__dict__.get("__doc__")))
    return {key: _ROLE.sub(r"``\1``", text) for key, text in docs.items()}


def _default(field: dataclasses.Field):
    value = field.default_factory() if field.default_factory is not dataclasses.MISSING else field.default
    return json.loads(json.dumps(dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value))


def write_section(cls: type, node: dict, top: bool) -> None:
    """Sets ``node``'s properties (a section of the schema) from the dataclass ``cls``; ``top``: a stage section,
    whose keys carry their defaults (a nested section's keys take theirs from the section's own default)."""
    hints = typing.get_type_hints(cls)
    docs = attribute_docs(cls)
    old = node.get("properties", {})
    props = {}
    fields = {field.name: field for field in dataclasses.fields(cls)}
    # the schema's order of its keys (docs/CONFIG.md's rows), a new key last
    for field in [fields[name] for name in old if name in fields] + [f for n, f in fields.items() if n not in old]:
        prop = dict(old.get(field.name, {"description": ""}))
        prop["description"] = docs.get(field.name, "")
        hint = hints[field.name]
        if dataclasses.is_dataclass(hint):
            prop["type"] = "object"
            prop["additionalProperties"] = False
            if top or "default" in prop:
                prop["default"] = _default(field)
            write_section(hint, prop, top=False)
            props[field.name] = prop
            continue
        kinds, enum = json_type(hint)
        stated = prop.get("type", [])
        stated = stated if isinstance(stated, list) else [stated]
        if enum is not None:
            prop["enum"] = enum
            kinds = [k for k in stated if k in {_JSON_TYPES[type(v)] for v in enum}]
        else:
            prop.pop("enum", None)
        if set(stated) != set(kinds):
            stated = kinds
        if stated:
            prop["type"] = stated[0] if len(stated) == 1 else stated
        else:
            prop.pop("type", None)
        if top or "default" in prop:
            prop["default"] = _default(field)
        own, items = schema_bounds(field)
        for key in BOUND_KEYS:
            prop.pop(key, None)
        prop.update(own)
        if isinstance(prop.get("items"), dict):
            for key in BOUND_KEYS:
                prop["items"].pop(key, None)
            prop["items"].update(items)
        elif items:
            prop["items"] = {"type": "number", **items}
        props[field.name] = prop
    node["properties"] = props


def generate(schema: dict) -> str:
    """The schema's text with every stage section written from its dataclass."""
    schema = json.loads(json.dumps(schema))
    for section in stages.CONFIG_CLASSES:
        write_section(stages.config_class(section), schema["properties"][section], top=True)
    return yaml.safe_dump(schema, sort_keys=False, width=116, allow_unicode=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare with the schema instead of writing it")
    parser.add_argument("--schema", type=Path, default=SCHEMA)
    args = parser.parse_args(argv)
    current = args.schema.read_text()
    text = generate(yaml.safe_load(current))
    if args.check:
        if current != text:
            print(f"{args.schema} is out of date; run: python workflow/scripts/config_schema.py", file=sys.stderr)
            return 1
        return 0
    args.schema.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
