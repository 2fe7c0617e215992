"""The package's layout: no import circles, no import against the layers, no stage importing another stage, no module
too big to know.

The imports are those :func:`pointgs_stages.provenance.module_hash` follows (anywhere in a module: at the top,
inside functions, under ``TYPE_CHECKING``), so what this test checks is what decides which stages rerun.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from pointgs_stages import provenance
from pointgs_stages.pipeline import stages

PACKAGE_DIR = Path(provenance.__file__).resolve().parent

#: The stages in data-flow order (pointgs_stages.pipeline.stages, which the rule files read too). A stage imports from
#: itself and the lower layers only, never from another stage, not even one before it: what two stages share lives
#: below them (io/ readers and writers, geometry/ maths, splat/ the rasterizer and the Gaussian model), so that a
#: stage's code hash covers its own code and what is shared, and no other stage's.
STAGE_ORDER = list(stages.STAGE_ORDER)
#: Below every stage: they import no stage.
LOWER_LAYERS = {"errors", "numerics", "provenance", "bounds", "cli", "io", "geometry", "splat", "datasets", "optim", "pipeline"}
#: Above every stage: they may import any stage; no stage or lower layer imports them.
UPPER_LAYERS = {"report", "ablation"}
MAX_LINES = 700


def all_modules() -> list[str]:
    return [provenance.PACKAGE, *provenance.package_modules(provenance.PACKAGE)]


def import_graph() -> dict[str, set[str]]:
    return {module: provenance.imports_of(module) - {module} for module in all_modules()}


def top_level(module: str) -> str:
    """``pointgs_stages.segment.graph`` -> ``segment``; the package itself -> ``""``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def wrong_way_imports(graph: dict[str, set[str]]) -> list[str]:
    """``a -> b`` for every import that goes against the layers or the data flow (an import between two stages is
    :func:`cross_stage_imports`' to report as well)."""
    known = set(STAGE_ORDER) | LOWER_LAYERS | UPPER_LAYERS | {""}
    wrong = []
    for module, imported in sorted(graph.items()):
        source = top_level(module)
        assert source in known, f"{module}: top-level {source!r} is in no layer; add it to STAGE_ORDER or a layer"
        for target_module in sorted(imported):
            target = top_level(target_module)
            if target in ("", source):
                continue
            if source in LOWER_LAYERS:
                ok = target in LOWER_LAYERS
            elif source in STAGE_ORDER:
                ok = target in LOWER_LAYERS or (
                    target in STAGE_ORDER and STAGE_ORDER.index(target) < STAGE_ORDER.index(source)
                )
            else:  # report, ablation
                ok = True
            if not ok:
                wrong.append(f"{module} -> {target_module}")
    return wrong


def cross_stage_imports(graph: dict[str, set[str]]) -> list[str]:
    """``a -> b`` for every import of one stage's module by another stage's (report, ablation and the glue package
    may import any stage)."""
    stages_ = set(STAGE_ORDER)
    return [
        f"{module} -> {target_module}"
        for module, imported in sorted(graph.items())
        for target_module in sorted(imported)
        if top_level(module) in stages_ and top_level(target_module) in stages_ - {top_level(module)}
    ]


def test_every_module_is_in_a_layer_and_parsed():
    modules = all_modules()
    assert "pointgs_stages.segment.stage" in modules and "pointgs_stages.report.figures" in modules
    assert {top_level(m) for m in modules} - {""} <= set(STAGE_ORDER) | LOWER_LAYERS | UPPER_LAYERS


def test_no_import_circle():
    assert cycles(import_graph()) == []


def test_no_import_against_the_data_flow():
    assert wrong_way_imports(import_graph()) == []


def test_no_stage_imports_another_stage():
    """What two stages use lives in a lower layer (io/, geometry/, splat/), and each imports it from there."""
    assert cross_stage_imports(import_graph()) == []


