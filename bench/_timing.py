"""What the bench scripts share: wall and process CPU timing, a table printer, and ``--json`` output.

A script makes its parser with :func:`bench_parser` (which adds ``--json``), collects its rows as dicts, and ends
with :func:`emit`: the table (:func:`table`) by default, or one JSON object on stdout with ``--json`` (progress lines then go to stderr,
:func:`progress`). Its ``main`` returns the exit code (``sys.exit(main())``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any


@dataclass
class Timing:
    """Seconds of one timed block: ``wall`` (perf_counter) and ``cpu`` (this process's CPU, all threads)."""

    wall: float = 0.0
    cpu: float = 0.0


@contextmanager
def timed() -> Iterator[Timing]:
    """``with timed() as t: ...``; afterwards ``t.wall`` and ``t.cpu`` hold the block's seconds."""
    result = Timing()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    try:
        yield result
    finally:
        result.wall = time.perf_counter() - wall0
        result.cpu = time.process_time() - cpu0


def best_of(repeats: int, function: Callable, *args, **kwargs) -> tuple[float, Any]:
    """The best wall seconds of ``repeats`` calls of ``function(*args, **kwargs)`` and the last call's result."""
    best, result = math.inf, None
    for _ in range(repeats):
        with timed() as t:
            result = function(*args, **kwargs)
        best = min(best, t.wall)
    return best, result


def run_measured(command: Sequence[str]) -> tuple[float, float, float]:
    """Runs ``command`` as one child process: its CPU seconds (user + system, from ``wait4``: it and what it waited
    for), wall seconds and peak RSS in MiB. Raises RuntimeError with the end of its stderr when it fails."""
    with timed() as run:
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        _, status, usage = os.wait4(process.pid, 0)
    stderr = process.stderr.read().decode(errors="replace")
    process.stderr.close()
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{' '.join(command[:3])} failed:\n{stderr[-3000:]}")
    return usage.ru_utime + usage.ru_stime, run.wall, usage.ru_maxrss / 1024


def machine() -> dict[str, float]:
    """The load average (the machine may be shared: under load, CPU time is the better measure) and CPU count."""
    return {"load_average": os.getloadavg()[0], "cpus": os.cpu_count()}


def bench_parser(doc: str) -> argparse.ArgumentParser:
    """A bench script's argument parser: its docstring as the help text, and ``--json``."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object instead of tables")
    return parser


def progress(args: argparse.Namespace, *text: str) -> None:
    """A progress line: on stdout beside the tables, on stderr with ``--json`` (stdout holds only the JSON)."""
    print(*text, file=sys.stderr if getattr(args, "json", False) else sys.stdout, flush=True)


@dataclass
class Column:
    """One table column: the row key, its title, and the format of a value (``'>8.2f'``; the title takes the
    alignment and width)."""

    key: str
    title: str
    spec: str = ""

    def width_spec(self) -> str:
        head = self.spec.split(".")[0].rstrip("dfgs%,")
        return head.replace(",", "")

    def cell(self, row: dict) -> str:
        value = row.get(self.key, "")
        if isinstance(value, float) and math.isnan(value):
            return format("-", self.width_spec())
        try:
            return format(value, self.spec)
        except (TypeError, ValueError):
            return format(str(value), self.width_spec())


def table(columns: Sequence[Column], rows: Sequence[dict]) -> str:
    """The rows as a text table: a header line of the titles, then one line per row."""
    lines = [" ".join(format(c.title, c.width_spec()) for c in columns).rstrip()]
    lines += [" ".join(c.cell(row) for c in columns).rstrip() for row in rows]
    return "\n".join(lines)


def emit(args: argparse.Namespace, result: dict, text: str | Callable[[], str]) -> int:
    """Prints ``result`` as JSON with ``--json``, else ``text`` (or what it returns); the exit code, 0."""
    if getattr(args, "json", False):
        print(json.dumps(_finite(result), indent=1, default=_jsonable))
    else:
        print(text() if callable(text) else text)
    return 0


def _finite(value: Any) -> Any:
    """NaN and infinities as null (JSON has no such numbers)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {key: _finite(v) for key, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _jsonable(value: Any) -> Any:
    if hasattr(value, "tolist"):  # numpy scalars and arrays
        return value.tolist()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if hasattr(value, "__dict__"):
        return vars(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")
