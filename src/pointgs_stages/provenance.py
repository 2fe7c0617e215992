"""Source hashes that make Snakemake rerun a stage when its code changes.

Snakemake reruns a rule when its ``script:`` changes, not when a module the rule calls changes. Each rule therefore
carries, among its params, :func:`module_hash` of its stage module: a hash over the module's source and, transitively,
every ``pointgs_stages`` module it imports. A stage that is a package (``segment/``, ``distill/``) is hashed over all
of its modules, whether or not its ``__init__`` imports them. Editing ``splat/cpu.py`` changes the hash of ``fit``, ``render`` and
``distill`` (which import it) and nothing else, so ``snakemake`` plans exactly those stages and what depends on them.
"""

from __future__ import annotations

import ast
import hashlib
from functools import lru_cache
from pathlib import Path

PACKAGE = "pointgs_stages"
PACKAGE_DIR = Path(__file__).resolve().parent


def _module_file(name: str) -> Path | None:
    """``pointgs_stages.a.b`` -> its source file (module or package ``__init__``), or None outside the package."""
    if name != PACKAGE and not name.startswith(PACKAGE + "."):
        return None
    rel = name.split(".")[1:]
    base = PACKAGE_DIR.joinpath(*rel)
    if base.with_suffix(".py").is_file():
        return base.with_suffix(".py")
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    return None


def _import_nodes(body: list[ast.stmt]):
    """The import statements in ``body`` and in every statement block nested in it (functions, classes, if, try,
    with, loops, match). Imports are statements, so expressions are not walked: ``ast.walk`` over every node made
    hashing the stages a large part of each Snakemake start (docs/PERFORMANCE.md, "Figures behind the code")."""
    todo = list(body)
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
            continue
        for field in ("body", "orelse", "finalbody", "handlers", "cases"):
            block = getattr(node, field, None)
            if isinstance(block, list):
                todo.extend(block)


@lru_cache(maxsize=None)
def _parsed_imports(path: Path, stamp: tuple[int, int]) -> tuple[tuple[int, str | None, tuple[str, ...]], ...]:
    """``(level, module, names)`` of every import in the file; parsed once per file and content stamp (every stage
    hash of a Snakemake start follows the same shared modules)."""
    tree = ast.parse(path.read_text(), str(path))
    found = []
    for node in _import_nodes(tree.body):
        if isinstance(node, ast.Import):
            found.extend((0, alias.name, ()) for alias in node.names)
        else:
            found.append((node.level, node.module, tuple(alias.name for alias in node.names)))
    return tuple(found)


def _imports(path: Path, module: str) -> set[str]:
    """The ``pointgs_stages`` modules that ``module`` (source ``path``) imports anywhere: at the top, inside
    functions or under ``TYPE_CHECKING``."""
    stat = path.stat()
    is_package = path.name == "__init__.py"
    found: set[str] = set()
    for level, name, names in _parsed_imports(path, (stat.st_mtime_ns, stat.st_size)):
        if not names:  # import a.b
            found.add(name)
            continue
        if level:
            parts = module.split(".")
            base = parts if is_package else parts[:-1]
            base = base[: len(base) - (level - 1)]
            prefix = ".".join(base + ([name] if name else []))
        else:
            prefix = name or ""
        found.add(prefix)
        # `from pkg import submodule` imports a module too
        found.update(f"{prefix}.{alias}" for alias in names)
    return {name for name in found if _module_file(name) is not None}


def imports_of(module: str) -> set[str]:
    """The package modules that ``module`` imports directly (what :func:`module_hash` follows, and the layout test
    checks for circles and for imports against the data flow)."""
    path = _module_file(module)
    if path is None:
        raise ValueError(f"no module {module} in {PACKAGE_DIR}")
    return _imports(path, module)


def package_modules(module: str) -> list[str]:
    """Every module inside package ``module`` (recursively; ``__main__`` included); [] when it is a plain module."""
    path = _module_file(module)
    if path is None or path.name != "__init__.py":
        return []
    found = []
    for source in sorted(path.parent.rglob("*.py")):
        parts = source.relative_to(path.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if parts:
            found.append(".".join((module, *parts)))
    return found


@lru_cache(maxsize=None)
def module_hash(module: str) -> str:
    """SHA-256 (first 16 hex digits) over the sources of ``module`` and the package modules it imports.

    Args:
        module: a stage name (``"fit"``) or a full module name (``"pointgs_stages.fit"``).
    """
    if not module.startswith(PACKAGE):
        module = f"{PACKAGE}.{module}"
    seen: dict[str, Path] = {}
    todo = [module] + package_modules(module)
    while todo:
        name = todo.pop()
        path = _module_file(name)
        if path is None or name in seen:
            continue
        seen[name] = path
        todo.extend(_imports(path, name))
        # importing pkg.sub runs pkg/__init__.py as well
        parent = name.rsplit(".", 1)[0]
        if parent != name:
            todo.append(parent)
    if module not in seen:
        raise ValueError(f"no module {module} in {PACKAGE_DIR}")
    digest = hashlib.sha256()
    for name in sorted(seen):
        digest.update(name.encode())
        digest.update(seen[name].read_bytes())
    return digest.hexdigest()[:16]