def test_the_checks_catch_a_circle_and_a_backward_import():
    graph = {
        "pointgs_stages.cluster": {"pointgs_stages.distill.scale_gate"},
        "pointgs_stages.distill.scale_gate": {"pointgs_stages.cluster"},
        "pointgs_stages.io.h5": {"pointgs_stages.errors"},
        "pointgs_stages.geometry.cameras": {"pointgs_stages.project"},
        "pointgs_stages.report.figures": {"pointgs_stages.evaluate"},
    }
    assert cycles(graph) == [["pointgs_stages.cluster", "pointgs_stages.distill.scale_gate"]]
    assert wrong_way_imports(graph) == [
        "pointgs_stages.distill.scale_gate -> pointgs_stages.cluster",
        "pointgs_stages.geometry.cameras -> pointgs_stages.project",
    ]
    assert cross_stage_imports(graph) == [
        "pointgs_stages.cluster -> pointgs_stages.distill.scale_gate",
        "pointgs_stages.distill.scale_gate -> pointgs_stages.cluster",
    ]


def test_the_check_catches_a_stage_importing_another_stage():
    """Earlier or later in the data flow, a module or a package's ``__init__``: any other stage is refused; the
    stage's own modules, the lower layers, and report, ablation and the glue importing stages are not."""
    graph = {
        "pointgs_stages.transfer": {"pointgs_stages.align", "pointgs_stages.io.h5", "pointgs_stages.geometry"},
        "pointgs_stages.render": {"pointgs_stages.fit.model", "pointgs_stages.splat.model"},
        "pointgs_stages.baseline": {"pointgs_stages.group"},
        "pointgs_stages.distill.stage": {"pointgs_stages.distill.config", "pointgs_stages.cli"},
        "pointgs_stages.report.figures": {"pointgs_stages.evaluate", "pointgs_stages.project"},
        "pointgs_stages.ablation.vote": {"pointgs_stages.segment.masks_file"},
        "pointgs_stages.pipeline.variants": {"pointgs_stages.pipeline.stages"},
        "pointgs_stages.geometry.cameras": {"pointgs_stages.errors"},
    }
    assert cross_stage_imports(graph) == [
        "pointgs_stages.baseline -> pointgs_stages.group",
        "pointgs_stages.render -> pointgs_stages.fit.model",
        "pointgs_stages.transfer -> pointgs_stages.align",
    ]


@pytest.mark.parametrize("module", all_modules())
def test_module_is_small_enough_to_know(module):
    path = provenance._module_file(module)
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_LINES, f"{path} has {lines} lines: split it by what its parts hold"


def test_package_stage_hash_covers_modules_its_init_does_not_import(tmp_path):
    """A stage package's hash covers every module in it, also those that only its ``__main__`` reaches."""
    import shutil
    import subprocess
    import sys

    copy = tmp_path / "pkg" / "pointgs_stages"
    shutil.copytree(PACKAGE_DIR, copy, ignore=shutil.ignore_patterns("__pycache__"))
    edited = copy / "group" / "descriptors.py"
    edited.write_text(edited.read_text() + "\n# an edit\n")
    code = (
        "import sys; sys.path.insert(0, %r); from pointgs_stages import provenance; "
        "print(provenance.module_hash('group'), provenance.module_hash('evaluate'))" % str(copy.parent)
    )
    after_group, after_evaluate = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                                 check=True).stdout.split()  # fmt: skip
    assert after_group != provenance.module_hash("group")
    assert after_evaluate == provenance.module_hash("evaluate")


def _imports_by_full_walk(path: Path, module: str) -> set[str]:
    """The obviously complete scan :func:`provenance._imports` replaces: every node of the tree, ``ast.walk``."""
    import ast

    is_package = path.name == "__init__.py"
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = module.split(".")
                base = parts if is_package else parts[:-1]
                base = base[: len(base) - (node.level - 1)]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            found.add(prefix)
            found.update(f"{prefix}.{alias.name}" for alias in node.names)
    return {name for name in found if provenance._module_file(name) is not None}


def test_import_scan_finds_what_a_full_walk_finds():
    """The statement-only scan misses no import of the package's modules (checked against ``ast.walk``)."""
    for module in all_modules():
        path = provenance._module_file(module)
        assert provenance._imports(path, module) == _imports_by_full_walk(path, module), module


