"""docs/CONFIG.md is generated from the schemas (workflow/scripts/config_doc.py) and must match them."""

from __future__ import annotations

from pathlib import Path

from helpers import load_script

REPO = Path(__file__).resolve().parents[1]


def _generator():
    return load_script('workflow/scripts/config_doc.py')


def test_config_md_is_up_to_date_with_the_schemas():
    """Fails when a schema changed and docs/CONFIG.md was not regenerated."""
    gen = _generator()
    assert (REPO / "docs" / "CONFIG.md").read_text() == gen.generate(), (
        "docs/CONFIG.md is out of date with workflow/schemas/; run: python workflow/scripts/config_doc.py"
    )


def test_every_schema_key_is_on_the_page():
    gen = _generator()
    text = (REPO / "docs" / "CONFIG.md").read_text()

    def keys(node, prefix=""):
        for name, prop in node.get("properties", {}).items():
            if "properties" in prop:
                if prefix:  # a nested group such as group.learned: a row of its section and its own table
                    yield prefix + name
                assert f"## {prefix}{name}\n" in text, prefix + name
                yield from keys(prop, prefix + name + ".")
            else:
                yield prefix + name

    for key in keys(gen.load(gen.CONFIG_SCHEMA)):
        assert f"| `{key}` |" in text, key


def test_generator_on_a_small_schema(tmp_path):
    gen = _generator()
    schema = {
        "description": "a tiny config",
        "properties": {
            "name": {"type": "string", "default": "demo", "description": "which | one"},
            "stage": {
                "type": "object",
                "description": "A stage.",
                "properties": {
                    "mode": {"enum": ["a", "b"], "default": "a", "description": "the mode"},
                    "count": {"type": "integer", "minimum": 1, "default": 3, "description": "how\n  many"},
                    "limit": {"type": ["number", "null"], "default": None, "description": "optional"},
                    "sizes": {"type": "array", "items": {"type": "integer"}, "default": [1, 2]},
                    "inner": {"type": "object", "properties": {"x": {"type": "number", "exclusiveMinimum": 0}}},
                },
            },
        },
    }
    text = gen.render(schema)
    assert "## Top level" in text and "## stage" in text and "## stage.inner" in text
    assert "| `name` | string | `\"demo\"` | which \\| one |" in text
    assert "| `stage.mode` | one of `a`, `b` | `\"a\"` | the mode |" in text
    assert "| `stage.count` | integer (≥ 1) | `3` | how many |" in text
    assert "| `stage.limit` | number or null | `null` | optional |" in text
    assert "| `stage.sizes` | array of integer | `[1, 2]` |  |" in text
    assert "| `stage.inner.x` | number (> 0) | – |  |" in text
    assert text.index("## stage\n") < text.index("## stage.inner")
    out = tmp_path / "CONFIG.md"
    out.write_text(text)
    assert gen.main(["--check", "--output", str(out)]) == 1  # the repository's schemas, not the tiny one
    assert gen.main(["--output", str(out)]) == 0 and gen.main(["--check", "--output", str(out)]) == 0