def test_import_scan_sees_nested_and_relative_imports(tmp_path):
    source = tmp_path / "probe.py"
    source.write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    import pointgs_stages.errors\n"
        "def f():\n    try:\n        from pointgs_stages import cli\n    except ImportError:\n"
        "        from . import optim\n    finally:\n        pass\n"
        "class C:\n    def g(self):\n        with open('x'):\n            for _ in ():\n"
        "                from .io import h5\n"
        "def h(x):\n    match x:\n        case 1:\n            from pointgs_stages.splat import cpu\n"
    )
    found = provenance._imports(source, "pointgs_stages.probe")
    assert found == {
        "pointgs_stages", "pointgs_stages.errors", "pointgs_stages.cli", "pointgs_stages.optim", "pointgs_stages.io",
        "pointgs_stages.io.h5", "pointgs_stages.splat", "pointgs_stages.splat.cpu",
    }  # fmt: skip
    # an edit of the file is seen (the parse is memoised per content stamp)
    source.write_text("import pointgs_stages.errors\n# longer than before, so the size stamp changes too\n")
    assert provenance._imports(source, "pointgs_stages.probe") == {"pointgs_stages.errors"}


# Stage modules whose jobs never use torch: importing them must not import it (its cost per job is in
# docs/PERFORMANCE.md, "Figures behind the code"). The geometric baseline imports the learned grouping, and with it
# torch, only when its grouping is "learned".
TORCH_FREE_STAGES = (
    "ingest", "partition", "project", "segment", "cluster", "align", "transfer", "evaluate",
    "baseline", "group.config", "report.figures", "report.metrics_table",
)  # fmt: skip


def test_stages_that_do_not_use_torch_do_not_import_it():
    import subprocess
    import sys

    script = (
        "import importlib, sys\n"
        f"for name in {TORCH_FREE_STAGES!r}:\n"
        "    importlib.import_module('pointgs_stages.' + name)\n"
        "    if 'torch' in sys.modules:\n"
        "        sys.exit('importing pointgs_stages.' + name + ' imported torch')\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]


# ------------------------------------------------------------------ measurements stay out of the code
# A measurement (a timing, a share of the run time, an mIoU) goes stale in a docstring, a comment or a setting's
# description: it lives in docs/PERFORMANCE.md, docs/RESULTS.md or CHANGELOG.md, and the code says what it does and
# why. Lengths, angles and settings (0.05 m, 7.5°, 1e-3, min_size) are no measurements and pass.

_NUMBER = r"(?<![\w.])\d+(?:[.,]\d+)?"
_MEASUREMENT = re.compile("|".join(f"(?:{pattern})" for pattern in (
    _NUMBER + r"\s*(?:ms|secs?|seconds?|mins?|minutes?|hrs?|hours?|CPU-[sh]|CPU-seconds?|CPU-hours?|it/s)(?![\w-])",
    _NUMBER + r"[ \u00a0]+[sh](?![\w-])",  # "0.2 s", "3 h"; not "3h", "0s, 1s" or "2 h5"
    r"\bmIoU\b\s*(?:of|by|to|from|at|is|was|about|=|:)?\s*~?[+\-\u2212]?\d",
    _NUMBER + r"\s*(?:%\s*|points?\s+)?mIoU\b",
    _NUMBER + r"\s*(?:\u00b1|\+/-|\+-)\s*\d",
    _NUMBER + r"\s*%\s+of\s+(?:the\s+|its\s+|an?\s+)?(?:[\w'-]+\s+){0,3}(?:time|runtime|run\s+time|wall|CPU)\b",
)))  # fmt: skip
REPO = PACKAGE_DIR.parents[1]


def measurements_in(text: str) -> list[str]:
    return [match.group(0) for match in _MEASUREMENT.finditer(text)]


def _comments_and_docstrings(path: Path) -> list[tuple[int, str]]:
    """``(line, text)`` of every ``#`` comment of a Python or Snakemake file and every docstring of a Python one."""
    import ast
    import io
    import tokenize

    source = path.read_text()
    found = []
    try:
        found += [(t.start[0], t.string) for t in tokenize.generate_tokens(io.StringIO(source).readline)
                  if t.type == tokenize.COMMENT]  # fmt: skip
    except (tokenize.TokenError, SyntaxError):  # a Snakemake construct tokenize refuses: line by line
        found += [(n, line[line.index("#"):]) for n, line in enumerate(source.splitlines(), 1) if "#" in line]
    if path.suffix == ".py":
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                docstring = ast.get_docstring(node, clean=False)
                if docstring:
                    found.append((node.body[0].lineno, docstring))
    return found


def _descriptions(node, where: str = ""):
    if isinstance(node, dict):
        for key, value in node.items():
            if key == "description" and isinstance(value, str):
                yield where, value
            else:
                yield from _descriptions(value, f"{where}.{key}" if where else str(key))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _descriptions(value, f"{where}[{i}]")


def test_the_measurement_check_catches_figures_and_lets_settings_pass():
    caught = {
        "A view once took 31 ms": ["31 ms"], "decompressing them is ~0.2 s of nothing": ["0.2 s"],
        "the fit took 3 minutes": ["3 minutes"], "torch costs 1.4-2 CPU-s": ["2 CPU-s"], "2 hours": ["2 hours"],
        "0.33 s/iteration": ["0.33 s"], "at 11.4 it/s": ["11.4 it/s"], "mIoU 28.5": ["mIoU 2"],
        "moved the demo's mIoU by 5.9": ["mIoU by 5"], "28.5 mIoU": ["28.5 mIoU"], "49.3 ± 1.1": ["49.3 ± 1"],
        "60.15 +- 0.14": ["60.15 +- 0"], "40 % of the stage's time": ["40 % of the stage's time"],
        "10ms": ["10ms"], "5 min.": ["5 min"],
    }  # fmt: skip
    for text, expected in caught.items():
        assert measurements_in(text) == expected, text
    passed = (
        "lr 1e-3", "within 0.05 m", "azimuth_step_deg 7.5°", "5 cm voxels", "min_size 8", "the 3 min_size",
        "3h neighbourhood, exp(-d^2 / 2h^2)", "runs alternate 0s, 1s, ...", "the 2 h5 files", "v3 of x86-64-v3",
        "mIoU in percent", "Sec. 3.3", "splat_knn: 8", "16x16 tiles", "90 % of its points",
        "at least every ten seconds",
    )  # fmt: skip
    for text in passed:
        assert measurements_in(text) == [], text


def _code_texts():
    files = [*sorted(PACKAGE_DIR.rglob("*.py")), *sorted((REPO / "workflow" / "scripts").glob("*.py")),
             *sorted((REPO / "workflow" / "rules").glob("*.smk")), REPO / "Snakefile"]  # fmt: skip
    for path in files:
        if path.is_file() and "__pycache__" not in path.parts:
            for line, text in _comments_and_docstrings(path):
                yield f"{path.relative_to(REPO)}:{line}", text
    import yaml

    for path in sorted((REPO / "workflow" / "schemas").glob("*.yaml")):
        for where, text in _descriptions(yaml.safe_load(path.read_text())):
            yield f"{path.relative_to(REPO)}: {where}", text


def test_no_measurement_in_comments_docstrings_or_descriptions():
    """Comments and docstrings of src/, workflow/scripts/ and workflow/rules/, and the schemas' descriptions."""
    texts = list(_code_texts())
    kinds = (".py:", ".smk:", "Snakefile:", ".yaml: ")
    assert {kind for where, _ in texts for kind in kinds if kind in where} == set(kinds)  # none of them skipped
    found = [f"{where}: {figure!r}" for where, text in texts for figure in measurements_in(text)]
    where_to = "docs/PERFORMANCE.md, docs/RESULTS.md or CHANGELOG.md"
    assert found == [], f"move these figures to {where_to}:\n" + "\n".join(found)
